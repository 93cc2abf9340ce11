"""The MPCC against cases whose answer is known, and its safety nets (fallbacks, live edits)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.mpcc.planner import NEAR_STAGES, Planner, SubjectPrediction
from bebop_bridge.twin import SimulatedDrone
from helpers import shot_from_toml
from vehicle import camera, model
from vehicle.rail import Rail

# One drone 4 m south of a standing actor, at the actor's height, looking north at her, on a
# straight east-west rail through its own position.
HOVER_SHOT = """
name = "hover"
duration = 3.0
[[subjects]]
name = "alice"
path = [[0.0, 0.0, 0.0, 1.5]]
[[drones]]
name = "cam"
start = [0.0, -4.0, 1.5]
yaw = 1.5707963267948966
rail = [[-3.0, -4.0, 1.5], [3.0, -4.0, 1.5]]
[[drones.framing]]
subject = "alice"
distance = 4.0
"""


def predictions(shot, t=0.0):
    N, dt = shot.horizon, shot.dt
    return [SubjectPrediction(s.name, np.array([s.position(t + k * dt) for k in range(N + 1)]), s.radii)
            for s in shot.subjects]


def fly(shot, planner, x0, ticks):
    drone = SimulatedDrone(x0, shot.vehicle)
    plans = []
    for i in range(ticks):
        plan = planner.plan(i * shot.dt, drone.measure(), predictions(shot, i * shot.dt))
        plans.append(plan)
        drone.apply(plan.u0, shot.dt)
    return drone, plans


def test_hovering_drone_with_its_subject_framed_stays_put():
    shot = shot_from_toml(HOVER_SHOT)
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    planner = Planner.for_shot(shot, "cam")
    drone, plans = fly(shot, planner, x0, 40)
    assert np.linalg.norm(drone.state[:3] - x0[:3]) < 0.05
    assert max(np.abs(p.u0).max() for p in plans) < 0.05
    err = camera.pixel_error(drone.state, (0.0, 0.0, 1.5), (0.5, 0.5), camera.intrinsics_of(shot.camera))
    assert err < 3.0
    assert all(p.status == "ok" for p in plans)


@pytest.mark.parametrize("side, sign", [(+1.0, +1.0), (-1.0, -1.0)])
def test_framing_gradient_turns_the_camera_toward_an_off_centre_subject(side, sign):
    # the actor stands 1.2 m to the left (side=+1) or right of the optical axis
    text = HOVER_SHOT.replace("path = [[0.0, 0.0, 0.0, 1.5]]", f"path = [[0.0, {-1.2 * side}, 0.0, 1.5]]")
    shot = shot_from_toml(text)
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    planner = Planner.for_shot(shot, "cam")
    plan = planner.plan(0.0, x0, predictions(shot))
    heading_rate = plan.u0[model.U_YAW_RATE] + plan.u0[model.U_PAN_RATE]
    assert sign * heading_rate > 0.05   # counter-clockwise (left) is positive
    # and over the horizon the subject's projection moves towards the desired pixel
    K = camera.intrinsics_of(shot.camera)
    subject = shot.subjects[0].position(0.0)
    first = camera.pixel_error(plan.states[0], subject, (0.5, 0.5), K)
    last = camera.pixel_error(plan.states[-1], subject, (0.5, 0.5), K)
    assert last < 0.25 * first


def test_subject_below_the_axis_tilts_the_camera_down():
    text = HOVER_SHOT.replace("path = [[0.0, 0.0, 0.0, 1.5]]", "path = [[0.0, 0.0, 0.0, 0.3]]")
    shot = shot_from_toml(text)
    planner = Planner.for_shot(shot, "cam")
    plan = planner.plan(0.0, model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2), predictions(shot))
    assert plan.u0[model.U_TILT_RATE] < -0.05


rails = st.lists(st.tuples(*[st.floats(-10, 10, allow_nan=False)] * 3), min_size=2, max_size=6)


@settings(max_examples=60, deadline=None)
@given(points=rails, fraction=st.floats(0.0, 1.0))
def test_rail_projection_of_a_point_on_the_rail_is_that_point(points, fraction):
    try:
        rail = Rail(points)
    except ValueError:
        return  # fewer than two distinct points
    if rail.length_m < 0.5:
        return
    pts = np.asarray(points, dtype=float)
    seg = np.diff(pts, axis=0)
    seg = seg[np.linalg.norm(seg, axis=1) > 1e-9]
    cos = np.sum(seg[1:] * seg[:-1], axis=1) / (np.linalg.norm(seg[1:], axis=1) * np.linalg.norm(seg[:-1], axis=1))
    if np.any(cos < -0.5):
        # a hairpin (the rail turns back by more than 120 degrees): near its tip the rail passes
        # within millimetres of itself and the nearest point is ambiguous to about a centimetre
        return
    theta = fraction * rail.length_m
    p = rail.position(theta)
    back = rail.project(p)
    assert np.linalg.norm(rail.position(back) - p) < 1e-3
    assert rail.distance(p) < 1e-3


def test_rail_is_arc_length_parametrised_and_through_its_points():
    pts = [[-4.0, 0.0, 2.0], [0.0, -4.0, 2.5], [4.0, 0.0, 2.0]]
    rail = Rail(pts)
    th = np.linspace(0, rail.length_m, 50)
    speed = np.linalg.norm(rail._d1(th), axis=1)
    assert np.allclose(speed, 1.0, atol=1e-3)
    assert np.allclose(rail.position(0.0), pts[0], atol=1e-9)
    assert np.allclose(rail.position(rail.length_m), pts[-1], atol=1e-6)
    assert rail.distance(pts[1]) < 0.02


def test_replacing_the_rail_keeps_the_solver_and_the_warm_start():
    shot = shot_from_toml(HOVER_SHOT)
    planner = Planner.for_shot(shot, "cam")
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    planner.plan(0.0, x0, predictions(shot))
    solver = planner.solver
    planner.set_rail([[-3.0, -5.0, 2.0], [3.0, -5.0, 2.0]])
    plan = planner.plan(0.05, x0, predictions(shot))
    assert planner.solver is solver and plan.status == "ok"
    assert planner.rail_version == 1
    # the new rail is 1 m further south and 0.5 m up: the plan heads there
    assert plan.states[-1, model.PY] < -4.05 and plan.states[-1, model.PZ] > 1.55


def test_solver_failure_falls_back_to_the_shifted_plan_then_to_hover():
    shot = shot_from_toml(HOVER_SHOT)
    planner = Planner.for_shot(shot, "cam")
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    good = planner.plan(0.0, x0, predictions(shot))
    assert good.status == "ok"
    broken = predictions(shot)
    broken[0].positions[:] = np.nan        # a NaN reaches the problem: the solve must fail
    shifted = planner.plan(0.05, x0, broken)
    assert shifted.status == "fallback-shift"
    np.testing.assert_allclose(shifted.u0, good.inputs[1])
    statuses = [planner.plan(0.05 * k, x0, broken).status for k in range(2, 30)]
    assert statuses[-1] == "fallback-hover"
    assert planner.failures == 29
    for k in range(1, 30):
        plan = planner.plan(0.05 * k, x0, broken)
        lb, ub = model.input_bounds(shot.vehicle)
        assert np.all(np.isfinite(plan.u0)) and np.all(plan.u0 >= lb) and np.all(plan.u0 <= ub)
    # and it recovers when the data are good again
    assert planner.plan(2.0, x0, predictions(shot)).status == "ok"


def test_non_finite_measurement_never_reaches_the_inputs():
    shot = shot_from_toml(HOVER_SHOT)
    planner = Planner.for_shot(shot, "cam")
    x = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    x[0] = np.nan
    plan = planner.plan(0.0, x, predictions(shot))
    assert plan.status == "fallback-hover" and np.all(plan.u0 == 0.0)


def test_landing_descends_and_stays_in_bounds():
    shot = shot_from_toml(HOVER_SHOT)
    planner = Planner.for_shot(shot, "cam")
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    planner.plan(0.0, x0, predictions(shot))
    planner.land()
    plan = planner.plan(0.05, x0, predictions(shot))
    assert plan.status == "landing" and plan.u0[model.U_VZ] < 0


def test_a_landing_whose_qp_does_not_converge_goes_straight_down_and_says_so():
    """A descending drone whose QP stops short (HPIPM's max-iterations) flies straight down, and its plan records the
    QP as not converged (it used to say converged: a landing's failures were missing from ``qp_not_converged``)."""
    from agent.mpcc.solver import SolveResult

    class StoppedShort:
        def __init__(self, real):
            self.real = real

        def solve(self, w0, p, lbw, ubw, lbg, ubg):
            res = self.real.solve(w0, p, lbw, ubw, lbg, ubg)
            return SolveResult(res.w, True, "max-iterations", res.solve_s, False, 50)

    shot = shot_from_toml(HOVER_SHOT)
    planner = Planner.for_shot(shot, "cam")
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    planner.plan(0.0, x0, predictions(shot))
    planner.land()
    assert planner.plan(0.05, x0, predictions(shot)).qp_converged   # a landing planned as usual
    planner.solver = StoppedShort(planner.solver)
    plan = planner.plan(0.10, x0, predictions(shot))
    assert plan.status == "landing" and not plan.qp_converged
    assert plan.u0[model.U_VZ] == pytest.approx(-planner.descent_mps)


def test_framing_edit_moves_the_subject_on_screen():
    shot = shot_from_toml(HOVER_SHOT)
    planner = Planner.for_shot(shot, "cam")
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    planner.set_framing("alice", screen=(0.3, 0.5))
    drone, _ = fly(shot, planner, x0, 50)
    u, v, _ = camera.project(drone.state, (0.0, 0.0, 1.5), camera.intrinsics_of(shot.camera))
    assert abs(u - 0.3 * shot.camera.width) < 15 and abs(v - 0.5 * shot.camera.height) < 15
    with pytest.raises(KeyError):
        planner.set_framing("nobody", screen=(0.5, 0.5))


def test_detour_moves_reference_points_out_of_an_ellipsoid_and_leaves_the_others():
    from agent.mpcc.planner import detour

    x = np.linspace(-3, 3, 61)
    points = np.stack([x, np.zeros_like(x), np.full_like(x, 2.0)], axis=1)
    tangents = np.tile([1.0, 0.0, 0.0], (len(x), 1))
    centre = np.tile([0.0, 0.0, 2.0], (len(x), 1))
    radii = np.array([1.0, 0.5, 0.8])
    moved = detour(points, tangents, centre, radii, 1.2)
    q = np.linalg.norm((moved - centre) / radii, axis=1)
    assert np.all(q >= 1.2 - 1e-9)
    outside = np.linalg.norm((points - centre) / radii, axis=1) >= 1.2
    np.testing.assert_array_equal(moved[outside], points[outside])
    # a rail through the centre along +x goes round on its right (-y), at constant height
    assert np.all(moved[~outside, 1] < 0) and np.allclose(moved[:, 2], 2.0)
    np.testing.assert_allclose(moved[:, 0], points[:, 0])


def test_a_rail_through_a_tall_thin_pillar_goes_round_it_not_over_it():
    """The detour takes the short way out of an ellipsoid: a rail 0.8 m above the middle of a 4.2 m pillar (radius
    0.3 m) and 0.13 m off its axis is moved aside at its height, not over the pillar's top (in the ellipsoid's
    normalised coordinates the way out was up: 1.5 m)."""
    from agent.mpcc.planner import detour

    y = np.linspace(-2, 2, 81)
    points = np.stack([np.full_like(y, 0.13), y, np.full_like(y, 2.9)], axis=1)
    tangents = np.tile([0.0, -1.0, 0.0], (len(y), 1))
    centre = np.tile([0.0, 0.0, 2.1], (len(y), 1))
    radii = np.array([0.3, 0.3, 2.1])
    moved = detour(points, tangents, centre, radii, 1.2)
    assert np.all(np.linalg.norm((moved - centre) / radii, axis=1) >= 1.2 - 1e-9)
    shift = moved - points
    assert np.abs(shift).max() > 0.1                                      # some points were inside
    assert np.abs(shift[:, 2]).max() < 0.1 and np.all(shift[:, 0] >= 0)   # aside (the side it was on), not up
    assert np.linalg.norm(shift, axis=1).max() < 0.5
    np.testing.assert_allclose(moved[:, 1], points[:, 1])                 # nothing moved along the rail


def test_repeated_solver_failures_land_the_drone():
    """The bridge's safety policy, applied by the drone's brain: after 5 failed solves in a row it lands."""
    from agent.core import DroneBrain
    from agent.mpcc.solver import SolveResult

    class BrokenSolver:  # a solver that reports failure, as HPIPM does on a numerical breakdown
        def __init__(self, real):
            self.real = real

        def solve(self, w0, p, lbw, ubw, lbg, ubg):
            return SolveResult(np.asarray(w0, dtype=float), False, "QP failed", 1e-4)

    shot = shot_from_toml(HOVER_SHOT)
    brain = DroneBrain(shot, "cam")
    brain.observe_subject("alice", (0.0, 0.0, 1.5))
    assert brain.plan(0.0, {}).status == "ok"
    brain.planner.solver = BrokenSolver(brain.planner.solver)
    statuses = [brain.plan(0.05 * k, {}).status for k in range(1, 8)]
    assert statuses[:5] == ["fallback-shift"] * 5
    assert statuses[-1] == "landing" and brain.planner.landing
    assert "solver failures" in brain.safety.reason


# --------------------------------------------------------------------------- prepared steps (the agent plans ahead)
def _crossing_step(shot, planners, t, states, plans):
    """One tick of both drones of the shot, each against the other's newest plan."""
    from agent.mpcc.planner import Neighbour

    out = {}
    for name, pl in planners.items():
        nb = {o: Neighbour(p, collide=True, visibility=True) for o, p in plans.items() if o != name}
        out[name] = pl(name, t, states[name], nb)
    return out


def test_prepare_then_finish_is_exactly_plan():
    """What the agent does (everything but the others' plans while they plan, then the rest) gives plan()'s bits."""
    from helpers import shipped

    shot = shipped("fig4-crossing")
    names = [d.name for d in shot.drones]
    whole = {n: Planner.for_shot(shot, n) for n in names}
    split = {n: Planner.for_shot(shot, n, solver=whole[n].solver) for n in names}
    states = {d.name: model.hover_state(d.start, d.yaw, d.gimbal_tilt) for d in shot.drones}
    plans_a, plans_b = {}, {}
    for k in range(6):
        t = k * shot.dt
        subj = predictions(shot, t)
        plans_a = _crossing_step(shot, {n: (lambda n, t, x, nb, subj=subj: whole[n].plan(t, x, subj, nb)) for n in names},
                                 t, states, plans_a)
        plans_b = _crossing_step(shot, {n: (lambda n, t, x, nb, subj=subj: split[n].finish(split[n].prepare(t, x, subj), nb))
                                        for n in names}, t, states, plans_b)
        for n in names:
            assert plans_a[n].status == plans_b[n].status == "ok"
            assert np.array_equal(plans_a[n].states, plans_b[n].states)
            assert np.array_equal(plans_a[n].inputs, plans_b[n].inputs)
            states[n] = plans_a[n].states[1]


def test_an_operator_edit_between_prepare_and_finish_is_not_lost():
    shot = shot_from_toml(HOVER_SHOT)
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    a, b = Planner.for_shot(shot, "cam"), None
    b = Planner.for_shot(shot, "cam", solver=a.solver)
    for p in (a, b):
        p.plan(0.0, x0, predictions(shot))
    new_rail = [[-3.0, -5.0, 2.0], [3.0, -5.0, 2.0]]
    a.set_rail(new_rail)
    direct = a.plan(0.05, x0, predictions(shot, 0.05))
    prep = b.prepare(0.05, x0, predictions(shot, 0.05))
    b.set_rail(new_rail)  # the operator's command lands while the drone waits for its turn
    late = b.finish(prep, {})
    assert np.array_equal(direct.states, late.states)
    assert late.states[-1, model.PY] < -4.05  # heading for the new rail


def test_a_plan_a_few_ticks_old_is_moved_on_and_an_older_one_restarts_cold():
    """A drone skipped for a tick or two in real time keeps its warm start (moved on), not a cold restart."""
    from agent.mpcc.planner import MAX_WARM_SHIFT

    shot = shot_from_toml(HOVER_SHOT)
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    p = Planner.for_shot(shot, "cam")
    p.plan(0.0, x0, predictions(shot))
    assert not p.prepare(0.05, x0, predictions(shot)).first
    late = p.prepare(MAX_WARM_SHIFT * shot.dt, x0, predictions(shot))
    assert not late.first
    np.testing.assert_allclose(p._stage_view(late.w)["x"][1:-MAX_WARM_SHIFT, model.PX],
                               p.prev.states[MAX_WARM_SHIFT + 1:, model.PX], atol=1e-12)
    assert p.prepare((MAX_WARM_SHIFT + 1) * shot.dt, x0, predictions(shot)).first
    plan = p.finish(late, {})
    assert plan.status == "ok"


def test_a_drone_at_its_speed_limit_and_still_tilted_is_planned_not_dropped(monkeypatch):
    """A plant that is not the model (or a gust) can leave the drone at its speed limit with its tilt still
    accelerating it: no plan keeps the next stages under the limit, so the planner solves once more with the
    limit lifted for the stages within its attitude lag, instead of falling back (and landing after five)."""
    from agent.mpcc import planner as planner_module

    shot = shot_from_toml(HOVER_SHOT)
    x = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    v = shot.vehicle
    x[model.VY] = v.max_speed                              # flying north (its nose) at the limit
    x[model.PITCH] = v.gain_pitch * v.max_tilt             # nose down: still accelerating north
    planner = Planner.for_shot(shot, "cam")
    plan = planner.plan(0.0, x, predictions(shot))
    assert plan.status == "ok" and planner.recovered == 1 and planner.failures == 0
    assert plan.u0[model.U_PITCH] < 0                       # braking
    speeds = np.hypot(plan.states[:, model.VX], plan.states[:, model.VY])
    assert np.all(speeds[planner._lag_stages() + 1:] <= v.max_speed * (1 + 1e-3))   # within the limit after the lag
    monkeypatch.setattr(planner_module, "RECOVER_SPEED_FRACTION", np.inf)       # without the recovery: a fallback
    fresh = Planner.for_shot(shot, "cam")
    assert fresh.plan(0.0, x, predictions(shot)).status != "ok" and fresh.failures == 1


def test_a_drone_pushed_well_past_its_speed_limit_is_given_the_time_to_brake():
    """A drone a gust has pushed 40 % past its speed limit (both horizontal components at the limit) cannot be back
    under it within its attitude lag: the recovery solve lifts the limit for as long as braking at full tilt takes,
    and the drone plans, braking, instead of falling back. The speed row is quadratic, linearised at the guess: the
    first plan's guess (the drone coasting on) is far from the plan, whose tail can pass the limit a little where it
    turns away from the guess's direction; each later plan, its guess the plan before, holds it."""
    shot = shot_from_toml(HOVER_SHOT)
    v = shot.vehicle
    x = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    x[model.VX] = x[model.VY] = v.max_speed
    planner = Planner.for_shot(shot, "cam")
    relax = planner._relax_stages(x)
    assert relax > planner._lag_stages() + 3
    plan = planner.plan(0.0, x, predictions(shot))
    assert plan.status == "ok" and planner.recovered == 1 and planner.failures == 0
    speeds = np.hypot(plan.states[:, model.VX], plan.states[:, model.VY])
    assert speeds[relax] < speeds[0]                                    # braking
    drone = SimulatedDrone(x, v)
    for i in range(1, 4):
        drone.apply(plan.u0, shot.dt)
        x_m = drone.measure()
        relax = planner._relax_stages(x_m)
        plan = planner.plan(i * shot.dt, x_m, predictions(shot, i * shot.dt))
        assert plan.status == "ok" and planner.failures == 0
        speeds = np.hypot(plan.states[:, model.VX], plan.states[:, model.VY])
        assert speeds[relax] < speeds[0] and np.all(speeds[relax + 1:] <= v.max_speed * (1 + 1e-3))


# --------------------------------------------------------------------------- measured margins
def test_the_landing_slack_is_judged_against_the_shots_radii_not_the_measured_margins():
    """A drone 1.1 m from an actor whose keep-out is 1 m (times the weights' margin): with 0.3 m of measured
    tracking margin its plan needs collision slack, but against the actor's own radius it needs next to none.
    ``slack_near`` (what the safety policy lands on) is the slack the plan's positions need against the radius
    alone, computed here from the geometry."""
    text = HOVER_SHOT.replace('path = [[0.0, 0.0, 0.0, 1.5]]', 'path = [[0.0, 0.0, 0.0, 1.5]]\nradii = [1.0, 1.0, 1.0]')
    text = text.replace("start = [0.0, -4.0, 1.5]", "start = [0.0, -1.2, 1.5]")
    shot = shot_from_toml(text)
    x0 = model.hover_state((0.0, -1.2, 1.5), yaw=np.pi / 2)
    for margin in (0.0, 0.3):
        planner = Planner.for_shot(shot, "cam")
        planner.margin_m = margin
        plan = planner.plan(0.0, x0, predictions(shot))
        assert plan.status == "ok"
        d = np.linalg.norm(plan.positions[:NEAR_STAGES] - np.array([0.0, 0.0, 1.5]), axis=1)
        need = np.maximum(0.0, 1.0 - (d / (1.0 * (1 + shot.weights.margin))) ** 2)
        assert plan.slack_near == pytest.approx(float(need.max()), abs=0.02)
        if margin:
            assert plan.slack_max > 0.2                   # the margin asks for room the drone cannot make at once
            assert plan.slack_near < 0.5 * plan.slack_max
        else:
            assert plan.slack_near <= plan.slack_max + 1e-9


def test_a_measured_tube_keeps_the_plans_later_stages_further_out_and_the_landing_slack_on_the_shots_radii():
    """A drone 1.1 m from an actor whose keep-out is 1 m, framing her from there: with a tube that grows from nothing at its first stage to
    0.3 m at its last (a drone that has overshot its plans by that much), its plan's last stages keep the extra room
    (0.3 m more at the last stage) while its first stages may stay where they are; the slack it reports to the
    landing policy stays what the plan's near positions need against the actor's own radius."""
    text = HOVER_SHOT.replace('path = [[0.0, 0.0, 0.0, 1.5]]', 'path = [[0.0, 0.0, 0.0, 1.5]]\nradii = [1.0, 1.0, 1.0]')
    text = text.replace("start = [0.0, -4.0, 1.5]", "start = [0.0, -1.1, 1.5]").replace("distance = 4.0", "distance = 1.1")
    text = text.replace("rail = [[-3.0, -4.0, 1.5], [3.0, -4.0, 1.5]]", "rail = [[-3.0, -1.1, 1.5], [3.0, -1.1, 1.5]]")
    shot = shot_from_toml(text)
    x0 = model.hover_state((0.0, -1.1, 1.5), yaw=np.pi / 2)
    keep = 1.0 * (1 + shot.weights.margin)
    dist = {}
    for tube in (None, np.linspace(0.0, 0.3, shot.horizon + 1)):
        planner = Planner.for_shot(shot, "cam")
        planner.stage_margins = tube
        for i in range(3):
            plan = planner.plan(i * shot.dt, x0, predictions(shot))
        assert plan.status == "ok"
        d = np.linalg.norm(plan.positions - np.array([0.0, 0.0, 1.5]), axis=1)
        need = np.maximum(0.0, 1.0 - (d[:NEAR_STAGES] / keep) ** 2)
        assert plan.slack_near == pytest.approx(float(need.max()), abs=0.02)
        dist[tube is None] = d
    assert dist[True][-1] < keep + 0.1                       # without: it may stay about where it is ...
    assert dist[False][-1] >= (1.0 + 0.3) * (1 + shot.weights.margin) - 0.02   # ... with: 0.3 m more room at the end
    assert dist[False][-1] > dist[True][-1] + 0.15


def test_before_its_misses_are_measured_a_plan_keeps_the_tube_of_the_push_it_has_not_found_yet():
    """The tube's prior (:meth:`agent.core.DroneBrain.tube_prior`): at the first tick, the drift of the push the estimate
    does not know yet, ``z sd tau^2 / 2`` (its closed form), which asks the far stages for the tube's cap; a drone that
    then flies as planned (the planner's own twin) measures its misses and, within 2.5 s, every stage goes by them:
    the tube shrinks to under 2 cm."""
    from statistics import NormalDist

    from agent.core import DroneBrain
    from agent.delay import MARGIN_QUANTILE, MAX_MARGIN_M

    shot = shot_from_toml(HOVER_SHOT.replace("duration = 3.0", "duration = 4.0"))
    brain = DroneBrain(shot, "cam")
    drone = SimulatedDrone(model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2), shot.vehicle)
    age = 0.1
    tubes = []
    for i in range(50):
        t = i * shot.dt
        brain.observe_subject("alice", (0.0, 0.0, 1.5), t)
        brain.observe_self(drone.measure(), t - age if i else 0.0, age_s=age)
        if i == 0:
            tau = 0.0 + np.arange(shot.horizon + 1) * shot.dt   # the first state is taken as of t = 0
            z = NormalDist().inv_cdf(MARGIN_QUANTILE)
            assert brain.tube_prior(0.0) == pytest.approx(z * 0.5 * brain.filter.disturbance_sd * tau ** 2)
        plan = brain.plan(t, {})
        assert plan.status == "ok"
        tubes.append(brain.planner.stage_margins.copy())
        drone.apply(plan.u0, shot.dt)
    assert tubes[0][-1] == pytest.approx(MAX_MARGIN_M) and tubes[0][1] < 0.02   # planned from 0.1 s on
    assert brain.filter.disturbance_sd > 0.3                      # the estimate stays unsure of a push ...
    assert tubes[-1].max() < 0.02                                 # ... but the drone has measured how it tracks


def test_one_iteration_moves_a_turn_rate_by_at_most_a_third_of_its_limit_and_the_camera_still_turns_back():
    """The trust region on the turn rates: a drone yanked 1.2 rad off its subject plans, on each tick, yaw, tilt and pan
    rates no further than a third of their limits from the tick before's (moved on by a tick), and still has its
    subject back in the middle of the picture within two seconds."""
    shot = shot_from_toml(HOVER_SHOT)
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    planner = Planner.for_shot(shot, "cam")
    drone, plans = fly(shot, planner, x0, 10)
    drone.x[model.YAW] += 1.2   # a yank the model did not see coming
    turns = [model.U_YAW_RATE, model.U_TILT_RATE, model.U_PAN_RATE]
    _, ub = model.input_bounds(shot.vehicle)
    step = ub[turns] / 3
    K = camera.intrinsics_of(shot.camera)
    moved, errors = [], []
    prev = plans[-1]
    for i in range(10, 50):
        plan = planner.plan(i * shot.dt, drone.measure(), predictions(shot, i * shot.dt))
        guess = np.vstack([prev.inputs[1:], prev.inputs[-1:]])[:, turns]
        change = np.abs(plan.inputs[:, turns] - guess)
        assert np.all(change <= step + 1e-6), change.max(axis=0)
        moved.append(change.max())
        drone.apply(plan.u0, shot.dt)
        errors.append(camera.pixel_error(drone.state, (0.0, 0.0, 1.5), (0.5, 0.5), K))
        prev = plan
    assert max(moved) > 0.9 * step.min()   # the region did bound a step (the yank asked for a larger one)
    assert errors[0] > 200 and max(errors[-10:]) < 10


def test_a_camera_at_its_pan_stop_whose_last_plan_panned_on_is_recovered_without_the_trust_region():
    """The trust region is no excuse for a failed tick: a camera held at its pan stop by a plan that was still panning
    outwards at full rate cannot be held there within a third of that rate (the stop would be crossed), so the tick
    is solved again with the turn rates free, and the drone plans (no fallback)."""
    shot = shot_from_toml(HOVER_SHOT)
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    planner = Planner.for_shot(shot, "cam")
    drone, _ = fly(shot, planner, x0, 10)
    lb, ub = model.state_bounds(shot.vehicle)
    _, ub_u = model.input_bounds(shot.vehicle)
    drone.x[model.PAN] = lb[model.PAN]   # at its stop
    planner._stage_view(planner._w)["u"][:, model.U_PAN_RATE] = -ub_u[model.U_PAN_RATE]   # and still panning on
    recovered = planner.recovered
    plan = planner.plan(10 * shot.dt, drone.measure(), predictions(shot, 10 * shot.dt))
    assert plan.status == "ok" and planner.failures == 0 and planner.recovered == recovered + 1
    assert np.all(plan.states[:, model.PAN] >= lb[model.PAN] - 1e-6)


@pytest.mark.parametrize("yaw", [0.0, 0.9, -2.4])
@pytest.mark.parametrize("dist", [(1.2, 0.0, 0.0), (-0.8, 0.6, 0.15), (0.0, 0.0, 0.0)])
def test_the_hover_trim_holds_the_model_still_against_a_steady_push(yaw, dist):
    """The input the planner's input cost is measured from (offset-free): with its attitude settled, the drone
    neither accelerates nor climbs in the push (closed form: tan(pitch) g = -push ahead, tan(roll) g = push left)."""
    from agent.mpcc.problem import hover_trim
    from vehicle import dynamics

    mp = np.array([0.2, 0.25, 1.1, 0.9, 0.25, 0.33])   # tau_r, tau_p, k_r, k_p, c_x, c_y
    u = np.array([float(v) for v in hover_trim(yaw, mp, dist)])
    x = model.hover_state((0.0, 0.0, 2.0), yaw)
    x[model.ROLL], x[model.PITCH] = mp[2] * u[model.U_ROLL], mp[3] * u[model.U_PITCH]   # the attitude it settles at
    dx = np.asarray(dynamics.ode(x, u, mp, np.asarray(dist, dtype=float))).ravel()
    assert np.allclose(dx[[model.PX, model.PY, model.PZ, model.VX, model.VY, model.ROLL, model.PITCH]], 0.0, atol=1e-12)
    if not any(dist):
        assert np.all(u == 0)   # no push: the input cost is on the input itself, as before


# HOVER_SHOT's drone, its rail turned north-east and a speed that asks for all it can give
DIAGONAL_SHOT = (HOVER_SHOT
                 .replace("rail = [[-3.0, -4.0, 1.5], [3.0, -4.0, 1.5]]", "rail = [[0.0, -4.0, 1.5], [8.0, 4.0, 1.5]]\nspeed = 3.0")
                 .replace("distance = 4.0", "distance = 4.0\nweight = 0.2"))


def test_a_drone_pushed_diagonally_to_its_nose_holds_its_tilt_limit_in_every_direction():
    """The rail runs north-east from a drone looking north, its speed asking for all the drone can give: each plan's
    commanded tilt stays inside the 16-gon round the limit's cone (at most 2 % past it, in any direction), where
    the input box alone would let a diagonal lean 41 % past it (and the drone turn its nose to use the corner)."""
    shot = shot_from_toml(DIAGONAL_SHOT)
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    planner = Planner.for_shot(shot, "cam")
    drone, plans = fly(shot, planner, x0, 30)
    t = shot.vehicle.max_tilt
    tilts = np.array([np.hypot(p.inputs[:, model.U_ROLL], p.inputs[:, model.U_PITCH]) for p in plans])
    assert tilts.max() > 0.95 * t                                   # the drone does lean as far as it may
    assert tilts.max() <= t / np.cos(np.pi / 16) + 1e-6              # and no further than the 16-gon's corner
    flown = np.array([np.hypot(p.u0[model.U_ROLL], p.u0[model.U_PITCH]) for p in plans])
    assert flown.max() <= t / np.cos(np.pi / 16) + 1e-6


def test_a_camera_held_up_on_its_rail_lets_go_of_other_pictures_and_takes_them_up_again_when_it_moves():
    """The visibility term never stalls a move: a drone on a rail with a speed that has not made half of it
    over a second eases its will to keep pictures clear to 0, and back to 1 once it moves (not at the start,
    not at an open rail's end, not on a rail without a speed)."""
    shot = shot_from_toml(HOVER_SHOT.replace('yaw = 1.5707963267948966', 'yaw = 1.5707963267948966\nspeed = 0.8'))
    planner = Planner.for_shot(shot, "cam")
    x = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    gates = []
    for i in range(40):   # held where it is for 2 s (a plant that does not follow)
        planner.plan(i * shot.dt, x, predictions(shot, i * shot.dt))
        gates.append(planner.move_gate)
    assert gates[int(0.9 / shot.dt)] == 1.0        # a second is needed to judge
    assert gates[-1] < 0.05
    for i in range(40, 80):   # now moving east along the rail at its speed
        x = x.copy()
        x[model.PX] += 0.8 * shot.dt
        x[model.VX] = 0.8
        planner.plan(i * shot.dt, x, predictions(shot, i * shot.dt))
        gates.append(planner.move_gate)
    assert gates[-1] > 0.95

    arrived = Planner.for_shot(shot, "cam")    # at the rail's end, stopping is arriving
    x = model.hover_state((2.9, -4.0, 1.5), yaw=np.pi / 2)
    for i in range(40):
        arrived.plan(i * shot.dt, x, predictions(shot, i * shot.dt))
    assert arrived.move_gate == 1.0

    free = Planner.for_shot(shot_from_toml(HOVER_SHOT), "cam")    # speed 0: the drone follows its subject
    x = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    for i in range(40):
        free.plan(i * shot.dt, x, predictions(shot, i * shot.dt))
    assert free.move_gate == 1.0


ROUNDING_SHOT = """
name = "rounding a pillar in another's picture"
duration = 3.0
[[subjects]]
name = "alice"
path = [[0.0, 0.0, 0.0, 1.5]]
[[obstacles]]
center = [0.0, -4.0, 1.5]
radii = [0.3, 0.3, 2.0]
[[drones]]
name = "cam"
start = [-0.1, -4.0, 1.5]
yaw = 1.5707963267948966
rail = [[-8.0, -4.0, 1.5], [8.0, -4.0, 1.5]]
[[drones.framing]]
subject = "alice"
distance = 4.0
[[drones]]
name = "other"
start = [0.0, -9.0, 1.5]
yaw = 1.5707963267948966
rail = [[-3.0, -9.0, 1.5], [3.0, -9.0, 1.5]]
[[drones.framing]]
subject = "alice"
distance = 9.0
"""


def test_a_drone_rounding_a_pillar_on_its_rail_still_keeps_out_of_another_cameras_picture():
    """The rail's reference is bent round an obstacle on it, and the drone rounding it keeps its will to clear the
    picture it stands in (``other``, behind, films the same actor past the pillar; ``cam``'s free rail has places
    out of it): it is not let off while it rounds (a camera held back there lets go by the held-up watch instead),
    and the places it looks for one out of the picture reach the edge of the contour band."""
    from agent.mpcc.planner import Neighbour

    shot = shot_from_toml(ROUNDING_SHOT)
    other = Planner.for_shot(shot, "other")
    seen = other.plan(0.0, model.hover_state((0.0, -9.0, 1.5), yaw=np.pi / 2), predictions(shot))
    cam = Planner.for_shot(shot, "cam")
    x = model.hover_state((-0.1, -4.0, 1.5), yaw=np.pi / 2)
    assert camera.in_pyramid(seen.states[-1, :3], np.pi / 2, seen.states[-1, model.TILT], x[:3], 0.4,
                             *cam._tan_half_fov)[0]   # it stands in the other's picture
    cam.plan(0.0, x, predictions(shot), {"other": Neighbour(seen)})
    P, cols = cam._P, cam._fields("neighbour0")
    s0 = P[:, cam.layout["rail.s0"]]
    bent = np.abs(s0[:, 1] + 4.0) > 0.2          # stages whose reference goes round the pillar
    assert bent.any()
    assert np.all(P[bent, cols["vis_theirs"]] > 0.9)
    band = cam._clear_candidates(1.0)
    off = np.linalg.norm(band[:, [1, 2]] - [-4.0, 1.5], axis=1)
    assert off.max() == pytest.approx(shot.weights.contour_tolerance)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=model.NX, max_size=model.NX), st.lists(st.floats(-30, 30), min_size=3, max_size=3))
