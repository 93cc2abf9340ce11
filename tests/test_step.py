"""The closed-loop step (agent/step.py) over a real fake:// link, the edits it applies, and the report it makes of a turn."""

from __future__ import annotations

import numpy as np
import pytest

from agent import reporting
from agent.core import select_neighbours
from agent.step import DroneLoop
from bebop_bridge.link import open_link
from helpers import shipped
from protocol.messages import FramingCmd, LandCmd, RailCmd
from vehicle import model


@pytest.fixture(scope="module")
def shot():
    return shipped("demo")


def _loop(shot, name="cam1"):
    d = shot.drone(name)
    link = open_link("fake://", shot.vehicle, dt_s=shot.dt, x0=model.hover_state(d.start, d.yaw, d.gimbal_tilt))
    link.connect()
    return DroneLoop(shot, name, link)


def test_one_turn_observes_plans_flies_and_records_the_true_states(shot):
    lp = _loop(shot)
    seen = {s.name: s.position(0.0) for s in shot.subjects}
    obs = lp.observe(0, seen)
    x0 = lp.link.true_state()
    np.testing.assert_array_equal(obs.x_true, x0)
    plan = lp.finish(lp.prepare(0.0), select_neighbours("consensus", [d.name for d in shot.drones], "cam1", {}))
    assert plan.status == "ok" and np.all(np.isfinite(plan.u0))
    lp.fly(plan)
    setpoints, cost = lp.setpoints(), lp.cost(obs, plan)
    x1 = lp.advance(0)
    lp.predict(0)
    assert lp.filter_tick == 1 and lp.twin_tick == 1
    np.testing.assert_array_equal(x1, lp.link.true_state())   # the link flew the tick
    assert not np.allclose(x1, x0)                              # and the drone moved under the planned input
    rec = lp.record(obs, 0.0, plan, setpoints, x_next=x1, plan_ms=1.0, cost=cost)
    assert (rec.drone, rec.tick, rec.rail_version, rec.mocap_seen) == ("cam1", 0, 0, sorted(seen))
    np.testing.assert_array_equal(rec.u, plan.u0)
    np.testing.assert_array_equal(rec.x_next, x1)
    np.testing.assert_array_equal(rec.x_true, x0)
    assert cost >= 0.0 and rec.cost == cost and not rec.failed
    stats = reporting.stats_msg(shot, rec, obs, setpoints, {})
    assert stats.framing_px is not None and stats.min_subject_clearance > 1.0 and stats.min_drone_separation_m is None
    lp.link.close()


def test_edits_are_checked_then_applied_in_one_place(shot):
    lp = _loop(shot)
    subject = shot.subjects[0].name
    assert "unknown subject" in lp.apply(FramingCmd(drone="cam1", subject="nobody", request_id="r1"))
    assert "for drone 'cam2'" in lp.apply(LandCmd(drone="cam2", request_id="r2"))
    assert "at least 2 points" in lp.apply(RailCmd(drone="cam1", points=[(0.0, 0.0, 1.5)], request_id="r3"))
    assert "rail command sent to the land key" in lp.apply(RailCmd(drone="cam1", points=[(0, 0, 1), (1, 0, 1)],
                                                                   request_id="r4"), "land")
    assert lp.setpoints().rail_version == 0   # nothing refused changed anything
    new_rail = [(0.0, 0.0, 1.5), (2.0, 1.0, 1.6), (4.0, 0.0, 1.5)]
    assert lp.apply(RailCmd(drone="cam1", points=new_rail, request_id="r5")) is None
    assert lp.apply(FramingCmd(drone="cam1", subject=subject, screen=(0.3, 0.4), distance=3.0, request_id="r6")) is None
    sp = lp.setpoints()
    assert sp.rail_version == 1 and sp.rail == tuple(new_rail)
    assert {f.subject: (f.screen, f.distance_m) for f in sp.framing}[subject] == ((0.3, 0.4), 3.0)
    assert lp.apply(LandCmd(drone="cam1", request_id="r7")) is None and lp.planner.landing
    lp.link.close()


def test_ticks_without_a_turn_keep_the_filters_on_the_shot_clock(shot):
    lp = _loop(shot)
    seen = {s.name: s.position(0.0) for s in shot.subjects}
    lp.observe(0, seen)
    lp.predict(0)
    lp.observe(5, {})          # skipped for four ticks: predicted on to tick 5 first
    assert lp.filter_tick == 5
    lp.link.close()


def test_an_operators_rail_stays_in_the_flight_volume(shot):
    lp = _loop(shot)
    (x0, y0, _), (x1, y1, z1) = shot.flight_volume()
    far = RailCmd(drone="cam1", points=[(0.0, 0.0, 1.5), (x1 + 1000.0, 0.0, 1.5)], request_id="r1")
    assert "outside the shot's flight volume" in lp.apply(far)
    under = RailCmd(drone="cam1", points=[(0.0, 0.0, 1.5), (1.0, 0.0, -5.0)], request_id="r2")
    assert "outside" in lp.apply(under)
    many = RailCmd(drone="cam1", points=[(x0 + (x1 - x0) * k / 1500, 0.5 * (y0 + y1), 1.5) for k in range(1500)],
                   request_id="r3")
    assert "at most 1000 points" in lp.apply(many)
    assert lp.setpoints().rail_version == 0
    lp.link.close()


