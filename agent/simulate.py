"""The in-process simulator: every drone of a shot flown by its own :class:`~agent.step.DroneLoop`, in one process, in lockstep.

This is ``skyrail sim`` and the reference that the distributed run must reproduce. It is the
agents' own closed-loop step, run one after the other over lockstep ``fake://`` links (the
twins the agents fly in ``skyrail demo``). Each tick: due ``[[events]]`` are applied as the
operator commands the scene service would send; the scripted actors are "measured" by motion
capture; every drone takes its turn in the shot's order against the others' newest plans
(consensus, priority or none); then every link is simulated to the end of the tick.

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
from bebop_bridge.fake import FakeLink
from bebop_bridge.plant import Mismatch
from protocol.messages import event_commands
from vehicle import model

__all__ = ["MotionCapture", "run_shot"]

log = logging.getLogger(__name__)


class MotionCapture:
    """The actors as the agents measure them: each scripted position ``latency_s`` late, with Gaussian noise."""

    def __init__(self, subjects, *, noise_std: float = 0.0, latency_s: float = 0.0, seed: int = 0) -> None:
        self.subjects = list(subjects)
        self.noise_std = float(noise_std)
        self.latency_s = float(latency_s)
        self._rng = np.random.default_rng(seed)

    def ages(self) -> dict:
        """How old each measurement is when it arrives (s): the motion capture's time stamps."""
        return {s.name: self.latency_s for s in self.subjects}

    def __call__(self, t: float) -> dict:
        seen = max(0.0, t - self.latency_s)
        out = {}
        for s in self.subjects:
            p = np.asarray(s.position(seen), dtype=float)
            if self.noise_std > 0:
                p = p + self._rng.normal(0.0, self.noise_std, 3)
            out[s.name] = p
        return out


def run_shot(shot, *, solver_kind: str = "rti", progress: Callable[[int, int], None] | None = None,
             on_compile=None, seed: int = 0, mismatch: Mismatch | None = None) -> ShotLog:
    """Fly a whole shot in one process and return its log, measured on the drones' true states.

    ``seed``: of the measurement noise and the gusts (each drone its own)."""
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
    measure = MotionCapture(shot.subjects, noise_std=noise_std, latency_s=latency_s, seed=seed + 104729)
    for name in order:   # each hovering at its start before action, as on a set (the drones do not meet)
        loops[name].pre_roll(mismatch.pre_roll_s)
    starts = {name: loops[name].link.true_state() for name in order}
    records, plans, rounds, missed = {}, {}, [], 0
    events = sorted(shot.events, key=lambda e: e.at)
    next_event = 0
    newest: dict[str, Plan] = {}
    try:
        for i in range(shot.ticks):
            t = i * dt
            while next_event < len(events) and events[next_event].at <= t + 1e-9:
                ev = events[next_event]
                for verb, cmd in event_commands(ev, f"event-{next_event}"):
                    reason = loops[ev.drone].apply(cmd, verb)
                    if reason is not None:
                        log.warning("event at %.2f s: %s refused the %s command: %s", ev.at, ev.drone, verb, reason)
                next_event += 1
            mocap = measure(t)
            ages = {name: min(age, t) for name, age in measure.ages().items()}
            t_round = time.perf_counter()
            turns = {}
            for name in order:
                lp = loops[name]
                nb = select_neighbours(shot.options.coordination, order, name, newest,
                                       mutual_visibility=shot.options.mutual_visibility)
                obs, plan, plan_ms = lp.step(i, t, mocap, nb, ages)
                lp.fly(plan)
                newest[name] = plan
                turns[name] = (obs, plan, plan_ms, lp.setpoints(), lp.cost(obs, plan))
            round_ms = (time.perf_counter() - t_round) * 1e3
            rounds.append(round_ms)
            missed += round_ms > dt * 1e3
            for name in order:
                lp = loops[name]
                obs, plan, plan_ms, setp, cost = turns[name]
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
