"""Tests of the shot-file schema (protocol/shot_schema.py) and loader (protocol/shot.py) and of the shipped shots."""

from __future__ import annotations

import math
import pickle
import tomllib

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.shot import (
    Camera,
    Framing,
    Options,
    Shot,
    ShotError,
    SolverSettings,
    Subject,
    Vehicle,
    Weights,
    builtin_shot,
    builtin_shot_names,
    load_shot,
    loads_shot,
    shot_from_dict,
)
from vehicle.rail import Rail

MINIMAL = """
name = "minimal"

[[subjects]]
name = "alice"

[[drones]]
name = "cam1"
start = [-4, 0, 2]
rail = [[-4, 0, 2], [4, 0, 2]]

[[drones.framing]]
subject = "alice"
"""

TWO = """
name = "two"
duration = 10

[[subjects]]
name = "alice"
radii = [0.6, 0.6, 1.0]
path = [[0, 0, 0, 1], [10, 6, 0, 1]]

[[drones]]
name = "cam1"
start = [-4.0, 4.0, 2.0]
rail = [[-4.0, 4.0, 2.0], [4.0, 4.0, 2.0]]
framing = [{ subject = "alice", screen = [0.4, 0.5], distance = 4.0 }]

[[drones]]
name = "cam2"
start = [-4.0, -4.0, 2.0]
rail = [[-4.0, -4.0, 2.0], [4.0, -4.0, 2.0]]
framing = [{ subject = "alice" }]

[[events]]
at = 5.0
drone = "cam2"
framing = [{ subject = "alice", distance = 3.0 }]
"""


def _err(text: str) -> ShotError:
    with pytest.raises(ShotError) as info:
        loads_shot(text, source="t.toml")
    err = info.value
    assert "\n" not in str(err)
    assert str(err).startswith("t.toml: ")
    return err


