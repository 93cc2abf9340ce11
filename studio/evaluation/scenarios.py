"""Seeded families of shots for ``skyrail eval``: the common moves a director asks for, drawn at random.

Each family is a function of a random generator that returns a shot in its file form (the
dict a shot TOML decodes to, see :func:`protocol.shot_toml.dumps`) and what the scoring needs
to know about it (which drone stands in whose way, which drones meet). A seed draws
positions, speeds, actor paths, radii, screen targets, distances, start headings (facing away
too) and rail shapes. Every draw is checked (:func:`check`): each framing goal attainable (the
distance reachable from the rail, the targets inside the image), nothing starting inside an
actor, an obstacle or another drone; a draw that fails is dropped with its reason and drawn
again, and the case says how many were dropped and why.

Families (``FAMILIES``): ``cross`` side cameras on actors who cross; ``occlusion`` a camera in
another's line of sight; ``swap`` two cameras trading places on one rail beside a host;
``crossing`` 2-4 drones meeting at one crossing at once; ``orbit`` an orbit (closed circle, arc,
or a rail that almost closes) round an actor while a dolly films from outside; ``obstacles``
pillars standing on rails; ``walk`` a walk-and-talk with a dolly abreast and a rising crane;
``mixed`` 3-5 drones of every kind. Pure: no I/O.
"""

from __future__ import annotations

import math
import tomllib
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from protocol.shot import builtin_shot, builtin_shot_names
from vehicle.camera import desired_ray, project
from vehicle.model import hover_state
from vehicle.rail import Rail

__all__ = ["FAMILIES", "Case", "Dropped", "Family", "Variant", "check", "generate"]

# the default camera (a Bebop 2's), for targets and fields of view
WIDTH, HEIGHT, FX, FY, CX, CY = 856, 480, 537.3, 527.0, 427.3, 240.2
TAN_X, TAN_Y = max(CX, WIDTH - CX) / FX, max(CY, HEIGHT - CY) / FY
Z_MIN, Z_MAX = 0.3, 12.0
DRONE_RADIUS = 0.4
MAX_DRAWS = 60


class Dropped(Exception):
    """A draw that cannot make a fair case; the message says why."""


@dataclass(frozen=True)
class Variant:
    """One way to fly a case: its name and the ``[options]`` it overrides."""

    name: str
    options: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Family:
    name: str
    summary: str
    draw: Callable[[np.random.Generator], tuple[dict, dict]]
    variants: tuple[Variant, ...]


@dataclass
class Case:
    """A generated shot (file form) and what the scores need to know of it."""

    family: str
    seed: int
    shot: dict
    meta: dict
    dropped: list[str]

    def variant(self, v: Variant) -> dict:
        """The shot flown as variant v (its options overridden)."""
        shot = dict(self.shot)
        options = dict(shot.get("options", {}))
        options.update(v.options)
        shot["options"] = options
        if v.name != "main":
            shot["name"] = f"{self.shot['name']} ({v.name})"
        return shot


# --------------------------------------------------------------------------- geometry helpers
def _r(x) -> list[float]:
    return [round(float(v), 3) for v in x]


def look_at(frm, to) -> tuple[float, float]:
    """(yaw, tilt) of a camera at `frm` looking at `to` (yaw counter-clockwise from +x, tilt > 0 up)."""
    d = np.asarray(to, dtype=float) - np.asarray(frm, dtype=float)
    return float(math.atan2(d[1], d[0])), float(math.atan2(d[2], math.hypot(d[0], d[1])))


def _unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle), 0.0])


def _start_heading(rng: np.random.Generator, frm, to) -> tuple[float, float]:
    """A start heading: mostly roughly at the subject, sometimes facing anywhere (away too)."""
    yaw, tilt = look_at(frm, to)
    if rng.random() < 0.3:
        yaw = float(rng.uniform(-math.pi, math.pi))
    else:
        yaw += float(rng.normal(0.0, 0.25))
    tilt = float(np.clip(tilt + rng.normal(0.0, 0.05), -1.4, 0.29))
    return yaw, tilt


def _screen(rng: np.random.Generator, spread_x=(0.35, 0.65), spread_y=(0.4, 0.6)) -> list[float]:
    return [round(float(rng.uniform(*spread_x)), 3), round(float(rng.uniform(*spread_y)), 3)]


def _subject(name, path, radii) -> dict:
    return {"name": name, "radii": _r(radii), "path": [[round(float(t), 3), *_r(p)] for t, p in path]}


