"""``skyrail monitor``: a live terminal table of every drone, from plain Zenoh subscriptions.

It subscribes to ``stats/*``, ``state/*``, ``token``, the agents' liveliness tokens and the
processes' ``health/*`` (of one shot with ``--shot``, else of every shot) and shows, per drone:
alive, tick, solve time, solver status, largest slack, framing error, clearances; who holds the
token; who is alive; and how many undecodable payloads each process dropped.

``--once --json`` prints one snapshot, the contract object::

    {"token_holder": "cam1" | null,
     "drones": {"cam1": {"alive": true, "tick": 812, "solve_ms": 2.1, "status": "ok",
                         "slack_max": 0.0, "framing_px": 11.0, ...}}}

(extended with ``min_subject_clearance``, ``min_obstacle_clearance``, ``min_drone_separation_m``
and ``failures`` per drone; at the top ``alive``, ``dropped``: the undecodable payloads each process
reports in its health message, and ``dropped_here``: those the monitor itself dropped), after gathering for at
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
from dataclasses import dataclass, field
from typing import Any

from protocol import messages
from protocol.keys import ShotKeys, parse
from protocol.messages import DroneStateMsg, SolveStatsMsg, TokenDoneMsg, TokenMsg, TokenTraffic
from protocol.runtime import ExtKeys, HealthMsg, decode_ext
from protocol.shell import STOP_SIGNALS
from protocol.shot import ShotError, resolve_shot
from protocol.zenoh_glue import AsyncBridge, SessionError, add_zenoh_arguments, open_session
from studio.live.token_watch import TOKEN_FRESH_S, TokenWatch

__all__ = ["MonitorView", "add_arguments", "run"]

def _num(v: Any, nd: int = 3) -> float | None:
    if v is None:
        return None
    v = float(v)
    return round(v, nd) if math.isfinite(v) else None


@dataclass
class MonitorView:
    """What the monitor knows; fed by :meth:`feed_*`, rendered by :meth:`snapshot` and :meth:`table`."""

    alive: dict[str, bool] = field(default_factory=dict)
    stats: dict[str, SolveStatsMsg] = field(default_factory=dict)
    states: dict[str, DroneStateMsg] = field(default_factory=dict)
    token: TokenWatch = field(default_factory=lambda: TokenWatch(TOKEN_FRESH_S))
    health: dict[str, HealthMsg] = field(default_factory=dict)

    def feed_live(self, key: str, alive: bool) -> None:
        try:
            info = parse(key)
        except ValueError:
            return
        if info.family == "agents" and info.name:
            self.alive[info.name] = alive

    def feed_stats(self, msg: SolveStatsMsg) -> None:
        self.stats[msg.drone] = msg

    def feed_state(self, msg: DroneStateMsg) -> None:
        self.states[msg.drone] = msg

    def feed_token(self, msg: TokenMsg | TokenDoneMsg, now: float) -> None:
        """A token, or a done (which hands the token along its chain: :class:`studio.live.token_watch.TokenWatch`)."""
        self.token.feed(msg, now)

    def token_holder(self, now: float) -> str | None:
        return self.token.holder(now)

    def drone_names(self) -> list[str]:
        names = [n for n, a in self.alive.items() if a] + list(self.stats)
        return sorted(dict.fromkeys(names))

    def snapshot(self, now: float) -> dict[str, Any]:
        drones = {}
        for name in self.drone_names():
            s = self.stats.get(name)
            st = self.states.get(name)
            drones[name] = {
                "alive": bool(self.alive.get(name, False)),
                "tick": s.tick if s is not None else (st.tick if st is not None else None),
                "solve_ms": _num(s.solve_ms) if s else None,
                "status": s.status if s else None,
                "slack_max": _num(s.slack_max, 4) if s else None,
                "framing_px": _num(s.framing_px, 1) if s else None,
                "min_subject_clearance": _num(s.min_subject_clearance) if s else None,
                "min_obstacle_clearance": _num(s.min_obstacle_clearance) if s else None,
                "min_drone_separation_m": _num(s.min_drone_separation_m) if s else None,
                "failures": s.failures if s else None,
            }
        return {"token_holder": self.token_holder(now), "token_holders": list(self.token.holders(now)), "drones": drones,
                "alive": [n for n, a in sorted(self.alive.items()) if a],
                "dropped": {p: h.dropped for p, h in sorted(self.health.items())},
                "dropped_here": messages.STATS.total}

    def table(self, now: float) -> str:
        snap = self.snapshot(now)

        def f(v, fmt):
            return "-" if v is None else format(v, fmt)

        lines = [f"{'drone':<10} {'alive':<5} {'tick':>6} {'solve ms':>8} {'status':<15} {'slack':>6} "
                 f"{'framing px':>10} {'subj clr':>8} {'obst clr':>8} {'sep m':>6}"]
        for name, d in snap["drones"].items():
            lines.append(f"{name:<10} {'yes' if d['alive'] else 'no':<5} {f(d['tick'], 'd'):>6} {f(d['solve_ms'], '.2f'):>8} "
                         f"{(d['status'] or '-'):<15} {f(d['slack_max'], '.2f'):>6} {f(d['framing_px'], '.1f'):>10} "
                         f"{f(d['min_subject_clearance'], '.2f'):>8} {f(d['min_obstacle_clearance'], '.2f'):>8} "
                         f"{f(d['min_drone_separation_m'], '.2f'):>6}")
        if not snap["drones"]:
            lines.append("(no drone alive)")
        lines.append(f"token: {', '.join(snap['token_holders']) or '-'}    alive: {', '.join(snap['alive']) or '-'}")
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

            def drain() -> None:
                now = loop.time()
                while not live.empty():
                    ev = live.get_nowait()
                    view.feed_live(ev.key, ev.alive)
                while not stats.empty():
                    view.feed_stats(stats.get_nowait().payload)
                while not states.empty():
                    view.feed_state(states.get_nowait().payload)
                while not token.empty():
                    view.feed_token(token.get_nowait().payload, now)
                while not health.empty():
                    key, data = health.get_nowait()
                    msg = decode_ext(data, HealthMsg, key=key)
                    if msg is not None:
                        view.health[msg.process] = msg

            if args.once:
                start = loop.time()
                while True:
                    await asyncio.sleep(0.05)
                    drain()
                    elapsed = loop.time() - start
                    alive = [n for n, a in view.alive.items() if a]
                    complete = elapsed >= 0.3 and all(n in view.stats for n in alive)
                    if complete and (not alive or view.token is not None or elapsed >= 0.6):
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
