"""Pure conversions between the planner's inputs and state (z-up world) and a Bebop 2's ARSDK3 commands and telemetry (NED).

Frame conventions, written down once
====================================

The planner's world (see :mod:`vehicle.model`) is **z-up, right-handed**, yaw measured
**counter-clockwise** from +x; ``roll`` > 0 banks right, ``pitch`` > 0 is nose down (forward),
camera ``tilt`` > 0 is up, camera ``pan`` > 0 is left (counter-clockwise, like yaw).

The drone speaks **NED**: x north, y east, z down, yaw measured **clockwise** from north.

Heading convention: the angle ``north_yaw_rad`` is the planner-world yaw of the drone's NED
north axis. With the default ``north_yaw_rad = 0`` NED north is planner +x, NED east is planner
-y and NED down is planner -z, i.e. the planner's world is north-west-up. In general::

    yaw_world = north_yaw_rad - yaw_ned
    v_world   = Rz(north_yaw_rad) @ (v_north, -v_east, -v_down)

(a studio's motion-capture frame is rarely north-aligned; :class:`bebop_bridge.bebop.BebopLink`
calibrates ``north_yaw_rad`` at connection from the yaw it was told the drone starts with).

Body attitude: ``AttitudeChanged`` reports roll/pitch in the aerospace (FRD body) sense, so roll
keeps its sign (> 0 = right wing down) and pitch flips (NED pitch > 0 = nose up).

``SpeedChanged`` is taken to be the velocity in the NED *world* frame (arsdk-xml: "speed relative
to the North"), not in the body frame; it is rotated into the planner's world by the heading
convention above.

Commands (arsdk-xml):

=================  ===========================================  ==========================
planner input      ARSDK3 command                               sign
=================  ===========================================  ==========================
``roll_cmd`` rad   PCMD roll, % of MaxTilt                      +100 = right: same sign
``pitch_cmd`` rad  PCMD pitch, % of MaxTilt                     +100 = nose down: same sign
``vz`` m/s         PCMD gaz, % of MaxVerticalSpeed              +100 = up: same sign
``yaw_rate`` rad/s PCMD yaw, % of MaxRotationSpeed              +100 = clockwise: **flipped**
``tilt_rate``      Camera.Velocity tilt, deg/s                  + = up: same sign
``pan_rate``       Camera.Velocity pan, deg/s                   + = right: **flipped**
=================  ===========================================  ==========================

Percents are integers clamped to +-100; PCMD's ``flag`` is 1 exactly when roll or pitch is
non-zero. Camera orientation events (degrees, pan + = right) become radians with pan flipped.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

from bebop_bridge.safety import sanitize_inputs
from vehicle import model

__all__ = [
    "CAMERA_TILT_RANGE_DEG",
    "CAMERA_PAN_RANGE_DEG",
    "Setting",
    "DroneSettings",
    "settings_from_vehicle",
    "Pcmd",
    "HOVER_PCMD",
    "inputs_to_pcmd",
    "pcmd_to_inputs",
    "inputs_to_camera_velocity",
    "camera_velocity_to_rates",
    "ned_to_world_velocity",
    "world_to_ned_velocity",
    "ned_to_world_attitude",
    "world_to_ned_attitude",
    "camera_deg_to_rad",
    "camera_rad_to_deg",
    "wrap_angle",
    "unwrap_near",
]

CAMERA_TILT_RANGE_DEG = (-83.0, 17.0)
"""The Bebop 2's virtual camera tilt range (bebop_autonomy PR #169)."""
CAMERA_PAN_RANGE_DEG = (-35.0, 35.0)
"""The Bebop 2's virtual camera pan range (deg, + = right)."""

# Setting ranges of a Bebop 2 (pyparrot docs), used when a simulated drone reports min/max.
_TILT_RANGE_DEG = (5.0, 30.0)
_VERTICAL_SPEED_RANGE_MPS = (0.5, 2.5)
_ROTATION_SPEED_RANGE_DPS = (10.0, 200.0)


class Setting(NamedTuple):
    """A drone setting as the drone reports it: current value and allowed range."""

    current: float
    min: float
    max: float


