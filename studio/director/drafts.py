"""Shot drafts, what the director's author mode edits, made of the shot schema's own parts.

A :class:`Draft` holds the actors, drones and obstacles as the schema's frozen Structs
(:class:`~protocol.shot.Subject`, :class:`~protocol.shot.Drone`, :class:`~protocol.shot.Obstacle`), each replaced
when edited, so every default is the schema's; its other settings are those of the shot it was opened from (or the
schema's). A draft is unchecked (it may have no drone yet): :func:`draft_shot` checks it with the shot loader, whose
one-line errors name the key, and :func:`draft_toml` writes the TOML that ``skyrail sim`` reads. Pure: no server.

The edits of a field (a drone's radius, a camera intrinsic, a vehicle limit, an obstacle's radii, a waypoint's time,
a framing goal, an event, ...) are checked by the shot loader as they are made (:func:`_edit`): an edit the loader
refuses raises DirectorError with the loader's own line and leaves the draft as it was.
"""

from __future__ import annotations

import math
import tomllib
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from dataclasses import replace as copy_draft
from typing import Any

import msgspec
import numpy as np
from msgspec.structs import replace

from protocol.shot import (
    Drone,
    Event,
    Framing,
    FramingChange,
    Obstacle,
    Shot,
    ShotError,
    Subject,
    loads_shot,
    shot_from_dict,
)
from protocol.shot_toml import dumps, shot_to_dict
from studio.director.edits import DirectorError, insert_point, move_point, remove_point, vec3
from vehicle.model import hover_state

__all__ = ["DRONE_FIELDS", "EVENT_COMMANDS", "SETTINGS", "Draft", "add_drone", "add_event", "add_obstacle", "add_rail_point",
           "add_subject", "add_waypoint", "draft_from_shot", "draft_shot", "draft_toml", "event_line", "move_obstacle",
           "move_rail_point", "move_start", "move_waypoint", "new_draft", "remove_drone", "remove_event", "remove_obstacle",
           "remove_rail_point", "remove_waypoint", "rename_drone", "rename_subject", "set_compiled", "set_drone", "set_goal",
           "set_obstacle", "set_setting", "set_setting_text", "set_subject", "set_waypoint_time", "setting_choices",
           "setting_text", "start_state"]

# what the page gives what it adds (the director's choices; the rest is the schema's defaults)
NEW_SHOT_NAME = "a new shot"
NEW_SHOT_DURATION_S = 10.0
NEW_ACTOR_RADII = (0.6, 0.6, 1.0)
NEW_ACTOR_WALK_M = 3.0             # along +x over the shot, 1.5 m beside the last one
NEW_CAMERA_DISTANCE_M = 5.0        # from the actor it frames, on a 4 m rail across its line of sight, 2 m up
NEW_CAMERA_TILT = -0.2
NEW_OBSTACLE_RADII = (0.5, 0.5, 1.0)


def _defaults() -> Shot:
    """A shot of the schema's defaults (unchecked: no drone), the settings of a draft made from nothing."""
    return Shot(name=NEW_SHOT_NAME, drones=[])


@dataclass
class Draft:
    """A shot being authored: what the page edits (name, duration, actors, drones, obstacles) and, in `base`, every other
    setting of the shot (dt, horizon, camera, events, vehicle, weights, solver, ...; its name, duration and lists are
    this draft's own fields instead)."""

    name: str = NEW_SHOT_NAME
    duration: float = NEW_SHOT_DURATION_S
    subjects: list[Subject] = field(default_factory=list)
    drones: list[Drone] = field(default_factory=list)
    obstacles: list[Obstacle] = field(default_factory=list)
    base: Shot = field(default_factory=_defaults)

    def unchecked(self) -> Shot:
        """The draft as a Shot, not yet checked (see :func:`draft_shot`)."""
        return replace(self.base, name=self.name, duration=float(self.duration), subjects=list(self.subjects),
                       drones=list(self.drones), obstacles=list(self.obstacles))

    def drone(self, name: str) -> tuple[int, Drone]:
        """(index, drone) of the drone called `name`; DirectorError if there is none."""
        for k, d in enumerate(self.drones):
            if d.name == name:
                return k, d
        raise DirectorError(f"the draft has no drone {name!r}")

    def subject(self, name: str) -> tuple[int, Subject]:
        """(index, actor) of the actor called `name`; DirectorError if there is none."""
        for k, s in enumerate(self.subjects):
            if s.name == name:
                return k, s
        raise DirectorError(f"the draft has no actor {name!r}")

    def goal(self, drone: str, subject: str) -> Framing | None:
        """`drone`'s framing goal of `subject` (None: it has none, or there is no such drone)."""
        d = next((x for x in self.drones if x.name == drone), None)
        return None if d is None else next((f for f in d.framing if f.subject == subject), None)


