"""Known answers of the report's metrics on tiny hand-built logs, and the pictures."""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np
import pytest

from agent.records import DroneTrace, FramingSetpoint, ShotLog
from protocol.shot import Camera, Drone, Framing, Obstacle, Shot, Subject, Vehicle
from studio.measure.metrics import compute_metrics, write_metrics
from studio.report.plots import write_pictures
from vehicle.model import NU, hover_state, input_bounds

CAM = Camera()
CENTRE = (CAM.cx / CAM.width, CAM.cy / CAM.height)  # the screen point of the optical axis
DIAGONAL = math.hypot(CAM.width, CAM.height)
T = 4
DT = 0.05


def make_shot(n_drones=1, subject_radii=(0.8, 0.8, 1.2), obstacles=()):
    drones = [
        Drone(name=f"cam{k + 1}", start=(0.0, 0.0, 1.0), rail=[(0.0, 0.0, 1.0), (4.0, 0.0, 1.0)],
              framing=[Framing(subject="actor", screen=CENTRE)])
        for k in range(n_drones)
    ]
    return Shot(name="tiny", drones=drones, dt=DT, duration=T * DT, camera=CAM,
                subjects=[Subject(name="actor", radii=subject_radii, path=[(0.0, 5.0, 0.0, 1.0)])],
                obstacles=list(obstacles), vehicle=Vehicle())


def make_trace(name, positions, *, yaw=0.0, rail=((0.0, 0.0, 1.0), (4.0, 0.0, 1.0)), screen=CENTRE, weight=1.0,
               inputs=None, radius=0.4):
    """A drone hovering through the given T+1 positions (one per sample)."""
    states = [hover_state(p, yaw=yaw) for p in positions]
    n = len(states) - 1
    return DroneTrace(
        name=name,
        radius_m=radius,
        states=states,
        inputs=inputs if inputs is not None else [np.zeros(NU) for _ in range(n)],
        slack_max=[0.0] * n,
        solve_ms=[1.0 + k for k in range(n)],
        status=["ok"] * n,
        framing=[[FramingSetpoint("actor", screen, 4.0, weight)] for _ in range(n)],
        rail_index=[0] * n,
        rails=[[tuple(p) for p in rail]],
        plans=[np.tile(states[k][:3], (3, 1)) for k in range(n)],
    )


def make_log(traces, subject=(5.0, 0.0, 1.0)):
    n = len(traces[0].states)
    return ShotLog(
        shot_name="tiny",
        dt_s=DT,
        times=[k * DT for k in range(n)],
        subjects={"actor": [np.asarray(subject, dtype=float) for _ in range(n)]},
        drones=list(traces),
        round_ms=[2.0] * (n - 1),
    )


def still(p, n=T + 1):
    return [tuple(p)] * n


