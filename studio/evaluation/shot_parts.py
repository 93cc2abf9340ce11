"""The parts a drawn case is made of, in a shot's file form: the camera it is framed for, the subjects, the drones
on their rails and the framing goals, rails drawn as circles and arcs, start headings and screen targets, the whole
shot turned about the vertical. The families of :mod:`studio.evaluation.scenarios` draw with them and
:mod:`studio.evaluation.fairness` checks what they drew. Pure: no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from vehicle.camera import project
from vehicle.model import hover_state
from vehicle.rail import Rail

# the default camera (a Bebop 2's), for targets and fields of view
WIDTH, HEIGHT, FX, FY, CX, CY = 856, 480, 537.3, 527.0, 427.3, 240.2
TAN_X, TAN_Y = max(CX, WIDTH - CX) / FX, max(CY, HEIGHT - CY) / FY
Z_MIN, Z_MAX = 0.3, 12.0
DRONE_RADIUS = 0.4


def rounded(x) -> list[float]:
    """A point as the file writes it: floats to the millimetre."""
    return [round(float(v), 3) for v in x]


def look_at(frm, to) -> tuple[float, float]:
    """(yaw, tilt) of a camera at `frm` looking at `to` (yaw counter-clockwise from +x, tilt > 0 up)."""
    d = np.asarray(to, dtype=float) - np.asarray(frm, dtype=float)
    return float(math.atan2(d[1], d[0])), float(math.atan2(d[2], math.hypot(d[0], d[1])))


def unit_vector(angle: float) -> np.ndarray:
    """The horizontal unit vector at `angle` (counter-clockwise from +x)."""
    return np.array([math.cos(angle), math.sin(angle), 0.0])


def start_heading(rng: np.random.Generator, frm, to) -> tuple[float, float]:
    """A start heading: mostly roughly at the subject, sometimes facing anywhere (away too)."""
    yaw, tilt = look_at(frm, to)
    if rng.random() < 0.3:
        yaw = float(rng.uniform(-math.pi, math.pi))
    else:
        yaw += float(rng.normal(0.0, 0.25))
    tilt = float(np.clip(tilt + rng.normal(0.0, 0.05), -1.4, 0.29))
    return yaw, tilt


def screen_target(rng: np.random.Generator, spread_x=(0.35, 0.65), spread_y=(0.4, 0.6)) -> list[float]:
    """A screen target (fractions of the image's width and height) drawn inside the spreads."""
    return [round(float(rng.uniform(*spread_x)), 3), round(float(rng.uniform(*spread_y)), 3)]


def subject_entry(name, path, radii) -> dict:
    """A ``[[subjects]]`` entry: an actor of these radii along a path of (time, point)."""
    return {"name": name, "radii": rounded(radii), "path": [[round(float(t), 3), *rounded(p)] for t, p in path]}


def actor_radii(rng) -> list[float]:
    """An actor's radii drawn: as wide as deep, about a metre tall."""
    h = float(rng.uniform(0.4, 0.65))
    return [h, h, float(rng.uniform(0.85, 1.05))]


def drone_entry(name, start, rail, framing, yaw, tilt, speed=0.0, closed=False) -> dict:
    """A ``[[drones]]`` entry: its start and heading, its rail and speed on it, its framing goals."""
    d = {"name": name, "start": rounded(start), "yaw": round(yaw, 4), "gimbal_tilt": round(tilt, 4),
         "rail": [rounded(p) for p in rail], "speed": round(float(speed), 3), "framing": framing}
    if closed:
        d["closed"] = True
    return d


def framing_entry(subject, screen, distance, weight=1.0) -> dict:
    """One framing goal of a drone: `subject` at `screen`, `distance` metres away."""
    return {"subject": subject, "screen": screen, "distance": round(float(distance), 3), "weight": weight}


def rotate_shot(shot: dict, angle: float, about=(0.0, 0.0)) -> dict:
    """The whole shot turned about the vertical axis through `about` (so no family is axis-aligned)."""
    c, s = math.cos(angle), math.sin(angle)
    ax, ay = about

    def rot(p):
        x, y = p[0] - ax, p[1] - ay
        return [round(ax + c * x - s * y, 3), round(ay + s * x + c * y, 3), *p[2:]]

    for sub in shot.get("subjects", []):
        sub["path"] = [[w[0], *rot(w[1:])] for w in sub["path"]]
    for d in shot["drones"]:
        d["start"] = rot(d["start"])
        d["rail"] = [rot(p) for p in d["rail"]]
        d["yaw"] = round(d["yaw"] + angle, 4)
    for ob in shot.get("obstacles", []):
        ob["center"] = rot(ob["center"])
        rx, ry, rz = ob["radii"]
        if abs(rx - ry) > 1e-9:   # keep obstacles upright round pillars when turning (radii stay axis-aligned)
            ob["radii"] = [max(rx, ry), max(rx, ry), rz]
    return shot


def circle_points(center, radius, height, n, start_angle, ccw=True, sweep=2 * math.pi, closed=True) -> list[list[float]]:
    """A rail's points on a horizontal circle (or an arc of `sweep` radians, its end point included when open)."""
    sign = 1.0 if ccw else -1.0
    count = n if closed else n + 1
    step = sweep / n
    return [[center[0] + radius * math.cos(start_angle + sign * k * step),
             center[1] + radius * math.sin(start_angle + sign * k * step), height] for k in range(count)]


def rail_samples(d: dict, n: int = 120) -> np.ndarray:
    """`n` points along a drone entry's rail."""
    return Rail(d["rail"], closed=d.get("closed", False)).sample(n)


def two_shot_screens(rng, cam, a, b):
    """Screen targets for a and b seen from cam, consistent with the geometry (the camera aimed between them)."""
    mid = 0.5 * (a + b)
    yaw, tilt = look_at(cam, mid)
    x = hover_state(cam, yaw, tilt)
    intr = (WIDTH, HEIGHT, FX, FY, CX, CY)
    out = []
    jx, jy = rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06)
    for p in (a, b):
        u, v, _ = project(x, p, intr)
        out.append([round(u / WIDTH + jx, 3), round(v / HEIGHT + jy, 3)])
    return out
