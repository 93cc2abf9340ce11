"""The director studio's pure logic (studio/director/: edits.py, picture.py, live_scene.py, drafts.py): rails from gizmo
moves, framing goals from clicks on a camera's picture, the live scene from messages, and shot drafts written as TOML
that the shot loader reads back."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from msgspec.structs import replace

from protocol import messages as m
from protocol.shot import Camera, Framing, builtin_shot_names, loads_shot, resolve_shot
from studio.director import drafts, edits, live_scene, picture
from studio.director.edits import DirectorError
from studio.live.scene import LiveScene
from vehicle.camera import camera_axes, camera_pose, intrinsics_of, project
from vehicle.model import hover_state

INTR = intrinsics_of(Camera())


def _ray_through_pixel(x, u, v):
    """(origin, direction) of the ray from the drone's camera through full-resolution pixel (u, v)."""
    _, _, fx, fy, cx, cy = INTR
    p, heading, tilt = camera_pose(np.asarray(x, float))
    right, down, forward = (np.asarray(a, float).reshape(3) for a in camera_axes(float(heading), float(tilt)))
    d = forward + right * (u - cx) / fx + down * (v - cy) / fy
    return np.asarray(p, float).reshape(3), d


# --------------------------------------------------------------------------- rails
def test_a_moved_rail_point_replaces_only_that_point():
    rail = [(0.0, 0.0, 2.0), (4.0, 0.0, 2.0), (8.0, 1.0, 2.0)]
    assert edits.move_point(rail, 1, np.array([4.0, 1.0, 2.5])) == [(0.0, 0.0, 2.0), (4.0, 1.0, 2.5), (8.0, 1.0, 2.0)]
    with pytest.raises(edits.DirectorError, match="no point 3"):
        edits.move_point(rail, 3, (0, 0, 0))
    with pytest.raises(edits.DirectorError, match="finite"):
        edits.move_point(rail, 0, (0, math.nan, 0))


def test_points_are_added_half_way_or_one_segment_on_and_a_rail_keeps_its_minimum():
    rail = [(0.0, 0.0, 2.0), (4.0, 0.0, 2.0)]
    assert edits.insert_point(rail, 0) == [(0.0, 0.0, 2.0), (2.0, 0.0, 2.0), (4.0, 0.0, 2.0)]
    assert edits.insert_point(rail, 1)[-1] == (8.0, 0.0, 2.0)
    with pytest.raises(edits.DirectorError, match="at least 2"):
        edits.remove_point(rail, 0)
    loop = [(0.0, 0.0, 2.0), (4.0, 0.0, 2.0), (4.0, 4.0, 2.0)]
    with pytest.raises(edits.DirectorError, match="closed rail keeps at least 3"):
        edits.remove_point(loop, 0, closed=True)
    assert edits.remove_point(loop, 1) == [(0.0, 0.0, 2.0), (4.0, 4.0, 2.0)]


def test_the_commands_are_the_ones_skyrail_set_sends():
    rail = edits.rail_command("cam1", [(0, 0, 2), (1, 0, 2), (1, 1, 2)], "r1", closed=True)
    assert rail == m.RailCmd(drone="cam1", points=[(0.0, 0.0, 2.0), (1.0, 0.0, 2.0), (1.0, 1.0, 2.0)], request_id="r1",
                             closed=True)
    f = edits.framing_command("cam2", "bob", "r2", screen=(0.25, 0.75))
    assert f == m.FramingCmd(drone="cam2", subject="bob", screen=(0.25, 0.75), request_id="r2")
    assert f.distance is None and f.weight is None   # only what the director changed
    assert edits.framing_command("cam2", "bob", "r3", weight=0).weight == 0.0
    assert edits.land_command("cam1", "r4") == m.LandCmd(drone="cam1", request_id="r4", now=True)


