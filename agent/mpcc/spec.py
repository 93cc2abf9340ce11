"""What the planner reads of a shot's drone, obstacles, weights and solver settings: structural types.

The planner core may not import the shot schema (the ``core`` contract of ``.importlinter``), so
:class:`~agent.mpcc.planner.PlannerConfig` is typed against these instead, with the camera and the vehicle as
:mod:`vehicle.spec` names them. Each lists exactly the attributes the planner (or, through ``Planner.drone``, the
agent's step) reads, as read-only properties; ``tests/test_specs.py`` assigns the shot's records to them under
mypy, so a field renamed in the schema fails the type check. Units as in the schema.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

__all__ = ["DroneSpec", "FramingSpec", "ObstacleSpec", "SolverSpec", "WeightsSpec"]


@runtime_checkable
class FramingSpec(Protocol):
    """Where one subject should be in the picture: its ``screen`` place (fractions of width, height), its distance
    in m and the weight of the goal."""

    @property
    def subject(self) -> str: ...
    @property
    def screen(self) -> tuple[float, float]: ...
    @property
    def distance(self) -> float: ...
    @property
    def weight(self) -> float: ...


@runtime_checkable
class DroneSpec(Protocol):
    """One drone of a shot: its rail (points in m, a loop if ``closed``) and speed along it (m/s, 0: the subjects
    drive it), its framing goals, collision radius (m) and where it starts (position in m, yaw and gimbal tilt in
    rad: read by the agent's step)."""

    @property
    def name(self) -> str: ...
    @property
    def start(self) -> tuple[float, float, float]: ...
    @property
    def rail(self) -> Sequence[Sequence[float]]: ...
    @property
    def closed(self) -> bool: ...
    @property
    def framing(self) -> Sequence[FramingSpec]: ...
    @property
    def yaw(self) -> float: ...
    @property
    def radius(self) -> float: ...
    @property
    def speed(self) -> float: ...
    @property
    def gimbal_tilt(self) -> float: ...


@runtime_checkable
class ObstacleSpec(Protocol):
    """A fixed ellipsoid to keep out of: centre and semi-axes in m."""

    @property
    def center(self) -> Sequence[float]: ...
    @property
    def radii(self) -> Sequence[float]: ...


@runtime_checkable
class WeightsSpec(Protocol):
    """The cost weights of the MPCC (paper Eq. 8) and the collision margin (a fraction of the radii summed)."""

    @property
    def lag(self) -> float: ...
    @property
    def contour(self) -> float: ...
    @property
    def contour_tolerance(self) -> float: ...   # m: the rail's band
    @property
    def contour_outside(self) -> float: ...
    @property
    def image(self) -> float: ...
    @property
    def distance(self) -> float: ...
    @property
    def progress(self) -> float: ...
    @property
    def terminal(self) -> float: ...
    @property
    def input(self) -> Sequence[float]: ...          # one per input of vehicle.model's u
    @property
    def input_rate(self) -> Sequence[float]: ...     # ... on its change from one stage to the next
    @property
    def slack_linear(self) -> float: ...
    @property
    def slack_quadratic(self) -> float: ...
    @property
    def visibility(self) -> float: ...
    @property
    def margin(self) -> float: ...


@runtime_checkable
class SolverSpec(Protocol):
    """How the real-time iteration is built: compiled or not, and its QP's iteration limit and tolerance."""

    @property
    def compiled(self) -> bool: ...
    @property
    def qp_iter_max(self) -> int: ...
    @property
    def qp_tol(self) -> float: ...
