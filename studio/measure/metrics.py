"""The report's numbers: metrics.json measured on the true states of a :class:`~agent.records.ShotLog`.

Every figure is computed from the simulated (or recorded) true states, never from the planner's
predictions, and through the same geometry the planner uses (:mod:`vehicle.camera`,
:mod:`vehicle.rail`). See ARCHITECTURE.md, "Report (contract)", for the keys.

Sample conventions (a shot of T ticks, samples i = 0..T, tick i runs from sample i to i+1):

- safety clearances and drone separation use every sample i = 0..T;
- framing, contour error and visibility use samples i = 1..T, i.e. the state *reached* at the end of
  tick i-1, judged against the setpoints / rail in force during tick i-1.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.records import DroneTrace, ShotLog
from studio.measure.cut import Picture, clean_shares, cut_log
from studio.measure.pictures import PictureMaker, plans_lead_s, subjects_ahead
from vehicle.camera import axes_matrix, intrinsics_of, pixel_error, project, sphere_in_frustum
from vehicle.model import PAN, PITCH, PX, PZ, ROLL, TILT, VX, VY, YAW, input_bounds
from vehicle.rail import Rail

__all__ = [
    "compute_metrics",
    "ellipsoid_clearance",
    "framing_errors",
    "subject_positions",
    "contour_errors",
    "rail_track",
    "smoothness",
    "state_bound_violations",
    "write_metrics",
]

_DECIMALS = 4
_INPUT_TOL = 1e-6


# --------------------------------------------------------------------------- helpers
def _num(x: float | None) -> float | None:
    """A JSON-safe float: rounded to 4 decimals, None when undefined or not finite."""
    if x is None:
        return None
    x = float(x)
    if not math.isfinite(x):
        return None
    r = round(x, _DECIMALS)
    return 0.0 if r == 0 else r  # no "-0.0" in the report


def _position(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=float)[PX:PZ + 1]


def _min(values: Iterable[float]) -> float | None:
    """Minimum, None when empty; NaN propagates (and then becomes None in the report)."""
    vals = list(values)
    if not vals:
        return None
    return float(np.min(np.asarray(vals, dtype=float)))


def ellipsoid_clearance(p, center, radii):
    """sqrt(sum(((p - c) / a)^2)): 1 on the ellipsoid's surface, > 1 outside; of one point (a float) or of many
    points (K, 3) against one centre or K of them (an array of K)."""
    d = (np.asarray(p, dtype=float) - np.asarray(center, dtype=float)) / np.asarray(radii, dtype=float)
    c = np.sqrt(np.sum(d * d, axis=-1))
    return float(c) if c.ndim == 0 else c


@dataclass(frozen=True)
class SafetySamples:
    """Every sample's safety figures of a run, on the true states: the report takes their least, the eval counts
    the samples past the bounds (one scorer for both).

    ``subject``/``obstacle``: the clearance of each (drone, sample, actor or obstacle) pair (1 on the ellipsoid,
    < 1 inside); ``pairs``: for each pair of drones, its separation per sample (m) and the sum of their radii.
    """

    subject: np.ndarray
    obstacle: np.ndarray
    pairs: tuple[tuple[str, str, np.ndarray, float], ...]

    def violations(self) -> dict[str, int]:
        """Samples inside an actor's or obstacle's ellipsoid, and samples of two drones closer than their radii."""
        return {"subject": int(np.sum(self.subject < 1.0)), "obstacle": int(np.sum(self.obstacle < 1.0)),
                "separation": int(sum(np.sum(sep < r) for _, _, sep, r in self.pairs))}


def safety_samples(shot, log: ShotLog) -> SafetySamples:
    """The safety figures of every sample of a run (see :class:`SafetySamples`)."""
    subjects = subject_positions(shot, log)
    radii = _subject_radii(shot)
    obstacles = list(getattr(shot, "obstacles", []) or [])
    drones = list(log.drones)
    pos = {d.name: np.array([_position(x) for x in d.states]).reshape(-1, 3) for d in drones}
    subj, obst = [], []
    for d in drones:
        P = pos[d.name]
        for name, r in radii.items():
            path = subjects.get(name)
            if path is not None:
                n = min(len(P), len(path))
                subj.append(ellipsoid_clearance(P[:n], np.array(path[:n], dtype=float).reshape(-1, 3), r))
        for ob in obstacles:
            obst.append(ellipsoid_clearance(P, ob.center, ob.radii))
    pairs = []
    for a in range(len(drones)):
        for b in range(a + 1, len(drones)):
            pa, pb = pos[drones[a].name], pos[drones[b].name]
            n = min(len(pa), len(pb))
            pairs.append((drones[a].name, drones[b].name, np.linalg.norm(pa[:n] - pb[:n], axis=1),
                          float(drones[a].radius_m + drones[b].radius_m)))
    flat = lambda parts: np.concatenate(parts) if parts else np.zeros(0)   # noqa: E731
    return SafetySamples(flat(subj), flat(obst), tuple(pairs))


def _samples(trace: DroneTrace) -> int:
    """Number of ticks T recorded for a drone (its states hold T+1 samples)."""
    return max(len(trace.states) - 1, 0)


def subject_positions(shot, log: ShotLog) -> dict[str, list[np.ndarray]]:
    """True subject positions per sample: from the log, else from the shot's scripted path."""
    out: dict[str, list[np.ndarray]] = {name: [np.asarray(p, dtype=float) for p in ps] for name, ps in log.subjects.items()}
    for subject in getattr(shot, "subjects", []) or []:
        if subject.name not in out and hasattr(subject, "position"):
            times = log.times or [i * log.dt_s for i in range(max((len(d.states) for d in log.drones), default=0))]
            out[subject.name] = [np.asarray(subject.position(t), dtype=float) for t in times]
    return out


