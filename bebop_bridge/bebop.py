"""The ``bebop://`` link: a Parrot Bebop 2 over ARSDK3, its telemetry turned into the planner's state.

TCP discovery handshake, then UDP both ways.

The pure parts are in :mod:`bebop_bridge.telemetry` (:class:`DroneTelemetry`, events -> state
estimate, and :class:`CameraVelocityRepeater`; importable from here too); :class:`BebopLink` is the
socket shell around them and
:class:`bebop_bridge.session.ArsdkEndpoint`: one thread receives (acks every DATA_WITH_ACK
frame, answers pings, drops duplicates, decodes events), one loops every 25 ms (PCMD whether
changed or not, camera velocity, retries of ack'd commands, pings, link-loss check).

A Bebop 2 reports no position: the estimate integrates ``SpeedChanged`` (x, y) and takes
``AltitudeChanged`` (z above the take-off point) until :meth:`BebopLink.set_position_fix`
brings an external measurement (motion capture in a studio). Frames and signs:
:mod:`bebop_bridge.mapping`.

One idea, the link's socket shell, in one file (about 600 lines): its TCP handshake, its two threads and the
commands that wait for the drone's answer share its sockets and its state under one lock; what is pure is in
:mod:`bebop_bridge.telemetry` and :mod:`bebop_bridge.session` already.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import logging
import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from bebop_bridge import arsdk
from bebop_bridge.arsdk import (
    ArsdkDecodeError,
    ArsdkHandshakeRefused,
    Frame,
    HandshakeReply,
)
from bebop_bridge.geofence import Geofence
from bebop_bridge.link import (
    AIRBORNE_STATES,
    DEFAULT_BEBOP_PORT,
    DroneLink,
    LinkDriver,
    LinkError,
    LinkState,
    opt_float,
    opt_int,
    register_driver,
)
from bebop_bridge.mapping import (
    HOVER_PCMD,
    DroneSettings,
    inputs_to_camera_velocity,
    inputs_to_pcmd,
)
from bebop_bridge.safety import STALE_INPUT_S, InputWatchdog, sanitize_inputs
from bebop_bridge.session import ACK_TIMEOUT_S, MAX_RETRIES, ArsdkEndpoint, ping_time
from bebop_bridge.telemetry import (
    CAMERA_ZERO_REPEATS,
    CameraVelocityRepeater,
    DroneTelemetry,
)

__all__ = [
    "LINK_TIMEOUT_S",
    "PCMD_PERIOD_S",
    "CAMERA_ZERO_REPEATS",
    "CameraVelocityRepeater",
    "DroneTelemetry",
    "tcp_handshake",
    "BebopLink",
]

log = logging.getLogger(__name__)

PCMD_PERIOD_S = 0.025
"""libARController's Bebop loop: PCMD every 25 ms, changed or not."""
LINK_TIMEOUT_S = 5.0
"""libARNetworkAL Wi-Fi: nothing received for 5 s = disconnected."""
PING_PERIOD_S = 1.0
_MAX_HANDSHAKE_REPLY = 65536


# ------------------------------------------------------------------------------ handshake
def _mark_cs6(udp: socket.socket) -> None:
    """The drone accepted QoS: mark our datagrams class selector CS6, as libARDiscovery does (best effort)."""
    try:
        if udp.family == socket.AF_INET6:
            udp.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_TCLASS, arsdk.CS6_TOS)
        else:
            udp.setsockopt(socket.IPPROTO_IP, socket.IP_TOS, arsdk.CS6_TOS)
    except OSError as exc:
        log.debug("cannot mark the UDP socket CS6: %s", exc)



def _reply_complete(buf: bytes) -> bool:
    if b"\x00" in buf:
        return True
    try:
        json.loads(buf.decode("utf-8"))
    except (ValueError, RecursionError):
        return False
    return True


