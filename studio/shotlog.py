"""What a run of a shot leaves behind for the report: true states, applied inputs and solver figures per tick."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class FramingSetpoint:
    """One framed subject as the planner was asked to frame it during a tick."""

    subject: str
    screen: tuple[float, float]
    distance_m: float
    weight: float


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
    qp_converged: list[bool] = field(default_factory=list)        # T: the QP solver met its tolerances
    rails_closed: list[bool] = field(default_factory=list)        # per entry of ``rails``: a loop (default open)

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
    plant: dict = field(default_factory=lambda: {"name": "ideal"})   # what flew the drones (metrics.json "plant")

    @property
    def ticks(self) -> int:
        return len(self.round_ms)

    def drone(self, name: str) -> DroneTrace:
        for d in self.drones:
            if d.name == name:
                return d
        raise KeyError(name)
