"""``skyrail director``: the director's web studio on viser: watch and steer a shot live, or author one and fly it.

Open the printed URL in a browser. **Live** (a shot flying): the drones with their camera
frusta and the picture each camera sees (the report's renderer, a few frames a second) hung
in front of it, their planned horizons, rails, actors, obstacles, who holds the token and each
drone's status, fed from Zenoh (``skyrail/**``, as ``skyrail view``). Drag a rail's control
points (their gizmos): ``set rail`` on release; add or remove a point; pick a drone's subject
and click on its camera's picture to place the subject there, set distance and weight with
sliders: ``set framing``; land one drone or all. Every command goes the way ``skyrail set``
sends it (:func:`studio.setcmd.send_command`) and its outcome, a refusal's reason included,
is shown in the page. **Author**: open a shot file, add actors, drones and obstacles, drag
their points, save the shot as TOML and "fly it" in the in-process simulator (``skyrail sim``)
with the report shown in the page. The logic is in the pure rooms beside it (edits, picture, live_scene, drafts); this is the shell.
"""

from __future__ import annotations

import argparse
import io
import logging
import math
import queue
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from protocol import messages as m
from protocol.cliargs import port
from protocol.keys import ROOT, ShotKeys
from protocol.runtime import CutMsg, TraceMsg, decode_ext
from protocol.shot import Camera, Drone, Obstacle, Shot, ShotError, resolve_shot
from protocol.zenoh_glue import ZenohSession, add_zenoh_arguments, feed_queue, undeclare_all
from studio.director import drafts, edits, picture
from studio.director.live_scene import DroneLive, LiveScene
from studio.foxglove_scene import ACTOR_COLORS, DRONE_COLORS, OBSTACLE_COLOR, kind_of_key
from vehicle.camera import intrinsics_of

__all__ = ["DEFAULT_PORT", "Director", "add_arguments", "run"]

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
SCENE_PERIOD_S = 0.1     # scene updates: 10 a second at most
VIEW_PERIOD_S = 0.33     # camera pictures: 3 a second
STATUS_PERIOD_S = 0.5    # the status table: twice a second at most
PANEL_DEPTH_M = 1.5      # how far in front of each camera its picture hangs
VIEW_WIDTH_PX = 320
COMMAND_TIMEOUT_S = 2.0
HOW_TO_GO_LIVE = ("start a shot with its studio (skyrail demo SHOT --realtime --director), or connect to a running "
                  "one's router with --connect ENDPOINT (the demo prints it); author a shot on its own with --author")
NOT_CONNECTED = ("**not connected to a studio** (the author mode on its own: no Zenoh session). To watch and steer "
                 "a shot, start it with its studio: `skyrail demo SHOT --realtime --director`.")
LAND_TIMEOUT_S = 30.0
HOME_VIEW = ((-9.0, -11.0, 9.0), (0.0, 0.0, 1.0), 0.9)   # the page's first view: from the south-west, above


def _rgb(c: tuple[int, int, int]) -> tuple[int, int, int]:
    return (int(c[0]), int(c[1]), int(c[2]))