def _replace(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


# --------------------------------------------------------------------------- shipped shots
EXPECTED_SHOTS = {"demo", "fig3-rail-warp", "fig4-crossing", "fig6-mutual-visibility", "fig7-four-drones"}


def test_builtin_names():
    assert EXPECTED_SHOTS <= set(builtin_shot_names())


def _rail_points(rail, step=0.1):
    for a, b in zip(rail, rail[1:]):
        n = max(1, math.ceil(math.dist(a, b) / step))
        for k in range(n + 1):
            yield tuple(a[i] + (b[i] - a[i]) * k / n for i in range(3))


@pytest.mark.parametrize("name", sorted(EXPECTED_SHOTS))
def test_shipped_shot_loads_and_is_sane(name):
    path = builtin_shot(name)
    assert path.is_file()
    assert path.read_text().lstrip().startswith("#"), "comment header"
    shot = load_shot(path)
    assert shot.dt == 0.05 and shot.horizon == 20
    assert shot.ticks == round(shot.duration / shot.dt)
    times = [shot.duration * k / 40 for k in range(41)]
    for d in shot.drones:
        # the drone starts on its rail (the smoothed path through the points)
        assert Rail(d.rail).distance(d.start) < 0.1, d.name
        rails = [d.rail] + [e.rail for e in shot.events if e.drone == d.name and e.rail]
        for rail in rails:
            pts = list(_rail_points(rail))
            assert all(1.5 <= p[2] <= 3.5 for p in pts), d.name
            for s in shot.subjects:
                for t in times:
                    c = s.position(t)
                    # in units of the ellipsoid's semi-axes: well outside
                    r = min(math.sqrt(sum(((p[i] - c[i]) / s.radii[i]) ** 2 for i in range(3))) for p in pts)
                    assert r > 2.0, (d.name, s.name, t)
            for o in shot.obstacles:
                r = min(math.sqrt(sum(((p[i] - o.center[i]) / o.radii[i]) ** 2 for i in range(3))) for p in pts)
                assert r > 1.5, d.name
        for f in d.framing:
            assert 3.0 <= f.distance <= 8.0


def test_demo_is_default_and_matches_brief():
    assert builtin_shot() == builtin_shot("demo")
    shot = load_shot(builtin_shot())
    assert len(shot.drones) == 2 and len(shot.subjects) == 2
    assert shot.duration == 20.0 and shot.options.mutual_visibility


def test_fig_shots_features():
    warp = load_shot(builtin_shot("fig3-rail-warp"))
    assert len(warp.drones) == 1 and warp.duration == 16.0
    assert [e.at for e in warp.events] == [8.0] and warp.events[0].rail is not None
    cross = load_shot(builtin_shot("fig4-crossing"))
    a, b = cross.drones
    # one line, flown in opposite directions: the rails are each other's reverse
    assert a.rail == b.rail[::-1] and cross.options.coordination == "consensus"
    vis = load_shot(builtin_shot("fig6-mutual-visibility"))
    assert len(vis.drones) == 2 and len(vis.subjects) == 1 and vis.options.mutual_visibility
    four = load_shot(builtin_shot("fig7-four-drones"))
    assert len(four.drones) == 4 and len(four.subjects) == 2 and all(d.speed > 0 for d in four.drones)


def test_unknown_builtin_lists_available():
    with pytest.raises(ShotError) as info:
        builtin_shot("nope")
    assert "nope" in str(info.value) and "demo" in str(info.value)


# --------------------------------------------------------------------------- defaults and round trips
def test_minimal_shot_gets_defaults():
    shot = loads_shot(MINIMAL)
    assert shot.camera == Camera() == Camera(width=856, height=480, fx=537.3, fy=527.0, cx=427.3, cy=240.2)
    assert shot.vehicle == Vehicle() and shot.vehicle.max_tilt == pytest.approx(math.radians(12), abs=1e-4)
    assert shot.weights == Weights() and shot.solver == SolverSettings() and shot.options == Options()
    assert (shot.duration, shot.dt, shot.horizon, shot.ticks) == (20.0, 0.05, 20, 400)
    assert shot.options.mutual_visibility is True and shot.options.coordination == "consensus"
    (drone,) = shot.drones
    assert drone.start == (-4.0, 0.0, 2.0) and isinstance(drone.start[0], float)
    assert (drone.yaw, drone.radius, drone.speed, drone.gimbal_tilt) == (0.0, 0.4, 0.0, 0.0)
    assert drone.framing == [Framing(subject="alice", screen=(0.5, 0.5), distance=4.0, weight=1.0)]
    assert shot.subjects[0].radii == (0.8, 0.8, 1.2) and shot.subjects[0].path == [(0.0, 0.0, 0.0, 1.0)]
    assert shot.obstacles == [] and shot.events == []
    assert shot.subject("alice") is shot.subjects[0] and shot.drone("cam1") is drone


def test_round_trip_through_builtins():
    shot = loads_shot(TWO)
    again = shot_from_dict(msgspec.to_builtins(shot))
    assert again == shot
    ev = shot.events[0]
    assert ev.framing[0].distance == 3.0 and ev.framing[0].screen is None and ev.framing[0].weight is None
    assert ev.rail is None and ev.land is False


def test_structs_are_frozen():
    shot = loads_shot(MINIMAL)
    with pytest.raises(AttributeError):
        shot.name = "x"  # type: ignore[misc]


def test_subject_motion():
    s = Subject(name="a", path=[(1.0, 0.0, 0.0, 1.0), (3.0, 4.0, 2.0, 1.0), (4.0, 4.0, 2.0, 3.0)])
    assert s.position(0.0) == (0.0, 0.0, 1.0)
    assert s.position(2.0) == (2.0, 1.0, 1.0)
    assert s.position(3.5) == (4.0, 2.0, 2.0)
    assert s.position(9.0) == (4.0, 2.0, 3.0)
    assert s.velocity(0.5) == (0.0, 0.0, 0.0)
    assert s.velocity(1.0) == s.velocity(2.9) == (2.0, 1.0, 0.0)
    assert s.velocity(3.5) == (0.0, 0.0, 2.0)
    assert s.velocity(4.0) == s.velocity(5.0) == (0.0, 0.0, 0.0)
    still = Subject(name="b")
    assert still.position(7.0) == (0.0, 0.0, 1.0) and still.velocity(7.0) == (0.0, 0.0, 0.0)


def test_shot_error_is_picklable_value_error():
    err = ShotError("f.toml", "drones[0].name", "bad")
    assert isinstance(err, ValueError)
    back = pickle.loads(pickle.dumps(err))
    assert (back.source, back.key, back.problem, str(back)) == ("f.toml", "drones[0].name", "bad", str(err))
    assert str(ShotError("f.toml", "", "whole")) == "f.toml: whole"


# --------------------------------------------------------------------------- bad input, one class per test
def test_unknown_top_level_key():
    err = _err(MINIMAL.replace('name = "minimal"', 'name = "minimal"\nspeeed = 3', 1))
    assert (err.key, err.problem) == ("speeed", "unknown key")
    assert str(err) == "t.toml: speeed: unknown key"


def test_unknown_nested_key():
    err = _err(MINIMAL + "\n[camera]\nfocal = 3\n")
    assert (err.key, err.problem) == ("camera.focal", "unknown key")


def test_unknown_key_in_array_of_tables():
    err = _err(_replace(MINIMAL, 'subject = "alice"', 'subject = "alice"\nzoom = 2'))
    assert err.key == "drones[0].framing[0].zoom" and err.problem == "unknown key"


def test_missing_required_key():
    err = _err(_replace(MINIMAL, "start = [-4, 0, 2]\n", ""))
    assert err.key == "drones[0].start" and "missing" in err.problem


def test_wrong_type():
    err = _err(_replace(MINIMAL, "start = [-4, 0, 2]", 'start = [-4, "0", 2]'))
    assert err.key == "drones[0].start[1]"
    assert err.problem == "expected float, got str"
    assert str(err) == "t.toml: drones[0].start[1]: expected float, got str"


def test_bool_is_not_a_number():
    err = _err("horizon = true\n" + MINIMAL)
    assert err.key == "horizon" and "expected int, got bool" in err.problem


def test_framing_names_unknown_subject():
    err = _err(_replace(MINIMAL, 'subject = "alice"', 'subject = "bob"'))
    assert err.key == "drones[0].framing[0].subject"
    assert "unknown subject 'bob'" in err.problem and "alice" in err.problem


def test_framing_names_subject_twice():
    err = _err(MINIMAL + '\n[[drones.framing]]\nsubject = "alice"\n')
    assert err.key == "drones[0].framing[1].subject" and "twice" in err.problem


def test_rail_with_one_point():
    err = _err(_replace(MINIMAL, "rail = [[-4, 0, 2], [4, 0, 2]]", "rail = [[-4, 0, 2]]"))
    assert err.key == "drones[0].rail"
    assert err.problem == "expected array of length >= 2, got 1 item"


def test_rail_with_zero_length():
    err = _err(_replace(MINIMAL, "rail = [[-4, 0, 2], [4, 0, 2]]", "rail = [[1, 1, 2], [1, 1, 2]]"))
    assert err.key == "drones[0].rail" and "zero length" in err.problem


def test_rail_point_wrong_arity():
    err = _err(_replace(MINIMAL, "rail = [[-4, 0, 2], [4, 0, 2]]", "rail = [[-4, 0, 2], [4, 0]]"))
    assert err.key == "drones[0].rail[1]" and "length 3, got 2" in err.problem


@pytest.mark.parametrize("value", ["nan", "+nan", "inf", "-inf"])
def test_nan_or_inf_in_unbounded_float(value):
    err = _err(_replace(MINIMAL, "start = [-4, 0, 2]", f"start = [-4, {value}, 2]"))
    assert err.key == "drones[0].start[1]"
    assert err.problem == f"must be a finite number, got {value.lstrip('+')}"


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_nan_or_inf_in_bounded_float(value):
    err = _err(f"duration = {value}\n" + MINIMAL)
    assert err.key == "duration" and err.problem == f"must be a finite number, got {value}"


def test_negative_radius():
    err = _err(_replace(MINIMAL, 'name = "alice"', 'name = "alice"\nradii = [0.6, -0.6, 1.0]'))
    assert err.key == "subjects[0].radii[1]"
    assert err.problem == "expected float > 0.0, got -0.6"


def test_negative_drone_radius():
    err = _err(_replace(MINIMAL, 'name = "cam1"', 'name = "cam1"\nradius = 0'))
    assert err.key == "drones[0].radius" and "> 0" in err.problem


@pytest.mark.parametrize("value", ["0", "-5.0"])
def test_nonpositive_duration(value):
    err = _err(f"duration = {value}\n" + MINIMAL)
    assert err.key == "duration" and err.problem.startswith("expected float > 0.0, got")


def test_dt_longer_than_duration():
    err = _err("duration = 0.5\ndt = 1.0\n" + MINIMAL)
    assert err.key == "dt" and "duration" in err.problem


def test_duplicate_drone_names():
    second = MINIMAL[MINIMAL.index("[[drones]]"):]
    err = _err(MINIMAL + second)
    assert err.key == "drones[1].name" and "duplicate drone name 'cam1'" in err.problem


def test_duplicate_subject_names():
    err = _err(MINIMAL + '\n[[subjects]]\nname = "alice"\n')
    assert err.key == "subjects[1].name" and "duplicate subject" in err.problem


def test_event_for_unknown_drone():
    err = _err(MINIMAL + '\n[[events]]\nat = 1.0\ndrone = "cam9"\nland = true\n')
    assert err.key == "events[0].drone"
    assert "unknown drone 'cam9'" in err.problem and "cam1" in err.problem


def test_event_after_end_and_empty_event():
    err = _err(MINIMAL + '\n[[events]]\nat = 21.0\ndrone = "cam1"\nland = true\n')
    assert err.key == "events[0].at" and "duration" in err.problem
    err = _err(MINIMAL + '\n[[events]]\nat = 2.0\ndrone = "cam1"\n')
    assert err.key == "events[0]" and "changes nothing" in err.problem


def test_event_framing_unknown_subject():
    err = _err(MINIMAL + '\n[[events]]\nat = 2.0\ndrone = "cam1"\nframing = [{ subject = "zed" }]\n')
    assert err.key == "events[0].framing[0].subject" and "unknown subject" in err.problem


def test_screen_outside_unit_square():
    err = _err(_replace(MINIMAL, 'subject = "alice"', 'subject = "alice"\nscreen = [0.5, 1.2]'))
    assert err.key == "drones[0].framing[0].screen[1]"
    assert err.problem == "expected float <= 1.0, got 1.2"


def test_path_times_must_increase():
    err = _err(_replace(MINIMAL, 'name = "alice"', 'name = "alice"\npath = [[0, 0, 0, 1], [5, 1, 0, 1], [5, 2, 0, 1]]'))
    assert err.key == "subjects[0].path[2][0]" and "strictly increasing" in err.problem


def test_bad_enum_and_vehicle_ranges():
    err = _err(MINIMAL + '\n[options]\ncoordination = "anarchy"\n')
    assert err.key == "options.coordination" and "anarchy" in err.problem
    err = _err(MINIMAL + "\n[vehicle]\nz_min = 13\n")
    assert err.key == "vehicle.z_min" and "z_max" in err.problem
    err = _err(MINIMAL + "\n[solver]\nqp_iter_max = 0\n")
    assert err.key == "solver.qp_iter_max" and ">= 1" in err.problem


def test_toml_syntax_error():
    err = _err(MINIMAL + "\nhorizon = = 3\n")
    assert err.key == ""
    assert "line" in err.problem
    assert str(err) == f"t.toml: {err.problem}"


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ShotError) as info:
        load_shot(path)
    err = info.value
    assert err.source == str(path) and err.key == ""
    assert str(err).startswith(f"{path}: cannot read: ")