def _radii(rng) -> list[float]:
    h = float(rng.uniform(0.4, 0.65))
    return [h, h, float(rng.uniform(0.85, 1.05))]


def _drone(name, start, rail, framing, yaw, tilt, speed=0.0, closed=False) -> dict:
    d = {"name": name, "start": _r(start), "yaw": round(yaw, 4), "gimbal_tilt": round(tilt, 4),
         "rail": [_r(p) for p in rail], "speed": round(float(speed), 3), "framing": framing}
    if closed:
        d["closed"] = True
    return d


def _framing(subject, screen, distance, weight=1.0) -> dict:
    return {"subject": subject, "screen": screen, "distance": round(float(distance), 3), "weight": weight}


def _rotate(shot: dict, angle: float, about=(0.0, 0.0)) -> dict:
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


def _circle(center, radius, height, n, start_angle, ccw=True, sweep=2 * math.pi, closed=True) -> list[list[float]]:
    sign = 1.0 if ccw else -1.0
    count = n if closed else n + 1
    step = sweep / n
    return [[center[0] + radius * math.cos(start_angle + sign * k * step),
             center[1] + radius * math.sin(start_angle + sign * k * step), height] for k in range(count)]


# --------------------------------------------------------------------------- attainability
def _position(path, t: float) -> np.ndarray:
    times = [w[0] for w in path]
    if t <= times[0]:
        return np.array(path[0][1:], dtype=float)
    if t >= times[-1]:
        return np.array(path[-1][1:], dtype=float)
    i = int(np.searchsorted(times, t, side="right")) - 1
    a, b = path[i], path[i + 1]
    s = (t - a[0]) / (b[0] - a[0])
    return np.array(a[1:], dtype=float) + s * (np.array(b[1:], dtype=float) - np.array(a[1:], dtype=float))


def _rail_samples(d: dict, n: int = 120) -> np.ndarray:
    return Rail(d["rail"], closed=d.get("closed", False)).sample(n)


def check(shot: dict) -> list[str]:
    """Why this shot is not a fair case (empty when it is): unattainable goals, starts inside something."""
    why: list[str] = []
    duration = float(shot.get("duration", 20.0))
    subjects = {s["name"]: s for s in shot.get("subjects", [])}
    times = np.linspace(0.0, duration, 21)
    starts = []
    samples = {d["name"]: _rail_samples(d, 200) for d in shot["drones"]}
    names = list(samples)
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            pa, pb = samples[names[a]], samples[names[b]]
            dists = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)
            nearest = np.argmin(dists, axis=1)
            ta = np.gradient(pa, axis=0)
            tb = np.gradient(pb, axis=0)[nearest]
            same_way = np.einsum("ij,ij->i", ta, tb) > 0.9 * np.linalg.norm(ta, axis=1) * np.linalg.norm(tb, axis=1)
            near = (dists.min(axis=1) < 1.2) & same_way
            step = np.linalg.norm(np.diff(pa, axis=0), axis=1)
            if float(np.sum(step[near[1:]])) > 3.0:
                why.append(f"{names[a]} and {names[b]}: one rail runs along the other the same way "
                           "(one camera behind the other: a scene nobody would write)")
    for d in shot["drones"]:
        start = np.asarray(d["start"], dtype=float)
        rail = _rail_samples(d)
        if rail[:, 2].min() < Z_MIN + 0.5 or rail[:, 2].max() > Z_MAX - 0.5:
            why.append(f"{d['name']}: rail leaves the altitude band")
        if np.min(np.linalg.norm(rail - start, axis=1)) > 0.5:
            why.append(f"{d['name']}: starts {np.min(np.linalg.norm(rail - start, axis=1)):.1f} m off its rail")
        for s in subjects.values():
            p0 = _position(s["path"], 0.0)
            if np.linalg.norm((start - p0) / np.asarray(s["radii"])) < 1.5:
                why.append(f"{d['name']}: starts inside actor {s['name']}")
        for ob in shot.get("obstacles", []):
            if np.linalg.norm((start - np.asarray(ob["center"])) / np.asarray(ob["radii"])) < 1.4:
                why.append(f"{d['name']}: starts inside an obstacle")
        for other_name, other in starts:
            if np.linalg.norm(start - other) < 2 * DRONE_RADIUS + 0.8:
                why.append(f"{d['name']}: starts on top of {other_name}")
        starts.append((d["name"], start))
        for f in d["framing"]:
            sx, sy = f["screen"]
            if not (0.1 <= sx <= 0.9 and 0.1 <= sy <= 0.9):
                why.append(f"{d['name']}: screen target {f['screen']} outside the image's usable part")
            s = subjects[f["subject"]]
            reach = 0
            for t in times:
                ps = _position(s["path"], t)
                dist = np.linalg.norm(rail - ps, axis=1)
                if dist.min() - 0.5 <= f["distance"] <= dist.max() + 0.5:
                    reach += 1
            if reach < 0.7 * len(times):
                why.append(f"{d['name']}: framing distance {f['distance']:.1f} m to {s['name']} is out of the rail's "
                           f"reach {100 * (1 - reach / len(times)):.0f} % of the shot")
            if f["distance"] < 1.6 * max(s["radii"]) + DRONE_RADIUS:
                why.append(f"{d['name']}: framing distance {f['distance']:.1f} m is inside {s['name']}'s safety margin")
        if len(d["framing"]) >= 2:
            why += _two_shot_attainable(d, subjects, duration)
    return why