def test_contract_keys_and_json_safe(tmp_path):
    shot = make_shot()
    m = compute_metrics(shot, make_log([make_trace("cam1", still((0.0, 0.0, 1.0)))]))
    assert list(m) == ["shot", "ticks", "dt", "drones", "safety", "plant", "smoothness", "framing", "rails",
                       "visibility", "timing", "latency_ms", "margin_m", "cut", "cut_clean_share",
                       "best_single_camera_clean_share"]
    assert list(m["safety"]) == ["min_subject_clearance", "min_obstacle_clearance", "min_drone_separation_m",
                                 "slack_max", "input_bound_violations", "state_bound_violations",
                                 "solver_out_of_bounds"]
    assert m["plant"] == {"name": "ideal", "noise": 0.0, "latency_ms": 0.0}
    assert list(m["smoothness"]["cam1"]) == ["camera_jerk_rms", "image_speed_rms_px_s"]
    assert m["shot"] == "tiny" and m["ticks"] == T and m["dt"] == DT and m["drones"] == ["cam1"]
    assert list(m["framing"]["cam1"]) == ["rms_px", "p90_px"]
    assert list(m["rails"]["cam1"]) == ["contour_rms_m", "contour_max_m", "progress"]
    assert list(m["timing"]) == ["solve_ms", "round_ms", "missed_deadlines", "solver_failures", "qp_not_converged"]
    assert list(m["timing"]["solve_ms"]) == ["median", "p90", "p99", "max"]
    # one drone, no obstacles
    assert m["safety"]["min_obstacle_clearance"] is None
    assert m["safety"]["min_drone_separation_m"] is None
    assert m["visibility"]["other_drone_in_view_fraction"] == 0.0
    assert m["timing"]["round_ms"] == {"median": 2.0, "p90": 2.0, "p99": 2.0, "max": 2.0}
    assert m["timing"]["solve_ms"]["max"] == 4.0 and m["timing"]["solve_ms"]["median"] == 2.5
    # a trace without the figures (an old log) reports none
    assert m["latency_ms"] == {"cam1": {"median": None, "p99": None}}
    assert m["margin_m"] == {"cam1": {"median": None, "max": None, "horizon_median": None, "horizon_max": None}}
    # one camera: it is on air from the start, and its share is the best single camera's
    assert [e["camera"] for e in m["cut"]] == ["cam1"] and m["cut"][0]["t"] == 0.0
    assert m["cut_clean_share"] == m["best_single_camera_clean_share"]
    path = write_metrics(tmp_path / "out" / "metrics.json", m)
    assert json.loads(path.read_text()) == m


def test_latency_and_margin_per_drone_skip_ticks_not_planned():
    shot = make_shot()
    tr = make_trace("cam1", still((0.0, 0.0, 1.0)))
    tr.age_ms = [100.0, 120.0, float("nan"), 80.0]
    tr.margin_m = [0.05, 0.2, float("nan"), 0.1]
    tr.horizon_margin_m = [0.1, 0.3, float("nan"), 0.2]
    m = compute_metrics(shot, make_log([tr]))
    assert m["latency_ms"]["cam1"]["median"] == pytest.approx(100.0)
    assert m["latency_ms"]["cam1"]["p99"] == pytest.approx(np.percentile([100.0, 120.0, 80.0], 99))
    assert m["margin_m"]["cam1"] == {"median": pytest.approx(0.1), "max": pytest.approx(0.2),
                                     "horizon_median": pytest.approx(0.2), "horizon_max": pytest.approx(0.3)}


def test_subject_clearance_exact():
    # 2 m from the subject's centre along x, semi-axis 0.8 -> 2.5; along z, semi-axis 1.2
    shot = make_shot()
    m = compute_metrics(shot, make_log([make_trace("cam1", still((3.0, 0.0, 1.0)))]))
    assert m["safety"]["min_subject_clearance"] == pytest.approx(2.5, abs=1e-4)
    m = compute_metrics(shot, make_log([make_trace("cam1", still((5.0, 0.0, 3.4)))]))
    assert m["safety"]["min_subject_clearance"] == pytest.approx(2.0, abs=1e-4)


def test_clearance_follows_moving_subject_and_obstacles():
    shot = make_shot(obstacles=[Obstacle(center=(0.0, 3.0, 1.0), radii=(1.0, 0.5, 1.0))])
    log = make_log([make_trace("cam1", still((0.0, 0.0, 1.0)))])
    # the subject comes to 1.6 m at sample 2 only (clearance 2.0), otherwise far
    log.subjects["actor"] = [np.array([10.0, 0.0, 1.0])] * (T + 1)
    log.subjects["actor"][2] = np.array([1.6, 0.0, 1.0])
    m = compute_metrics(shot, log)
    assert m["safety"]["min_subject_clearance"] == pytest.approx(2.0, abs=1e-4)
    assert m["safety"]["min_obstacle_clearance"] == pytest.approx(6.0, abs=1e-4)