def new_draft(name: str = NEW_SHOT_NAME, duration_s: float = NEW_SHOT_DURATION_S) -> Draft:
    """An empty draft: no drones yet (a shot needs one before it is saved), the schema's settings."""
    return Draft(name=name, duration=float(duration_s))


def draft_from_shot(shot: Shot) -> Draft:
    """The draft of an opened shot (every setting kept)."""
    return Draft(name=shot.name, duration=float(shot.duration), subjects=list(shot.subjects), drones=list(shot.drones),
                 obstacles=list(shot.obstacles), base=shot)


def _unique(existing: Sequence[str], stem: str) -> str:
    k = 1
    while f"{stem}{k}" in existing:
        k += 1
    return f"{stem}{k}"


def add_subject(draft: Draft) -> str:
    """A new actor walking 3 m along +x over the shot, beside the others; returns its name."""
    names = [s.name for s in draft.subjects]
    name = _unique(names, "actor")
    y, half = 1.5 * len(names), NEW_ACTOR_WALK_M / 2
    draft.subjects.append(Subject(name=name, radii=NEW_ACTOR_RADII,
                                  path=[(0.0, -half, y, 1.0), (float(draft.duration), half, y, 1.0)]))
    return name


def add_drone(draft: Draft) -> str:
    """A new camera framing the first actor (one is added if there is none), on a 4 m rail 5 m from it; returns its name."""
    if not draft.subjects:
        add_subject(draft)
    subject = draft.subjects[0]
    sx, sy = float(subject.path[0][1]), float(subject.path[0][2])
    names = [d.name for d in draft.drones]
    name = _unique(names, "cam")
    angle = -math.pi / 2 + len(names) * math.pi / 3   # the first looks from -y, the next 60 degrees round
    r = NEW_CAMERA_DISTANCE_M
    cx, cy = sx + r * math.cos(angle), sy + r * math.sin(angle)
    tx, ty = -math.sin(angle), math.cos(angle)          # the rail runs across the line of sight
    draft.drones.append(Drone(name=name, start=(round(cx, 3), round(cy, 3), 2.0),
                              yaw=round(math.atan2(sy - cy, sx - cx), 4), gimbal_tilt=NEW_CAMERA_TILT,
                              rail=[(round(cx - 2 * tx, 3), round(cy - 2 * ty, 3), 2.0),
                                    (round(cx + 2 * tx, 3), round(cy + 2 * ty, 3), 2.0)],
                              framing=[Framing(subject=subject.name, distance=r)]))
    return name


def add_obstacle(draft: Draft, center: Sequence[float] = (0.0, 4.0, 1.0)) -> int:
    """A static obstacle (a 1 m ellipsoid) at `center`; returns its index."""
    draft.obstacles.append(Obstacle(center=vec3(center), radii=NEW_OBSTACLE_RADII))
    return len(draft.obstacles) - 1


def remove_drone(draft: Draft, name: str) -> None:
    """The draft without drone `name` (and without its events)."""
    k, _ = draft.drone(name)
    del draft.drones[k]
    draft.base = replace(draft.base, events=[e for e in draft.base.events if e.drone != name])


