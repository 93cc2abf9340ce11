"""The live scene as the director's studio knows it: every drone, actor, the token's holders and the live cut,
from the decoded messages of the shot flying (``skyrail/**``) and the agents' liveliness. Pure: no server, no Zenoh."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol import messages as m
from protocol.runtime import CutMsg, CutStatus, TraceMsg
from protocol.shot import Shot
from studio.director.edits import Vec3, vec3
from studio.live.token_watch import TokenWatch
from vehicle.model import PX, PZ

__all__ = ["DroneLive", "LiveScene"]


@dataclass
class DroneLive:
    """The newest of one drone as its messages tell it."""

    name: str
    x: np.ndarray | None = None
    tick: int = -1
    t_s: float = 0.0
    horizon: np.ndarray | None = None       # (N+1, 3) planned positions
    rail: list[Vec3] = field(default_factory=list)
    closed: bool = False
    rail_version: int = 0
    framing: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)  # subject -> (sx, sy, distance, weight)
    status: str = "-"
    solve_ms: float | None = None
    framing_px: float | None = None
    flying_state: str = "-"
    alive: bool = False


class LiveScene:
    """Every drone, actor and the token holder, from decoded messages (``on_message``) and liveliness (``on_alive``).

    Seeded from the shot when there is one (rails, framing goals, names); each ``on_message``
    returns the name of the drone it changed, "actors" or "token", or None.
    """

    def __init__(self, shot: Shot | None = None) -> None:
        self.drones: dict[str, DroneLive] = {}
        self.actors: dict[str, np.ndarray] = {}
        self.token = TokenWatch(fresh_s=None)   # followed along each chain (a token per group with parallel turns)
        self.tick = -1
        self.cut: list[Any] = []          # the live cut's CutMsgs, in time order
        self.taken: str | None = None     # the camera the director took (None: the cut is automatic)
        if shot is not None:
            for d in shot.drones:
                self.drones[d.name] = DroneLive(d.name, rail=[vec3(p) for p in d.rail], closed=bool(d.closed),
                                                framing={f.subject: (*f.screen, f.distance, f.weight) for f in d.framing})

    def drone(self, name: str) -> DroneLive:
        d = self.drones.get(name)
        if d is None:
            d = self.drones[name] = DroneLive(name)
        return d

    def on_alive(self, drone: str, alive: bool) -> str:
        self.drone(drone).alive = bool(alive)
        return drone

    def on_message(self, msg: Any) -> str | None:
        match msg:
            case CutMsg():
                if not self.cut or msg.t >= self.cut[-1].t:
                    self.cut.append(msg)
                    self.taken = msg.camera if msg.taken else None
                return "cut"
            case CutStatus():     # the scene's answer to a take, a hand-back or a question (a page opened mid-shot)
                if len(msg.cut) >= len(self.cut):
                    self.cut = list(msg.cut)
                self.taken = msg.taken
                return "cut"
            case m.DroneStateMsg():
                x = np.asarray(msg.x, dtype=float)
                if x.shape != (10,) or not np.all(np.isfinite(x)):
                    return None
                d = self.drone(msg.drone)
                d.x, d.tick, d.t_s, d.flying_state = x, msg.tick, float(msg.t), msg.flying_state
                return d.name
            case m.PlanMsg():
                try:
                    states = msg.states_array()
                except ValueError:
                    return None
                d = self.drone(msg.drone)
                d.horizon = states[:, PX:PZ + 1]
                return d.name
            case m.SolveStatsMsg():
                d = self.drone(msg.drone)
                d.status, d.solve_ms, d.framing_px = msg.status, float(msg.solve_ms), msg.framing_px
                d.tick = max(d.tick, int(msg.tick))
                return d.name
            case m.MocapMsg():
                self.actors[msg.name] = np.asarray(msg.position, dtype=float)
                return "actors"
            case m.TokenMsg():
                self.token.feed(msg)
                self.tick = max(self.tick, int(msg.tick))
                return "token"
            case m.TokenDoneMsg():
                return "token" if self.token.feed(msg) else None
            case TraceMsg():
                d = self.drone(msg.drone)
                changed = d.rail_version != msg.rail_version or [vec3(p) for p in msg.rail] != d.rail
                d.rail, d.closed, d.rail_version = [vec3(p) for p in msg.rail], bool(msg.rail_closed), msg.rail_version
                framing = {f[0]: (float(f[1]), float(f[2]), float(f[3]), float(f[4])) for f in msg.framing}
                changed = changed or framing != d.framing
                d.framing = framing
                return d.name if changed else None
        return None

    @property
    def token_holder(self) -> str | None:
        """Who holds the token (the first, with parallel turns; None: nobody)."""
        return self.token.holder()

    @property
    def on_air(self) -> str | None:
        """The camera the live cut has on air (None: no cut heard yet)."""
        return self.cut[-1].camera if self.cut else None

    def program_markdown(self) -> str:
        """The program line: the camera on air, since when, why, and whether the director took it."""
        if not self.cut:
            return "**on air:** - (no cut yet: the scene cuts once the drones fly)"
        c = self.cut[-1]
        if self.taken is not None and self.taken != c.camera:
            who = f"the director took {self.taken}: on air from the next moment"
        else:
            who = "taken by the director" if self.taken is not None else "automatic cut"
        return f"**on air:** {c.camera} since {c.t:.2f} s ({who}): {c.reason}; {len(self.cut)} shot(s) so far"

    def status_markdown(self) -> str:
        """A table of every drone: alive, tick, status, solve time, framing error, and who holds the token."""
        holders = self.token.holders()
        lines = [f"**token:** {', '.join(holders) or '-'}", "",
                 "| drone | alive | tick | status | solve ms | framing px |", "|---|---|---|---|---|---|"]
        for d in self.drones.values():
            holder = " (token)" if d.name in holders else ""
            solve = "-" if d.solve_ms is None else f"{d.solve_ms:.1f}"
            px = "-" if d.framing_px is None else f"{d.framing_px:.0f}"
            lines.append(f"| {d.name}{holder} | {'yes' if d.alive else 'no'} | {d.tick} | {d.status} | {solve} | {px} |")
        return "\n".join(lines)

