"""The simulated set (agent/world.py), tested directly: what the sim and the scene service both measure and send."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from agent.world import World
from helpers import shipped
from protocol.shot import Event


def test_events_fall_due_once_in_time_order_and_file_order_at_one_time():
    base = shipped("fig3-rail-warp")
    late, early_a, early_b = (Event(at=2.0, drone="cam1", land=True), Event(at=1.0, drone="cam1", land=True),
                              Event(at=1.0, drone="cam1", rail=[(0.0, 0.0, 2.0), (1.0, 0.0, 2.0)]))
    w = World(msgspec.structs.replace(base, events=[late, early_a, early_b]))
    assert list(w.due(0.95)) == []
    assert list(w.due(1.0 - 1e-12)) == [(0, early_a), (1, early_b)]   # due at their time, to rounding
    assert list(w.due(1.5)) == []                                       # each once
    assert list(w.due(9.0)) == [(2, late)]


def test_motion_capture_is_late_by_its_latency_and_stamped_when_taken():
    shot = shipped("fig4-crossing")
    w = World(shot, latency_s=0.1)
    first = w.measure(0.05)                       # earlier than the latency: the start, 50 ms old
    assert all(m.t == 0.0 and m.at == 0.05 and m.age(0.05) == pytest.approx(0.05) for m in first)
    seen = w.measure(2.0)
    for m, s in zip(seen, shot.subjects):
        assert m.name == s.name and m.t == pytest.approx(1.9) and m.age(2.0) == pytest.approx(0.1)
        assert m.tick_t == 2.0
        np.testing.assert_allclose(m.position, s.position(m.t))
        np.testing.assert_allclose(m.velocity, s.velocity(m.t))
    exact = World(shot).measure(2.0)
    assert all(m.t == m.tick_t == 2.0 and m.at is None and m.age(2.0) == 0.0 for m in exact)
    assert all(np.allclose(m.position, s.position(2.0)) for m, s in zip(exact, shot.subjects))


def test_the_noise_is_the_runs_own_seeded_draw():
    shot = shipped("fig4-crossing")
    a, b, c = (World(shot, noise_std=0.02, seed=s) for s in (7, 7, 8))
    for t in (0.0, 0.05, 0.1):
        pa, pb, pc = ([m.position for m in w.measure(t)] for w in (a, b, c))
        assert pa == pb and pa != pc
    truth = {s.name: s.position(1.0) for s in shot.subjects}
    errs = np.array([np.subtract(m.position, truth[m.name]) for _ in range(200) for m in a.measure(1.0)])
    assert 0.015 < errs.std() < 0.025 and abs(errs.mean()) < 0.005


@pytest.mark.parametrize("kw", [{"noise_std": -0.1}, {"latency_s": -1.0}, {"noise_std": float("nan")}])
def test_a_bad_world_is_refused(kw):
    with pytest.raises(ValueError):
        World(shipped("demo"), **kw)
