"""The distributed runtime's own vocabulary beside ``protocol.messages``, and the plumbing every service shares.

- Messages (versioned, tagged, never raising on decode; drops counted in ``messages.STATS``):
  ``RoundMsg`` (the coordinator's record of a tick, on ``round``), ``TraceMsg`` (one drone's
  tick for the report: true states, inputs, setpoints, rail, times, cost, on ``trace/<drone>``),
  ``HealthMsg`` (a process's dropped-payload counts and counters, on ``health/<process>``),
  ``CutMsg`` (a shot going on air in the live cut, on ``cut``) and ``CutCmd`` / ``CutStatus``
  (the director's take and hand-back, a query on ``cut_cmd``),
  with their keys in :class:`ExtKeys` (plus the ``alive/coordinator`` and ``alive/scene``
  liveliness tokens).
- Service plumbing: :func:`run_service` (an event loop with clean SIGINT/SIGTERM shutdown),
  :func:`reliable_publisher` (BLOCK congestion control for messages that must arrive), opening
  and closing a service's bridge, merging queues.

Used by the agent, the coordinator, the scene, the monitor and the demo launcher.
"""

from __future__ import annotations

import asyncio
import logging
import os
import sys
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import msgspec
import zenoh

from protocol import messages
from protocol.keys import ShotKeys, check_name
from protocol.shell import STOP_SIGNALS
from protocol.zenoh_glue import AsyncBridge, Received, SessionError, open_session

log = logging.getLogger(__name__)

SCENE = "scene"
"""The holder name the scene uses in its ``TokenDoneMsg`` ("ready for this tick")."""
SCENE_SEQ = -1

EXT_VERSION = 1


# =========================================================================== wire extensions
class _Ext(msgspec.Struct, tag_field="type", kw_only=True, frozen=True):
    v: int = EXT_VERSION


class RoundMsg(_Ext, tag="round", kw_only=True):
    """The coordinator's record of one completed tick (``coordinator.ring.TickRecord``), on ``round``.

    ``round_ms``: from the first token hand-out to the tick's completion; ``wall_start``: Unix
    time (s) at which the ring started; the outcome lists name every drone of the order once;
    ``missed_deadlines`` (= ``holder_timeouts`` + ``late_rounds``), ``scene_timeouts`` (ticks
    that started without the scene's go): the run's totals so far. ``started_at``, ``ended_at``:
    ``time.monotonic()`` of the first hand-out and of the last hand-back's arrival (comparable
    with a ``TraceMsg``'s ``token_at``/``done_at`` on one machine only: latency figures).
    ``groups``: the groups the tick planned at the same time, each in order, when there were more
    than one (parallel turns); empty: one group of every drone.
    """

    tick: int
    t: float
    mode: str
    round_ms: float
    wall_start: float
    planned: list[str]
    failed: list[str] = []
    missed: list[str] = []
    left: list[str] = []
    absent: list[str] = []
    missed_deadlines: int = 0
    late_rounds: int = 0
    holder_timeouts: int = 0
    scene_timeouts: int = 0
    started_at: float = 0.0
    ended_at: float = 0.0
    groups: list[list[str]] = []


