"""Shot drafts, what the director's author mode edits: a draft is the dict form of a shot file (what ``tomllib``
gives); :func:`draft_shot` checks it with the shot loader and :func:`draft_toml` writes the TOML that ``skyrail sim``
reads. Pure: no server."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from protocol.shot import Shot, ShotError, loads_shot, shot_from_dict
from protocol.shot_toml import dumps, shot_to_dict
from studio.director.edits import DirectorError, vec3
from vehicle.model import hover_state

__all__ = ["actor_position", "add_drone", "add_obstacle", "add_subject", "draft_from_shot", "draft_shot", "draft_toml",
           "new_draft", "remove_drone", "set_goal", "start_state"]


def new_draft(name: str = "a new shot", duration_s: float = 10.0) -> dict[str, Any]:
    """An empty draft: no drones yet (a shot needs one before it is saved)."""
    return {"name": name, "duration": float(duration_s), "subjects": [], "drones": [], "obstacles": []}


def draft_from_shot(shot: Shot) -> dict[str, Any]:
    """The draft of an opened shot (every field, defaults included)."""
    data = shot_to_dict(shot)
    for k in ("subjects", "drones", "obstacles", "events"):
        data.setdefault(k, [])
    return data


def _unique(existing: Sequence[str], stem: str) -> str:
    k = 1
    while f"{stem}{k}" in existing:
        k += 1
    return f"{stem}{k}"


def add_subject(draft: dict[str, Any]) -> str:
    """A new actor walking 3 m along +x over the shot, beside the others; returns its name."""
    names = [s["name"] for s in draft["subjects"]]
    name = _unique(names, "actor")
    y = 1.5 * len(names)
    t_end = float(draft.get("duration", 10.0))
    draft["subjects"].append({"name": name, "radii": [0.6, 0.6, 1.0],
                              "path": [[0.0, -1.5, y, 1.0], [t_end, 1.5, y, 1.0]]})
    return name


def add_drone(draft: dict[str, Any]) -> str:
    """A new camera framing the first actor (one is added if there is none), on a 4 m rail 5 m from it; returns its name."""
    if not draft["subjects"]:
        add_subject(draft)
    subject = draft["subjects"][0]
    sx, sy = float(subject["path"][0][1]), float(subject["path"][0][2])
    names = [d["name"] for d in draft["drones"]]
    name = _unique(names, "cam")
    angle = -math.pi / 2 + len(names) * math.pi / 3   # the first looks from -y, the next 60 degrees round
    cx, cy = sx + 5.0 * math.cos(angle), sy + 5.0 * math.sin(angle)
    tx, ty = -math.sin(angle), math.cos(angle)          # the rail runs across the line of sight
    start = [round(cx, 3), round(cy, 3), 2.0]
    rail = [[round(cx - 2 * tx, 3), round(cy - 2 * ty, 3), 2.0], [round(cx + 2 * tx, 3), round(cy + 2 * ty, 3), 2.0]]
    yaw = round(math.atan2(sy - cy, sx - cx), 4)
    draft["drones"].append({"name": name, "start": start, "yaw": yaw, "gimbal_tilt": -0.2, "rail": rail,
                            "framing": [{"subject": subject["name"], "screen": [0.5, 0.5], "distance": 5.0}]})
    return name


def add_obstacle(draft: dict[str, Any], center: Sequence[float] = (0.0, 4.0, 1.0)) -> int:
    """A static obstacle (a 1 m ellipsoid) at `center`; returns its index."""
    draft["obstacles"].append({"center": list(vec3(center)), "radii": [0.5, 0.5, 1.0]})
    return len(draft["obstacles"]) - 1


def _draft_drone(draft: dict[str, Any], name: str) -> dict[str, Any]:
    for d in draft.get("drones", []):
        if d["name"] == name:
            return d
    raise DirectorError(f"the draft has no drone {name!r}")


def remove_drone(draft: dict[str, Any], name: str) -> None:
    """The draft without drone `name`."""
    _draft_drone(draft, name)
    draft["drones"] = [d for d in draft["drones"] if d["name"] != name]


def set_goal(draft: dict[str, Any], drone: str, subject: str, *, screen: Sequence[float] | None = None,
             distance: float | None = None, weight: float | None = None) -> dict[str, Any]:
    """Change (or add) `drone`'s framing goal of `subject`: only the given fields; returns the goal."""
    d = _draft_drone(draft, drone)
    if subject not in [s["name"] for s in draft.get("subjects", [])]:
        raise DirectorError(f"the draft has no actor {subject!r}")
    goal = next((f for f in d.setdefault("framing", []) if f["subject"] == subject), None)
    if goal is None:
        goal = {"subject": subject, "screen": [0.5, 0.5], "distance": 4.0}
        d["framing"].append(goal)
    if screen is not None:
        goal["screen"] = [float(screen[0]), float(screen[1])]
    if distance is not None:
        goal["distance"] = float(distance)
    if weight is not None:
        goal["weight"] = float(weight)
    return goal


def start_state(drone: dict[str, Any]) -> np.ndarray:
    """The state a draft drone starts the shot in (hovering at its start, its yaw and gimbal tilt): what its camera sees first."""
    return hover_state(vec3(drone["start"]), float(drone.get("yaw", 0.0)), float(drone.get("gimbal_tilt", 0.0)))


def actor_position(subject: dict[str, Any], t_s: float) -> np.ndarray:
    """Where a draft actor is at shot time `t_s` (its path, linear between waypoints, held at the ends)."""
    path = np.asarray(subject["path"], dtype=float).reshape(-1, 4)
    return np.array([np.interp(t_s, path[:, 0], path[:, k]) for k in (1, 2, 3)])


def draft_shot(draft: dict[str, Any]) -> Shot:
    """The draft as a checked Shot; DirectorError with the shot loader's line (key and what is wrong)."""
    if not draft.get("drones"):
        raise DirectorError("a shot needs at least one drone: add one")
    data = {k: v for k, v in draft.items() if not (isinstance(v, list) and not v and k != "drones")}
    try:
        return shot_from_dict(data, source="the draft")
    except ShotError as exc:
        raise DirectorError(str(exc)) from None


def draft_toml(draft: dict[str, Any]) -> str:
    """The draft as shot-file TOML, checked first (what is written always loads)."""
    shot = draft_shot(draft)
    data = {k: v for k, v in draft.items() if not (isinstance(v, list) and not v)}
    text = dumps(data)
    if loads_shot(text, source="the written draft") != shot:
        raise DirectorError("the draft does not survive being written as TOML")  # a bug, not the user's
    return text