def _subject_radii(shot) -> dict[str, np.ndarray]:
    return {s.name: np.asarray(s.radii, dtype=float) for s in (getattr(shot, "subjects", []) or [])}


def _percentiles(values: Sequence[float]) -> dict[str, float | None]:
    vals = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if vals.size == 0:
        return {"median": 0.0, "p90": 0.0, "p99": 0.0, "max": 0.0}
    return {
        "median": _num(np.percentile(vals, 50)),
        "p90": _num(np.percentile(vals, 90)),
        "p99": _num(np.percentile(vals, 99)),
        "max": _num(np.max(vals)),
    }


# --------------------------------------------------------------------------- per-drone measures
def framing_errors(trace: DroneTrace, subjects: dict[str, list[np.ndarray]], intrinsics) -> list[list[float]]:
    """Per tick (samples i = 1..T): the pixel errors of the framed subjects (weight > 0) at sample i."""
    out: list[list[float]] = []
    n = min(_samples(trace), len(trace.framing))
    for i in range(1, n + 1):
        x = np.asarray(trace.states[i], dtype=float)
        errs = []
        for sp in trace.framing[i - 1]:
            if not sp.weight > 0:
                continue
            path = subjects.get(sp.subject)
            if path is None or i >= len(path):
                continue
            errs.append(pixel_error(x, np.asarray(path[i], dtype=float), sp.screen, intrinsics))
        out.append(errs)
    return out


def _rail(trace: DroneTrace, k: int) -> Rail:
    return Rail(trace.rails[k], closed=trace.rail_closed(k))


def contour_errors(trace: DroneTrace) -> list[float]:
    """Distance to the rail in force, at samples i = 1..T."""
    cache: dict[int, Rail] = {}
    out: list[float] = []
    n = min(_samples(trace), len(trace.rail_index))
    for i in range(1, n + 1):
        k = trace.rail_index[i - 1]
        if not 0 <= k < len(trace.rails):
            continue
        rail = cache.get(k)
        if rail is None:
            rail = cache[k] = _rail(trace, k)
        p = _position(trace.states[i])
        out.append(rail.distance(p) if np.all(np.isfinite(p)) else math.nan)
    return out