class TraceMsg(_Ext, tag="trace", kw_only=True):
    """One drone's turn, as the report needs it: the one record of a turn, made by the drone's step
    (``agent.step.DroneLoop.record``), published on ``trace/<drone>`` after the turn, recorded in MCAP,
    and read by the one log builder (``agent.records.shot_log``) in the sim, the demo and a replay.

    ``x_true``: the true state when the drone was measured (sample ``tick``), ``x_next``: after its
    simulated twin advanced to the end of the tick (sample ``tick + 1``); both None for a real
    drone. ``u``: the input applied; ``framing``: the setpoints in force, ``[subject, screen_x,
    screen_y, distance_m, weight]``; ``rail``: the rail points in force, ``rail_version`` counting
    replacements; ``plan_ms``: wall time of the whole planning step (parameters and solve);
    ``turn_ms``: from the token's arrival to the hand-back (what the agent adds to the round);
    ``token_at``, ``done_at``: ``time.monotonic()`` when the token reached the process and when it
    was handed on (comparable between processes on one machine only: latency figures);
    ``neighbour_ticks``: the tick of each other drone's plan this turn planned against;
    ``mocap_seen``: the subjects measured at this tick's time; ``cost``: the stage cost of the true state and the input
    (closed-loop cost); ``failed``: the solve failed (a fallback flew, or a landing went straight down: the
    planner's failures); ``incarnation``: the agent process that flew it ("" in one process).
    """

    drone: str
    tick: int
    t: float
    incarnation: str = ""
    x_true: list[float] | None = None
    x_next: list[float] | None = None
    x_meas: list[float]
    u: list[float]
    status: str
    slack_max: float
    solve_ms: float
    plan_ms: float
    turn_ms: float = 0.0
    token_at: float = 0.0
    done_at: float = 0.0
    cost: float
    framing: list[tuple[str, float, float, float, float]]
    rail_version: int
    rail: list[tuple[float, float, float]]
    neighbour_ticks: dict[str, int] = {}
    mocap_seen: list[str] = []
    u_commanded: list[float] | None = None   # the first input before clipping (None: as ``u``)
    qp_converged: bool = True
    rail_closed: bool = False
    age_ms: float = 0.0      # how old the drone's measured state was when the turn planned from it
    margin_m: float = 0.0    # the collision margin the plan added for the drone's tracking error
    horizon_margin_m: float = 0.0   # ... at its last stage, against actors and obstacles (the tube's end)
    out_of_bounds: bool = False   # the solver proposed a first input beyond the vehicle's limits (a fallback flew)
    failed: bool = False          # the solve failed (older recordings: read from the status, see ``solve_failed``)
    plan_end: list[float] | None = None   # the plan's last state (NX): where the drone means to be, and to look, at the
                                          # end of its horizon (None: older recordings, or no plan)

    @property
    def solve_failed(self) -> bool:
        """The planner failed this turn (a fallback, or a landing it could not plan; a recording from before
        ``failed`` existed: a fallback)."""
        return bool(self.failed) or self.status.startswith("fallback")


class CommandEventMsg(_Ext, tag="command", kw_only=True):
    """An operator command as the drone's agent decided it, on ``command/<drone>`` (recorded with the rest: who was
    asked what, when, and whether it was applied). ``t``: the shot time of the agent's newest tick; ``detail``: the
    command's own fields as JSON text."""

    drone: str
    request_id: str
    verb: str
    applied: bool
    reason: str = ""
    t: float = 0.0
    detail: str = ""


class HealthMsg(_Ext, tag="health", kw_only=True):
    """A process's counters, every second on ``health/<process>``: ``dropped`` undecodable payloads (by key) and more."""

    process: str
    pid: int
    dropped: int
    dropped_by_key: dict[str, int] = {}
    counters: dict[str, int] = {}


class CutMsg(_Ext, tag="cut", kw_only=True):
    """A shot going on air in the live cut, on ``cut`` (the scene publishes one per cut): from shot time ``t``
    (s, the cut's tick ``tick``) ``camera`` is on air, for ``reason``; ``taken``: the director took it (the
    automatic cut is handed back with the next message whose ``taken`` is false)."""

    t: float
    tick: int
    camera: str
    reason: str
    taken: bool = False


CUT_ACTIONS = ("take", "release", "status")


class CutCmd(_Ext, tag="cut.cmd", kw_only=True):
    """The director's word to the live cut, a query on ``cut_cmd``: ``take`` a camera (it stays on air until
    ``release``), ``release`` (hand back to the automatic cut), or ``status`` (change nothing)."""

    action: str
    camera: str = ""


