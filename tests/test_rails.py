"""Closed rails (orbits): a loop whose parameter wraps, flown lap after lap; near-closed rails taken up from the start."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.simulate import run_shot
from helpers import shot_from_toml
from protocol.shot import ShotError, loads_shot
from studio.measure.metrics import compute_metrics
from vehicle.rail import Rail


def circle(n=8, r=4.0, z=2.0, sweep=2 * math.pi, closed=True):
    count = n if closed else n + 1
    return [(r * math.cos(k * sweep / n), r * math.sin(k * sweep / n), z) for k in range(count)]


def test_a_closed_rail_is_periodic_and_smooth_through_its_seam():
    rail = Rail(circle(), closed=True)
    assert rail.length_m == pytest.approx(2 * math.pi * 4.0, rel=0.02)
    for theta in (0.0, 0.3, 7.0):
        np.testing.assert_allclose(rail.position(theta + rail.length_m), rail.position(theta), atol=1e-9)
        np.testing.assert_allclose(rail.position(theta - 2 * rail.length_m), rail.position(theta), atol=1e-9)
    # no kink where the last point joins the first: tangents on both sides of the seam agree
    before, after = rail.tangent(rail.length_m - 1e-4), rail.tangent(1e-4)
    assert float(before @ after) > 0.9999
    s0, s1, s2 = rail.expansion(np.array([rail.length_m + 1.0, 1.0]))
    np.testing.assert_allclose(s0[0], s0[1], atol=1e-9)
    np.testing.assert_allclose(s2[0], s2[1], atol=1e-9)                 # the curvature goes on past the seam
    assert np.linalg.norm(s2[0]) == pytest.approx(1 / 4.0, rel=0.25)     # about that of a 4 m circle
    # a loop written back to its first point is the same loop
    again = Rail(circle() + [circle()[0]], closed=True)
    assert again.length_m == pytest.approx(rail.length_m, rel=1e-6)


def test_tracking_a_closed_rail_counts_laps_and_an_open_one_does_not_wrap():
    rail = Rail(circle(), closed=True)
    theta = np.linspace(0.0, 2.5 * rail.length_m, 400)
    tracked = rail.track(rail.position(theta))
    np.testing.assert_allclose(tracked, theta, atol=0.05)
    assert rail.unwrap_near(1.0, 3 * rail.length_m) == pytest.approx(3 * rail.length_m + 1.0)
    open_rail = Rail([(0, 0, 2), (5, 0, 2)])
    assert open_rail.unwrap_near(1.0, 40.0) == 1.0


def test_a_rail_that_almost_closes_is_taken_up_at_its_start():
    # 350 degrees of a circle: the start and the far end are 0.7 m apart, a drone at the start is nearer the end
    rail = Rail(circle(n=12, sweep=math.radians(350), closed=False))
    start = np.array(rail.position(0.0)) + np.array([0.0, -0.05, 0.0])   # a touch towards the far end
    assert rail.project(start) > 0.9 * rail.length_m or rail.project(start) < 0.2
    assert rail.project_start(start) < 0.2


ORBIT = """
name = "orbit"
duration = 36.0
[[subjects]]
name = "star"
radii = [0.5, 0.5, 1.0]
path = [[0.0, 0.0, 0.0, 1.0]]
[[drones]]
name = "orbit"
start = [4.0, 0.0, 2.0]
yaw = 3.1416
gimbal_tilt = -0.24
rail = [{points}]
closed = {closed}
speed = 1.2
[[drones.framing]]
subject = "star"
distance = 4.1
"""


def _orbit(points, closed):
    text = ORBIT.format(points=", ".join(f"[{x:.4f}, {y:.4f}, {z:.4f}]" for x, y, z in points),
                        closed="true" if closed else "false")
    return shot_from_toml(text)


@pytest.mark.slow
def test_a_closed_rail_is_flown_lap_after_lap():
    shot = _orbit(circle(n=10), closed=True)
    m = compute_metrics(shot, run_shot(shot))
    laps = m["rails"]["orbit"]["progress"]
    one_lap_s = 2 * math.pi * 4.0 / 1.2
    assert m["rails"]["orbit"]["closed"] is True
    assert laps > 0.85 * shot.duration / one_lap_s           # about the director's speed, and on past the seam
    assert laps > 1.3
    assert m["rails"]["orbit"]["contour_max_m"] < 0.6
    assert m["framing"]["orbit"]["p90_px"] < 40
    assert m["safety"]["min_subject_clearance"] >= 1.0


@pytest.mark.slow
def test_a_near_closed_rail_is_flown_from_its_start_to_its_end():
    shot = _orbit(circle(n=12, sweep=math.radians(340), closed=False), closed=False)
    m = compute_metrics(shot, run_shot(shot))
    assert m["rails"]["orbit"]["progress"] > 0.95            # it went all the way round, not backwards to the near end


def test_closed_is_read_from_the_shot_and_checked():
    base = 'name = "x"\n[[subjects]]\nname = "a"\n[[drones]]\nname = "c"\nstart = [4.0, 0.0, 2.0]\n' \
           '[[drones.framing]]\nsubject = "a"\n'
    shot = loads_shot(base.replace('start = [4.0, 0.0, 2.0]\n', 'start = [4.0, 0.0, 2.0]\nclosed = true\n'
                                   'rail = [[4.0, 0.0, 2.0], [0.0, 4.0, 2.0], [-4.0, 0.0, 2.0]]\n'))
    assert shot.drones[0].closed is True
    with pytest.raises(ShotError, match=r"drones\[0\]\.rail: a closed rail needs at least 3 distinct points"):
        loads_shot(base.replace('start = [4.0, 0.0, 2.0]\n', 'start = [4.0, 0.0, 2.0]\nclosed = true\n'
                                'rail = [[4.0, 0.0, 2.0], [0.0, 4.0, 2.0], [4.0, 0.0, 2.0]]\n'))
    with pytest.raises(ShotError, match=r"events\[0\]\.closed: closed = true needs the event's rail"):
        loads_shot(base.replace('start = [4.0, 0.0, 2.0]\n', 'start = [4.0, 0.0, 2.0]\nrail = [[4.0, 0.0, 2.0], [0.0, 4.0, 2.0]]\n')
                   + '[[events]]\nat = 1.0\ndrone = "c"\nclosed = true\nland = true\n')


@pytest.mark.parametrize("closed", [False, True])
def test_places_around_a_rail_lie_on_it_and_on_two_rings_across_it(closed):
    """Rail.around: for each sample along the rail within reach, the rail point itself, then eight places at half
    the band and eight at the whole band across it (perpendicular to the tangent)."""
    rail = Rail([[0, 0, 1], [3, 1, 1.5], [6, 0, 2], [8, 3, 2]], closed=closed)
    theta, reach, band = 4.0, 2.0, 0.6
    places = rail.around(theta, reach, band).reshape(17, -1, 3)
    n = places.shape[1]
    thetas = np.linspace(theta - reach, theta + reach, n)
    centres = rail.position(thetas)
    np.testing.assert_allclose(places[0], centres, atol=1e-12)
    tangents = rail.tangent(thetas)
    for ring, radius in ((places[1:9], 0.5 * band), (places[9:], band)):
        off = ring - centres[None]
        np.testing.assert_allclose(np.linalg.norm(off, axis=2), radius, atol=1e-9)
        np.testing.assert_allclose(np.einsum("knj,nj->kn", off, tangents), 0.0, atol=1e-9)