class Director:
    """The viser server, its page and its Zenoh feed; ``start()`` then ``stop()``."""

    def __init__(self, session: ZenohSession | None, shot: Shot | None, *, host: str = DEFAULT_HOST,
                 port: int = DEFAULT_PORT, out_dir: Path = Path("skyrail-director"), mode: str | None = None) -> None:
        self.session = session
        self.shot = shot
        self.host, self.requested_port = host, port
        self.out_dir = Path(out_dir)
        self.keys = ShotKeys.for_shot(shot) if shot is not None else ShotKeys.any()
        cam = shot.camera if shot is not None else Camera()
        self.intrinsics = intrinsics_of(cam)
        self.live = LiveScene(shot)
        self.draft: drafts.Draft = drafts.draft_from_shot(shot) if shot is not None else drafts.new_draft()
        self.mode = mode or "live"
        self.lock = threading.RLock()
        self._inbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._declared: list[Any] = []
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._dirty: set[str] = set()
        self._panels: dict[str, picture.Panel] = {}
        self._nodes: dict[str, Any] = {}
        self._rail_drawn: dict[str, tuple] = {}
        self._selected_point: dict[str, int] = {}
        self._dragging: set[str] = set()
        self._follow: dict[int, str] = {}       # client id -> drone whose camera it looks through
        self._gui: dict[str, Any] = {}
        self._mode_nodes: list[Any] = []
        self._renderer: Any = None
        self.commands: list[tuple[str, bool, str]] = []   # (verb, applied, line), newest last
        self.flown: dict[str, Any] | None = None
        self.preview: Any = None   # the last flight's PreviewPanel
        self.server: Any = None
        self._status_shown, self._status_at = "", 0.0

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        return int(self.server.get_port()) if self.server is not None else self.requested_port

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def start(self) -> Director:
        import viser

        try:
            self.server = viser.ViserServer(host=self.host, port=self.requested_port, label="skyrail director",
                                            verbose=False)
        except OSError as exc:
            raise RuntimeError(f"cannot serve on {self.host}:{self.requested_port}: {exc}") from None
        self.server.scene.set_up_direction("+z")
        # no image-based lighting and no shadows: both cost a browser without a GPU seconds of work per page
        self.server.scene.configure_environment_map(None)
        self.server.scene.configure_default_lights(True, cast_shadow=False)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(lambda c: self._follow.pop(c.client_id, None))
        self.server.scene.add_grid("/grid", width=30.0, height=30.0, cell_size=1.0, section_size=5.0)
        self._build_gui()
        self._build_scene()
        if self.session is not None:
            self._declared.extend(feed_queue(self.session, f"{ROOT}/**", self._inbox, "director"))
        self._worker = threading.Thread(target=self._drain, name="skyrail-director", daemon=True)
        self._worker.start()
        return self

    def stop(self) -> None:
        undeclare_all(self._declared)
        self._stop.set()
        if self._worker is not None:
            self._worker.join(5.0)
            self._worker = None
        with self.lock:   # a page's callback under way (a save redrawing the scene) ends first
            if self.preview is not None:
                self.preview.remove()
                self.preview = None
            if self.server is not None:
                self.server.stop()
                self.server = None

    def __enter__(self) -> Director:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _on_connect(self, client: Any) -> None:
        """The overview every page opens on (``HOME_VIEW``: position, look-at point, vertical fov)."""
        position, look_at, fov = HOME_VIEW
        with client.atomic():
            client.camera.fov = fov
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = position
            client.camera.look_at = look_at

    # ------------------------------------------------------------------ the feed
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
        last_scene = last_view = 0.0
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
            if self.mode == "live" and now - last_scene >= SCENE_PERIOD_S and self._dirty:
                last_scene = now
                try:
                    with self.lock:   # the page's callbacks (a mode switch, a rail sent) change the same nodes
                        if self.mode == "live":
                            self._update_live(views=now - last_view >= VIEW_PERIOD_S)
                except Exception:  # noqa: BLE001
                    log.exception("director: scene update failed")
                if now - last_view >= VIEW_PERIOD_S:
                    last_view = now

    def _take(self, item: Any) -> None:
        what, key, value, _t_ns = item
        parts = key.split("/")
        if what == "live":
            if len(parts) == 4 and parts[2] == "agents":
                with self.lock:
                    self._dirty.add(self.live.on_alive(parts[3], value))
            return
        msg = self._decode(key, value)
        if msg is None:
            return
        with self.lock:
            changed = self.live.on_message(msg)
            if changed is not None:
                self._dirty.add(changed)

    # ------------------------------------------------------------------ commands (the path of `skyrail set`)
    def send(self, cmd: Any, verb: str, client: Any = None) -> tuple[bool, str]:
        from studio.setcmd import send_command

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
        with self.lock:
            self.commands.append((kept_as, applied, line))
        gui = self._gui.get("last")
        if gui is not None:
            gui.content = f"**last command** {'applied:' if applied else 'NOT applied:'} `{what}`: {line}"
        if client is not None:
            try:
                client.add_notification(title=f"{what}: {'applied' if applied else 'not applied'}",
                                        body=line, auto_close_seconds=6.0, color="green" if applied else "red")
            except Exception as exc:  # noqa: BLE001 - a notification is a courtesy
                log.debug("notification: %s", exc)

    def cut_command(self, action: str, camera: str = "", client: Any = None) -> tuple[bool, str]:
        """Take a camera into the live cut, hand back to the automatic cut, or ask it (``status``)."""
        from studio.setcmd import send_cut

        if self.session is None:
            applied, line, st = False, "no Zenoh session: the studio is not connected", None
        elif self.shot is None:
            applied, line, st = False, "the live cut needs the shot (skyrail director SHOT)", None
        else:
            applied, line, st = send_cut(self.session, self.keys, action, camera, timeout=COMMAND_TIMEOUT_S)
        if st is not None:
            with self.lock:
                self.live.on_message(st)
                self._dirty.add("cut")
        if action != "status":
            self._outcome(f"cut {action}", f"cut {action}", applied, line, client,
                          said=f"cut {action}{' ' + camera if camera else ''}")
        return applied, line

    @staticmethod
    def _rid() -> str:
        return f"director-{uuid.uuid4().hex[:12]}"

    def send_rail(self, drone: str, points: list, client: Any = None) -> None:
        with self.lock:
            closed = self.live.drone(drone).closed
        self.send(edits.rail_command(drone, points, self._rid(), closed=closed), "rail", client)
        with self.lock:
            self._rail_drawn.pop(drone, None)   # redraw from the agent's own rail, applied or not
            self._dirty.add(drone)

    # ------------------------------------------------------------------ the page
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(titlebar_content=None, control_width="large")
        gui.add_markdown("## skyrail director")
        mode = gui.add_dropdown("Mode", ("live", "author"), initial_value=self.mode)

        @mode.on_update
        def _(_e: Any) -> None:
            self.set_mode(mode.value)

        self._gui["mode"] = mode
        self._gui["last"] = gui.add_markdown("**last command** -")
        self._live_folder = gui.add_folder("Live")
        self._author_folder = gui.add_folder("Author", visible=False)
        with self._live_folder:
            self._gui["status"] = gui.add_markdown(self._status_markdown())
            with gui.add_folder("Program"):
                self._gui["program"] = gui.add_markdown(self.live.program_markdown())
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
                    self.send(edits.land_command(name, self._rid()), "land", e.client)

        self._drone_folders: dict[str, Any] = {}
        for name in list(self.live.drones):
            self._drone_gui(name)
        with self._author_folder:
            self._author_gui()
        self.set_mode(self.mode)

    def _drone_gui(self, name: str) -> None:
        gui = self.server.gui
        d = self.live.drone(name)
        subjects = list(d.framing) or ([s.name for s in self.shot.subjects] if self.shot else [])
        with self._live_folder:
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
                self.send(edits.framing_command(name, subject.value, self._rid(), **kw), "framing", e.client)

        slider("distance", distance)
        slider("weight", weight)

        @look.on_click
        def _(e: Any) -> None:
            self._follow[e.client.client_id] = name
            self._show_gizmos()
            self._dirty.add(name)

        @free.on_click
        def _(e: Any) -> None:
            self._follow.pop(e.client.client_id, None)
            self._show_gizmos()
            self._on_connect(e.client)

        @add_pt.on_click
        def _(e: Any) -> None:
            with self.lock:
                rail = list(self.live.drone(name).rail)
            k = self._selected_point.get(name, len(rail) - 1)
            try:
                pts = edits.insert_point(rail, min(k, len(rail) - 1))
            except edits.DirectorError as exc:
                self._say(e.client, str(exc))
                return
            self.send_rail(name, pts, e.client)

        @del_pt.on_click
        def _(e: Any) -> None:
            with self.lock:
                rail, closed = list(self.live.drone(name).rail), self.live.drone(name).closed
            k = self._selected_point.get(name, len(rail) - 1)
            try:
                pts = edits.remove_point(rail, min(k, len(rail) - 1), closed)
            except edits.DirectorError as exc:
                self._say(e.client, str(exc))
                return
            self._selected_point.pop(name, None)
            self.send_rail(name, pts, e.client)

        @land.on_click
        def _(e: Any) -> None:
            self.send(edits.land_command(name, self._rid()), "land", e.client)

    def _say(self, client: Any, text: str) -> None:
        self._gui["last"].content = f"**last edit** not done: {text}"
        if client is not None:
            client.add_notification(title="not done", body=text, auto_close_seconds=6.0, color="red")

    def _author_gui(self) -> None:
        gui = self.server.gui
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

        goal_drone = gui.add_dropdown("Drone", self._draft_names("drones"))
        goal_subject = gui.add_dropdown("Frames", self._draft_names("subjects"),
                                        hint="the actor this drone frames: click on its picture to place it there")
        goal_distance = gui.add_number("Goal distance m", 4.0, min=0.5, max=50.0, step=0.1)
        goal_weight = gui.add_number("Goal weight", 1.0, min=0.0, max=10.0, step=0.1)
        remove_drone = gui.add_button("Remove drone")
        self._gui.update({"a_drone": goal_drone, "a_subject": goal_subject, "a_distance": goal_distance,
                          "a_weight": goal_weight})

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
                except edits.DirectorError as exc:
                    self._say(e.client, str(exc))
                    return
                self.draft_edited(f"{goal_drone.value} frames {goal_subject.value}: {field} {handle.value}")

        goal_field("distance", goal_distance)
        goal_field("weight", goal_weight)

        @remove_drone.on_click
        def _(e: Any) -> None:
            try:
                drafts.remove_drone(self.draft, goal_drone.value)
            except edits.DirectorError as exc:
                self._say(e.client, str(exc))
                return
            self.draft_edited(f"removed {goal_drone.value}")

        clear = gui.add_button("New shot")
        save_to = gui.add_text("Save to", str(self.out_dir / "shot.toml"))
        save = gui.add_button("Save")
        fly = gui.add_button("Fly it", hint="the in-process simulator (skyrail sim), report below")
        info = gui.add_markdown(self._draft_summary())
        report = gui.add_markdown("")
        sheet = gui.add_image(np.zeros((2, 2, 3), np.uint8), label="contact sheet", visible=False)
        preview_folder = gui.add_folder("Preview", visible=False)
        self._gui.update({"a_info": info, "a_report": report, "a_sheet": sheet, "a_name": name, "a_duration": duration,
                          "a_preview": preview_folder})

        def edited(client: Any = None, text: str | None = None) -> None:
            self.draft_edited(text)

        @open_b.on_click
        def _(e: Any) -> None:
            try:
                shot = resolve_shot(path.value.strip())
            except ShotError as exc:
                self._say(e.client, str(exc))
                return
            with self.lock:
                self.draft = drafts.draft_from_shot(shot)
            name.value, duration.value, compiled.value = shot.name, float(shot.duration), bool(shot.solver.compiled)
            edited(e.client, f"opened {path.value.strip()}")

        @name.on_update
        def _(_e: Any) -> None:
            self.draft.name = name.value

        @duration.on_update
        def _(_e: Any) -> None:
            self.draft.duration = float(duration.value)

        @add_actor.on_click
        def _(e: Any) -> None:
            edited(e.client, f"added {drafts.add_subject(self.draft)}")

        @add_drone.on_click
        def _(e: Any) -> None:
            edited(e.client, f"added {drafts.add_drone(self.draft)}")

        @add_obstacle.on_click
        def _(e: Any) -> None:
            edited(e.client, f"added obstacle {drafts.add_obstacle(self.draft)}")

        @clear.on_click
        def _(e: Any) -> None:
            self.draft = drafts.new_draft(name.value or drafts.NEW_SHOT_NAME, float(duration.value))
            if not compiled.value:
                drafts.set_compiled(self.draft, False)
            edited(e.client, "a new shot")

        @save.on_click
        def _(e: Any) -> None:
            try:
                text = drafts.draft_toml(self.draft)
                target = Path(save_to.value.strip())
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text(text)
            except (edits.DirectorError, OSError) as exc:
                self._say(e.client, f"not saved: {exc}")
                return
            print(f"skyrail director: saved {target}", flush=True)
            edited(e.client, f"saved **{target}** (fly it with `skyrail sim {target}`)")
            self._gui["last"].content = f"**last edit** saved {target}"

        @fly.on_click
        def _(e: Any) -> None:
            try:
                shot = drafts.draft_shot(self.draft)
            except edits.DirectorError as exc:
                self._say(e.client, str(exc))
                return
            fly.disabled = True
            report.content = f"flying {shot.name!r} in the in-process simulator ..."
            try:
                self.flown = self.fly(shot)
                lines = self.flown["lines"]
                report.content = "**report** (" + str(self.flown["out"]) + ")\n\n" + "\n".join(f"- {ln}" for ln in lines)
                if self.flown.get("sheet") is not None:
                    sheet.image = self.flown["sheet"]
                    sheet.visible = True
                self.show_preview(shot, self.flown["log"])
            except Exception as exc:  # noqa: BLE001 - shown in the page
                log.exception("fly it")
                report.content = f"**the flight failed:** {exc}"
            finally:
                fly.disabled = False

    def _draft_names(self, what: str) -> tuple[str, ...]:
        return tuple(x.name for x in getattr(self.draft, what)) or ("-",)

    def draft_edited(self, text: str | None = None) -> None:
        """The draft changed: the summary, the drone and actor choices and (in the author mode) the scene follow."""
        with self.lock:
            if self.server is None:   # stopped meanwhile: nothing to show it on
                return
            self._gui["a_info"].content = (f"{text}\n\n" if text else "") + self._draft_summary()
            for key, what in (("a_drone", "drones"), ("a_subject", "subjects")):
                handle, names = self._gui[key], self._draft_names(what)
                if tuple(handle.options) != names:
                    keep = handle.value if handle.value in names else names[0]
                    handle.options = names
                    handle.value = keep
            if self.mode == "author":
                self._build_scene()

    def _draft_picture(self, d: Drone, intrinsics: tuple[float, ...]) -> np.ndarray:
        """What a draft drone's camera sees at the start of the shot, with its framing goals' crosshairs."""
        from studio.views import CameraRenderer, Ellipsoid, render_view

        renderer = CameraRenderer(intrinsics, VIEW_WIDTH_PX)
        actors = {s.name: np.asarray(s.position(0.0), dtype=float) for s in self.draft.subjects}
        bodies = [Ellipsoid(actors[s.name], np.asarray(s.radii, dtype=float), ACTOR_COLORS[k % len(ACTOR_COLORS)], s.name)
                  for k, s in enumerate(self.draft.subjects)]
        others = [Ellipsoid(np.asarray(o.start, dtype=float), np.full(3, float(o.radius)), self._color(o.name), o.name)
                  for o in self.draft.drones if o is not d]
        obstacles = [Ellipsoid(np.asarray(o.center, dtype=float), np.asarray(o.radii, dtype=float), OBSTACLE_COLOR)
                     for o in self.draft.obstacles]
        framed = [(f.subject, actors[f.subject], tuple(f.screen)) for f in d.framing if f.subject in actors and f.weight > 0]
        return render_view(renderer, d.name, 0, 0.0, drafts.start_state(d), bodies + others + obstacles, framed,
                           labelled=others).image

    def _on_draft_picture_click(self, drone: str, panel: picture.Panel, event: Any) -> None:
        hit = picture.panel_hit(panel, event.ray_origin, event.ray_direction)
        if hit is None:
            return
        subject = self._gui["a_subject"].value
        d = next((x for x in self.draft.drones if x.name == drone), None)
        if d is not None and self.draft.goal(drone, subject) is None and d.framing:
            subject = d.framing[0].subject if subject == "-" else subject
        try:
            goal = drafts.set_goal(self.draft, drone, subject, screen=(round(hit[0], 3), round(hit[1], 3)))
        except edits.DirectorError as exc:
            self._say(event.client, str(exc))
            return
        self._gui["a_drone"].value = drone
        self.draft_edited(f"{drone} frames {subject} at {list(goal.screen)}")

    def _draft_summary(self) -> str:
        d = self.draft
        drones = ", ".join(x.name for x in d.drones) or "none"
        subjects = ", ".join(x.name for x in d.subjects) or "none"
        return (f"**draft** {d.name!r}: drones {drones}; actors {subjects}; "
                f"{len(d.obstacles)} obstacle(s). Drag the gizmos to move rail points, starts, waypoints.")

    def fly(self, shot: Shot) -> dict[str, Any]:
        """Fly `shot` as ``skyrail sim`` does and write its report into the studio's folder; returns the summary."""
        from PIL import Image

        from agent.simulate import run_shot
        from studio.report import summary_lines, write_report

        out = self.out_dir / "flown"
        log_ = run_shot(shot)
        metrics = write_report(shot, log_, out, stream=io.StringIO(), mcap_from_log=False)
        sheet_path = out / "contact_sheet.png"
        sheet = np.asarray(Image.open(sheet_path).convert("RGB")) if sheet_path.exists() else None
        return {"out": out, "metrics": metrics, "lines": summary_lines(metrics), "sheet": sheet, "log": log_}

    def show_preview(self, shot: Shot, log_: Any) -> None:
        """The flown shot to scrub through (:class:`studio.preview_panel.PreviewPanel`), replacing the last one."""
        from studio.preview_panel import PreviewPanel

        with self.lock:
            if self.preview is not None:
                self.preview.remove()
            folder = self._gui["a_preview"]
            self.preview = PreviewPanel(self.server, folder, shot, log_)
            folder.visible = True

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: str) -> None:
        self.mode = mode
        self._live_folder.visible = mode == "live"
        self._author_folder.visible = mode == "author"
        self._follow.clear()
        if self._gui.get("mode") is not None and self._gui["mode"].value != mode:
            self._gui["mode"].value = mode
        self._build_scene()

    def _clear_scene(self) -> None:
        # the deepest first: viser removes a node's children with it, and warns of each one removed again
        nodes = sorted(list(self._nodes.values()) + self._mode_nodes, key=lambda n: -str(getattr(n, "name", "")).count("/"))
        for node in nodes:
            try:
                node.remove()
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._nodes.clear()
        self._mode_nodes.clear()
        self._rail_drawn.clear()
        self._panels.clear()

    def _build_scene(self) -> None:
        with self.lock:
            if self.server is None:   # stopped meanwhile
                return
            self._clear_scene()
            if self.mode == "author":
                self._draw_draft()
            else:
                self._draw_obstacles(self.shot.obstacles if self.shot is not None else [])
                self._dirty.update(self.live.drones)
                self._dirty.add("actors")

    # ------------------------------------------------------------------ live drawing
    def _color(self, drone: str) -> tuple[int, int, int]:
        names = list(self.live.drones) if self.mode == "live" else [d.name for d in self.draft.drones]
        k = names.index(drone) if drone in names else len(names)
        return _rgb(DRONE_COLORS[k % len(DRONE_COLORS)])

    def _draw_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        scene = self.server.scene
        for k, o in enumerate(obstacles):
            self._mode_nodes.append(scene.add_icosphere(f"/obstacles/{k}", radius=1.0, color=OBSTACLE_COLOR,
                                                        scale=tuple(float(r) for r in o.radii), opacity=0.5,
                                                        position=tuple(float(c) for c in o.center)))

    def _subject_radii(self, name: str) -> tuple[float, float, float]:
        if self.shot is not None:
            for s in self.shot.subjects:
                if s.name == name:
                    return tuple(float(r) for r in s.radii)  # type: ignore[return-value]
        return (0.6, 0.6, 1.0)

    def _status_markdown(self) -> str:
        return self.live.status_markdown() if self.session is not None else NOT_CONNECTED

    def _update_live(self, views: bool) -> None:
        with self.lock:
            dirty, self._dirty = self._dirty, set()
            drones = {n: self.live.drones[n] for n in list(self.live.drones)}
            actors = dict(self.live.actors)
            status = self._status_markdown()
        now = time.monotonic()
        if status != self._status_shown and now - self._status_at >= STATUS_PERIOD_S:
            self._gui["status"].content = self._status_shown = status
            self._status_at = now
        scene = self.server.scene
        if "actors" in dirty:
            for k, (name, p) in enumerate(actors.items()):
                color = _rgb(ACTOR_COLORS[k % len(ACTOR_COLORS)])
                radii = self._subject_radii(name)
                node = self._nodes.get(f"actor/{name}")
                if node is None:
                    self._nodes[f"actor/{name}"] = scene.add_icosphere(f"/actors/{name}", radius=1.0, color=color,
                                                                       scale=radii, opacity=0.8, position=tuple(p))
                    self._nodes[f"actor/{name}/label"] = scene.add_label(f"/actors/{name}/label", name,
                                                                         position=(0.0, 0.0, 1.3))
                else:
                    node.position = tuple(float(c) for c in p)
        program = self.live.program_markdown()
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
        scene = self.server.scene
        name, color = d.name, self._color(d.name)
        key = (tuple(d.rail), d.closed)
        if self._rail_drawn.get(name) != key and name not in self._dragging:
            self._draw_rail(name, d.rail, d.closed, color, live=True)
            self._rail_drawn[name] = key
        if d.horizon is not None and len(d.horizon) >= 2:
            pts = np.asarray(d.horizon, dtype=np.float32)
            seg = np.stack([pts[:-1], pts[1:]], axis=1)
            line = self._nodes.get(f"horizon/{name}")
            if line is not None and line.points.shape == seg.shape:
                line.points = seg
            else:
                self._nodes[f"horizon/{name}"] = scene.add_line_segments(f"/drones/{name}/horizon", seg, color,
                                                                         thickness=0.04)
        if d.x is None:
            return
        panel = picture.camera_panel(d.x, self.intrinsics, PANEL_DEPTH_M)
        self._panels[name] = panel
        p = tuple(float(c) for c in d.x[:3])
        body = self._nodes.get(f"drone/{name}")
        if body is None:
            w, h, _fx, fy = self.intrinsics[:4]
            inside = name in self._follow.values()
            self._nodes[f"drone/{name}"] = scene.add_icosphere(f"/drones/{name}/body", radius=0.25, color=color,
                                                               position=p, visible=not inside)
            self._nodes[f"label/{name}"] = scene.add_label(f"/drones/{name}/label", name, position=p)
            self._nodes[f"frustum/{name}"] = scene.add_camera_frustum(
                f"/drones/{name}/frustum", fov=2 * math.atan(h / (2 * fy)), aspect=w / h, scale=0.5, color=color,
                position=p, wxyz=panel.wxyz, visible=not inside)
            img = scene.add_image(f"/drones/{name}/picture", np.full((24, 42, 3), 90, np.uint8),
                                  render_width=panel.width_m, render_height=panel.height_m, position=panel.position,
                                  wxyz=panel.wxyz, format="jpeg")
            img.on_click(lambda e, name=name: self._on_picture_click(name, e))
            self._nodes[f"picture/{name}"] = img
        else:
            body.position = p
            self._nodes[f"label/{name}"].position = (p[0], p[1], p[2] + 0.45)
            self._nodes[f"frustum/{name}"].position = p
            self._nodes[f"frustum/{name}"].wxyz = panel.wxyz
            pic = self._nodes[f"picture/{name}"]
            pic.position, pic.wxyz = panel.position, panel.wxyz
        holder = " ● token" if name in self.live.token.holders() else ""
        self._nodes[f"label/{name}"].text = f"{name} {d.status}{holder}"
        if views:
            image = self._render(d)
            self._nodes[f"picture/{name}"].image = image
            gui_img = self._gui.get(f"{name}/image")
            if gui_img is not None:
                gui_img.image = image
            if name == self.live.on_air and self._gui.get("program/image") is not None:
                self._gui["program/image"].image = image   # the program picture: the camera on air
        for client_id, drone in list(self._follow.items()):
            if drone == name:
                client = self.server.get_clients().get(client_id)
                if client is None:
                    continue
                pos, look, up, fov = picture.look_through(d.x, self.intrinsics, PANEL_DEPTH_M)
                with client.atomic():
                    client.camera.fov = fov
                    client.camera.up_direction = up
                    client.camera.position = pos
                    client.camera.look_at = look

    def _render(self, d: DroneLive) -> np.ndarray:
        from studio.views import CameraRenderer, Ellipsoid, render_view

        if self._renderer is None:
            self._renderer = CameraRenderer(self.intrinsics, VIEW_WIDTH_PX)
        with self.lock:
            actors = dict(self.live.actors)
            others = [(o.name, o.x) for o in self.live.drones.values() if o.name != d.name and o.x is not None]
            framing = dict(d.framing)
        bodies = [Ellipsoid(p, np.asarray(self._subject_radii(n)), ACTOR_COLORS[k % len(ACTOR_COLORS)], n)
                  for k, (n, p) in enumerate(actors.items())]
        drones = [Ellipsoid(np.asarray(x[:3]), np.full(3, 0.4), self._color(n), n) for n, x in others]
        obstacles = [Ellipsoid(np.asarray(o.center), np.asarray(o.radii), OBSTACLE_COLOR)
                     for o in (self.shot.obstacles if self.shot is not None else [])]
        framed = [(s, actors[s], (g[0], g[1])) for s, g in framing.items() if g[3] > 0 and s in actors]
        return render_view(self._renderer, d.name, d.tick, d.t_s, d.x, bodies + drones + obstacles, framed,
                           labelled=drones).image

    def _on_picture_click(self, drone: str, event: Any) -> None:
        panel = self._panels.get(drone)
        hit = None if panel is None else picture.panel_hit(panel, event.ray_origin, event.ray_direction)
        if hit is None:
            return
        subject = self._gui[f"{drone}/subject"].value
        self.send(edits.framing_command(drone, subject, self._rid(), screen=(round(hit[0], 3), round(hit[1], 3))),
                  "framing", event.client)

    # ------------------------------------------------------------------ rails and gizmos (both modes)
    def _draw_rail(self, name: str, points: list, closed: bool, color: tuple[int, int, int], *, live: bool) -> None:
        scene = self.server.scene
        for k in [k for k in self._nodes if k.startswith(f"rail/{name}/")]:
            self._nodes.pop(k).remove()
        try:
            from vehicle.rail import Rail

            smooth = Rail(points, closed=closed).sample(100) if live or len(points) >= 2 else np.asarray(points)
        except (ValueError, TypeError):
            smooth = np.asarray(points, dtype=float)
        smooth = np.asarray(smooth, dtype=np.float32)
        if len(smooth) >= 2:
            seg = np.stack([smooth[:-1], smooth[1:]], axis=1)
            self._nodes[f"rail/{name}/line"] = scene.add_line_segments(f"/rails/{name}/line", seg, color, thickness=0.03)
        for k, p in enumerate(points):
            g = scene.add_transform_controls(f"/rails/{name}/p{k}", scale=0.6, disable_rotations=True,
                                             position=tuple(float(c) for c in p), visible=not (live and self._follow))
            g.on_update(lambda e, name=name, k=k, live=live: self._on_rail_gizmo(name, k, e, live))
            self._nodes[f"rail/{name}/p{k}"] = g

    def _show_gizmos(self) -> None:
        """While a page looks through a camera its clicks frame: the rail gizmos are hidden (they would grab the
        clicks), and so are the body and frustum of the drone looked through (the viewer sits inside them)."""
        visible = not self._follow
        inside = set(self._follow.values())
        for key, node in list(self._nodes.items()):
            if key.startswith("rail/") and not key.endswith("/line"):
                node.visible = visible
            elif key.startswith(("drone/", "frustum/")):
                node.visible = key.split("/", 1)[1] not in inside

    def _on_rail_gizmo(self, name: str, k: int, event: Any, live: bool) -> None:
        if event.phase == "start":
            self._dragging.add(name)
            self._selected_point[name] = k
            return
        if event.phase != "end":
            return
        self._dragging.discard(name)
        position = tuple(float(c) for c in event.target.position)
        if live:
            with self.lock:
                rail = list(self.live.drone(name).rail)
            if k < len(rail) and np.allclose(rail[k], position, atol=1e-3):
                return   # grabbed and let go: nothing moved
            try:
                pts = edits.move_point(rail, k, position)
            except edits.DirectorError as exc:
                self._say(event.client, str(exc))
                return
            self.send_rail(name, pts, event.client)
        else:
            drafts.move_rail_point(self.draft, name, k, position)
            self._build_scene()

    # ------------------------------------------------------------------ the draft's scene
    def _draw_draft(self) -> None:
        scene = self.server.scene
        intrinsics = intrinsics_of(self.draft.base.camera)
        for d in self.draft.drones:
            color = self._color(d.name)
            self._draw_rail(d.name, d.rail, d.closed, color, live=False)
            self._draft_gizmo(f"/draft/{d.name}/start", d.start, lambda p, name=d.name: drafts.move_start(self.draft, name, p))
            self._mode_nodes.append(scene.add_icosphere(f"/draft/{d.name}/start/body", radius=0.25, color=color))
            self._mode_nodes.append(scene.add_label(f"/draft/{d.name}/start/label", d.name, position=(0, 0, 0.4)))
            try:
                panel = picture.camera_panel(drafts.start_state(d), intrinsics, PANEL_DEPTH_M)
                seen = self._draft_picture(d, intrinsics)
            except (edits.DirectorError, KeyError, ValueError) as exc:
                log.debug("no picture of %s: %s", d.name, exc)
                continue
            img = scene.add_image(f"/draft/{d.name}/picture", seen, render_width=panel.width_m,
                                  render_height=panel.height_m, position=panel.position, wxyz=panel.wxyz, format="jpeg")
            img.on_click(lambda e, name=d.name, panel=panel: self._on_draft_picture_click(name, panel, e))
            self._mode_nodes.append(img)
        for k, s in enumerate(self.draft.subjects):
            color = _rgb(ACTOR_COLORS[k % len(ACTOR_COLORS)])
            pts = np.asarray([w[1:] for w in s.path], dtype=np.float32)
            if len(pts) >= 2:
                self._mode_nodes.append(scene.add_line_segments(f"/draft/actors/{s.name}/path",
                                                                np.stack([pts[:-1], pts[1:]], axis=1), color,
                                                                thickness=0.03))
            for j, w in enumerate(s.path):
                self._draft_gizmo(f"/draft/actors/{s.name}/w{j}", w[1:],
                                  lambda p, name=s.name, j=j: drafts.move_waypoint(self.draft, name, j, p))
                self._mode_nodes.append(scene.add_icosphere(f"/draft/actors/{s.name}/w{j}/body", radius=1.0,
                                                            color=color, scale=tuple(s.radii), opacity=0.5 if j else 0.8))
            self._mode_nodes.append(scene.add_label(f"/draft/actors/{s.name}/label", s.name,
                                                    position=tuple(float(c) for c in s.path[0][1:])))
        self._draw_obstacles(self.draft.obstacles)
        for k in range(len(self.draft.obstacles)):
            self._draft_gizmo(f"/draft/obstacles/{k}", self.draft.obstacles[k].center,
                              lambda p, k=k: drafts.move_obstacle(self.draft, k, p))

    def _draft_gizmo(self, path: str, position, moved: Callable[[list[float]], None]) -> None:
        """A gizmo on a point of the draft: where it is let go, ``moved(new position)`` and the scene drawn again."""
        g = self.server.scene.add_transform_controls(path, scale=0.5, disable_rotations=True,
                                                     position=tuple(float(c) for c in position))

        def on_update(e: Any) -> None:
            if e.phase == "end":
                moved([float(c) for c in e.target.position])
                self._build_scene()
        g.on_update(on_update)
        self._mode_nodes.append(g)


