"""The DroneLink interface every drone link implements, its state record and errors, and ``open_link`` choosing a link by URI.

URIs::

    fake://[?noise=STD&latency_ms=MS&seed=N&realtime=0|1&takeoff_height=M]
        the simulated twin (:class:`bebop_bridge.fake.FakeLink`); lockstep unless realtime=1
    bebop://HOST[:PORT][?d2c_port=N&link_timeout=S&north_yaw_deg=DEG&name=CONTROLLER]
        a Bebop 2 over ARSDK3 (:class:`bebop_bridge.bebop.BebopLink`); PORT defaults to 44444
    bebop-emulator://[?telemetry_hz=HZ&seed=N&noise=STD&takeoff_height=M]
        a BebopLink to its own in-process :class:`bebop_bridge.emulator.BebopEmulator` on loopback,
        started where ``x0`` says (airborne if above the ground)

Time: a *lockstep* link (``realtime`` False) only moves when told to (:meth:`DroneLink.wait`,
or :meth:`FakeLink.advance`), and its blocking commands advance its own simulated clock; a
real-time link moves with the wall clock and :meth:`DroneLink.wait` sleeps.
"""

from __future__ import annotations

import abc
import importlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any
from urllib.parse import parse_qsl, urlsplit

import numpy as np

from bebop_bridge.mapping import Setting
from vehicle import model

__all__ = [
    "AIRBORNE_STATES",
    "FLYING_STATE_NAMES",
    "DEFAULT_BEBOP_PORT",
    "LinkError",
    "LinkUriError",
    "LinkState",
    "DroneLink",
    "SIMULATED_SCHEMES",
    "is_simulated",
    "open_link",
]

DEFAULT_BEBOP_PORT = 44444

FLYING_STATE_NAMES = (
    "landed", "takingoff", "hovering", "flying", "landing", "emergency",
    "usertakeoff", "motor_ramping", "emergency_landing",
)  # fmt: skip
"""Flying-state names, indexed by ARSDK3's FlyingStateChanged value; ``"unknown"`` before the first report."""

AIRBORNE_STATES = frozenset({"hovering", "flying"})
"""Flying states in which the drone follows piloting inputs."""

SIMULATED_SCHEMES = ("fake", "bebop-emulator")
"""The link schemes that fly a simulated drone (a twin resumed where it was reported, a seed for its noise)."""


def is_simulated(uri: str) -> bool:
    """Whether the link `uri` flies a simulated drone (:data:`SIMULATED_SCHEMES`)."""
    return uri.split("://", 1)[0].lower() in SIMULATED_SCHEMES


class LinkError(RuntimeError):
    """A link failed or the drone did not confirm a command in time; ``str()`` says which and why."""


class LinkUriError(ValueError):
    """A link URI that cannot be used (unknown scheme, missing host, bad option)."""


def _freeze(x: np.ndarray) -> np.ndarray:
    x = np.array(x, dtype=float).reshape(model.NX)
    x.setflags(write=False)
    return x


@dataclass(frozen=True, slots=True)
class LinkState:
    """What a link knows about its drone at one instant.

    ``t``: link time in s (simulated time for a lockstep link, monotonic time since connection
    otherwise); ``x``: the estimated model state ``(NX,)`` in the planner's frame (read-only);
    ``flying_state``: a name of :data:`FLYING_STATE_NAMES` or ``"unknown"``; ``battery_percent``:
    None until reported; ``link_ok``: False before connection, after close and on link loss;
    ``settings``: ``name -> Setting(current, min, max)`` (see :meth:`DroneSettings.as_dict`);
    ``alert``: the drone's alert state name (``"none"`` normally); ``inputs_stale``: the
    watchdog is hovering the drone because no input arrived recently; ``t_meas``: the link time
    that ``x`` describes (a measurement's time stamp: ``t - t_meas`` is its age), None when the
    link cannot tell (then ``x`` is taken as of ``t``).
    """

    t: float
    x: np.ndarray
    flying_state: str
    battery_percent: int | None
    link_ok: bool
    settings: Mapping[str, Setting] = field(default_factory=dict)
    alert: str = "none"
    inputs_stale: bool = False
    t_meas: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", _freeze(self.x))
        object.__setattr__(self, "settings", MappingProxyType(dict(self.settings)))

    @property
    def airborne(self) -> bool:
        """True while the drone follows piloting inputs (hovering or flying)."""
        return self.flying_state in AIRBORNE_STATES

    @property
    def position(self) -> np.ndarray:
        return self.x[model.PX:model.PZ + 1]

    @property
    def age_s(self) -> float:
        """How old ``x`` is (s): 0 when the link gives no time stamp."""
        return 0.0 if self.t_meas is None else max(0.0, self.t - self.t_meas)