# --------------------------------------------------------------------------- edits of a field, checked by the loader
def _loaded(draft: Draft, first: str) -> Shot | str:
    """The draft as the shot loader reads it, or the loader's line on it, the edited top-level key `first` read first
    (the loader says the first problem it meets; ``drones`` last, so that a draft with no drone yet has the rest checked)."""
    data = shot_to_dict(draft.unchecked())
    order = [first, *(k for k in data if k not in (first, "drones")), "drones"]
    try:
        return shot_from_dict({k: data[k] for k in order if k in data}, source="the draft")
    except ShotError as exc:
        return str(exc)


def _edit(draft: Draft, key: str, change: Callable[[Draft], None]) -> Shot | None:
    """`change` made to a copy of the draft, kept unless the shot loader finds a problem the draft did not have before
    (DirectorError with the loader's line; the draft unchanged). `key`: the top-level key of the shot it edits.
    Returns the edited draft as loaded (None: it does not load yet, for a problem it had before)."""
    edited = copy_draft(draft, subjects=list(draft.subjects), drones=list(draft.drones), obstacles=list(draft.obstacles))
    change(edited)
    after = _loaded(edited, key)
    if isinstance(after, str) and after != _loaded(draft, key):
        raise DirectorError(after)
    for f in fields(Draft):
        setattr(draft, f.name, getattr(edited, f.name))
    return None if isinstance(after, str) else after


def _set_item(draft: Draft, key: str, k: int, item: Any) -> Shot | None:
    """Item `k` of the draft's `key` list (``drones``, ``subjects``, ``obstacles``) replaced by `item`, as :func:`_edit`."""
    def change(e: Draft) -> None:
        getattr(e, key)[k] = item
    return _edit(draft, key, change)


def _index(items: Sequence[Any], index: int, what: str) -> int:
    if not 0 <= index < len(items):
        raise DirectorError(f"the draft has no {what} {index} (it has {len(items)})")
    return index


def set_goal(draft: Draft, drone: str, subject: str, *, screen: Sequence[float] | None = None,
             distance: float | None = None, weight: float | None = None) -> Framing:
    """Change (or add, the schema's defaults for the rest) `drone`'s framing goal of `subject`: only the given fields;
    returns the goal. Checked by the loader (a screen outside the picture, a distance not above 0, ...)."""
    k, d = draft.drone(drone)
    draft.subject(subject)
    old = draft.goal(drone, subject)
    goal = old if old is not None else Framing(subject=subject)
    if screen is not None:
        goal = replace(goal, screen=(float(screen[0]), float(screen[1])))
    if distance is not None:
        goal = replace(goal, distance=float(distance))
    if weight is not None:
        goal = replace(goal, weight=float(weight))
    framing = [goal if f is old else f for f in d.framing] if old is not None else [*d.framing, goal]
    _set_item(draft, "drones", k, replace(d, framing=framing))
    return goal


DRONE_FIELDS = ("radius", "yaw", "gimbal_tilt", "speed", "closed")
"""A drone's fields edited as values (its start, rail and framing are edited by dragging and clicking)."""


def set_drone(draft: Draft, name: str, **values: Any) -> Drone:
    """Drone `name` with the given fields (of :data:`DRONE_FIELDS`: radius m, yaw rad, gimbal_tilt rad, speed, closed
    rail) set, checked by the loader; returns it."""
    k, d = draft.drone(name)
    bad = [f for f in values if f not in DRONE_FIELDS]
    if bad:
        raise DirectorError(f"a drone's {bad[0]!r} is not one of its values ({', '.join(DRONE_FIELDS)})")
    new = replace(d, **values)
    shot = _set_item(draft, "drones", k, new)
    if shot is not None:                       # as the loader reads it (a radius of 1 is 1.0)
        draft.drones[k] = shot.drones[k]
    return draft.drones[k]


def set_subject(draft: Draft, name: str, *, radii: Sequence[float]) -> Subject:
    """Actor `name` with its collision ellipsoid's semi-axes `radii` (m), checked by the loader; returns it."""
    k, s = draft.subject(name)
    new = replace(s, radii=tuple(float(r) for r in radii))
    _set_item(draft, "subjects", k, new)
    return draft.subjects[k]


