"""Holding a benchmark flown on another plant against the ideal twin's: the bounds, per camera, and the command."""

from __future__ import annotations

import json
import subprocess
import sys

from studio.evaluation.plantcheck import compare, format_comparison


def _doc(cams: dict, safety=None, plant="ideal", extra_case=False):
    runs = {"main": {"scores": {"safety": safety or {"subject": 0, "obstacle": 0, "separation": 0},
                                "cameras": {name: {"framing_p90_px": p90, "contour_rms_m": rms} for name, (p90, rms) in cams.items()}}}}
    records = [{"family": "swap", "seed": 3, "runs": runs}]
    if extra_case:
        records.append({"family": "swap", "seed": 5, "runs": runs})
    return {"plant": plant, "mismatch": {"name": plant, "wind_mps": 3.0}, "records": records}


def test_each_bound_passes_at_its_edge_and_fails_past_it():
    base = _doc({"a": (10.0, 0.1), "b": (60.0, 0.2), "c": (30.0, 0.05)})
    other = _doc({"a": (30.0, 0.4), "b": (90.0, 0.51), "c": (45.1, 0.05)}, plant="rotorpy", extra_case=True)
    # a: +20 px is allowed for a small error, contour +0.3 m exactly; b: 1.5x allowed, contour +0.31 fails;
    # c: 45.1 > max(45, 50)? no: 50 allowed (+20), so it passes
    r = compare(base, other)
    fam = r["families"]["swap"]
    assert fam["framing"] == {"passed": 3, "of": 3}
    assert fam["contour"] == {"passed": 2, "of": 3}
    assert r["failures"] == [{"case": ["swap", 3, "main"], "camera": "b", "what": "contour", "ideal": 0.2, "plant": 0.51}]
    assert r["compared_runs"] == 1 and r["only_in_one"] == 1
    worse = compare(base, _doc({"a": (30.1, 0.1), "b": (90.1, 0.2), "c": (30.0, 0.05)}))
    assert worse["overall"]["framing"] == {"passed": 1, "of": 3}


def test_any_safety_violation_fails_the_run():
    base = _doc({"a": (10.0, 0.1)})
    r = compare(base, _doc({"a": (10.0, 0.1)}, safety={"subject": 0, "obstacle": 2, "separation": 0}))
    assert r["overall"]["safety"] == {"passed": 0, "of": 1}
    assert "safety" in format_comparison(r)


def test_the_command_compares_two_outputs_and_refuses_what_is_not_one(tmp_path):
    for name, doc in (("base", _doc({"a": (10.0, 0.1)})), ("other", _doc({"a": (12.0, 0.2)}, plant="rotorpy"))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "eval.json").write_text(json.dumps(doc))
    r = subprocess.run([sys.executable, "-m", "studio.cli", "eval", "--compare", str(tmp_path / "base"), str(tmp_path / "other")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "rotorpy" in r.stdout and "1/1" in r.stdout
    assert json.loads((tmp_path / "other" / "compare.json").read_text())["overall"]["framing"] == {"passed": 1, "of": 1}
    r = subprocess.run([sys.executable, "-m", "studio.cli", "eval", "--compare", str(tmp_path), str(tmp_path / "other")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not a skyrail eval output" in r.stderr