# --------------------------------------------------------------------------- the picture in the scene
@settings(max_examples=40)
@given(st.floats(-3.1, 3.1), st.floats(-1.2, 0.25), st.floats(0.0, 855.0), st.floats(0.0, 479.0), st.floats(0.5, 4.0))
def test_a_click_through_a_pixel_of_the_picture_is_that_pixels_fraction_of_the_image(yaw, tilt, u, v, depth):
    x = hover_state((1.0, -2.0, 2.5), yaw, tilt)
    panel = picture.camera_panel(x, INTR, depth)
    origin, direction = _ray_through_pixel(x, u, v)
    hit = picture.panel_hit(panel, origin, direction)
    assert hit is not None
    assert hit[0] == pytest.approx(u / INTR[0], abs=1e-6) and hit[1] == pytest.approx(v / INTR[1], abs=1e-6)
    # the same from a viewer standing behind the camera, looking through the same point of the panel
    point = origin + depth * direction   # on the panel: `direction` has a forward component of 1
    back = origin - 2.0 * direction / np.linalg.norm(direction) + np.array([0.1, -0.2, 0.05])
    hit2 = picture.panel_hit(panel, back, point - back)
    assert hit2 == pytest.approx(hit, abs=1e-6)


def test_a_click_beside_or_behind_the_picture_misses_it():
    x = hover_state((0.0, 0.0, 2.0), 0.0, 0.0)
    panel = picture.camera_panel(x, INTR, 1.5)
    origin, direction = _ray_through_pixel(x, -200.0, 240.0)   # left of the image
    assert picture.panel_hit(panel, origin, direction) is None
    origin, direction = _ray_through_pixel(x, 400.0, 240.0)
    assert picture.panel_hit(panel, origin, -direction) is None    # looking away from it


def test_a_framing_goal_placed_by_a_click_is_where_the_planner_projects_it():
    x = hover_state((0.0, 0.0, 2.0), 0.4, -0.3)
    panel = picture.camera_panel(x, INTR, 1.5)
    origin, direction = _ray_through_pixel(x, 300.0, 150.0)
    screen = picture.panel_hit(panel, origin, direction)
    u, v, depth = project(x, origin + 7.0 * direction, INTR)    # a subject there sits on that pixel
    assert depth > 0 and (u / INTR[0], v / INTR[1]) == pytest.approx(screen, abs=1e-6)


def test_looking_through_a_camera_centres_its_picture_and_fills_the_height_by_the_margin():
    x = hover_state((2.0, 1.0, 3.0), 1.0, -0.2)
    pos, look, up, fov = picture.look_through(x, INTR, 1.5, margin=1.25)
    panel = picture.camera_panel(x, INTR, 1.5)
    assert look == pytest.approx(panel.position)
    dist = np.linalg.norm(np.asarray(look) - np.asarray(pos))
    assert 2 * dist * math.tan(fov / 2) == pytest.approx(1.25 * panel.height_m, rel=1e-3)
    # up is the picture's up; the look-at point is the picture's centre, off the optical axis by (W/2 - cx, H/2 - cy)
    assert np.asarray(up) @ (np.asarray(look) - np.asarray(pos)) / dist == pytest.approx(0.0, abs=1e-3)


# --------------------------------------------------------------------------- the live scene
def test_the_directors_table_and_labels_are_a_view_of_the_live_scene():
    """The director's status table (live_scene.py) over the one live scene (studio/live/scene.py, tested in
    tests/test_live_scene.py): alive, stale, tick, status, solve time, framing error and the token."""
    shot = resolve_shot("demo")
    live = LiveScene(shot)
    x = list(hover_state((1.0, 2.0, 3.0)))
    live.on_message(m.DroneStateMsg(drone="cam1", tick=4, t=0.2, x=x, flying_state="hovering"), 10.0)
    live.on_message(m.TokenMsg(shot="s", tick=5, holder="cam2", seq=1, deadline_s=0.05), 10.0)
    live.on_message(m.SolveStatsMsg(drone="cam2", tick=5, solve_ms=3.5, status="ok", framing_px=12.0), 10.0)
    live.on_alive("cam1", True, 10.0)
    table = live_scene.status_markdown(live, 10.1)
    assert "**token:** cam2" in table and "| cam2 (token) | no | 5 | ok | 3.5 | 12 |" in table
    assert "| cam1 | yes | 4 | - | - | - |" in table
    later = live_scene.status_markdown(live, 11.5)     # cam1 alive but silent, the token not heard of: nobody's
    assert "**token:** -" in later and "| cam1 | stale | 4 |" in later and "| cam2 | no | 5 |" in later


