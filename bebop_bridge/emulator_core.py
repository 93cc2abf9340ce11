"""The emulated Bebop 2 without I/O: the simulated drone's side of ARSDK3, a state machine driven by datagrams and time.

:class:`EmulatorCore` is the drone without sockets or clock (time passed in): it answers commands,
integrates :class:`bebop_bridge.flight.FlightSim` from PCMD percents mapped back through
:func:`bebop_bridge.mapping.pcmd_to_inputs` (so a BebopLink flying it makes a real round trip),
hovers when PCMD stops, and emits what a Bebop 2 emits: flying states, settings with
current/min/max, battery and alerts (acked, buffer 126), attitude/speed/altitude and camera
orientation on buffer 127 (as a Bebop 2 sends them: at most 5 Hz, and only what changed),
pings every second. ``latency_ms`` makes it as late as a drone over WiFi: the commands it
receives act that much later, and the state it reports is that old. Its socket shell, the
``bebop-emulator://`` link and ``skyrail bebop-emulator`` are :mod:`bebop_bridge.emulator`'s.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter, deque
from collections.abc import Callable

import msgspec
import numpy as np

from bebop_bridge import arsdk
from bebop_bridge.arsdk import AlertState, ArsdkDecodeError, ArsdkUnknownMessage, Event, FlyingState, Frame
from bebop_bridge.geofence import DEFAULT_GEOFENCE, Geofence
from bebop_bridge.mapping import (
    CAMERA_PAN_RANGE_DEG,
    CAMERA_TILT_RANGE_DEG,
    HOVER_PCMD,
    DroneSettings,
    Pcmd,
    Setting,
    camera_rad_to_deg,
    camera_velocity_to_rates,
    pcmd_to_inputs,
    settings_from_vehicle,
    world_to_ned_attitude,
    world_to_ned_velocity,
)
from bebop_bridge.plant import MAX_LATENCY_MS, PlantSpec
from bebop_bridge.session import ArsdkEndpoint
from protocol.shot import Vehicle
from vehicle import model

__all__ = ["EmulatorCore", "PCMD_HOLD_S", "CONTROLLER_TIMEOUT_S", "BATTERY_DRAIN_PER_S"]

log = logging.getLogger(__name__)

PCMD_HOLD_S = 0.3
"""The emulated drone keeps the last PCMD this long, then hovers (a real Bebop: "a very short period")."""
CONTROLLER_TIMEOUT_S = 5.0
BATTERY_DRAIN_PER_S = 1.0 / 15.0
_LOW_BATTERY, _CRITICAL_BATTERY = 20, 5


def _clamp(v: float, lo: float, hi: float) -> float:
    return min(max(v, lo), hi)


def _vehicle_for(vehicle, settings: DroneSettings):
    """The vehicle whose input limits are the drone's current settings."""
    return msgspec.structs.replace(
        vehicle,
        max_tilt=math.radians(settings.max_tilt_deg.current),
        max_vz=settings.max_vertical_speed_mps.current,
        max_yaw_rate=math.radians(settings.max_rotation_speed_dps.current),
        max_gimbal_rate=math.radians(max(settings.camera_max_tilt_speed_dps, settings.camera_max_pan_speed_dps)),
    )