def tcp_handshake(sock: socket.socket, d2c_port: int, deadline_s: float, controller_name: str = "skyrail") -> HandshakeReply:
    """The discovery handshake on a connected TCP socket: send the JSON request, read the (NUL-terminated) reply.

    Raises ArsdkHandshakeRefused if the drone refuses, ArsdkDecodeError for a malformed reply,
    TimeoutError if the reply does not come before ``deadline_s`` (time.monotonic), OSError on
    socket errors.
    """
    sock.settimeout(max(0.01, deadline_s - time.monotonic()))
    sock.sendall(arsdk.handshake_request(d2c_port, controller_name))
    buf = b""
    while not _reply_complete(buf):
        left = deadline_s - time.monotonic()
        if left <= 0:
            raise TimeoutError("no handshake reply")
        sock.settimeout(left)
        try:
            chunk = sock.recv(4096)
        except TimeoutError:
            raise TimeoutError("no handshake reply") from None
        if not chunk:
            break  # the drone closed the socket: parse what came
        buf += chunk
        if len(buf) > _MAX_HANDSHAKE_REPLY:
            raise ArsdkDecodeError(f"handshake reply longer than {_MAX_HANDSHAKE_REPLY} bytes")
    if not buf:
        raise ArsdkDecodeError("the drone closed the connection without a handshake reply")
    return arsdk.parse_handshake_reply(buf.split(b"\x00", 1)[0])


# ------------------------------------------------------------------------------ the link