# --------------------------------------------------------------------------- drafts
def test_a_two_drone_shot_authored_from_nothing_is_written_as_toml_the_loader_reads_back():
    draft = drafts.new_draft("authored", 3.0)
    with pytest.raises(edits.DirectorError, match="at least one drone"):
        drafts.draft_toml(draft)
    assert drafts.add_drone(draft) == "cam1"     # adds the actor it frames
    assert drafts.add_drone(draft) == "cam2"
    assert drafts.add_subject(draft) == "actor2"
    drafts.add_obstacle(draft, (0.0, 6.0, 1.0))
    drafts.move_rail_point(draft, "cam1", 0, (-4.0, -5.5, 2.5))
    text = drafts.draft_toml(draft)
    shot = loads_shot(text)
    assert shot.name == "authored" and [d.name for d in shot.drones] == ["cam1", "cam2"]
    assert shot.drones[0].rail[0] == (-4.0, -5.5, 2.5) and shot.drones[1].framing[0].subject == "actor1"
    assert len(shot.obstacles) == 1 and [s.name for s in shot.subjects] == ["actor1", "actor2"]
    assert shot == drafts.draft_shot(draft)


@pytest.mark.parametrize("name", builtin_shot_names())
def test_every_shipped_shot_opened_and_saved_unchanged_is_the_same_shot(name):
    shot = resolve_shot(name)
    assert loads_shot(drafts.draft_toml(drafts.draft_from_shot(shot))) == shot


def test_framing_goals_are_changed_or_added_field_by_field_and_drones_removed():
    draft = drafts.new_draft("goals", 4.0)
    drafts.add_drone(draft)
    drafts.add_subject(draft)
    assert drafts.set_goal(draft, "cam1", "actor1", screen=(0.25, 0.6)) == Framing(subject="actor1", screen=(0.25, 0.6),
                                                                                  distance=5.0)
    drafts.set_goal(draft, "cam1", "actor2", distance=3.0, weight=0.5)     # a second goal
    shot = drafts.draft_shot(draft)
    assert [(f.subject, f.screen, f.distance, f.weight) for f in shot.drones[0].framing] == [
        ("actor1", (0.25, 0.6), 5.0, 1.0), ("actor2", (0.5, 0.5), 3.0, 0.5)]
    with pytest.raises(edits.DirectorError, match="no actor 'zed'"):
        drafts.set_goal(draft, "cam1", "zed", weight=1.0)
    with pytest.raises(edits.DirectorError, match="no drone 'cam9'"):
        drafts.remove_drone(draft, "cam9")
    drafts.remove_drone(draft, "cam1")
    with pytest.raises(edits.DirectorError, match="at least one drone"):
        drafts.draft_shot(draft)


def test_a_draft_drone_starts_hovering_where_it_is_placed_and_actors_walk_their_paths():
    draft = drafts.new_draft("walk", 4.0)
    drafts.add_drone(draft)
    d, s = draft.drones[0], draft.subjects[0]
    x = drafts.start_state(d)
    shot = drafts.draft_shot(draft)
    assert np.allclose(x, hover_state(shot.drones[0].start, shot.drones[0].yaw, shot.drones[0].gimbal_tilt))
    assert s == shot.subjects[0] and s.position(4.0) == (1.5, 0.0, 1.0)   # it walks 3 m along +x over the shot
    # the new camera looks at the actor it frames: the actor sits near the middle of its first picture
    u, v, depth = project(x, np.asarray(s.position(0.0)), INTR)
    assert depth > 0 and abs(u / INTR[0] - 0.5) < 0.1 and 0.3 < v / INTR[1] < 0.9