def set_waypoint_time(draft: Draft, subject: str, index: int, t_s: float) -> None:
    """Waypoint `index` of the actor's path at time `t_s` (its place kept), checked by the loader (times increase)."""
    k, s = draft.subject(subject)
    path = list(s.path)
    j = _index(path, index, f"waypoint of {subject!r} numbered")
    path[j] = (float(t_s), *path[j][1:])
    _set_item(draft, "subjects", k, replace(s, path=path))


def rename_drone(draft: Draft, name: str, new: str) -> None:
    """Drone `name` called `new` (its events follow it), checked by the loader (a key name, not another's)."""
    k, d = draft.drone(name)

    def change(e: Draft) -> None:
        e.drones[k] = replace(d, name=new)
        e.base = replace(e.base, events=[replace(v, drone=new) if v.drone == name else v for v in e.base.events])
    _edit(draft, "drones", change)


def rename_subject(draft: Draft, name: str, new: str) -> None:
    """Actor `name` called `new` (the goals and events that frame it follow), checked by the loader."""
    k, s = draft.subject(name)

    def renamed(framing: Any) -> Any:
        return None if framing is None else [replace(f, subject=new) if f.subject == name else f for f in framing]

    def change(e: Draft) -> None:
        e.subjects[k] = replace(s, name=new)
        e.drones = [replace(d, framing=renamed(d.framing)) for d in e.drones]
        e.base = replace(e.base, events=[replace(v, framing=renamed(v.framing)) for v in e.base.events])
    _edit(draft, "subjects", change)


def add_waypoint(draft: Draft, subject: str) -> int:
    """A waypoint after the actor's last: a second on and, walking on as it walked last (or 1 m along +x), a step
    further; checked by the loader; returns its index."""
    k, s = draft.subject(subject)
    last = np.asarray(s.path[-1], dtype=float)
    step = last - np.asarray(s.path[-2], dtype=float) if len(s.path) >= 2 else np.array([1.0, 1.0, 0.0, 0.0])
    step = step / step[0] if step[0] > 0 else np.array([1.0, 1.0, 0.0, 0.0])
    new = tuple(round(float(c), 3) for c in last + step)
    _set_item(draft, "subjects", k, replace(s, path=[*s.path, new]))
    return len(s.path)


def remove_waypoint(draft: Draft, subject: str, index: int) -> None:
    """The actor's path without waypoint `index` (a path keeps one), checked by the loader."""
    k, s = draft.subject(subject)
    j = _index(s.path, index, f"waypoint of {subject!r} numbered")
    if len(s.path) == 1:
        raise DirectorError("an actor's path keeps at least one waypoint")
    _set_item(draft, "subjects", k, replace(s, path=[w for i, w in enumerate(s.path) if i != j]))


def set_obstacle(draft: Draft, index: int, *, radii: Sequence[float]) -> Obstacle:
    """Obstacle `index` with the semi-axes `radii` (m), checked by the loader; returns it."""
    k = _index(draft.obstacles, index, "obstacle")
    new = replace(draft.obstacles[k], radii=tuple(float(r) for r in radii))
    _set_item(draft, "obstacles", k, new)
    return draft.obstacles[k]


def remove_obstacle(draft: Draft, index: int) -> None:
    del draft.obstacles[_index(draft.obstacles, index, "obstacle")]


_TABLES = ("camera", "vehicle", "weights", "options", "solver", "cut")
SETTINGS: dict[str, tuple[str, ...]] = {"": ("dt", "horizon", "bounds"),
                                        **{t: tuple(typing.get_type_hints(Shot)[t].__struct_fields__) for t in _TABLES}}
"""The shot's settings edited as values: its own (table ""), and each of its tables' fields."""


def setting_choices(table: str, name: str) -> tuple[str, ...] | None:
    """The values a setting may take when they are a few words (``options.coordination``), else None."""
    if not table:
        return None
    hint = typing.get_type_hints(typing.get_type_hints(Shot)[table])[name]
    return tuple(typing.get_args(hint)) if typing.get_origin(hint) is typing.Literal else None


