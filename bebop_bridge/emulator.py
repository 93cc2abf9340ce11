"""A simulated Bebop 2 that speaks ARSDK3 for real, flying the planner's model from the PCMD it receives.

TCP for the discovery handshake, UDP for commands and events.

:class:`EmulatorCore` is the drone without I/O (time passed in): it answers commands,
integrates :class:`bebop_bridge.flight.FlightSim` from PCMD percents mapped back through
:func:`bebop_bridge.mapping.pcmd_to_inputs` (so a BebopLink flying it makes a real round trip),
hovers when PCMD stops, and emits what a Bebop 2 emits: flying states, settings with
current/min/max, battery and alerts (acked, buffer 126), attitude/speed/altitude and camera
orientation on buffer 127 (as a Bebop 2 sends them: at most 5 Hz, and only what changed),
pings every second. ``latency_ms`` makes it as late as a drone over WiFi: the commands it
receives act that much later, and the state it reports is that old. :class:`BebopEmulator` is its
socket shell (threads; port 0 = ephemeral), and ``add_arguments``/``run`` are
``skyrail bebop-emulator``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import select
import socket
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np

from bebop_bridge import arsdk
from bebop_bridge.arsdk import AlertState, ArsdkDecodeError, ArsdkUnknownMessage, Event, FlyingState, Frame
from bebop_bridge.bebop import BebopLink
from bebop_bridge.geofence import DEFAULT_GEOFENCE, Geofence
from bebop_bridge.link import LinkDriver, opt_float, opt_int, register_driver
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
from bebop_bridge.plant import MAX_LATENCY_MS, PLANT_URI_OPTIONS, PlantSpec, plant_from_options
from bebop_bridge.plant import add_arguments as plant_arguments
from bebop_bridge.plant import from_args as plant_from_args
from bebop_bridge.session import ArsdkEndpoint
from protocol.cliargs import finite, port, positive
from protocol.shell import EXIT_BAD_INPUT, EXIT_FAILED, stop_on_signals
from protocol.shot import Vehicle
from vehicle import model

__all__ = ["EmulatorCore", "BebopEmulator", "EmulatedBebopLink", "open_emulated_link", "add_arguments", "run"]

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


class BebopEmulator:
    """:class:`EmulatorCore` on real sockets: TCP discovery on ``port`` (0: ephemeral), UDP commands on ``c2d_port``.

    One controller at a time (a new handshake replaces the previous one). ``refuse_status``
    non-zero refuses every handshake with that status. Other keywords go to the core.
    """

    def __init__(self, vehicle=None, x0=None, *, host: str = "127.0.0.1", port: int = 0, c2d_port: int = 0,
                 refuse_status: int = 0, **core_options: Any) -> None:
        self.core = EmulatorCore(vehicle, x0, **core_options)
        self.host = host
        self._want_port = int(port)
        self._want_c2d = int(c2d_port)
        self.refuse_status = int(refuse_status)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._tcp: socket.socket | None = None
        self._udp: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._bound: tuple[int, int] | None = None
        self.controller: tuple[str, int] | None = None
        self.handshakes = 0
        self.bad_handshakes = 0
        # libARDiscovery's controller sends "qos_mode": 1 (an int); checked: what the last one sent (None: absent
        # or not an int), and how many handshakes came without it
        self.qos_mode: int | None = None
        self.handshakes_without_qos = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> BebopEmulator:
        """Bind both sockets and start serving; returns self. OSError if a port is taken."""
        if self._threads:
            return self
        tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            tcp.bind((self.host, self._want_port))
            tcp.listen(4)
            tcp.settimeout(0.1)
            udp.bind((self.host, self._want_c2d))
        except BaseException:
            tcp.close()
            udp.close()
            raise
        self._tcp, self._udp = tcp, udp
        self._bound = (tcp.getsockname()[1], udp.getsockname()[1])
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._serve_tcp, name="bebop-emulator-tcp", daemon=True),
            threading.Thread(target=self._serve_udp, name="bebop-emulator-udp", daemon=True),
        ]
        for t in self._threads:
            t.start()
        log.info("bebop emulator: discovery on TCP %s:%d, commands on UDP %s:%d", self.host, self.port, self.host, self.c2d_port)
        return self

    def stop(self) -> None:
        """Stop serving and close the sockets (idempotent)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        for s in (self._tcp, self._udp):
            if s is not None:
                s.close()
        self._tcp = self._udp = None

    def __enter__(self) -> BebopEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ observation
    @property
    def port(self) -> int:
        """The bound TCP discovery port (kept after stop)."""
        if self._bound is None:
            raise RuntimeError("bebop emulator not started")
        return self._bound[0]

    @property
    def c2d_port(self) -> int:
        """The bound UDP command port, sent in the handshake reply (kept after stop)."""
        if self._bound is None:
            raise RuntimeError("bebop emulator not started")
        return self._bound[1]

    @property
    def uri(self) -> str:
        return f"bebop://{self.host}:{self.port}"

    @property
    def true_state(self) -> np.ndarray:
        with self._lock:
            return self.core.true_state

    @property
    def flying_state(self) -> str:
        with self._lock:
            return self.core.flying_state

    @property
    def garbage_datagrams(self) -> int:
        with self._lock:
            return self.core.garbage_datagrams

    def stats(self) -> dict[str, Any]:
        with self._lock:
            st = self.core.endpoint.stats
            out: dict[str, Any] = {k: getattr(st, k) for k in st.__dataclass_fields__}
            out.update(unknown_commands=self.core.unknown_commands, bad_commands=self.core.bad_commands,
                       commands=dict(self.core.commands), handshakes=self.handshakes,
                       bad_handshakes=self.bad_handshakes, qos_mode=self.qos_mode,
                       handshakes_without_qos=self.handshakes_without_qos)
            return out

    def arrivals(self) -> list[tuple[float, Frame]]:
        """Every frame received so far with its arrival time (duplicates and dropped ones included)."""
        with self._lock:
            return list(self.core.arrivals)

    def call(self, fn: Callable[[EmulatorCore], Any]) -> Any:
        """Run ``fn(core)`` under the emulator's lock (tests: inspect or poke the core safely)."""
        with self._lock:
            return fn(self.core)

    # ------------------------------------------------------------------ serving
    def _send(self, frames: list[Frame]) -> None:
        udp, dest = self._udp, self.controller
        if not frames or udp is None or dest is None:
            return
        try:
            udp.sendto(arsdk.encode_datagram(frames), dest)
        except OSError as exc:
            log.debug("bebop emulator: send failed: %s", exc)

    def _serve_tcp(self) -> None:
        tcp = self._tcp
        assert tcp is not None
        while not self._stop.is_set():
            try:
                conn, addr = tcp.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            try:
                with conn:
                    self._handshake(conn, addr)
            except OSError as exc:
                log.debug("bebop emulator: handshake connection failed: %s", exc)
            except Exception:  # pragma: no cover - a bug: keep serving, say so
                log.exception("bebop emulator: handshake failed")

    def _handshake(self, conn: socket.socket, addr: tuple[str, int]) -> None:
        deadline = time.monotonic() + 5.0
        buf = b""
        req = None
        while time.monotonic() < deadline and not self._stop.is_set() and len(buf) < 65536:
            conn.settimeout(0.1)
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                continue
            if not chunk:
                break
            buf += chunk
            try:
                req = arsdk.parse_handshake_request(buf)
                break
            except ArsdkDecodeError:
                continue  # incomplete (or bad: decided once the peer stops sending)
        if req is None:
            self.bad_handshakes += 1
            log.warning("bebop emulator: bad handshake from %s: %r", addr[0], buf[:200])
            conn.sendall(arsdk.handshake_reply(-1))
            return
        if self.refuse_status:
            conn.sendall(arsdk.handshake_reply(self.refuse_status))
            return
        with self._lock:
            self.controller = (addr[0], req.d2c_port)
            self.core.start_session(time.monotonic())
            self.handshakes += 1
            self.qos_mode = req.qos_mode
            if req.qos_mode is None:
                self.handshakes_without_qos += 1
        if req.qos_mode is None:
            log.warning("bebop emulator: handshake from %s without an int qos_mode (libARDiscovery sends 1): %r",
                        addr[0], req.raw)
        # the reply's qos_mode, as libARDiscovery reads it back: QoS granted when asked for
        conn.sendall(arsdk.handshake_reply(0, self.c2d_port, qos_mode=1 if req.qos_mode == 1 else 0))
        log.info("bebop emulator: controller %r at %s, telemetry to UDP %d", req.controller_name, addr[0], req.d2c_port)

    def _serve_udp(self) -> None:
        udp = self._udp
        assert udp is not None
        period = self.core.physics_dt_s
        next_tick = time.monotonic()
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select([udp], [], [], max(0.0, next_tick - time.monotonic()))
                if readable:
                    try:
                        data: bytes | None = udp.recvfrom(65535)[0]
                    except OSError:
                        data = None
                    if data is not None:  # an empty datagram is garbage too: counted by the core
                        with self._lock:
                            replies = self.core.receive(data, time.monotonic())
                        self._send(replies)
                now = time.monotonic()
                if now >= next_tick:
                    with self._lock:
                        frames = self.core.tick(now)
                    self._send(frames)
                    next_tick += period
                    if next_tick < now:
                        next_tick = now + period
            except (OSError, ValueError):
                if self._stop.is_set():
                    break
                log.exception("bebop emulator: UDP loop error")
            except Exception:  # pragma: no cover - a bug: keep flying, say so
                log.exception("bebop emulator: UDP loop failed")