def test_the_gizmos_let_go_move_starts_waypoints_obstacles_and_rail_points_of_the_draft_only():
    draft = drafts.new_draft("moves", 4.0)
    drafts.add_drone(draft)
    drafts.add_obstacle(draft)
    before = drafts.draft_shot(draft)
    drafts.move_start(draft, "cam1", np.array([0.5, -4.0, 2.5]))
    drafts.move_waypoint(draft, "actor1", 1, (2.0, 0.5, 1.0))
    drafts.move_obstacle(draft, 0, (1.0, 5.0, 1.0))
    drafts.move_rail_point(draft, "cam1", 1, (2.0, -5.0, 2.0))
    shot = drafts.draft_shot(draft)
    assert shot.drones[0].start == (0.5, -4.0, 2.5) and shot.drones[0].rail[1] == (2.0, -5.0, 2.0)
    assert shot.subjects[0].path[1] == (4.0, 2.0, 0.5, 1.0)     # the waypoint keeps its time
    assert shot.obstacles[0].center == (1.0, 5.0, 1.0)
    assert shot.drones[0].rail[0] == before.drones[0].rail[0] and shot.subjects[0].path[0] == before.subjects[0].path[0]
    with pytest.raises(DirectorError, match="no drone 'cam9'"):
        drafts.move_start(draft, "cam9", (0, 0, 0))


def test_a_bad_draft_says_which_key_is_wrong():
    draft = drafts.new_draft("bad")
    drafts.add_drone(draft)
    draft.drones[0] = replace(draft.drones[0], framing=[Framing(subject="nobody")])
    with pytest.raises(edits.DirectorError, match="nobody"):
        drafts.draft_shot(draft)
    draft = drafts.draft_from_shot(resolve_shot("demo"))
    draft.base = replace(draft.base, dt=-1.0)
    with pytest.raises(edits.DirectorError, match="dt"):
        drafts.draft_toml(draft)


def test_in_a_secured_studio_the_director_presents_the_operators_certificate():
    from studio.cli import build_parser

    args = build_parser().parse_args(["director", "demo", "--secure", "certs"])
    assert args.default_identity == "operator" and args.identity is None
    args = build_parser().parse_args(["demo", "--director", "--director-port", "0"])
    assert args.director and args.director_port == 0


def test_a_page_of_its_own_draws_on_its_client_shares_the_mode_and_shows_nothing_once_gone():
    from types import SimpleNamespace

    from studio.director.page import ClientPage, Page

    studio = Page("author")
    studio.server = SimpleNamespace(gui="every page's panel", scene="every page's scene")
    client = SimpleNamespace(gui="its panel", scene="its scene")
    page = ClientPage(studio, client)
    page.last = SimpleNamespace(content="**last edit** -")
    assert (page.gui, page.scene, studio.gui, studio.scene) == ("its panel", "its scene", "every page's panel",
                                                                "every page's scene")
    assert page.lock is studio.lock and page.server is studio.server
    studio.mode = "live"
    assert page.mode == "live"
    page.tell("**last edit** saved a.toml")
    assert page.last.content == "**last edit** saved a.toml" and studio.last is None   # its own line, not the studio's
    page.gone = True
    page.tell("**last edit** saved b.toml")
    assert not page.open and page.last.content == "**last edit** saved a.toml"
    page.gone, studio.server = False, None
    assert not page.open   # the studio stopped


# --------------------------------------------------------------------------- every field of a draft, checked by the loader
def _two_point_draft():
    draft = drafts.new_draft("fields", 4.0)
    drafts.add_drone(draft)
    drafts.add_obstacle(draft)
    return draft


def test_a_drones_values_are_set_and_a_bad_one_is_refused_with_the_loaders_line_leaving_the_draft_as_it_was():
    draft = _two_point_draft()
    d = drafts.set_drone(draft, "cam1", radius=0.55, yaw=0.3, gimbal_tilt=-0.4, speed=1.5)
    assert (d.radius, d.yaw, d.gimbal_tilt, d.speed) == (0.55, 0.3, -0.4, 1.5)
    before = drafts.draft_shot(draft)
    with pytest.raises(DirectorError, match=r"^the draft: drones\[0\]\.radius: expected float > 0\.0, got -1\.0$"):
        drafts.set_drone(draft, "cam1", radius=-1.0)
    with pytest.raises(DirectorError, match=r"drones\[0\]\.gimbal_tilt: must be within the vehicle's gimbal range"):
        drafts.set_drone(draft, "cam1", gimbal_tilt=1.0)
    with pytest.raises(DirectorError, match="not one of its values"):
        drafts.set_drone(draft, "cam1", start=(0.0, 0.0, 2.0))
    assert drafts.draft_shot(draft) == before


