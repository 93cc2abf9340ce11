"""studio.evaluation.sweep: the grid of conditions, its checks, and what it counts per condition."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bebop_bridge.plant import Mismatch, PlantSpec
from studio.evaluation.sweep import CONTOUR_SLACK_M, conditions, format_sweep, parse_sweep, summarise_condition


def test_parse_and_expand_the_grid_first_key_slowest():
    axes = parse_sweep(["latency=0,100", "wind=0,3", "assume=none,50"])
    assert axes == [("latency", [0.0, 100.0]), ("wind", [0.0, 3.0]), ("assume", [None, 50.0])]
    conds = conditions(Mismatch(PlantSpec("rotorpy"), noise=0.02), axes)
    assert len(conds) == 8
    label, m = conds[3]
    assert label == {"latency": 0.0, "wind": 3.0, "assume": 50.0}
    assert (m.latency_ms, m.plant.wind_mps, m.assume_latency_ms, m.noise, m.plant.name) == (0.0, 3.0, 50.0, 0.02, "rotorpy")


@pytest.mark.parametrize("items, why", [
    (["speed=1,2"], "KEY=V1,V2"),
    (["latency"], "KEY=V1,V2"),
    (["latency=0,x"], "not a number"),
    (["latency=-5"], ">= 0"),
    (["latency=0", "latency=5"], "twice"),
    ([], "at least one"),
    (["latency=" + ",".join(map(str, range(9))), "noise=" + ",".join(map(str, range(9)))], "at most"),
])
def test_bad_sweeps_are_refused_saying_why(items, why):
    with pytest.raises(ValueError, match=why):
        parse_sweep(items)


def test_wind_needs_rotorpy_and_values_stay_in_range():
    with pytest.raises(ValueError, match="rotorpy"):
        conditions(Mismatch(), parse_sweep(["wind=0,3"]))
    with pytest.raises(ValueError, match="latency"):
        conditions(Mismatch(), parse_sweep(["latency=0,5000"]))


def _record(family, seed, safety=0, cams=None):
    cams = cams or {"cam1": (10.0, 0.1)}
    return {"family": family, "seed": seed, "verdict": {},
            "runs": {"main": {"scores": {"safety": {"subject": safety, "obstacle": 0, "separation": 0},
                                         "cameras": {n: {"framing_p90_px": p90, "contour_rms_m": c}
                                                     for n, (p90, c) in cams.items()}}}}}


def test_a_condition_counts_safe_runs_framed_cameras_and_contour_against_the_reference():
    ref = [_record("a", 1, cams={"cam1": (10.0, 0.1), "cam2": (12.0, 0.2)}), _record("a", 3)]
    late = [_record("a", 1, cams={"cam1": (55.0, 0.1 + CONTOUR_SLACK_M + 0.01), "cam2": (39.0, 0.2)}),
            _record("a", 3, safety=4)]
    s = summarise_condition(late, ref)
    assert (s["cases"], s["safe"], s["cameras"], s["framed"], s["on_contour"]) == (2, 1, 3, 2, 2)
    assert s["safety_violations"] == 4 and s["framing_p90_px_max"] == 55.0
    same = summarise_condition(ref, ref)
    assert (same["safe"], same["framed"], same["on_contour"]) == (2, 3, 3)
    table = format_sweep([{"label": {"latency": 0.0}, "summary": same}, {"label": {"latency": 100.0}, "summary": s}],
                         ["latency"])
    assert "1/2" in table.splitlines()[-1] and "2/3" in table.splitlines()[-1]


def test_the_cli_refuses_a_bad_sweep_before_flying():
    r = subprocess.run([sys.executable, "-m", "studio.cli", "eval", "--families", "cross", "--seeds", "1",
                        "--sweep", "wind=0,3"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "rotorpy" in r.stderr and "compiling" not in r.stderr


def test_the_plot_draws_one_line_per_value_of_the_other_keys(tmp_path):
    from studio.evaluation.sweep import plot_sweep

    rows = [{"label": {"latency": lat, "wind": w},
             "summary": {"safe": 2 - (lat > 100), "cases": 2, "framed": 3, "on_contour": 3, "cameras": 3}}
            for lat in (0.0, 100.0, 200.0) for w in (0.0, 3.0)]
    png = plot_sweep(rows, ["latency", "wind"], tmp_path / "sweep.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