def test_the_projection_in_floats_is_the_symbolic_one_the_problem_is_built_from(x, p):
    """``camera.project`` (floats: what the metrics, the pictures and the recorder measure with) gives the numbers of
    the CasADi projection built from ``camera_axes`` (the planner's costs), and ``axes_matrix`` those axes."""
    K = (856.0, 480.0, 537.0, 537.0, 428.0, 240.0)
    got = camera.project(np.asarray(x), np.asarray(p), K)
    want = [float(v) for v in camera.PROJECT(x, p, list(K[2:]))]
    for a, b in zip(got, want):
        assert (np.isnan(a) and np.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-9)
    heading, tilt = x[model.YAW] + x[model.PAN], x[model.TILT]
    axes = np.column_stack([np.asarray(a, dtype=float).reshape(3) for a in camera.camera_axes(heading, tilt)])
    assert np.allclose(camera.axes_matrix(heading, tilt), axes, rtol=0, atol=1e-15)


def test_a_point_in_the_cameras_own_plane_projects_to_infinity_not_to_an_error():
    x = np.zeros(model.NX)
    assert camera.project(x, (0.0, 0.0, 0.0), (856.0, 480.0, 537.0, 537.0, 428.0, 240.0))[2] == 0.0
    u, v, depth = camera.project(x, (0.0, -1.0, 0.0), (856.0, 480.0, 537.0, 537.0, 428.0, 240.0))
    assert depth == 0.0 and np.isinf(u) and np.isnan(v)


