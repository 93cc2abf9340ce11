"""``skyrail bench --distributed`` runs real processes and prints its fields (a tiny case: not a timed test)."""

from __future__ import annotations

import io
import json

import pytest

from benchmarks.distributed import main
from studio.run.launcher import fly_for_bench

pytestmark = pytest.mark.slow   # real processes over Zenoh


def test_distributed_bench_prints_round_handover_and_solve_times(tmp_path):
    out = io.StringIO()
    path = tmp_path / "bench.json"
    assert main(fly_for_bench, drones=[1, 2], horizon=20, ticks=12, json_path=str(path), stream=out, compiled=False) == 0
    text = out.getvalue()
    for field in ("round med", "solve med", "hand-over/hop med", "turn overhead med", "non-solve/holder med",
                  "1-process round med", "ratio"):
        assert field in text
    rows = [ln.split() for ln in text.splitlines() if ln.strip()[:1].isdigit()]
    assert [r[0] for r in rows] == ["1", "2"]
    data = json.loads(path.read_text())
    assert data["horizon"] == 20 and [r["drones"] for r in data["runs"]] == [1, 2]
    for run in data["runs"]:
        assert run["solver"] == "skyrail-distributed"
        for key in ("solve_ms", "round_ms", "handover_ms", "turn_overhead_ms", "nonsolve_per_holder_ms",
                    "inprocess_round_ms", "inprocess_solve_ms"):
            assert set(run[key]) == {"median", "p90", "p99", "max"} and run[key]["median"] > 0
        # the parts add up: a round is its solves, its turns' overheads and its hand-overs (the
        # stamps are taken on the Zenoh threads, so allow for the wake-ups between them)
        m = run["drones"]
        parts = m * (run["solve_ms"]["median"] + run["turn_overhead_ms"]["median"]) + (m + 1) * run["handover_ms"]["median"]
        assert 0.5 * run["round_ms"]["median"] < parts < 1.5 * run["round_ms"]["median"]
        assert run["rounds"] == 11 and run["solver_failures"] == 0