class CutStatus(_Ext, tag="cut.status", kw_only=True):
    """The live cut's answer to a :class:`CutCmd`: ``applied`` (else ``reason`` says why not), the camera on air,
    the camera taken by the director (None: the cut is automatic) and every shot on air so far."""

    applied: bool
    reason: str = ""
    on_air: str | None = None
    taken: str | None = None
    cut: list[CutMsg] = []


ExtMessage = RoundMsg | TraceMsg | HealthMsg | CommandEventMsg | CutMsg | CutCmd | CutStatus
_EXT_ENCODER = msgspec.msgpack.Encoder()
_EXT_DECODERS = {k: msgspec.msgpack.Decoder(k) for k in (RoundMsg, TraceMsg, HealthMsg, CommandEventMsg, CutMsg,
                                                        CutCmd, CutStatus)}


def encode_ext(msg: _Ext) -> bytes:
    return _EXT_ENCODER.encode(msg)


def decode_ext(data: Any, kind: Any, key: str = "?", stats: messages.DecodeStats | None = None) -> Any:
    """Like :func:`protocol.messages.decode` for the extension messages: the message, or None (counted, logged once per key)."""
    decoder = _EXT_DECODERS[kind]
    try:
        raw = data if isinstance(data, (bytes, bytearray, memoryview)) else data.to_bytes()
        msg = decoder.decode(raw)
        if msg.v == EXT_VERSION:
            return msg
        reason = f"unsupported schema version {msg.v} (this build reads [{EXT_VERSION}])"
    except Exception as exc:  # noqa: BLE001 - garbage of any kind is dropped, never raised
        reason = str(exc).replace("\n", " ")[:200]
    stats = messages.STATS if stats is None else stats
    if stats.record(key, reason):
        log.warning("dropped a payload on %s that is not a valid %s: %s (further drops on this key are only counted)",
                    key, kind.__name__, reason)
    return None


@dataclass(frozen=True)
class ExtKeys:
    """The extension keys of one shot (see the module docstring)."""

    keys: ShotKeys

    @property
    def round(self) -> str:
        return f"{self.keys.prefix}/round"

    def trace(self, drone: str) -> str:
        return f"{self.keys.prefix}/trace/{check_name(drone, 'drone name')}"

    @property
    def all_traces(self) -> str:
        return f"{self.keys.prefix}/trace/*"

    def command(self, drone: str) -> str:
        return f"{self.keys.prefix}/command/{check_name(drone, 'drone name')}"

    @property
    def all_commands(self) -> str:
        return f"{self.keys.prefix}/command/*"

    def health(self, process: str) -> str:
        return f"{self.keys.prefix}/health/{check_name(process, 'process name')}"

    @property
    def all_health(self) -> str:
        return f"{self.keys.prefix}/health/*"

    @property
    def cut(self) -> str:
        return f"{self.keys.prefix}/cut"

    @property
    def cut_cmd(self) -> str:
        return f"{self.keys.prefix}/cut_cmd"

    @property
    def coordinator_alive(self) -> str:
        return f"{self.keys.prefix}/alive/coordinator"

    @property
    def scene_alive(self) -> str:
        return f"{self.keys.prefix}/alive/scene"


def agent_process(drone: str) -> str:
    """The process name of `drone`'s agent, as its health key and the studio's access control name it (``agent-<drone>``)."""
    return f"agent-{check_name(drone, 'drone name')}"


def health_message(process: str, counters: dict[str, int]) -> HealthMsg:
    by_key = messages.STATS.by_key()
    return HealthMsg(process=process, pid=os.getpid(), dropped=sum(by_key.values()), dropped_by_key=by_key,
                     counters={k: int(v) for k, v in counters.items()})


async def publish_health(bridge: AsyncBridge, ext: ExtKeys, process: str, counters: Callable[[], dict[str, int]],
                         period_s: float = 1.0) -> None:
    """Publish a :class:`HealthMsg` every `period_s` (a task of every service)."""
    pub = bridge.publisher(ext.health(process), express=False)
    while True:
        pub.put(encode_ext(health_message(process, counters())))
        await asyncio.sleep(period_s)