def test_drone_separation():
    shot = make_shot(n_drones=2)
    a = make_trace("cam1", still((0.0, 0.0, 1.0)))
    b = make_trace("cam2", [(0.0, 3.0, 1.0), (0.0, 2.0, 1.0), (0.0, 1.5, 1.0), (0.0, 2.0, 1.0), (0.0, 3.0, 1.0)])
    m = compute_metrics(shot, make_log([a, b]))
    assert m["safety"]["min_drone_separation_m"] == pytest.approx(1.5, abs=1e-4)


def test_subject_on_target_is_zero_px():
    m = compute_metrics(make_shot(), make_log([make_trace("cam1", still((0.0, 0.0, 1.0)))]))
    assert m["framing"]["cam1"]["rms_px"] == pytest.approx(0.0, abs=1e-3)
    assert m["framing"]["cam1"]["p90_px"] == pytest.approx(0.0, abs=1e-3)


def test_subject_off_target_known_pixels():
    # desired at the image's left edge, on the axis row: error = cx pixels
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)), screen=(0.0, CENTRE[1]))
    m = compute_metrics(make_shot(), make_log([trace]))
    assert m["framing"]["cam1"]["rms_px"] == pytest.approx(CAM.cx, abs=1e-3)


def test_subject_behind_camera_is_image_diagonal():
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)), yaw=math.pi)
    m = compute_metrics(make_shot(), make_log([trace]))
    assert m["framing"]["cam1"]["rms_px"] == pytest.approx(DIAGONAL, abs=1e-3)
    assert m["framing"]["cam1"]["p90_px"] == pytest.approx(DIAGONAL, abs=1e-3)


def test_zero_weight_setpoints_are_skipped():
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)), yaw=math.pi, weight=0.0)
    m = compute_metrics(make_shot(), make_log([trace]))
    assert m["framing"]["cam1"] == {"rms_px": None, "p90_px": None}


def test_other_drone_in_front_is_visible_behind_is_not():
    shot = make_shot(n_drones=2)
    cam = make_trace("cam1", still((0.0, 0.0, 1.0)))            # looks along +x
    ahead = make_trace("cam2", still((3.0, 0.0, 1.0)), yaw=math.pi)  # looks back at cam1
    m = compute_metrics(shot, make_log([cam, ahead]))
    assert m["visibility"]["other_drone_in_view_fraction"] == 1.0
    cam = make_trace("cam1", still((0.0, 0.0, 1.0)))
    behind = make_trace("cam2", still((-3.0, 0.0, 1.0)), yaw=math.pi)  # both look away from each other
    m = compute_metrics(shot, make_log([cam, behind]))
    assert m["visibility"]["other_drone_in_view_fraction"] == 0.0
    # only cam1 sees cam2 (cam2 looks along +x too, away from cam1): half the (camera, tick) pairs
    cam = make_trace("cam1", still((0.0, 0.0, 1.0)))
    same_way = make_trace("cam2", still((3.0, 0.0, 1.0)))
    m = compute_metrics(shot, make_log([cam, same_way]))
    assert m["visibility"]["other_drone_in_view_fraction"] == 0.5


def test_out_of_bounds_input_counted():
    shot = make_shot()
    lb, ub = input_bounds(shot.vehicle)
    inputs = [np.zeros(NU) for _ in range(T)]
    inputs[1] = ub.copy()                  # on the bound: fine
    inputs[2] = ub + 1e-3                  # every component out: counts once
    inputs[3] = np.zeros(NU)
    inputs[3][0] = np.nan                  # non-finite: counts
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)), inputs=inputs)
    m = compute_metrics(shot, make_log([trace]))
    assert m["safety"]["input_bound_violations"] == 2
    inputs[0] = lb - 0.1
    m = compute_metrics(shot, make_log([make_trace("cam1", still((0.0, 0.0, 1.0)), inputs=inputs)]))
    assert m["safety"]["input_bound_violations"] == 3


