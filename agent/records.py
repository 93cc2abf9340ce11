"""What a run of a shot leaves behind for the report: true states, applied inputs and solver figures per tick.

A :class:`TurnRecord` is one drone's tick as its closed-loop step (:mod:`agent.step`) saw it; the
in-process simulator adds them to a :class:`DroneTrace` directly, the distributed run after they
crossed the wire as ``TraceMsg`` s. Plain data: no planner, no CasADi.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class FramingSetpoint:
    """One framed subject as the planner was asked to frame it during a tick."""

    subject: str
    screen: tuple[float, float]
    distance_m: float
    weight: float


def shot_framing(drone: Any) -> tuple[FramingSetpoint, ...]:
    """A shot drone's framing goals as setpoints (what it frames before any command changes them)."""
    return tuple(FramingSetpoint(f.subject, tuple(f.screen), f.distance, f.weight) for f in drone.framing)


def wire_framing(rows: Iterable[Sequence[Any]]) -> tuple[FramingSetpoint, ...]:
    """Setpoints from their wire form, ``[subject, screen_x, screen_y, distance_m, weight]`` each (``TraceMsg.framing``)."""
    return tuple(FramingSetpoint(s, (sx, sy), dist, w) for s, sx, sy, dist, w in rows)


@dataclass(frozen=True)
class TurnRecord:
    """One drone's tick: what it measured and flew, the setpoints in force and the solver's figures.

    ``x_true``: the true state when the drone was measured (sample ``tick``); ``x_next``: after
    the tick (sample ``tick + 1``); both None for a real drone. ``u``: the input flown,
    ``u_commanded``: as the solver gave it (before clipping). ``plan``: the planned positions
    (N+1, 3). ``plan_ms``: the whole planning step; ``turn_ms``: token to hand-back (0 in one process).
    ``age_ms``: how old the drone's measured state was when it came; ``margin_m``: the margin the plan
    added to the collision radii for the tracking error the drone measured.
    """

    drone: str
    tick: int
    t: float
    x_meas: np.ndarray
    x_true: np.ndarray | None
    x_next: np.ndarray | None
    u: np.ndarray
    u_commanded: np.ndarray
    status: str
    slack_max: float
    solve_ms: float
    plan_ms: float
    cost: float
    framing: tuple[FramingSetpoint, ...]
    rail_version: int
    rail: tuple[tuple[float, float, float], ...]
    rail_closed: bool
    qp_converged: bool = True
    plan: np.ndarray | None = None
    turn_ms: float = 0.0
    neighbour_ticks: dict[str, int] = field(default_factory=dict)
    mocap_seen: tuple[str, ...] = ()
    token_at: float = 0.0
    done_at: float = 0.0
    age_ms: float = 0.0      # the age of the drone's state the tick planned from (NaN: not planned)
    margin_m: float = 0.0    # the collision margin the plan added for the drone's tracking error
    out_of_bounds: bool = False   # the solver proposed a first input outside the vehicle's limits (a fallback flew)