def rail_track(trace: DroneTrace) -> tuple[Rail, np.ndarray, int] | None:
    """(rail, theta per sample, first sample) along the last rail in force, followed continuously from where that
    rail came into force: on a closed rail theta counts on, lap after lap."""
    if not trace.rails or not trace.states:
        return None
    k = trace.rail_index[-1] if trace.rail_index else len(trace.rails) - 1
    if not 0 <= k < len(trace.rails):
        k = len(trace.rails) - 1
    first = 0
    for i, idx in enumerate(trace.rail_index):
        if idx != k:
            first = i + 1
    rail = _rail(trace, k)
    positions = [_position(x) for x in trace.states[first:]]
    if not positions or rail.length_m <= 0:
        return None
    return rail, rail.track(positions), first


def _progress(trace: DroneTrace) -> float | None:
    """Arc length of the rail point reached at the end / rail length (on a closed rail: laps, unwrapped)."""
    tracked = rail_track(trace)
    if tracked is None or not np.all(np.isfinite(_position(trace.states[-1]))):
        return None
    rail, theta, _ = tracked
    if rail.closed:
        return float((theta[-1] - theta[0]) / rail.length_m)
    return float(theta[-1] / rail.length_m)


def state_bound_violations(trace: DroneTrace, vehicle) -> int:
    """True-state samples outside the vehicle's limits: horizontal speed over max_speed, a tilt beyond what its
    attitude can reach, or out of the altitude band."""
    tilt_max = max(vehicle.gain_roll, vehicle.gain_pitch) * vehicle.max_tilt * 1.05 + 1e-3
    count = 0
    for x in trace.states[1:]:
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            count += 1
            continue
        speed = math.hypot(x[VX], x[VY])
        if (speed > vehicle.max_speed * (1 + 1e-3) or abs(x[ROLL]) > tilt_max or abs(x[PITCH]) > tilt_max
                or x[PZ] < vehicle.z_min - 1e-3 or x[PZ] > vehicle.z_max + 1e-3):
            count += 1
    return count


def smoothness(trace: DroneTrace, subjects: dict[str, list[np.ndarray]], intrinsics, dt_s: float,
               settle_s: float = 0.0) -> dict[str, float | None]:
    """How smooth the cut is: the rms angular jerk of the camera axis (rad/s^3, third differences of its direction)
    and the rms speed (px/s) of the framed subjects in the image, over samples after ``settle_s``."""
    states = [np.asarray(x, dtype=float) for x in trace.states[1:]]
    first = int(round(settle_s / dt_s))
    states = states[first:]
    jerk_rms = None
    if len(states) >= 5 and all(np.all(np.isfinite(x)) for x in states):
        fwd = np.array([axes_matrix(float(x[YAW] + x[PAN]), float(x[TILT]))[:, 2] for x in states])
        omega = np.cross(fwd[:-1], fwd[1:]) / dt_s           # the axis' angular velocity between samples
        alpha = np.diff(omega, axis=0) / dt_s
        jerk = np.diff(alpha, axis=0) / dt_s
        jerk_rms = float(np.sqrt(np.mean(np.sum(jerk ** 2, axis=1))))
    speeds: list[float] = []
    n = min(len(trace.framing), len(trace.states) - 1)
    prev: dict[str, tuple[float, float]] = {}
    for i in range(1 + first, n + 1):
        x = np.asarray(trace.states[i], dtype=float)
        now: dict[str, tuple[float, float]] = {}
        for sp in trace.framing[i - 1]:
            path = subjects.get(sp.subject)
            if not sp.weight > 0 or path is None or i >= len(path) or not np.all(np.isfinite(x)):
                continue
            u, v, depth = project(x, np.asarray(path[i], dtype=float), intrinsics)
            if depth > 0.1:
                now[sp.subject] = (u, v)
                if sp.subject in prev:
                    pu, pv = prev[sp.subject]
                    speeds.append(math.hypot(u - pu, v - pv) / dt_s)
        prev = now
    image_rms = float(np.sqrt(np.mean(np.square(speeds)))) if speeds else None
    return {"camera_jerk_rms": _num(jerk_rms), "image_speed_rms_px_s": _num(image_rms)}


def _count_input_violations(trace: DroneTrace, lb: np.ndarray, ub: np.ndarray) -> int:
    count = 0
    for u in (trace.commanded if trace.commanded else trace.inputs):
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != lb.shape or not np.all(np.isfinite(u)):
            count += 1
        elif np.any(u < lb - _INPUT_TOL) or np.any(u > ub + _INPUT_TOL):
            count += 1
    return count