def test_slack_max():
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)))
    trace.slack_max = [0.0, 0.25, 0.1, 0.0]
    m = compute_metrics(make_shot(), make_log([trace]))
    assert m["safety"]["slack_max"] == 0.25
    assert compute_metrics(make_shot(), make_log([trace]), slack_total=0.5)["safety"]["slack_max"] == 0.5


def test_contour_error_and_progress_on_straight_rail():
    # 0.5 m beside the rail x in [0, 4] at y = 0, z = 1, flying to its end
    pts = [(x, 0.5, 1.0) for x in (0.0, 1.0, 2.0, 3.0, 4.0)]
    m = compute_metrics(make_shot(), make_log([make_trace("cam1", pts)]))
    rails = m["rails"]["cam1"]
    assert rails["contour_rms_m"] == pytest.approx(0.5, abs=1e-4)
    assert rails["contour_max_m"] == pytest.approx(0.5, abs=1e-4)
    assert rails["progress"] == pytest.approx(1.0, abs=1e-4)
    # half way along the rail
    pts = [(x, 0.0, 1.0) for x in (0.0, 0.5, 1.0, 1.5, 2.0)]
    m = compute_metrics(make_shot(), make_log([make_trace("cam1", pts)]))
    assert m["rails"]["cam1"]["contour_max_m"] == pytest.approx(0.0, abs=1e-4)
    assert m["rails"]["cam1"]["progress"] == pytest.approx(0.5, abs=1e-4)


def test_contour_uses_rail_in_force():
    # rail 0 along y = 0, rail 1 along y = 1; the drone flies on y = 1 and switches after tick 1
    trace = make_trace("cam1", [(x, 1.0, 1.0) for x in (0.0, 1.0, 2.0, 3.0, 4.0)])
    trace.rails = [[(0.0, 0.0, 1.0), (4.0, 0.0, 1.0)], [(0.0, 1.0, 1.0), (4.0, 1.0, 1.0)]]
    trace.rail_index = [0, 1, 1, 1]
    m = compute_metrics(make_shot(), make_log([trace]))
    assert m["rails"]["cam1"]["contour_max_m"] == pytest.approx(1.0, abs=1e-4)
    assert m["rails"]["cam1"]["contour_rms_m"] == pytest.approx(0.5, abs=1e-4)  # sqrt((1 + 0 + 0 + 0) / 4)
    assert m["rails"]["cam1"]["progress"] == pytest.approx(1.0, abs=1e-4)


def test_non_finite_state_gives_none_not_nan(tmp_path):
    pts = still((0.0, 0.0, 1.0))
    trace = make_trace("cam1", pts)
    trace.states[-1] = np.full_like(trace.states[-1], np.nan)
    m = compute_metrics(make_shot(), make_log([trace]))
    assert m["safety"]["min_subject_clearance"] is None
    write_metrics(tmp_path / "m.json", m)  # raises on NaN


def test_empty_timing_is_zeros():
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)))
    trace.solve_ms = []
    log = make_log([trace])
    log.round_ms = []
    m = compute_metrics(make_shot(), log)
    assert m["timing"]["solve_ms"] == {"median": 0.0, "p90": 0.0, "p99": 0.0, "max": 0.0}
    assert m["timing"]["round_ms"] == {"median": 0.0, "p90": 0.0, "p99": 0.0, "max": 0.0}


