"""Every message skyrail sends over Zenoh: tagged, versioned msgspec Structs, encoded as msgpack.

Wire format
-----------
Each message is a msgpack map with a tag field ``type`` (``"plan"``, ``"state"``, ...) and a
schema version ``v``. One Encoder and one Decoder per family are built once, at import.

Schema evolution (msgspec's ``docs/schema-evolution`` rules):

- adding a field *with a default* is backward compatible: older readers ignore it (unknown
  fields are not forbidden on the wire), newer readers fill in the default. ``v`` stays.
- removing a field, renaming it, or changing its type is a breaking change: bump
  ``SCHEMA_VERSION``. A reader rejects versions it does not know (``SUPPORTED_VERSIONS``).

Decoding never raises on bad bytes
----------------------------------
``decode(data, kind, key)`` returns the message, or ``None`` when the payload cannot be used:
garbage, truncated, a message of another type, a shape that does not add up, or an unsupported
schema version. Each drop is counted per key expression in a :class:`DecodeStats` (the
module-wide ``STATS`` unless one is passed in) and logged once per key (later drops on the
same key are only counted), so a stream of garbage cannot flood the log or stop a process.

Floats
------
msgspec accepts NaN and infinities in float fields; these Structs do not reject them. That is
deliberate: a state or plan may carry NaN where a value is unknown. Operator commands
(``FramingCmd``, ``RailCmd``) are *not* validated here either, beyond their types: the agent
checks them (an unknown subject, a rail with fewer than 2 points, a NaN) and answers with a
``CmdReply`` saying why it refused, so such a command must still decode.

Units are SI (m, s, rad) unless a name says otherwise (``_ms``, ``_px``).

One idea, the wire's language, in one file (about 520 lines): the messages and the one codec that gives them their
tags, their version and a decode that never raises are one contract, read together with the rules above.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from typing import Any, Literal, Protocol

import msgspec
import numpy as np

__all__ = [
    "AnyMessage",
    "CmdReply",
    "Command",
    "DecodeStats",
    "DroneStateMsg",
    "FramingCmd",
    "LandCmd",
    "MocapMsg",
    "PlanLike",
    "PlanMsg",
    "RailCmd",
    "SCHEMA_VERSION",
    "TokenTraffic",
    "STATS",
    "SUPPORTED_VERSIONS",
    "SolveStatsMsg",
    "TickMsg",
    "TokenDoneMsg",
    "TokenMsg",
    "decode",
    "encode",
    "event_commands",
]

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
"""The schema version this build writes."""

SUPPORTED_VERSIONS = frozenset({1})
"""The schema versions this build reads; any other ``v`` is dropped and counted."""

MAX_PASSES = 64
"""The most passes a plan message may say its drone is in (one per other drone of a shot)."""

PLAN_MARGIN_MAX_M = 0.3
"""The largest tracking margin a plan may carry (m); a plan with more is refused (see ``agent.edits.check_plan``)."""

Vec3 = tuple[float, float, float]

_WIRE = dict(tag_field="type", kw_only=True, frozen=True)


class _Message(msgspec.Struct, **_WIRE):
    """Base of every wire message: the schema version ``v`` (and the tag ``type``, per subclass)."""

    v: int = SCHEMA_VERSION


# --------------------------------------------------------------------------- agent → everyone
class PlanLike(Protocol):
    """What :meth:`PlanMsg.from_plan` reads of a plan (the planner's ``Plan``), so that this module needs no planner."""

    drone: str
    t0: float
    states: Any
    inputs: Any
    theta: Any
    radius_m: float
    status: str
    slack_max: float
    solve_ms: float


class PlanMsg(_Message, tag="plan", kw_only=True):
    """A drone's horizon plan for one tick, on ``.../plan/<drone>``.

    The arrays are flat, row-major float lists with explicit shape fields:
    ``states`` is (n+1) x nx, ``inputs`` is n x nu, ``theta`` (rail progress, m) is n+1.
    The state order is the vehicle model's ``[px, py, pz, vx, vy, roll, pitch, yaw, tilt, pan]``
    (nx = 10), the input order ``[vz, roll_cmd, pitch_cmd, yaw_rate, tilt_rate, pan_rate]``
    (nu = 6). ``t0`` is the time (s, shot clock) of ``states[0]`` (the moment its first input takes
effect at the drone), ``dt`` the step (s); ``margin_m`` what the drone adds to its collision
radius for its measured tracking error (those who plan against it add it as well).
    A PlanMsg whose lists do not match its shape raises ValueError when built, and is dropped
    when decoded. About 2 KB for n = 20.
    """

    drone: str
    tick: int
    t0: float
    dt: float
    n: int
    nx: int = 10
    nu: int = 6
    states: list[float]
    inputs: list[float]
    theta: list[float]
    radius_m: float
    status: str = "ok"
    slack_max: float = 0.0
    solve_ms: float = 0.0
    margin_m: float = 0.0   # what the drone adds to its radius for its measured tracking error (neighbours add it too)
    slack_near: float = 0.0   # the collision slack its first stages need against the shot's radii: > 0, it cannot
                              # keep clear by itself (drones it yields to help it then)
    passes: dict[str, float] = msgspec.field(default_factory=dict)   # the passes it is in: drone -> sense (+1 / -1;
                                                                     # the pair's other drone takes the same)

    def __post_init__(self) -> None:
        if self.n < 1 or self.nx < 1 or self.nu < 1:
            raise ValueError(f"plan shape must be positive, got n={self.n} nx={self.nx} nu={self.nu}")
        if len(self.passes) > MAX_PASSES:
            raise ValueError(f"plan passes has {len(self.passes)} entries, at most {MAX_PASSES}")
        for name, want in (("states", (self.n + 1) * self.nx), ("inputs", self.n * self.nu), ("theta", self.n + 1)):
            got = len(getattr(self, name))
            if got != want:
                raise ValueError(f"plan {name} has {got} values, expected {want} for n={self.n} nx={self.nx} nu={self.nu}")

    @classmethod
    def from_plan(cls, plan: PlanLike, *, tick: int, dt: float) -> PlanMsg:
        """The message for a planner's ``Plan`` (numpy arrays) at `tick`, with step `dt` (s)."""
        states = np.asarray(plan.states, dtype=float)
        inputs = np.asarray(plan.inputs, dtype=float)
        theta = np.asarray(plan.theta, dtype=float).reshape(-1)
        if states.ndim != 2 or inputs.ndim != 2:
            raise ValueError(f"plan states and inputs must be 2-D, got shapes {states.shape} and {inputs.shape}")
        return cls(
            drone=plan.drone, tick=int(tick), t0=float(plan.t0), dt=float(dt),
            n=int(inputs.shape[0]), nx=int(states.shape[1]), nu=int(inputs.shape[1]),
            states=states.ravel().tolist(), inputs=inputs.ravel().tolist(), theta=theta.tolist(),
            radius_m=float(plan.radius_m), status=str(plan.status),
            slack_max=float(plan.slack_max), solve_ms=float(plan.solve_ms),
            margin_m=float(getattr(plan, "margin_m", 0.0)), slack_near=float(getattr(plan, "slack_near", 0.0)),
            passes={str(k): float(v) for k, v in (getattr(plan, "passes", None) or {}).items()},
        )

    def states_array(self):
        """States as a numpy array of shape (n+1, nx)."""
        return np.asarray(self.states, dtype=float).reshape(self.n + 1, self.nx)

    def inputs_array(self):
        """Inputs as a numpy array of shape (n, nu)."""
        return np.asarray(self.inputs, dtype=float).reshape(self.n, self.nu)


class DroneStateMsg(_Message, tag="state", kw_only=True):
    """A drone's measured state at a tick, on ``.../state/<drone>``.

    ``x`` is the model state (nx = 10, order as in PlanMsg); ``t`` the shot clock (s);
    ``flying_state`` the bridge's ARSDK3 flying state (``"landed"``, ``"takingoff"``,
    ``"hovering"``, ``"flying"``, ``"landing"``, ``"emergency"``, ...); ``battery`` in percent
    (0-100), ``None`` when unknown; ``link_ok`` whether the bridge hears the drone.
    """

    drone: str
    tick: int
    t: float
    x: list[float]
    flying_state: str = "landed"
    battery: float | None = None
    link_ok: bool = True


class SolveStatsMsg(_Message, tag="stats", kw_only=True):
    """One solve's statistics, on ``.../stats/<drone>`` (what ``skyrail monitor`` shows).

    ``framing_px``: pixel distance of the framed subjects from their desired image positions
    (largest over this drone's framing goals); the clearances are those of the report
    contract (``sqrt((p-ps)^T E (p-ps))``, >= 1 is outside; separation in m); ``None`` when
    not applicable. ``failures``: the agent's solver failures so far in this run.
    """

    drone: str
    tick: int
    solve_ms: float
    status: str = "ok"
    slack_max: float = 0.0
    framing_px: float | None = None
    min_subject_clearance: float | None = None
    min_obstacle_clearance: float | None = None
    min_drone_separation_m: float | None = None
    failures: int = 0


# --------------------------------------------------------------------------- scene / mocap
class MocapMsg(_Message, tag="mocap", kw_only=True):
    """A motion-capture measurement of a subject or rigid body, on ``.../mocap/<name>``.

    ``t`` is the shot clock (s) when it was measured (its time stamp); ``position`` in m; ``velocity``
    in m/s when the source knows it; ``at``: the tick (its shot time) the scene published it for,
    when that is later than ``t`` (a simulated capture's latency; None: ``t``).
    """

    name: str
    t: float
    position: Vec3
    velocity: Vec3 | None = None
    at: float | None = None

    @property
    def tick_t(self) -> float:
        """The shot time of the tick this measurement belongs to."""
        return self.t if self.at is None else self.at

    def age(self, t: float) -> float:
        """How old the measurement is at shot time `t` (from its stamp; never negative)."""
        return max(0.0, t - self.t)


# --------------------------------------------------------------------------- coordinator
class TokenMsg(_Message, tag="token", kw_only=True):
    """The planning token, on ``.../token``: `holder` may plan tick `tick` now.

    ``seq`` numbers every hand-out (it grows across ticks); the holder echoes ``tick`` and
    ``seq`` in its ``TokenDoneMsg``. ``deadline_s`` is the holder's budget, in seconds from
    receipt (a relative budget, so no clock is shared between machines). ``t`` is the shot
    clock (s) of the tick.

    ``chain`` names the drones that plan after `holder` in this tick, in order: each takes the
    token straight from its predecessor's ``TokenDoneMsg`` (same tick, seq one more than the
    predecessor's, the same ``deadline_s``), without another ``TokenMsg``; the coordinator sends
    a new ``TokenMsg`` only when that chain breaks (a holder skipped or gone). ``scene``: the
    scene published this tick's motion capture before this token (so a holder waits for it).
    ``group``: the drones of the holder's group this tick, in order (parallel turns: groups that
    cannot meet or see each other within the horizon plan at the same time, each with its own
    token and chain; a holder plans against, and waits for, its group's drones only); empty:
    every drone of the shot.
    """

    shot: str
    tick: int
    t: float = 0.0
    holder: str
    seq: int
    deadline_s: float
    chain: list[str] = []
    scene: bool = False
    group: list[str] = []

    def same_group(self, group: Sequence[str]) -> bool:
        """Whether `group` (another token's) shares a drone with this token's: a token sent again within a group
        replaces that group's chain, not another group's (an empty group is every drone)."""
        return not self.group or not group or not set(self.group).isdisjoint(group)


class TokenDoneMsg(_Message, tag="token_done", kw_only=True):
    """The holder hands the token back, on ``.../token_done``; ``ok`` is false when its solve failed. ``position``:
    where the holder measured itself at its turn (m; the coordinator groups the next tick's turns by it), None
    when it did not plan."""

    holder: str
    tick: int
    seq: int
    ok: bool = True
    position: Vec3 | None = None


class TickMsg(_Message, tag="tick", kw_only=True):
    """The coordinator's clock, on ``.../tick``: tick `tick` starts at shot time `t` (s), step `dt` (s)."""

    tick: int
    t: float
    dt: float
    mode: Literal["lockstep", "realtime"] = "lockstep"


# --------------------------------------------------------------------------- operator commands
class FramingCmd(_Message, tag="cmd.framing", kw_only=True):
    """Change one framing goal of `drone` (``skyrail set framing``); ``None`` keeps the current value.

    ``screen``: desired image position as fractions of width and height; ``distance`` in m.
    """

    drone: str
    subject: str
    screen: tuple[float, float] | None = None
    distance: float | None = None
    weight: float | None = None
    request_id: str


class RailCmd(_Message, tag="cmd.rail", kw_only=True):
    """Replace the rail of `drone` (``skyrail set rail``): points [x, y, z] in m (the agent needs >= 2)."""

    drone: str
    points: list[Vec3]
    request_id: str
    closed: bool = False   # the new rail is a loop


class LandCmd(_Message, tag="cmd.land", kw_only=True):
    """Land `drone`. ``now`` (``skyrail set land``): through its link at once, with or without a coordinator,
    answered once the drone confirmed it; otherwise (a shot's event) the planner flies the descent in its turns."""

    drone: str
    request_id: str
    now: bool = False


def _vec3(p: Any) -> Vec3:
    return (float(p[0]), float(p[1]), float(p[2]))


def event_commands(event: Any, request_prefix: str) -> list[tuple[str, Any]]:
    """The operator commands ``(verb, message)`` of one shot ``[[events]]`` entry, in the order they are applied (rail, framing, land).

    The in-process simulator applies them to its drones as the scene service sends them to the agents.
    """
    out: list[tuple[str, Any]] = []
    n = 0

    def rid() -> str:
        nonlocal n
        n += 1
        return f"{request_prefix}-{n}"

    if event.rail is not None:
        out.append(("rail", RailCmd(drone=event.drone, points=[_vec3(p) for p in event.rail], request_id=rid(),
                                    closed=event.closed)))
    for f in event.framing or []:
        out.append(("framing", FramingCmd(drone=event.drone, subject=f.subject,
                                          screen=None if f.screen is None else (float(f.screen[0]), float(f.screen[1])),
                                          distance=f.distance, weight=f.weight, request_id=rid())))
    if event.land:
        out.append(("land", LandCmd(drone=event.drone, request_id=rid())))
    return out


class CmdReply(_Message, tag="cmd.reply", kw_only=True):
    """The agent's answer to a command: whether it was applied and, if not, why."""

    request_id: str
    drone: str
    applied: bool
    reason: str = ""


TokenTraffic = TokenMsg | TokenDoneMsg
"""The token's messages, decoded as one family (one subscription keeps their order)."""

Command = FramingCmd | RailCmd | LandCmd
"""The operator commands, decoded as one family (one queryable serves ``cmd/<drone>/*``)."""

AnyMessage = (
    PlanMsg | DroneStateMsg | SolveStatsMsg | MocapMsg | TokenMsg | TokenDoneMsg | TickMsg
    | FramingCmd | RailCmd | LandCmd | CmdReply
)
"""Every message (for recorders and replay: decode whatever arrives)."""


# --------------------------------------------------------------------------- codec
def _enc_hook(obj: Any) -> Any:
    """numpy arrays and scalars encode as lists and plain numbers."""
    tolist = getattr(obj, "tolist", None)
    if tolist is not None:
        return tolist()
    raise NotImplementedError(f"cannot encode objects of type {type(obj).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)

_FAMILIES: tuple[Any, ...] = (
    PlanMsg, DroneStateMsg, SolveStatsMsg, MocapMsg, TokenMsg, TokenDoneMsg, TickMsg,
    FramingCmd, RailCmd, LandCmd, CmdReply, Command, TokenTraffic, AnyMessage,
)
_DECODERS: dict[Any, msgspec.msgpack.Decoder] = {kind: msgspec.msgpack.Decoder(kind) for kind in _FAMILIES}


class _Envelope(msgspec.Struct):
    """Just the tag and version of a payload: read only to explain a failed decode."""

    type: Any = None
    v: Any = None


_ENVELOPE = msgspec.msgpack.Decoder(_Envelope)


def encode(msg: _Message) -> bytes:
    """The msgpack bytes of a message."""
    return _ENCODER.encode(msg)


class DecodeStats:
    """Counts of dropped payloads per key expression (thread-safe: Zenoh callbacks decode too).

    At most `max_keys` distinct keys are tracked; drops on further keys are counted under
    ``"<other keys>"``, so garbage on ever new keys cannot grow the table without bound.
    """

    OTHER = "<other keys>"

    def __init__(self, max_keys: int = 1024) -> None:
        self._lock = threading.Lock()
        self._max_keys = max_keys
        self._dropped: dict[str, int] = {}
        self._last: dict[str, str] = {}

    def record(self, key: str, reason: str) -> bool:
        """Count one drop on `key`; True when it is the first on that key (then it is worth a log line)."""
        with self._lock:
            if key not in self._dropped and len(self._dropped) >= self._max_keys:
                key = self.OTHER
            n = self._dropped.get(key, 0)
            self._dropped[key] = n + 1
            self._last[key] = reason
            return n == 0

    def dropped(self, key: str | None = None) -> int:
        """Drops on `key`, or on every key when `key` is None."""
        with self._lock:
            if key is None:
                return sum(self._dropped.values())
            return self._dropped.get(key, 0)

    @property
    def total(self) -> int:
        return self.dropped()

    def by_key(self) -> dict[str, int]:
        """A copy of the per-key drop counts."""
        with self._lock:
            return dict(self._dropped)

    def last_reason(self, key: str) -> str | None:
        """Why the newest payload on `key` was dropped."""
        with self._lock:
            return self._last.get(key)

    def reset(self) -> None:
        with self._lock:
            self._dropped.clear()
            self._last.clear()

    def __repr__(self) -> str:
        return f"DecodeStats(total={self.total}, keys={len(self.by_key())})"


STATS = DecodeStats()
"""The process-wide drop counters (used when ``decode`` gets no ``stats``)."""


def _kind_name(kind: Any) -> str:
    return getattr(kind, "__name__", None) or str(kind)


def _explain(raw: bytes, exc: Exception) -> str:
    """One line on why `raw` did not decode; a foreign schema version is named as such."""
    reason = str(exc).replace("\n", " ")
    if isinstance(exc, msgspec.ValidationError):
        try:
            env = _ENVELOPE.decode(raw)
        except Exception:  # noqa: BLE001 - only an explanation
            env = None
        if env is not None and isinstance(env.v, int) and not isinstance(env.v, bool) and env.v not in SUPPORTED_VERSIONS:
            return f"unsupported schema version {env.v} (this build reads {sorted(SUPPORTED_VERSIONS)})"
    return reason[:200]


def decode(data: Any, kind: Any, key: str = "?", stats: DecodeStats | None = None) -> Any:
    """The message of type `kind` in `data`, or None if it cannot be used (dropped, counted, logged once per `key`).

    `kind` is a message class or a family union (``Command``, ``AnyMessage``); an unknown kind
    is a programming error and raises KeyError. `data` is bytes-like (or a Zenoh ``ZBytes``);
    anything else is dropped like bad bytes. Never raises on the content of `data`.
    """
    try:
        decoder = _DECODERS[kind]
    except (KeyError, TypeError):
        raise KeyError(f"no decoder for {_kind_name(kind)!r}; known: {', '.join(_kind_name(k) for k in _FAMILIES)}") from None
    reason: str
    try:
        raw = data if isinstance(data, (bytes, bytearray, memoryview, int)) or data is None else data.to_bytes()
        if raw is None:
            reason = "no payload"
        elif not isinstance(raw, (bytes, bytearray, memoryview)):
            reason = f"payload is {type(raw).__name__}, not bytes"
        else:
            try:
                msg = decoder.decode(raw)
            except Exception as exc:  # noqa: BLE001 - msgspec.DecodeError/ValidationError and anything odder
                reason = _explain(bytes(raw), exc)
            else:
                if msg.v in SUPPORTED_VERSIONS:
                    return msg
                reason = f"unsupported schema version {msg.v} (this build reads {sorted(SUPPORTED_VERSIONS)})"
    except Exception as exc:  # noqa: BLE001 - a broken to_bytes() or the like: still not our crash
        reason = f"unreadable payload: {exc}"
    stats = STATS if stats is None else stats
    if stats.record(key, reason):
        log.warning("dropped a payload on %s that is not a valid %s: %s (further drops on this key are only counted)",
                    key, _kind_name(kind), reason)
    return None
