"""The author mode's panel of values: every field of the draft's shot as an input, a thin shell over the draft's edits.

Per drone (the author panel's Drone dropdown): its name, radius, yaw, gimbal tilt, progress speed, closed rail, a rail
point added or removed, the screen target of the goal of the actor it frames; per actor: its name, radii and each
waypoint's time (a waypoint added or removed); per obstacle: its radii; the events (time, drone, command: add and
remove); and every setting of the shot (dt, horizon, the flight volume, camera intrinsics, vehicle limits, weights,
options, solver, cut) as the shot file writes its value. Each edit is :mod:`studio.director.drafts`' own, checked by
the shot loader: one it refuses is said in the page with the loader's line, its input shows the draft's value again,
and the draft stays as it was.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from studio.director import drafts
from studio.director.edits import DirectorError
from studio.director.page import Page

__all__ = ["FieldsPanel"]


class _Author(Protocol):
    page: Page
    draft: drafts.Draft
    _gui: dict[str, Any]

    def edited(self, text: str | None = None) -> None: ...


def _set_options(handle: Any, names: Sequence[str]) -> None:
    names = tuple(names) or ("-",)
    if tuple(handle.options) != names:
        keep = handle.value if handle.value in names else names[0]
        handle.options = names
        handle.value = keep


def _follow(handle: Any, names: Sequence[str], value: str) -> None:
    """A dropdown's choices, `value` chosen (a drone or actor renamed, a waypoint added)."""
    handle.options = tuple(names)
    handle.value = value


