"""The scenario benchmark's scores of one flown shot, all measured on the simulated true states.

:func:`score_run` reads a :class:`~agent.records.ShotLog` (and the shot) and returns, per
camera and for the run: safety violations (samples inside an actor's or an obstacle's
ellipsoid, or two drones closer than their radii), framing rms and p90 after a settle,
contour error, the move along the rail (progress against what the rail and the director's
speed allow, and stalls), how much of the time other drones are in the picture (and who is
in whose picture), smoothness, and solve times. :data:`BOUNDS` are the director's bounds they
are judged against (``skyrail eval``). Pure: no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from agent.records import ShotLog
from studio.measure.metrics import contour_errors, cut_of, rail_track, safety_samples, smoothness, subject_positions
from studio.measure.pictures import spheres_in_frustum
from vehicle.camera import intrinsics_of, pixel_error, sphere_in_frustum
from vehicle.model import PX, PZ
from vehicle.rail import Rail

SETTLE_S = 2.0          # framing, visibility and smoothness are judged after this (a camera may start facing away)
STALL_S = 2.0           # a camera on a rail with a speed stopped longer than this has stalled
STALL_SPEED = 0.25      # ... "stopped": moving along its rail at less than this fraction of its speed
END_MARGIN_M = 0.3      # at the end of an open rail, stopping is arriving
BLOCKED_M = 2.0         # another drone this close ahead: the rail is not free

FREE_SLIDE_M = 5.0      # how far along a free rail (speed 0) a drone in the way may slide to clear a picture
TIMED_SLIDE_M = 0.5     # ... along a rail with a speed (its timing)
BAND_M = 0.8            # ... and sideways or in height (the contour tolerance)

BOUNDS = {
    "framing_p90_px": 40.0,          # every camera, after settling
    "framing_median_rms_px": 15.0,   # the median camera of a case
    "progress_ratio": 0.9,           # of what the rail and the speed allow
    "visibility_on": 0.05,           # in view with the term on, where the off-run has ...
    "visibility_off_min": 0.30,      # ... at least this much
}


def _tick_positions(log: ShotLog) -> dict[str, np.ndarray]:
    return {d.name: np.array([np.asarray(x, dtype=float)[PX:PZ + 1] for x in d.states]) for d in log.drones}


def safety_violations(shot, log: ShotLog) -> dict[str, int]:
    """Samples with a drone inside an actor's or obstacle's ellipsoid (clearance < 1), or two drones closer than
    the sum of their radii (the report's scorer, :func:`studio.measure.metrics.safety_samples`, counted)."""
    return safety_samples(shot, log).violations()


def _freedom(shot, trace) -> tuple[Rail, float] | None:
    """(rail, how far along it the drone may slide) that a drone in the way may use to clear a picture."""
    tracked = rail_track(trace)
    if tracked is None:
        return None
    drone = shot.drone(trace.name)
    return tracked[0], TIMED_SLIDE_M if drone.speed > 0 else FREE_SLIDE_M


def _longest(flags) -> int:
    longest = run = 0
    for f in flags:
        run = run + 1 if f else 0
        longest = max(longest, run)
    return longest


def _safe(cand: np.ndarray, trace, i: int, log: ShotLog, pos: dict, subjects: dict, shot) -> np.ndarray:
    """Which candidate positions of a drone at sample i keep clear of the actors, obstacles and other drones."""
    ok = np.ones(len(cand), dtype=bool)
    for s in shot.subjects:
        path = subjects.get(s.name)
        if path is not None and i < len(path):
            ok &= np.linalg.norm((cand - path[i]) / np.asarray(s.radii), axis=1) >= 1.05
    for ob in shot.obstacles:
        ok &= np.linalg.norm((cand - np.asarray(ob.center)) / np.asarray(ob.radii), axis=1) >= 1.05
    for e in log.drones:
        if e is not trace and i < len(pos[e.name]):
            ok &= np.linalg.norm(cand - pos[e.name][i], axis=1) >= 1.05 * (trace.radius_m + e.radius_m)
    return ok


def _move(shot, trace, dt_s: float, others: list[np.ndarray]) -> dict:
    """Progress along the rail against what it allows, and the longest stall, for a drone with a speed.

    ``stall_s``: stopped with the rail free (no other drone close ahead); ``stall_any_s``: stopped at all (a
    meeting that does not get through).
    """
    drone = shot.drone(trace.name)
    tracked = rail_track(trace)
    out: dict = {"speed": float(drone.speed), "ratio": None, "stall_s": None, "stall_any_s": None, "arc_m": None}
    if tracked is None:
        return out
    rail, theta, first = tracked
    arc = float(theta[-1] - theta[0])
    out["arc_m"] = round(arc, 3)
    if drone.speed <= 0:
        return out
    duration = (len(theta) - 1) * dt_s
    room = math.inf if rail.closed else rail.length_m - theta[0]
    allowed = min(room, drone.speed * duration)
    out["ratio"] = round(arc / allowed, 4) if allowed > 1e-6 else None
    # a stall: moving along the rail at under STALL_SPEED of the speed for longer than STALL_S, short of the end
    v = np.diff(theta) / dt_s
    at_end = (~np.full(len(v), rail.closed)) & (theta[1:] >= rail.length_m - END_MARGIN_M)
    slow = (v < STALL_SPEED * drone.speed) & ~at_end
    pos = np.array([np.asarray(x, dtype=float)[PX:PZ + 1] for x in trace.states[first:]])
    blocked = np.zeros(len(v), dtype=bool)
    tangent = rail.tangent(theta[1:])
    for o in others:
        rel = o[first + 1:first + 1 + len(v)] - pos[1:len(v) + 1]
        n = min(len(rel), len(v))
        ahead = np.einsum("ij,ij->i", rel[:n], tangent[:n]) > 0
        blocked[:n] |= ahead & (np.linalg.norm(rel[:n], axis=1) < BLOCKED_M)
    out["stall_s"] = round(_longest(slow & ~blocked) * dt_s, 3)
    out["stall_any_s"] = round(_longest(slow) * dt_s, 3)
    return out


def score_run(shot, log: ShotLog, *, settle_s: float = SETTLE_S) -> dict:
    """The scores of one run (see the module docstring)."""
    intr = intrinsics_of(shot.camera)
    subjects = subject_positions(shot, log)
    dt = float(log.dt_s)
    first = int(round(settle_s / dt)) + 1        # the first sample judged
    cams: dict[str, dict] = {}
    for d in log.drones:
        errs = []
        n = min(len(d.states) - 1, len(d.framing))
        for i in range(first, n + 1):
            x = np.asarray(d.states[i], dtype=float)
            for sp in d.framing[i - 1]:
                path = subjects.get(sp.subject)
                if sp.weight > 0 and path is not None and i < len(path):
                    errs.append(pixel_error(x, np.asarray(path[i], dtype=float), sp.screen, intr))
        e = np.asarray(errs, dtype=float)
        ce = np.asarray(contour_errors(d), dtype=float)
        cams[d.name] = {
            "framing_rms_px": round(float(np.sqrt(np.mean(e ** 2))), 2) if e.size else None,
            "framing_p90_px": round(float(np.percentile(e, 90)), 2) if e.size else None,
            "contour_rms_m": round(float(np.sqrt(np.mean(ce ** 2))), 3) if ce.size else None,
            "contour_max_m": round(float(np.max(ce)), 3) if ce.size else None,
            "move": _move(shot, d, dt, [np.array([np.asarray(x, dtype=float)[PX:PZ + 1] for x in e.states])
                                         for e in log.drones if e is not d]),
            "smoothness": smoothness(d, subjects, intr, dt, settle_s),
            "sees_other": 0.0,
            "seen_by_other": 0.0,
        }
    # who is in whose picture, after settling; and whether the one in the way could have been out of it
    pos = _tick_positions(log)
    freedom = {e.name: _freedom(shot, e) for e in log.drones}
    tracks = {e.name: rail_track(e) for e in log.drones}
    pairs = seen = clearable = 0
    for d in log.drones:
        sees = 0
        ticks = 0
        for i in range(first, len(d.states)):
            x = np.asarray(d.states[i], dtype=float)
            ticks += 1
            pairs += 1
            hit, could = False, True
            for e in log.drones:
                if e is d or i >= len(e.states):
                    continue
                if np.all(np.isfinite(x)) and sphere_in_frustum(x, pos[e.name][i], e.radius_m, intr):
                    hit = True
                    cams[e.name]["seen_by_other"] += 1
                    fr, tr = freedom[e.name], tracks[e.name]
                    if fr is None or tr is None or i - tr[2] < 0:
                        could = False
                        continue
                    rail, slide = fr
                    cand = rail.around(float(tr[1][i - tr[2]]), slide, BAND_M)
                    cand = cand[_safe(cand, e, i, log, pos, subjects, shot)]
                    if not len(cand) or np.all(spheres_in_frustum(x, cand, e.radius_m, intr)):
                        could = False
            sees += hit
            seen += hit
            clearable += hit and could
        cams[d.name]["sees_other"] = sees
        cams[d.name]["_ticks"] = ticks
    for c in cams.values():
        ticks = max(c.pop("_ticks", 0), 1)
        c["sees_other"] = round(c["sees_other"] / ticks, 4)
        c["seen_by_other"] = round(c["seen_by_other"] / ticks, 4)
    rms = [c["framing_rms_px"] for c in cams.values() if c["framing_rms_px"] is not None]
    p90 = [c["framing_p90_px"] for c in cams.values() if c["framing_p90_px"] is not None]
    solve = [float(s) for d in log.drones for s in d.solve_ms if s is not None and math.isfinite(s)]
    cut, cut_share, best_share = cut_of(shot, log)
    return {
        "safety": safety_violations(shot, log),
        "cameras": cams,
        "framing_worst_p90_px": max(p90) if p90 else None,
        "framing_median_rms_px": round(float(np.median(rms)), 2) if rms else None,
        "in_view": round(seen / pairs, 4) if pairs and len(log.drones) > 1 else 0.0,
        # of the camera-ticks with another drone in the picture, those where the drone in the way could have been
        # out of it within its rail's freedom (FREE_SLIDE_M, TIMED_SLIDE_M, BAND_M)
        "in_view_clearable": round(clearable / pairs, 4) if pairs and len(log.drones) > 1 else 0.0,
        "solve_ms": {"median": round(float(np.median(solve)), 3) if solve else None,
                     "p99": round(float(np.percentile(solve, 99)), 3) if solve else None},
        "failures": int(log.solver_failures),
        "qp_not_converged": int(sum(1 for d in log.drones for ok in d.qp_converged if not ok)),
        # the cut (studio.measure.cut): the share of the shot with a clean picture on air, and the best single camera's
        "cut_clean_share": round(cut_share, 4),
        "best_single_camera_clean_share": round(best_share, 4),
        "cut_shots": len(cut),
    }
