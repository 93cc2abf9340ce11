"""``skyrail agent``: one drone's process: its :class:`~agent.core.DroneBrain` and its link behind Zenoh.

The shell around three pure parts: the token relay (:mod:`agent.relay`: which traffic is this
drone's turn), the causal inbox (:mod:`agent.inbox`: the others' plans and the mocap a turn
waits for) and the failsafe policy (:mod:`agent.failsafe`: when to hover and land). This module
wires them to Zenoh, the link and the planner's step, and holds the locks.

What it does
------------
- declares its liveliness token at ``agents/<drone>`` once it listens (plans of the others,
  mocap, the token traffic, tick, commands) and its link is connected;
- keeps the newest plan of every other drone (converted to arrays by the turn that needs it),
  and the recent mocap of every subject;
- serves ``cmd/<drone>/*``: validates each operator command (:func:`check_command`), applies it
  between two turns and answers a ``CmdReply`` (refusals are counted);
- reads the token traffic (``TokenMsg`` and ``TokenDoneMsg`` in one ordered subscription) on
  Zenoh's thread (:meth:`Agent._on_traffic`): its token is a ``TokenMsg`` naming it, or its
  predecessor's done when a token's ``chain`` puts it next (the hand-over goes agent to agent,
  the coordinator only follows). While an earlier drone of the chain plans it *prepares*: this
  tick's mocap into the filters, its own measurement, every planning step but the others' plans
  (:meth:`~agent.core.DroneBrain.prepare`). Its turn, on the same thread (the blocking solve off
  the event loop, with no thread hop in between): the newest plans of the others, picked by
  :func:`~agent.core.select_neighbours`, finish the step; it publishes its ``PlanMsg``, sends the
  first input to its link and hands the token on (``TokenDoneMsg``). Half a millisecond later
  (the next holder has the token and solves on one core) it advances a lockstep link to the end
  of the tick, predicts its filters and publishes ``DroneStateMsg``, ``SolveStatsMsg`` and a
  ``TraceMsg`` (true state, inputs, setpoints in force: what the report is computed from);
- watchdog (the event loop): while flying, if no token or tick arrives for 0.2 s, or the
  coordinator's liveliness token vanishes, it commands hover through its link
  (``SolveStatsMsg.status == "hover"``) until its next token; while idle it republishes its state
  and stats every 0.2 s.

Ordering: the turn makes sure it holds what the in-process simulator's turn would hold, whatever
order the subscriptions deliver in (zenoh-python runs each subscription's callback on its own
thread; in a peer mesh messages take different paths anyway). The token traffic is one ordered
subscription, so at its token the agent knows the newest tick in which each other drone held
the token (a token to it, or its done); a drone that completed that turn had published its
plan before handing the token on, so the agent waits (bounded: 0.5 s in lockstep, dt/10 in
real time) until it holds that plan, and likewise for this tick's mocap. A drone whose plan
does not come (it was skipped) is planned around with its older plan and not waited for until
it holds the token again. So ``skyrail demo`` reproduces ``skyrail sim``.

A restarted agent with a simulated link asks ``state/<drone>`` (the scene keeps the newest
state of every drone) and starts its twin where the drone was last reported.

One idea, the process shell, in one file (about 690 lines, its command line included): the handlers of
:class:`Agent` share the brain, the link and the turn lock that orders a turn against a command, a hover and a
shutdown; the pure parts it wires are in their own modules already.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from agent import reporting
from agent.core import DroneBrain, select_neighbours
from agent.edits import check_command, command_kind, finite
from agent.failsafe import HELD_BACK, HELD_BACK_TEXT, FailsafePolicy, Hover, Land
from agent.inbox import Inbox
from agent.mpcc.planner import Planner
from agent.relay import Prepare, TokenRelay, Turn
from agent.step import DroneLoop, Observation, Setpoints
from bebop_bridge.geofence import refusal
from bebop_bridge.link import is_simulated, open_link, parse_link_uri
from bebop_bridge.plant import MAX_LATENCY_MS
from protocol.cliargs import finite as finite_number
from protocol.cliargs import percent, positive
from protocol.keys import COMMAND_VERBS, ShotKeys
from protocol.messages import (
    CmdReply,
    Command,
    DroneStateMsg,
    LandCmd,
    MocapMsg,
    PlanMsg,
    SolveStatsMsg,
    TickMsg,
    TokenDoneMsg,
    TokenMsg,
    TokenTraffic,
    decode,
    encode,
)
from protocol.progress import compile_notice
from protocol.runtime import (
    CommandEventMsg,
    ExtKeys,
    TraceMsg,
    agent_process,
    close_service_bridge,
    drops_line,
    encode_ext,
    open_service_bridge,
    publish_health,
    reliable_publisher,
    run_service,
)
from protocol.zenoh_glue import AsyncBridge, Request, ZenohConfig, add_zenoh_arguments, config_from_flags
from vehicle import model

__all__ = ["AgentConfig", "Agent", "check_command", "main", "WATCHDOG_S"]

log = logging.getLogger(__name__)

WATCHDOG_S = 0.2
"""No token or tick for this long while flying: hover."""
HEARTBEAT_S = 0.2
PREPARE_DELAY_S = 0.0003
"""How long a drone further down the chain lets the holder start before preparing its own step: on two
cores the process the token wakes should not have to wait for work that can wait."""
HANDOVER_YIELD_S = 0.0005
"""A turn's remaining work waits this long after the hand-over: the next holder has the token by then."""
CAUSAL_WAIT_LOCKSTEP_S = 0.5
"""Lockstep: how long a turn waits for a plan or a measurement it knows was sent (only a fault makes it wait)."""
CAUSAL_WAIT_DT = 0.1
"""Real time: the same, as a fraction of dt."""
LAND_AFTER_S = 10.0
"""The coordinator or the router gone: hover at once (:data:`WATCHDOG_S`), land after this long (PX4's data-link loss)."""
LAND_CONFIRM_S = 25.0
"""An operator's landing is answered once the drone confirms it, within this long (``skyrail set land`` waits 30 s)."""


