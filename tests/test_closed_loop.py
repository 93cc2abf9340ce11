"""Closed-loop properties over randomised shots, and the paper's figures on the shipped shots.

Everything here is measured on the simulated twins' true states (``studio.measure.metrics``), never
on the planner's own predictions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from agent.simulate import run_shot
from helpers import shipped, shot_from_toml
from studio.measure.metrics import compute_metrics, contour_errors

coord = st.floats(-6.0, 6.0, allow_nan=False)


@st.composite
def random_shots(draw):
    """A short shot: one drone on a straight rail, one or two walking actors, maybe an obstacle."""
    a = np.array([draw(coord), draw(coord), draw(st.floats(1.5, 3.0))])
    heading = draw(st.floats(0, 2 * math.pi))
    length = draw(st.floats(3.0, 8.0))
    b = a + length * np.array([math.cos(heading), math.sin(heading), 0.0])
    subjects = []
    for i in range(draw(st.integers(1, 2))):
        p0 = np.array([draw(coord), draw(coord), 1.0])
        assume(np.linalg.norm(p0[:2] - a[:2]) > 3.0)
        walk = draw(st.floats(0, 2 * math.pi))
        speed = draw(st.floats(0.0, 0.8))
        p1 = p0 + 3.0 * speed * np.array([math.cos(walk), math.sin(walk), 0.0])
        radii = [draw(st.floats(0.4, 0.8)), draw(st.floats(0.4, 0.8)), draw(st.floats(0.8, 1.2))]
        subjects.append((f"s{i}", radii, p0, p1))
    obstacles = []
    if draw(st.booleans()):
        c = np.array([draw(coord), draw(coord), draw(st.floats(1.0, 3.0))])
        r = [draw(st.floats(0.3, 1.0)) for _ in range(3)]
        assume(np.linalg.norm((a - c) / r) > 2.0)
        assume(all(min(np.linalg.norm(s[2] - c), np.linalg.norm(s[3] - c)) > 3.0 for s in subjects))
        obstacles.append((c, r))
    yaw = math.atan2(*(subjects[0][2][:2] - a[:2])[::-1])

    def v(x):
        return [float(c) for c in x]

    lines = ['name = "random"', "duration = 3.0"]
    for name, radii, p0, p1 in subjects:
        lines += ["[[subjects]]", f'name = "{name}"', f"radii = {v(radii)}",
                  f"path = [[0.0, {v(p0)[0]}, {v(p0)[1]}, {v(p0)[2]}], [3.0, {v(p1)[0]}, {v(p1)[1]}, {v(p1)[2]}]]"]
    for c, r in obstacles:
        lines += ["[[obstacles]]", f"center = {v(c)}", f"radii = {v(r)}"]
    lines += ["[[drones]]", 'name = "cam"', f"start = {v(a)}", f"yaw = {float(yaw)}", f"rail = [{v(a)}, {v(b)}]",
              f"speed = {draw(st.sampled_from([0.0, 0.5, 1.0]))}",
              "[[drones.framing]]", 'subject = "s0"', f"distance = {draw(st.floats(3.0, 5.0))}"]
    return shot_from_toml("\n".join(lines))


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(shot=random_shots())
def test_random_shots_keep_clear_of_every_ellipsoid_and_inside_the_limits(shot):
    log = run_shot(shot)
    m = compute_metrics(shot, log)
    assert m["safety"]["min_subject_clearance"] >= 1.0
    if shot.obstacles:
        assert m["safety"]["min_obstacle_clearance"] >= 1.0
    assert m["safety"]["input_bound_violations"] == 0
    assert all(np.all(np.isfinite(u)) for d in log.drones for u in d.inputs)


@pytest.mark.slow
def test_fig6_mutual_visibility_keeps_the_other_camera_out_of_the_picture():
    on = compute_metrics(shot := shipped("fig6-mutual-visibility"), run_shot(shot))
    off = compute_metrics(shot := shipped("fig6-mutual-visibility", mutual_visibility=False), run_shot(shot))
    seen_on = on["visibility"]["other_drone_in_view_fraction"]
    seen_off = off["visibility"]["other_drone_in_view_fraction"]
    assert seen_off > 0.2                 # the shot really puts cam1 in cam2's picture
    assert seen_on < 0.1 * seen_off       # and the cost gets it out
    assert on["safety"]["min_drone_separation_m"] >= 0.8


@pytest.mark.slow
def test_fig4_consensus_shares_the_avoidance_better_than_priority():
    worst = {}
    for mode in ("consensus", "priority"):
        shot = shipped("fig4-crossing", coordination=mode)
        m = compute_metrics(shot, run_shot(shot))
        assert m["safety"]["min_drone_separation_m"] >= 0.8
        worst[mode] = max(r["contour_max_m"] for r in m["rails"].values())
    assert worst["consensus"] < worst["priority"]


def test_fig3_contour_error_returns_below_its_earlier_level_after_the_rail_is_replaced():
    shot = shipped("fig3-rail-warp")
    log = run_shot(shot)
    err = np.array(contour_errors(log.drones[0]))
    t = np.arange(1, len(err) + 1) * shot.dt
    at = shot.events[0].at
    before = err[(t > at - 2.0) & (t <= at)].max()
    after = t > at
    assert err[after].max() > 3 * before              # the new rail is far: the error jumps
    back = t[after & (err <= before)]
    assert back.size and back[0] - at < 3.0          # and comes back within a few seconds
    assert err[t > at + 4.0].max() <= before          # and stays there


HEAD_ON = """
name = "head-on"
duration = 14.0
[options]
mutual_visibility = false
coordination = "consensus"
[[subjects]]
name = "alice"
path = [[0.0, 0.0, 8.0, 1.0]]
[[drones]]
name = "a"
start = [-5.0, 0.0, 2.0]
yaw = 1.5707963
rail = [[-5.0, 0.0, 2.0], [5.0, 0.0, 2.0]]
speed = 1.0
[[drones.framing]]
subject = "alice"
distance = 8.0
[[drones]]
name = "b"
start = [5.0, 0.0, 2.0]
yaw = 1.5707963
rail = [[5.0, 0.0, 2.0], [-5.0, 0.0, 2.0]]
speed = 1.0
[[drones.framing]]
subject = "alice"
distance = 8.0
"""


def test_two_drones_head_on_on_one_rail_trade_places():
    # exactly symmetric: a mirror image through the y-z plane maps one drone onto the other
    shot = shot_from_toml(HEAD_ON)
    m = compute_metrics(shot, run_shot(shot))
    assert m["safety"]["min_drone_separation_m"] >= 0.8
    assert all(r["progress"] > 0.9 for r in m["rails"].values()), m["rails"]


ON_THE_RAIL = """
name = "in the way"
duration = 14.0
[[subjects]]
name = "alice"
path = [[0.0, 0.0, 8.0, 1.0]]
[[drones]]
name = "a"
start = [-5.0, 0.0, 2.0]
yaw = 1.5707963
rail = [[-5.0, 0.0, 2.0], [5.0, 0.0, 2.0]]
speed = 1.0
[[drones.framing]]
subject = "alice"
distance = 8.0
"""


def test_an_obstacle_on_the_rail_is_flown_round_not_stopped_at():
    shot = shot_from_toml(ON_THE_RAIL + "[[obstacles]]\ncenter = [0.0, 0.0, 2.0]\nradii = [0.8, 0.8, 0.8]\n")
    m = compute_metrics(shot, run_shot(shot))
    assert m["safety"]["min_obstacle_clearance"] >= 1.0
    assert m["rails"]["a"]["progress"] > 0.9


def test_an_actor_standing_on_the_rail_is_flown_round():
    shot = shot_from_toml(ON_THE_RAIL + '[[subjects]]\nname = "bob"\npath = [[0.0, 0.0, 0.0, 1.5]]\n')
    m = compute_metrics(shot, run_shot(shot))
    assert m["safety"]["min_subject_clearance"] >= 1.0
    assert m["rails"]["a"]["progress"] > 0.9


LANDING_IN_TRAFFIC = """
name = "landing in traffic"
duration = 12.0
[options]
mutual_visibility = false
coordination = "priority"          # the passer plans first and does not avoid the lander
[[subjects]]
name = "alice"
path = [[0.0, 0.0, 9.0, 1.0]]
[[drones]]
name = "passer"
start = [-5.0, 0.0, 2.0]
yaw = 1.5707963
rail = [[-5.0, 0.0, 2.0], [5.0, 0.0, 2.0]]
speed = 0.8
[[drones.framing]]
subject = "alice"
distance = 9.2
[[drones]]
name = "lander"
start = [0.0, 0.0, 3.2]
yaw = 1.5707963
rail = [[-1.0, 0.0, 3.2], [1.0, 0.0, 3.2]]
[[drones.framing]]
subject = "alice"
distance = 9.3
[[events]]
at = 4.5
drone = "lander"
land = true
"""


def test_a_drone_landing_in_traffic_keeps_clear_of_the_others_on_its_way_down():
    # the lander starts down just as the passer, 1.2 m below and not avoiding it, flies under it
    shot = shot_from_toml(LANDING_IN_TRAFFIC)
    log = run_shot(shot)
    m = compute_metrics(shot, log)
    assert m["safety"]["min_drone_separation_m"] >= 0.8
    lander = log.drone("lander")
    assert lander.states[-1][2] < 0.2                       # and it did land
    assert "landing" in lander.status


def test_what_the_solver_proposed_beyond_the_limits_is_reported_though_no_flown_input_shows_it(monkeypatch):
    """The planner refuses a solution whose first input is outside the vehicle's limits and flies a fallback, so
    ``input_bound_violations`` stays 0 by construction; ``solver_out_of_bounds`` counts those proposals (here a
    solver made to propose a roll of ten times the limit every third solve), through the trace message too."""
    import msgspec

    from agent.mpcc.planner import Planner
    from agent.mpcc.problem import NXA
    from protocol.runtime import TraceMsg, decode_ext, encode_ext
    from vehicle import model

    shot = msgspec.structs.replace(shipped("fig4-crossing"), duration=1.0)
    clean = compute_metrics(shot, run_shot(shot))["safety"]
    assert clean["solver_out_of_bounds"] == 0 and clean["input_bound_violations"] == 0
    real_solve = Planner._solve

    def proposing(self, *args, **kwargs):
        res, spent = real_solve(self, *args, **kwargs)
        if (self.solves + 1) % 3 == 0:   # the solve this tick's finish counts as its solves-th
            res.w[NXA + model.U_ROLL] = 10.0 * self.ubu[model.U_ROLL]   # stage 0's roll (w is stage by stage)
        return res, spent

    monkeypatch.setattr(Planner, "_solve", proposing)
    log = run_shot(shot)
    safety = compute_metrics(shot, log)["safety"]
    refused = sum(sum(d.out_of_bounds) for d in log.drones)
    assert safety["solver_out_of_bounds"] == refused >= 2 * (shot.ticks // 3) - 2
    assert safety["input_bound_violations"] == 0          # what flew stayed inside the limits
    assert all(s.startswith("fallback") for d in log.drones for s, o in zip(d.status, d.out_of_bounds) if o)
    # the record crosses the wire as it is: what the demo's report reads of it
    for d in log.drones[:1]:
        k = d.out_of_bounds.index(True)
        rec = TraceMsg(drone=d.name, tick=k, t=k * shot.dt, x_meas=[0.0] * model.NX, u=[0.0] * model.NU,
                       status=d.status[k], slack_max=0.0, solve_ms=1.0, plan_ms=1.0, cost=0.0, framing=[],
                       rail_version=0, rail=d.rails[0], out_of_bounds=True, failed=True)
        back = decode_ext(encode_ext(rec), TraceMsg)
        assert back == rec and back.out_of_bounds and back.solve_failed


@pytest.mark.slow
def test_two_drones_in_separate_groups_merge_before_they_meet_and_fly_as_in_one_order():
    """Parallel turns: fig4's two cameras without the visibility term start 10 m apart, beyond each other's reach
    (8 m), so they plan in two groups, not against each other; flying head-on they join one group before they can
    meet, and the shot is safe and framed as when every drone plans against every other (``sequential``)."""
    import msgspec

    from protocol.messages import PLAN_MARGIN_MAX_M
    from vehicle.reach import Reach, groups

    shot = shipped("fig4-crossing")
    shot = msgspec.structs.replace(shot, options=msgspec.structs.replace(shot.options, mutual_visibility=False))
    reach = Reach.for_shot(shot, margin_m=PLAN_MARGIN_MAX_M)
    radii = {d.name: d.radius for d in shot.drones}
    log = run_shot(shot)
    split = [len(groups(["cam1", "cam2"], {d.name: d.states[i][:3] for d in log.drones}, radii, reach))
             for i in range(len(log.times))]
    assert split[0] == 2 and 1 in split            # apart at the start, one group once within reach
    first = split.index(1)
    gap = min(math.dist(log.drones[0].states[i][:3], log.drones[1].states[i][:3]) for i in range(first + 1))
    assert gap > 7.0                               # they joined while still 7 m and more apart
    par, seq = compute_metrics(shot, log), compute_metrics(shot, run_shot(shot, sequential=True))
    assert par["safety"]["min_drone_separation_m"] >= 0.8 and seq["safety"]["min_drone_separation_m"] >= 0.8
    assert par["safety"]["min_drone_separation_m"] == pytest.approx(seq["safety"]["min_drone_separation_m"], abs=0.02)
    for cam in ("cam1", "cam2"):
        assert par["framing"][cam]["p90_px"] == pytest.approx(seq["framing"][cam]["p90_px"], abs=1.0)
