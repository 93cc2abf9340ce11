"""``skyrail bench --profile``: the parts of a turn, timed on a real flight (a tiny case: not a timed test)."""

from __future__ import annotations

import subprocess
import sys

from agent.mpcc.planner import Planner
from agent.step import DroneLoop
from benchmarks.turn_profile import BESIDES, PARTS, profile


def test_the_profile_times_every_part_of_each_turn_and_puts_the_methods_back():
    originals = [getattr(cls, name) for _, cls, name in PARTS + BESIDES]
    r = profile(2, 20, 12)
    assert [getattr(cls, name) for _, cls, name in PARTS + BESIDES] == originals   # the timers are gone afterwards
    p = r["parts"]
    assert set(p) == {label.strip() for label, _, _ in PARTS}
    for part in p.values():
        assert part["median_ms"] > 0 and part["p99_ms"] >= part["median_ms"]
    # the parts nest: a finish holds its solver calls and the others' plans, a turn its prepare and finish
    assert p["finish"]["median_ms"] >= p["solver calls"]["median_ms"]
    assert p["turn"]["median_ms"] >= p["finish"]["median_ms"] + p["prepare"]["median_ms"] * 0.5
    assert 0 < p["turn"]["share"] <= 1.0 + 1e-9
    assert r["round_over_solves"] >= 1.0   # a round holds its two solves and more
    # the filters, before the round: timed per call (a drone's in each tick), not within a turn
    observe = r["besides"][BESIDES[0][0]]
    assert observe["median_ms"] > 0 and observe["p99_ms"] >= observe["median_ms"] and observe["of_round"] > 0
    assert DroneLoop.plan is originals[0] and Planner.finish is originals[2] and DroneLoop.observe is originals[-1]


def test_bench_profile_prints_its_table():
    r = subprocess.run([sys.executable, "-m", "studio.cli", "bench", "--profile", "--drones", "1", "--ticks", "10"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "1 drone(s): round" in out and "x 1 times the median solve" in out
    for label, _, _ in PARTS + BESIDES:
        assert label.strip() in out
    assert "rest of the round" in out
    bad = subprocess.run([sys.executable, "-m", "studio.cli", "bench", "--profile", "--distributed"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--profile: in one process only" in bad.stderr
