"""agent.delay: the inputs sent, the model flown over them, and the measured figures margins come from."""

from __future__ import annotations

import numpy as np
import pytest

from agent.delay import MAX_PREDICT_S, TUBE_MIN_SAMPLES, InputHistory, PredictionErrors, RunningQuantiles, StageErrors, propagate
from vehicle import model
from vehicle.model import NU, PZ, U_VZ

MP = np.array([0.2, 0.2, 1.0, 1.0, 0.25, 0.3])


def _u(vz):
    u = np.zeros(NU)
    u[U_VZ] = vz
    return u


def test_input_history_pieces_and_hover_before_the_first():
    h = InputHistory()
    assert np.array_equal(h.at(5.0), np.zeros(NU))
    h.add(1.0, _u(0.1))
    h.add(1.5, _u(0.2))
    assert h.at(0.99)[U_VZ] == 0.0
    assert h.at(1.0)[U_VZ] == 0.1
    assert h.at(1.7)[U_VZ] == 0.2
    pieces = [(a, b, u[U_VZ]) for a, b, u in h.pieces(0.5, 2.0)]
    assert pieces == [(0.5, 1.0, 0.0), (1.0, 1.5, 0.1), (1.5, 2.0, 0.2)]
    assert h.pieces(2.0, 2.0) == []


def test_a_later_input_that_acts_earlier_replaces_what_it_overtakes():
    h = InputHistory()
    h.add(1.0, _u(0.1))
    h.add(1.4, _u(0.2))
    h.add(1.2, _u(0.3))   # the assumed delay shrank: this one overtakes the last
    assert len(h) == 2
    assert h.at(1.5)[U_VZ] == 0.3


def test_input_history_forgets_what_no_prediction_reaches():
    h = InputHistory(keep_s=1.0)
    for k in range(100):
        h.add(0.05 * k, _u(k))
    assert len(h) <= 22
    assert h.at(4.0)[U_VZ] == 80   # the input in effect at the oldest time kept is still there


def test_propagate_is_exact_on_a_climb_and_bounded():
    h = InputHistory()
    h.add(0.0, _u(0.5))
    x = model.hover_state((0, 0, 1))
    assert propagate(x, 0.0, 0.4, h, MP)[PZ] == pytest.approx(1.2)
    # a long gap is flown at most MAX_PREDICT_S
    assert propagate(x, 0.0, 10.0, h, MP)[PZ] == pytest.approx(1.0 + 0.5 * MAX_PREDICT_S)
    assert np.array_equal(propagate(x, 1.0, 0.5, h, MP), x)
    # the disturbance's climb bias adds to the commanded rate
    assert propagate(x, 0.0, 0.4, h, MP, np.array([0, 0, -0.1]))[PZ] == pytest.approx(1.16)


def test_running_quantiles_window_and_non_finite():
    q = RunningQuantiles(size=10)
    assert q.median() == 0.0
    for v in range(100):
        q.add(float(v))
    q.add(float("nan"))
    assert len(q) == 10
    assert q.quantile(0.0) == 90.0 and q.quantile(1.0) == 99.0


def test_prediction_errors_score_the_worst_miss_within_the_stages():
    dt = 0.05
    e = PredictionErrors(dt, stages=2)
    line = np.array([[0.1 * k, 0.0, 1.0] for k in range(10)])
    e.predicted(0.0, line)
    e.predicted(dt, line + np.array([0.2, 0.0, 0.0]))
    assert e.measured(0.033, np.zeros(3)) is None           # between stages
    miss = e.measured(dt, np.array([0.1, 0.0, 1.0]))       # stage 1 of the first, 0 of the second
    assert miss == pytest.approx(0.1)                        # 0 against the first, 0.1 against the second
    assert e.measured(10 * dt, np.zeros(3)) is None          # beyond every kept trajectory's stages
    assert len(e.errors) == 1


