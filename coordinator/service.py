"""``skyrail coordinator``: the token ring (:mod:`coordinator.ring`) and the shot clock in a thin Zenoh service.

The tick protocol (lockstep and real time)
------------------------------------------
For each tick ``i`` (shot time ``t = i * dt``):

1. the coordinator publishes ``TickMsg(i, t, dt, mode)`` on ``tick``;
2. the scene applies the ``[[events]]`` due at ``t`` (as operator-command queries to the agents,
   waiting for each ``CmdReply``), publishes a ``MocapMsg`` for every subject at ``t`` and then
   says it is ready with ``TokenDoneMsg(holder="scene", tick=i, seq=-1)`` on ``token_done/scene``.
   The coordinator waits for that (at most ``scene_timeout_s``; not at all while no scene is
   alive, see the ``alive/scene`` token below);
3. the drones are split into groups that cannot meet or see each other within the horizon
   (:func:`vehicle.reach.groups`, from where each holder measured itself in its last turn, its
   ``TokenDoneMsg.position``; at the shot's start from the rails' starts; unknown: one group with
   every drone), and each group's ring (:class:`coordinator.groups.GroupRing`) hands its token
   round its live members in the shot's drone order, all groups at once (``--sequential``: one
   group, the paper's order over every drone):
   ``TokenMsg(holder, tick, seq, deadline_s=budget)`` on ``token``; the holder plans, publishes
   its plan, and answers ``TokenDoneMsg(holder, tick, seq, ok)``. The token names the holders
   after it (``chain``): each of those takes the token from its predecessor's done directly, so
   a hand-over is one message from agent to agent, not two through the coordinator; the
   coordinator follows along (deadlines run from each done). A holder that misses its deadline
   or whose liveliness token vanishes is skipped and recorded, and the next holder then gets an
   explicit token with a fresh chain; one that (re)appears takes part from the next tick;
4. when every live member has planned or been skipped the tick is complete: the coordinator
   publishes its record, a :class:`RoundMsg` on ``round``.

Because every message of one tick follows the one before it through the same router, an agent
that receives its token already holds that tick's mocap, the replies to that tick's events and
the plans of the drones before it (see ``agent/service.py``).

Lockstep (default): the next tick starts when the previous one is complete; with no agent alive
the clock waits. Real time (``--realtime``): a tick starts every ``dt`` of wall time; a tick
that comes while the previous one still runs is a late round: counted in ``missed_deadlines``
and dropped, never queued. After the shot's last tick the coordinator exits 0.

A coordinator that starts while agents are flying resumes after the newest tick they report
(their ``DroneStateMsg``), unless ``--start-tick`` says otherwise.

Wire extensions
---------------
The messages and keys below are not (yet) in ``protocol/``; they follow its rules (tagged
msgspec Structs with a schema version ``v``, decoded without ever raising, drops counted per key
in :data:`protocol.messages.STATS`) and are meant to move there:

=====================================  ============  ==========================================
``skyrail/<shot>/round``               pub/sub       :class:`RoundMsg`: the coordinator's record of a tick
``skyrail/<shot>/trace/<drone>``       pub/sub       :class:`TraceMsg`: what the report needs of a drone's tick
``skyrail/<shot>/health/<process>``    pub/sub       :class:`HealthMsg`: a process's counters, every second
``skyrail/<shot>/alive/coordinator``   liveliness    the coordinator runs
``skyrail/<shot>/alive/scene``         liveliness    the scene runs
=====================================  ============  ==========================================
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

from coordinator.groups import GroupRing
from coordinator.ring import SendToken, TickComplete
from protocol.keys import ShotKeys, name_of
from protocol.messages import PLAN_MARGIN_MAX_M, DroneStateMsg, TickMsg, TokenDoneMsg, TokenMsg, encode
from protocol.runtime import (  # noqa: F401 - re-exported for the services
    EXT_VERSION,
    SCENE,
    SCENE_SEQ,
    ExtKeys,
    HealthMsg,
    RoundMsg,
    TraceMsg,
    close_service_bridge,
    decode_ext,
    drops_line,
    encode_ext,
    forward,
    health_message,
    open_service_bridge,
    publish_health,
    reliable_publisher,
    run_service,
)
from protocol.zenoh_glue import AsyncBridge, Received, Stamped, ZenohConfig, add_zenoh_arguments, config_from_flags
from vehicle.reach import Grouper

__all__ = [
    "CoordinatorConfig",
    "Coordinator",
    "ExtKeys",
    "HealthMsg",
    "RoundMsg",
    "SCENE",
    "TraceMsg",
    "decode_ext",
    "encode_ext",
    "main",
    "run_service",
]

log = logging.getLogger(__name__)


LOCKSTEP_BUDGET_S = 5.0
"""A holder's time to plan in lockstep: generous (a first solve warms up), but bounded."""
REALTIME_SHARE = 0.9
"""In real time the holders share this fraction of dt (the rest is the scene's and the wires')."""
FIRST_TICK_BUDGET_S = 1.0
COLD_START_TICKS = 3
"""In real time the first ticks are a cold start (the planners warm up over several SQP iterations,
Zenoh sets up its routes on the first messages of every key: measured, the second plan a drone
publishes can wait 5-10 ms): each holder gets FIRST_TICK_BUDGET_S, and the wall clock starts
when these ticks are complete."""
# =========================================================================== the coordinator
@dataclass
class CoordinatorConfig:
    """What ``skyrail coordinator`` runs: `shot`, the Zenoh config and the clock's settings.

    ``budget_s``: each holder's time to plan (default: 5 s in lockstep, 0.9 dt / drones in real
    time); ``scene_timeout_s``: how long a tick waits for the scene (default 2 s in lockstep,
    dt / 4 in real time); ``wait_s``: how long to wait at start for every agent and the scene;
    ``start_tick``: the first tick (None: 0, or after the newest tick an agent reports);
    ``ticks``: where the shot ends (default: the shot's ``ticks``).
    """

    shot: Any
    zenoh: ZenohConfig
    realtime: bool = False
    budget_s: float | None = None
    scene_timeout_s: float | None = None
    wait_s: float = 10.0
    start_tick: int | None = None
    ticks: int | None = None
    sequential: bool = False   # one group of every drone each tick (no parallel turns)