def _expected_positions(d: dict, times: np.ndarray, subjects: dict) -> np.ndarray:
    """Where a drone is expected at each time: moving at its speed along its rail, or (speed 0) at the rail point
    nearest to its first subject's framing distance."""
    rail = Rail(d["rail"], closed=d.get("closed", False))
    if d.get("speed", 0.0) > 0:
        theta = d["speed"] * times
        if not rail.closed:
            theta = np.minimum(theta, rail.length_m)
        return rail.position(theta)
    pts = rail.sample(200)
    f = d["framing"][0]
    out = []
    for t in times:
        ps = _position(subjects[f["subject"]]["path"], t)
        out.append(pts[int(np.argmin(np.abs(np.linalg.norm(pts - ps, axis=1) - f["distance"])))])
    return np.array(out)


def _two_shot_attainable(d: dict, subjects: dict, duration: float) -> list[str]:
    """A camera framing two subjects: the angle between them, seen from where it will be, must match the angle
    between their screen targets (else no heading frames both)."""
    intr = (WIDTH, HEIGHT, FX, FY, CX, CY)
    times = np.linspace(2.0, duration, 15)
    pos = _expected_positions(d, times, subjects)
    fa, fb = d["framing"][0], d["framing"][1]
    want = math.acos(float(np.clip(desired_ray(fa["screen"], intr) @ desired_ray(fb["screen"], intr), -1, 1)))
    bad = 0
    for t, p in zip(times, pos):
        ra = _position(subjects[fa["subject"]]["path"], t) - p
        rb = _position(subjects[fb["subject"]]["path"], t) - p
        got = math.acos(float(np.clip(ra @ rb / (np.linalg.norm(ra) * np.linalg.norm(rb)), -1, 1)))
        bad += abs(got - want) * FX > 25.0
    if bad > 0.2 * len(times):
        return [f"{d['name']}: its two-shot cannot be framed from its rail {100 * bad / len(times):.0f} % of the shot"]
    return []


