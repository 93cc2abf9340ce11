"""Shot drafts, what the director's author mode edits, made of the shot schema's own parts.

A :class:`Draft` holds the actors, drones and obstacles as the schema's frozen Structs
(:class:`~protocol.shot.Subject`, :class:`~protocol.shot.Drone`, :class:`~protocol.shot.Obstacle`), each replaced
when edited, so every default is the schema's; its other settings are those of the shot it was opened from (or the
schema's). A draft is unchecked (it may have no drone yet): :func:`draft_shot` checks it with the shot loader, whose
one-line errors name the key, and :func:`draft_toml` writes the TOML that ``skyrail sim`` reads. Pure: no server.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from msgspec.structs import replace

from protocol.shot import Drone, Framing, Obstacle, Shot, ShotError, Subject, loads_shot, shot_from_dict
from protocol.shot_toml import dumps, shot_to_dict
from studio.director.edits import DirectorError, move_point, vec3
from vehicle.model import hover_state

__all__ = ["Draft", "add_drone", "add_obstacle", "add_subject", "draft_from_shot", "draft_shot", "draft_toml", "move_obstacle",
           "move_rail_point", "move_start", "move_waypoint", "new_draft", "remove_drone", "set_compiled", "set_goal",
           "start_state"]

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
    """The draft without drone `name`."""
    k, _ = draft.drone(name)
    del draft.drones[k]


def set_goal(draft: Draft, drone: str, subject: str, *, screen: Sequence[float] | None = None,
             distance: float | None = None, weight: float | None = None) -> Framing:
    """Change (or add, the schema's defaults for the rest) `drone`'s framing goal of `subject`: only the given fields;
    returns the goal."""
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
    draft.drones[k] = replace(d, framing=framing)
    return goal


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