# --------------------------------------------------------------------------- commands
def _verb_of(key: str) -> str | None:
    last = key.rsplit("/", 1)[-1]
    return last if last in COMMAND_VERBS else None


# --------------------------------------------------------------------------- config
@dataclass
class AgentConfig:
    """What ``skyrail agent`` runs: one drone of `shot` behind the link `link_uri`, on the Zenoh config `zenoh`."""

    shot: Any
    drone: str
    zenoh: ZenohConfig
    link_uri: str = "fake://"
    watchdog_s: float = WATCHDOG_S
    resume: bool = True
    land_on_exit: bool = False   # stopped (SIGTERM, SIGINT): land the drone first; else it is left hovering
    land_after_s: float = LAND_AFTER_S   # hovering this long without a token or tick: land
    land_below_pct: float | None = None  # the battery below this percentage: land
    assume_latency_s: float | None = None  # the command latency as stated; None: measured from the state's age


@dataclass
class _Counters:
    turns: int = 0
    applied: int = 0
    refused: int = 0
    hover_commands: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


# --------------------------------------------------------------------------- the agent
class Agent:
    """One drone's agent process (see the module docstring)."""

    def __init__(self, cfg: AgentConfig) -> None:
        shot = cfg.shot
        self.cfg = cfg
        self.shot = shot
        self.name = cfg.drone
        self.order = [d.name for d in shot.drones]
        if self.name not in self.order:
            raise KeyError(f"unknown drone {self.name!r} (the shot has {', '.join(self.order)})")
        self.drone = shot.drone(self.name)
        self.subjects = [s.name for s in shot.subjects]
        self.volume = shot.flight_volume()   # where an operator's rail may go (checked before the turn lock)
        self.keys = ShotKeys.for_shot(shot)
        self.ext = ExtKeys(self.keys)
        self.dt = float(shot.dt)
        self.relay = TokenRelay(self.keys.shot, self.order, self.name)
        self.loop: DroneLoop | None = None   # the closed-loop step, once the link is open
        self._brain = DroneBrain(shot, self.name, on_compile=compile_notice(), assume_latency_s=cfg.assume_latency_s)
        self.x0 = model.hover_state(self.drone.start, self.drone.yaw, self.drone.gimbal_tilt)
        self.incarnation = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.counters = _Counters()
        self.link = None
        self.policy = FailsafePolicy(watchdog_s=cfg.watchdog_s, land_after_s=cfg.land_after_s,
                                     land_below_pct=cfg.land_below_pct)
        self.inbox = Inbox(shot, self.name)   # the others' plans and the mocap, filled on Zenoh's threads
        self.turn_lock = threading.RLock()  # a turn, against operator commands and the loop's hover/heartbeat
        self.ready = False    # link connected, solver warm: tokens are served
        self._observed: Observation | None = None        # the newest tick observed
        self._prepared: tuple | None = None  # (tick, Prepared, seconds it took)
        self.token_at = self.done_at = 0.0  # time.monotonic() of this turn's token arrival and hand-back
        self.last_tick = -1
        self.mode = "lockstep"
        self.last_state: DroneStateMsg | None = None
        self.last_stats: SolveStatsMsg | None = None
        self.last_publish_s = 0.0

    @property
    def brain(self) -> DroneBrain:
        return self._brain

    @property
    def handed(self) -> dict[str, int]:
        """Other drone -> the newest tick it was handed the token in (the relay's reading of the traffic)."""
        return self.relay.handed

    def _health_counters(self) -> dict[str, int]:
        """The counters every health message carries: the agent's own, its token relay's, and what the delays measure
        (the drone state's age, ms, median and p99; the collision margin for the tracking error, mm, and its tube's at
        the horizon's end)."""
        lat = self.brain.latency_ms()
        return {**self.counters.as_dict(), **self.inbox.counters.as_dict(),
                "stale_tokens": self.relay.stale, "duplicate_tokens": self.relay.duplicates,
                "latency_ms_median": round(lat["median"]), "latency_ms_p99": round(lat["p99"]),
                "margin_mm": round(1e3 * self.brain.margin_m),
                "margin_horizon_mm": round(1e3 * self.brain.horizon_margin_m)}

    # ------------------------------------------------------------------ link
    def _open_link(self, x0) -> Any:
        return open_link(self.cfg.link_uri, self.shot.vehicle, dt_s=self.dt, x0=x0)

    def _outside_geofence(self) -> str | None:
        """Why the drone's own limits (MaxAltitude, MaxDistance) would clip the shot's flight volume, or None."""
        fence = getattr(self.link, "geofence", None)
        got = fence() if callable(fence) else None
        return None if got is None else refusal(got[0], self.volume, got[1], self.cfg.link_uri)

    def _simulated(self) -> bool:
        return is_simulated(self.cfg.link_uri)

    async def _resume_x0(self, bridge: AsyncBridge):
        """Where the drone is taken to be at the link's start: where it was last reported (by the scene's memory), else
        the shot's start. A simulated twin starts there; a Bebop's link (which hears no position and no absolute
        heading from the drone) calibrates its heading and height to it and dead-reckons from it until motion capture
        fixes it, so an agent restarted mid-shot takes up its drone where it is, not at the shot's start (``skyrail
        chaos`` found one doing so: its heading off by the yaw its drone had turned, it flew loops at full speed)."""
        if not self.cfg.resume:
            return self.x0
        try:
            replies = await bridge.query(self.keys.state(self.name), timeout=0.5)
        except Exception as exc:  # noqa: BLE001 - no memory to resume from: start at the start
            log.debug("state query failed: %s", exc)
            return self.x0
        for r in replies:
            if not r.ok:
                continue
            msg = decode(r.payload, DroneStateMsg, key=self.keys.state(self.name))
            if msg is not None and msg.drone == self.name and msg.tick >= 0 and len(msg.x) == len(self.x0) \
                    and finite(msg.x):
                log.warning("%s: resuming the %sdrone where it was last reported (tick %d)", self.name,
                            "simulated " if self._simulated() else "", msg.tick)
                self.last_tick = int(msg.tick)
                return np.asarray(msg.x, dtype=float)
        return self.x0

    def _warm_up(self) -> None:
        """One throw-away cold-start solve on the brain's solver, so the first real turn is not the slow one.

        A separate planner sharing the solver: the brain's own planner and filters stay untouched
        (the run still makes exactly the simulator's decisions).
        """
        t0 = time.perf_counter()
        try:
            spare = Planner.for_shot(self.shot, self.name, solver=self.brain.planner.solver)
            spare.plan(0.0, self.x0, [], {})
        except Exception as exc:  # noqa: BLE001 - only an optimisation
            log.warning("%s: solver warm-up failed: %s", self.name, exc)
            return
        log.info("%s: solver warmed up in %.1f ms", self.name, (time.perf_counter() - t0) * 1e3)

    # ------------------------------------------------------------------ commands
    async def on_command(self, req: Request) -> tuple[str, bytes]:
        verb = _verb_of(req.key)
        cmd = decode(req.payload, Command, key=req.key) if req.payload is not None else None
        reply_verb = verb or "framing"
        if cmd is None:
            self.counters.refused += 1
            reason = "the payload is not a valid command (see the agent's log)"
            log.warning("%s: refused an undecodable command on %s", self.name, req.key)
            return self.keys.cmd(self.name, reply_verb), encode(CmdReply(request_id="", drone=self.name,
                                                                          applied=False, reason=reason))
        kind = command_kind(cmd)
        reason = check_command(cmd, self.name, self.subjects, verb, self.volume)
        if reason is None and isinstance(cmd, LandCmd) and cmd.now:
            reason = await asyncio.to_thread(self._land_now, cmd, verb)
        elif reason is None:
            reason = await asyncio.to_thread(self._apply_between_turns, cmd, verb)
        if reason is None:
            self.counters.applied += 1
            log.info("%s: applied %s command %s", self.name, kind, cmd.request_id)
        else:
            self.counters.refused += 1
            log.warning("%s: refused %s command %s: %s", self.name, kind, cmd.request_id, reason)
        reply = CmdReply(request_id=cmd.request_id, drone=self.name, applied=reason is None, reason=reason or "")
        self.pub_command.put(encode_ext(CommandEventMsg(
            drone=self.name, request_id=cmd.request_id, verb=verb or kind or "", applied=reason is None,
            reason=reason or "", t=self.last_state.t if self.last_state else 0.0,
            detail=msgspec.json.encode(cmd).decode())))
        return self.keys.cmd(self.name, verb or kind), encode(reply)

    def _wait_turn_end(self) -> None:
        """At shutdown: wait (2 s at most) for a turn still running on a Zenoh thread (it publishes as it ends)."""
        if self.turn_lock.acquire(timeout=2.0):
            self.turn_lock.release()

    def _close_link(self) -> None:
        """Close the link once no turn uses it (a turn still running on a Zenoh thread gets 2 s to end).

        The drone is left hovering (a Bebop hovers when its PCMDs stop; the link commands hover
        first), or landed with ``--land-on-exit``.
        """
        locked = self.turn_lock.acquire(timeout=2.0)
        try:
            if self.cfg.land_on_exit:
                self._land_link()
            else:
                self._hover_link()
            self.link.close()
        finally:
            if locked:
                self.turn_lock.release()

    def _carry_out(self, action: Hover | Land | None) -> None:
        """What the failsafe policy asked for (under the turn lock, so never in the middle of a turn).

        Hover through the link (a broken link: said, and asked for again); land through the link on a thread of
        its own (it waits for the drone), the planner off its rail.
        """
        if isinstance(action, Hover):
            try:
                self.link.hover()
            except Exception as exc:  # noqa: BLE001 - a broken link: say so, keep serving
                log.error("%s: hover command failed: %s", self.name, exc)
                return
            self.policy.hovered()
            self.counters.hover_commands += 1
            log.warning("%s: %s: hovering", self.name, action.why)
            self._publish_idle()
        elif isinstance(action, Land):
            self.brain.planner.land()
            log.warning("%s: %s: landing", self.name, action.why)
            threading.Thread(target=self._land_link, name=f"failsafe-land-{self.name}", daemon=True).start()
            self._publish_idle()

    def _hover(self, why: str) -> None:
        """Hover for `why` if flying and not hovering yet (under the turn lock)."""
        self._carry_out(self.policy.hover(why))

    def _hover_link(self) -> None:
        try:
            self.link.hover()
        except Exception as exc:  # noqa: BLE001 - closing anyway; the drone's own failsafe still holds
            log.warning("%s: hover at exit failed: %s", self.name, exc)

    def _land_link(self) -> None:
        try:
            self.link.land()
            log.info("%s: landed", self.name)
        except Exception as exc:  # noqa: BLE001 - reported, the drone's own failsafe still holds
            log.error("%s: landing was not confirmed: %s", self.name, exc)

    def _land_now(self, cmd: LandCmd, verb: str | None) -> str | None:
        """An operator's landing: the planner leaves its rail and the link lands the drone now, whether or not a
        coordinator hands out turns; why it could not (the drone did not confirm), or None once it has landed."""
        with self.turn_lock:
            if self.loop is None:
                return "the agent is not ready yet (its link is not open)"
            reason = self.loop.apply(cmd, verb)
            if reason is not None:
                return reason
            self.policy.take_landing()   # a turn does not send the landing again
            try:
                self.link.land(timeout_s=LAND_CONFIRM_S)
            except Exception as exc:  # noqa: BLE001 - LinkError, a link gone: the operator is told
                log.error("%s: landing was not confirmed: %s", self.name, exc)
                return f"the drone did not confirm the landing: {exc}"
        log.info("%s: landed", self.name)
        return None

    def _apply_between_turns(self, cmd: Any, verb: str | None = None) -> str | None:
        """Apply `cmd` when no turn runs (waits for the turn lock); why it could not be applied, or None."""
        with self.turn_lock:
            if self.loop is None:
                return "the agent is not ready yet (its link is not open)"
            return self.loop.apply(cmd, verb)

    # ------------------------------------------------------------------ inputs of a turn (agent.inbox)
    def _on_plan(self, item) -> None:
        """A plan of another drone (on its subscription's Zenoh thread)."""
        self.inbox.on_plan(item.key, item.payload)

    def _on_mocap(self, item) -> None:
        """A motion-capture measurement (on its subscription's Zenoh thread)."""
        self.inbox.on_mocap(item.payload)

    def _apply_position_fix(self) -> None:
        """The newest self-fix to the link (under the turn lock)."""
        fix = self.inbox.take_position_fix()
        if fix is not None and self.link is not None:
            try:
                self.link.set_position_fix(fix)
            except (ValueError, TypeError) as exc:
                log.warning("%s: bad position fix ignored: %s", self.name, exc)

    def _wait_s(self) -> float:
        return CAUSAL_WAIT_LOCKSTEP_S if self.mode == "lockstep" else CAUSAL_WAIT_DT * self.dt

    def _on_traffic(self, item) -> None:
        """The token traffic, in order, on its subscription's Zenoh thread; a token for this drone is its turn, run here.

        The traffic is the coordinator's ``TokenMsg`` s and every holder's ``TokenDoneMsg`` in
        one ordered stream. A token is this drone's when it names it as holder, or when this
        drone is in a token's chain and its predecessor's done (same tick, that seq) arrives:
        then the token is handed on without the coordinator. The turn runs on this thread, so
        nothing but Zenoh stands between a hand-over and the solve (the event loop keeps serving
        commands, heartbeats and the watchdog); traffic that arrives meanwhile waits, in order.
        A token of a tick older than the coordinator's newest tick is stale (that tick is over).
        """
        self.policy.heard(time.monotonic())
        decision = self.relay.on_traffic(item.payload, ready=self.ready)
        if isinstance(decision, Prepare):
            # this drone plans later in this tick: everything but the others' plans now, while they
            # plan (once the holder is under way: on two cores it should not wait for this work)
            time.sleep(PREPARE_DELAY_S)
            with self.turn_lock:
                try:
                    self._prepare(decision.tick, decision.t, decision.scene)
                except Exception:  # noqa: BLE001 - the turn prepares again and reports it
                    log.exception("%s: preparing tick %d failed", self.name, decision.tick)
                    self._prepared = None
            return
        if not isinstance(decision, Turn):
            return
        if self.policy.hovering and self.policy.status not in HELD_BACK:   # a held-back turn said why, once
            log.warning("%s: the coordinator is back: planning again (tick %d)", self.name, decision.token.tick)
        self._turn(decision.token, item.at)
        action = self.policy.after_turn()
        if action is not None:
            with self.turn_lock:
                self._carry_out(action)

    # ------------------------------------------------------------------ a turn
    def _observe(self, tick: int, t: float, scene: bool) -> Observation:
        """This tick's observations into the filters, once per tick (under the turn lock)."""
        if self._observed is not None and self._observed.tick == tick:
            return self._observed
        seen = self.inbox.gather(t, self.handed, self._wait_s(), plans=False, scene=scene)
        self._apply_position_fix()
        self._observed = self.loop.observe(tick, {s: m.position for s, m in seen.items()},
                                           {s: m.age(t) for s, m in seen.items()})
        return self._observed

    def _prepare(self, tick: int, t: float, scene: bool) -> None:
        """Observe, then plan up to the other drones' plans (``self._prepared``), once per tick."""
        self._observe(tick, t, scene)
        if self._prepared is None or self._prepared[0] != tick:
            t0 = time.monotonic()
            prep = self.loop.prepare(t)
            self._prepared = (tick, prep, time.monotonic() - t0)

    def _held_back(self, obs: Observation, t: float) -> str | None:
        """Why this turn must not plan (``link-lost``, ``mocap-stale``: :meth:`FailsafePolicy.held_back`), said and
        acted on once; None to plan. A lost link leaves the drone to its own failsafe (a Bebop hovers, then lands,
        on its own); stale motion capture hovers it until the capture comes back."""
        got = self.policy.held_back(link_ok=obs.link_state.link_ok, t=t, newest_mocap=self.inbox.newest_mocap_times())
        if got is None:
            return None
        if got.new:
            log.warning("%s: %s: not planning", self.name, HELD_BACK_TEXT[got.why])
            self._carry_out(got.hover)
        return got.why

    def _turn(self, tok: TokenMsg, received: float) -> None:
        """One turn, on the token traffic's thread: gather, plan, publish the plan, fly u0, hand the token on, then the rest."""
        loop, shot = self.loop, self.shot
        with self.turn_lock:
            tick, t = int(tok.tick), float(tok.t)
            try:
                self._prepare(tick, t, bool(tok.scene))  # done already if this drone was in the chain
                obs = self._observed
                prep, prep_s = self._prepared[1:]
                self._prepared = None
                held_back = self._held_back(obs, t)
                if held_back is not None:   # not planned: the token goes on at once
                    self._observed = None
                    self.pub_done.put(encode(TokenDoneMsg(holder=self.name, tick=tick, seq=tok.seq, ok=False)))
                    self.last_tick = tick
                    self._publish_idle()
                    return
                self.policy.planning()
                group = self.relay.group_of(tok)   # the drones this one can meet or see within the horizon
                self.inbox.gather(t, {j: k for j, k in self.handed.items() if j in group}, self._wait_s(), mocap=False)
                newest, used = self.inbox.plans()
                used = {n: k for n, k in used.items() if n in group}
                nb = select_neighbours(shot.options.coordination, self.order, self.name, newest,
                                       mutual_visibility=shot.options.mutual_visibility, group=group)
                t0 = time.monotonic()
                plan = loop.finish(prep, nb)
            except Exception:  # noqa: BLE001 - a planner bug must not take the drone's process down
                log.exception("%s: planning tick %d failed", self.name, tick)
                self._prepared = None
                self._hover("planning failed")
                self.pub_done.put(encode(TokenDoneMsg(holder=self.name, tick=tick, seq=tok.seq, ok=False)))
                return
            plan_ms = (time.monotonic() - t0 + prep_s) * 1e3
            self.pub_plan.put(encode(PlanMsg.from_plan(plan, tick=tick, dt=self.dt)))
            loop.fly(plan)
            ok = not plan.status.startswith("fallback")
            if loop.planner.landing and not self._simulated() and self.policy.take_landing():
                # a real drone lands with its own Landing command (the planner only descends);
                # the link waits for the confirmation, so on a thread of its own
                threading.Thread(target=self._land_link, name=f"land-{self.name}", daemon=True).start()
            p = obs.x[model.PX:model.PZ + 1]
            self.pub_done.put(encode(TokenDoneMsg(holder=self.name, tick=tick, seq=tok.seq, ok=ok,
                                                  position=(float(p[0]), float(p[1]), float(p[2])))))
            self.token_at, self.done_at = received, time.monotonic()
            turn_ms = (self.done_at - received) * 1e3
            self.policy.planned()
            self.counters.turns += 1
            # the rest (advance a lockstep twin, predict the filters, publish state, stats and trace) is
            # off the critical path: it waits until the next holder has the token and is solving (then
            # it takes the other core); what it reports of the planner is taken now
            setpoints = loop.setpoints()
            cost = loop.cost(obs, plan)
            time.sleep(HANDOVER_YIELD_S)
            self._observed = None  # the next turn observes afresh (a tick planned again after a restart too)
            x_next = loop.advance(tick)
            loop.predict(tick)
            self.last_tick = tick
            rec = loop.record(obs, t, plan, setpoints, x_next=x_next, plan_ms=plan_ms, cost=cost, turn_ms=turn_ms,
                              neighbour_ticks=used, token_at=self.token_at, done_at=self.done_at,
                              incarnation=self.incarnation)
            self._publish_turn(rec, obs, setpoints, newest)

    def _publish_turn(self, rec: TraceMsg, obs: Observation, setpoints: Setpoints, newest: dict[str, Any]) -> None:
        """The turn's state, stats and trace (what the monitor and the report read)."""
        state = reporting.state_msg(self.name, rec.tick, rec.t, obs.link_state)
        stats = reporting.stats_msg(self.shot, rec, obs, setpoints, newest)
        self.last_state, self.last_stats = state, stats
        self.pub_state.put(encode(state))
        self.pub_stats.put(encode(stats))
        self.last_publish_s = time.monotonic()
        self.pub_trace.put(encode_ext(rec))

    # ------------------------------------------------------------------ loops
    async def _tick_loop(self, tick_q: asyncio.Queue) -> None:
        while True:
            _, msg = await tick_q.get()
            self.mode = msg.mode
            self.policy.heard(time.monotonic())

    def _publish_idle(self) -> None:
        """Heartbeat: the newest state and stats again (status ``hover`` while hovering, ``idle`` before the first turn)."""
        state = reporting.state_msg(self.name, self.last_tick, self.last_state.t if self.last_state else 0.0,
                                    self.link.state())
        stats = reporting.heartbeat(self.name, self.last_tick, self.last_stats, hovering=self.policy.hovering,
                                    failures=int(self.brain.planner.failures), status=self.policy.status)
        self.pub_state.put(encode(state))
        self.pub_stats.put(encode(stats))
        self.last_publish_s = time.monotonic()

    async def _watchdog_loop(self) -> None:
        while True:
            await asyncio.sleep(0.02)
            if not self.turn_lock.acquire(blocking=False):
                continue  # a turn runs: it is not stale, and it publishes
            try:
                now = time.monotonic()
                self._apply_position_fix()
                battery = None
                if self.cfg.land_below_pct is not None and self.policy.flying:
                    battery = self.link.state().battery_percent
                self._carry_out(self.policy.watchdog(now, battery))
                if now - self.last_publish_s > HEARTBEAT_S:
                    self._publish_idle()
            finally:
                self.turn_lock.release()

    async def _coordinator_loop(self, q: asyncio.Queue) -> None:
        while True:
            ev = await q.get()
            action = self.policy.coordinator(ev.alive, time.monotonic())
            if action is not None and self.turn_lock.acquire(blocking=False):  # else the turn hovers when it ends
                try:
                    self._carry_out(action)
                finally:
                    self.turn_lock.release()

    # ------------------------------------------------------------------ the service
    async def serve(self, stop: asyncio.Event) -> int:
        session, bridge = await open_service_bridge(self.cfg.zenoh)
        try:
            k = self.keys
            # the turn's inputs and the turn itself on Zenoh's threads (see _on_traffic)
            bridge.subscribe_direct(k.all_plans, PlanMsg, self._on_plan)
            bridge.subscribe_direct(k.all_mocap, MocapMsg, self._on_mocap)
            tick_q = bridge.subscribe(k.tick, TickMsg)
            coord_q = bridge.liveliness(self.ext.coordinator_alive, history=True)
            # its own plan and hand-back would wake this process at the hand-over: not delivered to it
            self.pub_plan = reliable_publisher(bridge, k.plan(self.name), remote_only=True)
            self.pub_state = bridge.publisher(k.state(self.name), express=False)
            self.pub_stats = bridge.publisher(k.stats(self.name), express=False)
            self.pub_done = reliable_publisher(bridge, k.token_done(self.name), remote_only=True)
            self.pub_trace = reliable_publisher(bridge, self.ext.trace(self.name), express=False, record=True)
            self.pub_command = reliable_publisher(bridge, self.ext.command(self.name), express=False, record=True)
            x0 = await self._resume_x0(bridge)
            try:
                self.link = self._open_link(x0)
                await asyncio.to_thread(self.link.connect)
                self.loop = DroneLoop(self.shot, self.name, self.link, brain=self._brain)
            except Exception as exc:  # noqa: BLE001 - LinkError, a bad URI option, an emulator that cannot bind
                print(f"skyrail agent {self.name}: link {self.cfg.link_uri}: {exc}", file=sys.stderr, flush=True)
                return 1
            refused = self._outside_geofence()
            if refused is not None:  # the firmware would clip the plan unnoticed: fly nothing
                print(f"skyrail agent {self.name}: {refused}", file=sys.stderr, flush=True)
                await asyncio.to_thread(self._close_link)
                return 2
            await asyncio.to_thread(self._warm_up)
            try:
                self.ready = True
                bridge.subscribe_direct(k.token_traffic, TokenTraffic, self._on_traffic)
                bridge.queryable(k.cmds(self.name), self.on_command)
                bridge.declare_token(k.agent(self.name))
                log.info("%s: ready (link %s)", self.name, self.cfg.link_uri)
                async with asyncio.TaskGroup() as tg:
                    tasks = [tg.create_task(self._tick_loop(tick_q)),
                             tg.create_task(self._coordinator_loop(coord_q)),
                             tg.create_task(self._watchdog_loop()),
                             tg.create_task(publish_health(bridge, self.ext, agent_process(self.name),
                                                           self._health_counters))]
                    await stop.wait()
                    for task in tasks:
                        task.cancel()
            finally:
                self.ready = False  # no new turn; the one running (if any) ends before the publishers go
                await asyncio.to_thread(self._wait_turn_end)
                bridge.close()
                await asyncio.to_thread(self._close_link)
            log.info(drops_line(f"agent {self.name}") + f"; commands applied {self.counters.applied}, "
                     f"refused {self.counters.refused}")
            return 0
        finally:
            await close_service_bridge(session, bridge)