def test_write_pictures(tmp_path):
    shot = make_shot(n_drones=2, obstacles=[Obstacle(center=(2.0, 3.0, 1.0), radii=(0.5, 0.5, 1.0))])
    a = make_trace("cam1", [(x, 0.2, 1.0) for x in (0.0, 1.0, 2.0, 3.0, 4.0)],
                   rail=((0.0, 0.0, 1.0), (2.0, 0.5, 1.5), (4.0, 0.0, 1.0)))
    b = make_trace("cam2", [(x, -2.0, 2.0) for x in (0.0, 0.5, 1.0, 1.5, 2.0)], yaw=0.3)
    log = make_log([a, b])
    log.subjects["actor"] = [np.array([5.0 + 0.1 * k, 0.0, 1.0]) for k in range(T + 1)]
    paths = write_pictures(shot, log, tmp_path / "pics")
    assert [p.name for p in paths] == ["top.png", "side.png", "framing.png", "solve_times.png"]
    for p in paths:
        assert p.is_file() and p.stat().st_size > 1000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_write_pictures_without_solves(tmp_path):
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)))
    trace.solve_ms = []
    paths = write_pictures(make_shot(), make_log([trace]), tmp_path)
    assert all(p.stat().st_size > 0 for p in paths)


def test_commanded_inputs_are_counted_before_clipping():
    # the planner clips its first input before flying it: what it commanded is what counts
    shot = make_shot()
    lb, ub = input_bounds(shot.vehicle)
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)))
    trace.commanded = [np.zeros(NU) for _ in range(T)]
    trace.commanded[2] = ub + 0.5          # flown clipped (inputs stay zero), but commanded out of bounds
    m = compute_metrics(shot, make_log([trace]))
    assert m["safety"]["input_bound_violations"] == 1
    trace.commanded[2] = ub.copy()
    assert compute_metrics(shot, make_log([trace]))["safety"]["input_bound_violations"] == 0


def test_state_bound_violations_known_answers():
    shot = make_shot()
    v = shot.vehicle
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)))
    assert compute_metrics(shot, make_log([trace]))["safety"]["state_bound_violations"] == 0
    trace.states[1] = trace.states[1].copy()
    trace.states[1][3:5] = 0.8 * v.max_speed          # each axis inside, the norm (1.13 x) over
    trace.states[2] = trace.states[2].copy()
    trace.states[2][2] = v.z_min - 0.1                # below the altitude band
    trace.states[3] = trace.states[3].copy()
    trace.states[3][5] = 2 * v.max_tilt * v.gain_roll  # a roll the attitude cannot reach
    assert compute_metrics(shot, make_log([trace]))["safety"]["state_bound_violations"] == 3
    trace.states[4] = trace.states[4].copy()
    trace.states[4][3] = 0.99 * v.max_speed            # fast but inside
    assert compute_metrics(shot, make_log([trace]))["safety"]["state_bound_violations"] == 3


def test_qp_not_converged_is_counted():
    trace = make_trace("cam1", still((0.0, 0.0, 1.0)))
    trace.qp_converged = [True, False, True, False]
    assert compute_metrics(make_shot(), make_log([trace]))["timing"]["qp_not_converged"] == 2


def _turning(rates, dt=DT, position=(0.0, 0.0, 1.0)):
    """Hover states whose yaw turns at rates[k] during tick k."""
    yaw, states = 0.0, [hover_state(position, yaw=0.0)]
    for r in rates:
        yaw += r * dt
        states.append(hover_state(position, yaw=yaw))
    return states