def set_setting(draft: Draft, table: str, name: str, value: Any) -> Any:
    """A setting of the shot (``dt``, ``horizon``, ``bounds``: `table` ""), or of one of its tables (``camera.fx``,
    ``vehicle.max_speed``, ``weights.input``, ``options.coordination``, ``solver.qp_tol``, ``cut.min_hold_s``, ...),
    checked by the loader as the file's value would be; returns it as the loader reads it."""
    if table not in SETTINGS or name not in SETTINGS[table]:
        raise DirectorError(f"the shot has no setting {f'{table}.{name}' if table else name!r}")
    value = list(value) if isinstance(value, tuple) else value

    def change(e: Draft) -> None:
        e.base = replace(e.base, **({table: replace(getattr(e.base, table), **{name: value})} if table else {name: value}))
    shot = _edit(draft, table or name, change)
    if shot is not None:   # as the loader reads it (a list of numbers a tuple, 856.0 px refused, 500 px 500.0)
        draft.base = replace(draft.base, **({table: getattr(shot, table)} if table else {name: getattr(shot, name)}))
    return getattr(getattr(draft.base, table), name) if table else getattr(draft.base, name)


def add_rail_point(draft: Draft, drone: str, after: int | None = None) -> int:
    """A point added to the drone's rail after point `after` (default: its last; half-way to the next one, or one
    segment on past the last), checked by the loader; returns its index."""
    k, d = draft.drone(drone)
    index = len(d.rail) - 1 if after is None else after
    rail = insert_point(d.rail, index)
    _set_item(draft, "drones", k, replace(d, rail=rail))
    return index + 1


def remove_rail_point(draft: Draft, drone: str, index: int) -> None:
    """The drone's rail without point `index` (a rail keeps 2 points, a closed one 3), checked by the loader."""
    k, d = draft.drone(drone)
    rail = remove_point(d.rail, index, d.closed)
    _set_item(draft, "drones", k, replace(d, rail=rail))


def setting_text(draft: Draft, table: str, name: str) -> str:
    """A setting as the shot file writes its value (``537.3``, ``[1.0, 5.0, ...]``, ``true``, ``"priority"``; "" for none)."""
    value = getattr(getattr(draft.base, table), name) if table else getattr(draft.base, name)
    if value is None:
        return ""
    if isinstance(value, msgspec.Struct):   # [bounds]: an inline table
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in msgspec.to_builtins(value).items()) + " }"
    return _toml_value(value)


def _toml_value(value: Any) -> str:
    return dumps({"v": value}).split(" = ", 1)[1].strip()


def set_setting_text(draft: Draft, table: str, name: str, text: str) -> Any:
    """A setting from its value as a shot file holds it (TOML: ``500``, ``[1, 2, 3, 4, 5, 6]``, ``true``,
    ``{ min = [-5, -5, 0.3], max = [5, 5, 4] }``; a word of ``setting_choices`` or a ``solver.cache_dir`` bare; "" for
    none: no cache folder, the default flight volume), then as :func:`set_setting`."""
    text = text.strip()
    if name == "cache_dir" or setting_choices(table, name) is not None:
        value: Any = text.strip('"') or None
    elif name == "bounds" and not text:
        value = None
    else:
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            raise DirectorError(f"{f'{table}.{name}' if table else name}: not a value a shot file holds: {text!r}") from None
    return set_setting(draft, table, name, value)


# --------------------------------------------------------------------------- events
EVENT_COMMANDS = ("land", "framing", "rail back")
"""What an event the page adds does: land; frame a subject (at a screen target, from a distance); fly the drone's
rail back the other way (from the time it is sent)."""


