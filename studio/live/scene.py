"""The live scene: the one model of a shot flying that every watcher keeps (the director's studio, the Foxglove scene,
the monitor), folded from the decoded ``skyrail/**`` messages and the agents' liveliness as they arrive.

Pure: no Zenoh, no server, no clock. Every input carries the time ``now`` (s, any monotonic clock of the watcher's:
the director's and the monitor's ``time.monotonic()``, a recording's log time), and only the questions of freshness
(:meth:`LiveScene.stale`, :meth:`LiveScene.holders`) depend on it.

The rules, written once:

- **A drone** is known from the shot (its rail, framing goals, radius, in the shot's order) or from its first
  message. Its *tick* is the newest heard from it (state, plan, stats or trace); its *state* the newest whose ``x``
  is ten finite numbers (another changes nothing: a drone drawn at NaN is drawn nowhere).
- **Alive** is its agent's liveliness token; a drone alive but not heard of (a state, plan, stats or trace, or its
  token appearing) for :data:`DRONE_FRESH_S` is **stale**: its agent's heartbeat (``agent.service.HEARTBEAT_S``,
  0.2 s, a state and stats while it does not plan) has been missed five times.
- **The rail and framing in force** are the agent's own, from its newest trace (operator edits and shot events
  included, as the planner flies them); until a drone's first trace, the shot's, its ``[[events]]`` rails applied as
  the shot clock (the newest ``t`` of a tick, state or token) reaches them.
- **The radius** is the shot's (else the schema's default) until a plan names its own.
- **The token's holders** follow each chain through the hand-backs (:class:`studio.live.token_watch.TokenWatch`),
  nobody's once not heard of for ``TOKEN_FRESH_S``.
- **The cut** is the scene's: shots on air in time order (an older one arriving late changes nothing), the whole
  cut so far from the scene's answer to a question; the camera the director took.
- **Colours** go by place: drones and actors in the shot's order, then as first heard.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import msgspec
import numpy as np

from protocol import messages as m
from protocol.keys import parse
from protocol.runtime import CutMsg, CutStatus, HealthMsg, RoundMsg, TraceMsg
from protocol.shot import Drone, Shot, Subject
from studio.live.token_watch import TOKEN_FRESH_S, TokenWatch
from vehicle.model import NX, PX, PZ

__all__ = ["Change", "DRONE_FRESH_S", "DroneLive", "LiveScene", "Vec3"]

DRONE_FRESH_S = 1.0
"""A drone alive but not heard of for this long (s) is stale: five of its agent's 0.2 s heartbeats missed."""

Vec3 = tuple[float, float, float]
Goal = tuple[float, float, float, float]   # screen x, screen y (fractions), distance (m), weight

_DEFAULT_RADIUS_M = float(next(f.default for f in msgspec.structs.fields(Drone) if f.name == "radius"))
_DEFAULT_RADII: Vec3 = tuple(float(r) for r in next(f.default for f in msgspec.structs.fields(Subject)
                                                      if f.name == "radii"))  # type: ignore[assignment]


def _vec3(p: Sequence[float]) -> Vec3:
    return (float(p[0]), float(p[1]), float(p[2]))


class Change(NamedTuple):
    """What one input changed: ``kind`` (``"state"``, ``"plan"``, ``"stats"``, ``"rail"`` (the rail or framing in
    force), ``"alive"``, ``"actor"``, ``"token"``, ``"tick"``, ``"round"``, ``"cut"``, ``"health"``) and whose
    (a drone's or an actor's name, else "")."""

    kind: str
    name: str = ""


@dataclass
class DroneLive:
    """The newest of one drone, as its messages tell it."""

    name: str
    x: np.ndarray | None = None             # the newest usable state (model order, NX)
    t_s: float = 0.0                        # its shot time
    tick: int = -1                          # the newest tick heard from the drone
    flying_state: str = "-"
    state: m.DroneStateMsg | None = None    # the newest state message, usable or not
    plan: m.PlanMsg | None = None
    horizon: np.ndarray | None = None       # (N+1, 3) planned positions
    radius_m: float = _DEFAULT_RADIUS_M
    stats: m.SolveStatsMsg | None = None
    rail: list[Vec3] = field(default_factory=list)
    closed: bool = False
    rail_version: int = 0
    traced: bool = False                    # a trace was heard: the rail and framing are the agent's own
    framing: dict[str, Goal] = field(default_factory=dict)   # subject -> goal
    alive: bool = False
    heard_at: float | None = None           # `now` of its newest message or its token appearing

    @property
    def status(self) -> str | None:
        return None if self.stats is None else self.stats.status

    @property
    def solve_ms(self) -> float | None:
        return None if self.stats is None else float(self.stats.solve_ms)

    @property
    def framing_px(self) -> float | None:
        return None if self.stats is None else self.stats.framing_px

    def _heard(self, tick: int, now: float) -> None:
        self.tick = max(self.tick, int(tick))
        self.heard_at = now if self.heard_at is None else max(self.heard_at, now)


