"""The hover before action: the hold's input (agent.hold) and the pre-roll that flies it (DroneLoop.pre_roll)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from agent.hold import PRE_ROLL_S, hold_input
from agent.mpcc.problem import hover_trim
from bebop_bridge.plant import Mismatch, PlantSpec
from protocol.shot import builtin_shot, load_shot
from vehicle import dynamics, model

SHOT = load_shot(builtin_shot("fig4-crossing"))
VEHICLE = SHOT.vehicle
MP = model.model_params(VEHICLE)


def test_the_hold_is_nothing_at_rest_and_the_planners_trim_against_a_push():
    x = model.hover_state([1.0, -2.0, 3.0], yaw=0.7)
    u = hold_input(x, np.zeros(model.NDIST), [1.0, -2.0, 3.0], 0.7, MP, VEHICLE)
    assert np.array_equal(u, np.zeros(model.NU))        # exactly: on the planner's own twin a hold changes nothing
    d = np.array([0.9, -0.4, 0.1])
    u = hold_input(x, d, [1.0, -2.0, 3.0], 0.7, MP, VEHICLE)
    trim = [float(v) for v in hover_trim(0.7, MP, d)]
    assert u[model.U_ROLL] == pytest.approx(trim[model.U_ROLL], abs=1e-12)
    assert u[model.U_PITCH] == pytest.approx(trim[model.U_PITCH], abs=1e-12)
    assert u[model.U_VZ] == pytest.approx(trim[model.U_VZ], abs=1e-12)
    assert u[model.U_YAW_RATE] == 0.0 and u[model.U_TILT_RATE] == 0.0 and u[model.U_PAN_RATE] == 0.0


@pytest.mark.parametrize("yaw", [0.0, 2.5])
def test_the_hold_brings_a_drone_to_rest_on_its_point_against_a_steady_push_within_its_limits(yaw):
    goal = np.array([0.0, 0.0, 2.0])
    x = model.hover_state([1.2, -0.8, 2.6], yaw=yaw + 0.6)
    d = np.array([-1.1, 0.7, 0.2])   # about 5 m/s of wind on a Bebop's drag, and a climb bias
    lb, ub = model.input_bounds(VEHICLE)
    for _ in range(int(10.0 / SHOT.dt)):
        u = hold_input(x, d, goal, yaw, MP, VEHICLE)
        assert np.all(u >= lb - 1e-12) and np.all(u <= ub + 1e-12)
        assert math.hypot(u[model.U_ROLL], u[model.U_PITCH]) <= VEHICLE.max_tilt + 1e-12
        x = dynamics.step(x, u, MP, SHOT.dt, d)
    assert np.linalg.norm(x[:3] - goal) < 0.01
    assert math.hypot(x[model.VX], x[model.VY]) < 0.01
    assert abs(math.remainder(x[model.YAW] - yaw, math.tau)) < 0.01


def test_the_pre_roll_changes_nothing_on_the_planners_own_twin_but_rounding():
    from agent.simulate import run_shot

    shot = msgspec.structs.replace(SHOT, duration=1.0)
    a = run_shot(shot)
    b = run_shot(shot, mismatch=Mismatch(pre_roll_s=PRE_ROLL_S))
    for da, db in zip(a.drones, b.drones, strict=True):
        assert np.allclose(np.array(da.states), np.array(db.states), rtol=0.0, atol=1e-9)   # rounding only


def test_in_a_steady_wind_the_pre_roll_finds_the_push_before_the_shot_and_holds_the_drone_at_its_start():
    from agent.step import DroneLoop
    from bebop_bridge.fake import FakeLink

    d = SHOT.drones[0]
    out = {}
    for wind in (0.0, 5.0):
        link = FakeLink(VEHICLE, dt_s=SHOT.dt, x0=model.hover_state(d.start, d.yaw, d.gimbal_tilt),
                        plant=PlantSpec("rotorpy", wind_mps=wind))
        link.connect()
        try:
            loop = DroneLoop(SHOT, d.name, link)
            assert loop.pre_roll(PRE_ROLL_S) == round(PRE_ROLL_S / SHOT.dt)
            out[wind] = (loop.brain.filter.d.copy(), np.asarray(link.true_state()))
        finally:
            link.close()
    push_calm, push = out[0.0][0], out[5.0][0]
    assert abs(push_calm[0]) < 0.1 and push[0] > 0.5              # the wind blows towards +x: found, and only there
    assert abs(push[1]) < 0.2
    x = out[5.0][1]
    assert np.linalg.norm(x[:3] - np.asarray(d.start)) < 0.3      # held near its start, not blown downwind
    assert math.hypot(x[model.VX], x[model.VY]) < 0.1


def test_a_real_time_link_is_not_pre_rolled():
    from agent.step import DroneLoop
    from bebop_bridge.fake import FakeLink

    d = SHOT.drones[0]
    link = FakeLink(VEHICLE, dt_s=SHOT.dt, x0=model.hover_state(d.start, d.yaw), realtime=True)
    link.connect()
    try:
        assert DroneLoop(SHOT, d.name, link).pre_roll(PRE_ROLL_S) == 0
    finally:
        link.close()



def test_the_pre_roll_is_a_checked_condition_of_sim_and_eval_and_said_in_the_metrics():
    import argparse

    from bebop_bridge import plant as plant_args

    assert Mismatch().metrics().get("pre_roll_s") is None
    assert Mismatch(pre_roll_s=5.0).metrics()["pre_roll_s"] == 5.0
    for bad in (-1.0, float("nan"), 31.0):
        with pytest.raises(ValueError, match="pre-roll"):
            Mismatch(pre_roll_s=bad)
    p = argparse.ArgumentParser()
    plant_args.add_arguments(p, pre_roll=True)
    assert plant_args.from_args(p.parse_args(["--pre-roll", "4"])).pre_roll_s == 4.0
    q = argparse.ArgumentParser()
    plant_args.add_arguments(q)   # the demo's real-time drones are in the air already: no such flag
    with pytest.raises(SystemExit):
        q.parse_args(["--pre-roll", "4"])
