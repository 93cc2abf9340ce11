"""What a planner plans with and hands over: a drone's plan, a subject's prediction, another drone as a neighbour,
a planning step half done. Plain data (NumPy arrays), no solver."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from vehicle import model

__all__ = ["FramingGoal", "Neighbour", "OwnParams", "Plan", "Prepared", "SubjectPrediction"]


@dataclass
class SubjectPrediction:
    """A subject's predicted positions over the horizon (N+1, 3), from its Kalman estimate."""

    name: str
    positions: np.ndarray
    radii: tuple[float, float, float]


@dataclass
class Plan:
    """A drone's horizon plan: states (N+1, NX) from time t0 on, inputs (N, NU), rail progress (N+1,)."""

    drone: str
    t0: float
    states: np.ndarray
    inputs: np.ndarray
    theta: np.ndarray
    radius_m: float
    status: str = "ok"
    slack_max: float = 0.0
    solve_ms: float = 0.0
    u0_commanded: np.ndarray | None = None   # the first input as the solver gave it, before clipping
    qp_converged: bool = True
    out_of_bounds: bool = False              # a fallback because the solver proposed a first input outside the limits
    slack_near: float = 0.0                  # the largest collision slack of the first NEAR_STAGES stages, against
                                             # the shot's keep-out radii (without the measured margins)
    margin_m: float = 0.0                    # what the drone adds to its radius for its measured tracking error
    horizon_margin_m: float = 0.0            # ... at the plan's last stage, against actors and obstacles (the tube)
    failed: bool = False                     # the solve failed (a fallback, or a landing that goes straight down):
                                             # counted in the planner's ``failures``
    passes: dict[str, float] = field(default_factory=dict)   # the passes it is in: other drone -> sense (+1 / -1)

    @property
    def positions(self) -> np.ndarray:
        return self.states[:, model.PX:model.PZ + 1]

    @property
    def headings(self) -> np.ndarray:
        return self.states[:, model.YAW] + self.states[:, model.PAN]

    @property
    def tilts(self) -> np.ndarray:
        return self.states[:, model.TILT]

    @property
    def u0(self) -> np.ndarray:
        return self.inputs[0]


class OwnParams(NamedTuple):
    """The stage parameters that do not depend on the other drones, and the rail expansion they came from."""

    P: np.ndarray
    s0: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    theta_bar: np.ndarray
    tangent: np.ndarray


@dataclass
class Prepared:
    """A planning step up to the other drones' plans (:meth:`Planner.prepare`), finished by :meth:`Planner.finish`."""

    t: float
    x_m: np.ndarray
    subjects: list
    edits: int
    early: str | None = None  # "bad-measurement" or "landing": no solve
    first: bool = False
    w: np.ndarray | None = None
    bounds: tuple | None = None
    own: OwnParams | None = None
    x: np.ndarray | None = None   # the states of w (N+1, NXA): the guess the parameters are built at


@dataclass
class FramingGoal:
    screen: tuple[float, float]
    distance_m: float
    weight: float


@dataclass
class Neighbour:
    """Another drone as this planner sees it: its newest plan, and whether to avoid it and stay out of its view."""

    plan: Plan
    collide: bool = True
    visibility: bool = True
    reciprocal: bool = True   # it plans against my plans too (consensus): what is in my picture is its to clear