def test_in_the_planners_model_the_yaw_turns_the_camera_not_the_thrust():
    """The plan's dynamics tilt in the body frame of the guess's yaw (``rail.yaw_bar``): no stage's motion depends on
    the yaw it plans, so the optimiser cannot swing a tilted drone's thrust round by turning its body (faster than its
    tilt follows), which took cameras off their subjects at the tilt limit; at the guess's own yaw the model is the
    twin's to the bit."""
    import casadi as ca

    from agent.mpcc import problem
    from vehicle import dynamics

    shape = problem.Shape(horizon=3, subjects=1, obstacles=0, neighbours=0)
    nlp = problem.build(shape)
    w, g = nlp["x"], nlp["g"]
    jac = ca.Function("dynamics_jacobian", [w, nlp["p"]], [ca.jacobian(g, w)])
    rng = np.random.default_rng(3)
    J = np.asarray(jac(rng.normal(size=w.numel()), rng.normal(size=nlp["p"].numel())))
    ns = problem.NXA + shape.nua   # a stage's decision variables
    rows_per_stage = problem.NXA + shape.n_path_rows
    for k in range(shape.horizon):
        dyn = J[k * rows_per_stage: k * rows_per_stage + problem.NXA]   # x_{k+1} - F(x_k, u_k)
        yaw_k = k * ns + model.YAW
        moves = [model.PX, model.PY, model.PZ, model.VX, model.VY, model.ROLL, model.PITCH]
        assert np.all(dyn[moves, yaw_k] == 0.0), k
        assert dyn[model.YAW, yaw_k] == -1.0   # the yaw itself integrates its rate
    # with the frame at the state's own yaw the model is the twin's: to the bit while the yaw holds, and within the
    # turn of one step (the frame held over a 50 ms step) while it turns
    x = np.array([0.3, -1.0, 2.0, 1.2, -0.7, 0.1, -0.15, 0.8, -0.3, 0.2])
    u = np.array([0.2, 0.1, -0.05, 0.0, 0.1, -0.2])
    mp = np.array([0.2, 0.25, 1.1, 0.9, 0.25, 0.33])
    same = np.asarray(dynamics.rk4(x, u, mp, 0.05, None, x[model.YAW])).ravel()
    assert np.array_equal(same, np.asarray(dynamics.rk4(x, u, mp, 0.05)).ravel())
    u[model.U_YAW_RATE] = 0.4
    held = np.asarray(dynamics.rk4(x, u, mp, 0.05, None, x[model.YAW])).ravel()
    twin = np.asarray(dynamics.rk4(x, u, mp, 0.05)).ravel()
    assert 0 < np.abs(held - twin).max() < 2e-3