def test_load_shot_from_file_names_the_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(MINIMAL + "\n[camera]\nfocal = 3\n")
    with pytest.raises(ShotError) as info:
        load_shot(str(path))
    assert str(info.value) == f"{path}: camera.focal: unknown key"
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe name")
    with pytest.raises(ShotError, match="cannot read"):
        load_shot(tmp_path / "bin.toml")


# --------------------------------------------------------------------------- garbage never escapes as anything else
_KEYS = st.sampled_from(
    ["name", "duration", "dt", "horizon", "camera", "subjects", "drones", "events", "obstacles", "options",
     "vehicle", "weights", "solver", "start", "rail", "framing", "subject", "screen", "path", "radii", "at",
     "drone", "land", "width", "fx", "input", "x", "\u00e9", "a.b", "[0]"]
)
_SCALARS = (
    st.none() | st.booleans() | st.integers(min_value=-(2**70), max_value=2**70) | st.floats()
    | st.text(max_size=5) | st.datetimes() | st.dates() | st.times()
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_KEYS | st.text(max_size=3), inner, max_size=4),
    max_leaves=20,
)
_BASE_DICT = tomllib.loads(TWO)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


_ALL_PATHS = [p for p in _paths(_BASE_DICT) if p]


def _mutated(path, value):
    import copy

    data = copy.deepcopy(_BASE_DICT)
    node = data
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return data