def _fly_ticks(lp, shot, ticks, start, shove=None, rng=None):
    """``ticks`` closed-loop turns from tick ``start``; ``shove`` (m): each tick the true drone is pushed that far in a
    random horizontal direction (a plant worse than the model: what it cannot predict)."""
    order = [d.name for d in shot.drones]
    margins = []
    for k in range(start, start + ticks):
        t = k * shot.dt
        lp.observe(k, {s.name: s.position(t) for s in shot.subjects})
        plan = lp.finish(lp.prepare(t), select_neighbours("consensus", order, lp.name, {}))
        lp.fly(plan)
        lp.advance(k)
        lp.predict(k)
        if shove:
            a = rng.uniform(0, 2 * np.pi)
            lp.link.flight.twin.x[model.PX:model.PY + 1] += shove * np.array([np.cos(a), np.sin(a)])
        margins.append(plan.margin_m)
    return margins


def test_the_margin_grows_with_a_worse_plant_and_shrinks_back(shot):
    """The collision margin is the measured tracking error's quantile: about nothing on the planner's own model,
    grown while the drone is pushed about, and back once the pushing stops; always within its bound."""
    from agent.delay import MAX_MARGIN_M

    lp = _loop(shot)
    rng = np.random.default_rng(7)
    calm = _fly_ticks(lp, shot, 40, 0)
    pushed = _fly_ticks(lp, shot, 100, 40, shove=0.1, rng=rng)
    after = _fly_ticks(lp, shot, 120, 140)
    assert max(calm[5:]) < 0.01
    assert pushed[-1] > 0.04 and max(pushed) <= MAX_MARGIN_M
    assert after[-1] < 0.01
    lp.link.close()


def test_subjects_are_predicted_over_their_measurements_age_to_the_plans_moments(shot):
    """An actor walking at constant velocity, measured 120 ms late: its predicted positions are where it will be at
    the plan's moments (this tick plus the input delay, then every dt), not where it was measured."""
    from agent.core import DroneBrain

    brain = DroneBrain(shot, "cam1", assume_latency_s=0.1)
    name = shot.subjects[0].name
    p0, v = np.array([1.0, -2.0, 1.0]), np.array([0.8, 0.3, 0.0])
    age = 0.12
    for k in range(60):
        t = k * shot.dt
        assert brain.observe_subject(name, p0 + v * (t - age), t - age)
    assert not brain.observe_subject(name, p0, t - age)           # not newer: refused
    t_plan = t + brain.input_delay_s
    pred = next(s for s in brain.subject_predictions(t_plan) if s.name == name)
    want = np.array([p0 + v * (t_plan + j * shot.dt) for j in range(shot.horizon + 1)])
    np.testing.assert_allclose(pred.positions, want, atol=0.02)


def test_the_input_delay_is_the_assumed_one_or_the_states_age_at_its_freshest(shot):
    """Reports at 5 Hz planned from at 20 Hz are 0-150 ms old though the link adds nothing: the input delay is their
    low quantile, not their median; an assumed latency is taken as it is."""
    from agent.core import DroneBrain

    brain = DroneBrain(shot, "cam1")
    x = model.hover_state(shot.drone("cam1").start)
    for k in range(80):
        t = k * shot.dt
        t_report = (k // 4) * 4 * shot.dt            # a report every 4 ticks
        brain.observe_self(x, t_report, age_s=t - t_report + 0.02)
    assert brain.input_delay_s == pytest.approx(0.02, abs=0.005)
    assert brain.latency_ms()["median"] > 40.0
    assert DroneBrain(shot, "cam1", assume_latency_s=0.15).input_delay_s == 0.15


def test_in_priority_a_later_drone_in_distress_is_planned_against_for_collision():
    """Priority coordination: a drone plans against the drones before it only, unless a later one cannot keep clear
    by itself (landing, or its near stages needing collision slack): then it makes room for it too, as in consensus,
    for the collision alone (no visibility term, the pass shared)."""
    from agent.core import DISTRESS_SLACK
    from agent.mpcc.planner import Plan

    def plan(name, status="ok", slack_near=0.0):
        return Plan(name, 0.0, np.zeros((3, model.NX)), np.zeros((2, model.NU)), np.zeros(3), 0.4, status,
                    slack_near=slack_near)

    order = ["cam1", "cam2", "cam3"]
    calm = {"cam1": plan("cam1"), "cam3": plan("cam3", slack_near=0.5 * DISTRESS_SLACK)}
    assert set(select_neighbours("priority", order, "cam2", calm)) == {"cam1"}
    for later in (plan("cam3", slack_near=3 * DISTRESS_SLACK), plan("cam3", status="landing"),
                  plan("cam3", slack_near=float("nan"))):
        nb = select_neighbours("priority", order, "cam2", {"cam1": plan("cam1"), "cam3": later})
        assert set(nb) == {"cam1", "cam3"}
        assert nb["cam3"].collide and not nb["cam3"].visibility and nb["cam3"].reciprocal
        assert not nb["cam1"].reciprocal   # the one before still does not yield to me
    # consensus and none are as they were
    busy = {"cam1": plan("cam1"), "cam3": plan("cam3", slack_near=1.0)}
    assert set(select_neighbours("consensus", order, "cam2", busy)) == {"cam1", "cam3"}
    assert select_neighbours("none", order, "cam2", busy) == {}