def _parked_plan(start, end, n=21):
    """An (n, NX) plan going in a straight line from start to end over the horizon, level, at rest at its end."""
    states = np.zeros((n, model.NX))
    states[:, model.PX:model.PZ + 1] = np.linspace(start, end, n)
    states[:, model.VX:model.VY + 1] = (np.asarray(end[:2]) - np.asarray(start[:2])) / (0.05 * (n - 1))
    return states


def test_a_pass_lets_go_once_the_other_drone_is_behind_even_where_their_rails_end_near_each_other():
    """Two drones whose rails end 1.06 m apart (their radii need 0.84 m, the pass holds on until 2.1 m): once the other is
    behind me and my plan goes no closer to it, the pass is over (no sideways reference, the plain keep-out), where before
    it held both off the last half metre of their rails to the shot's end (``mixed`` seed 219 on the planner's own twin:
    two cameras stalled 4-5 s). Face to face (the other ahead of me), or coming closer, it holds."""
    from agent.mpcc.passing import PassingRule
    R = 0.84
    rule = PassingRule()
    rule.sense["other"] = 1.0   # engaged: they came this close in a pass
    mine = _parked_plan((0.0, 0.0, 2.0), (0.34, 0.0, 2.0))     # the last 0.34 m to my rail's end, along +x
    behind = _parked_plan((-0.2, 1.04, 2.0), (-0.2, 1.04, 2.0))   # parked 1.06 m away, behind my way
    offsets, sense, engaged = rule.offsets("other", mine, behind, R)
    assert sense == 0.0 and not offsets.any() and not engaged.any()
    assert rule.offsets("other", mine, behind, R)[1] == 0.0     # and it does not take the pass up again
    for other in (_parked_plan((1.06, 0.0, 2.0), (1.06, 0.0, 2.0)),     # ahead of me: face to face, the pass goes on
                  _parked_plan((-1.06, 0.0, 2.0), (-0.3, 0.0, 2.0))):   # behind, but closing in on me: it goes on
        rule = PassingRule()
        rule.sense["other"] = 1.0
        offsets, sense, _ = rule.offsets("other", mine, other, R)
        assert sense == 1.0 and np.abs(offsets).max() > 0.3