# --------------------------------------------------------------------------- the report
def compute_metrics(shot, log: ShotLog, *, slack_total: float | None = None) -> dict[str, Any]:
    """The metrics.json structure of ARCHITECTURE.md "Report (contract)" for one run of ``shot``.

    ``slack_total``: an extra slack figure known to the caller (e.g. reported by a coordinator);
    when given, ``slack_max`` is the largest of it and the drones' logged slacks.
    """
    intr = intrinsics_of(shot.camera)
    subjects = subject_positions(shot, log)
    obstacles = list(getattr(shot, "obstacles", []) or [])
    drones = list(log.drones)

    # --- safety
    samples = safety_samples(shot, log)
    separation = [sep for _, _, sep, _ in samples.pairs]
    slacks = [float(s) for d in drones for s in d.slack_max]
    if slack_total is not None:
        slacks.append(float(slack_total))
    lb, ub = input_bounds(shot.vehicle)
    lb, ub = np.asarray(lb, dtype=float), np.asarray(ub, dtype=float)
    safety = {
        "min_subject_clearance": _num(_min(samples.subject)),
        "min_obstacle_clearance": _num(_min(samples.obstacle)) if obstacles else None,
        "min_drone_separation_m": _num(_min(np.concatenate(separation))) if separation else None,
        "slack_max": _num(max(slacks)) if slacks else 0.0,
        "input_bound_violations": int(sum(_count_input_violations(d, lb, ub) for d in drones)),
        "state_bound_violations": int(sum(state_bound_violations(d, shot.vehicle) for d in drones)),
        # what the solver proposed beyond the limits (refused: a fallback flew instead), which the flown inputs hide
        "solver_out_of_bounds": int(sum(1 for d in drones for o in d.out_of_bounds if o)),
    }

    # --- framing and rails
    framing: dict[str, dict[str, float | None]] = {}
    rails: dict[str, dict[str, float | None]] = {}
    for d in drones:
        errs = np.asarray([e for tick in framing_errors(d, subjects, intr) for e in tick], dtype=float)
        framing[d.name] = {
            "rms_px": _num(np.sqrt(np.mean(errs ** 2))) if errs.size else None,
            "p90_px": _num(np.percentile(errs, 90)) if errs.size else None,
        }
        ce = np.asarray(contour_errors(d), dtype=float)
        rails[d.name] = {
            "contour_rms_m": _num(np.sqrt(np.mean(ce ** 2))) if ce.size else None,
            "contour_max_m": _num(np.max(ce)) if ce.size else None,
            "progress": _num(_progress(d)),
        }
        if d.rail_closed(d.rail_index[-1] if d.rail_index else 0):
            rails[d.name]["closed"] = True

    # --- visibility of the other drones
    if len(drones) < 2:
        visible_fraction: float | None = 0.0
    else:
        pairs = seen = 0
        for d in drones:
            for i in range(1, len(d.states)):
                x = np.asarray(d.states[i], dtype=float)
                pairs += 1
                for e in drones:
                    if e is d or i >= len(e.states):
                        continue
                    c = _position(e.states[i])
                    if np.all(np.isfinite(x)) and np.all(np.isfinite(c)) and sphere_in_frustum(x, c, e.radius_m, intr):
                        seen += 1
                        break
        visible_fraction = _num(seen / pairs) if pairs else None

    timing = {
        "solve_ms": _percentiles([float(s) for d in drones for s in d.solve_ms]),
        "round_ms": _percentiles([float(s) for s in log.round_ms]),
        "missed_deadlines": int(log.missed_deadlines),
        "solver_failures": int(log.solver_failures),
        "qp_not_converged": int(sum(1 for d in drones for ok in d.qp_converged if not ok)),
    }

    # --- what the delays were and what the drones added for them
    latency: dict[str, dict[str, float | None]] = {}
    margin: dict[str, dict[str, float | None]] = {}
    for d in drones:
        ages = np.asarray([a for a in d.age_ms if math.isfinite(a)], dtype=float)
        latency[d.name] = {"median": _num(np.median(ages)) if ages.size else None,
                           "p99": _num(np.percentile(ages, 99)) if ages.size else None}
        margins = np.asarray([m for m in d.margin_m if math.isfinite(m)], dtype=float)
        far = np.asarray([m for m in d.horizon_margin_m if math.isfinite(m)], dtype=float)
        margin[d.name] = {"median": _num(np.median(margins)) if margins.size else None,
                          "max": _num(np.max(margins)) if margins.size else None,
                          "horizon_median": _num(np.median(far)) if far.size else None,
                          "horizon_max": _num(np.max(far)) if far.size else None}

    # --- the cut: the camera on air at every moment, and how often its picture was clean
    cut, cut_share, best_share = cut_of(shot, log)

    return {
        "shot": log.shot_name or getattr(shot, "name", ""),
        "ticks": int(log.ticks),
        "dt": _num(log.dt_s),
        "drones": [d.name for d in drones],
        "safety": safety,
        "plant": dict(log.plant),
        "smoothness": {d.name: smoothness(d, subjects, intr, float(log.dt_s)) for d in drones},
        "framing": framing,
        "rails": rails,
        "visibility": {"other_drone_in_view_fraction": visible_fraction},
        "timing": timing,
        "latency_ms": latency,
        "margin_m": margin,
        "cut": [e.as_dict() for e in cut],
        "cut_clean_share": _num(cut_share),
        "best_single_camera_clean_share": _num(best_share),
    }