def drops_line(process: str) -> str:
    """One log line with the undecodable payloads a process dropped."""
    by_key = messages.STATS.by_key()
    total = sum(by_key.values())
    if not total:
        return f"{process}: no undecodable payloads"
    detail = ", ".join(f"{k} {n}" for k, n in sorted(by_key.items()))
    return f"{process}: dropped {total} undecodable payload(s) ({detail})"


# =========================================================================== service plumbing
def run_service(name: str, serve: Callable[[asyncio.Event], Awaitable[int]]) -> int:
    """Run ``serve(stop)`` on a fresh event loop; SIGINT/SIGTERM set `stop` (clean shutdown).

    With ``SKYRAIL_EXIT_WITH_PARENT=1`` in the environment (the demo launcher sets it) the service
    also stops when its parent process dies, so a killed launcher leaves no process behind.
    """

    async def runner() -> int:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for sig in STOP_SIGNALS:
            loop.add_signal_handler(sig, stop.set)
        watcher = None
        if os.environ.get("SKYRAIL_EXIT_WITH_PARENT") == "1":
            parent = os.getppid()

            async def watch_parent() -> None:
                while os.getppid() == parent:
                    await asyncio.sleep(0.5)
                log.warning("%s: the parent process is gone: stopping", name)
                stop.set()

            watcher = loop.create_task(watch_parent())
        try:
            return await serve(stop)
        finally:
            if watcher is not None:
                watcher.cancel()

    try:
        return asyncio.run(runner())
    except SessionError as exc:
        print(f"skyrail {name}: {exc}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        return 130


PLANNING_PRIORITY = zenoh.Priority.INTERACTIVE_HIGH
"""The planning round's messages (tick, mocap, token, token_done, plan): one priority, so their order holds."""
RECORD_PRIORITY = zenoh.Priority.DATA_LOW
"""What is kept for the report (trace, round): a burst of it never delays the planning round."""


def reliable_publisher(bridge: AsyncBridge, key: str, *, express: bool = True, record: bool = False,
                       remote_only: bool = False) -> zenoh.Publisher:
    """A publisher whose messages must arrive: ``CongestionControl.BLOCK`` (Zenoh's default, DROP, discards a message
    that waits more than 1 ms for one of the 2 batches of a link's queue, which a loaded 2-core machine hits).

    For the protocol's own messages: the planning round's (tick, token, token_done, plan, mocap) at
    :data:`PLANNING_PRIORITY`; with ``record`` the records (trace, round) at :data:`RECORD_PRIORITY`,
    so that a slow recorder that fills its queue (BLOCK waits) holds up the records, not the
    round's messages in Zenoh's queues (a record put that waits still holds up its own thread:
    agents publish theirs after the round). Monitoring data (state, stats, health) stays on ``bridge.publisher`` (DROP).
    ``remote_only``: not delivered back to the publishing process. Undeclared when the bridge closes.
    """
    return bridge.publisher(key, express=express, block=True, priority=RECORD_PRIORITY if record else PLANNING_PRIORITY,
                            remote_only=remote_only)


async def open_service_bridge(cfg: zenoh.Config) -> tuple[zenoh.Session, AsyncBridge]:
    session = await asyncio.to_thread(open_session, cfg)
    return session, AsyncBridge(session)


async def close_service_bridge(session: zenoh.Session, bridge: AsyncBridge) -> None:
    bridge.close()
    await asyncio.to_thread(session.close)


async def forward(src: asyncio.Queue, dst: asyncio.Queue, tag: str) -> None:
    """Copy every item of `src` into `dst` as ``Received(tag, item)`` (merges queues into one inbox)."""
    while True:
        item = await src.get()
        dst.put_nowait(Received(tag, item))
