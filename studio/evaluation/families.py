"""The families' draws for ``skyrail eval``: each a function of a random generator returning a shot in its file form
and what the scoring needs to know about it. A draw picks positions, speeds, actor paths, radii, screen targets,
distances, start headings (facing away too) and rail shapes, with the parts of :mod:`studio.evaluation.shot_parts`;
:mod:`studio.evaluation.scenarios` names them, checks what they drew and draws again where it is unfair. Pure: no
I/O.
"""

from __future__ import annotations

import math

import numpy as np

from studio.evaluation.shot_parts import (
    DRONE_RADIUS,
    TAN_X,
    actor_radii,
    circle_points,
    drone_entry,
    framing_entry,
    rotate_shot,
    rounded,
    screen_target,
    start_heading,
    subject_entry,
    two_shot_screens,
    unit_vector,
)
from vehicle.rail import Rail


def draw_cross(rng):
    """Side cameras on two actors who walk towards each other and cross; sometimes a crane with a pillar on its rail."""
    v = rng.uniform(0.4, 1.0)
    duration = float(rng.uniform(16.0, 20.0))
    t_meet = duration / 2 + rng.uniform(-2.0, 2.0)
    off = rng.uniform(0.5, 1.2)
    z = rng.uniform(0.95, 1.1)
    ra, rb = actor_radii(rng), actor_radii(rng)
    a0, a1 = np.array([-v * t_meet, off, z]), np.array([v * (duration - t_meet), off, z])
    b0, b1 = np.array([v * t_meet, -off, z]), np.array([-v * (duration - t_meet), -off, z])
    subjects = [subject_entry("ana", [(0, a0), (duration, a1)], ra), subject_entry("ben", [(0, b0), (duration, b1)], rb)]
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
        yaw, tilt = start_heading(rng, start, p0)
        drones.append(drone_entry(name, start, rail, [framing_entry(subj, screen_target(rng), dist)], yaw, tilt, speed))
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
        obstacles.append({"center": rounded([x + rng.uniform(-0.2, 0.2), pillar_y, (h + 1.5) / 2]),
                          "radii": rounded([pillar_r, pillar_r, (h + 1.5) / 2])})
        dist = rng.uniform(4.5, 6.5)
        yaw, tilt = start_heading(rng, start, a0 if subj == "ana" else b0)
        drones.append(drone_entry("crane", start, rail, [framing_entry(subj, screen_target(rng), dist)], yaw, tilt,
                             rng.uniform(0.5, 0.9)))
    shot = {"name": "cross", "duration": round(duration, 2), "subjects": subjects, "drones": drones,
            "obstacles": obstacles, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return rotate_shot(shot, rng.uniform(-math.pi, math.pi)), meta


def draw_occlusion(rng):
    """A near camera standing in a far camera's line of sight to a standing actor; both on free rails."""
    z = rng.uniform(0.95, 1.1)
    actor = np.array([0.0, 0.0, z])
    phi = rng.uniform(-math.pi, math.pi)
    u = unit_vector(phi)                       # from the actor towards the cameras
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
    yawA, tiltA = start_heading(rng, A, actor)
    yawB, tiltB = start_heading(rng, B, actor)
    drones = [drone_entry("far", B, railB, [framing_entry("host", screen_target(rng), distB)], yawB, tiltB),
              drone_entry("near", A, railA, [framing_entry("host", screen_target(rng), distA)], yawA, tiltA)]
    if rng.random() < 0.5:
        drones.reverse()   # either may plan first
    shot = {"name": "occlusion", "duration": round(float(rng.uniform(12.0, 16.0)), 2),
            "subjects": [subject_entry("host", [(0, actor)], actor_radii(rng))], "drones": drones,
            "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return shot, {"in_the_way": "near", "picture_of": "far", "clearable": True}


def draw_swap(rng):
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
        yaw, tilt = start_heading(rng, start, host)
        drones.append(drone_entry(name, start, [[a, 0.0, h], [b, 0.0, h]], [framing_entry("host", screen_target(rng), dist)],
                             yaw, tilt, speed))
    shot = {"name": "swap", "duration": round(float(duration), 2), "subjects": [subject_entry("host", path, actor_radii(rng))],
            "drones": drones, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return rotate_shot(shot, rng.uniform(-math.pi, math.pi)), {"meetings": [["east", "west"]]}


def draw_crossing(rng):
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
        p = np.array([0, 0, z]) + rng.uniform(4.0, 7.0) * unit_vector(ang)
        subjects.append(subject_entry(f"actor{i}", [(0, p)], actor_radii(rng)))
    drones = []
    for i in range(n):
        ang = base + i * math.pi / n + rng.uniform(-0.15, 0.15)
        if n == 2:
            ang = base + i * rng.uniform(math.pi / 3, 2 * math.pi / 3)
        u = unit_vector(ang) * (1 if i % 2 == 0 else -1)
        start_d = L + rng.uniform(-0.3, 0.3)
        hz = h + rng.uniform(-0.2, 0.2)
        start = np.array([0, 0, hz]) - start_d * u
        end = np.array([0, 0, hz]) + L * u
        subj = subjects[i % n_subj]
        ps = np.array(subj["path"][0][1:])
        mid_dist = np.linalg.norm(np.array([0, 0, hz]) - ps)
        yaw, tilt = start_heading(rng, start, ps)
        drones.append(drone_entry(f"cam{i + 1}", start, [start, end],
                             [framing_entry(subj["name"], screen_target(rng), mid_dist * rng.uniform(0.9, 1.1))], yaw, tilt,
                             speed * rng.uniform(0.95, 1.05)))
    duration = 2 * L / speed + 2.0
    shot = {"name": f"crossing of {n}", "duration": round(float(duration), 2), "subjects": subjects, "drones": drones,
            "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return shot, {"meetings": [[d["name"] for d in drones]]}


def draw_orbit(rng):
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
        rail = circle_points((0, 0), R, h, int(rng.integers(8, 13)), start_angle, ccw)
        duration = min(32.0, lap_s * rng.uniform(1.15, 1.5))
        closed = True
    else:
        sweep = rng.uniform(2.0, 5.0) if kind == "arc" else rng.uniform(5.75, 6.1)
        n = max(3, int(sweep / 0.6))
        rail = circle_points((0, 0), R, h, n, start_angle, ccw, sweep=sweep, closed=False)
        duration = min(32.0, sweep * R / speed + 3.0)
        closed = False
    path = [(0, actor0)]
    if walking:
        end = actor0 + rng.uniform(0.5, 1.5) * unit_vector(rng.uniform(-math.pi, math.pi))
        path = [(0, actor0), (duration, end)]
    start = np.array(rail[0])
    dist = math.hypot(R, h - z)
    yaw, tilt = start_heading(rng, start, actor0)
    orbiter = drone_entry("orbit", start, rail, [framing_entry("star", screen_target(rng), dist)], yaw, tilt, speed, closed)
    phi = rng.uniform(-math.pi, math.pi)
    D = R + rng.uniform(3.0, 5.5)
    hd = rng.uniform(1.6, 2.8)
    u = unit_vector(phi)
    side = np.array([-u[1], u[0], 0.0])
    B = actor0 + D * u
    B[2] = hd
    half = rng.uniform(2.0, 3.5)
    yawB, tiltB = start_heading(rng, B, actor0)
    dolly = drone_entry("dolly", B, [B - half * side, B + half * side], [framing_entry("star", screen_target(rng), math.dist(B, actor0))],
                   yawB, tiltB)
    drones = [orbiter, dolly] if rng.random() < 0.5 else [dolly, orbiter]
    shot = {"name": f"orbit ({kind})", "duration": round(float(duration), 2), "subjects": [subject_entry("star", path, actor_radii(rng))],
            "drones": drones, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return shot, {"orbit": "orbit", "rail_kind": str(kind)}


def draw_obstacles(rng):
    """Pillars standing on the rails of cameras that move at a speed, an actor off to the side."""
    n_drones = 1 if rng.random() < 0.5 else 2
    z = rng.uniform(0.95, 1.1)
    subjects = []
    actor = np.array([0.0, rng.uniform(4.0, 6.5), z])
    path = [(0, actor)]
    duration = float(rng.uniform(14.0, 18.0))
    if rng.random() < 0.5:
        path = [(0, actor), (duration, actor + np.array([rng.uniform(-3, 3), rng.uniform(-0.5, 0.5), 0]))]
    subjects.append(subject_entry("lead", path, actor_radii(rng)))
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
            obstacles.append({"center": rounded(c), "radii": rounded([pr, pr, top / 2])})
        start = np.array(rail[0])
        dist = float(np.linalg.norm(r.position(0.5 * r.length_m) - actor)) * rng.uniform(0.9, 1.2)
        yaw, tilt = start_heading(rng, start, actor)
        drones.append(drone_entry(f"cam{i + 1}", start, rail, [framing_entry("lead", screen_target(rng), dist)], yaw, tilt, speed))
        duration = max(duration, r.length_m / speed + 3.0)
    shot = {"name": "obstacles on rails", "duration": round(duration, 2), "subjects": subjects, "drones": drones,
            "obstacles": obstacles, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return rotate_shot(shot, rng.uniform(-math.pi, math.pi)), {}


def draw_walk(rng):
    """A walk-and-talk: two actors side by side, a dolly abreast, a crane rising behind them."""
    v = rng.uniform(0.5, 1.2)
    duration = float(rng.uniform(14.0, 18.0))
    s = rng.uniform(0.8, 1.6)
    z = rng.uniform(0.95, 1.1)
    walk = v * duration
    x0 = -walk / 2
    a0, b0 = np.array([x0, s / 2, z]), np.array([x0, -s / 2, z])
    step = np.array([walk, 0.0, 0.0])
    subjects = [subject_entry("ada", [(0, a0), (duration, a0 + step)], actor_radii(rng)),
                subject_entry("bo", [(0, b0), (duration, b0 + step)], actor_radii(rng))]
    side = 1 if rng.random() < 0.5 else -1
    D = rng.uniform(3.0, 5.0)
    hd = rng.uniform(1.5, 2.3)
    near, near_name = (a0, "ada") if side > 0 else (b0, "bo")
    dolly_start = np.array([x0 + rng.uniform(-0.5, 0.5), side * (s / 2 + D), hd])
    dolly_rail = [[x0 - 1.5, side * (s / 2 + D), hd], [x0 + walk + 1.5, side * (s / 2 + D), hd]]
    dist = math.hypot(D, hd - z) * rng.uniform(1.0, 1.1)
    yaw, tilt = start_heading(rng, dolly_start, near)
    dolly_speed = v if rng.random() < 0.5 else 0.0
    drones = [drone_entry("dolly", dolly_start, dolly_rail, [framing_entry(near_name, screen_target(rng), dist)], yaw, tilt, dolly_speed)]
    # the crane: behind the walkers (or ahead of them, backing away), keeping with them and rising as it goes
    ahead = rng.random() < 0.5
    back = rng.uniform(4.0, 6.0)
    z_lo, z_hi = rng.uniform(1.8, 2.5), rng.uniform(4.0, 5.5)
    cx0 = x0 - back if not ahead else x0 + back
    crane_rail = [[cx0, 0.0, z_lo], [cx0 + walk, 0.0, z_hi]]
    crane_speed = math.hypot(walk, z_hi - z_lo) / duration
    cam = np.array(crane_rail[0])
    mid_cam = np.array([cx0 + walk / 2, 0.0, (z_lo + z_hi) / 2])
    screens = two_shot_screens(rng, mid_cam, a0 + 0.5 * step, b0 + 0.5 * step)
    dist_c = float(np.linalg.norm(mid_cam - (0.5 * (a0 + b0) + 0.5 * step)))
    yaw, tilt = start_heading(rng, cam, 0.5 * (a0 + b0))
    drones.append(drone_entry("crane", cam, crane_rail,
                         [framing_entry("ada", screens[0], dist_c), framing_entry("bo", screens[1], dist_c)], yaw, tilt, crane_speed))
    shot = {"name": "walk and talk", "duration": round(duration, 2), "subjects": subjects, "drones": drones,
            "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return rotate_shot(shot, rng.uniform(-math.pi, math.pi)), {}


def draw_mixed(rng):
    """3-5 drones of every kind (dollies, cranes, an orbit arc, a chase) round two walking actors, maybe a pillar."""
    duration = float(rng.uniform(16.0, 20.0))
    z = rng.uniform(0.95, 1.1)
    subjects = []
    for name in ("kim", "lou"):
        p0 = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), z])
        p1 = p0 + rng.uniform(0.0, 1.0) * duration * unit_vector(rng.uniform(-math.pi, math.pi)) * 0.4
        p1[:2] = np.clip(p1[:2], -5, 5)
        subjects.append(subject_entry(name, [(0, p0), (duration, p1)], actor_radii(rng)))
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
            rail = [[pm[0] + p[0], pm[1] + p[1], h] for p in circle_points((0, 0), R, h, 6, ang, rng.random() < 0.5,
                                                                     sweep=sweep, closed=False)]
            speed = rng.uniform(0.5, 0.9)
            dist = math.hypot(R, h - z)
        else:
            D = rng.uniform(4.0, 7.0) if kind != "crane" else rng.uniform(5.0, 8.0)
            h = rng.uniform(1.6, 2.8) if kind != "crane" else rng.uniform(3.5, 5.5)
            u = unit_vector(ang)
            side = np.array([-u[1], u[0], 0.0])
            c = pm + D * u
            half = rng.uniform(3.0, 5.0)
            rail = [list(c - half * side), list(c + half * side)]
            for p in rail:
                p[2] = h
            speed = 0.0 if kind in ("dolly", "chase") and rng.random() < 0.6 else rng.uniform(0.4, 0.9)
            dist = math.hypot(D, h - z)
        start = np.array(rail[0])
        yaw, tilt = start_heading(rng, start, ps)
        drones.append(drone_entry(f"{kind}{i + 1}", start, rail, [framing_entry(subj["name"], screen_target(rng), dist)], yaw, tilt,
                             speed))
    if rng.random() < 0.4:
        d = drones[int(rng.integers(0, len(drones)))]
        r = Rail(d["rail"])
        c = r.position(rng.uniform(0.35, 0.65) * r.length_m)
        top = c[2] + rng.uniform(1.0, 2.0)
        pr = rng.uniform(0.3, 0.6)
        obstacles.append({"center": rounded([c[0], c[1], top / 2]), "radii": rounded([pr, pr, top / 2])})
    shot = {"name": f"mixed {n}", "duration": round(duration, 2), "subjects": subjects, "drones": drones,
            "obstacles": obstacles, "options": {"mutual_visibility": True, "coordination": "consensus"}}
    return shot, {}
