"""Every camera's picture at one moment, for the cut: made the same way after the fact and live.

:class:`PictureMaker` turns one moment of a shot (every drone's state and the framing in force,
every actor's position) into a :class:`studio.measure.cut.Picture` per camera: its framed actors' pixel
errors, how many other drones and obstacles reach into it, how fast its actors cross it (against
the moment before, which it remembers), its optical axis, how many other drones it would hold
turned onto its first actor's place, from where the drones' plans say they are about to be, and how soon,
turned, it would hold none (the cut's opening shot goes by these). :func:`studio.measure.metrics.pictures_of`
feeds it a flown shot's log tick by tick (the report and the eval); :class:`studio.measure.live_cut.LiveCut`
feeds it the agents' traces and the motion capture as they arrive (the live cut). One maker, so the
live cut is the recording's.

Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from studio.measure.cut import Picture
from vehicle.camera import axes_matrix, desired_ray, intrinsics_of, pixel_error, project
from vehicle.model import PAN, PX, PZ, TILT, YAW

__all__ = ["PictureMaker", "plans_lead_s", "spheres_in_frustum", "subjects_ahead", "turn_rates_of"]


def subjects_ahead(positions: Mapping[str, Any], velocities: Mapping[str, Any], lead_s: float) -> dict[str, np.ndarray]:
    """Each actor's predicted position `lead_s` on, moved on at its measured velocity (none known: where it is)."""
    return {n: np.asarray(p, dtype=float) + float(lead_s) * np.asarray(velocities.get(n, (0.0, 0.0, 0.0)), dtype=float)
            for n, p in positions.items()}


def plans_lead_s(shot: Any) -> float:
    """How far ahead a drone's plan reaches: its horizon, N steps of dt."""
    return float(shot.horizon) * float(shot.dt)


def turn_rates_of(shot: Any) -> tuple[float, float]:
    """How fast a shot's cameras turn: the vehicle's yaw rate and its gimbal's tilt rate (rad/s)."""
    return float(shot.vehicle.max_yaw_rate), float(shot.vehicle.max_gimbal_rate)


def spheres_in_frustum(x: np.ndarray, centers: np.ndarray, radius_m: float, intrinsics) -> np.ndarray:
    """Vectorised :func:`vehicle.camera.sphere_in_frustum`: which of many spheres (K, 3) reach into the picture."""
    width, height, fx, fy, cx, cy = intrinsics
    right, down, forward = axes_matrix(float(x[YAW] + x[PAN]), float(x[TILT])).T
    r = np.asarray(centers, dtype=float) - x[PX:PZ + 1]
    c = np.stack([r @ right, r @ down, r @ forward], axis=1)
    inside = c[:, 2] + radius_m > 0
    for n in (np.array([fx, 0.0, cx]), np.array([-fx, 0.0, width - cx]), np.array([0.0, fy, cy]),
              np.array([0.0, -fy, height - cy])):
        inside &= (c @ n) / np.linalg.norm(n) >= -radius_m
    return inside


