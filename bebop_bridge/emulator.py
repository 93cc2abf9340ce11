"""A simulated Bebop 2 that speaks ARSDK3 for real: the pure drone of :mod:`bebop_bridge.emulator_core` on sockets.

TCP for the discovery handshake, UDP for commands and events. :class:`BebopEmulator` is the
socket shell (threads; port 0 = ephemeral) around :class:`~bebop_bridge.emulator_core.EmulatorCore`
(the drone's ARSDK3 state machine and flight, no I/O, importable from here too),
:class:`EmulatedBebopLink` is the ``bebop-emulator://`` link that owns one, and
``add_arguments``/``run`` are ``skyrail bebop-emulator``.
"""

from __future__ import annotations

import argparse
import logging
import math
import select
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from bebop_bridge import arsdk
from bebop_bridge.arsdk import ArsdkDecodeError, Frame
from bebop_bridge.bebop import BebopLink
from bebop_bridge.emulator_core import BATTERY_DRAIN_PER_S, CONTROLLER_TIMEOUT_S, PCMD_HOLD_S, EmulatorCore
from bebop_bridge.geofence import DEFAULT_GEOFENCE, Geofence
from bebop_bridge.link import LinkDriver, opt_float, opt_int, register_driver
from bebop_bridge.plant import MAX_LATENCY_MS, PLANT_URI_OPTIONS, plant_from_options
from bebop_bridge.plant import add_arguments as plant_arguments
from bebop_bridge.plant import from_args as plant_from_args
from protocol.cliargs import finite, port, positive
from protocol.shell import EXIT_BAD_INPUT, EXIT_FAILED, stop_on_signals
from vehicle import model

__all__ = ["EmulatorCore", "BebopEmulator", "EmulatedBebopLink", "open_emulated_link", "add_arguments", "run",
           "PCMD_HOLD_S", "CONTROLLER_TIMEOUT_S", "BATTERY_DRAIN_PER_S"]   # the core's names: importable from here as before

log = logging.getLogger(__name__)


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
        self._cut = threading.Event()   # the radio link cut: every datagram in and out lost (the drone flies on)
        self.lost_while_cut = 0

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

    def cut_link(self, cut: bool = True) -> None:
        """Cut the radio link (`cut`) or restore it: while cut, every datagram either way is lost, as out of WiFi
        range; the drone itself flies on (no PCMD arrives: it hovers after :data:`PCMD_HOLD_S`)."""
        if cut:
            self._cut.set()
        else:
            self._cut.clear()
        log.info("bebop emulator: link %s", "cut" if cut else "restored")

    @property
    def link_cut(self) -> bool:
        return self._cut.is_set()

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
        if self._cut.is_set():
            self.lost_while_cut += len(frames)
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
                    if data is not None and self._cut.is_set():
                        self.lost_while_cut += 1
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
