"""``skyrail bench --distributed``: the paper's Fig. 7 shot flown by real processes over Zenoh.

Router, coordinator, scene and one agent per drone.

For each drone count the shipped ``fig7-four-drones`` shot (cut as in :mod:`benchmarks.solve_time`)
runs through :func:`studio.run.launcher.run_distributed` (lockstep unless ``realtime``), and from the
coordinator's round records and the agents' traces it prints, in ms, with the first tick left out:

- ``round``: per-round time, the coordinator's first token hand-out to the tick's end (median, p99);
- ``solve``: the solver alone, per drone and tick (median, p99);
- ``hand-over``: the token's trip per hop, measured: from one party handing it on to the next
  one holding it (the coordinator's hand-out to the first holder's receipt, each holder's
  hand-back to the next holder's receipt, the last hand-back to the coordinator's receipt), from
  the ``time.monotonic()`` stamps in the round records and traces (all processes run on this
  machine, so they share that clock);
- ``turn overhead``: per turn, what an agent spends holding the token besides solving (its
  turn, from the token's receipt to the hand-back, minus the solve: the other drones' plans into
  the parameters, the solver's own Python, the plan's message);
- ``non-solve/holder``: ``(round - sum of the round's solve times) / holders``: everything a
  round spends besides solving, hand-overs and turn overheads together;
- the baseline, measured in the same run: the same shot planned in one process
  (:func:`benchmarks.solve_time.run_one`, no Zenoh, no processes): its round and solve medians,
  and the distributed round's median as a multiple of it. These shared machines vary by 20-40 %
  from one run to the next; the ratio is what compares across runs.

``--json FILE`` writes ``{"horizon": N, "runs": [...]}`` with runs of ``"solver":
"skyrail-distributed"`` carrying ``solve_ms``, ``round_ms``, ``handover_ms`` (the hand-over per
hop above), ``turn_overhead_ms``, ``nonsolve_per_holder_ms``, ``closed_loop_cost``,
``solver_failures`` and ``missed_deadlines``.
"""

from __future__ import annotations

import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec

from benchmarks.solve_time import _stats, bench_shot
from benchmarks.solve_time import run_one as run_in_process

__all__ = ["main", "round_figures"]


def round_figures(collector, ticks: int) -> dict:
    """Round, solve, hand-over and overhead times (ms) of a distributed run, first tick excluded."""
    rounds, solves, handover, overhead, nonsolve = [], [], [], [], []
    cost = 0.0
    failures = 0
    for i in range(1, ticks):
        r = collector.rounds.get(i)
        if r is None:
            continue
        names = [*r.planned, *r.failed]
        traces = [collector.traces.get((n, i)) for n in names]
        if not names or any(t is None for t in traces):
            continue
        rounds.append(r.round_ms)
        solves += [t.solve_ms for t in traces]
        overhead += [t.turn_ms - t.solve_ms for t in traces]
        nonsolve.append((r.round_ms - sum(t.solve_ms for t in traces)) / len(names))
        if not (r.missed or r.left) and r.started_at > 0 and all(t.token_at > 0 for t in traces):
            marks = [r.started_at, *(m for t in sorted(traces, key=lambda t: t.token_at)
                                    for m in (t.token_at, t.done_at)), r.ended_at]
            handover += [(b - a) * 1e3 for a, b in zip(marks[::2], marks[1::2])]
    for tr in collector.traces.values():
        cost += tr.cost
        failures += tr.status.startswith("fallback")
    missed = collector.missed_deadlines
    return {"solve_ms": _stats(solves), "round_ms": _stats(rounds), "handover_ms": _stats(handover),
            "turn_overhead_ms": _stats(overhead), "nonsolve_per_holder_ms": _stats(nonsolve),
            "closed_loop_cost": round(cost, 4), "solver_failures": int(failures),
            "missed_deadlines": int(missed), "rounds": len(rounds)}


Fly = Callable[[Any, bool, Path], Any]
"""``fly(shot, realtime, workdir)``: the shot flown by real processes, returning what collected their traffic
(``studio.run.launcher.fly_for_bench``, handed in by the CLI: the benchmark does not depend on the operator's side)."""


def run_one(fly: Fly, shot, realtime: bool, workdir: Path) -> dict:
    return round_figures(fly(shot, realtime, workdir), shot.ticks)


def main(fly: Fly, drones=(1, 2, 3, 4), horizon: int = 20, json_path: str | None = None, ticks: int = 200,
         realtime: bool = False, stream=None, compiled: bool | None = None) -> int:
    """Run the distributed benchmark with `fly` and print its table; `compiled` overrides the shot's solver setting (tests)."""
    stream = stream or sys.stdout
    clock = "real time (a tick every dt)" if realtime else "lockstep (rounds back to back)"
    print(f"skyrail bench --distributed: Fig. 7 shot, horizon N={horizon}, {ticks} ticks per run, {clock}; "
          "router, coordinator, scene and one agent process per drone over Zenoh; ms, first tick excluded", file=stream)
    print(f"{'drones':>6}  {'round med':>9} {'p99':>7}  {'solve med':>9} {'p99':>6}  {'hand-over/hop med':>17} {'p99':>6}  "
          f"{'turn overhead med':>17} {'p99':>6}  {'non-solve/holder med':>20}  {'missed':>6} {'fails':>5}  "
          f"{'1-process round med':>19} {'solve med':>9}  {'ratio':>5}", file=stream, flush=True)
    runs = []
    for m in drones:
        shot = bench_shot(m, horizon, ticks)
        if compiled is not None:
            shot = msgspec.structs.replace(shot, solver=msgspec.structs.replace(shot.solver, compiled=compiled))
        with tempfile.TemporaryDirectory(prefix="skyrail-bench-") as tmp:
            fig = run_one(fly, shot, realtime, Path(tmp))
        base = run_in_process(shot, "rti")
        fig["inprocess_round_ms"], fig["inprocess_solve_ms"] = base["round_ms"], base["solve_ms"]
        run = {"drones": m, "solver": "skyrail-distributed", "mode": "realtime" if realtime else "lockstep", **fig}
        runs.append(run)
        rd, s, h, o, n = (fig[k] for k in ("round_ms", "solve_ms", "handover_ms", "turn_overhead_ms",
                                           "nonsolve_per_holder_ms"))
        print(f"{m:>6}  {rd['median']:>9.2f} {rd['p99']:>7.2f}  {s['median']:>9.2f} {s['p99']:>6.2f}  "
              f"{h['median']:>17.2f} {h['p99']:>6.2f}  {o['median']:>17.2f} {o['p99']:>6.2f}  {n['median']:>20.2f}  "
              f"{fig['missed_deadlines']:>6} {fig['solver_failures']:>5}  {base['round_ms']['median']:>19.2f} "
              f"{base['solve_ms']['median']:>9.2f}  {rd['median'] / max(base['round_ms']['median'], 1e-9):>5.2f}",
              file=stream, flush=True)
    if json_path:
        with open(json_path, "w") as fh:
            json.dump({"horizon": horizon, "runs": runs}, fh, indent=2)
        print(f"results: {json_path}", file=stream)
    return 0
