"""What a Bebop 2's telemetry says of the drone: its decoded ARSDK3 events turned into the planner's state estimate
(:class:`DroneTelemetry`), and when to repeat a camera command (:class:`CameraVelocityRepeater`). Pure: no
sockets, no threads, time passed in; the ``bebop://`` link (:mod:`bebop_bridge.bebop`) is the shell around them.

A Bebop 2 reports no position: the estimate integrates ``SpeedChanged`` (x, y) and takes
``AltitudeChanged`` (z above the take-off point) until a position fix brings an external measurement
(motion capture in a studio). Frames and signs: :mod:`bebop_bridge.mapping`.
"""

from __future__ import annotations

import math

import numpy as np

from bebop_bridge import arsdk
from bebop_bridge.arsdk import (
    AlertState,
    Event,
    FlyingState,
)
from bebop_bridge.geofence import Geofence
from bebop_bridge.mapping import (
    DroneSettings,
    Setting,
    camera_deg_to_rad,
    ned_to_world_attitude,
    ned_to_world_velocity,
    unwrap_near,
)
from vehicle import model

__all__ = ["CAMERA_ZERO_REPEATS", "CameraVelocityRepeater", "DroneTelemetry"]

CAMERA_ZERO_REPEATS = 10
"""Camera.Velocity is sent while non-zero, then this many more times after it becomes zero."""
_EXTRAPOLATE_MAX_S = 0.3


def _state_name(value: int) -> str:
    try:
        return FlyingState(value).name.lower()
    except ValueError:
        return f"unknown({value})"


def _alert_name(value: int) -> str:
    try:
        return AlertState(value).name.lower()
    except ValueError:
        return f"unknown({value})"


class CameraVelocityRepeater:
    """When to send Camera.Velocity: every loop while non-zero, then ``repeats`` zero commands, then nothing."""

    def __init__(self, repeats: int = CAMERA_ZERO_REPEATS) -> None:
        self.repeats = repeats
        self._left = 0

    def step(self, tilt_dps: float, pan_dps: float) -> tuple[float, float] | None:
        """The command to send this loop, or None."""
        if tilt_dps or pan_dps:
            self._left = self.repeats
            return tilt_dps, pan_dps
        if self._left > 0:
            self._left -= 1
            return 0.0, 0.0
        return None