def _only_shot_errors(data):
    try:
        shot = shot_from_dict(data, source="fuzz")
    except ShotError as err:
        assert "\n" not in str(err) and str(err).startswith("fuzz: ")
    else:
        assert isinstance(shot, Shot)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_VALUES)
def test_garbage_only_raises_shot_error(data):
    _only_shot_errors(data)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(_ALL_PATHS), _VALUES)
def test_mutated_shot_only_raises_shot_error(path, value):
    _only_shot_errors(_mutated(path, value))


@pytest.mark.parametrize("name", ["cam/1", "cam 1", "cam*", "@cam"])
def test_names_that_cannot_be_zenoh_key_chunks_are_refused(name):
    text = MINIMAL.replace('name = "cam1"', f'name = "{name}"')
    assert f'name = "{name}"' in text
    with pytest.raises(ShotError) as info:
        loads_shot(text)
    assert info.value.key == "drones[0].name" and "Zenoh key" in info.value.problem


# --------------------------------------------------------------------------- the flight volume
def test_the_default_flight_volume_is_around_what_the_shot_places_and_the_altitude_band():
    shot = loads_shot(MINIMAL)
    (x0, y0, z0), (x1, y1, z1) = shot.flight_volume()
    assert (x0, x1) == (-14.0, 14.0) and (z0, z1) == (shot.vehicle.z_min, shot.vehicle.z_max)
    assert y0 <= -10.0 and y1 >= 10.0


