"""The operator's live edits of a drone's shot (``skyrail set``, a shot's ``[[events]]``): checked and applied in one place.

:func:`check_command` says why a command cannot be applied (or None); :func:`apply_command`
applies one to a planner. The agent service and the in-process simulator both go through here,
so an edit means the same thing whichever runs the shot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from protocol.messages import PLAN_MARGIN_MAX_M, FramingCmd, LandCmd, RailCmd
from protocol.shot import MAX_RAIL_POINTS, rail_outside

__all__ = ["check_command", "check_plan", "apply_command", "command_kind"]

_KINDS: dict[type, str] = {FramingCmd: "framing", RailCmd: "rail", LandCmd: "land"}


def finite(values: Any) -> bool:
    """Whether every value is a finite number."""
    try:
        return all(math.isfinite(float(v)) for v in values)
    except (TypeError, ValueError):
        return False


def command_kind(cmd: Any) -> str | None:
    """``"framing"``, ``"rail"`` or ``"land"``; None for anything else."""
    return _KINDS.get(type(cmd))


def check_command(cmd: Any, drone: str, subjects: list[str], verb: str | None = None,
                  volume: tuple[Sequence[float], Sequence[float]] | None = None) -> str | None:
    """Why `cmd` cannot be applied to `drone` (a shot with `subjects`), or None if it can.

    Refused: a command for another drone, or on another verb's key; a framing of an unknown
    subject, a non-finite or off-image screen position (outside [0, 1]), a non-finite or
    non-positive distance, a non-finite or negative weight; a rail with fewer than 2 points, a
    non-finite coordinate, more than ``protocol.shot.MAX_RAIL_POINTS`` points or a point outside
    the flight `volume` (``(min, max)`` corners: the shot's :meth:`~protocol.shot.Shot.flight_volume`).
    """
    kind = command_kind(cmd)
    if kind is None:
        return f"not an operator command ({type(cmd).__name__})"
    if cmd.drone != drone:
        return f"the command is for drone {cmd.drone!r}, this is {drone!r}"
    if verb is not None and verb != kind:
        return f"a {kind} command sent to the {verb} key"
    if isinstance(cmd, FramingCmd):
        if cmd.subject not in subjects:
            return f"unknown subject {cmd.subject!r} (the shot has {', '.join(subjects) or 'no subjects'})"
        if cmd.screen is not None:
            if not finite(cmd.screen):
                return f"screen position {list(cmd.screen)} is not finite"
            if not all(0.0 <= float(s) <= 1.0 for s in cmd.screen):
                return f"screen position {list(cmd.screen)} is outside the image ([0, 1] of width and height)"
        if cmd.distance is not None and not (finite([cmd.distance]) and cmd.distance > 0):
            return f"distance {cmd.distance} must be a positive number of metres"
        if cmd.weight is not None and not (finite([cmd.weight]) and cmd.weight >= 0):
            return f"weight {cmd.weight} must be a finite number >= 0"
    elif isinstance(cmd, RailCmd):
        if len(cmd.points) < 2:
            return f"a rail needs at least 2 points, got {len(cmd.points)}"
        if len(cmd.points) > MAX_RAIL_POINTS:
            return f"a rail has at most {MAX_RAIL_POINTS} points, got {len(cmd.points)}"
        for k, p in enumerate(cmd.points):
            if not finite(p):
                return f"rail point {k} {list(p)} is not finite"
        if volume is not None:
            return rail_outside(cmd.points, *volume)
    return None


def apply_command(planner: Any, cmd: Any) -> None:
    """Apply a checked command to `planner`; a rail the planner cannot build raises ValueError and changes nothing."""
    if isinstance(cmd, RailCmd):
        planner.set_rail([tuple(map(float, p)) for p in cmd.points], closed=cmd.closed)
    elif isinstance(cmd, FramingCmd):
        planner.set_framing(cmd.subject, cmd.screen, cmd.distance, cmd.weight)
    elif isinstance(cmd, LandCmd):
        planner.land()
    else:
        raise TypeError(f"not an operator command ({type(cmd).__name__})")


def check_plan(msg: Any, shot: Any, nx: int, nu: int) -> str | None:
    """Why another drone's plan (a ``PlanMsg`` off the wire) is not planned around, or None: checked for sense,
    not only shape. Its horizon and vector sizes are the shot's, its radius the one the shot gives that drone (a
    forged plan with a huge radius would push its neighbours away, or make them land), every value finite."""
    try:
        radius = next(d.radius for d in shot.drones if d.name == msg.drone)
    except StopIteration:
        return f"a plan of {msg.drone!r}, not a drone of this shot"
    if (msg.n, msg.nx, msg.nu) != (shot.horizon, nx, nu):
        return f"a plan of {msg.n} stages of {msg.nx} states and {msg.nu} inputs, the shot's are {shot.horizon}, {nx}, {nu}"
    if not math.isclose(float(msg.radius_m), float(radius), rel_tol=1e-9, abs_tol=1e-9):
        return f"a plan with radius {msg.radius_m!r} m, the shot gives {msg.drone} {radius!r} m"
    if not (finite([msg.t0]) and finite(msg.states) and finite(msg.inputs) and finite(msg.theta)):
        return "a plan with a value that is not finite"
    if not (finite([msg.margin_m]) and 0.0 <= msg.margin_m <= PLAN_MARGIN_MAX_M):
        return f"a plan with a tracking margin of {msg.margin_m!r} m (0 to {PLAN_MARGIN_MAX_M:g} m)"
    if not (finite([msg.slack_near]) and 0.0 <= msg.slack_near <= 1.0):
        return f"a plan with a near collision slack of {msg.slack_near!r} (0 to 1)"
    return None
