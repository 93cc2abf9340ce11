"""The subject filter and the drone estimator of agent.estimation."""

from __future__ import annotations

import numpy as np
import pytest

from agent.estimation import DroneEstimator, SubjectFilter
from vehicle import dynamics, model
from vehicle.model import NU, NX, PAN, PITCH, PX, PY, PZ, ROLL, TILT, U_VZ, U_YAW_RATE, VX, VY, YAW

DT = 0.05


def test_subject_constant_velocity_tracked():
    v = np.array([1.2, -0.6, 0.3])
    p0 = np.array([1.0, 2.0, 1.0])
    f = SubjectFilter(DT, p0)
    for k in range(1, 41):
        f.predict()
        assert f.update(p0 + k * DT * v)
    assert np.linalg.norm(f.velocity - v) <= 0.05 * np.linalg.norm(v)
    assert np.allclose(f.position, p0 + 40 * DT * v, atol=0.01)
    assert f.rejected == 0 and f.updates == 40


def test_the_subject_filter_is_the_six_state_kalman_filter():
    """The axis-by-axis filter against the textbook six-state constant-velocity filter on [p(3), v(3)] (written out
    here: F, Q of white-noise acceleration, H = [I 0], Joseph-form update), over noisy measurements, missed ones and a
    changed period: the same estimate and covariance to rounding."""
    rng = np.random.default_rng(11)
    sigma_m, sigma_a = 0.02, 1.0
    f = SubjectFilter(DT, [1.0, -2.0, 1.5], sigma_meas_m=sigma_m, sigma_accel=sigma_a)
    x = np.array([1.0, -2.0, 1.5, 0.0, 0.0, 0.0])
    P = np.diag([sigma_m ** 2] * 3 + [4.0] * 3)
    H = np.hstack([np.eye(3), np.zeros((3, 3))])
    R = sigma_m ** 2 * np.eye(3)
    for k in range(1, 120):
        h = DT if k % 17 else 0.08   # now and then a longer gap
        F = np.eye(6)
        F[:3, 3:] = h * np.eye(3)
        G = np.vstack([0.5 * h * h * np.eye(3), h * np.eye(3)])
        x, P = F @ x, F @ P @ F.T + sigma_a ** 2 * G @ G.T
        f.predict(h)
        if k % 5 == 0:
            continue   # a missed measurement
        z = np.array([1.0, -2.0, 1.5]) + k * DT * np.array([0.8, 0.3, -0.1]) + rng.normal(0.0, sigma_m, 3)
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        x = x + K @ (z - H @ x)
        A = np.eye(6) - K @ H
        P = A @ P @ A.T + K @ R @ K.T
        assert f.update(z)
    np.testing.assert_allclose(f.position, x[:3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.velocity, x[3:], rtol=0, atol=1e-11)
    for axis in range(3):
        block = P[np.ix_([axis, axis + 3], [axis, axis + 3])]
        np.testing.assert_allclose(f.P, block, rtol=1e-10, atol=1e-15)


def test_subject_tracked_with_measurement_noise():
    rng = np.random.default_rng(3)
    v = np.array([1.5, 0.5, 0.0])
    p0 = np.zeros(3)
    f = SubjectFilter(DT, p0, sigma_meas_m=0.005, sigma_accel=0.5)
    for k in range(1, 81):
        f.predict()
        f.update(p0 + k * DT * v + rng.normal(0.0, 0.005, 3))
    assert np.linalg.norm(f.velocity - v) <= 0.05 * np.linalg.norm(v)


def test_subject_prediction_is_linear_and_leaves_filter_alone():
    v = np.array([0.5, 1.0, 0.0])
    f = SubjectFilter(DT, np.zeros(3))
    for k in range(1, 41):
        f.predict()
        f.update(k * DT * v)
    p, vel = f.position, f.velocity
    P = f.P.copy()
    pred = f.predict_positions(10, 0.1)
    assert pred.shape == (11, 3)
    assert np.allclose(pred, p + np.arange(11)[:, None] * 0.1 * vel)
    assert np.allclose(np.diff(pred, axis=0), 0.1 * vel)
    assert np.array_equal(f.position, p) and np.array_equal(f.velocity, vel) and np.array_equal(f.P, P)
    assert f.predict_positions(0, DT).shape == (1, 3)
    assert f.predict_positions(4).shape == (5, 3)  # default: the filter's own period


def test_subject_missed_updates_coast_on_velocity():
    v = np.array([1.0, 0.0, 0.0])
    f = SubjectFilter(DT, np.zeros(3))
    for k in range(1, 41):
        f.predict()
        f.update(k * DT * v)
    p = f.position
    for _ in range(5):  # five ticks without a measurement
        f.predict()
        assert not f.update(None)
    assert np.allclose(f.position, p + 5 * DT * f.velocity, atol=1e-9)
    assert f.position[0] == pytest.approx(45 * DT, abs=0.01)
    assert f.rejected == 0
    f.predict()
    assert f.update(46 * DT * v)  # and picks up again
    assert f.position[0] == pytest.approx(46 * DT, abs=0.01)


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [1.0, 2.0]])
def test_subject_rejects_bad_measurement(bad):
    f = SubjectFilter(DT, [1.0, 1.0, 1.0])
    f.predict()
    before = f.x.copy()
    assert not f.update(bad)
    assert f.rejected == 1
    assert np.array_equal(f.x, before)
    assert np.all(np.isfinite(f.P))
    assert f.update([1.0, 1.0, 1.0])


