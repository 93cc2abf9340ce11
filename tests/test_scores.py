"""Known answers of the scenario benchmark's scores (safety, the move, who could have cleared a picture)."""

from __future__ import annotations

import numpy as np
import pytest
from test_metrics import CAM, DT, make_log, make_trace

from protocol.shot import Drone, Framing, Shot, Subject, Vehicle
from studio.evaluation.scores import score_run


def shot_of(drones, subject_at=(50.0, 50.0, 1.0)):
    return Shot(name="s", drones=drones, dt=DT, duration=10.0, camera=CAM, vehicle=Vehicle(),
                subjects=[Subject(name="actor", radii=(0.5, 0.5, 1.0), path=[(0.0, *subject_at)])])


def drone(name, rail, speed=0.0):
    return Drone(name=name, start=rail[0], rail=list(rail), speed=speed, framing=[Framing(subject="actor")])


def test_safety_counts_samples_inside_an_actor_and_drones_too_close():
    n = 60
    a = [(float(x), 0.0, 1.0) for x in np.linspace(-5, 5, n + 1)]       # straight through the actor at the origin
    b = [(float(x), 0.5, 1.0) for x in np.linspace(-5, 5, n + 1)]       # alongside a, 0.5 m away (< 0.8)
    shot = shot_of([drone("a", [(-5, 0, 1), (5, 0, 1)]), drone("b", [(-5, 0.5, 1), (5, 0.5, 1)])], (0.0, 0.0, 1.0))
    log = make_log([make_trace("a", a, rail=[(-5, 0, 1), (5, 0, 1)]), make_trace("b", b, rail=[(-5, 0.5, 1), (5, 0.5, 1)])],
                   subject=(0.0, 0.0, 1.0))
    s = score_run(shot, log)
    inside_a = sum(1 for p in a if abs(p[0]) < 0.5)
    inside_b = sum(1 for p in b if np.hypot(p[0], 0.5) < 0.5)
    assert s["safety"]["subject"] == inside_a + inside_b and inside_a > 0
    assert s["safety"]["separation"] == n + 1


def test_the_report_and_the_eval_judge_safety_with_one_scorer():
    """metrics.json's least clearance and separation and the eval's counts come from the same samples: a run is
    counted unsafe exactly where its report shows a figure past its bound, and the figures are the samples' own."""
    from studio.evaluation.scores import safety_violations
    from studio.measure.metrics import compute_metrics, safety_samples

    for gap in (0.5, 0.9):   # b alongside a: closer than their radii (0.8), then not
        a = [(float(x), 0.0, 1.0) for x in np.linspace(-5, 5, 41)]
        b = [(float(x), gap, 1.0) for x in np.linspace(-5, 5, 41)]
        shot = shot_of([drone("a", [(-5, 0, 1), (5, 0, 1)]), drone("b", [(-5, gap, 1), (5, gap, 1)])], (0.0, 3.0, 1.0))
        log = make_log([make_trace("a", a, rail=[(-5, 0, 1), (5, 0, 1)]),
                        make_trace("b", b, rail=[(-5, gap, 1), (5, gap, 1)])], subject=(0.0, 3.0, 1.0))
        samples = safety_samples(shot, log)
        m = compute_metrics(shot, log)["safety"]
        v = safety_violations(shot, log)
        assert m["min_drone_separation_m"] == pytest.approx(gap, abs=1e-4)
        assert (v["separation"] > 0) == (m["min_drone_separation_m"] < 0.8) and v["subject"] == 0
        assert m["min_subject_clearance"] == pytest.approx(float(samples.subject.min()), abs=1e-4)
        assert m["min_subject_clearance"] == pytest.approx(np.hypot(0.0, (3.0 - gap) / 0.5), abs=1e-3)


def test_the_move_is_judged_against_the_speed_and_a_stop_is_a_stall():
    n = 200                                                              # 10 s
    rail = [(0.0, 0.0, 2.0), (20.0, 0.0, 2.0)]
    half = [(0.5 * k * DT, 0.0, 2.0) for k in range(n + 1)]              # 0.5 m/s where 1 m/s was asked
    shot = shot_of([drone("cam", rail, speed=1.0)])
    s = score_run(shot, make_log([make_trace("cam", half, rail=rail)]))
    move = s["cameras"]["cam"]["move"]
    assert move["ratio"] == pytest.approx(0.5, abs=0.01) and move["stall_s"] == pytest.approx(0.0)
    stop = [(min(k * DT, 3.0) if k * DT < 6.0 else 3.0 + (k * DT - 6.0), 0.0, 2.0) for k in range(n + 1)]
    s = score_run(shot, make_log([make_trace("cam", stop, rail=rail)]))
    assert s["cameras"]["cam"]["move"]["stall_s"] == pytest.approx(3.0, abs=0.1)   # stood still from 3 s to 6 s
    # at the end of its rail a drone stops: that is arriving, not stalling
    short = [(0.0, 0.0, 2.0), (3.0, 0.0, 2.0)]
    arrive = [(min(k * DT, 3.0), 0.0, 2.0) for k in range(n + 1)]
    s = score_run(shot_of([drone("cam", short, speed=1.0)]), make_log([make_trace("cam", arrive, rail=short)]))
    assert s["cameras"]["cam"]["move"]["ratio"] == pytest.approx(1.0, abs=0.01)
    assert s["cameras"]["cam"]["move"]["stall_s"] < 0.5


@pytest.mark.parametrize("depth, clearable", [(3.0, True), (6.0, False)])
def test_a_drone_in_the_picture_counts_as_clearable_only_where_its_rail_lets_it_out(depth, clearable):
    # cam looks along +x; other hovers straight ahead on a free rail 7 m long across the view, at `depth`
    n = 60
    other_rail = [(depth, -3.5, 1.0), (depth, 3.5, 1.0)]
    shot = shot_of([drone("cam", [(0.0, 0.0, 1.0), (0.0, 1.0, 1.0)]), drone("other", other_rail)])
    cam = make_trace("cam", [(0.0, 0.0, 1.0)] * (n + 1), rail=[(0.0, 0.0, 1.0), (0.0, 1.0, 1.0)])
    other = make_trace("other", [(depth, 0.0, 1.0)] * (n + 1), rail=other_rail)
    s = score_run(shot, make_log([cam, other]))
    assert s["cameras"]["cam"]["sees_other"] == 1.0 and s["cameras"]["other"]["seen_by_other"] == 1.0
    assert s["in_view"] == pytest.approx(0.5)          # one camera of two has the other in its picture
    # sliding to the end of its rail (3.5 m) gets it out of a picture reaching 2.4 m aside at 3 m, not 4.8 m at 6 m
    assert s["in_view_clearable"] == pytest.approx(0.5 if clearable else 0.0)
