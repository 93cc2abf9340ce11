"""``skyrail bench --profile``: where a turn's time goes, in one process.

The Fig. 7 shot is flown closed loop with skyrail's solver (as ``skyrail bench`` flies it) while a
few methods of the turn are timed: the planner's preparation and, inside its finish, the other
drones' plans into the parameters (``_with_neighbours``) and the solver calls (``solve``: the
model's evaluation, the QP and the conversions). Each part is a wall-clock sum per turn (a
drone's plan in one tick), its median and p99 over the turns, and its share of the round; "rest
of the round" is what the round took besides the drones' turns (choosing the neighbours, the
inputs to the links). The filters (``observe``) take each drone's observations before the round,
as an agent takes them in while the drones before it plan: they are timed per call, with their
sum as a fraction of the rounds' (what they would add to a round taken in line). The timers wrap
whole calls (a few per turn), so they add microseconds, not the per-line overhead of a profiler.
The first tick (the cold start) is left out.
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from agent.mpcc.planner import Planner
from agent.mpcc.solver import RtiSolver
from agent.simulate import run_shot
from agent.step import DroneLoop
from benchmarks.solve_time import bench_shot
from protocol.progress import compile_notice

# (label, class, method): nested parts are listed after the part that holds them; the first is the turn
PARTS = (
    ("turn", DroneLoop, "plan"),
    ("  prepare", Planner, "prepare"),
    ("  finish", Planner, "finish"),
    ("    other drones' plans into the parameters", Planner, "_with_neighbours"),
    ("    solver calls", RtiSolver, "solve"),
)
BESIDES = (("observe (filters), before the round", DroneLoop, "observe"),)
"""Parts timed per call outside the turns: each drone's observations into its filters, taken before the round."""


class TurnTimer:
    """Per-turn sums of the time spent in each part, a turn being one call of :meth:`DroneLoop.plan`; the parts
    besides the turns, per call."""

    def __init__(self) -> None:
        self.turns: list[dict[str, float]] = []
        self.besides: dict[str, list[float]] = defaultdict(list)
        self._open: dict[str, float] | None = None

    def timed(self, label: str, fn: Callable) -> Callable:
        def wrapper(*args, **kwargs):
            if label == PARTS[0][0]:
                self._open = defaultdict(float)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                if self._open is not None:
                    self._open[label] += time.perf_counter() - t0
                else:
                    self.besides[label].append(time.perf_counter() - t0)
                if label == PARTS[0][0] and self._open is not None:
                    self.turns.append(dict(self._open))
                    self._open = None
        return wrapper

    @contextmanager
    def installed(self) -> Iterator[TurnTimer]:
        saved = [(cls, name, getattr(cls, name)) for _, cls, name in PARTS + BESIDES]
        try:
            for label, cls, name in PARTS + BESIDES:
                setattr(cls, name, self.timed(label, getattr(cls, name)))
            yield self
        finally:
            for cls, name, fn in saved:
                setattr(cls, name, fn)


def _ms(values) -> tuple[float, float]:
    a = np.asarray(values, dtype=float) * 1e3
    return (float(np.median(a)), float(np.percentile(a, 99))) if a.size else (0.0, 0.0)


def profile(drones: int, horizon: int, ticks: int) -> dict:
    """Fly the bench shot once under the timers; per part its median and p99 per turn and its share of the rounds."""
    shot = bench_shot(drones, horizon, ticks)
    run_shot(bench_shot(drones, horizon, 2), solver_kind="rti", on_compile=compile_notice())   # build or load first
    timer = TurnTimer()
    with timer.installed():
        log = run_shot(shot, solver_kind="rti")
    turns = timer.turns[drones:]   # the first tick's turns (the cold start) left out
    rounds_s = float(np.nansum(log.round_ms[1:])) / 1e3
    parts = {}
    for label, _, _ in PARTS:
        per_turn = [t.get(label, 0.0) for t in turns]
        med, p99 = _ms(per_turn)
        parts[label.strip()] = {"median_ms": round(med, 3), "p99_ms": round(p99, 3),
                                "share": round(sum(per_turn) / rounds_s, 3) if rounds_s else None}
    besides = {}
    for label, _, _ in BESIDES:
        per_call = timer.besides[label][drones:]
        med, p99 = _ms(per_call)
        besides[label] = {"median_ms": round(med, 3), "p99_ms": round(p99, 3),
                          "of_round": round(sum(per_call) / rounds_s, 3) if rounds_s else None}
    solve_med = float(np.median([ms for d in log.drones for ms in d.solve_ms[1:]]))
    round_med = float(np.median(log.round_ms[1:]))
    return {"drones": drones, "ticks": ticks, "round_ms_median": round(round_med, 3),
            "solve_ms_median": round(solve_med, 3), "round_over_solves": round(round_med / (drones * solve_med), 3),
            "parts": parts, "besides": besides}


def main(drones=(4,), horizon: int = 20, ticks: int = 200, stream=None) -> int:
    stream = stream or sys.stdout
    print(f"skyrail bench --profile: Fig. 7 shot, horizon N={horizon}, {ticks} ticks, one process; "
          "per turn (one drone's plan in one tick) in ms, first tick excluded", file=stream)
    for m in drones:
        r = profile(m, horizon, ticks)
        print(f"\n{m} drone(s): round {r['round_ms_median']:.2f} ms median = {r['round_over_solves']:.2f}x "
              f"{m} times the median solve ({r['solve_ms_median']:.2f} ms)", file=stream)
        print(f"  {'part':<46} {'median':>7} {'p99':>7} {'of the round':>13}", file=stream)
        for label, _, _ in PARTS:
            p = r["parts"][label.strip()]
            share = "-" if p["share"] is None else f"{100 * p['share']:.0f} %"
            print(f"  {label:<46} {p['median_ms']:>7.3f} {p['p99_ms']:>7.3f} {share:>13}", file=stream, flush=True)
        turn_share = r["parts"]["turn"]["share"]
        if turn_share is not None:
            print(f"  {'rest of the round (neighbours, inputs sent)':<46} {'':>7} {'':>7} {100 * (1 - turn_share):>11.0f} %",
                  file=stream)
        for label, _, _ in BESIDES:
            p = r["besides"][label]
            size = "-" if p["of_round"] is None else f"{100 * p['of_round']:.0f} % more"
            print(f"  {label:<46} {p['median_ms']:>7.3f} {p['p99_ms']:>7.3f} {size:>13}", file=stream, flush=True)
    return 0
