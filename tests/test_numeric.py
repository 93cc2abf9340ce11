"""The NumPy fast paths of the planner core against what they replace: the model's step through CasADi's buffer
interface (``dynamics.NumericCall``) and the image-pyramid test from many camera places at once."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from vehicle import camera, dynamics, model


def test_the_buffered_step_gives_the_casadi_functions_numbers_bit_for_bit():
    rng = np.random.default_rng(7)
    for _ in range(50):
        x, u, mp, d = rng.normal(size=model.NX), rng.normal(size=model.NU), rng.uniform(0.1, 2, model.NMP), rng.normal(size=model.NDIST)
        h = float(rng.uniform(0.001, 0.1))
        np.testing.assert_array_equal(dynamics.step(x, u, mp, h), np.asarray(dynamics.F_RK4(x, u, mp, h)).reshape(-1))
        np.testing.assert_array_equal(dynamics.step(x, u, mp, h, d),
                                      np.asarray(dynamics.F_RK4_D(x, u, mp, d, h)).reshape(-1))
    a = dynamics.step(x, u, mp, h)
    a[:] = 0.0   # a fresh array each call: the caller's to keep
    assert np.any(dynamics.step(x, u, mp, h) != 0.0)


def test_the_buffered_step_refuses_wrong_arguments_and_passes_nan_through():
    x, u, mp = np.zeros(model.NX), np.zeros(model.NU), np.ones(model.NMP)
    with pytest.raises(ValueError):
        dynamics.step(np.zeros(3), u, mp, 0.05)
    with pytest.raises(TypeError):
        dynamics.NumericCall(dynamics.F_RK4)(x, u, mp)
    x[0] = np.nan
    assert np.isnan(dynamics.step(x, u, mp, 0.05)[0])


def test_threads_stepping_at_once_each_get_their_own_numbers():
    rng = np.random.default_rng(3)
    cases = [(rng.normal(size=model.NX), rng.normal(size=model.NU), rng.uniform(0.1, 2, model.NMP)) for _ in range(4)]
    want = [np.asarray(dynamics.F_RK4(x, u, mp, 0.05)).reshape(-1) for x, u, mp in cases]
    bad = []

    def run(i):
        x, u, mp = cases[i]
        for _ in range(2000):
            if not np.array_equal(dynamics.step(x, u, mp, 0.05), want[i]):
                bad.append(i)
                return

    threads = [threading.Thread(target=run, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not bad


def test_the_pyramid_seen_from_many_places_at_once_is_the_pyramid_from_each():
    rng = np.random.default_rng(5)
    places = rng.uniform(-5, 5, size=(200, 3))
    target = np.array([0.5, -0.3, 1.2])
    heading, tilt = 0.7, -0.2
    tx, ty = 0.8, 0.5
    together = camera.in_pyramid(places, heading, tilt, target, 0.4, tx, ty)
    one_by_one = np.array([camera.in_pyramid(p, heading, tilt, target, 0.4, tx, ty)[0] for p in places])
    np.testing.assert_array_equal(together, one_by_one)
    assert together.any() and not together.all()
    # and the axes are camera_axes' (the CasADi expressions the planner's cost uses)
    r, d, f = (np.asarray(a, dtype=float).reshape(3) for a in camera.camera_axes(heading, tilt))
    rel = target - places
    inside = (np.abs(rel @ r) < tx * (rel @ f) + 0.4 * np.sqrt(1 + tx * tx)) & \
             (np.abs(rel @ d) < ty * (rel @ f) + 0.4 * np.sqrt(1 + ty * ty)) & (rel @ f > -0.4)
    np.testing.assert_array_equal(together, inside)


def test_the_early_exit_picture_test_answers_as_the_full_one_over_random_places():
    """``camera.all_in_pyramid`` (the planner's clearability test, stopping at the first failed test) against
    ``camera.in_pyramid(...).all()`` on the same numbers: places in, at the edge of and out of the picture."""
    rng = np.random.default_rng(7)
    tx, ty = 0.6, 0.45
    answers = []
    for _ in range(3000):
        cam = rng.uniform(-5, 5, 3)
        heading, tilt = rng.uniform(-np.pi, np.pi), rng.uniform(-0.8, 0.8)
        n = int(rng.integers(1, 6))
        spread = rng.choice([0.5, 3.0, 12.0])
        centers = cam + np.array([np.cos(heading), np.sin(heading), 0.0]) * rng.uniform(0, 10) \
            + rng.normal(0, spread, (n, 3))
        radius = float(rng.uniform(0.0, 0.6))
        full = bool(camera.in_pyramid(cam, heading, tilt, centers, radius, tx, ty).all())
        assert camera.all_in_pyramid(cam, heading, tilt, centers, radius, tx, ty) is full
        if n == 1:
            assert camera.all_in_pyramid(cam, heading, tilt, centers[0], radius, tx, ty) is full
        # the other way round, as the planner asks it: one sphere seen from each of several places
        places = cam + rng.normal(0, spread, (n, 3))
        from_each = bool(camera.in_pyramid(places, heading, tilt, centers[0], radius, tx, ty).all())
        assert camera.all_in_pyramid(places, heading, tilt, centers[0], radius, tx, ty) is from_each
        answers.append(full)
    assert 0.1 < np.mean(answers) < 0.9   # both answers drawn often