def cut_of(shot, log: ShotLog) -> tuple[list, float, float]:
    """(the cut of a flown shot under its ``[cut]`` rules, the share of the shot with a clean picture on air, the
    best single camera's share): the report's figures and the eval's."""
    names = [d.name for d in log.drones]
    if not names:
        return [], 0.0, 0.0
    pictures = pictures_of(shot, log)
    min_hold_s = float(getattr(getattr(shot, "cut", None), "min_hold_s", 1.5))
    cut = cut_log(pictures, float(log.dt_s), names, min_hold_s=min_hold_s)
    return (cut, *clean_shares(cut, pictures, float(log.dt_s), names))


def write_metrics(path: str | os.PathLike, metrics: dict[str, Any]) -> pathlib.Path:
    """Write metrics as JSON (indent 2); refuses NaN/inf, which compute_metrics never produces."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def pictures_of(shot, log) -> list[dict[str, Picture]]:
    """Every camera's picture at every tick of a flown shot, on the true states (tick k: the state at sample k+1).

    The opening moment (k = 0) also says what each picture is about to hold: from the ends of the drones' first
    plans (``DroneTrace.plan_end``), their actors moved on at their velocities (the shot's script, which the
    simulated motion capture reports) over the plans' horizon, as the live cut sees it."""
    subjects = subject_positions(shot, log)
    drones = list(log.drones)
    n = min([min(len(d.states) - 1, len(d.framing)) for d in drones] or [0])
    maker = PictureMaker.for_shot(shot, [d.name for d in drones], {d.name: d.radius_m for d in drones}, float(log.dt_s))
    scripted = {s.name: s for s in (getattr(shot, "subjects", []) or []) if hasattr(s, "velocity")}
    out: list[dict[str, Picture]] = []
    for k in range(n):
        actors = {name: path[k + 1] for name, path in subjects.items() if k + 1 < len(path)}
        ahead = later = None
        if k == 0:   # only the opening shot asks what a picture is about to hold
            ahead = {d.name: d.plan_end[k] for d in drones if k < len(d.plan_end)}
            t = (k + 1) * float(log.dt_s)
            velocities = {name: scripted[name].velocity(t) if name in scripted else
                          (np.asarray(subjects[name][k + 1]) - np.asarray(subjects[name][k])) / float(log.dt_s)
                          for name in actors}
            later = subjects_ahead(actors, velocities, plans_lead_s(shot))
        out.append(maker.at({d.name: d.states[k + 1] for d in drones}, {d.name: d.framing[k] for d in drones},
                            actors, framed=k == 0, ahead=ahead, subjects_ahead=later))
    return out