class EmulatorCore:
    """The emulated Bebop 2 without sockets or clock: :meth:`receive` a datagram, :meth:`tick` the time.

    Both return frames to send to the controller. ``north_yaw_rad`` is the planner-world yaw of
    the emulated NED north (see :mod:`bebop_bridge.mapping`). ``drop(frame)`` (tests) loses
    chosen incoming frames as a bad radio would.
    """

    def __init__(
        self,
        vehicle=None,
        x0=None,
        *,
        settings: DroneSettings | None = None,
        geofence: Geofence = DEFAULT_GEOFENCE,
        seed: int = 0,
        noise_std: float = 0.0,
        telemetry_hz: float = 5.0,
        camera_hz: float = 5.0,
        latency_ms: float = 0.0,
        ping_period_s: float = 1.0,
        pcmd_hold_s: float = PCMD_HOLD_S,
        physics_dt_s: float = 0.01,
        takeoff_height_m: float = 1.0,
        north_yaw_rad: float = 0.0,
        battery_percent: float = 100.0,
        ground_z: float = 0.0,
        drop: Callable[[Frame], bool] | None = None,
        plant: PlantSpec | None = None,
    ) -> None:
        if vehicle is None:
            vehicle = Vehicle()
        if not (telemetry_hz > 0 and camera_hz > 0 and ping_period_s > 0 and physics_dt_s > 0):
            raise ValueError("rates and periods must be positive")
        if not (math.isfinite(latency_ms) and 0 <= latency_ms <= MAX_LATENCY_MS):
            raise ValueError(f"latency_ms: from 0 to {MAX_LATENCY_MS:g}, got {latency_ms!r}")
        self.latency_s = float(latency_ms) / 1e3
        self._late_commands: deque[tuple[float, Frame]] = deque()   # (when it acts, the command) with a latency
        self._past: deque[tuple[float, np.ndarray, float]] = deque()   # (t, measured state, vz): what is reported late
        self._sent: dict[type, Event] = {}   # the newest telemetry event of each kind sent (on change only)
        self.base_vehicle = vehicle
        self.settings = settings or settings_from_vehicle(vehicle)
        self.geofence = geofence   # reported with the settings; not enforced on the simulated flight
        if x0 is None:
            x0 = model.hover_state((0.0, 0.0, ground_z))
        from bebop_bridge.flight import FlightSim  # the twin's dynamics (CasADi): not needed to read a URI

        self.flight = FlightSim(x0, _vehicle_for(vehicle, self.settings), noise_std=noise_std, seed=seed,
                                ground_z=ground_z, takeoff_height_m=takeoff_height_m, plant=plant)
        self.ground_z = float(ground_z)
        self.north_yaw_rad = float(north_yaw_rad)
        self.telemetry_period_s = 1.0 / telemetry_hz
        self.camera_period_s = 1.0 / camera_hz
        self.ping_period_s = float(ping_period_s)
        self.pcmd_hold_s = float(pcmd_hold_s)
        self.physics_dt_s = float(physics_dt_s)
        self.battery = float(battery_percent)
        self._user_drop = drop
        self.endpoint = ArsdkEndpoint(drop=self._observe)
        self.arrivals: deque[tuple[float, Frame]] = deque(maxlen=20000)  # every frame received, duplicates included
        self.commands: Counter[str] = Counter()  # accepted (non-duplicate) commands by name
        # what a controller should do as Parrot's own does, checked: the date and time sent before the settings
        # are asked for, and PCMD's timestampAndSeqNum counting up (seq + 1 mod 256, the ms stamp never back)
        self.dated_before_settings: bool | None = None
        self.pcmd_out_of_order = 0
        self._pcmd_stamp: tuple[int, int] | None = None   # (seq, ms) of the newest PCMD
        self.unknown_commands = 0
        self.bad_commands = 0
        self.pcmd = HOVER_PCMD
        self.applied = np.zeros(model.NU)
        self._pcmd_t = -math.inf
        self._cam_rates_dps = (0.0, 0.0)
        self._cam_t = -math.inf
        self._cam_target_deg: tuple[float, float] | None = None
        self._t: float | None = None
        self._now = 0.0
        self._session = False
        self._last_rx: float | None = None
        self._controller_lost = False
        self._reported_fs: FlyingState | None = None
        self._reported_battery: int | None = None
        self._reported_alert = AlertState.NONE
        self._next_telemetry = 0.0
        self._next_camera = 0.0
        self._next_ping = 0.0

    # ------------------------------------------------------------------ properties
    @property
    def true_state(self) -> np.ndarray:
        return self.flight.state

    @property
    def flying_state(self) -> str:
        return self.flight.flying_state.name.lower()

    @property
    def garbage_datagrams(self) -> int:
        return self.endpoint.stats.garbage_datagrams

    def _observe(self, frame: Frame) -> bool:
        self.arrivals.append((self._now, frame))
        return self._user_drop is not None and self._user_drop(frame)

    # ------------------------------------------------------------------ session
    def start_session(self, now_s: float) -> None:
        """A controller completed the handshake: fresh sequence numbers, hover, report from scratch."""
        self.endpoint.reset()
        self._session = True
        self._last_rx = now_s
        self._controller_lost = False
        self.pcmd = HOVER_PCMD
        self._pcmd_t = -math.inf
        self._cam_t = -math.inf
        self._reported_fs = self.flight.flying_state  # the AllStates dump reports it
        self._sent.clear()
        self._late_commands.clear()
        self._next_ping = now_s + self.ping_period_s
        self._next_telemetry = now_s
        self._next_camera = now_s

    def _event(self, event: Event, now_s: float) -> Frame:
        return self.endpoint.outgoing(arsdk.encode_event(event), now_s)

    # ------------------------------------------------------------------ receiving
    def receive(self, data: bytes, now_s: float) -> list[Frame]:
        """One datagram from the controller; returns acks, pongs and any answer to its commands."""
        self._now = now_s
        r = self.endpoint.receive(data)
        if r.data or r.replies or r.acked or r.pongs:
            self._last_rx = now_s
            if self._controller_lost:
                log.info("bebop emulator: controller is back")
                self._controller_lost = False
        out = list(r.replies)
        for f in r.data:
            if self.latency_s > 0:
                self._late_commands.append((now_s + self.latency_s, f))
            else:
                out += self._command(f, now_s)
        return out

    def _command(self, frame: Frame, now_s: float) -> list[Frame]:
        """Obey one command, decoded from the codec's table (every command of the table is handled)."""
        try:
            cmd = arsdk.decode_command(frame.payload)
        except ArsdkUnknownMessage:
            self.unknown_commands += 1
            return []
        except ArsdkDecodeError:  # too short, truncated arguments, a float that is not finite
            self.bad_commands += 1
            return []
        name, args = cmd.name or "", cmd.named()
        self.commands[name] += 1
        fl = self.flight
        match name:
            case "PCMD":
                self.pcmd = Pcmd(*(int(args[k]) for k in Pcmd._fields))  # flag, roll, pitch, yaw, gaz
                self._pcmd_t = now_s
                stamp = int(args["timestamp_and_seq"])
                seq, ms = stamp >> 24, stamp & 0xFFFFFF
                if self._pcmd_stamp is not None:
                    last_seq, last_ms = self._pcmd_stamp
                    if seq != (last_seq + 1) & 0xFF or (ms - last_ms) % (1 << 24) > (1 << 23):
                        self.pcmd_out_of_order += 1
                self._pcmd_stamp = (seq, ms)
            case "TakeOff":
                if fl.takeoff():
                    log.info("bebop emulator: taking off")
            case "Landing":
                if fl.land():
                    log.info("bebop emulator: landing")
            case "Emergency":
                if fl.emergency():
                    log.warning("bebop emulator: emergency, motors cut")
            case "CameraVelocity":
                self._cam_rates_dps = (float(args["tilt"]), float(args["pan"]))
                self._cam_t = now_s
                self._cam_target_deg = None
            case "CameraOrientationV2" | "CameraOrientation":
                self._cam_target_deg = (_clamp(float(args["tilt"]), *CAMERA_TILT_RANGE_DEG),
                                        _clamp(float(args["pan"]), *CAMERA_PAN_RANGE_DEG))
            case "MaxTilt" | "MaxVerticalSpeed" | "MaxRotationSpeed":
                return [self._change_setting(name, float(args["current"]), now_s)]
            case "AllSettings":
                if self.dated_before_settings is None:
                    self.dated_before_settings = self.commands["CurrentDate"] > 0 and self.commands["CurrentTime"] > 0
                return [self._event(e, now_s) for e in (*self._settings_events(), arsdk.AllSettingsChanged())]
            case "AllStates":
                self._reported_fs = fl.flying_state
                self._reported_battery = self._battery_int()
                return [self._event(e, now_s) for e in (*self._states_events(), arsdk.AllStatesChanged())]
            case _:  # FlatTrim, CurrentDate, CurrentTime: accepted, nothing to simulate
                pass
        return []

    def _change_setting(self, name: str, value: float, now_s: float) -> Frame:
        field = {"MaxTilt": "max_tilt_deg", "MaxVerticalSpeed": "max_vertical_speed_mps",
                 "MaxRotationSpeed": "max_rotation_speed_dps"}[name]
        old: Setting = getattr(self.settings, field)
        self.settings = dataclasses.replace(self.settings, **{field: old._replace(current=_clamp(value, old.min, old.max))})
        v = _vehicle_for(self.base_vehicle, self.settings)
        self.flight.vehicle = v
        self.flight.twin.lbu, self.flight.twin.ubu = model.input_bounds(v)
        events = dict(zip(("MaxTilt", "MaxVerticalSpeed", "MaxRotationSpeed"), self._settings_events()[:3]))
        return self._event(events[name], now_s)

    def _settings_events(self) -> tuple[Event, ...]:
        s = self.settings
        return (
            arsdk.MaxTiltChanged(*s.max_tilt_deg),
            arsdk.MaxVerticalSpeedChanged(*s.max_vertical_speed_mps),
            arsdk.MaxRotationSpeedChanged(*s.max_rotation_speed_dps),
            arsdk.MaxAltitudeChanged(*self.geofence.max_altitude_m),
            arsdk.MaxDistanceChanged(*self.geofence.max_distance_m),
            arsdk.NoFlyOverMaxDistanceChanged(int(self.geofence.distance_enforced)),
        )

    def _states_events(self) -> tuple[Event, ...]:
        s = self.settings
        return (
            arsdk.FlyingStateChanged(self.flight.flying_state),
            arsdk.AlertStateChanged(self._reported_alert),
            arsdk.BatteryStateChanged(self._battery_int()),
            *self._telemetry_events(),
            *self._camera_events(),
            arsdk.VelocityRange(s.camera_max_tilt_speed_dps, s.camera_max_pan_speed_dps),
            arsdk.WifiSignalChanged(-40),
        )

    def _changed(self, events: tuple[Event, ...]) -> list[Event]:
        """Of periodic events, those whose values differ from the last of their kind sent (a Bebop reports on change)."""
        out = []
        for e in events:
            if self._sent.get(type(e)) != e:
                self._sent[type(e)] = e
                out.append(e)
        return out

    def _telemetry_events(self) -> tuple[Event, ...]:
        if self.latency_s > 0 and self._past:
            _, x, vz = self._past[0]   # the drone as it was latency_s ago
        else:
            x, vz = self.flight.measure(), self.flight.vz
        vn, ve, vd = world_to_ned_velocity(x[model.VX], x[model.VY], vz, self.north_yaw_rad)
        roll, pitch, yaw = world_to_ned_attitude(x[model.ROLL], x[model.PITCH], x[model.YAW], self.north_yaw_rad)
        return (
            arsdk.AttitudeChanged(roll, pitch, yaw),
            arsdk.SpeedChanged(vn, ve, vd),
            arsdk.AltitudeChanged(float(x[model.PZ]) - self.ground_z),
        )

    def _camera_events(self) -> tuple[Event, ...]:
        x = self.flight.state
        return (arsdk.CameraOrientationV2(*camera_rad_to_deg(x[model.TILT], x[model.PAN])),)

    def _battery_int(self) -> int:
        return int(math.ceil(_clamp(self.battery, 0.0, 100.0)))

    # ------------------------------------------------------------------ time
    def tick(self, now_s: float) -> list[Frame]:
        """Integrate up to ``now_s`` and return what the drone sends meanwhile (events, pings, retries)."""
        self._now = now_s
        if self._t is None:
            self._t = now_s
        if now_s - self._t > 0.5:  # stalled (or suspended): do not replay the gap
            self._t = now_s - 0.5
        while self._t < now_s - 1e-9:
            h = min(self.physics_dt_s, now_s - self._t)
            self._step(self._t, h)
            self._t += h
            if self.latency_s > 0:
                self._past.append((self._t, self.flight.measure(), self.flight.vz))
                while len(self._past) > 1 and self._past[1][0] <= self._t - self.latency_s:
                    self._past.popleft()
        out: list[Frame] = []
        while self._late_commands and self._late_commands[0][0] <= now_s + 1e-9:
            out += self._command(self._late_commands.popleft()[1], now_s)
        if not self._session:
            return []
        if self.flight.flying_state != self._reported_fs:
            # fresh attitude/speed/altitude first, so the state change never comes with stale telemetry
            self._reported_fs = self.flight.flying_state
            out += [self._event(e, now_s) for e in self._telemetry_events()]
            out.append(self._event(arsdk.FlyingStateChanged(self._reported_fs), now_s))
            self._next_telemetry = now_s + self.telemetry_period_s
        battery = self._battery_int()
        if battery != self._reported_battery:
            self._reported_battery = battery
            out.append(self._event(arsdk.BatteryStateChanged(battery), now_s))
            alert = (AlertState.CRITICAL_BATTERY if battery <= _CRITICAL_BATTERY else
                     AlertState.LOW_BATTERY if battery <= _LOW_BATTERY else AlertState.NONE)
            if alert != self._reported_alert:
                self._reported_alert = alert
                out.append(self._event(arsdk.AlertStateChanged(alert), now_s))
        if now_s >= self._next_telemetry:
            out += [self._event(e, now_s) for e in self._changed(self._telemetry_events())]
            self._next_telemetry = max(self._next_telemetry + self.telemetry_period_s, now_s)
        if now_s >= self._next_camera:
            out += [self._event(e, now_s) for e in self._changed(self._camera_events())]
            self._next_camera = max(self._next_camera + self.camera_period_s, now_s)
        if now_s >= self._next_ping:
            out.append(self.endpoint.ping(now_s))
            self._next_ping = now_s + self.ping_period_s
        out += self.endpoint.due(now_s)
        for f in self.endpoint.given_up():
            log.debug("bebop emulator: event buffer %d seq %d never acked", f.buffer_id, f.seq)
        if self._last_rx is not None and not self._controller_lost and now_s - self._last_rx > CONTROLLER_TIMEOUT_S:
            self._controller_lost = True
            log.warning("bebop emulator: nothing from the controller for %.0f s: hovering", CONTROLLER_TIMEOUT_S)
        return out

    def _step(self, t: float, h: float) -> None:
        u = np.zeros(model.NU)
        if t - self._pcmd_t <= self.pcmd_hold_s:
            vz, roll, pitch, yaw_rate = pcmd_to_inputs(self.pcmd, self.settings)
            u[model.U_VZ], u[model.U_ROLL], u[model.U_PITCH], u[model.U_YAW_RATE] = vz, roll, pitch, yaw_rate
        if self._cam_target_deg is not None:
            x = self.flight.twin.x
            tilt_now, pan_now = camera_rad_to_deg(x[model.TILT], x[model.PAN])
            tilt_dps = _clamp((self._cam_target_deg[0] - tilt_now) / h, -self.settings.camera_max_tilt_speed_dps,
                              self.settings.camera_max_tilt_speed_dps)
            pan_dps = _clamp((self._cam_target_deg[1] - pan_now) / h, -self.settings.camera_max_pan_speed_dps,
                             self.settings.camera_max_pan_speed_dps)
            u[model.U_TILT_RATE], u[model.U_PAN_RATE] = camera_velocity_to_rates(tilt_dps, pan_dps, self.settings)
        elif t - self._cam_t <= self.pcmd_hold_s:
            u[model.U_TILT_RATE], u[model.U_PAN_RATE] = camera_velocity_to_rates(*self._cam_rates_dps, self.settings)
        self.applied = u
        was_running = self.flight.flying_state != FlyingState.LANDED
        self.flight.step(u, h)
        if was_running:
            self.battery = max(0.0, self.battery - BATTERY_DRAIN_PER_S * h)