class LiveScene:
    """Every drone, actor, the token's holders, the rounds and the cut, from :meth:`on_message` and
    :meth:`on_alive` (see the module docstring for the rules). Seeded from the shot when there is one."""

    def __init__(self, shot: Shot | None = None, *, token_fresh_s: float | None = TOKEN_FRESH_S) -> None:
        self.drones: dict[str, DroneLive] = {}
        self.actors: dict[str, np.ndarray] = {}           # name -> newest position (m)
        self.actor_radii: dict[str, Vec3] = {}
        self._actor_order: dict[str, int] = {}
        self.token = TokenWatch(fresh_s=token_fresh_s)
        self.tick = -1                                    # the newest tick of a token or the clock
        self.t_s = -math.inf                              # the shot clock: the newest t heard
        self.round: RoundMsg | None = None                # the coordinator's newest record of a tick
        self.cut: list[CutMsg] = []                       # the live cut's shots on air, in time order
        self.taken: str | None = None                     # the camera the director took (None: the cut is automatic)
        self.health: dict[str, HealthMsg] = {}            # process -> its newest counters
        self.rail_events: list[tuple[float, str, list[Vec3], bool]] = []   # (at, drone, rail, closed), by time
        self._next_event = 0
        if shot is not None:
            for d in shot.drones:
                self.drones[d.name] = DroneLive(d.name, rail=[_vec3(p) for p in d.rail], closed=bool(d.closed),
                                                radius_m=float(d.radius),
                                                framing={f.subject: (*f.screen, f.distance, f.weight) for f in d.framing})
            for s in shot.subjects:
                self.actor_radii[s.name] = _vec3(s.radii)
                self.actor_place(s.name)
            self.rail_events = sorted(((float(e.at), e.drone, [_vec3(p) for p in e.rail], bool(e.closed))
                                        for e in shot.events if e.rail is not None), key=lambda e: e[0])

    # ------------------------------------------------------------------ who is who
    def drone(self, name: str) -> DroneLive:
        """The drone `name`, known from now on if it was not."""
        d = self.drones.get(name)
        if d is None:
            d = self.drones[name] = DroneLive(name)
        return d

    def drone_place(self, name: str) -> int:
        """The drone's place (its colour's): in the shot's order, then as first heard."""
        self.drone(name)
        return list(self.drones).index(name)

    def actor_place(self, name: str) -> int:
        """The actor's place (its colour's): in the shot's order, then as first heard."""
        return self._actor_order.setdefault(name, len(self._actor_order))

    def radii_of(self, actor: str) -> Vec3:
        """An actor's collision ellipsoid's semi-axes (m): the shot's, else the shot schema's default."""
        return self.actor_radii.get(actor, _DEFAULT_RADII)

    # ------------------------------------------------------------------ liveliness and freshness
    def on_alive(self, drone: str, alive: bool, now: float = 0.0) -> Change:
        """The agent of `drone`'s liveliness token appeared (`alive`) or vanished."""
        d = self.drone(drone)
        d.alive = bool(alive)
        if alive:
            d.heard_at = now if d.heard_at is None else max(d.heard_at, now)
        return Change("alive", drone)

    def on_liveliness(self, key: str, alive: bool, now: float = 0.0) -> Change | None:
        """A liveliness token on `key`: an agent's (``skyrail/<shot>/agents/<drone>``) or, ignored, anything else."""
        try:
            info = parse(key)
        except ValueError:
            return None
        if info.family != "agents" or not info.name:
            return None
        return self.on_alive(info.name, alive, now)

    def stale(self, drone: str, now: float) -> bool:
        """Whether `drone` is alive but not heard of for :data:`DRONE_FRESH_S` at `now`."""
        d = self.drones.get(drone)
        return d is not None and d.alive and (d.heard_at is None or now - d.heard_at > DRONE_FRESH_S)

    def holders(self, now: float) -> tuple[str, ...]:
        """Who holds a token at `now` (several with parallel turns; empty: nobody)."""
        return self.token.holders(now)

    def holder(self, now: float) -> str | None:
        """The first of :meth:`holders`, or None."""
        return self.token.holder(now)

    @property
    def on_air(self) -> str | None:
        """The camera the live cut has on air (None: no cut heard yet)."""
        return self.cut[-1].camera if self.cut else None

    # ------------------------------------------------------------------ the shot clock
    def _clock(self, t: float) -> list[Change]:
        """The shot clock heard at `t`: the shot's rail events due for drones with no trace yet."""
        if not math.isfinite(t) or t <= self.t_s:
            return []
        self.t_s = float(t)
        changes = []
        while self._next_event < len(self.rail_events) and self.rail_events[self._next_event][0] <= t + 1e-9:
            _, name, rail, closed = self.rail_events[self._next_event]
            self._next_event += 1
            d = self.drone(name)
            if not d.traced:
                d.rail, d.closed = list(rail), closed
                changes.append(Change("rail", name))
        return changes

    # ------------------------------------------------------------------ the messages
    def on_message(self, msg: Any, now: float = 0.0) -> list[Change]:
        """One decoded message at `now`; what it changed (empty: nothing, or a message no watcher shows)."""
        match msg:
            case m.DroneStateMsg():
                d = self.drone(msg.drone)
                d._heard(msg.tick, now)
                d.state = msg
                x = np.asarray(msg.x, dtype=float)
                if x.shape != (NX,) or not np.all(np.isfinite(x)):
                    return self._clock(msg.t)
                d.x, d.t_s, d.flying_state = x, float(msg.t), msg.flying_state
                return [Change("state", d.name), *self._clock(msg.t)]
            case m.PlanMsg():
                try:
                    states = msg.states_array()
                except ValueError:
                    return []
                d = self.drone(msg.drone)
                d._heard(msg.tick, now)
                d.plan, d.horizon = msg, states[:, PX:PZ + 1]
                if math.isfinite(msg.radius_m) and msg.radius_m > 0:
                    d.radius_m = float(msg.radius_m)
                return [Change("plan", d.name)]
            case m.SolveStatsMsg():
                d = self.drone(msg.drone)
                d._heard(msg.tick, now)
                d.stats = msg
                return [Change("stats", d.name)]
            case TraceMsg():
                return self._trace(msg, now)
            case m.MocapMsg():
                self.actors[msg.name] = np.asarray(msg.position, dtype=float)
                self.actor_place(msg.name)
                return [Change("actor", msg.name)]
            case m.TokenMsg():
                self.token.feed(msg, now)
                self.tick = max(self.tick, int(msg.tick))
                return [Change("token"), *self._clock(msg.t)]
            case m.TokenDoneMsg():
                return [Change("token")] if self.token.feed(msg, now) else []
            case m.TickMsg():
                self.tick = max(self.tick, int(msg.tick))
                return [Change("tick"), *self._clock(msg.t)]
            case RoundMsg():
                if self.round is None or msg.tick >= self.round.tick:
                    self.round = msg
                    return [Change("round")]
                return []
            case CutMsg():
                if self.cut and msg.t < self.cut[-1].t:
                    return []
                self.cut.append(msg)
                self.taken = msg.camera if msg.taken else None
                return [Change("cut")]
            case CutStatus():     # the scene's answer to a take, a hand-back or a question (a page opened mid-shot)
                if len(msg.cut) >= len(self.cut):
                    self.cut = list(msg.cut)
                self.taken = msg.taken
                return [Change("cut")]
            case HealthMsg():
                self.health[msg.process] = msg
                return [Change("health", msg.process)]
        return []

    def _trace(self, msg: TraceMsg, now: float) -> list[Change]:
        d = self.drone(msg.drone)
        d._heard(msg.tick, now)
        rail = [_vec3(p) for p in msg.rail]
        framing = {f[0]: (float(f[1]), float(f[2]), float(f[3]), float(f[4])) for f in msg.framing}
        changed = (not d.traced or d.rail_version != msg.rail_version or rail != d.rail
                   or bool(msg.rail_closed) != d.closed or framing != d.framing)
        d.rail, d.closed, d.rail_version, d.framing, d.traced = rail, bool(msg.rail_closed), msg.rail_version, framing, True
        return [Change("rail", d.name)] if changed else []