class BebopLink(DroneLink):
    """A Bebop 2 over ARSDK3 (see the module docstring). Real time: :meth:`wait` sleeps.

    ``d2c_port``: our UDP receive port (0: any free port; real controllers use 43210);
    ``north_yaw_rad``: the planner-world yaw of NED north (default: calibrated from ``x0``, see
    :class:`DroneTelemetry`); ``on_link_lost(reason)``: called once, from the link's thread,
    when the link is lost (nothing received for ``link_timeout_s``, or the drone says it
    disconnects).
    """

    realtime = True

    def __init__(
        self,
        host: str,
        port: int = DEFAULT_BEBOP_PORT,
        *,
        vehicle,
        dt_s: float,
        x0=None,
        uri: str | None = None,
        d2c_port: int = 0,
        controller_name: str = "skyrail",
        north_yaw_rad: float | None = None,
        link_timeout_s: float = LINK_TIMEOUT_S,
        pcmd_period_s: float = PCMD_PERIOD_S,
        ping_period_s: float = PING_PERIOD_S,
        watchdog_s: float = STALE_INPUT_S,
        on_link_lost: Callable[[str], None] | None = None,
        drop: Callable[[Frame], bool] | None = None,
    ) -> None:
        self.host = host
        self.port = int(port)
        self.uri = uri or f"bebop://{host}:{port}"
        self.vehicle = vehicle
        self.dt_s = float(dt_s)
        self.d2c_port = int(d2c_port)
        self.controller_name = controller_name
        self.link_timeout_s = float(link_timeout_s)
        self.pcmd_period_s = float(pcmd_period_s)
        self.ping_period_s = float(ping_period_s)
        self.on_link_lost = on_link_lost
        self._fallback_camera_dps = math.degrees(vehicle.max_gimbal_rate)
        self._telemetry = DroneTelemetry(x0, north_yaw_rad)
        self._endpoint = ArsdkEndpoint(drop=drop)
        self._watchdog = InputWatchdog(watchdog_s)
        self._camera = CameraVelocityRepeater()
        self._cond = threading.Condition(threading.RLock())
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._udp: socket.socket | None = None
        self._drone_addr: tuple[str, int] | None = None
        self._connected = False
        self._closed = False
        self._link_ok = False
        self._lost_reason = ""
        self._force_hover = False
        self._given_up: set[tuple[int, int]] = set()
        self._t0 = time.monotonic()
        self._last_rx = self._t0
        self._next_ping = self._t0
        self.rtt_s: float | None = None
        self.foreign_datagrams = 0
        self.bad_events = 0
        self.unknown_events = 0
        self.send_errors = 0
        self.pcmd_sent = 0
        self.qos_mode = 0   # the drone's answer to our handshake's qos_mode (1: datagrams marked CS6)
        self._pcmd_t0 = time.monotonic()   # PCMD's timestampAndSeqNum: ms since the link was made, and a seq

    # ------------------------------------------------------------------ connection
    def connect(self, timeout_s: float = 5.0) -> None:
        with self._cond:
            if self._closed:
                raise LinkError(f"{self.uri}: link is closed")
            if self._connected:
                return
        deadline = time.monotonic() + timeout_s
        try:
            self._open(deadline, timeout_s)
            self._start_threads()
            self._read_settings(deadline, timeout_s)
        except BaseException:
            self._shutdown()
            raise
        with self._cond:
            self._connected = True
        s = self._settings()
        assert s is not None
        log.info("%s: connected; max tilt %.1f deg, max vertical speed %.2f m/s, max rotation speed %.1f deg/s",
                 self.uri, s.max_tilt_deg.current, s.max_vertical_speed_mps.current, s.max_rotation_speed_dps.current)
        self._check_limits(s)

    def _open(self, deadline: float, timeout_s: float) -> None:
        where = f"{self.host}:{self.port}"
        try:
            tcp = socket.create_connection((self.host, self.port), timeout=max(0.01, deadline - time.monotonic()))
        except ConnectionRefusedError:
            raise LinkError(f"{self.uri}: cannot connect: nothing listens on TCP {where} "
                            "(is the drone on, and this machine on its Wi-Fi?)") from None
        except TimeoutError:
            raise LinkError(f"{self.uri}: cannot connect: no answer from TCP {where} within {timeout_s:g} s") from None
        except OSError as exc:
            raise LinkError(f"{self.uri}: cannot connect to TCP {where}: {exc.strerror or exc}") from None
        with tcp:
            local_ip = tcp.getsockname()[0]
            drone_ip = tcp.getpeername()[0]
            udp = socket.socket(tcp.family, socket.SOCK_DGRAM)  # the family that reached the drone (IPv4 or IPv6)
            try:
                udp.bind((local_ip, self.d2c_port))
                reply = tcp_handshake(tcp, udp.getsockname()[1], deadline, self.controller_name)
            except ArsdkHandshakeRefused as exc:
                udp.close()
                raise LinkError(f"{self.uri}: the drone refused the connection (handshake status {exc.status}; "
                                "is another controller connected?)") from None
            except ArsdkDecodeError as exc:
                udp.close()
                raise LinkError(f"{self.uri}: bad handshake reply: {exc}") from None
            except TimeoutError:
                udp.close()
                raise LinkError(f"{self.uri}: the drone accepted TCP but sent no handshake reply "
                                f"within {timeout_s:g} s") from None
            except OSError as exc:
                udp.close()
                raise LinkError(f"{self.uri}: handshake failed: {exc.strerror or exc}") from None
        udp.settimeout(0.1)
        if reply.qos_mode == 1:
            _mark_cs6(udp)
        self.qos_mode = reply.qos_mode
        with self._cond:
            self._endpoint.reset()  # a new session: sequence numbers and duplicates start over
            self._telemetry.all_settings_done = self._telemetry.all_states_done = False
            self._udp = udp
            self._drone_addr = (drone_ip, reply.c2d_port)
            now = time.monotonic()
            self._t0 = now
            self._last_rx = now
            self._next_ping = now + self.ping_period_s
            self._link_ok = True
        log.info("%s: handshake accepted, commands to UDP %s:%d, telemetry on UDP %s:%d",
                 self.uri, drone_ip, reply.c2d_port, local_ip, udp.getsockname()[1])

    def _start_threads(self) -> None:
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._rx_loop, name=f"bebop-rx {self.host}", daemon=True),
            threading.Thread(target=self._tx_loop, name=f"bebop-tx {self.host}", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _read_settings(self, deadline: float, timeout_s: float) -> None:
        # as Parrot's own controller opens a session: the date and time first (the drone stamps its media and
        # logs with them), then every setting and state
        now = datetime.datetime.now().astimezone()
        self._send_command(arsdk.current_date(now.strftime("%Y-%m-%d")))
        self._send_command(arsdk.current_time(now.strftime("T%H%M%S%z")))
        self._send_command(arsdk.all_settings())  # both retried until acked (the table's RETRY)
        self._send_command(arsdk.all_states())
        tel = self._telemetry
        with self._cond:
            while not (tel.all_settings_done and tel.all_states_done):
                left = deadline - time.monotonic()
                if left <= 0:
                    got = "no events at all" if tel.events == 0 else f"{tel.events} event(s)"
                    raise LinkError(f"{self.uri}: handshake accepted, but the drone did not send its settings and "
                                    f"states within {timeout_s:g} s ({got})")
                self._cond.wait(min(left, 0.05))
            missing = tel.missing_settings()
            if missing:
                raise LinkError(f"{self.uri}: the drone did not report {', '.join(missing)}; "
                                "cannot map inputs without its limits")
            if tel.camera_speed_range_dps is None:
                log.warning("%s: no CameraState.VelocityRange: assuming %.1f deg/s", self.uri, self._fallback_camera_dps)

    def _check_limits(self, s: DroneSettings) -> None:
        v = self.vehicle
        pairs = (("max tilt", math.degrees(v.max_tilt), s.max_tilt_deg.current, "deg"),
                 ("max vertical speed", v.max_vz, s.max_vertical_speed_mps.current, "m/s"),
                 ("max rotation speed", math.degrees(v.max_yaw_rate), s.max_rotation_speed_dps.current, "deg/s"))
        for name, planner, drone, unit in pairs:
            if drone < planner * (1 - 1e-3):  # float32 settings: ignore rounding
                log.warning("%s: the drone's %s is %.2f %s, below the planner's %.2f %s: larger inputs are clamped",
                            self.uri, name, drone, unit, planner, unit)

    def close(self) -> None:
        with self._cond:
            self._closed = True
        self._shutdown()

    def _shutdown(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads = []
        with self._cond:
            if self._udp is not None:
                self._udp.close()
                self._udp = None
            self._connected = False
            self._link_ok = False
            self._cond.notify_all()

    # ------------------------------------------------------------------ threads
    def _send(self, frames: list[Frame]) -> None:
        udp, addr = self._udp, self._drone_addr
        if not frames or udp is None or addr is None:
            return
        try:
            udp.sendto(arsdk.encode_datagram(frames), addr)
        except OSError as exc:
            self.send_errors += 1
            log.debug("%s: send failed: %s", self.uri, exc)

    def _rx_loop(self) -> None:
        udp = self._udp
        assert udp is not None and self._drone_addr is not None
        drone_ip = self._drone_addr[0]
        while not self._stop.is_set():
            try:
                data, addr = udp.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    break
                continue
            if addr[0] != drone_ip:
                self.foreign_datagrams += 1
                continue
            try:
                self._on_datagram(data)
            except Exception:  # pragma: no cover - a bug: keep receiving, say so
                log.exception("%s: failed to process a datagram", self.uri)

    def _on_datagram(self, data: bytes) -> None:
        now = time.monotonic()
        with self._cond:
            r = self._endpoint.receive(data)
            if r.data or r.replies or r.acked or r.pongs:
                self._last_rx = now
            for f in r.data:
                try:
                    event = arsdk.decode_event(f.payload)
                except ArsdkDecodeError:
                    self.bad_events += 1
                    continue
                if event is None:
                    self.unknown_events += 1
                    continue
                self._telemetry.apply(event, now)
            for p in r.pongs:
                sent = ping_time(p.payload)
                if sent is not None and 0 <= now - sent < 60:
                    self.rtt_s = now - sent
            self._send(r.replies)
            self._cond.notify_all()

    def _tx_loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                lost = self._tx_once(time.monotonic())
                if lost and self.on_link_lost is not None:
                    self.on_link_lost(lost)
            except Exception:  # pragma: no cover - a bug (or a failing callback): keep looping, say so
                log.exception("%s: sender loop failed", self.uri)
            next_t += self.pcmd_period_s
            delay = next_t - time.monotonic()
            if delay < -self.pcmd_period_s:  # late by more than a period: resynchronise
                next_t = time.monotonic()
                delay = 0.0
            if delay > 0 and self._stop.wait(delay):
                break

    def _tx_once(self, now: float) -> str | None:
        """One 25 ms loop; returns the reason if the link was just lost."""
        with self._cond:
            tel = self._telemetry
            u = self._watchdog.command(now)
            settings = self._settings()
            frames: list[Frame] = []
            if settings is None:
                pcmd = HOVER_PCMD
            elif self._force_hover or tel.flying_state not in AIRBORNE_STATES:
                pcmd = HOVER_PCMD
            else:
                pcmd = inputs_to_pcmd(u, settings)
            stamp = arsdk.pcmd_timestamp_and_seq(int((now - self._pcmd_t0) * 1000.0), self.pcmd_sent)
            frames.append(self._endpoint.outgoing(arsdk.pcmd(*pcmd, stamp), now))
            self.pcmd_sent += 1
            if settings is not None:
                tilt_deg, pan_deg = tel.camera_deg or (None, None)
                cam = self._camera.step(*inputs_to_camera_velocity(u, settings, tilt_deg, pan_deg))
                if cam is not None:
                    frames.append(self._endpoint.outgoing(arsdk.camera_velocity(*cam), now))
            frames += self._endpoint.due(now)
            for f in self._endpoint.given_up():
                self._given_up.add((f.buffer_id, f.seq))
                log.warning("%s: no ack for frame buffer %d seq %d after %d retries: given up",
                            self.uri, f.buffer_id, f.seq, MAX_RETRIES)
            if now >= self._next_ping:
                frames.append(self._endpoint.ping(now))
                self._next_ping = now + self.ping_period_s
            self._send(frames)
            return self._check_link(now)

    def _check_link(self, now: float) -> str | None:
        silent = now - self._last_rx
        if self._telemetry.disconnected:
            reason = "the drone announced a disconnection"
        elif silent > self.link_timeout_s:
            reason = f"nothing received from the drone for {silent:.1f} s"
        else:
            if not self._link_ok and self._udp is not None:
                log.warning("%s: link restored", self.uri)
                self._link_ok = True
                self._cond.notify_all()
            return None
        if self._link_ok:
            self._link_ok = False
            self._lost_reason = reason
            log.error("%s: link lost: %s", self.uri, reason)
            self._cond.notify_all()
            return reason
        return None

    # ------------------------------------------------------------------ commands
    def _settings(self) -> DroneSettings | None:
        return self._telemetry.drone_settings(self._fallback_camera_dps)

    def _require_connected(self, what: str) -> None:
        if not self._connected:
            raise LinkError(f"{self.uri}: cannot {what}: link {'closed' if self._closed else 'not connected'}")

    def _send_command(self, message: arsdk.Outgoing) -> Frame:
        with self._cond:
            frame = self._endpoint.outgoing(message, time.monotonic())
            self._given_up.discard((frame.buffer_id, frame.seq))
            self._send([frame])
            return frame

    def _wait_for(self, what: str, done: Callable[[str], bool], timeout_s: float, frame: Frame) -> None:
        deadline = time.monotonic() + timeout_s
        key = (frame.buffer_id, frame.seq)
        with self._cond:
            while not done(self._telemetry.flying_state):
                if key in self._given_up:
                    raise LinkError(f"{self.uri}: {what}: the drone did not acknowledge the command "
                                    f"({MAX_RETRIES} retries, {ACK_TIMEOUT_S * 1e3:.0f} ms apart)")
                if not self._connected:
                    raise LinkError(f"{self.uri}: {what}: link closed while waiting for the drone")
                if not self._link_ok:
                    raise LinkError(f"{self.uri}: {what}: link lost ({self._lost_reason})")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LinkError(f"{self.uri}: {what} not confirmed within {timeout_s:g} s "
                                    f"(flying state: {self._telemetry.flying_state})")
                self._cond.wait(min(left, 0.05))

    def takeoff(self, timeout_s: float = 10.0) -> None:
        self._require_connected("takeoff")
        with self._cond:
            if self._telemetry.flying_state in AIRBORNE_STATES:
                return
            self._force_hover = False
            self._watchdog.reset()
            frame = self._send_command(arsdk.takeoff())
            self._wait_for("takeoff", lambda fs: fs in AIRBORNE_STATES, timeout_s, frame)

    def land(self, timeout_s: float = 15.0) -> None:
        self._require_connected("land")
        with self._cond:
            if self._telemetry.flying_state == "landed":
                return
            self._force_hover = True  # a positive gaz would cancel the landing
            frame = self._send_command(arsdk.landing())
            self._wait_for("land", lambda fs: fs == "landed", timeout_s, frame)

    def emergency(self, timeout_s: float = 3.0) -> None:
        self._require_connected("emergency")
        with self._cond:
            self._force_hover = True
            frame = self._send_command(arsdk.emergency())  # buffer 12: retried until acked
            self._wait_for("emergency", lambda fs: fs in ("emergency", "landed"), timeout_s, frame)

    # ------------------------------------------------------------------ inputs and state
    def send_inputs(self, u) -> None:
        u = sanitize_inputs(u)
        with self._cond:
            self._require_connected("send inputs")
            self._watchdog.feed(u, time.monotonic())

    def state(self) -> LinkState:
        """The drone's state as of its newest speed report (``t_meas``: when that came; the agent flies it on from
        there through the inputs it sent), or now on the ground."""
        now = time.monotonic()
        with self._cond:
            tel = self._telemetry
            s = self._settings()
            t_ref = tel.reported_at(now)
            return LinkState(
                t=now - self._t0,
                x=tel.estimate(t_ref),
                t_meas=t_ref - self._t0,
                flying_state=tel.flying_state,
                battery_percent=tel.battery_percent,
                link_ok=self._connected and self._link_ok,
                settings=s.as_dict() if s is not None else {},
                alert=tel.alert,
                inputs_stale=self._watchdog.stale(now),
            )

    def set_position_fix(self, p_world) -> None:
        with self._cond:
            self._telemetry.set_position_fix(p_world, time.monotonic())

    def wait(self, duration_s: float) -> None:
        time.sleep(max(0.0, duration_s))

    @property
    def stats(self) -> dict[str, Any]:
        """Counters of the link (datagrams, garbage, duplicates, acks, pcmd sent, ...)."""
        with self._cond:
            st = self._endpoint.stats
            out: dict[str, Any] = dataclasses.asdict(st)
            out.update(foreign_datagrams=self.foreign_datagrams, bad_events=self.bad_events,
                       unknown_events=self.unknown_events, send_errors=self.send_errors,
                       pcmd_sent=self.pcmd_sent, rtt_s=self.rtt_s)
            return out

    @property
    def local_port(self) -> int | None:
        """Our UDP receive (d2c) port once connected."""
        udp = self._udp
        return udp.getsockname()[1] if udp is not None else None

    def geofence(self) -> tuple[Geofence, tuple[float, float, float]] | None:
        """The drone's reported altitude and distance limits and its home (take-off point, planner frame), or None."""
        with self._cond:
            fence = self._telemetry.geofence()
            return None if fence is None else (fence, self._telemetry.home())

    def camera_deg(self) -> tuple[float, float] | None:
        """The last reported camera orientation in the drone's convention (deg, pan + = right)."""
        with self._cond:
            return self._telemetry.camera_deg


def _open(vehicle, *, dt_s: float, x0=None, uri: str, host: str, port: int, **options) -> BebopLink:
    return BebopLink(host, port, vehicle=vehicle, dt_s=dt_s, x0=x0, uri=uri, **options)


register_driver(LinkDriver(
    scheme="bebop",
    options={
        "d2c_port": ("d2c_port", opt_int(0, 65535)),
        "link_timeout": ("link_timeout_s", opt_float(positive=True)),
        "north_yaw_deg": ("north_yaw_rad", opt_float(then=math.radians)),
        "name": ("controller_name", lambda k, v: v),
    },
    open=_open,
    host=True,
    default_port=DEFAULT_BEBOP_PORT,
    summary="a Parrot Bebop 2 over ARSDK3 (UDP)",
))
