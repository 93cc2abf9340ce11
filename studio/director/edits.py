"""The director's edits as commands: a gizmo moved, a rail point added or removed, into the rail to send, and the
``set rail``, ``set framing`` and ``set land`` the page sends (those of ``skyrail set``). Pure: no server, no Zenoh."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from protocol.messages import FramingCmd, LandCmd, RailCmd

__all__ = ["DirectorError", "Vec3", "framing_command", "insert_point", "land_command", "move_point", "rail_command",
           "remove_point", "vec3"]

Vec3 = tuple[float, float, float]


class DirectorError(ValueError):
    """An edit the page cannot make (one line, shown in the page)."""


def vec3(p: Sequence[float] | np.ndarray) -> Vec3:
    v = [float(c) for c in p]
    if len(v) != 3 or not all(math.isfinite(c) for c in v):
        raise DirectorError(f"a point is three finite numbers, got {p!r}")
    return (v[0], v[1], v[2])


def move_point(points: Sequence[Sequence[float]], index: int, position: Sequence[float] | np.ndarray) -> list[Vec3]:
    """The rail with point `index` moved to `position` (a gizmo released there)."""
    pts = [vec3(p) for p in points]
    if not 0 <= index < len(pts):
        raise DirectorError(f"the rail has no point {index} (it has {len(pts)})")
    pts[index] = vec3(position)
    return pts


def insert_point(points: Sequence[Sequence[float]], index: int) -> list[Vec3]:
    """The rail with a point added after point `index`: half-way to the next one, or one segment on past the last."""
    pts = [vec3(p) for p in points]
    if not 0 <= index < len(pts):
        raise DirectorError(f"the rail has no point {index} (it has {len(pts)})")
    a = np.asarray(pts[index])
    if index + 1 < len(pts):
        new = (a + np.asarray(pts[index + 1])) / 2.0
    elif len(pts) >= 2:
        new = a + (a - np.asarray(pts[index - 1]))
    else:
        new = a + np.array([1.0, 0.0, 0.0])
    pts.insert(index + 1, vec3(new))
    return pts


def remove_point(points: Sequence[Sequence[float]], index: int, closed: bool = False) -> list[Vec3]:
    """The rail without point `index`; a rail keeps at least 2 points (3 when closed)."""
    pts = [vec3(p) for p in points]
    least = 3 if closed else 2
    if len(pts) <= least:
        raise DirectorError(f"a {'closed ' if closed else ''}rail keeps at least {least} points")
    if not 0 <= index < len(pts):
        raise DirectorError(f"the rail has no point {index} (it has {len(pts)})")
    del pts[index]
    return pts


def rail_command(drone: str, points: Sequence[Sequence[float]], request_id: str, closed: bool = False) -> RailCmd:
    """The ``set rail`` of the edited rail (the agent checks it: flight volume, point count)."""
    return RailCmd(drone=drone, points=[vec3(p) for p in points], request_id=request_id, closed=bool(closed))


def framing_command(drone: str, subject: str, request_id: str, *, screen: Sequence[float] | None = None,
                    distance: float | None = None, weight: float | None = None) -> FramingCmd:
    """The ``set framing`` of one goal; only the given fields change."""
    return FramingCmd(drone=drone, subject=subject, request_id=request_id,
                      screen=None if screen is None else (float(screen[0]), float(screen[1])),
                      distance=None if distance is None else float(distance),
                      weight=None if weight is None else float(weight))


def land_command(drone: str, request_id: str) -> LandCmd:
    return LandCmd(drone=drone, request_id=request_id, now=True)