def test_a_drone_that_has_passed_keeps_the_side_it_passed_on():
    """Two drones passing head-on along one rail, 1.1 m abreast and drawing apart: each stage's offset is square to the
    line between them, so with the other behind me it turned to the far side of my rail and swung me across it and round
    the other (``swap`` on rotorpy with 100 ms: 1.2 m across, 0.6 m back along the rail, a 2 s stall). Given my rail's
    direction, a stage with the other behind me keeps the side the pass had as the other came: my right for "keep
    right", as in the stages with the other still ahead; where it is ahead, the offset is the same as without."""
    from agent.mpcc.passing import PassingRule
    R = 0.84
    tangents = np.tile([1.0, 0.0, 0.0], (21, 1))             # my rail along +x
    mine = _parked_plan((0.0, 0.0, 2.0), (0.8, 0.0, 2.0))
    other = _parked_plan((0.3, 1.1, 2.0), (-0.9, 1.1, 2.0))   # on my left, coming abeam, then behind me
    right_of_travel = np.array([0.0, -1.0, 0.0])
    rule = PassingRule()
    rule.sense["other"] = 1.0   # engaged, keep right
    plain, sense, _ = rule.offsets("other", mine, other, R)
    rule = PassingRule()
    rule.sense["other"] = 1.0
    kept, sense_kept, _ = rule.offsets("other", mine, other, R, tangents=tangents)
    assert sense == sense_kept == 1.0
    rel_x = other[:, model.PX] - mine[:, model.PX]
    behind, ahead = rel_x < -0.2, rel_x > 0.0
    assert behind.sum() >= 5 and ahead.any()
    assert np.all(plain[behind] @ right_of_travel < 0)              # without my rail's direction: across to my left
    assert np.all(kept[behind] @ right_of_travel > 0)               # with it: still on my right
    assert np.array_equal(kept[ahead], plain[ahead])                 # the other still ahead: the same offsets
    assert np.allclose(np.linalg.norm(kept, axis=1), np.linalg.norm(plain, axis=1))   # the same room, another side
    # and the pair keeps apart: the other's offset (its rail along -x, I am behind it where it is behind me) on its
    # right, +y, away from me
    rule = PassingRule()
    rule.sense["me"] = 1.0
    theirs, _, _ = rule.offsets("me", other, mine, R, tangents=-tangents)
    assert np.all(theirs[behind] @ right_of_travel < 0)


