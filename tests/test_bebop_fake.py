"""FakeLink beyond the contract: lockstep determinism, equivalence with the twin, latency, noise, flying states, real time."""

from __future__ import annotations

import time

import numpy as np
import pytest

from bebop_bridge.fake import FakeLink
from bebop_bridge.flight import FlightSim
from bebop_bridge.link import LinkError, open_link
from bebop_bridge.twin import SimulatedDrone
from protocol.shot import Vehicle
from vehicle import model

VEHICLE = Vehicle()
DT = 0.05
AIR = model.hover_state((0.0, 0.0, 2.0), yaw=0.3)


def inputs(n: int, seed: int = 0) -> np.ndarray:
    lb, ub = model.input_bounds(VEHICLE)
    return np.random.default_rng(seed).uniform(lb, ub, size=(n, model.NU))


def test_lockstep_reproduces_the_simulated_twin_exactly() -> None:
    twin = SimulatedDrone(AIR, VEHICLE)
    with open_link("fake://", VEHICLE, dt_s=DT, x0=AIR) as link:
        assert isinstance(link, FakeLink)
        for u in inputs(40):
            link.send_inputs(u)
            link.advance(DT)
            twin.apply(u, DT)
            assert np.array_equal(link.state().x, twin.state)
            assert np.array_equal(link.true_state(), twin.state)
        assert link.state().t == pytest.approx(40 * DT)


def test_lockstep_with_noise_is_deterministic() -> None:
    def run(seed: int) -> list[np.ndarray]:
        with open_link(f"fake://?noise=0.05&seed={seed}", VEHICLE, dt_s=DT, x0=AIR) as link:
            out = []
            for u in inputs(20):
                link.send_inputs(u)
                link.wait(DT)
                out.append(link.state().x.copy())
            return out

    a, b, c = run(1), run(1), run(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_noise_is_on_positions_and_velocities_only() -> None:
    with open_link("fake://?noise=0.1&seed=3", VEHICLE, dt_s=DT, x0=AIR) as link:
        errors = []
        for _ in range(200):
            link.advance(DT)
            errors.append(link.state().x - link.true_state())
        e = np.array(errors)
    assert np.std(e[:, : model.VY + 1]) == pytest.approx(0.1, rel=0.2)
    assert np.all(e[:, model.ROLL:] == 0)


def test_latency_delays_inputs_and_telemetry() -> None:
    with open_link("fake://?latency_ms=100", VEHICLE, dt_s=DT, x0=AIR) as link:
        up = np.zeros(model.NU)
        up[model.U_VZ] = 1.0
        link.send_inputs(up)
        link.advance(DT)
        assert link.true_state()[model.PZ] == pytest.approx(2.0)  # not acting yet
        link.send_inputs(up)
        link.advance(DT)  # the first input acts from t = 0.1 s
        link.send_inputs(up)
        link.advance(DT)
        z_true = link.true_state()[model.PZ]
        assert z_true == pytest.approx(2.0 + DT)
        assert link.state().x[model.PZ] == pytest.approx(2.0)  # reported as it was 0.1 s ago
        link.advance(2 * DT)
        assert link.state().x[model.PZ] == pytest.approx(z_true)


def test_flying_state_sequence() -> None:
    link = FakeLink(VEHICLE, dt_s=DT, takeoff_height_m=1.0)
    link.connect()
    seen = [link.state().flying_state]
    link.flight.takeoff()
    forward = np.zeros(model.NU)
    forward[model.U_PITCH] = 0.1
    for i in range(60):
        if i >= 30:
            link.send_inputs(forward if i < 40 else np.zeros(model.NU))
        link.advance(DT)
        seen.append(link.state().flying_state)
    link.land(10.0)
    seen.append(link.state().flying_state)
    order = [s for i, s in enumerate(seen) if i == 0 or s != seen[i - 1]]
    assert order[:4] == ["landed", "takingoff", "hovering", "flying"]
    assert order[-1] == "landed"
    assert link.state().position[2] == pytest.approx(0.0)
    link.close()


def test_lockstep_takeoff_advances_simulated_time() -> None:
    with open_link("fake://?takeoff_height=5", VEHICLE, dt_s=DT) as link:
        t_wall = time.monotonic()
        link.takeoff(10.0)
        assert link.state().t == pytest.approx(5.0, abs=DT)  # 5 m at 1 m/s
        # simulated, not waited: well under the 5 s it would take in real time, even on a busy machine
        assert time.monotonic() - t_wall < 2.5
        with pytest.raises(LinkError, match="not confirmed"):
            link.land(0.5)
        assert link.state().flying_state == "landing"


def test_battery_drains_in_flight() -> None:
    with open_link("fake://", VEHICLE, dt_s=DT, x0=AIR) as link:
        assert link.state().battery_percent == 100
        link.advance(61.0)  # 4.07 % at 1 % per 15 s
        assert link.state().battery_percent == 96


def test_realtime_mode() -> None:
    link = open_link("fake://?realtime=1&takeoff_height=0.3", VEHICLE, dt_s=0.02)
    assert link.realtime
    with link:
        with pytest.raises(LinkError, match="lockstep"):
            link.advance(0.1)  # type: ignore[attr-defined]
        t0 = time.monotonic()
        link.takeoff(5.0)
        assert time.monotonic() - t0 > 0.2  # 0.3 m at 1 m/s, in real time: a slow machine only makes it longer
        t1, w1 = link.state().t, time.monotonic()
        link.wait(0.2)
        advanced, waited = link.state().t - t1, time.monotonic() - w1
        # simulated time follows the clock: it moves, and never ahead of the wall time that passed
        assert 0.0 < advanced <= waited + 0.02, (advanced, waited)
        link.land(5.0)
        assert link.state().flying_state == "landed"


def test_flight_sim_gimbal_saturates_and_landed_drone_stays_put() -> None:
    fs = FlightSim(model.hover_state((0, 0, 0)), VEHICLE)
    u = np.array([1.0, 0.2, 0.2, 1.0, 1.0, 1.0])
    for _ in range(100):
        fs.step(u, DT)
    x = fs.state
    assert np.allclose(x[: model.PZ + 1], 0.0)
    assert x[model.TILT] == pytest.approx(VEHICLE.gimbal_tilt_max)
    assert x[model.PAN] == pytest.approx(VEHICLE.gimbal_pan_max)
    assert not fs.land() and not fs.emergency()