def test_smoothness_steady_turn_has_no_jerk_and_a_step_has():
    n = 40
    shot = make_shot()
    shot = Shot(name="tiny", drones=shot.drones, dt=DT, duration=n * DT, camera=CAM, subjects=shot.subjects,
                vehicle=Vehicle())

    def run(rates):
        trace = make_trace("cam1", still((0.0, 0.0, 1.0), n + 1))
        trace.states = _turning(rates)
        return compute_metrics(shot, make_log([trace]))["smoothness"]["cam1"]

    steady = run([0.1] * n)
    assert steady["camera_jerk_rms"] == pytest.approx(0.0, abs=1e-3)
    step = run([0.0] * (n // 2) + [0.1] * (n - n // 2))
    # a rate step of 0.1 rad/s in one tick is a 2 rad/s^2 acceleration for a tick: jerk +-40 rad/s^3 for two
    assert step["camera_jerk_rms"] == pytest.approx(math.sqrt(2 * 40.0 ** 2 / (n - 3)), rel=0.1)
    assert step["image_speed_rms_px_s"] > steady["image_speed_rms_px_s"] * 0.4
    # a still camera on a still subject: nothing moves in the picture
    still_cam = run([0.0] * n)
    assert still_cam["camera_jerk_rms"] == pytest.approx(0.0, abs=1e-9)
    assert still_cam["image_speed_rms_px_s"] == pytest.approx(0.0, abs=1e-9)
    # a steady turn (0.2 rad in all, near the axis) moves the subject across the image at about fx * rate
    assert steady["image_speed_rms_px_s"] == pytest.approx(CAM.fx * 0.1, rel=0.05)


def test_closed_rail_progress_counts_laps():
    # a square loop flown once and a half round
    loop = [(0.0, 0.0, 1.0), (4.0, 0.0, 1.0), (4.0, 4.0, 1.0), (0.0, 4.0, 1.0)]
    from vehicle.rail import Rail

    rail = Rail(loop, closed=True)
    theta = np.linspace(0.0, 1.5 * rail.length_m, 61)
    pts = [tuple(p) for p in rail.position(theta)]
    shot = make_shot()
    trace = make_trace("cam1", pts, rail=loop)
    trace.rails_closed = [True]
    m = compute_metrics(shot, make_log([trace]))
    assert m["rails"]["cam1"]["closed"] is True
    assert m["rails"]["cam1"]["progress"] == pytest.approx(1.5, abs=0.02)
    assert m["rails"]["cam1"]["contour_max_m"] == pytest.approx(0.0, abs=1e-3)


# --------------------------------------------------------------------------- the one log builder
def _rec(drone, tick, x, *, rail=((0.0, 0.0, 1.0), (4.0, 0.0, 1.0)), version=0, incarnation="a", x_next=None,
         status="ok", failed=False, x_true=True):
    from protocol.runtime import TraceMsg

    xs = [float(v) for v in x]
    return TraceMsg(drone=drone, tick=tick, t=tick * 0.05, incarnation=incarnation, x_meas=xs,
                    x_true=xs if x_true else None, x_next=None if x_next is None else [float(v) for v in x_next],
                    u=[0.1] * NU, status=status, slack_max=0.0, solve_ms=1.0, plan_ms=1.0, cost=0.0,
                    framing=[("a1", 0.0, 0.0, 4.0, 1.0)], rail_version=version, rail=[tuple(p) for p in rail],
                    failed=failed)


def test_the_one_log_builder_holds_skipped_ticks_follows_rails_and_counts_failures():
    """``agent.records.shot_log``, as the sim, the demo and a replay build the report's log: a tick a drone did not
    plan in holds its state and flies nothing; a rail replaced within one agent process (a new rail_version) or by
    a restarted agent flying another rail is a new rail, a restarted agent on the same rail is not; a real
    drone's state after a tick is the next record's measured true state; failures are the records' own."""
    from agent.records import shot_log

    shot = make_shot(1)
    d = shot.drones[0]
    x = [hover_state((float(i), 0.0, 1.0)) for i in range(8)]
    other = ((0.0, 1.0, 1.0), (4.0, 1.0, 1.0))
    traces = {("cam1", 0): _rec("cam1", 0, x[0], x_next=x[1]),
              # tick 1 not planned: held
              ("cam1", 2): _rec("cam1", 2, x[2], x_next=x[3], status="fallback-shift"),
              ("cam1", 3): _rec("cam1", 3, x[3], x_next=x[4], version=1, rail=other),     # replaced in-process
              ("cam1", 4): _rec("cam1", 4, x[4], x_next=x[5], version=0, rail=other, incarnation="b"),  # restarted
              ("cam1", 5): _rec("cam1", 5, x[5], version=0, incarnation="b", x_true=False),  # a real drone
              ("cam1", 6): _rec("cam1", 6, x[6], x_next=x[7], version=0, incarnation="b", status="landing",
                                failed=True, x_true=False)}
    plan = np.ones((shot.horizon + 1, 3))
    lg = shot_log(shot, 7, traces, plans={("cam1", 3): plan}, round_ms=[5.0] * 6, missed_deadlines=2)
    tr = lg.drone("cam1")
    assert len(tr.states) == 8 and lg.times[-1] == pytest.approx(7 * shot.dt) and lg.ticks == 7
    np.testing.assert_array_equal(tr.states[0], hover_state(d.start, d.yaw, d.gimbal_tilt))
    np.testing.assert_array_equal(tr.states[1], x[1])
    np.testing.assert_array_equal(tr.states[2], x[1])            # skipped: held
    assert tr.status[1] == "skipped" and not tr.inputs[1].any() and math.isnan(tr.solve_ms[1])
    assert tr.rail_index == [0, 0, 0, 1, 1, 1, 1] and tr.rails[1] == list(other)
    np.testing.assert_array_equal(tr.states[6], x[5])            # no x_next, no true state next: what it measured
    traces[("cam1", 6)] = msgspec.structs.replace(traces[("cam1", 6)], x_true=[float(v) for v in x[6]])
    lg = shot_log(shot, 7, traces)
    np.testing.assert_array_equal(lg.drone("cam1").states[6], x[6])   # the next record's true state
    assert lg.solver_failures == 2 and lg.missed_deadlines == 0 and all(math.isnan(r) for r in lg.round_ms)
    assert tr.framing[0][0] == FramingSetpoint("a1", (0.0, 0.0), 4.0, 1.0)
    np.testing.assert_array_equal(tr.plans[3], plan)
    np.testing.assert_array_equal(tr.plans[4], plan)             # no plan of tick 4: the previous tick's shown
    # a restarted agent flying another rail than the one in force is a new rail though its version is 0 again
    traces[("cam1", 4)] = _rec("cam1", 4, x[4], x_next=x[5], version=0, rail=((9.0, 9.0, 1.0), (9.0, 5.0, 1.0)),
                               incarnation="b")
    assert shot_log(shot, 5, traces).drone("cam1").rail_index == [0, 0, 0, 1, 2]


def test_a_tally_counts_turns_and_rounds_in_fixed_arrays_and_names_every_turn_whose_record_never_came():
    """A soak's launcher keeps no turn (``agent.records.TurnTally``): what it counts must still say what was lost."""
    from agent.records import TurnTally
    from protocol.runtime import RoundMsg

    tally = TurnTally(["cam1", "cam2"], ticks=4)
    before = tally.expected.nbytes + tally.seen.nbytes
    for tick in range(4):
        tally.add(RoundMsg(tick=tick, t=tick * 0.05, mode="realtime", round_ms=5.0, wall_start=0.0,
                           planned=["cam1"], failed=["cam2"] if tick != 2 else [], missed=["cam2"] if tick == 2 else [],
                           missed_deadlines=tick))
    for tick in range(4):
        tally.add(_rec("cam1", tick, [0.0] * 10))
        tally.add(_rec("cam1", tick, [0.0] * 10))   # a record again: counted once
    tally.add(_rec("cam2", 0, [0.0] * 10))
    tally.add(_rec("cam3", 0, [0.0] * 10))   # not of the shot's drones
    tally.add(_rec("cam1", 9, [0.0] * 10))   # past the shot's end
    assert tally.rounds == 4 and tally.traces == 5 and tally.strays == 2
    assert tally.missed_deadlines == 3 and tally.has_round(3) and not tally.has_round(4)
    # cam2 failed ticks 0, 1 and 3 (its turn taken, its record due) and missed 2 (no record due); only 0 came
    assert tally.missing() == [("cam2", 1), ("cam2", 3)]
    assert tally.missing(2) == [("cam2", 1)]
    assert tally.expected.nbytes + tally.seen.nbytes == before   # nothing grew
