"""``skyrail monitor``: a live terminal table of every drone, from plain Zenoh subscriptions.

It subscribes to ``stats/*``, ``state/*``, ``token``, ``round``, the agents' liveliness tokens and the
processes' ``health/*`` (of one shot with ``--shot``, else of every shot), folds them into the one model
of the live scene (:class:`studio.live.scene.LiveScene`, its rules: who is alive or stale, whose token)
and shows, per drone: alive (or stale), tick, solve time, solver status, largest slack, framing error,
clearances; who holds the token; who is alive; the newest round; and how many undecodable payloads each
process dropped.

``--once --json`` prints one snapshot, the contract object::

    {"token_holder": "cam1" | null,
     "drones": {"cam1": {"alive": true, "tick": 812, "solve_ms": 2.1, "status": "ok",
                         "slack_max": 0.0, "framing_px": 11.0, ...}}}

(extended with ``min_subject_clearance``, ``min_obstacle_clearance``, ``min_drone_separation_m``,
``failures`` and ``stale`` (alive, not heard of for ``DRONE_FRESH_S``) per drone; at the top
``token_holders``, ``alive``, ``dropped``: the undecodable payloads each process reports in its health
message, ``dropped_here``: those the monitor itself dropped, and ``round``: ``{"tick", "round_ms",
"missed_deadlines"}`` of the coordinator's newest round, null before one), after gathering for at
most ``--wait`` seconds (less once every live drone has reported); with nothing alive the
``drones`` object is empty.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from typing import Any

from protocol import messages
from protocol.keys import ShotKeys
from protocol.messages import DroneStateMsg, SolveStatsMsg, TokenTraffic
from protocol.runtime import ExtKeys, HealthMsg, RoundMsg, decode_ext
from protocol.shell import STOP_SIGNALS
from protocol.shot import ShotError, resolve_shot
from protocol.zenoh_glue import AsyncBridge, SessionError, add_zenoh_arguments, open_session
from studio.live.scene import LiveScene

__all__ = ["MonitorView", "add_arguments", "run"]

def _num(v: Any, nd: int = 3) -> float | None:
    if v is None:
        return None
    v = float(v)
    return round(v, nd) if math.isfinite(v) else None


class MonitorView:
    """What the monitor shows, a view over the one model of the live scene (:class:`studio.live.scene.LiveScene`):
    fed by :meth:`feed` and :meth:`feed_live`, rendered by :meth:`snapshot` and :meth:`table`."""

    def __init__(self, scene: LiveScene | None = None) -> None:
        self.scene = scene if scene is not None else LiveScene()

    def feed_live(self, key: str, alive: bool, now: float = 0.0) -> None:
        self.scene.on_liveliness(key, alive, now)

    def feed(self, msg: Any, now: float = 0.0) -> None:
        """Any decoded message (state, stats, token traffic, round, health, ...)."""
        self.scene.on_message(msg, now)

    def token_holder(self, now: float) -> str | None:
        return self.scene.holder(now)

    def drone_names(self) -> list[str]:
        """The drones shown: those alive and those that reported stats."""
        return sorted(n for n, d in self.scene.drones.items() if d.alive or d.stats is not None)

    def reported(self, drone: str) -> bool:
        d = self.scene.drones.get(drone)
        return d is not None and d.stats is not None

    def snapshot(self, now: float) -> dict[str, Any]:
        drones = {}
        for name in self.drone_names():
            d = self.scene.drones[name]
            s = d.stats
            drones[name] = {
                "alive": d.alive,
                "tick": d.tick if d.tick >= 0 else None,
                "solve_ms": _num(s.solve_ms) if s else None,
                "status": s.status if s else None,
                "slack_max": _num(s.slack_max, 4) if s else None,
                "framing_px": _num(s.framing_px, 1) if s else None,
                "min_subject_clearance": _num(s.min_subject_clearance) if s else None,
                "min_obstacle_clearance": _num(s.min_obstacle_clearance) if s else None,
                "min_drone_separation_m": _num(s.min_drone_separation_m) if s else None,
                "failures": s.failures if s else None,
                "stale": self.scene.stale(name, now),
            }
        r = self.scene.round
        return {"token_holder": self.token_holder(now), "token_holders": list(self.scene.holders(now)), "drones": drones,
                "alive": sorted(n for n, d in self.scene.drones.items() if d.alive),
                "dropped": {p: h.dropped for p, h in sorted(self.scene.health.items())},
                "dropped_here": messages.STATS.total,
                "round": None if r is None else {"tick": r.tick, "round_ms": _num(r.round_ms),
                                                 "missed_deadlines": r.missed_deadlines}}

    def table(self, now: float) -> str:
        snap = self.snapshot(now)

        def f(v, fmt):
            return "-" if v is None else format(v, fmt)

        lines = [f"{'drone':<10} {'alive':<5} {'tick':>6} {'solve ms':>8} {'status':<15} {'slack':>6} "
                 f"{'framing px':>10} {'subj clr':>8} {'obst clr':>8} {'sep m':>6}"]
        for name, d in snap["drones"].items():
            alive = ("stale" if d["stale"] else "yes") if d["alive"] else "no"
            lines.append(f"{name:<10} {alive:<5} {f(d['tick'], 'd'):>6} {f(d['solve_ms'], '.2f'):>8} "
                         f"{(d['status'] or '-'):<15} {f(d['slack_max'], '.2f'):>6} {f(d['framing_px'], '.1f'):>10} "
                         f"{f(d['min_subject_clearance'], '.2f'):>8} {f(d['min_obstacle_clearance'], '.2f'):>8} "
                         f"{f(d['min_drone_separation_m'], '.2f'):>6}")
        if not snap["drones"]:
            lines.append("(no drone alive)")
        lines.append(f"token: {', '.join(snap['token_holders']) or '-'}    alive: {', '.join(snap['alive']) or '-'}")
        if snap["round"] is not None:
            r = snap["round"]
            lines.append(f"round: tick {r['tick']}, {f(r['round_ms'], '.1f')} ms, {r['missed_deadlines']} missed deadline(s)")
        if snap["dropped"]:
            lines.append("undecodable payloads dropped: " + ", ".join(f"{p} {n}" for p, n in snap["dropped"].items()))
        return "\n".join(lines)


async def _watch(args: argparse.Namespace, out) -> int:
    keys = ShotKeys.any() if args.shot is None else ShotKeys.for_shot(args.shot)
    ext = ExtKeys(keys)
    session = await asyncio.to_thread(open_session, args)
    view = MonitorView()
    loop = asyncio.get_running_loop()
    try:
        with AsyncBridge(session) as bridge:
            live = bridge.liveliness(keys.all_agents, history=True)
            stats = bridge.subscribe(keys.all_stats, SolveStatsMsg)
            states = bridge.subscribe(keys.all_states, DroneStateMsg)
            token = bridge.subscribe(keys.token_traffic, TokenTraffic)
            health = bridge.subscribe(ext.all_health)
            rounds = bridge.subscribe(ext.round)

            def drain() -> None:
                now = loop.time()
                while not live.empty():
                    ev = live.get_nowait()
                    view.feed_live(ev.key, ev.alive, now)
                for q in (stats, states, token):
                    while not q.empty():
                        view.feed(q.get_nowait().payload, now)
                for q, kind in ((health, HealthMsg), (rounds, RoundMsg)):
                    while not q.empty():
                        key, data = q.get_nowait()
                        msg = decode_ext(data, kind, key=key)
                        if msg is not None:
                            view.feed(msg, now)

            if args.once:
                start = loop.time()
                while True:
                    await asyncio.sleep(0.05)
                    drain()
                    elapsed = loop.time() - start
                    alive = [n for n, d in view.scene.drones.items() if d.alive]
                    complete = elapsed >= 0.3 and all(view.reported(n) for n in alive)
                    if complete and (not alive or view.scene.token.tick >= 0 or elapsed >= 0.6):
                        break
                    if elapsed >= args.wait:
                        break
                snap = view.snapshot(loop.time())
                print(json.dumps(snap) if args.json else view.table(loop.time()), file=out, flush=True)
                return 0
            tty = bool(getattr(out, "isatty", lambda: False)())
            stop = asyncio.Event()   # SIGINT/SIGTERM end the live view cleanly (exit 0), as every command's
            for sig in STOP_SIGNALS:
                try:
                    loop.add_signal_handler(sig, stop.set)
                except (RuntimeError, ValueError):  # not the main thread: only its caller ends it
                    pass
            while not stop.is_set():
                try:
                    await asyncio.wait_for(stop.wait(), args.period)
                    break
                except TimeoutError:
                    pass
                drain()
                now = loop.time()
                if args.json:
                    print(json.dumps(view.snapshot(now)), file=out, flush=True)
                elif tty:
                    out.write("\x1b[H\x1b[2J" + time.strftime("%H:%M:%S ") + "skyrail monitor (Ctrl-C to quit)\n"
                              + view.table(now) + "\n")
                    out.flush()
                else:
                    print(view.table(now) + "\n", file=out, flush=True)
            return 0
    finally:
        await asyncio.to_thread(session.close)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--shot", default=None, help="only this shot (its name, file or shipped name; default: every shot)")
    parser.add_argument("--once", action="store_true", help="print one snapshot and exit")
    parser.add_argument("--json", action="store_true", help="print JSON (the contract object) instead of the table")
    parser.add_argument("--wait", type=float, default=2.0, metavar="S", help="--once: gather for at most S s (default 2)")
    parser.add_argument("--period", type=float, default=0.5, metavar="S", help="refresh period of the live view (default 0.5 s)")
    add_zenoh_arguments(parser, identity="observer")


def run(args: argparse.Namespace, out=None) -> int:
    """``skyrail monitor``: 0 on exit (Ctrl-C ends the live view), 1 if Zenoh cannot open, 2 on bad flags."""
    out = out or sys.stdout
    for flag, v in (("--wait", args.wait), ("--period", args.period)):
        if not (math.isfinite(v) and v > 0):
            print(f"skyrail monitor: {flag}: must be a positive number of seconds, got {v}", file=sys.stderr)
            return 2
    if args.shot is not None:
        try:
            args.shot = resolve_shot(args.shot).name
        except ShotError:
            pass  # a shot's name rather than its file
    try:
        return asyncio.run(_watch(args, out))
    except SessionError as exc:
        print(f"skyrail monitor: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"skyrail monitor: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