# --------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--drone", required=True, help="the drone of the shot this agent flies")
    parser.add_argument("--shot", required=True, help="shot file or shipped shot name")
    parser.add_argument("--link", default="fake://", metavar="URI",
                        help="fake:// (default, a simulated twin), bebop://HOST[:PORT] or bebop-emulator://")
    parser.add_argument("--no-resume", action="store_true",
                        help="take the drone to be at the shot's start even if it was reported elsewhere (a simulated "
                             "twin starts there; a Bebop's link calibrates its heading and height to it)")
    parser.add_argument("--land-after", type=positive, default=LAND_AFTER_S, metavar="S",
                        help=f"no token or tick for S seconds while flying (the coordinator or the router gone): "
                             f"land (it hovers at once; default {LAND_AFTER_S:g})")
    parser.add_argument("--land-below", type=percent, default=None, metavar="PCT",
                        help="land when the drone's battery is below PCT percent (default: no floor)")
    parser.add_argument("--land-on-exit", action="store_true",
                        help="stopped by SIGTERM or SIGINT: land the drone first (default: leave it hovering)")
    parser.add_argument("--assume-latency-ms", type=finite_number, default=None, metavar="MS",
                        help="the command link's latency, where the link's state has no time stamps to measure it by "
                             f"(0-{MAX_LATENCY_MS:g}; default: the measured age of the drone's state)")
    add_zenoh_arguments(parser)


def config_from_args(args: argparse.Namespace, shot) -> AgentConfig:
    names = [d.name for d in shot.drones]
    if args.drone not in names:
        raise ValueError(f"--drone: unknown drone {args.drone!r} (the shot has {', '.join(names)})")
    parse_link_uri(args.link)  # LinkUriError (a ValueError) with one line
    zcfg = config_from_flags(args, default_identity=args.drone)
    assume = getattr(args, "assume_latency_ms", None)
    if assume is not None and not (0 <= assume <= MAX_LATENCY_MS):
        raise ValueError(f"--assume-latency-ms: milliseconds from 0 to {MAX_LATENCY_MS:g}, got {assume:g}")
    return AgentConfig(shot=shot, drone=args.drone, zenoh=zcfg, link_uri=args.link, resume=not args.no_resume,
                       land_on_exit=bool(args.land_on_exit), land_after_s=float(args.land_after),
                       land_below_pct=args.land_below,
                       assume_latency_s=None if assume is None else assume / 1e3)


def main(cfg: AgentConfig) -> int:
    """Run one agent until SIGINT/SIGTERM; 0 on a clean stop, 1 if Zenoh or the link cannot open."""
    agent = Agent(cfg)
    return run_service(f"agent {cfg.drone}", agent.serve)