def test_a_rail_is_closed_once_it_has_three_points_and_then_keeps_them():
    draft = _two_point_draft()
    with pytest.raises(DirectorError, match=r"drones\[0\]\.rail: a closed rail needs at least 3 distinct points, got 2"):
        drafts.set_drone(draft, "cam1", closed=True)
    assert not draft.drones[0].closed
    assert drafts.add_rail_point(draft, "cam1") == 2
    assert drafts.set_drone(draft, "cam1", closed=True).closed
    with pytest.raises(DirectorError, match="closed rail keeps at least 3"):
        drafts.remove_rail_point(draft, "cam1", 0)
    shot = loads_shot(drafts.draft_toml(draft))
    assert shot.drones[0].closed and len(shot.drones[0].rail) == 3


def test_actor_radii_waypoint_times_and_obstacle_radii_are_set_and_checked():
    draft = _two_point_draft()
    assert drafts.set_subject(draft, "actor1", radii=(0.5, 0.6, 1.1)).radii == (0.5, 0.6, 1.1)
    drafts.set_waypoint_time(draft, "actor1", 1, 3.0)
    assert drafts.set_obstacle(draft, 0, radii=(1.0, 2.0, 0.5)).radii == (1.0, 2.0, 0.5)
    shot = drafts.draft_shot(draft)
    assert shot.subjects[0].radii == (0.5, 0.6, 1.1) and shot.subjects[0].path[1][0] == 3.0
    assert shot.obstacles[0].radii == (1.0, 2.0, 0.5)
    with pytest.raises(DirectorError, match=r"subjects\[0\]\.radii\[2\]: expected float > 0\.0, got 0\.0"):
        drafts.set_subject(draft, "actor1", radii=(0.5, 0.5, 0.0))
    with pytest.raises(DirectorError, match=r"subjects\[0\]\.path\[1\]\[0\]: waypoint times must be strictly increasing"):
        drafts.set_waypoint_time(draft, "actor1", 1, 0.0)
    with pytest.raises(DirectorError, match=r"subjects\[0\]\.path\[0\]\[0\]: expected float >= 0\.0"):
        drafts.set_waypoint_time(draft, "actor1", 0, -1.0)
    with pytest.raises(DirectorError, match=r"obstacles\[0\]\.radii\[0\]: expected float > 0\.0"):
        drafts.set_obstacle(draft, 0, radii=(-1.0, 1.0, 1.0))
    with pytest.raises(DirectorError, match="no obstacle 3"):
        drafts.set_obstacle(draft, 3, radii=(1.0, 1.0, 1.0))
    assert drafts.draft_shot(draft) == shot
    drafts.remove_obstacle(draft, 0)
    assert drafts.draft_shot(draft).obstacles == []


def test_a_framing_goals_screen_target_outside_the_picture_is_refused():
    draft = _two_point_draft()
    assert drafts.set_goal(draft, "cam1", "actor1", screen=(0.3, 0.6)).screen == (0.3, 0.6)
    with pytest.raises(DirectorError, match=r"drones\[0\]\.framing\[0\]\.screen\[0\]: expected float <= 1\.0, got 1\.5"):
        drafts.set_goal(draft, "cam1", "actor1", screen=(1.5, 0.5))
    with pytest.raises(DirectorError, match=r"drones\[0\]\.framing\[0\]\.distance: expected float > 0\.0"):
        drafts.set_goal(draft, "cam1", "actor1", distance=0.0)
    assert draft.goal("cam1", "actor1").screen == (0.3, 0.6)


