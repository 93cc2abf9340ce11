"""Whether a drawn shot is a fair case (:func:`check`): each framing goal attainable (the distance reachable from
the rail, the targets inside the image, a two-shot frameable from where the camera will be), no rail leaving the
altitude band or running along another's the same way, nothing starting inside an actor, an obstacle or another
drone. Pure: no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from studio.evaluation.shot_parts import CX, CY, DRONE_RADIUS, FX, FY, HEIGHT, WIDTH, Z_MAX, Z_MIN, rail_samples
from vehicle.camera import desired_ray
from vehicle.rail import Rail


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


def check(shot: dict) -> list[str]:
    """Why this shot is not a fair case (empty when it is): unattainable goals, starts inside something."""
    why: list[str] = []
    duration = float(shot.get("duration", 20.0))
    subjects = {s["name"]: s for s in shot.get("subjects", [])}
    times = np.linspace(0.0, duration, 21)
    starts = []
    samples = {d["name"]: rail_samples(d, 200) for d in shot["drones"]}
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
        rail = rail_samples(d)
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
