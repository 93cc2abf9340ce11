"""The flown shot to scrub through (studio.director.preview): moments, trajectories, and the marks where a bound failed."""

from __future__ import annotations

import copy
import math

import msgspec
import numpy as np
import pytest

from protocol.shot import builtin_shot, load_shot
from studio.director.preview import MERGE_S, Mark, Preview, _stretches
from vehicle import model


@pytest.fixture(scope="module")
def flown():
    from agent.simulate import run_shot

    shot = msgspec.structs.replace(load_shot(builtin_shot("fig4-crossing")), duration=2.0)
    return shot, run_shot(shot)


def test_a_clean_flight_has_no_safety_marks_and_its_moments_are_its_samples(flown):
    shot, log = flown
    p = Preview.of(shot, log)
    assert p.duration_s == pytest.approx(2.0) and p.dt_s == pytest.approx(shot.dt)
    assert not [m for m in p.marks if m.kind == "safety"]
    k, drones, subjects = p.at(1.01)
    assert k == 20 and set(drones) == {"cam1", "cam2"} and set(subjects) == {"alice", "bob"}
    assert np.array_equal(drones["cam1"], np.asarray(log.drones[0].states[20]))
    assert p.index(-5.0) == 0 and p.index(99.0) == len(p.times) - 1
    assert p.index(1.0 + 0.4 * shot.dt) == 20 and p.index(1.0 + 0.6 * shot.dt) == 21
    paths = p.paths()
    assert paths["cam2"].shape == (len(p.times), 3)
    assert np.allclose(paths["cam2"], np.array(log.drones[1].states)[:, :3])


def test_a_drone_in_an_actor_and_a_camera_turned_away_are_marked_where_and_as_long_as_they_fail(flown):
    shot, log = flown
    log = copy.deepcopy(log)
    alice = Preview.of(shot, log).subjects["alice"]
    cam1, cam2 = log.drones
    for i in range(10, 15):                      # 0.50-0.70 s: cam1 flown into alice
        x = np.array(cam1.states[i], dtype=float)
        x[:3] = alice[i]
        cam1.states[i] = x
    for i in range(26, 37):                      # 1.30-1.80 s: cam2 looking the other way
        x = np.array(cam2.states[i], dtype=float)
        x[model.YAW] += math.pi
        cam2.states[i] = x
    p = Preview.of(shot, log)
    inside = [m for m in p.marks if m.kind == "safety" and m.what == "cam1 in alice's keep-out"]
    assert len(inside) == 1
    assert inside[0].t == pytest.approx(0.5) and inside[0].duration_s == pytest.approx(0.2)
    away = [m for m in p.marks if m.kind == "framing" and m.what == "cam2"]
    assert len(away) == 1
    assert away[0].t == pytest.approx(1.3) and away[0].duration_s == pytest.approx(0.5)
    assert inside[0] in p.failing(0.6) and away[0] not in p.failing(0.6)
    assert away[0] in p.failing(1.8) and not [m for m in p.failing(1.95) if m.what == "cam2"]
    assert "0.50 s safety: cam1 in alice's keep-out (0.20 s)" == inside[0].label
    assert p.marks == sorted(p.marks, key=lambda m: (m.t, m.kind, m.what))


def test_failing_samples_closer_than_the_merge_gap_are_one_stretch():
    dt = 0.05
    gap = round(MERGE_S / dt)
    flags = np.zeros(40, bool)
    flags[[0, 1, 2]] = True
    flags[2 + gap] = True            # within the gap: the same stretch
    flags[[30, 31]] = True           # beyond it: another
    assert _stretches(flags, dt) == [(0, 2 + gap), (30, 31)]
    assert _stretches(np.zeros(5, bool), dt) == []


def test_an_empty_preview_says_so():
    p = Preview(np.zeros(0), {}, {}, [Mark(0.0, 0.0, "safety", "x")])
    assert p.duration_s == 0.0
    with pytest.raises(ValueError, match="no moments"):
        p.index(0.0)