def test_camera_intrinsics_vehicle_limits_and_the_other_settings_are_set_as_the_loader_reads_them():
    draft = _two_point_draft()
    assert drafts.set_setting(draft, "camera", "fx", 500) == 500.0          # as the file's 500 reads
    assert drafts.set_setting(draft, "camera", "width", 640) == 640
    assert drafts.set_setting(draft, "vehicle", "max_speed", 1.5) == 1.5
    assert drafts.set_setting(draft, "weights", "input", [1, 2, 3, 4, 5, 6]) == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert drafts.set_setting(draft, "options", "coordination", "priority") == "priority"
    assert drafts.set_setting(draft, "", "horizon", 15) == 15
    assert drafts.setting_choices("options", "coordination") == ("consensus", "priority", "none")
    assert drafts.setting_choices("camera", "fx") is None
    shot = drafts.draft_shot(draft)
    assert (shot.camera.fx, shot.camera.width, shot.vehicle.max_speed, shot.horizon) == (500.0, 640, 1.5, 15)
    for table, name, value, line in [
            ("camera", "width", 640.5, r"camera\.width: expected int, got float"),
            ("camera", "fy", 0.0, r"camera\.fy: expected float > 0\.0, got 0\.0"),
            ("vehicle", "z_min", 20.0, r"vehicle\.z_min: must be less than z_max \(12\.0\), got 20\.0"),
            ("vehicle", "max_tilt", math.inf, r"vehicle\.max_tilt: must be a finite number"),
            ("options", "coordination", "vote", r"options\.coordination: invalid enum value 'vote'"),
            ("weights", "input", [1, 2], r"weights\.input: expected array of length 6, got 2"),
            ("", "dt", 5.0, r"dt: expected float <= 1\.0, got 5\.0"),
            ("", "horizon", 1, r"horizon: expected int >= 2, got 1")]:
        with pytest.raises(DirectorError, match=r"^the draft: " + line):
            drafts.set_setting(draft, table, name, value)
    with pytest.raises(DirectorError, match="no setting"):
        drafts.set_setting(draft, "camera", "zoom", 2.0)
    assert drafts.draft_shot(draft) == shot
    assert loads_shot(drafts.draft_toml(draft)) == shot


def test_a_draft_with_no_drone_yet_still_has_its_values_checked():
    draft = drafts.new_draft("empty", 4.0)
    drafts.add_subject(draft)
    with pytest.raises(DirectorError, match=r"subjects\[0\]\.radii\[0\]: expected float > 0\.0"):
        drafts.set_subject(draft, "actor1", radii=(-1.0, 1.0, 1.0))
    with pytest.raises(DirectorError, match=r"camera\.fx: expected float > 0\.0"):
        drafts.set_setting(draft, "camera", "fx", -2.0)
    assert drafts.set_setting(draft, "camera", "fx", 600.0) == 600.0   # kept, though the draft does not load yet


def test_events_are_added_by_time_checked_by_the_loader_removed_and_go_with_their_drone():
    draft = _two_point_draft()
    drafts.add_drone(draft)
    assert drafts.add_event(draft, 3.0, "cam1", "land") == 0
    assert drafts.add_event(draft, 1.0, "cam2", "framing", subject="actor1", screen=(0.7, 0.5), distance=3.0) == 0
    assert drafts.add_event(draft, 2.0, "cam1", "rail back") == 1
    shot = loads_shot(drafts.draft_toml(draft))
    assert [(e.at, e.drone) for e in shot.events] == [(1.0, "cam2"), (2.0, "cam1"), (3.0, "cam1")]
    assert shot.events[0].framing[0].screen == (0.7, 0.5) and shot.events[0].framing[0].distance == 3.0
    assert shot.events[1].rail == list(reversed(shot.drones[0].rail)) and shot.events[2].land
    assert drafts.event_line(shot.events[0]) == "1 s cam2: frame actor1 screen [0.7, 0.5], distance 3 m"
    assert drafts.event_line(shot.events[2]) == "3 s cam1: land"
    with pytest.raises(DirectorError, match=r"events\[3\]\.at: must be at most duration \(4\.0 s\), got 9\.0"):
        drafts.add_event(draft, 9.0, "cam1", "land")
    with pytest.raises(DirectorError, match=r"events\[0\]\.at: expected float >= 0\.0"):
        drafts.add_event(draft, -1.0, "cam1", "land")
    with pytest.raises(DirectorError, match=r"events\[1\]\.framing\[0\]\.subject: unknown subject 'zed'"):
        drafts.add_event(draft, 1.5, "cam1", "framing", subject="zed")
    with pytest.raises(DirectorError, match=r"events\[1\]\.framing\[0\]\.screen\[1\]: expected float <= 1\.0"):
        drafts.add_event(draft, 1.5, "cam1", "framing", subject="actor1", screen=(0.5, 2.0))
    with pytest.raises(DirectorError, match="command is one of"):
        drafts.add_event(draft, 1.5, "cam1", "dance")
    with pytest.raises(DirectorError, match="no drone 'cam9'"):
        drafts.add_event(draft, 1.5, "cam9", "land")
    assert drafts.draft_shot(draft) == shot
    drafts.remove_event(draft, 1)
    assert [e.at for e in drafts.draft_shot(draft).events] == [1.0, 3.0]
    drafts.remove_drone(draft, "cam2")   # its events go with it: what is left loads
    assert [(e.at, e.drone) for e in drafts.draft_shot(draft).events] == [(3.0, "cam1")]
    with pytest.raises(DirectorError, match="no event 5"):
        drafts.remove_event(draft, 5)


