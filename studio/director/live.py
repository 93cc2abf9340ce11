"""The director's live mode: a shot flying, watched and steered.

Fed from Zenoh (``skyrail/**``, as ``skyrail view``) into the live scene on a worker thread that redraws at most
``SCENE_PERIOD_S`` apart: the drones with their camera frusta and the picture each camera sees (the report's
renderer, a few frames a second), their planned horizons, rails, actors, obstacles, who holds the token and each
drone's status. The page's panel: the program (the live cut, a camera taken or handed back), each drone's camera,
framing goal sliders, rail points added or removed, look-through, land one or all; a rail's gizmo dragged and a click
on a camera's picture. Every command goes the way ``skyrail set`` sends it (:func:`studio.ops.setcmd.send_command`) and
its outcome, a refusal's reason included, is shown in the page.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from typing import Any

import numpy as np

from protocol import messages as m
from protocol.keys import ROOT, ShotKeys
from protocol.runtime import CutMsg, TraceMsg, decode_ext
from protocol.shot import Shot
from protocol.zenoh_glue import ZenohSession, feed_queue, undeclare_all
from studio.director.drawing import Drawing, actor_color, drone_color
from studio.director.edits import DirectorError, framing_command, insert_point, land_command, move_point, rail_command, remove_point
from studio.director.live_scene import program_markdown, status_markdown
from studio.director.page import Page
from studio.director.picture import PANEL_DEPTH_M, VIEW_WIDTH_PX, Panel, camera_panel, look_through, panel_hit
from studio.live.scene import Change, DroneLive, LiveScene
from studio.ops.setcmd import send_command, send_cut
from studio.recording.foxglove_scene import OBSTACLE_COLOR
from studio.recording.foxglove_sink import kind_of_key
from studio.report.views import CameraRenderer, Ellipsoid, render_view

__all__ = ["LiveMode"]

log = logging.getLogger(__name__)

SCENE_PERIOD_S = 0.1     # scene updates: 10 a second at most
VIEW_PERIOD_S = 0.33     # camera pictures: 3 a second
STATUS_PERIOD_S = 0.5    # the status table: twice a second at most
COMMAND_TIMEOUT_S = 2.0
LAND_TIMEOUT_S = 30.0
NOT_CONNECTED = ("**not connected to a studio** (the author mode on its own: no Zenoh session). To watch and steer "
                 "a shot, start it with its studio: `skyrail demo SHOT --realtime --director`.")


def _rid() -> str:
    return f"director-{uuid.uuid4().hex[:12]}"


def _dirty_of(change: Change) -> str | None:
    """What a change of the live scene makes the page draw again: a drone, the actors, the token or the cut."""
    if change.kind in ("state", "plan", "stats", "rail", "alive"):
        return change.name
    return {"actor": "actors", "token": "token", "cut": "cut"}.get(change.kind)


class LiveMode:
    """The live mode of a page: its feed (``start()``, ``stop()``), the commands it sends, its panel and scene."""

    def __init__(self, page: Page, drawing: Drawing, session: ZenohSession | None, shot: Shot | None,
                 intrinsics: tuple[float, ...]) -> None:
        self.page, self.drawing, self.session, self.shot = page, drawing, session, shot
        self.keys = ShotKeys.for_shot(shot) if shot is not None else ShotKeys.any()
        self.intrinsics = intrinsics
        self.live = LiveScene(shot)
        self.commands: list[tuple[str, bool, str]] = []   # (verb, applied, line), newest last
        self.follow: dict[int, str] = {}       # client id -> drone whose camera it looks through
        self._inbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._declared: list[Any] = []
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._dirty: set[str] = set()
        self._panels: dict[str, Panel] = {}
        self._rail_drawn: dict[str, tuple] = {}
        self._selected_point: dict[str, int] = {}
        self._dragging: set[str] = set()
        self._gui: dict[str, Any] = {}
        self._folder: Any = None
        self._drone_folders: dict[str, Any] = {}
        self._renderer = CameraRenderer(intrinsics, VIEW_WIDTH_PX)
        self._status_shown, self._status_at = "", 0.0

    # ------------------------------------------------------------------ the feed
    def start(self) -> None:
        if self.session is not None:
            self._declared.extend(feed_queue(self.session, f"{ROOT}/**", self._inbox, "director"))
        self._worker = threading.Thread(target=self._drain, name="skyrail-director", daemon=True)
        self._worker.start()

    def stop(self) -> None:
        undeclare_all(self._declared)
        self._stop.set()
        if self._worker is not None:
            self._worker.join(5.0)
            self._worker = None

    def _decode(self, key: str, payload: bytes) -> Any | None:
        parts = key.split("/")
        if len(parts) >= 3 and parts[2] == "trace":
            return decode_ext(payload, TraceMsg, key)
        if len(parts) == 3 and parts[2] == "cut":
            return decode_ext(payload, CutMsg, key)
        kind = kind_of_key(key)
        if kind is None or kind in (m.FramingCmd, m.RailCmd, m.LandCmd):
            return None
        return m.decode(payload, kind, key=key)

    def _drain(self) -> None:
        last_scene = last_view = last_status = 0.0
        if self.session is not None and self.shot is not None:
            try:   # a page opened mid-shot: the cut so far
                self.cut_command("status")
            except Exception:  # noqa: BLE001 - no scene yet is no reason to stop
                log.debug("director: no live cut to ask", exc_info=True)
        while not self._stop.is_set():
            try:
                item = self._inbox.get(timeout=0.05)
            except queue.Empty:
                item = None
            if item is not None:
                try:
                    self._take(item)
                except Exception:  # noqa: BLE001 - one bad sample must not stop the studio
                    log.exception("director: could not take a sample on %s", item[1])
                continue_draining = not self._inbox.empty()
                if continue_draining and time.monotonic() - last_scene < SCENE_PERIOD_S:
                    continue
            now = time.monotonic()
            if self.page.mode == "live" and now - last_scene >= SCENE_PERIOD_S and self._dirty:
                last_scene = now
                try:
                    with self.page.lock:   # the page's callbacks (a mode switch, a rail sent) change the same nodes
                        if self.page.mode == "live":
                            self._update(views=now - last_view >= VIEW_PERIOD_S)
                except Exception:  # noqa: BLE001
                    log.exception("director: scene update failed")
                if now - last_view >= VIEW_PERIOD_S:
                    last_view = now
            elif self.page.mode == "live" and now - last_status >= STATUS_PERIOD_S:
                last_status = now
                try:   # nothing new: the table still ages (a token or a drone not heard of goes stale)
                    with self.page.lock:
                        if self.page.mode == "live":
                            self._show_status(self._status_markdown())
                except Exception:  # noqa: BLE001
                    log.exception("director: status update failed")

    def _take(self, item: Any) -> None:
        what, key, value, _t_ns = item
        now = time.monotonic()
        if what == "live":
            with self.page.lock:
                self._mark(self.live.on_liveliness(key, value, now))
            return
        msg = self._decode(key, value)
        if msg is None:
            return
        with self.page.lock:
            for change in self.live.on_message(msg, now):
                self._mark(change)

    def _mark(self, change: Change | None) -> None:
        dirty = None if change is None else _dirty_of(change)
        if dirty is not None:
            self._dirty.add(dirty)

    # ------------------------------------------------------------------ commands (the path of `skyrail set`)
    def send(self, cmd: Any, verb: str, client: Any = None) -> tuple[bool, str]:
        if self.session is None:
            outcome_applied, line = False, "no Zenoh session: the studio is not connected"
        else:
            timeout = LAND_TIMEOUT_S if verb == "land" else COMMAND_TIMEOUT_S
            outcome = send_command(self.session, self.keys, cmd, verb, timeout=timeout)
            outcome_applied, line = outcome.applied, outcome.line
        self._outcome(f"set {verb}", verb, outcome_applied, line, client)
        return outcome_applied, line

    def _outcome(self, what: str, kept_as: str, applied: bool, line: str, client: Any = None, *,
                 said: str | None = None) -> None:
        """A command's outcome where the director sees it: the terminal and log (``said``, default `what`), the
        commands kept (as `kept_as`), the page's last-command line and a notification to the page that sent it."""
        text = f"{said or what}: {line}"
        log.info("director: %s", text)
        print(f"skyrail director: {text}", flush=True)
        with self.page.lock:
            self.commands.append((kept_as, applied, line))
        self.page.tell(f"**last command** {'applied:' if applied else 'NOT applied:'} `{what}`: {line}")
        self.page.notify(client, f"{what}: {'applied' if applied else 'not applied'}", line, applied)

    def cut_command(self, action: str, camera: str = "", client: Any = None) -> tuple[bool, str]:
        """Take a camera into the live cut, hand back to the automatic cut, or ask it (``status``)."""
        if self.session is None:
            applied, line, st = False, "no Zenoh session: the studio is not connected", None
        elif self.shot is None:
            applied, line, st = False, "the live cut needs the shot (skyrail director SHOT)", None
        else:
            applied, line, st = send_cut(self.session, self.keys, action, camera, timeout=COMMAND_TIMEOUT_S)
        if st is not None:
            with self.page.lock:
                self.live.on_message(st, time.monotonic())
                self._dirty.add("cut")
        if action != "status":
            self._outcome(f"cut {action}", f"cut {action}", applied, line, client,
                          said=f"cut {action}{' ' + camera if camera else ''}")
        return applied, line

    def send_rail(self, drone: str, points: list, client: Any = None) -> None:
        with self.page.lock:
            closed = self.live.drone(drone).closed
        self.send(rail_command(drone, points, _rid(), closed=closed), "rail", client)
        with self.page.lock:
            self._rail_drawn.pop(drone, None)   # redraw from the agent's own rail, applied or not
            self._dirty.add(drone)

    # ------------------------------------------------------------------ the panel
    def build_gui(self, folder: Any) -> None:
        """The live panel in `folder`: the status, the program, land all and a folder per drone."""
        gui = self.page.server.gui
        self._folder = folder
        with folder:
            self._gui["status"] = gui.add_markdown(self._status_markdown())
            with gui.add_folder("Program"):
                self._gui["program"] = gui.add_markdown(program_markdown(self.live))
                self._gui["program/image"] = gui.add_image(np.zeros((2, 2, 3), np.uint8), label="program", format="jpeg")
                cams = tuple(self.live.drones) or ("-",)
                take_cam = gui.add_dropdown("Camera to take", cams)
                take = gui.add_button("Take", hint="put this camera on air until handed back")
                auto = gui.add_button("Auto cut", hint="hand back to the automatic cut")
            self._gui["program/camera"] = take_cam

            @take.on_click
            def _(e: Any) -> None:
                self.cut_command("take", take_cam.value, e.client)

            @auto.on_click
            def _(e: Any) -> None:
                self.cut_command("release", "", e.client)

            land_all = gui.add_button("Land all", color="red")

            @land_all.on_click
            def _(e: Any) -> None:
                for name in list(self.live.drones):
                    self.send(land_command(name, _rid()), "land", e.client)

        for name in list(self.live.drones):
            self._drone_gui(name)

    def _drone_gui(self, name: str) -> None:
        gui = self.page.server.gui
        d = self.live.drone(name)
        subjects = list(d.framing) or ([s.name for s in self.shot.subjects] if self.shot else [])
        with self._folder:
            folder = gui.add_folder(name)
        self._drone_folders[name] = folder
        with folder:
            image = gui.add_image(np.zeros((2, 2, 3), np.uint8), label=f"{name} camera", format="jpeg")
            subject = gui.add_dropdown(f"{name} subject", tuple(subjects) or ("-",))
            goal = d.framing.get(subject.value, (0.5, 0.5, 4.0, 1.0))
            distance = gui.add_slider(f"{name} distance m", 1.0, 12.0, 0.1, float(goal[2]))
            weight = gui.add_slider(f"{name} weight", 0.0, 5.0, 0.1, float(goal[3]))
            look = gui.add_button(f"Look through {name}", hint="view the scene from this camera: click its picture to frame")
            free = gui.add_button("Free view")
            add_pt = gui.add_button(f"{name}: add rail point", hint="after the point dragged last")
            del_pt = gui.add_button(f"{name}: remove rail point", hint="the point dragged last")
            land = gui.add_button(f"Land {name}", color="orange")
        self._gui[f"{name}/image"] = image
        self._gui[f"{name}/subject"] = subject

        @subject.on_update
        def _(_e: Any) -> None:
            g = self.live.drone(name).framing.get(subject.value)
            if g is not None:
                distance.value, weight.value = float(g[2]), float(g[3])

        def slider(field: str, handle: Any) -> None:
            @handle.on_update
            def _(e: Any) -> None:
                if e.client is None:   # set by the server (a subject change), not the director
                    return
                kw = {field: float(handle.value)}
                self.send(framing_command(name, subject.value, _rid(), **kw), "framing", e.client)

        slider("distance", distance)
        slider("weight", weight)

        @look.on_click
        def _(e: Any) -> None:
            self.follow[e.client.client_id] = name
            self.drawing.show_gizmos(self.follow)
            self._dirty.add(name)

        @free.on_click
        def _(e: Any) -> None:
            self.follow.pop(e.client.client_id, None)
            self.drawing.show_gizmos(self.follow)
            self.page.show_home(e.client)

        def edit_rail(client: Any, edit: Any) -> None:
            """The rail of `name` edited at its point dragged last (default: the last), and sent."""
            with self.page.lock:
                rail, closed = list(self.live.drone(name).rail), self.live.drone(name).closed
            k = self._selected_point.get(name, len(rail) - 1)
            try:
                pts = edit(rail, min(k, len(rail) - 1), closed)
            except DirectorError as exc:
                self.page.say(client, str(exc))
                return
            self.send_rail(name, pts, client)

        @add_pt.on_click
        def _(e: Any) -> None:
            edit_rail(e.client, lambda rail, k, _closed: insert_point(rail, k))

        @del_pt.on_click
        def _(e: Any) -> None:
            def remove(rail: list, k: int, closed: bool) -> list:
                pts = remove_point(rail, k, closed)
                self._selected_point.pop(name, None)
                return pts
            edit_rail(e.client, remove)

        @land.on_click
        def _(e: Any) -> None:
            self.send(land_command(name, _rid()), "land", e.client)

    # ------------------------------------------------------------------ the scene
    def _color(self, drone: str) -> tuple[int, int, int]:
        return drone_color(list(self.live.drones), drone)

    def _status_markdown(self) -> str:
        return status_markdown(self.live, time.monotonic()) if self.session is not None else NOT_CONNECTED

    def draw(self) -> None:
        """The live scene drawn afresh (the mode shown, or drawn again): the obstacles now, the rest on the next update."""
        self._rail_drawn.clear()
        self._panels.clear()
        self.drawing.obstacles(self.shot.obstacles if self.shot is not None else [])
        self._dirty.update(self.live.drones)
        self._dirty.add("actors")

    def _show_status(self, status: str) -> None:
        """The status table shown, if it changed and was not shown in the last ``STATUS_PERIOD_S``."""
        now = time.monotonic()
        if self._gui.get("status") is not None and status != self._status_shown and now - self._status_at >= STATUS_PERIOD_S:
            self._gui["status"].content = self._status_shown = status
            self._status_at = now

    def _update(self, views: bool) -> None:
        with self.page.lock:
            dirty, self._dirty = self._dirty, set()
            drones = {n: self.live.drones[n] for n in list(self.live.drones)}
            actors = dict(self.live.actors)
            status = self._status_markdown()
        self._show_status(status)
        if "actors" in dirty:
            for name, p in actors.items():
                self.drawing.actor(name, p, actor_color(self.live.actor_place(name)), self.live.radii_of(name))
        program = program_markdown(self.live)
        if self._gui.get("program") is not None and self._gui["program"].content != program:
            self._gui["program"].content = program
        for name, d in drones.items():
            if name not in self._drone_folders:
                self._drone_gui(name)
            subject = self._gui[f"{name}/subject"]
            if d.framing and tuple(subject.options) != tuple(d.framing):   # goals learnt from the agent's traces
                keep = subject.value if subject.value in d.framing else next(iter(d.framing))
                subject.options = tuple(d.framing)
                subject.value = keep
            if name not in dirty and not views:
                continue
            self._draw_drone(d, views)

    def _draw_drone(self, d: DroneLive, views: bool) -> None:
        name, color = d.name, self._color(d.name)
        key = (tuple(d.rail), d.closed)
        if self._rail_drawn.get(name) != key and name not in self._dragging:
            self.drawing.rail(name, d.rail, d.closed, color, gizmos_visible=not self.follow,
                              on_gizmo=lambda k, e, name=name: self._on_rail_gizmo(name, k, e))
            self._rail_drawn[name] = key
        if d.horizon is not None and len(d.horizon) >= 2:
            self.drawing.horizon(name, d.horizon, color)
        if d.x is None:
            return
        panel = camera_panel(d.x, self.intrinsics, PANEL_DEPTH_M)
        self._panels[name] = panel
        self.drawing.drone(name, d.x, panel, color, self.intrinsics, inside=name in self.follow.values(),
                           on_click=lambda e, name=name: self._on_picture_click(name, e))
        holder = " ● token" if name in self.live.holders(time.monotonic()) else ""
        self.drawing.drone_label(name, f"{name} {d.status or '-'}{holder}")
        if views:
            image = self._render(d)
            self.drawing.drone_picture(name, image)
            gui_img = self._gui.get(f"{name}/image")
            if gui_img is not None:
                gui_img.image = image
            if name == self.live.on_air and self._gui.get("program/image") is not None:
                self._gui["program/image"].image = image   # the program picture: the camera on air
        for client_id, drone in list(self.follow.items()):
            if drone == name:
                client = self.page.server.get_clients().get(client_id)
                if client is None:
                    continue
                pos, look, up, fov = look_through(d.x, self.intrinsics, PANEL_DEPTH_M)
                with client.atomic():
                    client.camera.fov = fov
                    client.camera.up_direction = up
                    client.camera.position = pos
                    client.camera.look_at = look

    def _render(self, d: DroneLive) -> np.ndarray:
        with self.page.lock:
            actors = dict(self.live.actors)
            others = [(o.name, o.x, o.radius_m) for o in self.live.drones.values() if o.name != d.name and o.x is not None]
            framing = dict(d.framing)
            bodies = [Ellipsoid(p, np.asarray(self.live.radii_of(n)), actor_color(self.live.actor_place(n)), n)
                      for n, p in actors.items()]
        drones = [Ellipsoid(np.asarray(x[:3]), np.full(3, r), self._color(n), n) for n, x, r in others]
        obstacles = [Ellipsoid(np.asarray(o.center), np.asarray(o.radii), OBSTACLE_COLOR)
                     for o in (self.shot.obstacles if self.shot is not None else [])]
        framed = [(s, actors[s], (g[0], g[1])) for s, g in framing.items() if g[3] > 0 and s in actors]
        return render_view(self._renderer, d.name, d.tick, d.t_s, d.x, bodies + drones + obstacles, framed,
                           labelled=drones).image

    def _on_picture_click(self, drone: str, event: Any) -> None:
        panel = self._panels.get(drone)
        hit = None if panel is None else panel_hit(panel, event.ray_origin, event.ray_direction)
        if hit is None:
            return
        subject = self._gui[f"{drone}/subject"].value
        self.send(framing_command(drone, subject, _rid(), screen=(round(hit[0], 3), round(hit[1], 3))), "framing",
                  event.client)

    def _on_rail_gizmo(self, name: str, k: int, event: Any) -> None:
        if event.phase == "start":
            self._dragging.add(name)
            self._selected_point[name] = k
            return
        if event.phase != "end":
            return
        self._dragging.discard(name)
        position = tuple(float(c) for c in event.target.position)
        with self.page.lock:
            rail = list(self.live.drone(name).rail)
        if k < len(rail) and np.allclose(rail[k], position, atol=1e-3):
            return   # grabbed and let go: nothing moved
        try:
            pts = move_point(rail, k, position)
        except DirectorError as exc:
            self.page.say(event.client, str(exc))
            return
        self.send_rail(name, pts, event.client)
