"""The shot file's schema: the frozen msgspec records a shot decodes into, with their bounds and defaults (SI units).

The records say what a shot holds and what each field may be; reading a file into them, the checks across
fields and the one-line error messages are :mod:`protocol.shot`'s, which re-exports every name of this module.
"""

from __future__ import annotations

import bisect
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

__all__ = [
    "BOUNDS_MARGIN_M",
    "MAX_RAIL_POINTS",
    "Bounds",
    "Camera",
    "CutSettings",
    "Drone",
    "Event",
    "Framing",
    "FramingChange",
    "Obstacle",
    "Options",
    "Shot",
    "SolverSettings",
    "Subject",
    "Vehicle",
    "Weights",
]

# --------------------------------------------------------------------------- types
# msgspec 0.23's Meta has no ``allow_inf_nan``: every float anywhere in a Shot is
# instead checked for finiteness by validate() (NaN also fails any gt/ge bound in
# msgspec.convert; both paths give the problem "must be a finite number, got nan").
Finite = float
Positive = Annotated[float, Meta(gt=0)]
NonNegative = Annotated[float, Meta(ge=0)]
Fraction = Annotated[float, Meta(ge=0, le=1)]
PositiveInt = Annotated[int, Meta(gt=0)]
Name = Annotated[str, Meta(min_length=1)]

Vec3 = tuple[Finite, Finite, Finite]
Radii = tuple[Positive, Positive, Positive]
Screen = tuple[Fraction, Fraction]
Waypoint = tuple[NonNegative, Finite, Finite, Finite]  # [t, x, y, z]
Rail = Annotated[list[Vec3], Meta(min_length=2)]

_BASE = dict(forbid_unknown_fields=True, frozen=True, kw_only=True)


# --------------------------------------------------------------------------- schema
class Camera(msgspec.Struct, **_BASE):
    """Pinhole intrinsics, pixels (default: Parrot Bebop 2)."""

    width: PositiveInt = 856
    height: PositiveInt = 480
    fx: Positive = 537.3
    fy: Positive = 527.0
    cx: Finite = 427.3
    cy: Finite = 240.2


class Subject(msgspec.Struct, **_BASE):
    """An actor: collision ellipsoid and simulated motion ([t, x, y, z] waypoints)."""

    name: Name
    radii: Radii = (0.8, 0.8, 1.2)
    path: Annotated[list[Waypoint], Meta(min_length=1)] = msgspec.field(
        default_factory=lambda: [(0.0, 0.0, 0.0, 1.0)]
    )

    def _segment(self, t: float) -> int:
        """Index i of the waypoint that starts the segment containing t (t_i <= t < t_i+1)."""
        times = [w[0] for w in self.path]
        return bisect.bisect_right(times, t) - 1

    def position(self, t: float) -> tuple[float, float, float]:
        """Position at time t: linear between waypoints, holding the first and the last."""
        path = self.path
        if t <= path[0][0]:
            return (path[0][1], path[0][2], path[0][3])
        if t >= path[-1][0]:
            return (path[-1][1], path[-1][2], path[-1][3])
        i = self._segment(t)
        t0, *p0 = path[i]
        t1, *p1 = path[i + 1]
        s = (t - t0) / (t1 - t0)
        return (
            p0[0] + s * (p1[0] - p0[0]),
            p0[1] + s * (p1[1] - p0[1]),
            p0[2] + s * (p1[2] - p0[2]),
        )

    def velocity(self, t: float) -> tuple[float, float, float]:
        """Slope of the active segment at time t; zero before the first and from the last waypoint on."""
        path = self.path
        if t < path[0][0] or t >= path[-1][0]:
            return (0.0, 0.0, 0.0)
        i = self._segment(t)
        t0, *p0 = path[i]
        t1, *p1 = path[i + 1]
        dt = t1 - t0
        return ((p1[0] - p0[0]) / dt, (p1[1] - p0[1]) / dt, (p1[2] - p0[2]) / dt)


class Framing(msgspec.Struct, **_BASE):
    """One framing objective: put `subject` at `screen` (fractions of width, height) seen from `distance`."""

    subject: Name
    screen: Screen = (0.5, 0.5)
    distance: Positive = 4.0
    weight: NonNegative = 1.0


class FramingChange(msgspec.Struct, **_BASE):
    """A framing entry of an event: fields left out (None) keep their current value."""

    subject: Name
    screen: Screen | None = None
    distance: Positive | None = None
    weight: NonNegative | None = None


class Drone(msgspec.Struct, **_BASE):
    """One camera drone: where it starts, its rail, and what it frames."""

    name: Name
    start: Vec3
    rail: Rail
    framing: Annotated[list[Framing], Meta(min_length=1)]
    yaw: Finite = 0.0
    radius: Positive = 0.4
    speed: NonNegative = 0.0
    gimbal_tilt: Finite = 0.0
    closed: bool = False        # the rail is a loop (an orbit): flown on from its last point to its first


class Obstacle(msgspec.Struct, **_BASE):
    """A static ellipsoid to keep out of."""

    center: Vec3
    radii: Radii


class Event(msgspec.Struct, **_BASE):
    """An online change at time `at`, sent like an operator command."""

    at: NonNegative
    drone: Name
    rail: Rail | None = None
    closed: bool = False        # with `rail`: the new rail is a loop
    framing: Annotated[list[FramingChange], Meta(min_length=1)] | None = None
    land: bool = False


class Options(msgspec.Struct, **_BASE):
    mutual_visibility: bool = True
    coordination: Literal["consensus", "priority", "none"] = "consensus"


