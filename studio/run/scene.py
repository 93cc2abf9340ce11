"""``skyrail scene``: the simulated set: scripted actors as motion capture, and the shot's ``[[events]]`` as operator commands.

Protocol (see ``coordinator/service.py`` for the whole tick): on each ``TickMsg(i, t)`` the scene

1. sends every ``[[events]]`` entry due at ``t`` (``at <= t``, in the shot's order, each once) to
   its drone's agent exactly as ``skyrail set`` does: a query on ``cmd/<drone>/rail``, then
   ``cmd/<drone>/framing`` per framing change, then ``cmd/<drone>/land``, each awaited for its
   ``CmdReply`` (a refusal or no answer is logged and counted);
2. publishes ``MocapMsg(name, t, position, velocity)`` on ``mocap/<name>`` for every subject,
   from its scripted path, as :class:`agent.world.World` measures it (the in-process simulator's
   own motion capture: with ``--noise`` and ``--latency-ms`` each position is that many
   milliseconds late, ``t`` its time stamp and ``at`` the tick's time, with the noise seeded by
   ``--seed`` as ``sim`` seeds it);
3. says it is ready: ``TokenDoneMsg(holder="scene", tick=i, seq=-1)`` on ``token_done/scene``.

Beside the ticks it makes **the live cut** (:class:`studio.measure.live_cut.LiveCut`): from every agent's
``TraceMsg`` and the actors it measures, the camera on air, one ``CutMsg`` on ``cut`` each time
the shot on air changes (the report's cut of the same run, entry for entry); it serves
``cut_cmd``: a ``CutCmd`` takes a camera, hands back to the automatic cut or asks, answered by a
``CutStatus`` with the whole cut so far (``skyrail director`` shows it and steers it).

When ticks were skipped (a late round in real time) the events of the skipped ticks are still
sent, in order; the mocap is that of the newest tick. The scene declares ``alive/scene`` so the
coordinator knows to wait for it, and keeps the newest ``DroneStateMsg`` of every drone, served
on ``state/<drone>`` (a restarted agent's simulated twin resumes there).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
from dataclasses import dataclass
from typing import Any

from agent.world import World
from bebop_bridge.plant import MAX_LATENCY_MS, MAX_NOISE
from protocol.cliargs import finite
from protocol.keys import ShotKeys, name_of
from protocol.messages import (
    CmdReply,
    DroneStateMsg,
    TickMsg,
    TokenDoneMsg,
    decode,
    encode,
    event_commands,
)
from protocol.runtime import (
    CUT_ACTIONS,
    SCENE,
    SCENE_SEQ,
    CutCmd,
    CutMsg,
    CutStatus,
    ExtKeys,
    TraceMsg,
    close_service_bridge,
    decode_ext,
    drops_line,
    encode_ext,
    open_service_bridge,
    publish_health,
    reliable_publisher,
    run_service,
)
from protocol.zenoh_glue import AsyncBridge, Request, ZenohConfig, add_zenoh_arguments, config_from_flags
from studio.measure.cut import CutEntry
from studio.measure.live_cut import LiveCut, cut_message

__all__ = ["SceneConfig", "Scene", "main"]

log = logging.getLogger(__name__)


@dataclass
class SceneConfig:
    shot: Any
    zenoh: ZenohConfig
    cmd_timeout_s: float = 2.0
    noise_std: float = 0.0      # motion capture: std of the noise on the actors' positions, m
    latency_s: float = 0.0      # motion capture: how late each measurement is
    seed: int = 0               # the run's seed (the noise's, as sim takes it)


class Scene:
    """The scene service (see the module docstring)."""

    def __init__(self, cfg: SceneConfig) -> None:
        self.cfg = cfg
        self.shot = cfg.shot
        self.keys = ShotKeys.for_shot(cfg.shot)
        self.ext = ExtKeys(self.keys)
        self.world = World(cfg.shot, noise_std=cfg.noise_std, latency_s=cfg.latency_s, seed=cfg.seed)
        self.states: dict[str, DroneStateMsg] = {}
        self.counters = {"ticks": 0, "events_sent": 0, "commands_refused": 0, "commands_unanswered": 0, "cuts": 0,
                         "cut_commands": 0}
        self.cut = LiveCut(cfg.shot)
        self._cut_pub = None
        self._cut_msgs: list[CutMsg] = []

    # ------------------------------------------------------------------ the live cut
    def _publish_cuts(self, entries: list[CutEntry]) -> None:
        for e in entries:
            msg = cut_message(e, self.cut.dt, taken=self.cut.taken is not None)
            self._cut_msgs.append(msg)
            self.counters["cuts"] += 1
            log.info("cut: %s on air from %.2f s (%s)", msg.camera, msg.t, msg.reason)
            if self._cut_pub is not None:   # None until serving (a scene driven directly, as in the tests)
                self._cut_pub.put(encode_ext(msg))

    async def _traces(self, q: asyncio.Queue) -> None:
        while True:
            key, data = await q.get()
            tm = decode_ext(data, TraceMsg, key=key)
            if tm is None:
                continue
            x = tm.x_next if tm.x_next is not None else (tm.x_true if tm.x_true is not None else tm.x_meas)
            self._publish_cuts(self.cut.trace(tm.drone, tm.tick, x, tm.framing, tm.plan_end))

    def cut_command(self, cmd: CutCmd | None) -> CutStatus:
        """The director's take, hand-back or question to the live cut, and the cut's answer."""
        if cmd is None:
            applied, reason = False, "not a cut command (CutCmd)"
        elif cmd.action not in CUT_ACTIONS:
            applied, reason = False, f"unknown action {cmd.action!r} (one of {', '.join(CUT_ACTIONS)})"
        elif cmd.action == "take" and cmd.camera not in self.cut.cameras:
            applied, reason = False, f"no camera {cmd.camera!r} in the shot (it has {', '.join(self.cut.cameras)})"
        else:
            applied, reason = True, ""
            if cmd.action == "take":
                self.cut.take(cmd.camera)
            elif cmd.action == "release":
                self.cut.release()
            self.counters["cut_commands"] += cmd.action != "status"
        return CutStatus(applied=applied, reason=reason, on_air=self.cut.on_air, taken=self.cut.taken,
                         cut=list(self._cut_msgs))

    async def _on_cut_query(self, req: Request) -> tuple[str, bytes] | None:
        cmd = decode_ext(req.payload, CutCmd, key=req.key) if req.payload else CutCmd(action="status")
        return self.ext.cut_cmd, encode_ext(self.cut_command(cmd))

    async def _send_event(self, bridge: AsyncBridge, index: int, event) -> None:
        for verb, cmd in event_commands(event, f"scene-event-{index}"):
            key = self.keys.cmd(event.drone, verb)
            replies = await bridge.query(key, encode(cmd), timeout=self.cfg.cmd_timeout_s)
            answers = [decode(r.payload, CmdReply, key=key) for r in replies if r.ok]
            answers = [a for a in answers if a is not None]
            self.counters["events_sent"] += 1
            if not answers:
                self.counters["commands_unanswered"] += 1
                log.warning("event at %.2f s: no agent answered the %s command for %s", event.at, verb, event.drone)
            elif not all(a.applied for a in answers):
                self.counters["commands_refused"] += 1
                log.warning("event at %.2f s: %s refused the %s command: %s", event.at, event.drone, verb,
                            "; ".join(a.reason for a in answers if not a.applied))

    async def _on_state_query(self, req: Request) -> tuple[str, bytes] | None:
        try:
            name = name_of(req.key, "state")
        except ValueError:
            return None
        msg = self.states.get(name)
        return None if msg is None else (self.keys.state(name), encode(msg))

    async def _states(self, q: asyncio.Queue) -> None:
        while True:
            _, msg = await q.get()
            self.states[msg.drone] = msg

    async def _ticks(self, bridge: AsyncBridge, q: asyncio.Queue) -> None:
        mocap = {s.name: reliable_publisher(bridge, self.keys.mocap(s.name)) for s in self.shot.subjects}
        ready = reliable_publisher(bridge, self.keys.token_done(SCENE))
        while True:
            _, tick = await q.get()
            while not q.empty():  # after a stall: the newest tick (the skipped ticks' events still go out)
                _, tick = q.get_nowait()
            t = float(tick.t)
            for index, event in list(self.world.due(t)):
                await self._send_event(bridge, index, event)
            for m in self.world.measure(t):
                mocap[m.name].put(encode(m))
            for s in self.shot.subjects:   # the cut judges the pictures on the actors' true places
                self._publish_cuts(self.cut.mocap(s.name, t, s.position(t), s.velocity(t)))
            ready.put(encode(TokenDoneMsg(holder=SCENE, tick=tick.tick, seq=SCENE_SEQ)))
            self.counters["ticks"] += 1

    async def serve(self, stop: asyncio.Event) -> int:
        session, bridge = await open_service_bridge(self.cfg.zenoh)
        try:
            tick_q = bridge.subscribe(self.keys.tick, TickMsg)
            state_q = bridge.subscribe(self.keys.all_states, DroneStateMsg)
            trace_q = bridge.subscribe(self.ext.all_traces)
            self._cut_pub = reliable_publisher(bridge, self.ext.cut)
            bridge.queryable(f"{self.keys.prefix}/state/*", self._on_state_query)
            bridge.queryable(self.ext.cut_cmd, self._on_cut_query)
            bridge.declare_token(self.ext.scene_alive)
            async with asyncio.TaskGroup() as tg:
                tasks = [tg.create_task(self._ticks(bridge, tick_q)), tg.create_task(self._states(state_q)),
                         tg.create_task(self._traces(trace_q)),
                         tg.create_task(publish_health(bridge, self.ext, "scene", lambda: self.counters))]
                await stop.wait()
                for task in tasks:
                    task.cancel()
            log.info(drops_line("scene"))
            return 0
        finally:
            await close_service_bridge(session, bridge)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--shot", required=True, help="shot file or shipped shot name")
    parser.add_argument("--noise", type=finite, default=0.0, metavar="SIGMA",
                        help="motion capture: std of the noise on the actors' positions, m (0-1; default 0)")
    parser.add_argument("--latency-ms", type=finite, default=0.0, metavar="MS",
                        help="motion capture: how late each measurement is (default 0)")
    parser.add_argument("--seed", type=int, default=0, help="the run's seed: the noise's (as sim takes it; default 0)")
    add_zenoh_arguments(parser, identity="scene")


def config_from_args(args: argparse.Namespace, shot) -> SceneConfig:
    zcfg = config_from_flags(args)
    noise, latency, seed = float(args.noise), float(args.latency_ms), int(args.seed)
    if not 0.0 <= noise <= MAX_NOISE:
        raise ValueError(f"--noise: a standard deviation from 0 to {MAX_NOISE:g} m, got {noise:g}")
    if not 0.0 <= latency <= MAX_LATENCY_MS:
        raise ValueError(f"--latency-ms: milliseconds from 0 to {MAX_LATENCY_MS:g}, got {latency:g}")
    if not 0 <= seed < 2**31:
        raise ValueError(f"--seed: an integer from 0 to {2**31 - 1}, got {seed}")
    return SceneConfig(shot=shot, zenoh=zcfg, noise_std=noise, latency_s=latency / 1e3, seed=seed)


def main(cfg: SceneConfig) -> int:
    """Run the scene until SIGINT/SIGTERM; 0 on a clean stop, 1 if Zenoh cannot open."""
    return run_service("scene", Scene(cfg).serve)