def test_stage_errors_score_each_kept_plan_at_its_own_stage_and_the_tube_grows_with_the_stage():
    """Plans that each miss by 2 cm more per stage (a drone that brakes later than planned): a measurement is scored
    against every kept plan at the stage that reaches it, and the tube is each stage's quantile, never below the floor
    or an earlier stage, at most the cap; a stage never measured takes the one before it."""
    dt, N = 0.05, 6
    e = StageErrors(dt, N)
    assert e.tube(0.9, 0.01, 0.3).tolist() == [0.01] * (N + 1)        # nothing measured: the floor everywhere
    truth = lambda t: np.array([t, 0.0, 1.0])                            # noqa: E731
    for i in range(40):
        t0 = i * dt
        # each plan: where the drone will be, minus 2 cm per stage (it overshoots what is planned)
        e.predicted(t0, np.array([truth(t0 + k * dt) - [0.02 * k, 0.0, 0.0] for k in range(N + 1)]))
        e.measured(t0, truth(t0))
    tube = e.tube(0.9, 0.01, 0.3)
    assert tube[0] == pytest.approx(0.01)                                 # the first stage misses by nothing
    assert tube[1:] == pytest.approx([0.02 * k for k in range(1, N + 1)])
    assert e.tube(0.9, 0.05, 0.3)[:3] == pytest.approx([0.05, 0.05, 0.05])   # the floor
    assert e.tube(0.9, 0.0, 0.07)[-1] == pytest.approx(0.07)                # the cap
    e.measured(40 * dt + 0.02, np.array([9.0, 9.0, 9.0]))                   # between stages: scores nothing
    e.measured(40 * dt, np.array([np.nan, 0.0, 1.0]))                       # not finite: nothing
    assert e.tube(0.9, 0.01, 0.3) == pytest.approx(tube)
    short = StageErrors(dt, N)
    short.predicted(0.0, np.zeros((N + 1, 3)))
    short.measured(2 * dt, np.array([0.1, 0.0, 0.0]))                       # only stage 2 measured
    assert short.tube(0.9, 0.0, 0.3) == pytest.approx([0, 0, 0.1, 0.1, 0.1, 0.1, 0.1])


def test_a_tube_stage_keeps_its_prior_until_it_has_enough_measured_misses():
    """The prior holds a stage up until it has TUBE_MIN_SAMPLES measured misses, under the floor and cap as ever; from
    then on the stage goes by what it measured, even a miss smaller than the prior. A bad prior is ignored."""
    dt, N = 0.05, 4
    e = StageErrors(dt, N)
    prior = np.array([0.0, 0.05, 0.1, 0.2, 0.4])
    assert e.tube(0.9, 0.01, 0.3, prior=prior) == pytest.approx([0.01, 0.05, 0.1, 0.2, 0.3])
    for bad in (np.array([0.1, np.nan, 0, 0, 0]), np.zeros(3)):
        assert e.tube(0.9, 0.01, 0.3, prior=bad) == pytest.approx([0.01] * (N + 1))
    for i in range(TUBE_MIN_SAMPLES + N):   # plans that miss by 1 cm at every stage but the first
        t0 = i * dt
        e.predicted(t0, np.array([[t0 + k * dt + 0.01 * (k > 0), 0.0, 0.0] for k in range(N + 1)]))
        e.measured(t0, np.array([t0, 0.0, 0.0]))   # stage j of the plan of j ticks ago: i + 1 - j misses so far
        if i == TUBE_MIN_SAMPLES:   # stage 1 has them all, stages 2-4 not yet: they keep their priors
            assert e.tube(0.9, 0.0, 0.3, prior=prior) == pytest.approx([0.0, 0.01, 0.1, 0.2, 0.3])
    assert e.tube(0.9, 0.0, 0.3, prior=prior) == pytest.approx([0.0] + [0.01] * N)   # every stage measured enough


def test_running_quantiles_agree_with_numpy_as_the_window_slides():
    rng = np.random.default_rng(5)
    q = RunningQuantiles(size=50)
    values = rng.normal(size=300).round(2)   # repeats too
    for i, v in enumerate(values):
        q.add(float(v))
        window = values[max(0, i - 49): i + 1]
        for p in (0.0, 0.1, 0.5, 0.9, 0.99, 1.0):
            assert q.quantile(p) == pytest.approx(float(np.quantile(window, p)), abs=1e-12)