class DroneLink(abc.ABC):
    """One drone, whatever carries its commands: connect, fly inputs, read state, take off, land, close.

    Blocking commands (:meth:`takeoff`, :meth:`land`, :meth:`emergency`) return once the drone
    reports the flying state that confirms them and raise :class:`LinkError` with a clear
    message otherwise. Inputs are the planner's ``[vz, roll_cmd, pitch_cmd, yaw_rate,
    tilt_rate, pan_rate]``; a non-finite vector means hover, and inputs older than 0.2 s become
    hover (:class:`bebop_bridge.safety.InputWatchdog`). Piloting inputs act only while the drone
    is hovering or flying.
    """

    uri: str = ""
    realtime: bool = True

    @abc.abstractmethod
    def connect(self, timeout_s: float = 5.0) -> None:
        """Open the link and read the drone's settings; LinkError if that fails within ``timeout_s``."""

    @abc.abstractmethod
    def send_inputs(self, u) -> None:
        """The planner's newest input vector (NU = 6); flown until the next one or until it goes stale."""

    def hover(self) -> None:
        """Hold position: the zero input."""
        self.send_inputs(np.zeros(model.NU))

    @abc.abstractmethod
    def state(self) -> LinkState:
        """The latest state estimate (never blocks)."""

    @abc.abstractmethod
    def takeoff(self, timeout_s: float = 10.0) -> None:
        """Take off and wait until the drone hovers."""

    @abc.abstractmethod
    def land(self, timeout_s: float = 15.0) -> None:
        """Land and wait until the drone reports landed."""

    @abc.abstractmethod
    def emergency(self, timeout_s: float = 3.0) -> None:
        """Cut the motors now and wait until the drone reports emergency (or landed)."""

    @abc.abstractmethod
    def set_position_fix(self, p_world) -> None:
        """An external position measurement (motion capture), planner world frame, metres."""

    @abc.abstractmethod
    def wait(self, duration_s: float) -> None:
        """Let ``duration_s`` of link time pass (a lockstep link simulates it, a real-time one sleeps)."""

    def true_state(self) -> np.ndarray | None:
        """The simulated true state when the drone is simulated (metrics); None for a real drone."""
        return None

    @abc.abstractmethod
    def close(self) -> None:
        """Stop talking to the drone (idempotent). The drone is left as it is: a Bebop hovers."""

    def __enter__(self) -> DroneLink:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- URIs


