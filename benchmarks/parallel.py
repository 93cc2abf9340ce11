"""``skyrail bench --distributed --units``: parallel turns measured, two film units flown by real processes.

For each drone count n (even) the shot of :func:`benchmarks.solve_time.two_units_shot` (Fig. 7's
scene cut to n/2 drones, twice, 60 m apart: within a unit the drones meet and see each other,
across units they cannot within a horizon) is flown twice through the distributed runtime in the
same run: once as it flies by default (every tick the coordinator plans the two units as two groups,
at the same time) and once with ``--sequential`` (the paper's one order over every drone, the
baseline). From the coordinator's round records and the agents' traces it prints, in ms, the first
ticks left out:

- ``round``: the coordinator's first hand-out to the tick's end (median, p99);
- ``critical path``: per round the longest group's chain, from its first holder's receipt of the
  token to its last holder's hand-back (with one group: the whole chain);
- ``solve``: the solver alone, per drone and tick;
- ``missed``: deadlines the coordinator saw missed; ``parallel``: the share of rounds planned in
  more than one group;
- ``ratio``: the sequential round's median over the parallel one's (measured in the same run: what
  parallel turns buy on this machine).

``--json FILE`` writes ``{"horizon": N, "runs": [...]}``, a run per count and mode.
"""

from __future__ import annotations

import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks.solve_time import _stats, two_units_shot

__all__ = ["main", "parallel_figures"]

WARM_TICKS = 3
"""Rounds left out at the start (the cold start: first solves, Zenoh's first routes)."""


def parallel_figures(collector, ticks: int) -> dict:
    """Round, critical path and solve times (ms) of a run, the first ticks excluded."""
    rounds, critical, solves = [], [], []
    parallel = 0
    for i in range(WARM_TICKS, ticks):
        r = collector.rounds.get(i)
        if r is None:
            continue
        names = [*r.planned, *r.failed]
        traces = {n: collector.traces.get((n, i)) for n in names}
        if not names or any(t is None for t in traces.values()):
            continue
        rounds.append(r.round_ms)
        solves += [t.solve_ms for t in traces.values()]
        groups = [list(g) for g in r.groups] or [list(names)]
        parallel += len(groups) > 1
        paths = []
        for g in groups:
            got = [traces[n] for n in g if n in traces and traces[n].token_at > 0]
            if got:
                paths.append((max(t.done_at for t in got) - min(t.token_at for t in got)) * 1e3)
        if paths:
            critical.append(max(paths))
    missed = collector.missed_deadlines
    return {"round_ms": _stats(rounds), "critical_path_ms": _stats(critical), "solve_ms": _stats(solves),
            "missed_deadlines": int(missed), "parallel_share": parallel / len(rounds) if rounds else 0.0,
            "rounds": len(rounds)}


Fly = Callable[..., Any]
"""``fly(shot, realtime, workdir, sequential=...)``: the shot flown by real processes, returning what collected
their traffic (``studio.run.launcher.fly_for_bench``, handed in by the CLI)."""


def main(fly: Fly, drones=(2, 4, 8), horizon: int = 20, json_path: str | None = None, ticks: int = 200,
         realtime: bool = False, stream=None) -> int:
    stream = stream or sys.stdout
    bad = [n for n in drones if n < 2 or n % 2]
    if bad:
        raise ValueError(f"--drones: two units need an even count of 2 or more, got {bad}")
    clock = "real time (a tick every dt)" if realtime else "lockstep (rounds back to back)"
    print(f"skyrail bench --distributed --units: two units 60 m apart (Fig. 7's scene, twice), horizon N={horizon}, "
          f"{ticks} ticks per run, {clock}; every count flown in parallel groups and --sequential; ms, the first "
          f"{WARM_TICKS} ticks excluded", file=stream)
    print(f"{'drones':>6} {'mode':<10}  {'round med':>9} {'p99':>7}  {'critical path med':>17} {'p99':>7}  "
          f"{'solve med':>9} {'p99':>6}  {'missed':>6} {'parallel':>8}  {'ratio':>5}", file=stream, flush=True)
    runs = []
    for n in drones:
        shot = two_units_shot(n // 2, horizon=horizon, ticks=ticks)
        pair = {}
        for mode, sequential in (("parallel", False), ("sequential", True)):
            with tempfile.TemporaryDirectory(prefix="skyrail-bench-") as tmp:
                fig = parallel_figures(fly(shot, realtime, Path(tmp), sequential=sequential), shot.ticks)
            pair[mode] = fig
            runs.append({"drones": n, "mode": mode, "clock": "realtime" if realtime else "lockstep", **fig})
            rd, cp, s = fig["round_ms"], fig["critical_path_ms"], fig["solve_ms"]
            ratio = ""
            if mode == "sequential":
                ratio = f"{rd['median'] / max(pair['parallel']['round_ms']['median'], 1e-9):>5.2f}"
            print(f"{n:>6} {mode:<10}  {rd['median']:>9.2f} {rd['p99']:>7.2f}  {cp['median']:>17.2f} {cp['p99']:>7.2f}  "
                  f"{s['median']:>9.2f} {s['p99']:>6.2f}  {fig['missed_deadlines']:>6} "
                  f"{100 * fig['parallel_share']:>7.0f}%  {ratio:>5}", file=stream, flush=True)
    if json_path:
        with open(json_path, "w") as fh:
            json.dump({"horizon": horizon, "runs": runs}, fh, indent=2)
        print(f"results: {json_path}", file=stream)
    return 0
