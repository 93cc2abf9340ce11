"""The director's preview of a flown draft (the viser shell around :class:`studio.director.preview.Preview`).

After "Fly it" the author mode shows what was flown: each drone's flown trajectory in the scene,
a marker on every drone and actor, and a timeline slider (with the moments where a bound failed
marked on it) that moves them all, and each camera's picture, to that moment; "Play" runs the
timeline in real time. A new flight replaces the preview.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from studio.director.preview import Preview
from studio.recording.foxglove_scene import ACTOR_COLORS, DRONE_COLORS
from studio.report.views import CameraRenderer, render_shot
from vehicle.camera import intrinsics_of

__all__ = ["PreviewPanel"]

PLAY_PERIOD_S = 0.15   # the timeline's step while playing (real time: the slider moves as much)
VIEW_WIDTH_PX = 320
MAX_SLIDER_MARKS = 12   # the timeline's marks beyond this are listed, not drawn
ROOT = "/preview"


def _rgb(c) -> tuple[int, int, int]:
    return (int(c[0]), int(c[1]), int(c[2]))


class PreviewPanel:
    """One flown shot's preview in a director's page: scene nodes under ``/preview``, widgets in ``folder``; `page` is
    where they go (anything with viser's ``.scene`` and ``.gui``: the server, or one browser page's own)."""

    def __init__(self, page: Any, folder: Any, shot: Any, log: Any, preview: Preview | None = None) -> None:
        self.shot, self.log = shot, log
        self.preview = preview if preview is not None else Preview.of(shot, log)
        self.renderer = CameraRenderer(intrinsics_of(shot.camera), VIEW_WIDTH_PX)
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._player: threading.Thread | None = None
        self._nodes: list[Any] = []
        self._widgets: list[Any] = []
        self.shown_index = -1
        p = self.preview
        scene, gui = page.scene, page.gui
        names = list(p.drones)
        self._drone_color = {n: _rgb(DRONE_COLORS[k % len(DRONE_COLORS)]) for k, n in enumerate(names)}
        self._actor_color = {n: _rgb(ACTOR_COLORS[k % len(ACTOR_COLORS)]) for k, n in enumerate(p.subjects)}
        radius = {d.name: float(d.radius) for d in shot.drones}
        radii = {s.name: tuple(float(r) for r in s.radii) for s in shot.subjects}
        for name, path in p.paths().items():
            if len(path) >= 2:
                self._nodes.append(scene.add_spline_catmull_rom(f"{ROOT}/paths/{name}", points=path,
                                                                color=self._drone_color[name], thickness=0.03))
        self._drones = {n: scene.add_icosphere(f"{ROOT}/drones/{n}", radius=radius.get(n, 0.4), opacity=0.6,
                                               color=self._drone_color[n]) for n in names}
        self._actors = {n: scene.add_icosphere(f"{ROOT}/actors/{n}", radius=1.0, opacity=0.5,
                                               scale=radii.get(n, (0.8, 0.8, 1.2)), color=self._actor_color[n])
                        for n in p.subjects}
        self._nodes.extend(self._drones.values())
        self._nodes.extend(self._actors.values())
        marks = tuple((round(m.t, 3), m.kind) for m in p.marks[:MAX_SLIDER_MARKS])
        with folder:
            self.slider = gui.add_slider("Preview s", 0.0, max(p.duration_s, p.dt_s or 0.05), p.dt_s or 0.05, 0.0,
                                         marks=marks or None, hint="the flown shot at this moment")
            self.play = gui.add_checkbox("Play", False, hint="run the timeline in real time")
            self.moment = gui.add_markdown("")
            listing = "\n".join(f"- {m.label}" for m in p.marks) if p.marks else "none: every bound held"
            self.marks_md = gui.add_markdown(f"**where a bound failed** (safety, framing over 40 px, another drone "
                                             f"in view)\n\n{listing}")
            self.pictures = {n: gui.add_image(np.zeros((2, 2, 3), np.uint8), label=f"preview {n}", format="jpeg")
                             for n in names}
        self._widgets = [self.slider, self.play, self.moment, self.marks_md, *self.pictures.values()]
        self.slider.on_update(lambda _e: self.show(float(self.slider.value)))
        self.play.on_update(lambda _e: self._set_playing(bool(self.play.value)))
        self.show(0.0)

    # ------------------------------------------------------------------ the moment
    def show(self, t: float) -> int:
        """Every drone, actor and camera picture moved to the sample nearest ``t``; that sample's index."""
        with self.lock:
            p = self.preview
            k, drones, subjects = p.at(t)
            for n, x in drones.items():
                self._drones[n].position = tuple(float(c) for c in x[:3])
            for n, pos in subjects.items():
                self._actors[n].position = tuple(float(c) for c in pos)
            for n, image in self._pictures_at(k).items():
                self.pictures[n].image = image
            failing = p.failing(float(p.times[k]))
            now = "; ".join(f"{m.kind}: {m.what}" for m in failing) if failing else "every bound holds"
            self.moment.content = f"**t = {p.times[k]:.2f} s** of {p.duration_s:.2f} s: {now}"
            self.shown_index = k
            return k

    def _pictures_at(self, k: int) -> dict[str, np.ndarray]:
        tick = max(0, k - 1)   # the report's frame k shows sample k + 1
        for _, views in render_shot(self.shot, self.log, width_px=VIEW_WIDTH_PX, ticks=[tick]):
            return {v.drone: v.image for v in views}
        return {}

    # ------------------------------------------------------------------ playing
    def _set_playing(self, on: bool) -> None:
        if not on:
            self._stop.set()
            return
        if self._player is not None and self._player.is_alive():
            return
        self._stop.clear()
        if float(self.slider.value) >= self.preview.duration_s:
            self.slider.value = 0.0
        self._player = threading.Thread(target=self._play, name="skyrail-preview", daemon=True)
        self._player.start()

    def _play(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(PLAY_PERIOD_S):
            now = time.monotonic()
            t = min(self.preview.duration_s, float(self.slider.value) + (now - last))
            last = now
            self.slider.value = t   # its update moves the scene
            if t >= self.preview.duration_s:
                self.play.value = False
                return

    def stop(self) -> None:
        """Stop playing (its page gone: nothing left to take out of it)."""
        self._stop.set()
        if self._player is not None:
            self._player.join(2.0)

    def remove(self) -> None:
        """Take the preview out of the page (a new flight replaces it)."""
        self.stop()
        for node in self._nodes:
            try:
                node.remove()
            except Exception:  # noqa: BLE001 - already gone
                pass
        for w in self._widgets:
            try:
                w.remove()
            except Exception:  # noqa: BLE001 - already gone
                pass