@pytest.mark.parametrize("name", builtin_shot_names())
def test_every_shipped_shot_round_trips_through_every_setting_set_to_its_own_value(name):
    """Open -> save gives the same shot (above); so does setting each value of the page to what it shows (the
    setter reads a value as the loader does, so the page's own value never changes the shot)."""
    shot = resolve_shot(name)
    draft = drafts.draft_from_shot(shot)
    for table, names in drafts.SETTINGS.items():
        for n in names:
            value = getattr(getattr(shot, table), n) if table else getattr(shot, n)
            drafts.set_setting(draft, table, n, value)
    for d in shot.drones:
        drafts.set_drone(draft, d.name, **{f: getattr(d, f) for f in drafts.DRONE_FIELDS})
    assert loads_shot(drafts.draft_toml(draft)) == shot


def test_a_marker_on_a_picture_is_at_its_goals_screen_and_let_go_gives_the_screen_it_is_at():
    x = hover_state((0.0, 0.0, 2.0), 0.4, -0.3)
    panel = picture.camera_panel(x, INTR, 1.5)
    local = picture.on_panel(panel, (0.3, 0.62))
    assert picture.screen_on_panel(panel, local) == pytest.approx((0.3, 0.62))
    # in the world, the marker sits where a click on the picture at that screen would land
    world = np.asarray(panel.position) + picture._rotation(panel.wxyz) @ np.array([local[0], local[1], 0.0])  # on it
    origin, direction = _ray_through_pixel(x, 0.3 * INTR[0], 0.62 * INTR[1])
    assert picture.panel_hit(panel, origin, world - origin) == pytest.approx((0.3, 0.62), abs=1e-3)
    assert picture.screen_on_panel(panel, (panel.width_m, -panel.height_m, 0.0)) == (1.0, 0.0)   # kept on the picture


def test_a_setting_is_shown_and_typed_as_the_shot_file_holds_it():
    draft = _two_point_draft()
    assert drafts.setting_text(draft, "camera", "fx") == "537.3" and drafts.setting_text(draft, "solver", "cache_dir") == ""
    assert drafts.setting_text(draft, "weights", "input") == "[1.0, 5.0, 5.0, 0.5, 0.5, 0.5]"
    assert drafts.set_setting_text(draft, "vehicle", "max_speed", "1.8") == 1.8
    assert drafts.set_setting_text(draft, "weights", "input_rate", "[1, 1, 1, 1, 1, 1]") == (1.0,) * 6
    assert drafts.set_setting_text(draft, "options", "mutual_visibility", "false") is False
    assert drafts.set_setting_text(draft, "options", "coordination", "none") == "none"
    assert drafts.set_setting_text(draft, "solver", "cache_dir", "/tmp/c") == "/tmp/c"
    assert drafts.set_setting_text(draft, "solver", "cache_dir", "") is None
    with pytest.raises(DirectorError, match=r"^the draft: camera\.height: expected int, got float$"):
        drafts.set_setting_text(draft, "camera", "height", "480.5")
    with pytest.raises(DirectorError, match=r"^vehicle\.max_vz: not a value a shot file holds: 'fast'$"):
        drafts.set_setting_text(draft, "vehicle", "max_vz", "fast")
    assert drafts.draft_shot(draft).vehicle.max_speed == 1.8