class Coordinator:
    """The coordinator's state machine around a :class:`TokenRing`: one inbox, one loop (see the module docstring)."""

    def __init__(self, cfg: CoordinatorConfig) -> None:
        shot = cfg.shot
        self.cfg = cfg
        self.shot = shot
        self.keys = ShotKeys.for_shot(shot)
        self.ext = ExtKeys(self.keys)
        self.order = [d.name for d in shot.drones]
        self.dt = float(shot.dt)
        self.mode = "realtime" if cfg.realtime else "lockstep"
        if cfg.budget_s is not None:
            budget = cfg.budget_s
        elif cfg.realtime:
            budget = REALTIME_SHARE * self.dt / len(self.order)
        else:
            budget = LOCKSTEP_BUDGET_S
        self.budget_s = float(budget)
        self.scene_timeout_s = float(cfg.scene_timeout_s if cfg.scene_timeout_s is not None
                                     else (self.dt / 4 if cfg.realtime else 2.0))
        self.end_tick = int(cfg.ticks if cfg.ticks is not None else shot.ticks)
        self.ring = GroupRing(self.order, self.budget_s, seq_start=time.time_ns() // 1000, shared=cfg.realtime)
        self.grouper = Grouper(shot, margin_m=PLAN_MARGIN_MAX_M)   # where each drone measured itself last
        self.parallel_ticks = 0   # ticks planned in more than one group
        self.scene_alive = False
        self.scene_timeouts = 0   # the scene was not ready in time (the ring started without it)
        self.misaddressed_done = 0   # hand-backs naming a holder other than the key they came on (dropped)
        self.late_in_scene = 0    # real time: a tick came while the previous one still waited for the scene
        self.reported_tick = -1
        self.planned = {n: 0 for n in self.order}   # ticks each drone planned in (counted: a shot may run for hours)
        self._phase = "idle"  # idle | scene | ring
        self._scene_ready = False  # this tick's ring started on the scene's go
        self._tick: int | None = None
        self._scene_deadline = 0.0
        self._wall_start = 0.0
        self._waiting_logged = False
        self._cold = False   # real time: the cold start's ticks run (each holder gets FIRST_TICK_BUDGET_S)

    # ------------------------------------------------------------------ helpers
    def counters(self) -> dict[str, int]:
        c = self.ring.counters()
        c["scene_timeouts"] = self.scene_timeouts
        c["parallel_ticks"] = self.parallel_ticks
        c["misaddressed_done"] = self.misaddressed_done
        c["late_rounds"] = self.ring.late_rounds + self.late_in_scene
        c["missed_deadlines"] = self.missed_deadlines
        return c

    @property
    def missed_deadlines(self) -> int:
        return self.ring.missed_deadlines + self.late_in_scene

    def _handle_item(self, item: Received, now: float) -> Any:
        """One inbox item -> a ring action (or None)."""
        tag, payload = item[0], item[1]
        if tag == "live":
            try:
                name = name_of(payload.key, "agents")
            except ValueError:
                return None
            if payload.alive:
                if name not in self.ring.members:
                    log.info("%s joined (liveliness)", name)
                return self.ring.on_join(name, now)
            if name in self.ring.members:
                log.warning("%s left (its liveliness token vanished)%s", name,
                            f" during tick {self.ring.tick}" if self.ring.busy else "")
            return self.ring.on_leave(name, now)
        if tag == "scene":
            self.scene_alive = bool(payload.alive)
            return None
        if tag == "state":
            msg = payload.payload
            if isinstance(msg, DroneStateMsg):
                self.reported_tick = max(self.reported_tick, int(msg.tick))
            return None
        msg = payload
        if not isinstance(msg, TokenDoneMsg):
            return None
        try:
            sender = name_of(tag, "token_done")
        except ValueError:
            sender = None
        if sender != msg.holder:   # each holder hands back on its own key (which a secured router checks)
            self.misaddressed_done += 1
            log.warning("a hand-back naming %s came on %s: dropped", msg.holder, tag)
            return None
        if msg.holder == SCENE:
            if self._phase == "scene" and msg.tick == self._tick:
                return self._start_ring(now, scene=True)
            return None
        # a hand-back counts from its arrival in this process (as an agent's token does), not from
        # when the event loop got round to it
        at = item.at if isinstance(item, Stamped) else now
        if msg.position is not None and msg.tick == self.ring.tick:
            self.grouper.measured(msg.holder, msg.position)
        return self.ring.on_done(msg.holder, msg.tick, msg.seq, min(at, now), ok=msg.ok)

    def _start_ring(self, now: float, scene: bool = False) -> Any:
        """The ring starts the tick; `scene`: the scene said it published this tick's measurements (tokens say so)."""
        self._phase = "ring"
        self._scene_ready = scene
        self._wall_start = time.time()
        split = None if self.cfg.sequential else self.grouper.groups()
        if split is not None and len(split) > 1:
            self.parallel_ticks += 1
        if self.cfg.realtime and self.cfg.budget_s is None and not self._cold:
            # the groups run side by side: each holder's share is of the tick over its group's chain
            self.ring.budget_s = REALTIME_SHARE * self.dt / max(len(g) for g in (split or [self.order]))
        return self.ring.start_tick(self._tick, now, split)

    def _begin_tick(self, i: int, now: float) -> Any:
        self._tick = i
        self.pub_tick.put(encode(TickMsg(tick=i, t=i * self.dt, dt=self.dt, mode=self.mode)))
        if self.scene_alive:
            self._phase = "scene"
            self._scene_deadline = now + self.scene_timeout_s
            return None
        return self._start_ring(now)

    def _act(self, actions: Any) -> bool:
        """Carry out the ring's actions (a list, or one); True when a tick completed."""
        if isinstance(actions, list):
            done = False
            for a in actions:
                done = self._act(a) or done
            return done
        action = actions
        if isinstance(action, SendToken):
            if not action.relayed:  # a relayed token the agents hand on themselves
                group = [] if len(action.group) == len(self.order) else list(action.group)
                self.pub_token.put(encode(TokenMsg(shot=self.keys.shot, tick=action.tick, t=action.tick * self.dt,
                                                   holder=action.holder, seq=action.seq, deadline_s=action.budget_s,
                                                   chain=list(action.chain), scene=self._scene_ready, group=group)))
            return False
        if isinstance(action, TickComplete):
            rec = action.record
            for name in rec.planned:
                self.planned[name] = self.planned.get(name, 0) + 1
            for name in rec.missed:
                log.warning("%s missed its deadline at tick %d (budget %.3f s): skipped", name, rec.tick, self.budget_s)
            r = self.ring
            self.pub_round.put(encode_ext(RoundMsg(
                tick=rec.tick, t=rec.tick * self.dt, mode=self.mode, round_ms=rec.round_s * 1e3,
                wall_start=self._wall_start, planned=list(rec.planned), failed=list(rec.failed),
                missed=list(rec.missed), left=list(rec.left), absent=list(rec.absent),
                missed_deadlines=self.missed_deadlines, late_rounds=r.late_rounds + self.late_in_scene,
                holder_timeouts=r.holder_timeouts, scene_timeouts=self.scene_timeouts,
                started_at=rec.started, ended_at=rec.ended,
                groups=[list(g) for g in r.groups] if len(r.groups) > 1 else [])))
            self._phase = "idle"
            return True
        return False

    # ------------------------------------------------------------------ the service
    async def serve(self, stop: asyncio.Event) -> int:
        session, bridge = await open_service_bridge(self.cfg.zenoh)
        try:
            inbox = bridge.subscribe(self.keys.all_token_done, TokenDoneMsg, stamped=True)
            live = bridge.liveliness(self.keys.all_agents, history=True)
            scene = bridge.liveliness(self.ext.scene_alive, history=True)
            self._startup_bridge = AsyncBridge(session)  # the agents' states: only to resume, closed after start-up
            states = self._startup_bridge.subscribe(self.keys.all_states, DroneStateMsg)
            self.pub_tick = reliable_publisher(bridge, self.keys.tick)
            self.pub_token = reliable_publisher(bridge, self.keys.token)
            self.pub_round = reliable_publisher(bridge, self.ext.round, express=False, record=True)
            bridge.declare_token(self.ext.coordinator_alive)
            async with asyncio.TaskGroup() as tg:
                helpers = [tg.create_task(forward(live, inbox, "live")),
                           tg.create_task(forward(scene, inbox, "scene")),
                           tg.create_task(forward(states, inbox, "state")),
                           tg.create_task(publish_health(bridge, self.ext, "coordinator", self.counters))]
                main = tg.create_task(self._run(inbox))
                stopper = tg.create_task(stop.wait())
                await asyncio.wait([main, stopper], return_when=asyncio.FIRST_COMPLETED)
                for task in [*helpers, main, stopper]:
                    task.cancel()
            finished = main.done() and not main.cancelled()
            log.info(drops_line("coordinator"))
            if finished:
                planned = self.planned
                print(f"skyrail coordinator: shot complete: {self.ring.ticks_completed} tick(s), "
                      f"{self.missed_deadlines} missed deadline(s); planned: "
                      + ", ".join(f"{n} {k}" for n, k in planned.items())
                      + f"; {self.ring.relayed} hand-over(s) agent to agent"
                      + f"; {self.parallel_ticks} tick(s) planned in parallel groups", flush=True)
            return 0
        finally:
            await close_service_bridge(session, bridge)

    def _past_deadline(self, t: float) -> bool:
        """A token holder's deadline passed by time ``t``."""
        return self._phase == "ring" and self.ring.deadline is not None and t >= self.ring.deadline

    def take_pending(self, inbox: asyncio.Queue, now: float) -> None:
        """A deadline passed with nothing taken from the inbox: take what is queued first, in arrival order, each
        hand-back judged by when it reached this process. On a busy machine this process may wake past a holder's
        deadline with the holder's in-time hand-back already queued (the wait's timeout and the queue's delivery
        come together); a holder is skipped only if its deadline passed before its hand-back arrived."""
        while not inbox.empty():
            item = inbox.get_nowait()
            at = item.at if isinstance(item, Stamped) else now
            if self._past_deadline(at):
                self._act(self.ring.on_timeout(now))   # the holder's time ran out before this came
            self._act(self._handle_item(item, now))

    async def _get(self, inbox: asyncio.Queue, timeout: float | None) -> Received | None:
        if not inbox.empty():
            return inbox.get_nowait()
        if timeout is not None and timeout <= 0:
            return None
        try:
            async with asyncio.timeout(timeout):
                return await inbox.get()
        except TimeoutError:
            return None

    async def _startup(self, inbox: asyncio.Queue, loop: asyncio.AbstractEventLoop) -> int:
        """Wait (bounded) for every agent and the scene; the first tick to run."""
        t0 = loop.time()
        end = t0 + self.cfg.wait_s
        min_end = t0 + (0.3 if self.cfg.start_tick is None else 0.0)  # agents report their tick every 0.2 s
        while True:
            now = loop.time()
            everyone = set(self.ring.members) == set(self.order) and self.scene_alive
            if (everyone and now >= min_end) or now >= end:
                break
            item = await self._get(inbox, (min_end if everyone else end) - now)
            if item is not None:
                self._handle_item(item, loop.time())
        self._startup_bridge.close()
        missing = [n for n in self.order if n not in self.ring.members]
        if missing:
            log.warning("starting without %s (not alive after %.1f s)", ", ".join(missing), self.cfg.wait_s)
        if not self.scene_alive:
            log.warning("starting without a scene (no mocap, no events)")
        if self.cfg.start_tick is not None:
            return int(self.cfg.start_tick)
        if self.reported_tick >= 0:
            log.warning("agents report tick %d: resuming the shot at tick %d", self.reported_tick, self.reported_tick + 1)
        return self.reported_tick + 1

    async def _run(self, inbox: asyncio.Queue) -> None:
        loop = asyncio.get_running_loop()
        i = await self._startup(inbox, loop)
        if i == 0:   # the shot's start: every drone at its rail's start (a resumed shot: unknown until they plan)
            self.grouper.at_start()
        log.info("coordinator: %s, ticks %d..%d of %.0f ms, holder budget %.1f ms, order %s", self.mode, i,
                 self.end_tick - 1, self.dt * 1e3, self.budget_s * 1e3, ", ".join(self.order))
        next_at = loop.time()
        self._cold = self.cfg.realtime
        if self._cold:
            self.ring.budget_s = max(self.budget_s, FIRST_TICK_BUDGET_S)
        completed_before = self.ring.ticks_completed
        while True:
            now = loop.time()
            if self._cold and self.ring.ticks_completed >= completed_before + COLD_START_TICKS:
                self._cold = False  # the cold start is over: the clock starts
                self.ring.budget_s = self.budget_s
                next_at = now
            if self._phase == "idle":
                if i >= self.end_tick:
                    return
                if self.cfg.realtime:
                    if now >= next_at:
                        self._act(self._begin_tick(i, now))
                        i += 1
                        next_at += self.dt
                        continue
                elif self.ring.members:
                    self._waiting_logged = False
                    self._act(self._begin_tick(i, now))
                    i += 1
                    continue
                elif not self._waiting_logged:
                    log.warning("no agent alive: the lockstep clock waits at tick %d", i)
                    self._waiting_logged = True
            elif self.cfg.realtime and not self._cold and now >= next_at:
                # a tick is due while the previous one still runs: a late round, dropped, never queued
                if i < self.end_tick:
                    if self._phase == "ring":
                        self.ring.start_tick(i, now)
                    else:
                        self.late_in_scene += 1
                    i += 1
                next_at += self.dt
                continue
            deadlines = []
            if self.cfg.realtime and i < self.end_tick and (not self._cold or self._phase == "idle"):
                deadlines.append(next_at)  # (during the cold start the next tick waits for this one)
            if self._phase == "scene":
                deadlines.append(self._scene_deadline)
            elif self._phase == "ring" and self.ring.deadline is not None:
                deadlines.append(self.ring.deadline)
            timeout = (min(deadlines) - now) if deadlines else None
            item = await self._get(inbox, timeout)
            now = loop.time()
            if item is not None:
                self._act(self._handle_item(item, now))
            if self._phase == "scene" and now >= self._scene_deadline:
                log.warning("the scene was not ready for tick %s within %.3f s: planning without it",
                            self._tick, self.scene_timeout_s)
                self.scene_timeouts += 1
                self._act(self._start_ring(now))
            if self._past_deadline(now):
                await asyncio.sleep(0)   # what Zenoh's thread has handed over is queued before the holder is judged
                now = loop.time()
                self.take_pending(inbox, now)
                if self._past_deadline(now):
                    self._act(self.ring.on_timeout(now))


# =========================================================================== command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--shot", required=True, help="shot file or shipped shot name")
    parser.add_argument("--realtime", action="store_true", help="tick every dt of wall time (default: lockstep)")
    parser.add_argument("--budget", type=float, default=None, metavar="S",
                        help="each holder's time to plan, s (default 5 in lockstep, 0.9 dt / drones in real time, "
                             "where the k-th holder of a tick is due k budgets after its start)")
    parser.add_argument("--scene-timeout", type=float, default=None, metavar="S",
                        help="how long a tick waits for the scene, s (default 2 in lockstep, dt/4 in real time)")
    parser.add_argument("--wait", type=float, default=10.0, metavar="S",
                        help="wait at most S s at start for every agent and the scene (default 10)")
    parser.add_argument("--start-tick", type=int, default=None, metavar="N",
                        help="first tick (default: 0, or after the newest tick the agents report)")
    parser.add_argument("--ticks", type=int, default=None, metavar="N", help="end the shot after tick N-1 (default: its duration)")
    parser.add_argument("--sequential", action="store_true",
                        help="every drone in one planning order each tick (default: drones that cannot meet or see "
                             "each other within the horizon plan at the same time)")
    add_zenoh_arguments(parser, identity="coordinator")


def config_from_args(args: argparse.Namespace, shot) -> CoordinatorConfig:
    for flag, value in (("--budget", args.budget), ("--scene-timeout", args.scene_timeout), ("--wait", args.wait)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{flag}: must be a positive number of seconds, got {value}")
    if args.start_tick is not None and args.start_tick < 0:
        raise ValueError(f"--start-tick: must be >= 0, got {args.start_tick}")
    if args.ticks is not None and args.ticks < 1:
        raise ValueError(f"--ticks: must be >= 1, got {args.ticks}")
    zcfg = config_from_flags(args)
    return CoordinatorConfig(shot=shot, zenoh=zcfg, realtime=args.realtime, budget_s=args.budget,
                             scene_timeout_s=args.scene_timeout, wait_s=args.wait, start_tick=args.start_tick,
                             ticks=args.ticks, sequential=bool(args.sequential))


def main(cfg: CoordinatorConfig) -> int:
    """Run the coordinator until the shot ends or SIGINT/SIGTERM; 0 on a clean stop, 1 if Zenoh cannot open."""
    return run_service("coordinator", Coordinator(cfg).serve)
