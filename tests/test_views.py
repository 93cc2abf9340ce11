"""Tests of the report's camera views (studio/report/views.py), the real-time cut (studio/report/video.py)
and index.html (studio/report/html_report.py).

The shot is short (20 ticks, uncompiled solver) but has what a view must show: two cameras,
one framing one actor and one framing two, a static obstacle, and the other drone.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import ndimage

from agent.simulate import run_shot
from studio.measure.metrics import compute_metrics, framing_errors, subject_positions, write_metrics
from studio.report.video import tile, video_frames, video_info
from studio.report.views import MARKER_COLOR, TARGET_COLOR, CameraRenderer, Ellipsoid, render_shot, write_visual_report
from tests.helpers import shot_from_toml
from vehicle.camera import intrinsics_of, pixel_error, project
from vehicle.model import hover_state

SHOT = shot_from_toml("""
name = "views test"
duration = 1.0
dt = 0.05
horizon = 10

[[subjects]]
name = "alice"
radii = [0.6, 0.6, 1.0]
path = [[0.0, -1.0, 0.75, 1.0], [1.0, -0.5, 0.75, 1.0]]

[[subjects]]
name = "bob"
radii = [0.6, 0.6, 1.0]
path = [[0.0, -1.0, -0.75, 1.0], [1.0, -0.5, -0.75, 1.0]]

[[drones]]
name = "cam1"
start = [-1.0, 4.5, 2.0]
yaw = -1.5708
gimbal_tilt = -0.26
rail = [[-5.0, 4.5, 2.0], [5.0, 4.5, 2.0]]

[[drones.framing]]
subject = "alice"
screen = [0.5, 0.5]
distance = 3.9

[[drones]]
name = "cam2"
start = [-6.0, 0.0, 3.0]
gimbal_tilt = -0.38
rail = [[-8.0, 0.0, 3.0], [-2.0, 0.0, 3.0]]

[[drones.framing]]
subject = "alice"
screen = [0.4, 0.5]
distance = 5.5

[[drones.framing]]
subject = "bob"
screen = [0.6, 0.5]
distance = 5.5