def add_event(draft: Draft, at_s: float, drone: str, command: str, *, subject: str | None = None,
              screen: Sequence[float] | None = None, distance: float | None = None) -> int:
    """An event at `at_s` s sending `drone` a command (of :data:`EVENT_COMMANDS`; ``framing``: `subject` framed at
    `screen` from `distance` m, those given), checked by the loader; returns its index (events are kept by time)."""
    _, d = draft.drone(drone)
    if command == "land":
        event = Event(at=float(at_s), drone=drone, land=True)
    elif command == "framing":
        if subject is None:
            raise DirectorError("a framing event needs the subject it frames")
        change = FramingChange(subject=subject, screen=None if screen is None else (float(screen[0]), float(screen[1])),
                               distance=None if distance is None else float(distance))
        event = Event(at=float(at_s), drone=drone, framing=[change])
    elif command == "rail back":
        event = Event(at=float(at_s), drone=drone, rail=list(reversed(d.rail)), closed=d.closed)
    else:
        raise DirectorError(f"an event's command is one of {', '.join(EVENT_COMMANDS)}, got {command!r}")
    events = sorted([*draft.base.events, event], key=lambda e: e.at)
    index = max(k for k, e in enumerate(events) if e is event)

    def edit(e: Draft) -> None:
        e.base = replace(e.base, events=events)
    _edit(draft, "events", edit)
    return index


def remove_event(draft: Draft, index: int) -> None:
    events = list(draft.base.events)
    del events[_index(events, index, "event")]
    draft.base = replace(draft.base, events=events)


def event_line(event: Event) -> str:
    """One line saying what an event does."""
    what = []
    if event.rail is not None:
        what.append(f"rail of {len(event.rail)} points{' (closed)' if event.closed else ''}")
    for f in event.framing or []:
        parts = [f"screen {list(f.screen)}" if f.screen is not None else "",
                 f"distance {f.distance:g} m" if f.distance is not None else "",
                 f"weight {f.weight:g}" if f.weight is not None else ""]
        what.append(f"frame {f.subject} " + ", ".join(p for p in parts if p))
    if event.land:
        what.append("land")
    return f"{event.at:g} s {event.drone}: " + "; ".join(what)


def set_compiled(draft: Draft, compiled: bool) -> None:
    """Whether the draft's solver is CasADi's generated C built with gcc (``[solver] compiled``)."""
    draft.base = replace(draft.base, solver=replace(draft.base.solver, compiled=bool(compiled)))


# --------------------------------------------------------------------------- a gizmo let go on a point of the draft
def move_start(draft: Draft, drone: str, position: Sequence[float]) -> None:
    k, d = draft.drone(drone)
    draft.drones[k] = replace(d, start=vec3(position))


def move_rail_point(draft: Draft, drone: str, index: int, position: Sequence[float]) -> None:
    k, d = draft.drone(drone)
    draft.drones[k] = replace(d, rail=move_point(d.rail, index, position))


def move_waypoint(draft: Draft, subject: str, index: int, position: Sequence[float]) -> None:
    """Waypoint `index` of the actor's path moved to `position` (its time kept)."""
    k, s = draft.subject(subject)
    path = list(s.path)
    path[index] = (path[index][0], *vec3(position))
    draft.subjects[k] = replace(s, path=path)


def move_obstacle(draft: Draft, index: int, position: Sequence[float]) -> None:
    draft.obstacles[index] = replace(draft.obstacles[index], center=vec3(position))


# --------------------------------------------------------------------------- checked and written
def start_state(drone: Drone) -> np.ndarray:
    """The state a draft drone starts the shot in (hovering at its start, its yaw and gimbal tilt): what its camera sees first."""
    return hover_state(vec3(drone.start), float(drone.yaw), float(drone.gimbal_tilt))


def _written(shot: Shot) -> dict:
    """The dict form of a shot as a file holds it: its empty lists left out."""
    return {k: v for k, v in shot_to_dict(shot).items() if not (isinstance(v, list) and not v)}


def draft_shot(draft: Draft) -> Shot:
    """The draft as a checked Shot; DirectorError with the shot loader's line (key and what is wrong)."""
    if not draft.drones:
        raise DirectorError("a shot needs at least one drone: add one")
    try:
        return shot_from_dict(shot_to_dict(draft.unchecked()), source="the draft")
    except ShotError as exc:
        raise DirectorError(str(exc)) from None


def draft_toml(draft: Draft) -> str:
    """The draft as shot-file TOML, checked first (what is written always loads)."""
    shot = draft_shot(draft)
    text = dumps(_written(shot))
    if loads_shot(text, source="the written draft") != shot:
        raise DirectorError("the draft does not survive being written as TOML")  # a bug, not the user's
    return text