# a drone with the default vehicle's model parameters (drag 0.25/0.3 1/s)
MP = np.array([0.2, 0.2, 1.0, 1.0, 0.25, 0.3])


def _hover_input(vz=0.0, yaw_rate=0.0):
    u = np.zeros(NU)
    u[U_VZ], u[U_YAW_RATE] = vz, yaw_rate
    return u


def _fly(x, u, seconds, dist=None, h=0.01):
    """The planner's own model flown on finely: the true drone of these tests."""
    for _ in range(int(round(seconds / h))):
        x = dynamics.step(x, u, MP, h, dist)
    return np.asarray(x, dtype=float).reshape(NX)


def _start(v=(0.8, -0.4)):
    x = model.hover_state((1.0, 2.0, 1.5), yaw=0.0, tilt=-0.2)
    x[VX], x[VY] = v
    return x


def test_first_measurement_is_taken_as_it_is():
    x = _start()
    f = DroneEstimator(DT, model.hover_state((0, 0, 1)), MP)
    assert f.t is None
    assert f.update(x, 0.3)
    assert f.t == 0.3
    assert np.array_equal(f.state, x)
    assert np.array_equal(f.d, np.zeros(3))


def test_state_at_matches_the_closed_form_over_a_delay():
    """Level, yaw 0, hover input with a climb rate and a yaw rate: vx decays as exp(-c t)."""
    x0 = _start()
    f = DroneEstimator(DT, x0, MP)
    f.update(x0, 1.0)
    f.inputs.add(1.0, _hover_input(vz=0.3, yaw_rate=0.0))
    for delay in (0.05, 0.1, 0.2, 0.35):
        s = f.state_at(1.0 + delay)
        cx, cy = MP[4], MP[5]
        assert s[PX] == pytest.approx(1.0 + 0.8 * (1 - np.exp(-cx * delay)) / cx, abs=1e-5)
        assert s[PY] == pytest.approx(2.0 - 0.4 * (1 - np.exp(-cy * delay)) / cy, abs=1e-5)
        assert s[VX] == pytest.approx(0.8 * np.exp(-cx * delay), abs=1e-5)
        assert s[PZ] == pytest.approx(1.5 + 0.3 * delay, abs=1e-9)
    assert np.array_equal(f.state, x0)          # the estimate itself is not moved
    assert np.array_equal(f.state_at(0.9), x0)  # nor flown backwards


def test_state_at_follows_the_inputs_in_effect_piece_by_piece():
    x0 = model.hover_state((0.0, 0.0, 1.0))
    f = DroneEstimator(DT, x0, MP)
    f.update(x0, 0.0)
    u1 = _hover_input(vz=0.5)
    u2 = _hover_input(vz=-0.2, yaw_rate=0.4)
    f.inputs.add(0.02, u1)
    f.inputs.add(0.12, u2)
    s = f.state_at(0.3)
    assert s[PZ] == pytest.approx(1.0 + 0.5 * 0.10 - 0.2 * 0.18, abs=1e-9)
    assert s[YAW] == pytest.approx(0.4 * 0.18, abs=1e-9)


def test_exact_measurements_of_the_model_keep_it_exact():
    x = _start()
    u = _hover_input(vz=0.2, yaw_rate=0.1)
    f = DroneEstimator(DT, x, MP)
    f.update(x, 0.0)
    f.inputs.add(0.0, u)
    for k in range(1, 40):
        x = _fly(x, u, DT)
        assert f.update(x, k * DT)
    assert np.allclose(f.state, x, atol=1e-3)
    assert np.all(np.abs(f.d) < 0.05)
    assert f.last_innovation_m < 1e-3