[[obstacles]]
center = [1.5, 1.5, 1.0]
radii = [0.4, 0.4, 1.0]
""")


@pytest.fixture(scope="module")
def log():
    return run_shot(SHOT)


def blobs(image: np.ndarray, color: tuple[int, int, int]) -> list[np.ndarray]:
    """The connected regions of pixels of exactly `color`, as masks."""
    labels, n = ndimage.label(np.all(image == np.asarray(color, dtype=np.uint8), axis=-1))
    return [labels == k for k in range(1, n + 1)]


def crosshair_centers(image: np.ndarray) -> list[tuple[int, int]]:
    """(column, row) of every crosshair: where most of the crosshair's 28 arm pixels have the target colour.

    Template matching rather than blob shapes, so a subject's dot drawn over part of an arm
    (up to a third of it) does not move the answer.
    """
    gap, arm = 4, 10
    kernel = np.zeros((2 * arm + 1, 2 * arm + 1))
    for r in range(gap, arm + 1):
        kernel[arm, arm + r] = kernel[arm, arm - r] = kernel[arm + r, arm] = kernel[arm - r, arm] = 1
    mask = np.all(image == np.asarray(TARGET_COLOR, dtype=np.uint8), axis=-1).astype(float)
    score = ndimage.correlate(mask, kernel, mode="constant")
    rows, cols = np.nonzero(score >= 0.66 * kernel.sum())
    return sorted(zip(cols.tolist(), rows.tolist()))


def test_the_renderer_projects_with_camera_project():
    intr = intrinsics_of(SHOT.camera)
    r = CameraRenderer(intr)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = hover_state(rng.uniform(-5, 5, 3), rng.uniform(-3, 3), rng.uniform(-0.8, 0.2))
        x[9] = rng.uniform(-0.5, 0.5)  # pan
        pts = rng.uniform(-8, 8, (6, 3))
        got = r.project_many(x, pts)
        want = np.array([project(x, p, intr) for p in pts])
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-7)


def test_each_view_puts_the_subject_at_the_pixel_the_metrics_computed(log):
    intr = intrinsics_of(SHOT.camera)
    subjects = subject_positions(SHOT, log)
    per_drone = {d.name: framing_errors(d, subjects, intr) for d in log.drones}
    checked = 0
    for k, views in render_shot(SHOT, log):
        i = k + 1
        for view, trace in zip(views, log.drones):
            x = np.asarray(trace.states[i])
            framed = [sp for sp in trace.framing[k] if sp.weight > 0]
            # the numbers behind the picture are the metrics' own: camera.project and camera.pixel_error
            assert list(view.errors_px.values()) == per_drone[trace.name][k]
            for sp in framed:
                assert view.subjects[sp.subject] == project(x, np.asarray(subjects[sp.subject][i]), intr)
                assert view.errors_px[sp.subject] == pixel_error(x, subjects[sp.subject][i], sp.screen, intr)
            # ... and the picture shows them there: a magenta dot per framed subject, a crosshair per target
            markers = sorted(px for px in (view.marker_pixel(sp.subject) for sp in framed) if px is not None)
            assert len(markers) == len(framed), "the framed subjects are in the picture in this shot"
            dots = sorted(tuple(int(round(c)) for c in np.argwhere(mask).mean(axis=0)[::-1])
                          for mask in blobs(view.image, MARKER_COLOR))
            assert dots == markers, (trace.name, k)
            crosses = crosshair_centers(view.image)
            assert crosses == sorted(view.target_pixel(sp.subject) for sp in framed), (trace.name, k)
            checked += len(framed)
            # the pixel error read off the picture agrees with the metric to the picture's resolution
            sx, sy = view.scale
            for sp in framed:
                (mj, mi), (tj, ti) = view.marker_pixel(sp.subject), view.target_pixel(sp.subject)
                measured = math.hypot((mj - tj) / sx, (mi - ti) / sy)
                assert abs(measured - view.errors_px[sp.subject]) <= math.hypot(1 / sx, 1 / sy) + 1e-9
    assert checked == log.ticks * 3


def test_the_subject_is_drawn_where_it_projects_in_front_of_what_is_behind_it():
    intr = intrinsics_of(SHOT.camera)
    r = CameraRenderer(intr)
    x = hover_state([0.0, 0.0, 1.0], 0.0, 0.0)
    actor = Ellipsoid(np.array([4.0, 0.0, 1.0]), np.array([0.5, 0.5, 1.0]), (200, 80, 60))
    wall = Ellipsoid(np.array([9.0, 0.0, 1.0]), np.array([0.5, 3.0, 3.0]), (90, 90, 90))
    image, depth = r.render(x, [wall, actor])
    u, v, z = project(x, actor.center, intr)
    j, i = r.to_small(u, v, z)
    assert depth[i, j] == pytest.approx(4.0 - 0.5, abs=0.02)       # the actor's front surface
    assert image[i, j, 0] > image[i, j, 2]                          # in the actor's (reddish) colour
    # its silhouette is as wide as the pinhole says: 2 * fx * r / d at the reduced scale, within 2 px
    row = depth[i] < 4.0
    width_px = np.count_nonzero(row)
    expected = 2 * intr[2] * 0.5 / math.sqrt(4.0 ** 2 - 0.5 ** 2) * r.sx
    assert abs(width_px - expected) <= 2
    assert depth[i, 0] == np.inf or depth[i, 0] > 4.0               # the edge of the picture is not the actor


def test_the_cut_has_one_frame_per_tick_at_the_shot_rate_and_the_page_ties_it_together(log, tmp_path):
    metrics = compute_metrics(SHOT, log)
    write_metrics(tmp_path / "metrics.json", metrics)
    paths = write_visual_report(SHOT, log, metrics, tmp_path)
    assert [p.name for p in paths] == ["contact_sheet.png", "program_sheet.png", "cameras.mp4", "program.mp4",
                                       "index.html"]
    info = video_info(tmp_path / "cameras.mp4")
    assert info["frames"] == log.ticks == 20
    assert info["fps"] == pytest.approx(1.0 / SHOT.dt)
    assert info["size"] == (2 * 428 + 2, 240)
    program = video_info(tmp_path / "program.mp4")
    assert program["frames"] == 20 and program["size"] == (428, 240)
    # the program shows, at each tick, the camera the cut put on air (the nearer of the two side-by-side pictures)
    from studio.measure.cut import CutEntry, on_air
    air = on_air([CutEntry(e["t"], e["camera"], e["reason"]) for e in metrics["cut"]], 20, SHOT.dt)
    names = [d.name for d in log.drones]
    split, prog = video_frames(tmp_path / "cameras.mp4"), video_frames(tmp_path / "program.mp4")
    for k in (0, 10, 19):
        tiles = [split[k][:, i * 430:i * 430 + 428].astype(float) for i in range(2)]
        nearest = int(np.argmin([np.abs(prog[k].astype(float) - t).mean() for t in tiles]))
        assert names[nearest] == air[k]
    from PIL import Image

    with Image.open(tmp_path / "contact_sheet.png") as sheet:
        assert sheet.size == (6 * 428 + 7 * 4, 2 * 240 + 3 * 4)
    from studio.report.views import program_sheet_ticks

    with Image.open(tmp_path / "program_sheet.png") as sheet:   # one row: the cut's shots and evenly spaced moments
        assert len(program_sheet_ticks(air, 6)) == 6 and sheet.size == (6 * 428 + 7 * 4, 240 + 2 * 4)
    page = (tmp_path / "index.html").read_text()
    assert "<video src='cameras.mp4'" in page and "<img src='contact_sheet.png'" in page
    assert "<img src='program_sheet.png'" in page
    assert "<video src='program.mp4'" in page and "<h2>The cut</h2>" in page
    assert "top.png" not in page          # only pictures that exist are linked
    assert ">cam1<" in page and ">cam2<" in page and "metrics.json" in page
    rms = metrics["framing"]["cam2"]["rms_px"]
    assert f"{rms:.2f} px" in page
    assert json.loads((tmp_path / "metrics.json").read_text())["ticks"] == 20


def test_tile_lays_cameras_side_by_side_with_even_sizes():
    a = np.zeros((240, 428, 3), np.uint8)
    b = np.full((240, 428, 3), 255, np.uint8)
    out = tile([a, b, a])
    assert out.shape == (240, 3 * 428 + 2 * 2, 3) and out.shape[1] % 2 == 0
    assert np.all(out[:, 430:858] == 255) and np.all(out[:, :428] == 0)
    five = tile([a] * 5)
    assert five.shape == (2 * 240 + 2, 4 * 428 + 3 * 2, 3)


def test_the_program_sheet_shows_every_shot_on_air_and_fills_up_with_evenly_spaced_moments():
    from studio.report.views import program_sheet_ticks

    air = ["a"] * 5 + ["b"] * 10 + ["a"] * 5
    ticks = program_sheet_ticks(air, 6)
    assert {0, 5, 15} <= set(ticks) and len(ticks) == 6 and ticks == sorted(ticks)
    busy = [f"c{k // 2}" for k in range(40)]     # a cut every other tick: the first 12 shots
    assert program_sheet_ticks(busy, 6) == list(range(0, 24, 2))
    assert program_sheet_ticks(["a"] * 3, 6) == [0, 1, 2] and program_sheet_ticks([], 6) == []
