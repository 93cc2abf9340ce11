"""One drone's closed-loop step over its link: observe -> prepare -> finish -> fly -> advance -> predict -> record.

The in-process simulator (:mod:`agent.simulate`) runs one :class:`DroneLoop` per drone in one
process over lockstep ``fake://`` links; the agent service runs one behind Zenoh, over whatever
link it was given. Both call the same methods in the same order, so ``skyrail sim`` and
``skyrail demo`` make the same decisions by construction:

1. :meth:`DroneLoop.observe`: this tick's subject measurements (in the shot's order) and the
   link's state into the filters, each at its time stamp (this tick less its age);
2. :meth:`DroneLoop.prepare`: every planning step but the other drones' plans;
3. :meth:`DroneLoop.finish`: the others' newest plans in, the plan out (the landing policy may land);
4. :meth:`DroneLoop.fly`: the first input to the link;
5. :meth:`DroneLoop.advance`: a lockstep link simulated to the end of the tick (a real one flies on);
6. :meth:`DroneLoop.predict`: the tick done (the filters keep their measurements' times);
7. :meth:`DroneLoop.record`: the tick as its :class:`~protocol.runtime.TraceMsg` (the one record of a turn) for
   the report.

Operator edits go through :meth:`DroneLoop.apply` (checked, then applied, between two steps).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.core import DroneBrain
from agent.edits import apply_command, check_command, command_kind
from agent.mpcc.planner import Neighbour, Plan, Prepared
from agent.records import FramingSetpoint, framing_rows
from protocol.runtime import TraceMsg

__all__ = ["DroneLoop", "Observation", "Setpoints"]


def _vec3(p: Any) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


@dataclass(frozen=True)
class Observation:
    """What a drone saw at the start of a tick: the subjects measured, the link's report, the true state (simulated only)."""

    tick: int
    seen: Mapping[str, Any]   # subject -> measured position (3,)
    link_state: Any           # bebop_bridge.link.LinkState
    x_true: np.ndarray | None

    @property
    def x(self) -> np.ndarray:
        """The measured state."""
        return np.asarray(self.link_state.x, dtype=float)


@dataclass(frozen=True)
class Setpoints:
    """What the planner was asked to do during a tick (taken when it planned, before any later edit)."""

    framing: tuple[FramingSetpoint, ...]
    rail_version: int
    rail: tuple[tuple[float, float, float], ...]
    rail_closed: bool
    failures: int


def _floats(x: Any) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


