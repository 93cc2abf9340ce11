"""The independent physics (rotorpy with a Bebop-like autopilot): step responses, signs against the ideal twin, wind, links."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from bebop_bridge.link import LinkUriError, open_link
from bebop_bridge.plant import Mismatch, PlantSpec, make_plant
from bebop_bridge.rotor import Autopilot, euler_to_quat, quat_to_euler
from protocol.shot import Vehicle
from vehicle import model

DT = 0.05
V = Vehicle()


def fly(plant: str, u_of_t, seconds: float, *, x0=None, **spec):
    drone = make_plant(PlantSpec(plant, **spec), model.hover_state((0.0, 0.0, 3.0)) if x0 is None else x0, V)
    states = [drone.state]
    for k in range(round(seconds / DT)):
        drone.apply(u_of_t(k * DT), DT)
        states.append(drone.state)
    return np.array(states)


def step(channel: int, value: float, until: float = math.inf):
    def u(t):
        out = np.zeros(model.NU)
        if t < until:
            out[channel] = value
        return out
    return u


def test_euler_angles_round_trip_through_the_quaternion():
    for yaw, pitch, roll in [(0.3, 0.1, -0.2), (-2.5, -0.15, 0.05), (3.0, 0.0, 0.2)]:
        assert np.allclose(quat_to_euler(euler_to_quat(yaw, pitch, roll)), (yaw, pitch, roll), atol=1e-12)


@pytest.mark.parametrize("channel, index", [(model.U_ROLL, model.ROLL), (model.U_PITCH, model.PITCH)])
def test_a_tilt_command_settles_on_its_target_like_a_first_order_lag(channel, index):
    target = 0.15
    x = fly("rotorpy", step(channel, target), 1.5)
    angle = x[:, index]
    t63 = DT * int(np.argmax(angle >= 0.632 * target))
    assert 0.1 <= t63 <= 0.45, t63                      # a Bebop answers a tilt in about a quarter of a second
    assert abs(angle[-1] - target) < 0.05 * target      # and holds the commanded angle (the firmware's, gain 1)
    assert angle.max() < 1.15 * target                  # without a large overshoot


def test_a_tilt_beyond_the_firmware_limit_is_clipped():
    x = fly("rotorpy", step(model.U_PITCH, 5.0), 1.5)   # far beyond max_tilt (the input bound clips first)
    assert x[-1, model.PITCH] <= V.max_tilt * 1.02


def test_vertical_speed_and_yaw_rate_follow_their_commands():
    x = fly("rotorpy", step(model.U_VZ, 0.8), 2.0)
    vz = np.diff(x[:, model.PZ]) / DT
    assert abs(vz[-10:].mean() - 0.8) < 0.04
    assert abs(x[-1, model.PX]) < 0.05 and abs(x[-1, model.PY]) < 0.05   # climbing straight up
    x = fly("rotorpy", step(model.U_YAW_RATE, 0.5), 2.0)
    rate = np.diff(x[:, model.YAW]) / DT
    assert abs(rate[-10:].mean() - 0.5) < 0.03
    x = fly("rotorpy", step(model.U_YAW_RATE, 1.0), 8.0)   # past +pi: the yaw stays continuous
    assert x[-1, model.YAW] > 7.0 and np.all(np.abs(np.diff(x[:, model.YAW])) < 0.2)


def test_the_gimbal_is_a_rate_limited_actuator():
    x = fly("rotorpy", step(model.U_PAN_RATE, 0.3), 1.0)
    rate = np.diff(x[:, model.PAN]) / DT
    assert abs(rate[-5:].mean() - 0.3) < 0.02 and rate[0] < 0.3          # it lags, then follows
    x = fly("rotorpy", step(model.U_TILT_RATE, -10.0), 3.0)                # beyond the rate limit, into the end stop
    rate = np.diff(x[:, model.TILT]) / DT
    assert rate.min() >= -V.max_gimbal_rate * 1.01
    assert x[-1, model.TILT] == pytest.approx(V.gimbal_tilt_min)


@pytest.mark.parametrize("channel, value, index", [
    (model.U_PITCH, 0.12, model.PX), (model.U_PITCH, -0.12, model.PX),
    (model.U_ROLL, 0.12, model.PY), (model.U_ROLL, -0.12, model.PY),
    (model.U_VZ, 0.5, model.PZ), (model.U_YAW_RATE, 0.4, model.YAW),
    (model.U_TILT_RATE, -0.3, model.TILT), (model.U_PAN_RATE, 0.3, model.PAN),
])
def test_every_input_moves_rotorpy_the_way_it_moves_the_ideal_twin(channel, value, index):
    x0 = model.hover_state((0.0, 0.0, 3.0), yaw=0.7)    # a yawed drone: the body and world frames differ
    ideal = fly("ideal", step(channel, value, until=1.0), 2.0, x0=x0)
    rotor = fly("rotorpy", step(channel, value, until=1.0), 2.0, x0=x0)
    d_ideal = ideal[-1] - ideal[0]
    d_rotor = rotor[-1] - rotor[0]
    assert np.sign(d_rotor[index]) == np.sign(d_ideal[index]) != 0
    assert 0.5 < d_rotor[index] / d_ideal[index] < 1.5
    if index in (model.PX, model.PY):   # the same direction in the plane, not only the same sign on one axis
        a, b = d_ideal[model.PX:model.PY + 1], d_rotor[model.PX:model.PY + 1]
        assert a @ b / (np.linalg.norm(a) * np.linalg.norm(b)) > 0.98


def test_it_hovers_in_calm_air_and_drifts_downwind_in_a_wind():
    calm = fly("rotorpy", step(model.U_VZ, 0.0), 4.0)
    assert np.abs(calm[-1, :3] - calm[0, :3]).max() < 0.02
    windy = fly("rotorpy", step(model.U_VZ, 0.0), 4.0, wind_mps=3.0, wind_dir_deg=90.0)   # blowing towards +y
    drift = windy[-1, :3] - windy[0, :3]
    assert drift[1] > 0.3 and abs(drift[0]) < 0.2 * drift[1]


def test_gusts_are_seeded_and_differ_from_the_mean_wind():
    a = fly("rotorpy", step(model.U_VZ, 0.0), 3.0, wind_mps=3.0, gusts=True)
    b = fly("rotorpy", step(model.U_VZ, 0.0), 3.0, wind_mps=3.0, gusts=True)
    c = fly("rotorpy", step(model.U_VZ, 0.0), 3.0, wind_mps=3.0)
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 0.01


def test_a_fake_link_flies_rotorpy_when_its_uri_says_so():
    link = open_link("fake://?plant=rotorpy&wind=2&gusts=1&lag=1.5", V, dt_s=DT, x0=model.hover_state((0, 0, 2.0)))
    assert link.plant == PlantSpec("rotorpy", wind_mps=2.0, gusts=True, lag=1.5)
    link.connect()
    try:
        link.send_inputs(np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]))
        link.advance(1.0)
        assert link.true_state()[model.PX] > 0.1 and link.state().flying_state == "flying"
        link.land(timeout_s=10.0)
        assert link.state().flying_state == "landed" and link.true_state()[model.PZ] == 0.0
        link.takeoff(timeout_s=10.0)
        assert link.state().flying_state == "hovering" and link.true_state()[model.PZ] > 0.95
    finally:
        link.close()


@pytest.mark.parametrize("uri, words", [
    ("fake://?plant=jsbsim", "plant=jsbsim"),
    ("fake://?plant=rotorpy&wind=-1", "wind"),
    ("fake://?plant=rotorpy&wind=99", "wind"),
    ("fake://?wind=3", "rotorpy"),               # the ideal twin has no wind
    ("fake://?plant=rotorpy&lag=0", "lag"),
])
def test_a_plant_the_link_cannot_fly_is_refused_with_the_reason(uri, words):
    with pytest.raises(LinkUriError, match=words):
        open_link(uri, V, dt_s=DT)


def test_the_autopilot_is_pure_and_clips_to_the_firmware_limits():
    ap = Autopilot(V)
    thrust, q = ap.command(np.array([5.0, 0.0, 0.0, 9.0, 0.0, 0.0]), roll=0.0, pitch=0.0, vz=0.0, h=0.01)
    assert thrust <= 0.5 * 9.81 * 2.0 + 1e-9                     # at most twice the weight
    assert ap.yaw_ref == pytest.approx(V.max_yaw_rate * 0.01)     # the yaw rate clipped to the limit
    assert np.linalg.norm(q) == pytest.approx(1.0)


def test_mismatch_says_what_flew_it_and_round_trips_through_a_link_uri():
    m = Mismatch(PlantSpec("rotorpy", wind_mps=3.0, gusts=True), noise=0.02, latency_ms=40.0)
    got = m.metrics()
    assert got["name"] == "rotorpy" and got["version"] and got["version"] != "not installed"
    assert (got["wind_mps"], got["gusts"], got["noise"], got["latency_ms"]) == (3.0, True, 0.02, 40.0)
    link = open_link("fake://?" + m.link_query(), V, dt_s=DT)
    assert link.plant == m.plant and link.latency_s == pytest.approx(0.04)
    assert Mismatch().metrics() == {"name": "ideal", "noise": 0.0, "latency_ms": 0.0}
    with pytest.raises(ValueError, match="latency"):
        Mismatch(latency_ms=-5)
    # an assumed latency is said in the report; a wrong one refused
    assert Mismatch(latency_ms=100.0, assume_latency_ms=150.0).metrics()["assume_latency_ms"] == 150.0
    assert Mismatch(assume_latency_ms=50.0).assume_latency_s == pytest.approx(0.05)
    for bad in (-1.0, float("nan"), 5000.0):
        with pytest.raises(ValueError, match="assumed latency"):
            Mismatch(assume_latency_ms=bad)


@pytest.mark.slow
def test_a_shot_flown_by_rotorpy_in_wind_stays_safe_and_reports_its_plant(tmp_path):
    out = tmp_path / "report"
    r = subprocess.run([sys.executable, "-m", "studio.cli", "sim", "demo", "--out", str(out), "--plant", "rotorpy",
                        "--wind", "3", "--gusts", "--noise", "0.01", "--latency-ms", "50"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"]["name"] == "rotorpy" and m["plant"]["wind_mps"] == 3.0 and m["plant"]["gusts"] is True
    assert m["plant"]["noise"] == 0.01 and m["plant"]["latency_ms"] == 50.0
    # the agents measured the latency from their state's time stamps, and sized a margin from their tracking
    for d in m["drones"]:
        assert 40.0 <= m["latency_ms"][d]["median"] <= 60.0
        assert 0.0 < m["margin_m"][d]["max"] <= 0.3
        # ... and a tube that grows over the horizon (plans on another physics miss by more at their later stages)
        assert 2 * m["margin_m"][d]["median"] < m["margin_m"][d]["horizon_median"] <= m["margin_m"][d]["horizon_max"] <= 0.3
    s = m["safety"]
    assert s["min_subject_clearance"] >= 1.0 and s["min_drone_separation_m"] >= 0.8
    assert s["state_bound_violations"] == 0


@pytest.mark.parametrize("flags, words", [
    (["--wind", "3"], "rotorpy"),
    (["--plant", "rotorpy", "--wind", "nan"], "--wind"),
    (["--plant", "rotorpy", "--latency-ms", "5000"], "latency"),
])
def test_a_wrong_plant_flag_is_one_line_and_exit_2(tmp_path, flags, words):
    r = subprocess.run([sys.executable, "-m", "studio.cli", "sim", "demo", "--out", str(tmp_path / "o"), *flags],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert words in r.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "o").exists()


def test_identification_finds_the_ideal_twins_own_parameters_again():
    from studio.evaluation.identify import identify

    fits, flight = identify(Mismatch(), seconds=20.0, seed=3)
    got = {f.name: f.value for f in fits}
    for name in ("tau_roll", "tau_pitch", "gain_roll", "gain_pitch"):
        assert got[name] == pytest.approx(getattr(V, name), rel=1e-3), name
    for name in ("drag_x", "drag_y"):       # the drag fit differentiates sampled velocities: within a few percent
        assert got[name] == pytest.approx(getattr(V, name), rel=0.03), name
    assert np.abs(flight["measured"][:, model.PZ] - 6.0).max() < 3.0   # the excitation keeps the drone near its start


@pytest.mark.slow
def test_identify_on_rotorpy_fits_a_lag_and_writes_a_vehicle_table_a_shot_takes(tmp_path):
    from protocol.shot import loads_shot

    out = tmp_path / "vehicle.toml"
    r = subprocess.run([sys.executable, "-m", "studio.cli", "identify", "--plant", "rotorpy", "--seconds", "20",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "tau_roll" in r.stdout and "fit R2" in r.stdout
    text = out.read_text()
    shot = loads_shot('name = "x"\n' + text + '[[drones]]\nname = "a"\nstart = [0, 0, 2]\nrail = [[0, 0, 2], [1, 0, 2]]\n'
                      '[[drones.framing]]\nsubject = "s"\n[[subjects]]\nname = "s"\npath = [[0, 3, 0, 1]]\n')
    assert 0.2 < shot.vehicle.tau_roll < 0.5 and 0.2 < shot.vehicle.tau_pitch < 0.5   # slower than the ideal twin
    assert 0.9 < shot.vehicle.gain_roll < 1.3 and 0.1 < shot.vehicle.drag_x < 0.5
    r2 = [float(line.split()[-1]) for line in r.stdout.splitlines() if line.strip().startswith(("tau_", "drag_"))]
    assert len(r2) == 4 and min(r2) > 0.9


def test_a_hovering_camera_holds_still_in_a_steady_wind_instead_of_drifting_downwind():
    """Offset-free: the input cost is on the input's distance from the lean that holds against the estimated push,
    so a camera free along its rail stops where the wind's first push left it (on the input itself it paid for the
    lean and kept drifting downwind: 2.2 m in 8 s in 5 m/s and still going at 0.19 m/s)."""
    import msgspec

    from agent.simulate import run_shot
    from protocol.shot import builtin_shot, load_shot

    shot = load_shot(builtin_shot("fig6-mutual-visibility"))
    shot = msgspec.structs.replace(shot, drones=[shot.drones[1]], duration=8.0)   # cam2 alone, framing a standing actor
    ends = {}
    for wind, pre_roll in ((0.0, 0.0), (5.0, 0.0), (5.0, 5.0)):
        m = Mismatch(PlantSpec("rotorpy", wind_mps=wind), pre_roll_s=pre_roll)
        s = np.array(run_shot(shot, mismatch=m).drones[0].states)
        ends[wind, pre_roll] = (s[-1, :3], float(np.hypot(s[-20:, model.VX], s[-20:, model.VY]).mean()))
    calm = ends[0.0, 0.0][0]
    assert ends[5.0, 0.0][1] < 0.05                                 # still, not drifting
    assert np.linalg.norm(ends[5.0, 0.0][0] - calm) < 1.5           # where the first push left it, near its calm place
    # hovering in the wind before the shot (--pre-roll), the estimate had the push at the start: 0.5 m off, not 1.1
    assert np.linalg.norm(ends[5.0, 5.0][0] - calm) < 0.8 and ends[5.0, 5.0][1] < 0.05
