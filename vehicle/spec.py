"""What the vehicle's code reads of a camera and of a vehicle: the structural types the shot's records satisfy.

The vehicle sits below the shot schema (:mod:`protocol.shot_schema`) and may not import it, so it names what it
reads instead: a :class:`CameraSpec` (a pinhole camera's image size and intrinsics) and a :class:`VehicleSpec` (the
limits and identified model parameters of a Bebop 2). Attributes are read-only properties, so a frozen record, a
dataclass or any object with those attributes fits. ``tests/test_specs.py`` assigns the shot's ``Camera`` and
``Vehicle`` to them under mypy, so a field renamed in the schema fails the type check. Units as in the schema.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

__all__ = ["CameraSpec", "VehicleSpec"]


@runtime_checkable
class CameraSpec(Protocol):
    """A pinhole camera (:func:`vehicle.camera.intrinsics_of`): image size in px, focal lengths and principal point
    in px (image x right, y down)."""

    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...


@runtime_checkable
class VehicleSpec(Protocol):
    """A drone's limits and model parameters (:mod:`vehicle.model`'s bounds and ``mp``; the drivers' clipping)."""

    @property
    def max_tilt(self) -> float: ...            # rad: the roll and pitch command limit
    @property
    def max_vz(self) -> float: ...              # m/s: the climb-rate limit
    @property
    def max_yaw_rate(self) -> float: ...        # rad/s
    @property
    def max_gimbal_rate(self) -> float: ...     # rad/s: tilt and pan rates
    @property
    def max_speed(self) -> float: ...           # m/s: horizontal
    @property
    def gimbal_tilt_min(self) -> float: ...     # rad
    @property
    def gimbal_tilt_max(self) -> float: ...     # rad
    @property
    def gimbal_pan_max(self) -> float: ...      # rad, either way
    @property
    def tau_roll(self) -> float: ...            # s: first-order attitude response
    @property
    def tau_pitch(self) -> float: ...           # s
    @property
    def gain_roll(self) -> float: ...           # the attitude's steady-state gain on its command
    @property
    def gain_pitch(self) -> float: ...
    @property
    def drag_x(self) -> float: ...              # 1/s: body-frame linear drag
    @property
    def drag_y(self) -> float: ...              # 1/s
    @property
    def z_min(self) -> float: ...               # m: the height band
    @property
    def z_max(self) -> float: ...               # m