# ------------------------------------------------------------------------------ agent-facing helper

_EMULATOR_KWARGS = frozenset({"telemetry_hz", "camera_hz", "latency_ms", "seed", "noise_std", "takeoff_height_m", "settings",
                              "ping_period_s", "pcmd_hold_s", "physics_dt_s", "battery_percent", "ground_z",
                              "geofence", "plant"})


class EmulatedBebopLink(BebopLink):
    """A :class:`BebopLink` that owns the :class:`BebopEmulator` it talks to (started on connect, stopped on close)."""

    def __init__(self, vehicle, *, dt_s: float, x0=None, uri: str = "bebop-emulator://",
                 emulator_options: dict[str, Any] | None = None, **link_options: Any) -> None:
        self.emulator = BebopEmulator(vehicle, x0, **(emulator_options or {}))
        super().__init__("127.0.0.1", 0, vehicle=vehicle, dt_s=dt_s, x0=x0, uri=uri, **link_options)

    def connect(self, timeout_s: float = 5.0) -> None:
        if not self._connected:
            self.emulator.start()
            self.port = self.emulator.port
        try:
            super().connect(timeout_s)
        except BaseException:
            self.emulator.stop()
            raise

    def close(self) -> None:
        super().close()
        self.emulator.stop()

    def true_state(self) -> np.ndarray:
        return self.emulator.true_state