@dataclass
class DroneTrace:
    """One drone over a shot of T ticks. Sample i of ``states`` is the true state at time i*dt."""

    name: str
    radius_m: float
    states: list[np.ndarray] = field(default_factory=list)        # T+1 true states (NX,), index 0 = start
    inputs: list[np.ndarray] = field(default_factory=list)        # T inputs (NU,) applied during tick i
    slack_max: list[float] = field(default_factory=list)          # T: largest collision slack of the plan of tick i
    solve_ms: list[float] = field(default_factory=list)           # T: wall time of the solve of tick i
    status: list[str] = field(default_factory=list)               # T: "ok" | "fallback-shift" | "fallback-hover"
    framing: list[list[FramingSetpoint]] = field(default_factory=list)  # T: setpoints in force during tick i
    rail_index: list[int] = field(default_factory=list)           # T: index into ``rails`` of the rail in force at tick i
    rails: list[list[tuple[float, float, float]]] = field(default_factory=list)  # every rail this drone flew, in order
    plans: list[np.ndarray] = field(default_factory=list)         # T planned positions (N+1, 3) of tick i
    cost: list[float] = field(default_factory=list)               # T: stage cost of the true state and applied input
    commanded: list[np.ndarray] = field(default_factory=list)     # T: the first input as planned, before clipping
    qp_converged: list[bool] = field(default_factory=list)        # T: HPIPM returned success: in its speed_abs mode
    # that is the complementarity gap under the tolerance (the residuals are not computed; a failed landing's QP counts)
    rails_closed: list[bool] = field(default_factory=list)        # per entry of ``rails``: a loop (default open)
    age_ms: list[float] = field(default_factory=list)             # T: age of the measured state tick i planned from
    margin_m: list[float] = field(default_factory=list)           # T: collision margin of the plan of tick i
    out_of_bounds: list[bool] = field(default_factory=list)       # T: the solver proposed an input beyond the limits

    def start(self, x0: Any, rail: Iterable[Sequence[float]], closed: bool) -> None:
        """The first sample: the state at time 0 and the rail the shot gives the drone."""
        self.states.append(np.asarray(x0, dtype=float))
        self.add_rail(rail, closed)

    def add_rail(self, rail: Iterable[Sequence[float]], closed: bool) -> None:
        """A rail the drone flies from the next tick on."""
        self.rails.append([(float(p[0]), float(p[1]), float(p[2])) for p in rail])
        self.rails_closed.append(bool(closed))

    def add(self, rec: TurnRecord, *, rail_changed: bool, x_next: Any, plan: np.ndarray | None = None) -> None:
        """One tick: `rec` as flown, `x_next` the true state after it (sample ``tick + 1``).

        `rail_changed`: the rail in `rec` replaced the one before; `plan`: the planned positions
        (default ``rec.plan``, else the previous tick's).
        """
        if rail_changed:
            self.add_rail(rec.rail, rec.rail_closed)
        self.inputs.append(np.asarray(rec.u, dtype=float))
        self.commanded.append(np.asarray(rec.u_commanded, dtype=float))
        self.qp_converged.append(bool(rec.qp_converged))
        self.out_of_bounds.append(bool(rec.out_of_bounds))
        self.slack_max.append(float(rec.slack_max))
        self.solve_ms.append(float(rec.solve_ms))
        self.status.append(rec.status)
        self.framing.append(list(rec.framing))
        self.rail_index.append(len(self.rails) - 1)
        if plan is None:
            plan = rec.plan if rec.plan is not None else self.plans[-1]
        self.plans.append(plan)
        self.cost.append(float(rec.cost))
        self.age_ms.append(float(rec.age_ms))
        self.margin_m.append(float(rec.margin_m))
        self.states.append(np.asarray(x_next, dtype=float))

    def rail_closed(self, k: int) -> bool:
        """Whether rail ``k`` of ``rails`` is a closed loop."""
        return bool(self.rails_closed[k]) if 0 <= k < len(self.rails_closed) else False


@dataclass
class ShotLog:
    """A whole shot: times, true subject positions, every drone's trace, and round timing."""

    shot_name: str
    dt_s: float
    times: list[float] = field(default_factory=list)              # T+1 sample times
    subjects: dict[str, list[np.ndarray]] = field(default_factory=dict)  # name -> T+1 true positions (3,)
    drones: list[DroneTrace] = field(default_factory=list)
    round_ms: list[float] = field(default_factory=list)           # T: wall time of each planning round
    missed_deadlines: int = 0
    solver_failures: int = 0
    plant: dict = field(default_factory=lambda: {"name": "ideal", "noise": 0.0, "latency_ms": 0.0})  # metrics.json "plant"

    @property
    def ticks(self) -> int:
        return len(self.round_ms)

    def drone(self, name: str) -> DroneTrace:
        for d in self.drones:
            if d.name == name:
                return d
        raise KeyError(name)