# --------------------------------------------------------------------------- families
def _cross(rng):
    """Side cameras on two actors who walk towards each other and cross; sometimes a crane with a pillar on its rail."""
    v = rng.uniform(0.4, 1.0)
    duration = float(rng.uniform(16.0, 20.0))
    t_meet = duration / 2 + rng.uniform(-2.0, 2.0)
    off = rng.uniform(0.5, 1.2)
    z = rng.uniform(0.95, 1.1)
    ra, rb = _radii(rng), _radii(rng)
    a0, a1 = np.array([-v * t_meet, off, z]), np.array([v * (duration - t_meet), off, z])
    b0, b1 = np.array([v * t_meet, -off, z]), np.array([-v * (duration - t_meet), -off, z])
    subjects = [_subject("ana", [(0, a0), (duration, a1)], ra), _subject("ben", [(0, b0), (duration, b1)], rb)]
    drones = []
    for name, side, subj, p0, p_end in (("left", 1, "ana", a0, a1), ("right", -1, "ben", b0, b1)):
        D = rng.uniform(4.0, 6.0)
        h = rng.uniform(1.5, 3.0)
        x_lo, x_hi = min(p0[0], p_end[0]) - 2.0, max(p0[0], p_end[0]) + 2.0
        rail = [[x_lo, side * D, h], [x_hi, side * D, h]]
        start = np.array([p0[0], side * D, h])
        if side < 0:
            rail = rail[::-1]
        dist = math.hypot(D - off, h - z) * rng.uniform(1.0, 1.15)
        speed = 0.0 if rng.random() < 0.6 else v
        yaw, tilt = _start_heading(rng, start, p0)
        drones.append(_drone(name, start, rail, [_framing(subj, _screen(rng), dist)], yaw, tilt, speed))
    obstacles = []
    meta = {"meetings": []}
    if rng.random() < 0.5:
        h = rng.uniform(3.5, 5.0)
        x = rng.uniform(-1.5, 1.5)
        length = rng.uniform(8.0, 11.0)
        rail = [[x, -length / 2, h], [x, length / 2, h]]
        start = np.array(rail[0])
        subj = "ana" if rng.random() < 0.5 else "ben"
        pillar_y = rng.uniform(-1.5, 1.5)
        pillar_r = rng.uniform(0.35, 0.7)
        obstacles.append({"center": _r([x + rng.uniform(-0.2, 0.2), pillar_y, (h + 1.5) / 2]),
                          "radii": _r([pillar_r, pillar_r, (h + 1.5) / 2])})
        dist = rng.uniform(4.5, 6.5)
        yaw, tilt = _start_heading(rng, start, a0 if subj == "ana" else b0)
        drones.append(_drone("crane", start, rail, [_framing(subj, _screen(rng), dist)], yaw, tilt,
                             rng.uniform(0.5, 0.9)))
    shot = {"name": "cross", "duration": round(duration, 2), "subjects": subjects, "drones": drones,
            "obstacles": obstacles, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return _rotate(shot, rng.uniform(-math.pi, math.pi)), meta


def _occlusion(rng):
    """A near camera standing in a far camera's line of sight to a standing actor; both on free rails."""
    z = rng.uniform(0.95, 1.1)
    actor = np.array([0.0, 0.0, z])
    phi = rng.uniform(-math.pi, math.pi)
    u = _unit(phi)                       # from the actor towards the cameras
    side = np.array([-u[1], u[0], 0.0])
    dB = rng.uniform(6.0, 9.0)
    hB = rng.uniform(2.0, 3.2)
    B = actor + dB * u + np.array([0, 0, hB - z])
    dA = rng.uniform(2.5, 4.0)
    A = actor + dA * u
    A[2] = z + (hB - z) * dA / dB + rng.uniform(-0.2, 0.2)   # on B's line of sight
    A[:2] += side[:2] * rng.uniform(-0.3, 0.3)
    # how far A must slide sideways to be out of B's picture (B framing the actor at the centre)
    depth = dB - dA
    need = 1.1 * TAN_X * depth + DRONE_RADIUS * math.sqrt(1 + TAN_X ** 2) + 0.3
    half = need + rng.uniform(0.8, 2.0)
    shift = rng.uniform(-0.5, 0.5)
    railA = [A - (half + shift) * side, A + (half - shift) * side]
    halfB = rng.uniform(2.0, 3.5)
    railB = [B - halfB * side, B + halfB * side]
    distA = math.dist(A, actor) * rng.uniform(0.95, 1.1)
    distB = math.dist(B, actor)
    yawA, tiltA = _start_heading(rng, A, actor)
    yawB, tiltB = _start_heading(rng, B, actor)
    drones = [_drone("far", B, railB, [_framing("host", _screen(rng), distB)], yawB, tiltB),
              _drone("near", A, railA, [_framing("host", _screen(rng), distA)], yawA, tiltA)]
    if rng.random() < 0.5:
        drones.reverse()   # either may plan first
    shot = {"name": "occlusion", "duration": round(float(rng.uniform(12.0, 16.0)), 2),
            "subjects": [_subject("host", [(0, actor)], _radii(rng))], "drones": drones,
            "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return shot, {"in_the_way": "near", "picture_of": "far", "clearable": True}


def _swap(rng):
    """Two cameras trading places head-on along one rail while framing a host beside it."""
    L = rng.uniform(4.0, 6.0)
    h = rng.uniform(1.8, 3.0)
    H = rng.uniform(3.0, 6.0) * (1 if rng.random() < 0.5 else -1)
    z = rng.uniform(0.95, 1.1)
    speeds = rng.uniform(0.5, 1.2) * np.array([1.0, rng.uniform(0.85, 1.15)])
    duration = 2 * L / speeds.min() + 3.0
    x_host = rng.uniform(-1.5, 1.5)
    if rng.random() < 0.3:
        walk = rng.uniform(-0.15, 0.15) * duration
        path = [(0, [x_host - walk / 2, H, z]), (duration, [x_host + walk / 2, H, z])]
    else:
        path = [(0, [x_host, H, z])]
    host = np.array(path[0][1])
    drones = []
    for name, a, b, speed in (("east", -L, L, speeds[0]), ("west", L, -L, speeds[1])):
        start = np.array([a, 0.0, h])
        mid = np.array([0.0, 0.0, h])
        dist = math.dist(mid, host) * rng.uniform(1.0, 1.3)
        yaw, tilt = _start_heading(rng, start, host)
        drones.append(_drone(name, start, [[a, 0.0, h], [b, 0.0, h]], [_framing("host", _screen(rng), dist)],
                             yaw, tilt, speed))
    shot = {"name": "swap", "duration": round(float(duration), 2), "subjects": [_subject("host", path, _radii(rng))],
            "drones": drones, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return _rotate(shot, rng.uniform(-math.pi, math.pi)), {"meetings": [["east", "west"]]}


def _crossing(rng):
    """2-4 drones on straight rails through one point, timed to meet there at once."""
    n = int(rng.integers(2, 5))
    h = rng.uniform(2.0, 3.0)
    speed = rng.uniform(0.6, 1.0)
    L = rng.uniform(4.0, 6.0)
    base = rng.uniform(0, math.pi)
    z = rng.uniform(0.95, 1.1)
    n_subj = 1 if rng.random() < 0.5 else 2
    subjects = []
    for i in range(n_subj):
        ang = rng.uniform(-math.pi, math.pi)
        p = np.array([0, 0, z]) + rng.uniform(4.0, 7.0) * _unit(ang)
        subjects.append(_subject(f"actor{i}", [(0, p)], _radii(rng)))
    drones = []
    for i in range(n):
        ang = base + i * math.pi / n + rng.uniform(-0.15, 0.15)
        if n == 2:
            ang = base + i * rng.uniform(math.pi / 3, 2 * math.pi / 3)
        u = _unit(ang) * (1 if i % 2 == 0 else -1)
        start_d = L + rng.uniform(-0.3, 0.3)
        hz = h + rng.uniform(-0.2, 0.2)
        start = np.array([0, 0, hz]) - start_d * u
        end = np.array([0, 0, hz]) + L * u
        subj = subjects[i % n_subj]
        ps = np.array(subj["path"][0][1:])
        mid_dist = np.linalg.norm(np.array([0, 0, hz]) - ps)
        yaw, tilt = _start_heading(rng, start, ps)
        drones.append(_drone(f"cam{i + 1}", start, [start, end],
                             [_framing(subj["name"], _screen(rng), mid_dist * rng.uniform(0.9, 1.1))], yaw, tilt,
                             speed * rng.uniform(0.95, 1.05)))
    duration = 2 * L / speed + 2.0
    shot = {"name": f"crossing of {n}", "duration": round(float(duration), 2), "subjects": subjects, "drones": drones,
            "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return shot, {"meetings": [[d["name"] for d in drones]]}


def _orbit(rng):
    """An orbit round an actor (a closed circle, an arc, or a rail that almost closes) while a dolly films from outside."""
    z = rng.uniform(0.95, 1.1)
    R = rng.uniform(3.0, 5.0)
    h = rng.uniform(1.8, 3.0)
    kind = rng.choice(["closed", "closed", "arc", "near-closed"])
    lap_s = rng.uniform(14.0, 25.0)
    speed = 2 * math.pi * R / lap_s
    start_angle = rng.uniform(-math.pi, math.pi)
    ccw = bool(rng.random() < 0.5)
    walking = rng.random() < 0.4
    actor0 = np.array([0.0, 0.0, z])
    if kind == "closed":
        rail = _circle((0, 0), R, h, int(rng.integers(8, 13)), start_angle, ccw)
        duration = min(32.0, lap_s * rng.uniform(1.15, 1.5))
        closed = True
    else:
        sweep = rng.uniform(2.0, 5.0) if kind == "arc" else rng.uniform(5.75, 6.1)
        n = max(3, int(sweep / 0.6))
        rail = _circle((0, 0), R, h, n, start_angle, ccw, sweep=sweep, closed=False)
        duration = min(32.0, sweep * R / speed + 3.0)
        closed = False
    path = [(0, actor0)]
    if walking:
        end = actor0 + rng.uniform(0.5, 1.5) * _unit(rng.uniform(-math.pi, math.pi))
        path = [(0, actor0), (duration, end)]
    start = np.array(rail[0])
    dist = math.hypot(R, h - z)
    yaw, tilt = _start_heading(rng, start, actor0)
    orbiter = _drone("orbit", start, rail, [_framing("star", _screen(rng), dist)], yaw, tilt, speed, closed)
    phi = rng.uniform(-math.pi, math.pi)
    D = R + rng.uniform(3.0, 5.5)
    hd = rng.uniform(1.6, 2.8)
    u = _unit(phi)
    side = np.array([-u[1], u[0], 0.0])
    B = actor0 + D * u
    B[2] = hd
    half = rng.uniform(2.0, 3.5)
    yawB, tiltB = _start_heading(rng, B, actor0)
    dolly = _drone("dolly", B, [B - half * side, B + half * side], [_framing("star", _screen(rng), math.dist(B, actor0))],
                   yawB, tiltB)
    drones = [orbiter, dolly] if rng.random() < 0.5 else [dolly, orbiter]
    shot = {"name": f"orbit ({kind})", "duration": round(float(duration), 2), "subjects": [_subject("star", path, _radii(rng))],
            "drones": drones, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return shot, {"orbit": "orbit", "rail_kind": str(kind)}


def _obstacles(rng):
    """Pillars standing on the rails of cameras that move at a speed, an actor off to the side."""
    n_drones = 1 if rng.random() < 0.5 else 2
    z = rng.uniform(0.95, 1.1)
    subjects = []
    actor = np.array([0.0, rng.uniform(4.0, 6.5), z])
    path = [(0, actor)]
    duration = float(rng.uniform(14.0, 18.0))
    if rng.random() < 0.5:
        path = [(0, actor), (duration, actor + np.array([rng.uniform(-3, 3), rng.uniform(-0.5, 0.5), 0]))]
    subjects.append(_subject("lead", path, _radii(rng)))
    drones, obstacles = [], []
    for i in range(n_drones):
        y = -i * rng.uniform(2.0, 3.0)
        h = rng.uniform(1.6, 3.0)
        length = rng.uniform(8.0, 12.0)
        if rng.random() < 0.5:
            rail = [[-length / 2, y, h], [length / 2, y, h]]
        else:  # a gentle curve
            bend = rng.uniform(-1.5, 1.5)
            rail = [[-length / 2, y, h], [0.0, y + bend, h], [length / 2, y, h]]
        if rng.random() < 0.5:
            rail = rail[::-1]
        r = Rail(rail)
        speed = rng.uniform(0.6, 1.1)
        for _ in range(int(rng.integers(1, 3)) if n_drones == 1 else 1):
            frac = rng.uniform(0.3, 0.7)
            c = r.position(frac * r.length_m)
            pr = rng.uniform(0.3, 0.8)
            top = h + rng.uniform(1.0, 2.5)
            c = np.array([c[0] + rng.uniform(-0.25, 0.25), c[1] + rng.uniform(-0.25, 0.25), top / 2])
            obstacles.append({"center": _r(c), "radii": _r([pr, pr, top / 2])})
        start = np.array(rail[0])
        dist = float(np.linalg.norm(r.position(0.5 * r.length_m) - actor)) * rng.uniform(0.9, 1.2)
        yaw, tilt = _start_heading(rng, start, actor)
        drones.append(_drone(f"cam{i + 1}", start, rail, [_framing("lead", _screen(rng), dist)], yaw, tilt, speed))
        duration = max(duration, r.length_m / speed + 3.0)
    shot = {"name": "obstacles on rails", "duration": round(duration, 2), "subjects": subjects, "drones": drones,
            "obstacles": obstacles, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return _rotate(shot, rng.uniform(-math.pi, math.pi)), {}


def _two_shot(rng, cam, a, b):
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


def _walk(rng):
    """A walk-and-talk: two actors side by side, a dolly abreast, a crane rising behind them."""
    v = rng.uniform(0.5, 1.2)
    duration = float(rng.uniform(14.0, 18.0))
    s = rng.uniform(0.8, 1.6)
    z = rng.uniform(0.95, 1.1)
    walk = v * duration
    x0 = -walk / 2
    a0, b0 = np.array([x0, s / 2, z]), np.array([x0, -s / 2, z])
    step = np.array([walk, 0.0, 0.0])
    subjects = [_subject("ada", [(0, a0), (duration, a0 + step)], _radii(rng)),
                _subject("bo", [(0, b0), (duration, b0 + step)], _radii(rng))]
    side = 1 if rng.random() < 0.5 else -1
    D = rng.uniform(3.0, 5.0)
    hd = rng.uniform(1.5, 2.3)
    near, near_name = (a0, "ada") if side > 0 else (b0, "bo")
    dolly_start = np.array([x0 + rng.uniform(-0.5, 0.5), side * (s / 2 + D), hd])
    dolly_rail = [[x0 - 1.5, side * (s / 2 + D), hd], [x0 + walk + 1.5, side * (s / 2 + D), hd]]
    dist = math.hypot(D, hd - z) * rng.uniform(1.0, 1.1)
    yaw, tilt = _start_heading(rng, dolly_start, near)
    dolly_speed = v if rng.random() < 0.5 else 0.0
    drones = [_drone("dolly", dolly_start, dolly_rail, [_framing(near_name, _screen(rng), dist)], yaw, tilt, dolly_speed)]
    # the crane: behind the walkers (or ahead of them, backing away), keeping with them and rising as it goes
    ahead = rng.random() < 0.5
    back = rng.uniform(4.0, 6.0)
    z_lo, z_hi = rng.uniform(1.8, 2.5), rng.uniform(4.0, 5.5)
    cx0 = x0 - back if not ahead else x0 + back
    crane_rail = [[cx0, 0.0, z_lo], [cx0 + walk, 0.0, z_hi]]
    crane_speed = math.hypot(walk, z_hi - z_lo) / duration
    cam = np.array(crane_rail[0])
    mid_cam = np.array([cx0 + walk / 2, 0.0, (z_lo + z_hi) / 2])
    screens = _two_shot(rng, mid_cam, a0 + 0.5 * step, b0 + 0.5 * step)
    dist_c = float(np.linalg.norm(mid_cam - (0.5 * (a0 + b0) + 0.5 * step)))
    yaw, tilt = _start_heading(rng, cam, 0.5 * (a0 + b0))
    drones.append(_drone("crane", cam, crane_rail,
                         [_framing("ada", screens[0], dist_c), _framing("bo", screens[1], dist_c)], yaw, tilt, crane_speed))
    shot = {"name": "walk and talk", "duration": round(duration, 2), "subjects": subjects, "drones": drones,
            "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return _rotate(shot, rng.uniform(-math.pi, math.pi)), {}


def _mixed(rng):
    """3-5 drones of every kind (dollies, cranes, an orbit arc, a chase) round two walking actors, maybe a pillar."""
    duration = float(rng.uniform(16.0, 20.0))
    z = rng.uniform(0.95, 1.1)
    subjects = []
    for name in ("kim", "lou"):
        p0 = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), z])
        p1 = p0 + rng.uniform(0.0, 1.0) * duration * _unit(rng.uniform(-math.pi, math.pi)) * 0.4
        p1[:2] = np.clip(p1[:2], -5, 5)
        subjects.append(_subject(name, [(0, p0), (duration, p1)], _radii(rng)))
    n = int(rng.integers(3, 6))
    drones, obstacles = [], []
    kinds = rng.choice(["dolly", "crane", "arc", "chase"], size=n)
    for i, kind in enumerate(kinds):
        subj = subjects[int(rng.integers(0, 2))]
        ps = np.array(subj["path"][0][1:])
        pe = np.array(subj["path"][-1][1:])
        pm = 0.5 * (ps + pe)
        ang = rng.uniform(-math.pi, math.pi)
        if kind == "arc":
            R = rng.uniform(3.5, 5.0)
            h = rng.uniform(1.8, 3.0)
            sweep = rng.uniform(1.5, 3.0)
            rail = [[pm[0] + p[0], pm[1] + p[1], h] for p in _circle((0, 0), R, h, 6, ang, rng.random() < 0.5,
                                                                     sweep=sweep, closed=False)]
            speed = rng.uniform(0.5, 0.9)
            dist = math.hypot(R, h - z)
        else:
            D = rng.uniform(4.0, 7.0) if kind != "crane" else rng.uniform(5.0, 8.0)
            h = rng.uniform(1.6, 2.8) if kind != "crane" else rng.uniform(3.5, 5.5)
            u = _unit(ang)
            side = np.array([-u[1], u[0], 0.0])
            c = pm + D * u
            half = rng.uniform(3.0, 5.0)
            rail = [list(c - half * side), list(c + half * side)]
            for p in rail:
                p[2] = h
            speed = 0.0 if kind in ("dolly", "chase") and rng.random() < 0.6 else rng.uniform(0.4, 0.9)
            dist = math.hypot(D, h - z)
        start = np.array(rail[0])
        yaw, tilt = _start_heading(rng, start, ps)
        drones.append(_drone(f"{kind}{i + 1}", start, rail, [_framing(subj["name"], _screen(rng), dist)], yaw, tilt,
                             speed))
    if rng.random() < 0.4:
        d = drones[int(rng.integers(0, len(drones)))]
        r = Rail(d["rail"])
        c = r.position(rng.uniform(0.35, 0.65) * r.length_m)
        top = c[2] + rng.uniform(1.0, 2.0)
        pr = rng.uniform(0.3, 0.6)
        obstacles.append({"center": _r([c[0], c[1], top / 2]), "radii": _r([pr, pr, top / 2])})
    shot = {"name": f"mixed {n}", "duration": round(duration, 2), "subjects": subjects, "drones": drones,
            "obstacles": obstacles, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return shot, {}


MAIN = Variant("main")
VIS_OFF = Variant("visibility-off", {"mutual_visibility": False})
PRIORITY = Variant("priority", {"coordination": "priority"})
# avoidance alone (no view clearing), consensus against priority: how the meeting's detour is shared
PRIORITY_VIS_OFF = Variant("priority-visibility-off", {"coordination": "priority", "mutual_visibility": False})

FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("cross", "side cameras on two actors who cross (and a crane past a pillar)", _cross, (MAIN, VIS_OFF)),
    Family("occlusion", "a camera standing in another's line of sight to a standing actor", _occlusion, (MAIN, VIS_OFF)),
    Family("swap", "two cameras trading places head-on on one rail beside a host", _swap,
           (MAIN, VIS_OFF, PRIORITY, PRIORITY_VIS_OFF)),
    Family("crossing", "2-4 drones meeting at one crossing at once", _crossing, (MAIN, VIS_OFF, PRIORITY, PRIORITY_VIS_OFF)),
    Family("orbit", "an orbit (circle, arc, near-closed) round an actor, a dolly filming from outside", _orbit,
           (MAIN, VIS_OFF)),
    Family("obstacles", "pillars standing on the rails of moving cameras", _obstacles, (MAIN, VIS_OFF)),
    Family("walk", "walk-and-talk: two actors, a dolly abreast, a crane rising behind", _walk, (MAIN, VIS_OFF)),
    Family("mixed", "3-5 drones of every kind round two walking actors", _mixed, (MAIN, VIS_OFF)),
)}


def shipped_names() -> list[str]:
    """The shipped shots, in order: the ``shipped`` family's cases (its seed i is the i-th)."""
    return builtin_shot_names()


def meetings_of(shot: dict) -> list[list[str]]:
    """Pairs of drones whose rails come within 1.5 m of each other: where they may meet."""
    samples = {d["name"]: _rail_samples(d, 150) for d in shot["drones"]}
    names = list(samples)
    out = []
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            gap = np.min(np.linalg.norm(samples[names[a]][:, None, :] - samples[names[b]][None, :, :], axis=2))
            if gap < 1.5:
                out.append([names[a], names[b]])
    return out


def _shipped(seed: int) -> Case:
    names = shipped_names()
    if not 0 <= seed < len(names):
        raise Dropped(f"shipped: no shot number {seed} (there are {len(names)})")
    shot = tomllib.loads(builtin_shot(names[seed]).read_text(encoding="utf-8"))
    meta = {"shipped": names[seed], "meetings": meetings_of(shot)}
    return Case("shipped", seed, shot, meta, [])


def variants_of(case: Case) -> tuple[Variant, ...]:
    """The variants a case is flown in: its family's (the shipped shots: priority too where drones meet)."""
    if case.family == "shipped":
        return (MAIN, VIS_OFF, PRIORITY, PRIORITY_VIS_OFF) if case.meta.get("meetings") else (MAIN, VIS_OFF)
    return FAMILIES[case.family].variants


def _rng(family: str, seed: int, draw: int) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(family.encode()), int(seed), int(draw)])


def generate(family: str, seed: int) -> Case:
    """The case of `family` for `seed`: the first draw that passes :func:`check` (each failed draw's reason kept).

    The ``shipped`` family is the shipped shots themselves, seed i the i-th of :func:`shipped_names`.
    """
    if family == "shipped":
        return _shipped(seed)
    fam = FAMILIES[family]
    dropped: list[str] = []
    for draw in range(MAX_DRAWS):
        try:
            shot, meta = fam.draw(_rng(family, seed, draw))
        except Dropped as exc:
            dropped.append(str(exc))
            continue
        shot["name"] = f"{family} seed {seed}"
        shot = {k: v for k, v in shot.items() if not (isinstance(v, list) and not v and k == "obstacles")}
        why = check(shot)
        if why:
            dropped.append("; ".join(why))
            continue
        return Case(family, seed, shot, meta, dropped)
    raise Dropped(f"{family} seed {seed}: no fair draw in {MAX_DRAWS} ({dropped[-1] if dropped else ''})")