def open_emulated_link(vehicle, *, dt_s: float, x0=None, uri: str = "bebop-emulator://", **options: Any) -> EmulatedBebopLink:
    """A BebopLink to its own emulator on loopback, started at ``x0`` (``bebop-emulator://``).

    Emulator keywords (``telemetry_hz``, ``seed``, ``noise_std``, ``takeoff_height_m``, ...) go
    to the emulator, the rest to the link. ``true_state()`` is the emulator's.
    """
    fence = {k: options.pop(k) for k in ("max_altitude_m", "max_distance_m") if k in options}
    if fence:  # ?max_altitude=M&max_distance=M: the emulated drone's fence (a max distance turns it on)
        d = DEFAULT_GEOFENCE
        options["geofence"] = Geofence(
            d.max_altitude_m._replace(current=fence.get("max_altitude_m", d.max_altitude_m.current)),
            d.max_distance_m._replace(current=fence.get("max_distance_m", d.max_distance_m.current)),
            "max_distance_m" in fence)
    emu = {k: options.pop(k) for k in list(options) if k in _EMULATOR_KWARGS}
    return EmulatedBebopLink(vehicle, dt_s=dt_s, x0=x0, uri=uri, emulator_options=emu, **options)


def _open(vehicle, *, dt_s: float, x0=None, uri: str, host=None, port=None, **options) -> EmulatedBebopLink:
    return open_emulated_link(vehicle, dt_s=dt_s, x0=x0, uri=uri, **plant_from_options(options, uri))