class DroneLoop:
    """One drone's brain (filters and MPCC) flying through a :class:`~bebop_bridge.link.DroneLink` (see the module docstring)."""

    def __init__(self, shot: Any, name: str, link: Any, *, brain: DroneBrain | None = None, solver_kind: str = "rti",
                 on_compile: Any = None, assume_latency_s: float | None = None) -> None:
        self.shot = shot
        self.name = name
        self.link = link
        self.dt = float(shot.dt)
        self.brain = brain if brain is not None else DroneBrain(shot, name, solver_kind=solver_kind,
                                                                on_compile=on_compile, assume_latency_s=assume_latency_s)
        self.subjects = [s.name for s in shot.subjects]
        self.volume = shot.flight_volume()   # where an operator's rail may go
        drone = shot.drone(name)
        self.rail_points: tuple[tuple[float, float, float], ...] = tuple(_vec3(p) for p in drone.rail)
        self.filter_tick: int | None = None   # the newest tick observed
        self.twin_tick: int | None = None     # the tick a lockstep link has been simulated to

    @property
    def planner(self):
        return self.brain.planner

    # ------------------------------------------------------------------ edits
    def apply(self, cmd: Any, verb: str | None = None) -> str | None:
        """Check and apply an operator command (between two steps); why it was refused, or None."""
        reason = check_command(cmd, self.name, self.subjects, verb, self.volume)
        if reason is not None:
            return reason
        try:
            apply_command(self.planner, cmd)
        except (ValueError, KeyError) as exc:
            return str(exc)
        if command_kind(cmd) == "rail":
            self.rail_points = tuple(_vec3(p) for p in cmd.points)
        return None

    # ------------------------------------------------------------------ the step
    def observe(self, tick: int, seen: Mapping[str, Any], ages: Mapping[str, float] | None = None) -> Observation:
        """This tick's measurements into the filters: the subjects in `seen` (name -> position, ``ages[name]`` s
        old), then the link's state, each at its own time stamp on the shot clock."""
        brain = self.brain
        t = tick * self.dt
        ages = ages or {}
        self.filter_tick = tick
        for s in self.subjects:   # the shot's order, whatever order the measurements came in
            p = seen.get(s)
            if p is not None:
                brain.observe_subject(s, p, t - max(0.0, float(ages.get(s, 0.0))))
        ls = self.link.state()
        x_true = self.link.true_state()
        age = ls.age_s
        brain.observe_self(ls.x, t - age, age)
        return Observation(tick, dict(seen), ls, None if x_true is None else np.asarray(x_true, dtype=float))

    def hold(self, t: float) -> None:
        """Before the shot (``t`` < 0 on its clock): the link's state in, the hold that keeps the drone at its start out."""
        ls = self.link.state()
        self.brain.observe_self(ls.x, t - ls.age_s, ls.age_s)
        self.link.send_inputs(self.brain.hold(t))

    def pre_roll(self, seconds: float) -> int:
        """Hover at the start for ``seconds`` before the shot's clock starts (ticks at t < 0), as a drone does on a set
        before action, so that its estimator has found the wind's push when the shot starts; the ticks flown.

        A lockstep link only (the simulator's, ``--pre-roll``): a real-time one is already in the air,
        hovering on its own, when its agent starts."""
        if self.link.realtime:
            return 0
        n = int(round(max(0.0, float(seconds)) / self.dt))
        for k in range(-n, 0):
            self.hold(k * self.dt)
            self.link.wait(self.dt)
        return n

    def prepare(self, t: float) -> Prepared:
        return self.brain.prepare(t)

    def finish(self, prep: Prepared, neighbours: Mapping[str, Neighbour]) -> Plan:
        return self.brain.finish(prep, dict(neighbours))

    def fly(self, plan: Plan) -> None:
        self.link.send_inputs(plan.u0)

    def setpoints(self) -> Setpoints:
        planner = self.planner
        framing = tuple(FramingSetpoint(s, tuple(g.screen), g.distance_m, g.weight) for s, g in planner.framing.items())
        return Setpoints(framing, int(planner.rail_version), self.rail_points, bool(planner.rail.closed),
                         int(planner.failures))

    def cost(self, obs: Observation, plan: Plan) -> float:
        """The stage cost of the true state (the measured one for a real drone) and the input flown: the closed-loop cost."""
        return float(self.planner.stage_cost(obs.x_true if obs.x_true is not None else obs.x, plan.u0))

    def advance(self, tick: int) -> np.ndarray | None:
        """A lockstep link simulated to the end of `tick` (a real-time one flies on by itself); its true state then."""
        link = self.link
        if link.realtime:
            return None
        if self.twin_tick is None:
            self.twin_tick = tick
        steps = tick + 1 - self.twin_tick
        if steps > 0:
            link.wait(steps * self.dt)
            self.twin_tick = tick + 1
        x = link.true_state()
        return None if x is None else np.asarray(x, dtype=float)

    def predict(self, tick: int) -> None:
        """Done with ``tick``: the filters keep their own time (each measurement's), so nothing is predicted here."""
        self.filter_tick = tick + 1

    def record(self, obs: Observation, t: float, plan: Plan, setpoints: Setpoints, *, x_next: Any, plan_ms: float,
               cost: float, turn_ms: float = 0.0, neighbour_ticks: Mapping[str, int] | None = None,
               token_at: float = 0.0, done_at: float = 0.0, incarnation: str = "") -> TraceMsg:
        u = _floats(plan.u0)
        return TraceMsg(
            drone=self.name, tick=int(obs.tick), t=float(t), incarnation=incarnation, x_meas=_floats(obs.x),
            x_true=None if obs.x_true is None else _floats(obs.x_true), x_next=None if x_next is None else _floats(x_next),
            u=u, u_commanded=u if plan.u0_commanded is None else _floats(plan.u0_commanded),
            status=plan.status, slack_max=float(plan.slack_max), solve_ms=float(plan.solve_ms), plan_ms=float(plan_ms),
            cost=float(cost), framing=framing_rows(setpoints.framing), rail_version=int(setpoints.rail_version),
            rail=[(float(p[0]), float(p[1]), float(p[2])) for p in setpoints.rail],
            rail_closed=bool(setpoints.rail_closed), qp_converged=bool(plan.qp_converged),
            turn_ms=float(turn_ms), neighbour_ticks=dict(neighbour_ticks or {}), mocap_seen=sorted(obs.seen),
            token_at=float(token_at), done_at=float(done_at), age_ms=1e3 * float(obs.link_state.age_s),
            margin_m=float(plan.margin_m),
            horizon_margin_m=float(plan.horizon_margin_m), out_of_bounds=bool(plan.out_of_bounds), failed=bool(plan.failed),
            plan_end=_floats(plan.states[-1]) if len(plan.states) else None)

    def plan(self, t: float, neighbours: Mapping[str, Neighbour]) -> tuple[Plan, float]:
        """Prepare and finish in one go, after this tick's :meth:`observe` (no other drone plans in between); the plan
        and the time it took (ms)."""
        t0 = time.perf_counter()
        plan = self.finish(self.prepare(t), neighbours)
        return plan, (time.perf_counter() - t0) * 1e3
