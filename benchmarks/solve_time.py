"""``skyrail bench``: the paper's Fig. 7 (N=20, two subjects, 1-4 drones) against IPOPT measured in the same run.

For each drone count the shipped ``fig7-four-drones`` shot is flown closed loop, once with
skyrail's solver (real-time iteration, HPIPM, Gauss-Newton, compiled) and once with the
baseline (CasADi + IPOPT, default options, nothing compiled, solved to convergence). It prints
per-drone solve time (median, p90, p99, max), per-round time (all drones planning in turn),
and the closed-loop cost (stage cost of the true states and applied inputs, summed over ticks
and drones) of each, so speed and quality are compared on the same shot. The first tick (the
cold start) is left out of the timing.
"""

from __future__ import annotations

import json
import sys

import msgspec
import numpy as np

from agent.simulate import run_shot
from protocol.progress import compile_notice
from protocol.shot import builtin_shot, load_shot

SOLVERS = (("skyrail", "rti"), ("baseline-ipopt", "ipopt"))


def _stats(values) -> dict:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"median": 0.0, "p90": 0.0, "p99": 0.0, "max": 0.0}
    return {"median": round(float(np.median(a)), 3), "p90": round(float(np.percentile(a, 90)), 3),
            "p99": round(float(np.percentile(a, 99)), 3), "max": round(float(a.max()), 3)}


def bench_shot(drones: int, horizon: int, ticks: int):
    """The Fig. 7 shot cut to ``drones`` drones, ``horizon`` stages and ``ticks`` ticks."""
    shot = load_shot(builtin_shot("fig7-four-drones"))
    if drones > len(shot.drones):
        raise ValueError(f"the Fig. 7 shot has {len(shot.drones)} drones; asked for {drones}")
    return msgspec.structs.replace(shot, drones=shot.drones[:drones], horizon=horizon,
                                   duration=ticks * shot.dt, events=[])


UNITS_APART_M = 60.0
"""How far apart the two units of :func:`two_units_shot` film (twice the picture's reach of vehicle.reach)."""


def two_units_shot(per_unit: int, horizon: int = 20, ticks: int = 240, apart_m: float = UNITS_APART_M):
    """Two film units on one set: the Fig. 7 scene cut to `per_unit` drones, twice, the second `apart_m` along +x
    (its drones and actors renamed ``b-...``). Within a unit the drones meet and see each other; across units they
    cannot within a horizon, so each tick plans the two units as two groups, at the same time."""
    shot = load_shot(builtin_shot("fig7-four-drones"))
    if not 1 <= per_unit <= len(shot.drones):
        raise ValueError(f"a unit has 1 to {len(shot.drones)} drones; asked for {per_unit}")
    dx = float(apart_m)

    def moved(p):
        return (p[0] + dx, *p[1:])

    subjects = list(shot.subjects) + [
        msgspec.structs.replace(s, name=f"b-{s.name}", path=[(w[0], w[1] + dx, *w[2:]) for w in s.path])
        for s in shot.subjects]
    drones = list(shot.drones[:per_unit]) + [
        msgspec.structs.replace(d, name=f"b-{d.name}", start=moved(d.start), rail=[moved(p) for p in d.rail],
                                framing=[msgspec.structs.replace(f, subject=f"b-{f.subject}") for f in d.framing])
        for d in shot.drones[:per_unit]]
    return msgspec.structs.replace(shot, name=f"two units of {per_unit}", subjects=subjects, drones=drones,
                                   horizon=horizon, duration=ticks * shot.dt, events=[], obstacles=[], bounds=None)


def run_one(shot, kind: str) -> dict:
    log = run_shot(shot, solver_kind=kind, on_compile=compile_notice())
    solve = [ms for d in log.drones for ms in d.solve_ms[1:]]
    cost = float(sum(sum(d.cost) for d in log.drones))
    return {"solve_ms": _stats(solve), "round_ms": _stats(log.round_ms[1:]), "closed_loop_cost": round(cost, 4),
            "solver_failures": log.solver_failures}


def main(drones=(1, 2, 3, 4), horizon: int = 20, json_path: str | None = None, ticks: int = 200, stream=None) -> int:
    stream = stream or sys.stdout
    runs = []
    print(f"skyrail bench: Fig. 7 shot, horizon N={horizon}, {ticks} closed-loop ticks per run, "
          "per-drone solve and per-round times in ms (first tick excluded)", file=stream)
    header = (f"{'drones':>6} {'solver':<15} {'solve med':>9} {'p90':>6} {'p99':>6} {'max':>6}  "
              f"{'round med':>9} {'p99':>6}  {'cl cost':>9} {'fails':>5}")
    print(header, file=stream)
    for m in drones:
        shot = bench_shot(m, horizon, ticks)
        pair = {}
        for label, kind in SOLVERS:
            r = run_one(shot, kind)
            r = {"drones": m, "solver": label, **r}
            runs.append(r)
            pair[label] = r
            s, rd = r["solve_ms"], r["round_ms"]
            print(f"{m:>6} {label:<15} {s['median']:>9.2f} {s['p90']:>6.2f} {s['p99']:>6.2f} {s['max']:>6.2f}  "
                  f"{rd['median']:>9.2f} {rd['p99']:>6.2f}  {r['closed_loop_cost']:>9.3f} {r['solver_failures']:>5}",
                  file=stream, flush=True)
        ours, base = pair["skyrail"], pair["baseline-ipopt"]
        speedup = base["solve_ms"]["median"] / max(ours["solve_ms"]["median"], 1e-9)
        cost_ratio = ours["closed_loop_cost"] / base["closed_loop_cost"] if base["closed_loop_cost"] else float("nan")
        print(f"{'':>6} -> skyrail is {speedup:.1f}x faster than the baseline (median solve); "
              f"closed-loop cost {100 * (cost_ratio - 1):+.1f} % against the converged baseline", file=stream)
    if json_path:
        with open(json_path, "w") as fh:
            json.dump({"horizon": horizon, "runs": runs}, fh, indent=2)
        print(f"results: {json_path}", file=stream)
    return 0