class DroneTelemetry:
    """The controller's picture of the drone, updated from decoded events (no I/O; time passed in).

    ``x0`` (planner frame), when given, is where the drone is at connection: the first
    ``AttitudeChanged`` then calibrates the heading (``north_yaw_rad``) so the drone's yaw reads
    ``x0``'s, and the first ``AltitudeChanged`` calibrates z so the drone is at ``x0``'s height.
    Without ``x0`` the drone starts at the origin, NED north is planner +x (unless
    ``north_yaw_rad`` says otherwise) and z is the altitude above the take-off point.
    """

    def __init__(self, x0=None, north_yaw_rad: float | None = None) -> None:
        self._x = np.zeros(model.NX) if x0 is None else np.array(x0, dtype=float).reshape(model.NX)
        self._x0_yaw = float(self._x[model.YAW])
        self._x0_xy = (float(self._x[model.PX]), float(self._x[model.PY]))
        self._heading_known = north_yaw_rad is not None or x0 is None
        self.north_yaw_rad = float(north_yaw_rad) if north_yaw_rad is not None else 0.0
        self._calibrate_z = x0 is not None
        self.z_offset = 0.0  # z = altitude + z_offset
        self._altitude: float | None = None
        self._v = np.zeros(3)  # world velocity
        self._t_speed: float | None = None
        self._t_z: float | None = None
        self.flying_state = "unknown"
        self.battery_percent: int | None = None
        self.alert = "none"
        self.max_tilt_deg: Setting | None = None
        self.max_vertical_speed_mps: Setting | None = None
        self.max_rotation_speed_dps: Setting | None = None
        self.max_altitude_m: Setting | None = None
        self.max_distance_m: Setting | None = None
        self.no_fly_over_max_distance: bool | None = None
        self.camera_speed_range_dps: tuple[float, float] | None = None
        self.camera_deg: tuple[float, float] | None = None  # drone convention (pan + = right)
        self.all_settings_done = False
        self.all_states_done = False
        self.disconnected = False
        self.events = 0

    # ------------------------------------------------------------------ events
    def apply(self, event: Event, now_s: float) -> None:
        """Fold one decoded event into the picture."""
        self.events += 1
        x = self._x
        match event:
            case arsdk.FlyingStateChanged(state=s):
                self.flying_state = _state_name(int(s))
            case arsdk.AlertStateChanged(state=s):
                self.alert = _alert_name(int(s))
            case arsdk.BatteryStateChanged(percent=p):
                self.battery_percent = int(p)
            case arsdk.AttitudeChanged(roll=r, pitch=p, yaw=y):
                if not all(map(math.isfinite, (r, p, y))):
                    return
                if not self._heading_known:
                    self.north_yaw_rad = self._x0_yaw + y  # so that the yaw reads x0's now
                    self._heading_known = True
                roll, pitch, yaw = ned_to_world_attitude(r, p, y, self.north_yaw_rad)
                x[model.ROLL], x[model.PITCH] = roll, pitch
                x[model.YAW] = unwrap_near(yaw, x[model.YAW])
            case arsdk.SpeedChanged(speed_x=vn, speed_y=ve, speed_z=vd):
                if not all(map(math.isfinite, (vn, ve, vd))) or not self._heading_known:
                    return
                v = np.array(ned_to_world_velocity(vn, ve, vd, self.north_yaw_rad))
                if self._t_speed is not None:
                    h = max(0.0, now_s - self._t_speed)
                    x[model.PX:model.PY + 1] += 0.5 * (self._v[:2] + v[:2]) * h
                    if self._altitude is None:  # no altimeter: integrate vz too
                        x[model.PZ] += 0.5 * (self._v[2] + v[2]) * h
                self._v = v
                self._t_speed = now_s
                x[model.VX], x[model.VY] = v[0], v[1]
            case arsdk.AltitudeChanged(altitude=a):
                if not math.isfinite(a):
                    return
                if self._calibrate_z:
                    self.z_offset = x[model.PZ] - a
                    self._calibrate_z = False
                self._altitude = a
                self._t_z = now_s
                x[model.PZ] = a + self.z_offset
            case arsdk.CameraOrientationV2(tilt=t, pan=p):
                if math.isfinite(t) and math.isfinite(p):
                    self._set_camera(t, p)
            case arsdk.CameraOrientation(tilt=t, pan=p):
                self._set_camera(float(t), float(p))
            case arsdk.MaxTiltChanged(current=c, min=lo, max=hi):
                self.max_tilt_deg = Setting(c, lo, hi)
            case arsdk.MaxVerticalSpeedChanged(current=c, min=lo, max=hi):
                self.max_vertical_speed_mps = Setting(c, lo, hi)
            case arsdk.MaxRotationSpeedChanged(current=c, min=lo, max=hi):
                self.max_rotation_speed_dps = Setting(c, lo, hi)
            case arsdk.MaxAltitudeChanged(current=c, min=lo, max=hi):
                self.max_altitude_m = Setting(c, lo, hi)
            case arsdk.MaxDistanceChanged(current=c, min=lo, max=hi):
                self.max_distance_m = Setting(c, lo, hi)
            case arsdk.NoFlyOverMaxDistanceChanged(should_not_fly_over=v):
                self.no_fly_over_max_distance = bool(v)
            case arsdk.VelocityRange(max_tilt=t, max_pan=p):
                if math.isfinite(t) and math.isfinite(p) and t > 0 and p > 0:
                    self.camera_speed_range_dps = (t, p)
            case arsdk.AllSettingsChanged():
                self.all_settings_done = True
            case arsdk.AllStatesChanged():
                self.all_states_done = True
            case arsdk.Disconnection():
                self.disconnected = True
            case _:
                pass

    def _set_camera(self, tilt_deg: float, pan_deg: float) -> None:
        self.camera_deg = (tilt_deg, pan_deg)
        self._x[model.TILT], self._x[model.PAN] = camera_deg_to_rad(tilt_deg, pan_deg)

    def set_position_fix(self, p_world, now_s: float) -> None:
        """An external position measurement replaces the dead-reckoned one (and re-bases the altitude)."""
        p = np.asarray(p_world, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"a position fix is 3 finite numbers, got {p_world!r}")
        self._x[model.PX:model.PZ + 1] = p
        if self._t_speed is not None:
            self._t_speed = now_s
        if self._altitude is not None:
            self.z_offset = p[2] - self._altitude
        self._calibrate_z = False

    # ------------------------------------------------------------------ outputs
    def reported_at(self, now_s: float) -> float:
        """The time of the newest speed report (or of a position fix since), ``now_s`` before the first or on the ground."""
        if self._t_speed is None or self.flying_state == "landed":
            return now_s
        return min(self._t_speed, now_s)

    def estimate(self, now_s: float) -> np.ndarray:
        """The state estimate at ``now_s``: the position extrapolated (at most 0.3 s) from the last fixes with the last velocity."""
        x = self._x.copy()
        if self._t_speed is not None and self.flying_state != "landed":  # on the ground: nothing to extrapolate
            h = min(max(0.0, now_s - self._t_speed), _EXTRAPOLATE_MAX_S)
            x[model.PX:model.PY + 1] += self._v[:2] * h
            t_z = self._t_z if self._altitude is not None and self._t_z is not None else self._t_speed
            x[model.PZ] += self._v[2] * min(max(0.0, now_s - t_z), _EXTRAPOLATE_MAX_S)
        return x

    def drone_settings(self, fallback_camera_dps: float) -> DroneSettings | None:
        """The settings the mapping uses, or None until the three piloting settings are known."""
        if self.max_tilt_deg is None or self.max_vertical_speed_mps is None or self.max_rotation_speed_dps is None:
            return None
        tilt, pan = self.camera_speed_range_dps or (fallback_camera_dps, fallback_camera_dps)
        return DroneSettings(self.max_tilt_deg, self.max_vertical_speed_mps, self.max_rotation_speed_dps, tilt, pan)

    def geofence(self) -> Geofence | None:
        """The drone's altitude and distance limits, or None until both are reported (the distance is enforced
        only if NoFlyOverMaxDistance said so; unknown counts as enforced)."""
        if self.max_altitude_m is None or self.max_distance_m is None:
            return None
        enforced = True if self.no_fly_over_max_distance is None else self.no_fly_over_max_distance
        return Geofence(self.max_altitude_m, self.max_distance_m, enforced)

    def home(self) -> tuple[float, float, float]:
        """The take-off point in the planner's frame: the position at connection horizontally, the altimeter's zero."""
        return (float(self._x0_xy[0]), float(self._x0_xy[1]), float(self.z_offset))

    def missing_settings(self) -> list[str]:
        names = {"MaxTiltChanged": self.max_tilt_deg, "MaxVerticalSpeedChanged": self.max_vertical_speed_mps,
                 "MaxRotationSpeedChanged": self.max_rotation_speed_dps}
        return [n for n, v in names.items() if v is None]
