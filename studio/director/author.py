"""The director's author mode: a shot drafted in the page, saved as TOML and flown.

Open a shot file (or start from nothing), add actors, drones and obstacles, drag their points (rail points, starts,
waypoints, obstacles' centres), click on a drone's picture (what its camera sees at the start) to place the actor it
frames there (or drag its marker there), set every other field of the shot as a value
(:class:`studio.director.author_fields.FieldsPanel`, each checked by the shot loader), save the shot as TOML and
"fly it" in the in-process simulator (``skyrail sim``), its report and a preview to scrub through
(:class:`studio.director.preview_panel.PreviewPanel`) shown in the page. Each browser page has
an author mode of its own (on a :class:`studio.director.page.ClientPage`): its draft, panel, scene, Save and Fly it are
that page's only. The draft and its edits are :mod:`studio.director.drafts`.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from agent.simulate import run_shot
from protocol.shot import Drone, Shot, ShotError, resolve_shot
from studio.director import drafts
from studio.director.author_fields import FieldsPanel
from studio.director.drawing import Drawing, actor_color, drone_color
from studio.director.edits import DirectorError
from studio.director.page import Page
from studio.director.picture import PANEL_DEPTH_M, VIEW_WIDTH_PX, Panel, camera_panel, on_panel, panel_hit, screen_on_panel
from studio.director.preview_panel import PreviewPanel
from studio.recording.foxglove_scene import OBSTACLE_COLOR
from studio.report.report import summary_lines, write_report
from studio.report.views import CameraRenderer, Ellipsoid, render_view
from vehicle.camera import intrinsics_of

__all__ = ["AuthorMode"]

log = logging.getLogger(__name__)



class AuthorMode:
    """The author mode of a page: its draft, its panel and its scene; ``redraw()`` draws the page's scene again.

    On a :class:`studio.director.page.ClientPage` all of it is that browser page's own; `out_dir` is this page's
    (its default file to save to, and the report of its flights)."""

    def __init__(self, page: Page, drawing: Drawing, shot: Shot | None, out_dir: Path, redraw: Callable[[], None]) -> None:
        self.page, self.drawing, self.out_dir, self.redraw = page, drawing, Path(out_dir), redraw
        self.draft: drafts.Draft = drafts.draft_from_shot(shot) if shot is not None else drafts.new_draft()
        self.flown: dict[str, Any] | None = None
        self.preview: PreviewPanel | None = None   # the last flight's
        self._gui: dict[str, Any] = {}
        self.fields = FieldsPanel(self)

    # ------------------------------------------------------------------ the panel
    def build_gui(self, folder: Any) -> None:
        gui = self.page.gui
        with folder:
            self.page.last = gui.add_markdown("**last edit** -")
            self._build_gui(gui)

    def _build_gui(self, gui: Any) -> None:
        path = gui.add_text("Shot file", "")
        open_b = gui.add_button("Open")
        name = gui.add_text("Name", self.draft.name)
        duration = gui.add_number("Duration s", float(self.draft.duration), min=0.1, max=600.0, step=0.1)
        add_actor = gui.add_button("Add actor")
        add_drone = gui.add_button("Add drone")
        add_obstacle = gui.add_button("Add obstacle")
        compiled = gui.add_checkbox("Compiled solver", self.draft.base.solver.compiled,
                                    hint="CasADi's generated C built with gcc (fast flights; off: no compile step)")

        @compiled.on_update
        def _(_e: Any) -> None:
            drafts.set_compiled(self.draft, bool(compiled.value))

        goal_drone = gui.add_dropdown("Drone", self._names("drones"))
        goal_subject = gui.add_dropdown("Frames", self._names("subjects"),
                                        hint="the actor this drone frames: click on its picture to place it there")
        goal_distance = gui.add_number("Goal distance m", 4.0, min=0.5, max=50.0, step=0.1)
        goal_weight = gui.add_number("Goal weight", 1.0, min=0.0, max=10.0, step=0.1)
        remove_drone = gui.add_button("Remove drone")
        self._gui.update({"drone": goal_drone, "subject": goal_subject, "compiled": compiled})

        def show_goal(_e: Any = None) -> None:
            goal = self.draft.goal(goal_drone.value, goal_subject.value)
            if goal is not None:
                goal_distance.value, goal_weight.value = float(goal.distance), float(goal.weight)

        goal_drone.on_update(show_goal)
        goal_subject.on_update(show_goal)

        def goal_field(field: str, handle: Any) -> None:
            @handle.on_update
            def _(e: Any) -> None:
                if e.client is None:
                    return
                try:
                    drafts.set_goal(self.draft, goal_drone.value, goal_subject.value, **{field: float(handle.value)})
                except DirectorError as exc:
                    self.page.say(e.client, str(exc))
                    return
                self.edited(f"{goal_drone.value} frames {goal_subject.value}: {field} {handle.value}")

        goal_field("distance", goal_distance)
        goal_field("weight", goal_weight)

        @remove_drone.on_click
        def _(e: Any) -> None:
            try:
                drafts.remove_drone(self.draft, goal_drone.value)
            except DirectorError as exc:
                self.page.say(e.client, str(exc))
                return
            self.edited(f"removed {goal_drone.value}")

        self.fields.build(gui)   # every other field of the draft, each an input
        clear = gui.add_button("New shot")
        save_to = gui.add_text("Save to", str(self.out_dir / "shot.toml"))
        save = gui.add_button("Save")
        fly = gui.add_button("Fly it", hint="the in-process simulator (skyrail sim), report below")
        self._gui["info"] = gui.add_markdown(self._summary())
        report = gui.add_markdown("")
        sheet = gui.add_image(np.zeros((2, 2, 3), np.uint8), label="contact sheet", visible=False)
        self._gui["preview"] = gui.add_folder("Preview", visible=False)

        @open_b.on_click
        def _(e: Any) -> None:
            try:
                shot = resolve_shot(path.value.strip())
            except ShotError as exc:
                self.page.say(e.client, str(exc))
                return
            with self.page.lock:
                self.draft = drafts.draft_from_shot(shot)
            name.value, duration.value, compiled.value = shot.name, float(shot.duration), bool(shot.solver.compiled)
            self.edited(f"opened {path.value.strip()}")

        @name.on_update
        def _(_e: Any) -> None:
            self.draft.name = name.value

        @duration.on_update
        def _(_e: Any) -> None:
            self.draft.duration = float(duration.value)

        @add_actor.on_click
        def _(e: Any) -> None:
            self.edited(f"added {drafts.add_subject(self.draft)}")

        @add_drone.on_click
        def _(e: Any) -> None:
            self.edited(f"added {drafts.add_drone(self.draft)}")

        @add_obstacle.on_click
        def _(e: Any) -> None:
            self.edited(f"added obstacle {drafts.add_obstacle(self.draft)}")

        @clear.on_click
        def _(e: Any) -> None:
            self.draft = drafts.new_draft(name.value or drafts.NEW_SHOT_NAME, float(duration.value))
            if not compiled.value:
                drafts.set_compiled(self.draft, False)
            self.edited("a new shot")

        @save.on_click
        def _(e: Any) -> None:
            try:
                text = drafts.draft_toml(self.draft)
                target = Path(save_to.value.strip())
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text(text)
            except (DirectorError, OSError) as exc:
                self.page.say(e.client, f"not saved: {exc}")
                return
            print(f"skyrail director: saved {target}", flush=True)
            self.edited(f"saved **{target}** (fly it with `skyrail sim {target}`)")
            self.page.tell(f"**last edit** saved {target}")

        @fly.on_click
        def _(e: Any) -> None:
            try:
                shot = drafts.draft_shot(self.draft)
            except DirectorError as exc:
                self.page.say(e.client, str(exc))
                return
            fly.disabled = True
            report.content = f"flying {shot.name!r} in the in-process simulator ..."
            try:
                self.flown = self.fly(shot)
            except Exception as exc:  # noqa: BLE001 - shown in the page
                log.exception("fly it")
                self.flown = None
                failed = f"**the flight failed:** {exc}"
            with self.page.lock:
                if not self.page.open:   # the page closed while it flew: nothing to show it on
                    return
                fly.disabled = False
                if self.flown is None:
                    report.content = failed
                    return
                lines = self.flown["lines"]
                report.content = "**report** (" + str(self.flown["out"]) + ")\n\n" + "\n".join(f"- {ln}" for ln in lines)
                if self.flown.get("sheet") is not None:
                    sheet.image = self.flown["sheet"]
                    sheet.visible = True
                self.show_preview(shot, self.flown["log"])

    def _names(self, what: str) -> tuple[str, ...]:
        return tuple(x.name for x in getattr(self.draft, what)) or ("-",)

    def _summary(self) -> str:
        d = self.draft
        drones = ", ".join(x.name for x in d.drones) or "none"
        subjects = ", ".join(x.name for x in d.subjects) or "none"
        return (f"**draft** {d.name!r}: drones {drones}; actors {subjects}; "
                f"{len(d.obstacles)} obstacle(s). Drag the gizmos to move rail points, starts, waypoints.")

    def edited(self, text: str | None = None) -> None:
        """The draft changed: the summary, the drone and actor choices and (in the author mode) the scene follow."""
        with self.page.lock:
            if not self.page.open:   # stopped, or the page closed, meanwhile: nothing to show it on
                return
            self._gui["info"].content = (f"{text}\n\n" if text else "") + self._summary()
            for key, what in (("drone", "drones"), ("subject", "subjects")):
                handle, names = self._gui[key], self._names(what)
                if tuple(handle.options) != names:
                    keep = handle.value if handle.value in names else names[0]
                    handle.options = names
                    handle.value = keep
            self.fields.show()
            self._gui["compiled"].value = bool(self.draft.base.solver.compiled)   # also set as solver.compiled
            if self.page.mode == "author":
                self.redraw()

    # ------------------------------------------------------------------ flying it
    def fly(self, shot: Shot) -> dict[str, Any]:
        """Fly `shot` as ``skyrail sim`` does and write its report into the studio's folder; returns the summary."""
        out = self.out_dir / "flown"
        log_ = run_shot(shot)
        metrics = write_report(shot, log_, out, stream=io.StringIO(), mcap_from_log=False)
        sheet_path = out / "contact_sheet.png"
        sheet = np.asarray(Image.open(sheet_path).convert("RGB")) if sheet_path.exists() else None
        return {"out": out, "metrics": metrics, "lines": summary_lines(metrics), "sheet": sheet, "log": log_}

    def show_preview(self, shot: Shot, log_: Any) -> None:
        """The flown shot to scrub through (:class:`studio.director.preview_panel.PreviewPanel`), replacing the last one."""
        with self.page.lock:
            if self.preview is not None:
                self.preview.remove()
            folder = self._gui["preview"]
            self.preview = PreviewPanel(self.page, folder, shot, log_)
            folder.visible = True

    def close(self, *, page_gone: bool = False) -> None:
        """The preview out of the page (the studio stopping), or only stopped (`page_gone`: it went with its page)."""
        if self.preview is not None:
            if page_gone:
                self.preview.stop()
            else:
                self.preview.remove()
            self.preview = None

    # ------------------------------------------------------------------ the draft's scene
    def _color(self, drone: str) -> tuple[int, int, int]:
        return drone_color([d.name for d in self.draft.drones], drone)

    def draw(self) -> None:
        """The draft in the scene: rails, starts and their pictures, actors' paths, obstacles, each point a gizmo."""
        draw, draft = self.drawing, self.draft
        intrinsics = intrinsics_of(draft.base.camera)

        def moved(move: Callable[[list[float]], None]) -> Callable[[list[float]], None]:
            def released(p: list[float]) -> None:
                move(p)
                self.redraw()
            return released

        for d in draft.drones:
            color = self._color(d.name)
            draw.rail(d.name, d.rail, d.closed, color, gizmos_visible=True,
                      on_gizmo=lambda k, e, name=d.name: self._on_rail_gizmo(name, k, e))
            draw.gizmo(f"/draft/{d.name}/start", d.start, moved(lambda p, name=d.name: drafts.move_start(self.draft, name, p)))
            draw.body(f"/draft/{d.name}/start/body", color, radius=0.25)
            draw.label(f"/draft/{d.name}/start/label", d.name, (0, 0, 0.4))
            try:
                panel = camera_panel(drafts.start_state(d), intrinsics, PANEL_DEPTH_M)
                seen = self._picture(d, intrinsics)
            except (DirectorError, KeyError, ValueError) as exc:
                log.debug("no picture of %s: %s", d.name, exc)
                continue
            draw.picture(f"/draft/{d.name}/picture", seen, panel,
                         lambda e, name=d.name, panel=panel: self._on_picture_click(name, panel, e))
            for f in d.framing:   # each goal's marker on the picture, dragged to move its screen target
                if f.weight > 0:
                    draw.marker(f"/draft/{d.name}/picture/{f.subject}", on_panel(panel, f.screen), panel,
                                lambda p, name=d.name, s=f.subject, panel=panel: self._on_marker(name, s, panel, p))
        for k, s in enumerate(draft.subjects):
            color = actor_color(k)
            draw.path(f"/draft/actors/{s.name}/path", [w[1:] for w in s.path], color)
            for j, w in enumerate(s.path):
                draw.gizmo(f"/draft/actors/{s.name}/w{j}", w[1:],
                           moved(lambda p, name=s.name, j=j: drafts.move_waypoint(self.draft, name, j, p)))
                draw.body(f"/draft/actors/{s.name}/w{j}/body", color, radius=1.0, scale=s.radii, opacity=0.5 if j else 0.8)
            draw.label(f"/draft/actors/{s.name}/label", s.name, s.path[0][1:])
        draw.obstacles(draft.obstacles)
        for k, o in enumerate(draft.obstacles):
            draw.gizmo(f"/draft/obstacles/{k}", o.center, moved(lambda p, k=k: drafts.move_obstacle(self.draft, k, p)))

    def _on_rail_gizmo(self, name: str, k: int, event: Any) -> None:
        if event.phase != "end":
            return
        drafts.move_rail_point(self.draft, name, k, tuple(float(c) for c in event.target.position))
        self.redraw()

    def _picture(self, d: Drone, intrinsics: tuple[float, ...]) -> np.ndarray:
        """What a draft drone's camera sees at the start of the shot, with its framing goals' crosshairs."""
        renderer = CameraRenderer(intrinsics, VIEW_WIDTH_PX)
        actors = {s.name: np.asarray(s.position(0.0), dtype=float) for s in self.draft.subjects}
        bodies = [Ellipsoid(actors[s.name], np.asarray(s.radii, dtype=float), actor_color(k), s.name)
                  for k, s in enumerate(self.draft.subjects)]
        others = [Ellipsoid(np.asarray(o.start, dtype=float), np.full(3, float(o.radius)), self._color(o.name), o.name)
                  for o in self.draft.drones if o is not d]
        obstacles = [Ellipsoid(np.asarray(o.center, dtype=float), np.asarray(o.radii, dtype=float), OBSTACLE_COLOR)
                     for o in self.draft.obstacles]
        framed = [(f.subject, actors[f.subject], tuple(f.screen)) for f in d.framing if f.subject in actors and f.weight > 0]
        return render_view(renderer, d.name, 0, 0.0, drafts.start_state(d), bodies + others + obstacles, framed,
                           labelled=others).image

    def _on_marker(self, drone: str, subject: str, panel: Panel, local: list[float]) -> None:
        try:
            goal = drafts.set_goal(self.draft, drone, subject, screen=tuple(round(c, 3) for c in screen_on_panel(panel, local)))
        except DirectorError as exc:
            self.page.say(None, str(exc))
            self.redraw()   # the marker back where the goal is
            return
        self.edited(f"{drone} frames {subject} at {list(goal.screen)}")

    def _on_picture_click(self, drone: str, panel: Panel, event: Any) -> None:
        hit = panel_hit(panel, event.ray_origin, event.ray_direction)
        if hit is None:
            return
        subject = self._gui["subject"].value
        d = next((x for x in self.draft.drones if x.name == drone), None)
        if d is not None and self.draft.goal(drone, subject) is None and d.framing:
            subject = d.framing[0].subject if subject == "-" else subject
        try:
            goal = drafts.set_goal(self.draft, drone, subject, screen=(round(hit[0], 3), round(hit[1], 3)))
        except DirectorError as exc:
            self.page.say(event.client, str(exc))
            return
        self._gui["drone"].value = drone
        self.edited(f"{drone} frames {subject} at {list(goal.screen)}")