register_driver(LinkDriver(
    scheme="bebop-emulator",
    options={
        "telemetry_hz": ("telemetry_hz", opt_float(positive=True)),
        "latency_ms": ("latency_ms", opt_float(minimum=0.0)),
        "seed": ("seed", opt_int(0, 2**32 - 1)),
        "noise": ("noise_std", opt_float(minimum=0.0)),
        "takeoff_height": ("takeoff_height_m", opt_float(positive=True)),
        "max_altitude": ("max_altitude_m", opt_float(positive=True)),
        "max_distance": ("max_distance_m", opt_float(positive=True)),
        **PLANT_URI_OPTIONS,
    },
    open=_open,
    summary="a BebopLink to its own ARSDK3 emulator on loopback (the real bytes, a simulated drone)",
))


# ------------------------------------------------------------------------------ CLI


def _vec3(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}")
    return values  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``skyrail bebop-emulator``."""
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=port, default=44444, help="TCP discovery port (default 44444; 0: any)")
    parser.add_argument("--c2d-port", type=port, default=0,
                        help="UDP command port announced in the handshake (default 0: any free port; a Bebop uses 54321)")
    parser.add_argument("--start", type=_vec3, default=(0.0, 0.0, 0.0), metavar="X,Y,Z",
                        help="start position in the planner's world, m (above the ground: starts hovering)")
    parser.add_argument("--yaw", type=float, default=0.0, help="start yaw in the planner's world, rad (CCW from +x)")
    parser.add_argument("--telemetry-hz", type=positive, default=5.0,
                        help="the most often attitude/speed/altitude are sent, each only when it changed (default 5, "
                             "a Bebop 2's rate)")
    parser.add_argument("--latency-ms", type=finite, default=0.0, metavar="MS",
                        help=f"commands act MS later and the state is reported MS old (0-{MAX_LATENCY_MS:g}; default 0)")
    parser.add_argument("--noise", type=float, default=0.0, help="std of the noise on reported speeds, m/s")
    parser.add_argument("--seed", type=int, default=0, help="noise seed")
    plant_arguments(parser, measurements=False)


def run(args: argparse.Namespace) -> int:
    """``skyrail bebop-emulator``: serve until SIGINT/SIGTERM; 0 on a clean stop, 1 if it cannot listen."""
    if not math.isfinite(args.yaw) or not (math.isfinite(args.noise) and args.noise >= 0):
        print("skyrail bebop-emulator: --yaw must be finite and --noise >= 0", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not 0 <= args.latency_ms <= MAX_LATENCY_MS:
        print(f"skyrail bebop-emulator: --latency-ms must be from 0 to {MAX_LATENCY_MS:g}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        plant = plant_from_args(args).plant
    except ValueError as exc:
        print(f"skyrail bebop-emulator: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    x0 = model.hover_state(args.start, args.yaw)
    emu = BebopEmulator(None, x0, host=args.host, port=args.port, c2d_port=args.c2d_port,
                        telemetry_hz=args.telemetry_hz, noise_std=args.noise, seed=args.seed, plant=plant,
                        latency_ms=args.latency_ms)
    try:
        emu.start()
    except OSError as exc:
        print(f"skyrail bebop-emulator: cannot listen on {args.host} (TCP {args.port}, UDP {args.c2d_port}): "
              f"{exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILED
    stop = threading.Event()
    try:
        with stop_on_signals(stop):
            print(f"skyrail bebop-emulator: listening on {emu.host} TCP {emu.port} (discovery), UDP {emu.c2d_port} "
                  f"(commands); link: {emu.uri}; {emu.flying_state} at {tuple(args.start)}; Ctrl-C to stop", flush=True)
            while not stop.wait(0.2):
                pass
    finally:
        emu.stop()
    print("skyrail bebop-emulator: stopped", flush=True)
    return 0