def test_a_bounds_table_is_the_flight_volume_and_rails_must_stay_in_it():
    shot = loads_shot(MINIMAL + "\n[bounds]\nmin = [-5, -5, 0.5]\nmax = [5, 5, 4]\n")
    assert shot.flight_volume() == ((-5.0, -5.0, 0.5), (5.0, 5.0, 4.0))
    err = _err(MINIMAL + "\n[bounds]\nmin = [-3, -5, 0.5]\nmax = [5, 5, 4]\n")
    assert err.key == "drones[0].rail" and "outside the shot's flight volume" in err.problem
    err = _err(MINIMAL + "\n[bounds]\nmin = [5, -5, 0.5]\nmax = [-5, 5, 4]\n")
    assert err.key == "bounds.min[0]"


def test_a_rail_below_the_altitude_band_or_with_too_many_points_is_refused():
    err = _err(_replace(MINIMAL, "rail = [[-4, 0, 2], [4, 0, 2]]", "rail = [[-4, 0, 2], [4, 0, -5]]"))
    assert err.key == "drones[0].rail" and "point 1" in err.problem
    many = ", ".join(f"[{-4 + 8 * k / 1000:.4f}, 0, 2]" for k in range(1001))
    err = _err(_replace(MINIMAL, "rail = [[-4, 0, 2], [4, 0, 2]]", f"rail = [{many}]"))
    assert "at most 1000 points" in err.problem
