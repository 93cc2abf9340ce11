"""The in-process simulator: every drone of a shot flown by its own :class:`~agent.step.DroneLoop`, in one process, in lockstep.

This is ``skyrail sim`` and the reference that the distributed run must reproduce. It is the
agents' own closed-loop step, run one after the other over lockstep ``fake://`` links (the
twins the agents fly in ``skyrail demo``). Each tick: due ``[[events]]`` are applied as the
operator commands the scene service would send; the scripted actors are "measured" by motion
capture (both by :class:`agent.world.World`, which the scene service runs too) and every drone's
filters take in what it measured (before the round: an agent does it while the others plan); every drone
takes its turn in the shot's order against the newest plans of the others in its group
(consensus, priority or none); then every link is simulated to the end of the tick. The groups
are the coordinator's (:func:`vehicle.reach.groups`, from where each drone measured itself in its
last turn): drones that cannot meet or see each other within the horizon do not plan against
each other, so the distributed run can plan them at the same time (``sequential``: one group).

``mismatch`` (:class:`bebop_bridge.plant.Mismatch`) flies the drones on another physics than the
planner's, and its noise and latency spoil what the agents measure, their own state (through
the link) and the actors' positions (through motion capture) alike. Metrics stay on the true states.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np

from agent.core import select_neighbours
from agent.mpcc.planner import Plan
from agent.records import ShotLog, shot_log
from agent.step import DroneLoop
from agent.world import World
from bebop_bridge.fake import FakeLink
from bebop_bridge.plant import Mismatch
from protocol.messages import PLAN_MARGIN_MAX_M, event_commands
from vehicle import model
from vehicle.reach import Grouper

__all__ = ["run_shot"]

log = logging.getLogger(__name__)


def run_shot(shot, *, solver_kind: str = "rti", progress: Callable[[int, int], None] | None = None,
             on_compile=None, seed: int = 0, mismatch: Mismatch | None = None, sequential: bool = False) -> ShotLog:
    """Fly a whole shot in one process and return its log, measured on the drones' true states.

    ``seed``: of the measurement noise and the gusts (each drone its own); ``sequential``: every drone plans
    against every other (one group, as ``skyrail coordinator --sequential``)."""
    dt = shot.dt
    mismatch = mismatch if mismatch is not None else Mismatch()
    plant, noise_std, latency_s = mismatch.plant, mismatch.noise, mismatch.latency_ms / 1e3
    order = [d.name for d in shot.drones]
    loops: dict[str, DroneLoop] = {}
    for i, d in enumerate(shot.drones):
        link = FakeLink(shot.vehicle, dt_s=dt, x0=model.hover_state(d.start, d.yaw, d.gimbal_tilt),
                        noise_std=noise_std, latency_s=latency_s, seed=seed + i, plant=plant)
        link.connect()
        loops[d.name] = DroneLoop(shot, d.name, link, solver_kind=solver_kind, on_compile=on_compile,
                                  assume_latency_s=mismatch.assume_latency_s)
    world = World(shot, noise_std=noise_std, latency_s=latency_s, seed=seed)   # what the scene service runs
    for name in order:   # each hovering at its start before action, as on a set (the drones do not meet)
        loops[name].pre_roll(mismatch.pre_roll_s)
    starts = {name: loops[name].link.true_state() for name in order}
    records, plans, rounds, missed = {}, {}, [], 0
    newest: dict[str, Plan] = {}
    grouper = Grouper(shot, margin_m=PLAN_MARGIN_MAX_M)   # the coordinator's groups, from the same positions
    grouper.at_start()
    try:
        for i in range(shot.ticks):
            t = i * dt
            for index, ev in world.due(t):
                for verb, cmd in event_commands(ev, f"event-{index}"):
                    reason = loops[ev.drone].apply(cmd, verb)
                    if reason is not None:
                        log.warning("event at %.2f s: %s refused the %s command: %s", ev.at, ev.drone, verb, reason)
            seen = world.measure(t)
            mocap = {m.name: np.asarray(m.position) for m in seen}
            ages = {m.name: m.age(t) for m in seen}
            # each drone's observations into its filters before the round, as an agent takes them in while the
            # drones before it plan (no turn changes what another drone measures: the links fly after the round)
            observed = {name: loops[name].observe(i, mocap, ages) for name in order}
            t_round = time.perf_counter()
            turns = {}
            group_of = {n: set(g) for g in ((order,) if sequential else grouper.groups()) for n in g}
            for name in order:
                lp = loops[name]
                nb = select_neighbours(shot.options.coordination, order, name, newest,
                                       mutual_visibility=shot.options.mutual_visibility, group=group_of[name])
                plan, plan_ms = lp.plan(t, nb)
                grouper.measured(name, observed[name].x[model.PX:model.PZ + 1])   # what its hand-back says
                lp.fly(plan)
                newest[name] = plan
                turns[name] = (plan, plan_ms)
            round_ms = (time.perf_counter() - t_round) * 1e3
            rounds.append(round_ms)
            missed += round_ms > dt * 1e3
            for name in order:   # after the round, as an agent does it once the token is handed on
                lp = loops[name]
                obs, (plan, plan_ms) = observed[name], turns[name]
                setp, cost = lp.setpoints(), lp.cost(obs, plan)
                x_next = lp.advance(i)
                lp.predict(i)
                records[(name, i)] = lp.record(obs, t, plan, setp, x_next=x_next, plan_ms=plan_ms, cost=cost)
                plans[(name, i)] = plan.positions.copy()
            if progress is not None:
                progress(i + 1, shot.ticks)
    finally:
        for lp in loops.values():
            lp.link.close()
    log_ = shot_log(shot, len(rounds), records, plans=plans, round_ms=rounds, missed_deadlines=missed,
                    starts=starts, plant=mismatch.metrics())
    return log_