def serve(session: ZenohSession | None, shot: Shot | None, *, host: str, port: int, out_dir: Path,
          stop_event: threading.Event, on_ready=None, mode: str | None = None) -> None:
    """Serve the studio until `stop_event` is set (blocking)."""
    with Director(session, shot, host=host, port=port, out_dir=out_dir, mode=mode) as director:
        if on_ready is not None:
            on_ready(director)
        while not stop_event.wait(0.2):
            pass


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``skyrail director [SHOT] [--host H] [--port P] [--out DIR] [--author]`` and the Zenoh flags.

    With ``--secure DIR`` the studio presents the operator's certificate (``--identity`` names another);
    a secured router takes commands only on the shot's own keys, so name the SHOT there.
    """
    parser.add_argument("shot", nargs="?", default=None,
                        help="shot file or shipped shot name: the shot flying (its rails, actors, cameras) and the draft")
    parser.add_argument("--host", default=DEFAULT_HOST, help=f"address to bind (default {DEFAULT_HOST}: this machine only)")
    parser.add_argument("--port", type=port, default=DEFAULT_PORT, help=f"HTTP port (default {DEFAULT_PORT})")
    parser.add_argument("--out", default="skyrail-director", help="where saved shots and flown reports go by default")
    parser.add_argument("--author", action="store_true", help="open in the author mode (default: live)")
    add_zenoh_arguments(parser, identity="operator")   # in a secured studio the director is the operator
    return parser


def zenoh_asked(args: argparse.Namespace) -> bool:
    """Whether any Zenoh flag was given (an author mode with none needs no router)."""
    return any(getattr(args, k, None) is not None for k in ("mode", "connect", "listen", "config", "secure"))


def run(args: argparse.Namespace, *, stop: threading.Event | None = None) -> int:
    """The CLI: serve until ctrl-C/SIGTERM; 0 on a clean stop, 2 on bad input, 1 if it cannot listen or reach Zenoh.

    ``--author`` with no Zenoh flag opens no session: a shot is authored (and flown, in-process) with no router."""
    from studio.record import resolve_shot_arg, run_server_tool

    shot = resolve_shot_arg(args.shot)
    offline = args.author and not zenoh_asked(args)

    def ready(d: Director) -> str:
        alone = " (author mode on its own: no Zenoh session; --connect ENDPOINT to watch a live shot too)" if offline else ""
        return f"studio on {d.url} (open it in a browser){alone}; ctrl-C to stop"

    return run_server_tool("director", args, stop,
                           lambda session, stop, on_ready: serve(session, shot, host=args.host, port=args.port,
                                                                 out_dir=Path(args.out), stop_event=stop, on_ready=on_ready,
                                                                 mode="author" if args.author else None),
                           ready, offline=offline, hint=HOW_TO_GO_LIVE)