class FieldsPanel:
    """The inputs of every field of the author mode's draft; :meth:`show` sets them to the draft's values."""

    def __init__(self, author: _Author) -> None:
        self.author = author
        self._shown: list[Callable[[], None]] = []

    @property
    def draft(self) -> drafts.Draft:
        return self.author.draft

    def show(self) -> None:
        """Every input to the draft's value (the draft changed: opened, edited, a drone or actor chosen)."""
        for show in self._shown:
            try:
                show()
            except (DirectorError, IndexError, KeyError, ValueError):   # nothing of that kind in the draft (yet)
                pass

    def _bind(self, handle: Any, apply: Callable[[Any], str], show: Callable[[], None]) -> None:
        """A user's change of `handle` made by `apply(value)` (its line of the last edit); refused: said, shown back."""
        self._shown.append(show)

        @handle.on_update
        def _(e: Any) -> None:
            if e.client is None:   # set from here (show), not by the user
                return
            try:
                text = apply(handle.value)
            except DirectorError as exc:
                self.author.page.say(e.client, str(exc))
                self.show()
                return
            self.author.edited(text)

    def _button(self, handle: Any, apply: Callable[[], str]) -> None:
        @handle.on_click
        def _(e: Any) -> None:
            try:
                text = apply()
            except DirectorError as exc:
                self.author.page.say(e.client, str(exc))
                return
            self.author.edited(text)

    def _name(self, box: Any, chosen: Any, rename: Callable[[drafts.Draft, str, str], None],
              names: Callable[[], list[str]]) -> None:
        """`box` holds the name of what the dropdown `chosen` picks; a name typed there renames it (`rename`)."""
        def show() -> None:
            if chosen.value in names():
                box.value = chosen.value

        def apply(v: Any) -> str:
            old, new = chosen.value, str(v).strip()
            rename(self.draft, old, new)
            _follow(chosen, names(), new)
            return f"{old} renamed {new}"
        self._bind(box, apply, show)

    # ------------------------------------------------------------------ building
    def build(self, gui: Any) -> None:
        self._drone(gui)
        with gui.add_folder("Actors and obstacles", expand_by_default=False):
            self._actor(gui)
            self._obstacle(gui)
        with gui.add_folder("Events", expand_by_default=False):
            self._events(gui)
        with gui.add_folder("Settings", expand_by_default=False):
            self._settings(gui)
        self.show()

    def _drone(self, gui: Any) -> None:
        drone, subject = self.author._gui["drone"], self.author._gui["subject"]

        def selected() -> drafts.Drone:
            return self.draft.drone(drone.value)[1]

        self._name(gui.add_text("Drone name", "", hint="its events follow it"), drone, drafts.rename_drone,
                   lambda: [d.name for d in self.draft.drones])
        screen = gui.add_vector2("Goal screen", (0.5, 0.5), step=0.01,
                                 hint="where the actor it frames sits in its picture (fractions of width, height); or drag "
                                      "the marker on its picture, or click there")

        def show_screen() -> None:
            goal = self.draft.goal(drone.value, subject.value)
            if goal is not None:
                screen.value = tuple(float(c) for c in goal.screen)

        def set_screen(v: Any) -> str:
            goal = drafts.set_goal(self.draft, drone.value, subject.value, screen=(float(v[0]), float(v[1])))
            return f"{drone.value} frames {subject.value} at {list(goal.screen)}"
        self._bind(screen, set_screen, show_screen)

        labels = {"radius": ("Radius m", "its collision sphere: two drones keep r_i + r_j apart"),
                  "yaw": ("Yaw rad", "its heading at the start"), "gimbal_tilt": ("Gimbal tilt rad", "at the start"),
                  "speed": ("Speed", "progress reward along its rail (0: the actors drive it)")}
        for name, (label, hint) in labels.items():
            handle = gui.add_number(label, 0.0, step=0.01, hint=hint)

            def show(handle: Any = handle, name: str = name) -> None:
                handle.value = float(getattr(selected(), name))

            def apply(v: Any, name: str = name) -> str:
                drafts.set_drone(self.draft, drone.value, **{name: float(v)})
                return f"{drone.value}: {name} {float(v):g}"
            self._bind(handle, apply, show)
        closed = gui.add_checkbox("Closed rail", False, hint="the rail is a loop (an orbit): at least 3 points")

        def show_closed() -> None:
            closed.value = bool(selected().closed)
        def set_closed(v: Any) -> str:
            drafts.set_drone(self.draft, drone.value, closed=bool(v))
            return f"{drone.value}: closed {bool(v)}"
        self._bind(closed, set_closed, show_closed)
        add_point, remove_point = gui.add_button("Add rail point"), gui.add_button("Remove last rail point")
        self._button(add_point, lambda: f"{drone.value}: rail point {drafts.add_rail_point(self.draft, drone.value)} added")

        def remove_last() -> str:
            drafts.remove_rail_point(self.draft, drone.value, len(selected().rail) - 1)
            return f"{drone.value}: its last rail point removed"
        self._button(remove_point, remove_last)
        for handle in (drone, subject):
            handle.on_update(lambda _e: self.show())

    def _actor(self, gui: Any) -> None:
        actor = gui.add_dropdown("Actor", ("-",))
        called = gui.add_text("Actor name", "", hint="the goals and events that frame it follow")
        radii = gui.add_vector3("Actor radii m", (0.8, 0.8, 1.2), step=0.01, hint="its collision ellipsoid's semi-axes")
        waypoint = gui.add_dropdown("Waypoint", ("0",))
        time_s = gui.add_number("Waypoint time s", 0.0, step=0.01, hint="when the actor is at that waypoint")
        self._shown.append(lambda: _set_options(actor, [s.name for s in self.draft.subjects]))

        def subject() -> drafts.Subject:
            return self.draft.subject(actor.value)[1]

        self._name(called, actor, drafts.rename_subject, lambda: [s.name for s in self.draft.subjects])

        def show_radii() -> None:
            radii.value = tuple(float(r) for r in subject().radii)

        def set_radii(v: Any) -> str:
            drafts.set_subject(self.draft, actor.value, radii=[float(c) for c in v])
            return f"{actor.value}: radii {[float(c) for c in v]}"
        self._bind(radii, set_radii, show_radii)
        self._shown.append(lambda: _set_options(waypoint, [str(k) for k in range(len(subject().path))]))

        def show_time() -> None:
            time_s.value = float(subject().path[int(waypoint.value)][0])

        def set_time(v: Any) -> str:
            drafts.set_waypoint_time(self.draft, actor.value, int(waypoint.value), float(v))
            return f"{actor.value}: waypoint {waypoint.value} at {float(v):g} s"
        self._bind(time_s, set_time, show_time)
        add, remove = gui.add_button("Add waypoint"), gui.add_button("Remove waypoint")

        def add_it() -> str:
            k = drafts.add_waypoint(self.draft, actor.value)
            _follow(waypoint, [str(j) for j in range(len(subject().path))], str(k))
            return f"{actor.value}: waypoint {k} added"

        def remove_it() -> str:
            drafts.remove_waypoint(self.draft, actor.value, int(waypoint.value))
            return f"{actor.value}: waypoint {waypoint.value} removed"
        self._button(add, add_it)
        self._button(remove, remove_it)
        for handle in (actor, waypoint):
            handle.on_update(lambda _e: self.show())

    def _obstacle(self, gui: Any) -> None:
        obstacle = gui.add_dropdown("Obstacle", ("-",))
        radii = gui.add_vector3("Obstacle radii m", (0.5, 0.5, 1.0), step=0.01, hint="its ellipsoid's semi-axes")
        remove = gui.add_button("Remove obstacle")
        self._shown.append(lambda: _set_options(obstacle, [str(k) for k in range(len(self.draft.obstacles))]))

        def show_radii() -> None:
            radii.value = tuple(float(r) for r in self.draft.obstacles[int(obstacle.value)].radii)

        def set_radii(v: Any) -> str:
            drafts.set_obstacle(self.draft, _number(obstacle.value, "obstacle"), radii=[float(c) for c in v])
            return f"obstacle {obstacle.value}: radii {[float(c) for c in v]}"
        self._bind(radii, set_radii, show_radii)

        def remove_it() -> str:
            drafts.remove_obstacle(self.draft, _number(obstacle.value, "obstacle"))
            return f"removed obstacle {obstacle.value}"
        self._button(remove, remove_it)
        obstacle.on_update(lambda _e: self.show())

    def _events(self, gui: Any) -> None:
        listed = gui.add_markdown("")
        at = gui.add_number("Event time s", 1.0, step=0.01)
        drone = gui.add_dropdown("Event drone", ("-",))
        command = gui.add_dropdown("Event command", drafts.EVENT_COMMANDS,
                                   hint="land; frame an actor (the two below); fly its rail back the other way")
        subject = gui.add_dropdown("Event frames", ("-",))
        screen = gui.add_vector2("Event screen", (0.5, 0.5), step=0.01)
        distance = gui.add_number("Event distance m", 4.0, step=0.1)
        add = gui.add_button("Add event")
        which = gui.add_dropdown("Event", ("-",))
        remove = gui.add_button("Remove event")

        def show_list() -> None:
            events = self.draft.base.events
            listed.content = "\n".join(f"- event {k}: {drafts.event_line(e)}" for k, e in enumerate(events)) or "no events"
            _set_options(which, [str(k) for k in range(len(events))])
            _set_options(drone, [d.name for d in self.draft.drones])
            _set_options(subject, [s.name for s in self.draft.subjects])
        self._shown.append(show_list)

        def add_it() -> str:
            framing = command.value == "framing"
            k = drafts.add_event(self.draft, float(at.value), drone.value, command.value,
                                 subject=subject.value if framing else None,
                                 screen=tuple(float(c) for c in screen.value) if framing else None,
                                 distance=float(distance.value) if framing else None)
            return f"event {k}: {drafts.event_line(self.draft.base.events[k])}"
        self._button(add, add_it)

        def remove_it() -> str:
            drafts.remove_event(self.draft, _number(which.value, "event"))
            return f"removed event {which.value}"
        self._button(remove, remove_it)

    def _settings(self, gui: Any) -> None:
        for table, names in drafts.SETTINGS.items():
            with gui.add_folder(table or "shot", expand_by_default=False):
                for name in names:
                    label = f"{table}.{name}" if table else name
                    choices = drafts.setting_choices(table, name)
                    handle = (gui.add_dropdown(label, choices) if choices is not None
                              else gui.add_text(label, "", hint="as the shot file writes it"))

                    def show(handle: Any = handle, table: str = table, name: str = name) -> None:
                        handle.value = drafts.setting_text(self.draft, table, name).strip('"')

                    def apply(v: Any, table: str = table, name: str = name, label: str = label) -> str:
                        drafts.set_setting_text(self.draft, table, name, str(v))
                        return f"{label} = {drafts.setting_text(self.draft, table, name)}"
                    self._bind(handle, apply, show)


def _number(value: str, what: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise DirectorError(f"the draft has no {what} to change") from None