def test_the_pair_goes_round_the_way_the_drone_whose_name_sorts_first_chose():
    """Each drone of a pair picks the pass's sense from their momentum; near its dead band the two can pick differently
    and swerve the same way into each other (Fig. 7 at 200 ms on rotorpy: 0.80 m apart where their radii need 0.8). The
    drone whose name sorts first chooses; the other takes the sense its newest plan carries (``Plan.passes``, on the
    wire ``PlanMsg.passes``), so both keep each other on the same side: their references move apart."""
    from agent.core import plan_from_msg
    from agent.mpcc.passing import PassingRule
    from agent.mpcc.plans import Plan
    from protocol.messages import MAX_PASSES, PlanMsg, decode, encode

    R = 0.84
    a = _parked_plan((0.0, 0.0, 2.0), (0.5, 0.0, 2.0))
    b = _parked_plan((1.2, 0.02, 2.0), (0.7, 0.02, 2.0))
    lead, follow = PassingRule(), PassingRule()
    off_a, s_a, _ = lead.offsets("b", a, b, R)
    rel = b[:, model.PX:model.PZ + 1] - a[:, model.PX:model.PZ + 1]
    alone = PassingRule().offsets("a", b, a, R)[1]
    assert alone == s_a                                       # the same momentum from either side: the same sense ...
    found = follow.offsets_of(["a"], b, a[None], [R], [0.5], [-s_a])   # ... but told the other way, it takes that
    off_b, s_b, _ = found[0]
    assert s_b == -s_a
    found = PassingRule().offsets_of(["a"], b, a[None], [R], [0.5], [s_a])
    off_b, s_b, _ = found[0]
    assert s_b == s_a
    # the same sense from either side turns the pair round each other: their offsets apart, across the line between
    across = np.cross(rel[5], [0.0, 0.0, 1.0])
    assert float(off_a[5] @ across) * float(off_b[5] @ across) < 0
    # carried by a plan and its message, round trip; a bad one refused
    plan = Plan("b", 0.0, b, np.zeros((20, model.NU)), np.zeros(21), 0.4, passes={"a": 1.0})
    msg = decode(encode(PlanMsg.from_plan(plan, tick=3, dt=0.05)), PlanMsg)
    assert msg.passes == {"a": 1.0} and plan_from_msg(msg).passes == {"a": 1.0}
    fields = {f: getattr(msg, f) for f in msg.__struct_fields__}
    weird = PlanMsg(**{**fields, "passes": {"a": float("nan"), "c": 0.0, "d": -3.0}})
    assert plan_from_msg(weird).passes == {"d": -1.0}
    with pytest.raises(ValueError, match="passes"):
        PlanMsg(**{**fields, "passes": {str(i): 1.0 for i in range(MAX_PASSES + 1)}})
    assert decode(encode(PlanMsg(**{**fields, "passes": {}})), PlanMsg).passes == {}   # a plan without any
