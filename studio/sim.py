"""The in-process simulator: every drone of a shot planned in one process, in lockstep, on simulated twins.

This is ``skyrail sim`` and the reference that the distributed run must reproduce. Each tick:
the scripted actors move and are "measured" by motion capture, due ``[[events]]`` are applied
like operator commands, every drone plans in the shot's order against the others' newest plans
(consensus, priority or none), and then every drone's first input is flown by its twin.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from agent.core import DroneBrain, select_neighbours
from agent.mpcc import model
from agent.mpcc.planner import Plan
from bebop_bridge.twin import SimulatedDrone
from studio.shotlog import DroneTrace, FramingSetpoint, ShotLog


def apply_event(brain: DroneBrain, event) -> None:
    """An ``[[events]]`` entry (or an operator command of the same shape) applied to a drone's planner."""
    if event.rail is not None:
        brain.planner.set_rail(event.rail, closed=event.closed)
    if event.framing is not None:
        for f in event.framing:
            brain.planner.set_framing(f.subject, f.screen, f.distance, f.weight)
    if event.land:
        brain.planner.land()


def _setpoints(brain: DroneBrain) -> list[FramingSetpoint]:
    return [FramingSetpoint(s, tuple(g.screen), g.distance_m, g.weight) for s, g in brain.planner.framing.items()]


def run_shot(shot, *, solver_kind: str = "rti", progress: Callable[[int, int], None] | None = None,
             on_compile=None, noise_std: float = 0.0, seed: int = 0) -> ShotLog:
    """Fly a whole shot in one process and return its log, measured on the twins' true states."""
    dt = shot.dt
    order = [d.name for d in shot.drones]
    brains = {d.name: DroneBrain(shot, d.name, solver_kind=solver_kind, on_compile=on_compile) for d in shot.drones}
    twins = {d.name: SimulatedDrone(model.hover_state(d.start, d.yaw, d.gimbal_tilt), shot.vehicle,
                                    noise_std=noise_std, seed=seed + i) for i, d in enumerate(shot.drones)}
    log = ShotLog(shot.name, dt)
    traces = {}
    for d in shot.drones:
        tr = DroneTrace(d.name, d.radius)
        tr.rails.append([tuple(p) for p in d.rail])
        tr.rails_closed.append(bool(d.closed))
        tr.states.append(twins[d.name].state)
        traces[d.name] = tr
        log.drones.append(tr)
    for s in shot.subjects:
        log.subjects[s.name] = [np.array(s.position(0.0))]
    log.times.append(0.0)
    events = sorted(shot.events, key=lambda e: e.at)
    next_event = 0
    newest: dict[str, Plan] = {}
    ticks = shot.ticks
    for i in range(ticks):
        t = i * dt
        while next_event < len(events) and events[next_event].at <= t + 1e-9:
            ev = events[next_event]
            apply_event(brains[ev.drone], ev)
            if ev.rail is not None:
                traces[ev.drone].rails.append([tuple(p) for p in ev.rail])
                traces[ev.drone].rails_closed.append(bool(ev.closed))
            next_event += 1
        for s in shot.subjects:
            p = s.position(t)
            for b in brains.values():
                b.observe_subject(s.name, p)
        t_round = time.perf_counter()
        for name in order:
            brain = brains[name]
            brain.observe_self(twins[name].measure())
            nb = select_neighbours(shot.options.coordination, order, name, newest,
                                   mutual_visibility=shot.options.mutual_visibility)
            plan = brain.plan(t, nb)
            newest[name] = plan
            tr = traces[name]
            tr.inputs.append(plan.u0.copy())
            tr.commanded.append(np.array(plan.u0 if plan.u0_commanded is None else plan.u0_commanded, dtype=float))
            tr.qp_converged.append(bool(plan.qp_converged))
            tr.slack_max.append(plan.slack_max)
            tr.solve_ms.append(plan.solve_ms)
            tr.status.append(plan.status)
            tr.framing.append(_setpoints(brain))
            tr.rail_index.append(len(tr.rails) - 1)
            tr.plans.append(plan.positions.copy())
            tr.cost.append(brain.planner.stage_cost(twins[name].state, plan.u0))
        round_ms = (time.perf_counter() - t_round) * 1e3
        log.round_ms.append(round_ms)
        if round_ms > dt * 1e3:
            log.missed_deadlines += 1
        for name in order:
            traces[name].states.append(twins[name].apply(newest[name].u0, dt))
            brains[name].predict()
        log.times.append((i + 1) * dt)
        for s in shot.subjects:
            log.subjects[s.name].append(np.array(s.position((i + 1) * dt)))
        if progress is not None:
            progress(i + 1, ticks)
    log.solver_failures = sum(b.planner.failures for b in brains.values())
    return log