@dataclass(frozen=True, slots=True)
class DroneSettings:
    """The settings the mapping needs, as read from the drone at connection.

    The camera velocity range is a maximum only (``CameraState.VelocityRange``).
    """

    max_tilt_deg: Setting
    max_vertical_speed_mps: Setting
    max_rotation_speed_dps: Setting
    camera_max_tilt_speed_dps: float
    camera_max_pan_speed_dps: float

    def as_dict(self) -> dict[str, Setting]:
        """The settings as reported in :class:`bebop_bridge.link.LinkState` (camera speeds: min 0, max = current)."""
        return {
            "max_tilt_deg": self.max_tilt_deg,
            "max_vertical_speed_mps": self.max_vertical_speed_mps,
            "max_rotation_speed_dps": self.max_rotation_speed_dps,
            "camera_max_tilt_speed_dps": Setting(self.camera_max_tilt_speed_dps, 0.0, self.camera_max_tilt_speed_dps),
            "camera_max_pan_speed_dps": Setting(self.camera_max_pan_speed_dps, 0.0, self.camera_max_pan_speed_dps),
        }

    @classmethod
    def from_dict(cls, settings: Mapping[str, Setting]) -> DroneSettings:
        """Inverse of :meth:`as_dict` (KeyError if a setting is missing)."""
        return cls(
            Setting(*settings["max_tilt_deg"]),
            Setting(*settings["max_vertical_speed_mps"]),
            Setting(*settings["max_rotation_speed_dps"]),
            float(settings["camera_max_tilt_speed_dps"][0]),
            float(settings["camera_max_pan_speed_dps"][0]),
        )


def settings_from_vehicle(vehicle) -> DroneSettings:
    """The settings a drone configured exactly like the planner's ``Vehicle`` limits would report."""
    return DroneSettings(
        Setting(math.degrees(vehicle.max_tilt), *_TILT_RANGE_DEG),
        Setting(float(vehicle.max_vz), *_VERTICAL_SPEED_RANGE_MPS),
        Setting(math.degrees(vehicle.max_yaw_rate), *_ROTATION_SPEED_RANGE_DPS),
        math.degrees(vehicle.max_gimbal_rate),
        math.degrees(vehicle.max_gimbal_rate),
    )


class Pcmd(NamedTuple):
    """PCMD arguments: flag (1 = use roll/pitch) and integer percents in -100..100."""

    flag: int
    roll: int
    pitch: int
    yaw: int
    gaz: int


HOVER_PCMD = Pcmd(0, 0, 0, 0, 0)


def _pct(value: float, full_scale: float) -> int:
    if not math.isfinite(value) or full_scale <= 0:
        return 0
    return max(-100, min(100, int(round(100.0 * value / full_scale))))


def inputs_to_pcmd(u, settings: DroneSettings) -> Pcmd:
    """Map the planner's ``[vz, roll_cmd, pitch_cmd, yaw_rate, ...]`` to PCMD percents (non-finite -> hover)."""
    u = sanitize_inputs(u)
    max_tilt_rad = math.radians(settings.max_tilt_deg.current)
    roll = _pct(u[model.U_ROLL], max_tilt_rad)
    pitch = _pct(u[model.U_PITCH], max_tilt_rad)
    yaw = _pct(-u[model.U_YAW_RATE], math.radians(settings.max_rotation_speed_dps.current))  # CCW -> CW
    gaz = _pct(u[model.U_VZ], settings.max_vertical_speed_mps.current)
    return Pcmd(1 if (roll or pitch) else 0, roll, pitch, yaw, gaz)


def pcmd_to_inputs(pcmd: Pcmd, settings: DroneSettings) -> tuple[float, float, float, float]:
    """The drone side of :func:`inputs_to_pcmd`: ``(vz m/s, roll_cmd rad, pitch_cmd rad, yaw_rate rad/s)``.

    Roll and pitch are ignored unless ``flag`` is set, as on the drone.
    """
    flag, roll, pitch, yaw, gaz = (int(v) for v in pcmd)
    clamp = lambda v: max(-100, min(100, v)) / 100.0  # noqa: E731
    max_tilt_rad = math.radians(settings.max_tilt_deg.current)
    roll_cmd = clamp(roll) * max_tilt_rad if flag else 0.0
    pitch_cmd = clamp(pitch) * max_tilt_rad if flag else 0.0
    yaw_rate = -clamp(yaw) * math.radians(settings.max_rotation_speed_dps.current)  # CW -> CCW
    vz = clamp(gaz) * settings.max_vertical_speed_mps.current
    return vz, roll_cmd, pitch_cmd, yaw_rate