class Vehicle(msgspec.Struct, **_BASE):
    """Limits and first-order model of the vehicle (default: Parrot Bebop 2); SI units, radians."""

    max_tilt: Positive = 0.2094
    max_vz: Positive = 1.0
    max_yaw_rate: Positive = 1.5708
    max_gimbal_rate: Positive = 0.7854
    max_speed: Positive = 2.0
    gimbal_tilt_min: Finite = -1.4486
    gimbal_tilt_max: Finite = 0.2967
    gimbal_pan_max: Positive = 0.6109
    tau_roll: Positive = 0.2368
    tau_pitch: Positive = 0.2318
    gain_roll: Positive = 1.126
    gain_pitch: Positive = 1.1075
    drag_x: Positive = 0.25
    drag_y: Positive = 0.33
    z_min: Finite = 0.3
    z_max: Positive = 12.0


class Weights(msgspec.Struct, **_BASE):
    """MPCC cost weights (see the README's "How the planner works" for what each one trades)."""

    lag: NonNegative = 5.0
    contour: NonNegative = 2.0
    contour_tolerance: NonNegative = 0.8     # m: the rail's band; a contour error beyond it costs contour_outside more
    contour_outside: NonNegative = 200.0
    image: NonNegative = 40.0
    distance: NonNegative = 4.0              # on the log of the distance ratio (the subject's size on screen)
    progress: NonNegative = 20.0             # on the relative speed error (theta_dot - speed) / speed, speed > 0
    terminal: NonNegative = 2.0
    input: tuple[NonNegative, NonNegative, NonNegative, NonNegative, NonNegative, NonNegative] = (
        1.0, 5.0, 5.0, 0.5, 0.5, 0.5,
    )
    input_rate: tuple[NonNegative, NonNegative, NonNegative, NonNegative, NonNegative, NonNegative] = (
        2.0, 10.0, 10.0, 2.0, 4.0, 4.0,
    )
    slack_linear: NonNegative = 1000.0
    slack_quadratic: NonNegative = 10000.0
    visibility: NonNegative = 100.0
    margin: NonNegative = 0.05


class Bounds(msgspec.Struct, **_BASE):
    """The shot's flight volume: every rail (the shot's, an event's, an operator's) stays inside this box, in m."""

    min: Vec3
    max: Vec3


BOUNDS_MARGIN_M = 10.0
"""The default flight volume: the box around everything the shot places (rails, starts, actors' paths,
obstacles), this much wider on every horizontal side, and the vehicle's altitude band."""
MAX_RAIL_POINTS = 1000
"""The most points a rail may have (an operator's edit, an event or the shot's own)."""


class SolverSettings(msgspec.Struct, **_BASE):
    compiled: bool = True
    qp_iter_max: Annotated[int, Meta(ge=1, le=1000)] = 50
    qp_tol: Positive = 1e-4
    cache_dir: str | None = None


class CutSettings(msgspec.Struct, **_BASE):
    """The cut's editing rules (``[cut]``): the least time a shot stays on air, s."""

    min_hold_s: NonNegative = 1.5


class Shot(msgspec.Struct, **_BASE):
    """A whole shot file."""

    name: str
    drones: Annotated[list[Drone], Meta(min_length=1)]
    duration: Positive = 20.0
    dt: Annotated[float, Meta(gt=0, le=1)] = 0.05
    horizon: Annotated[int, Meta(ge=2, le=200)] = 20
    camera: Camera = msgspec.field(default_factory=Camera)
    subjects: list[Subject] = msgspec.field(default_factory=list)
    obstacles: list[Obstacle] = msgspec.field(default_factory=list)
    events: list[Event] = msgspec.field(default_factory=list)
    options: Options = msgspec.field(default_factory=Options)
    vehicle: Vehicle = msgspec.field(default_factory=Vehicle)
    weights: Weights = msgspec.field(default_factory=Weights)
    solver: SolverSettings = msgspec.field(default_factory=SolverSettings)
    bounds: Bounds | None = None   # default: see flight_volume()
    cut: CutSettings = msgspec.field(default_factory=CutSettings)

    @property
    def ticks(self) -> int:
        """Number of sampling periods in the shot."""
        return round(self.duration / self.dt)

    def flight_volume(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """``(min, max)`` corners of the box every rail stays in: ``[bounds]`` if given, else the default
        (:data:`BOUNDS_MARGIN_M` around what the shot places, z within the vehicle's ``[z_min, z_max]``)."""
        if self.bounds is not None:
            lo, hi = self.bounds.min, self.bounds.max
            return (float(lo[0]), float(lo[1]), float(lo[2])), (float(hi[0]), float(hi[1]), float(hi[2]))
        pts = [p for d in self.drones for p in d.rail] + [p for e in self.events if e.rail for p in e.rail]
        pts += [w[1:] for s in self.subjects for w in s.path] + [o.center for o in self.obstacles]
        xs, ys = [float(p[0]) for p in pts], [float(p[1]) for p in pts]
        m = BOUNDS_MARGIN_M
        return ((min(xs) - m, min(ys) - m, float(self.vehicle.z_min)),
                (max(xs) + m, max(ys) + m, float(self.vehicle.z_max)))

    def subject(self, name: str) -> Subject:
        """The subject called `name` (KeyError if none)."""
        for s in self.subjects:
            if s.name == name:
                return s
        raise KeyError(name)

    def drone(self, name: str) -> Drone:
        """The drone called `name` (KeyError if none)."""
        for d in self.drones:
            if d.name == name:
                return d
        raise KeyError(name)