def _opt_float(key: str, text: str, *, minimum: float | None = None, positive: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        raise LinkUriError(f"option {key}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise LinkUriError(f"option {key}={text!r} must be finite")
    if positive and not value > 0:
        raise LinkUriError(f"option {key}={text!r} must be positive")
    if minimum is not None and value < minimum:
        raise LinkUriError(f"option {key}={text!r} must be >= {minimum:g}")
    return value


def _opt_int(key: str, text: str, lo: int, hi: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise LinkUriError(f"option {key}={text!r} is not an integer") from None
    if not lo <= value <= hi:
        raise LinkUriError(f"option {key}={text!r} must be between {lo} and {hi}")
    return value


def _opt_bool(key: str, text: str) -> bool:
    low = text.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise LinkUriError(f"option {key}={text!r} must be 0 or 1")


# query key -> (constructor keyword, parser)
_Parser = Callable[[str, str], Any]
OptionTable = Mapping[str, tuple[str, _Parser]]


def opt_float(*, minimum: float | None = None, positive: bool = False,
              then: Callable[[float], float] | None = None) -> _Parser:
    """A ?option parser for a finite number (optionally >= minimum or > 0), converted by `then` (units)."""
    def parse(key: str, text: str) -> float:
        value = _opt_float(key, text, minimum=minimum, positive=positive)
        return value if then is None else then(value)

    return parse


def opt_int(lo: int, hi: int) -> _Parser:
    """A ?option parser for an integer in [lo, hi]."""
    return lambda k, v: _opt_int(k, v, lo, hi)


opt_bool: _Parser = _opt_bool


@dataclass(frozen=True)
class LinkDriver:
    """One kind of link, as its module registers it (:func:`register_driver`).

    ``options``: its ``?key=value`` options (query key -> (constructor keyword, parser));
    ``host``: whether its URIs name a host (``bebop://HOST[:PORT]``; else they take none);
    ``open(vehicle, dt_s=, x0=, uri=, host=, port=, **options)``: a link, not yet connected.
    """

    scheme: str
    options: OptionTable
    open: Callable[..., DroneLink]
    host: bool = False
    default_port: int | None = None
    summary: str = ""


DRIVER_MODULES = ("bebop_bridge.fake", "bebop_bridge.bebop", "bebop_bridge.emulator")
"""The modules that register the link drivers, imported on first use (none of them pulls in the solver)."""

_DRIVERS: dict[str, LinkDriver] = {}


def register_driver(driver: LinkDriver) -> None:
    """Make `driver` open the URIs of its scheme (each driver module calls this as it is imported)."""
    _DRIVERS[driver.scheme.lower()] = driver


def drivers() -> dict[str, LinkDriver]:
    """Every registered driver by scheme (the known driver modules are imported first)."""
    for name in DRIVER_MODULES:
        importlib.import_module(name)
    return dict(_DRIVERS)


def _schemes() -> str:
    return ", ".join(f"{d.scheme}://{'HOST[:PORT]' if d.host else ''}" for d in drivers().values())


def _query_options(query: str, table: Mapping[str, tuple[str, _Parser]], uri: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError:
        raise LinkUriError(f"{uri!r}: malformed query {query!r}") from None
    for key, value in pairs:
        if key not in table:
            known = ", ".join(sorted(table)) or "none"
            raise LinkUriError(f"{uri!r}: unknown option {key!r} (known: {known})")
        kw, parse = table[key]
        try:
            out[kw] = parse(key, value)
        except LinkUriError as exc:
            raise LinkUriError(f"{uri!r}: {exc}") from None
    return out


def parse_link_uri(uri: str) -> tuple[str, str | None, int | None, dict[str, Any]]:
    """``(scheme, host, port, constructor options)`` of a link URI; LinkUriError if unusable."""
    if not isinstance(uri, str) or "://" not in uri:
        raise LinkUriError(f"{uri!r} is not a link URI (expected {_schemes()})")
    try:
        parts = urlsplit(uri)
        port = parts.port
    except ValueError as exc:
        raise LinkUriError(f"{uri!r}: {exc}") from None
    scheme = parts.scheme.lower()
    if parts.fragment:
        raise LinkUriError(f"{uri!r}: a link URI has no #fragment")
    driver = drivers().get(scheme)
    if driver is None:
        known = ", ".join(drivers())
        raise LinkUriError(f"{uri!r}: unknown link scheme {parts.scheme!r} (expected one of {known})")
    if not driver.host:
        if parts.netloc or parts.path not in ("", "/"):
            raise LinkUriError(f"{uri!r}: {scheme}:// takes no host or path, only ?options")
        return scheme, None, None, _query_options(parts.query, driver.options, uri)
    host = parts.hostname
    if not host:
        raise LinkUriError(f"{uri!r}: {scheme}:// needs a host, e.g. {scheme}://192.168.42.1")
    if parts.path not in ("", "/"):
        raise LinkUriError(f"{uri!r}: {scheme}:// takes no path")
    if parts.username or parts.password:
        raise LinkUriError(f"{uri!r}: {scheme}:// takes no user or password")
    if port == 0:
        raise LinkUriError(f"{uri!r}: port must be 1..65535")
    return scheme, host, port or driver.default_port, _query_options(parts.query, driver.options, uri)


def open_link(uri: str, vehicle, *, dt_s: float, x0=None, **options: Any) -> DroneLink:
    """A (not yet connected) link for ``uri``; keyword ``options`` go to the link's constructor and override the URI's.

    ``vehicle``: the planner's :class:`protocol.shot.Vehicle`; ``dt_s``: the planner's sampling
    time (a lockstep fake's integration step); ``x0``: where the drone is at connection (the
    fake's and emulator's start state, the Bebop estimator's initial position and heading).
    """
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise LinkUriError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
    scheme, host, port, from_uri = parse_link_uri(uri)
    return drivers()[scheme].open(vehicle, dt_s=dt_s, x0=x0, uri=uri, host=host, port=port, **{**from_uri, **options})
