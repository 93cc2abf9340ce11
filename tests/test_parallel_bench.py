"""``skyrail bench --distributed --units``: two film units flown by real processes, in parallel groups and sequentially."""

from __future__ import annotations

import io
import json

import pytest

from benchmarks.parallel import main as units_main
from benchmarks.solve_time import UNITS_APART_M, two_units_shot
from studio.run.launcher import fly_for_bench

pytestmark = pytest.mark.slow   # real processes over Zenoh


def test_the_units_benchmark_prints_both_modes_and_the_parallel_rounds_are_planned_in_two_groups(tmp_path):
    out = io.StringIO()
    path = tmp_path / "units.json"
    assert units_main(fly_for_bench, drones=(2,), ticks=20, json_path=str(path), stream=out) == 0
    text = out.getvalue()
    assert "critical path med" in text and " parallel " in text and " sequential " in text, text
    runs = {r["mode"]: r for r in json.loads(path.read_text())["runs"]}
    par, seq = runs["parallel"], runs["sequential"]
    assert par["parallel_share"] == 1.0 and seq["parallel_share"] == 0.0
    assert par["rounds"] == seq["rounds"] == 20 - 3 and par["missed_deadlines"] == seq["missed_deadlines"] == 0
    for r in (par, seq):
        assert 0 < r["critical_path_ms"]["median"] <= r["round_ms"]["median"] + 1.0


def test_two_units_are_apart_and_an_odd_count_is_refused():
    shot = two_units_shot(3, ticks=10)
    xs = [d.start[0] for d in shot.drones]
    assert len(shot.drones) == 6 and max(xs[3:]) - max(xs[:3]) == pytest.approx(UNITS_APART_M)
    assert {f.subject for d in shot.drones[3:] for f in d.framing} <= {"b-alice", "b-bob"}
    with pytest.raises(ValueError, match="even"):
        units_main(fly_for_bench, drones=(3,), stream=io.StringIO())