def test_drones_and_actors_are_renamed_with_what_refers_to_them_and_a_bad_name_is_the_loaders():
    draft = _two_point_draft()
    drafts.add_drone(draft)
    drafts.add_event(draft, 1.0, "cam1", "framing", subject="actor1", screen=(0.4, 0.5))
    drafts.rename_drone(draft, "cam1", "wide")
    drafts.rename_subject(draft, "actor1", "alice")
    shot = loads_shot(drafts.draft_toml(draft))
    assert [d.name for d in shot.drones] == ["wide", "cam2"] and [s.name for s in shot.subjects] == ["alice"]
    assert [f.subject for d in shot.drones for f in d.framing] == ["alice", "alice"]
    assert (shot.events[0].drone, shot.events[0].framing[0].subject) == ("wide", "alice")
    with pytest.raises(DirectorError, match=r"drones\[1\]\.name: duplicate drone name 'cam2'"):
        drafts.rename_drone(draft, "wide", "cam2")
    with pytest.raises(DirectorError, match=r"^the draft: subjects\[0\]\.name: "):
        drafts.rename_subject(draft, "alice", "a/b")      # a Zenoh key chunk
    with pytest.raises(DirectorError, match=r"subjects\[0\]\.name: expected str of length >= 1"):
        drafts.rename_subject(draft, "alice", "")
    assert drafts.draft_shot(draft) == shot


def test_waypoints_are_added_walking_on_and_removed_down_to_one():
    draft = _two_point_draft()                       # actor1 walks 3 m along +x over 4 s
    assert drafts.add_waypoint(draft, "actor1") == 2
    assert draft.subjects[0].path[2] == (5.0, 2.25, 0.0, 1.0)   # a second on, at its last pace (0.75 m/s)
    drafts.remove_waypoint(draft, "actor1", 0)
    drafts.remove_waypoint(draft, "actor1", 0)
    assert [w[0] for w in drafts.draft_shot(draft).subjects[0].path] == [5.0]
    with pytest.raises(DirectorError, match="keeps at least one waypoint"):
        drafts.remove_waypoint(draft, "actor1", 0)
    assert drafts.add_waypoint(draft, "actor1") == 1 and draft.subjects[0].path[1] == (6.0, 3.25, 0.0, 1.0)


def test_the_flight_volume_is_given_as_an_inline_table_or_left_to_its_default():
    draft = _two_point_draft()
    assert drafts.setting_text(draft, "", "bounds") == ""
    drafts.set_setting_text(draft, "", "bounds", "{ min = [-20, -20, 0.3], max = [20, 20, 6] }")
    assert drafts.setting_text(draft, "", "bounds") == "{ min = [-20.0, -20.0, 0.3], max = [20.0, 20.0, 6.0] }"
    assert drafts.draft_shot(draft).flight_volume() == ((-20.0, -20.0, 0.3), (20.0, 20.0, 6.0))
    with pytest.raises(DirectorError, match=r"drones\[0\]\.rail: rail point 0 .* is outside the shot's flight volume"):
        drafts.set_setting_text(draft, "", "bounds", "{ min = [-1, -1, 0.3], max = [1, 1, 6] }")
    with pytest.raises(DirectorError, match=r"bounds\.min\[2\]: must be less than bounds\.max\[2\]"):
        drafts.set_setting_text(draft, "", "bounds", "{ min = [-20, -20, 7], max = [20, 20, 6] }")
    with pytest.raises(DirectorError, match=r"bounds\.max: missing required key"):
        drafts.set_setting_text(draft, "", "bounds", "{ min = [-20, -20, 7] }")
    drafts.set_setting_text(draft, "", "bounds", "")
    assert drafts.draft_shot(draft).bounds is None