class PictureMaker:
    """The pictures of a shot's cameras, one moment after another (see the module docstring).

    ``cameras``: the drones' names in the shot's order; ``radii``: each drone's collision radius (another drone
    is in a picture when a sphere of the largest radius of the others around it reaches into it); ``obstacles``:
    the shot's obstacles (a sphere of each one's largest semi-axis); ``dt_s``: the time between two moments;
    ``turn_rates``: how fast a camera turns (rad/s: the drone's yaw, the gimbal's tilt), ``lead_s``: how far the
    drones' plans reach (s), for :attr:`Picture.clean_in_s` (without them it is not known).
    """

    def __init__(self, camera: Any, cameras: Sequence[str], radii: Mapping[str, float], obstacles: Iterable[Any],
                 dt_s: float, *, turn_rates: tuple[float, float] | None = None, lead_s: float | None = None) -> None:
        self.intr = intrinsics_of(camera)
        self.turn_rates = None if turn_rates is None else (float(turn_rates[0]), float(turn_rates[1]))
        self.lead_s = None if lead_s is None else float(lead_s)
        self.cameras = list(cameras)
        self.radii = {n: float(radii[n]) for n in self.cameras}
        self.obstacles = [(np.asarray(ob.center, dtype=float)[None, :], float(max(ob.radii))) for ob in obstacles]
        self.dt_s = float(dt_s)
        self._prev_uv: dict[str, dict[str, tuple[float, float]]] = {n: {} for n in self.cameras}

    @classmethod
    def for_shot(cls, shot: Any, cameras: Sequence[str] | None = None, radii: Mapping[str, float] | None = None,
                 dt_s: float | None = None) -> PictureMaker:
        names = list(cameras) if cameras is not None else [d.name for d in shot.drones]
        r = dict(radii) if radii is not None else {d.name: float(d.radius) for d in shot.drones}
        return cls(shot.camera, names, r, list(getattr(shot, "obstacles", []) or []),
                   float(shot.dt if dt_s is None else dt_s), turn_rates=turn_rates_of(shot), lead_s=plans_lead_s(shot))

    def _framed(self, x: np.ndarray, setpoints: Sequence[Any], subjects: Mapping[str, Any]) -> np.ndarray | None:
        """The state `x` with its camera turned so that its first framed actor sits where the shot wants it (heading
        and tilt offset from the actor's direction by the wanted image point's; pan folded into the heading), or
        None when it frames no actor it can see."""
        for sp in setpoints:
            p = subjects.get(sp.subject)
            if not sp.weight > 0 or p is None:
                continue
            w = np.asarray(p, dtype=float) - x[PX:PZ + 1]
            if not np.all(np.isfinite(w)) or float(w @ w) < 1e-12:
                return None
            ray = desired_ray(sp.screen, self.intr)
            want_x, want_y = math.atan2(ray[0], ray[2]), math.atan2(ray[1], math.hypot(ray[0], ray[2]))
            heading = math.atan2(w[1], w[0]) + want_x
            tilt = math.atan2(w[2], math.hypot(w[0], w[1])) + want_y
            for _ in range(12):   # the two angles are coupled away from level: a few corrections converge
                right, down, forward = axes_matrix(heading, tilt).T
                xc, yc, zc = float(w @ right), float(w @ down), float(w @ forward)
                off_x, off_y = math.atan2(xc, zc) - want_x, math.atan2(yc, math.hypot(xc, zc)) - want_y
                if abs(off_x) < 1e-4 and abs(off_y) < 1e-4:   # a tenth of a pixel's angle
                    break
                heading -= off_x
                tilt -= off_y
            framed = np.array(x, dtype=float)
            framed[YAW], framed[PAN], framed[TILT] = heading, 0.0, tilt
            return framed
        return None

    @staticmethod
    def _along(now: np.ndarray, end: Any, s: float) -> np.ndarray:
        """A fraction `s` of the way from `now` to `end` (None: where it is)."""
        return now if end is None else now + s * (np.asarray(end, dtype=float)[:3] - now)

    def _clean_in(self, name: str, xs: Mapping[str, np.ndarray], ends: Mapping[str, np.ndarray],
                  setpoints: Sequence[Any], subjects: Mapping[str, Any], later: Mapping[str, Any] | None,
                  turned: np.ndarray | None, others: Sequence[str], reach: float) -> float | None:
        """How soon camera `name`'s picture, framed as the shot wants it, holds no other drone (s; inf: not within
        the plans' reach; None: not known). The camera needs ``T`` to turn onto its actor from where it looks now (the
        larger of its heading's and its tilt's turn at :attr:`turn_rates`); it is looked at then, and at the plans'
        end: every drone on its way from where it is to where its first plan ends (``ends``; one without a plan where
        it is), the actors from where they are to ``later``, the camera turned there onto its actor. The first look
        that holds no other drone says when: ``T``, else the plans' end (or ``T``, if later still). ``turned``: the
        camera turned now onto its actor where it is now (:meth:`_framed`); ``others``, ``reach``: the other drones
        and the radius they are judged by (as :meth:`at` has them)."""
        if self.turn_rates is None or not setpoints or turned is None:
            return None
        x = xs[name]
        turn = abs(math.remainder(float(turned[YAW]) - float(x[YAW] + x[PAN]), 2 * math.pi))
        T = max(turn / self.turn_rates[0], abs(float(turned[TILT]) - float(x[TILT])) / self.turn_rates[1])
        lead = self.lead_s if self.lead_s and ends and later is not None else None
        for t in ([T] if lead is None else [T, lead] if T < lead else [lead]):
            s = 0.0 if lead is None else min(1.0, t / lead)   # of the way from now to the plans' end
            there = np.array(x, dtype=float)
            there[PX:PZ + 1] = self._along(x[PX:PZ + 1], ends.get(name), s)
            actors = {n: self._along(np.asarray(p, dtype=float), None if later is None else later.get(n), s)
                      for n, p in subjects.items()}
            look = self._framed(there, setpoints, actors)
            if look is None:
                continue
            centers = np.array([self._along(xs[n][PX:PZ + 1], ends.get(n), s) for n in others]).reshape(-1, 3)
            if not others or not spheres_in_frustum(look, centers, reach, self.intr).any():
                return float(max(t, T))
        return math.inf

    def at(self, states: Mapping[str, Any], framing: Mapping[str, Sequence[Any]],
           subjects: Mapping[str, Any], *, framed: bool = True, ahead: Mapping[str, Any] | None = None,
           subjects_ahead: Mapping[str, Any] | None = None) -> dict[str, Picture]:
        """Every camera's picture at one moment: ``states`` each drone's state (NX,), ``framing`` the setpoints in
        force (``.subject``, ``.screen``, ``.weight``), ``subjects`` each actor's position. A camera with no state
        this moment has no picture; one whose state is not finite has an unframed picture with every other drone in it.

        ``framed``: count the drones each picture is about to hold (:attr:`Picture.drones_if_framed`, which the cut
        asks for its opening shot only; without it that count is None): the camera turned to frame its actor where
        the shot wants it, with every drone where it is now; with ``ahead`` (each drone's position at the end of
        its plan's horizon, or its plan's last state) and ``subjects_ahead`` (each actor's predicted position then),
        the camera turned there, from where its plan ends, onto where its actor will be, with every other drone
        where its own plan ends (one without a plan where it is now): at the start every drone is about to move.
        With it, :attr:`Picture.clean_in_s` (when the maker knows the turn rates): how soon the picture, framed,
        holds no other drone (:meth:`_clean_in`)."""
        xs = {n: np.asarray(states[n], dtype=float) for n in self.cameras if states.get(n) is not None}
        ends: dict[str, np.ndarray] = {}
        if framed and ahead and subjects_ahead is not None:
            for n in xs:
                e = ahead.get(n)
                e = None if e is None else np.asarray(e, dtype=float).reshape(-1)
                if e is not None and e.size >= 3 and np.all(np.isfinite(e[:3])):
                    ends[n] = e[:3]
        out: dict[str, Picture] = {}
        for name, x in xs.items():
            others = [n for n in self.cameras if n != name and n in xs]
            if not np.all(np.isfinite(x)):
                out[name] = Picture(name, (math.inf,), len(others))
                continue
            seen = 0
            reach = max(self.radii[n] for n in others) if others else 0.0
            centers = np.array([xs[n][PX:PZ + 1] for n in others]) if others else np.zeros((0, 3))
            if others:
                seen = int(np.sum(spheres_in_frustum(x, centers, reach, self.intr)))
            blocked = sum(int(spheres_in_frustum(x, c, r, self.intr)[0]) for c, r in self.obstacles)
            errors, speeds = [], []
            prev = self._prev_uv[name]
            for sp in framing.get(name, ()):
                p = subjects.get(sp.subject)
                if not sp.weight > 0 or p is None:
                    continue
                p = np.asarray(p, dtype=float)
                errors.append(float(pixel_error(x, p, sp.screen, self.intr)))
                u, v, depth = project(x, p, self.intr)
                if depth > 0 and sp.subject in prev:
                    pu, pv = prev[sp.subject]
                    speeds.append(math.hypot(u - pu, v - pv) / self.dt_s)
                if depth > 0 or sp.subject not in prev:
                    prev[sp.subject] = (u, v)
            heading, tilt = float(x[YAW] + x[PAN]), float(x[TILT])
            axis = (math.cos(tilt) * math.cos(heading), math.cos(tilt) * math.sin(heading), math.sin(tilt))
            if_framed = clean_in = None
            if framed:
                setpoints = framing.get(name, ())
                turned_now = self._framed(x, setpoints, subjects)
                clean_in = self._clean_in(name, xs, ends, setpoints, subjects, subjects_ahead, turned_now, others,
                                          reach)
                if name in ends and subjects_ahead is not None:   # where the plans say everyone is about to be
                    there = np.array(x, dtype=float)
                    there[PX:PZ + 1] = ends[name]
                    turned = self._framed(there, setpoints, subjects_ahead)
                    near = np.array([ends.get(n, xs[n][PX:PZ + 1]) for n in others]) if others else centers
                else:
                    turned, near = turned_now, centers
                if turned is not None:
                    if_framed = int(np.sum(spheres_in_frustum(turned, near, reach, self.intr))) if others else 0
            out[name] = Picture(name, tuple(errors), seen, blocked, max(speeds) if speeds else 0.0, axis, if_framed,
                                clean_in)
        return out