def inputs_to_camera_velocity(
    u, settings: DroneSettings, tilt_deg: float | None = None, pan_deg: float | None = None
) -> tuple[float, float]:
    """Camera.Velocity ``(tilt deg/s, + up; pan deg/s, + right)`` from the planner's gimbal rates.

    Speeds are clamped to the drone's velocity range and rounded to 0.01 deg/s. Given the current
    camera orientation (degrees, drone convention), a rate that would push past the range
    tilt [-83, 17] / pan [-35, 35] is zeroed, so the command ends when the gimbal saturates.
    """
    u = sanitize_inputs(u)
    tilt = math.degrees(u[model.U_TILT_RATE])
    pan = -math.degrees(u[model.U_PAN_RATE])  # CCW (left) -> right
    tmax, pmax = settings.camera_max_tilt_speed_dps, settings.camera_max_pan_speed_dps
    tilt = round(max(-tmax, min(tmax, tilt)), 2)
    pan = round(max(-pmax, min(pmax, pan)), 2)
    if tilt_deg is not None and math.isfinite(tilt_deg):
        lo, hi = CAMERA_TILT_RANGE_DEG
        if (tilt > 0 and tilt_deg >= hi) or (tilt < 0 and tilt_deg <= lo):
            tilt = 0.0
    if pan_deg is not None and math.isfinite(pan_deg):
        lo, hi = CAMERA_PAN_RANGE_DEG
        if (pan > 0 and pan_deg >= hi) or (pan < 0 and pan_deg <= lo):
            pan = 0.0
    return tilt + 0.0, pan + 0.0  # no -0.0


def camera_velocity_to_rates(tilt_dps: float, pan_dps: float, settings: DroneSettings) -> tuple[float, float]:
    """The drone side: Camera.Velocity degrees/s to the planner's ``(tilt_rate, pan_rate)`` rad/s, clamped."""
    if not (math.isfinite(tilt_dps) and math.isfinite(pan_dps)):
        return 0.0, 0.0
    tmax, pmax = settings.camera_max_tilt_speed_dps, settings.camera_max_pan_speed_dps
    tilt = max(-tmax, min(tmax, tilt_dps))
    pan = max(-pmax, min(pmax, pan_dps))
    return math.radians(tilt), -math.radians(pan)


def wrap_angle(a: float) -> float:
    """``a`` wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def unwrap_near(a: float, reference: float) -> float:
    """The angle equal to ``a`` modulo 2 pi that is closest to ``reference`` (keeps yaw continuous)."""
    return reference + wrap_angle(a - reference)


def ned_to_world_velocity(v_north: float, v_east: float, v_down: float, north_yaw_rad: float = 0.0) -> tuple[float, float, float]:
    """SpeedChanged (NED world velocity) to the planner's world ``(vx, vy, vz)``."""
    c, s = math.cos(north_yaw_rad), math.sin(north_yaw_rad)
    return c * v_north + s * v_east, s * v_north - c * v_east, -v_down


def world_to_ned_velocity(vx: float, vy: float, vz: float, north_yaw_rad: float = 0.0) -> tuple[float, float, float]:
    """Inverse of :func:`ned_to_world_velocity`."""
    c, s = math.cos(north_yaw_rad), math.sin(north_yaw_rad)
    return c * vx + s * vy, s * vx - c * vy, -vz


def ned_to_world_attitude(roll: float, pitch: float, yaw: float, north_yaw_rad: float = 0.0) -> tuple[float, float, float]:
    """AttitudeChanged (rad, NED/FRD) to the planner's ``(roll, pitch, yaw)``; yaw wrapped to [-pi, pi)."""
    return roll, -pitch, wrap_angle(north_yaw_rad - yaw)


def world_to_ned_attitude(roll: float, pitch: float, yaw: float, north_yaw_rad: float = 0.0) -> tuple[float, float, float]:
    """Inverse of :func:`ned_to_world_attitude` (NED yaw wrapped to [-pi, pi))."""
    return roll, -pitch, wrap_angle(north_yaw_rad - yaw)


def camera_deg_to_rad(tilt_deg: float, pan_deg: float) -> tuple[float, float]:
    """CameraState orientation (deg, pan + = right) to the planner's ``(tilt, pan)`` rad (pan + = left)."""
    return math.radians(tilt_deg), -math.radians(pan_deg)


def camera_rad_to_deg(tilt_rad: float, pan_rad: float) -> tuple[float, float]:
    """Inverse of :func:`camera_deg_to_rad`."""
    return math.degrees(tilt_rad), -math.degrees(pan_rad)