@pytest.mark.parametrize("wind", [(1.2, 0.0, 0.0), (-0.8, 0.6, 0.15)])
def test_disturbance_converges_on_a_steady_push(wind):
    """A steady acceleration (wind) and climb bias the model does not know: the estimator finds them."""
    wind = np.asarray(wind)
    x = model.hover_state((0.0, 0.0, 2.0))
    u = _hover_input()
    f = DroneEstimator(DT, x, MP)
    f.update(x, 0.0)
    f.inputs.add(0.0, u)
    for k in range(1, 200):   # 10 s
        x = _fly(x, u, DT, dist=wind)
        f.update(x, k * DT)
    assert np.allclose(f.d, wind, atol=0.05)
    # and so predicts where the pushed drone will be 0.2 s on
    truth = _fly(x, u, 0.2, dist=wind)
    assert np.linalg.norm(f.state_at(f.t + 0.2)[PX:PZ + 1] - truth[PX:PZ + 1]) < 0.01


def test_a_steady_push_is_found_within_a_second_and_a_half_under_noise():
    """What a shot starting in a wind pays: the drone drifts until the estimate has found the push (90 % of a
    steady 1.7 m/s^2 within 1.5 s, 2 cm and 2 cm/s noise), and the estimate then stays put (std < 0.03 m/s^2)."""
    rng = np.random.default_rng(11)
    wind = np.array([1.7, 0.0, 0.0])
    x = model.hover_state((0.0, 0.0, 2.0))
    u = _hover_input()
    f = DroneEstimator(DT, x, MP)
    f.inputs.add(0.0, u)
    found = []
    for k in range(200):
        z = x.copy()
        z[PX:VY + 1] += rng.normal(0, 0.02, 5)
        f.update(z, k * DT)
        found.append(f.d[0])
        x = _fly(x, u, DT, dist=wind)
    found = np.array(found)
    assert np.argmax(found > 0.9 * wind[0]) * DT <= 1.5
    assert found[100:].std() < 0.03 and abs(found[100:].mean() - wind[0]) < 0.05


def test_converges_from_a_wrong_start_and_under_noise():
    rng = np.random.default_rng(3)
    x = _start()
    u = _hover_input(vz=0.1)
    x0 = x.copy()
    x0[PX] += 0.3
    x0[VY] += 0.5
    f = DroneEstimator(DT, x0, MP)
    f.inputs.add(0.0, u)
    f.update(x0, 0.0)
    errs = []
    for k in range(1, 120):
        x = _fly(x, u, DT)
        z = x.copy()
        z[PX:PZ + 1] += rng.normal(0, 0.02, 3)
        z[VX:VY + 1] += rng.normal(0, 0.05, 2)
        f.update(z, k * DT)
        errs.append(np.linalg.norm(f.state[PX:PZ + 1] - x[PX:PZ + 1]))
    assert np.mean(errs[-40:]) < 0.025
    assert np.all(np.abs(f.d) < 0.6)


def test_angles_are_measured_and_yaw_unwrapped():
    x = _start()
    x[YAW] = np.pi - 0.01
    f = DroneEstimator(DT, x, MP)
    f.update(x, 0.0)
    z = x.copy()
    z[YAW] = -np.pi + 0.01          # the same heading, wrapped
    z[ROLL], z[PITCH], z[TILT], z[PAN] = 0.02, -0.03, -0.3, 0.1
    f.update(z, DT)
    s = f.state
    assert s[YAW] == pytest.approx(np.pi + 0.01, abs=1e-9)
    assert np.array_equal(s[[ROLL, PITCH, TILT, PAN]], z[[ROLL, PITCH, TILT, PAN]])


def test_stale_bad_and_missing_measurements_change_nothing():
    x = _start()
    f = DroneEstimator(DT, x, MP)
    f.update(x, 1.0)
    s, t = f.state, f.t
    assert not f.update(x + 0.1, 1.0)     # the same time again
    assert not f.update(x + 0.1, 0.5)     # older
    assert f.skipped == 2
    bad = x.copy()
    bad[YAW] = np.nan
    assert not f.update(bad, 2.0)
    assert not f.update(np.zeros(NX - 1), 2.0)
    assert not f.update(x, float("nan"))
    assert not f.update(None, 2.0)
    assert f.rejected == 3
    assert np.array_equal(f.state, s) and f.t == t
    # a non-finite input is flown as hover
    f.inputs.add(1.0, np.full(NU, np.nan))
    assert np.all(np.isfinite(f.state_at(1.3)))


def test_bad_construction():
    with pytest.raises(ValueError):
        SubjectFilter(0.0, np.zeros(3))
    with pytest.raises(ValueError):
        SubjectFilter(DT, [np.nan, 0.0, 0.0])
    with pytest.raises(ValueError):
        DroneEstimator(DT, np.zeros(3), MP)
    with pytest.raises(ValueError):
        DroneEstimator(-1.0, np.zeros(NX), MP)
