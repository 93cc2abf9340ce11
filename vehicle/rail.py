"""Virtual rails: a smooth path through the director's points, parametrised by arc length (theta in metres).

The path is a centripetal Catmull-Rom curve through the points (it passes through every
point, does not overshoot at sharp corners and never loops), resampled densely and re-fitted
against arc length with a cubic spline, so that ``|s'(theta)| = 1``. The MPCC sees the rail only
through the per-stage second-order expansion of :meth:`Rail.expansion`, so a rail can be
replaced while flying without rebuilding the solver.

A **closed** rail (``closed=True``: an orbit) also runs from its last point back to its first,
smoothly, and its parameter wraps: ``s(theta + length) = s(theta)``. The planner's progress on a
closed rail is not bounded: it counts on, lap after lap, and every function here takes such an
unwrapped theta.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np
from scipy.interpolate import CubicSpline, PPoly

try:   # the compiled evaluation under PPoly.__call__ (its per-call checks and conversions are most of a call's time)
    from scipy.interpolate import _ppoly
except ImportError:   # pragma: no cover - a SciPy without it: PPoly's own call
    _ppoly = None

_SAMPLES_PER_METRE = 20
_MIN_SAMPLES = 64
START_TOLERANCE_M = 0.3
"""Where a drone's position is about as close to several stretches of a rail (a near-closed rail's two
ends), it takes the rail up at the earliest of them: within this much of the nearest distance."""


def _catmull_rom(pts: np.ndarray, per_segment: int, closed: bool = False) -> np.ndarray:
    """Dense samples of the centripetal Catmull-Rom curve through pts.

    Open: the ends are extended by reflection. Closed: the points wrap around, and the curve
    returns to its first point (the first sample is repeated last).
    """
    if closed:
        ext = np.vstack([pts[-1:], pts, pts[:2]])
    else:
        ext = np.vstack([2 * pts[0] - pts[1], pts, 2 * pts[-1] - pts[-2]])
    out = [pts[:1]]
    for i in range(1, len(ext) - 2):
        p0, p1, p2, p3 = ext[i - 1], ext[i], ext[i + 1], ext[i + 2]
        t0 = 0.0
        t1 = t0 + np.linalg.norm(p1 - p0) ** 0.5
        t2 = t1 + np.linalg.norm(p2 - p1) ** 0.5
        t3 = t2 + np.linalg.norm(p3 - p2) ** 0.5
        t = np.linspace(t1, t2, per_segment + 1)[1:, None]
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        out.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    return np.vstack(out)


# the offsets across a rail that Rail.around samples: the rail itself, then rings of eight at half and all the band
_RING_ANGLES = np.linspace(0, 2 * np.pi, 8, endpoint=False)
_RING_F = np.repeat([0.5, 1.0], 8)
_RING_COS, _RING_SIN = np.tile(np.cos(_RING_ANGLES), 2), np.tile(np.sin(_RING_ANGLES), 2)


def row_norms(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=-1, keepdims=True)`` of a real array, its numbers (the square root of the summed
    squares, as it computes them) without its dispatch."""
    return np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=True))


def _linspace(lo: float, hi: float, num: int) -> np.ndarray:
    """``np.linspace(lo, hi, num)`` of two floats and num >= 2, its numbers (NumPy's steps: the unit range scaled,
    shifted, the end set), without its dispatch."""
    y = np.arange(num, dtype=float)
    delta = hi - lo
    step = delta / (num - 1)
    if step == 0:
        y /= num - 1
        y *= delta
    else:
        y *= step
    y += lo
    y[-1] = hi
    return y


class _Piecewise:
    """A piecewise polynomial (a :class:`scipy.interpolate.PPoly` along axis 0, real) evaluated as ``PPoly.__call__``
    evaluates it, the same compiled routine on the same arrays (the same numbers), without that call's per-call work
    (its checks, the array-API conversions): a rail is evaluated a few times every tick, on some 20 points."""

    def __init__(self, pp: PPoly) -> None:
        self.pp = pp
        c = np.asarray(pp.c)
        self._c = np.ascontiguousarray(c.reshape(c.shape[0], c.shape[1], -1))
        self._x = np.ascontiguousarray(pp.x, dtype=np.float64)
        self._tail = c.shape[2:]
        self._periodic = pp.extrapolate == "periodic"
        self._extrapolate = False if self._periodic else bool(pp.extrapolate)
        self._fast = _ppoly is not None and pp.axis == 0 and c.dtype == np.float64

    def derivative(self, nu: int = 1) -> _Piecewise:
        return _Piecewise(self.pp.derivative(nu))

    def __call__(self, x) -> np.ndarray:
        if not self._fast:
            return self.pp(x)
        if (type(x) is np.ndarray and x.ndim == 1 and x.dtype == np.float64 and x.flags.c_contiguous
                and len(self._tail) == 1):   # the common case: nothing to convert or reshape
            return self._evaluate(x)
        x = np.asarray(x)
        return self._evaluate(np.ascontiguousarray(x.ravel(), dtype=np.float64)).reshape(x.shape + self._tail)

    def _evaluate(self, x: np.ndarray) -> np.ndarray:
        """(len(x), values) at the points of a contiguous 1-D float array."""
        if self._periodic:   # onto [x[0], x[-1]], as PPoly maps a periodic one
            x = self._x[0] + (x - self._x[0]) % (self._x[-1] - self._x[0])
        out = np.empty((len(x), self._c.shape[2]), dtype=self._c.dtype)
        _ppoly.evaluate(self._c, self._x, x, 0, self._extrapolate, out)
        return out


class Rail:
    """A smooth, arc-length-parametrised 3D path s(theta); 0 <= theta <= length_m, or periodic when closed."""

    def __init__(self, points: Sequence[Sequence[float]], closed: bool = False):
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError("a rail is a list of [x, y, z] points")
        if not np.all(np.isfinite(pts)):
            raise ValueError("a rail point is not finite")
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        pts = pts[keep]
        self.closed = bool(closed)
        if self.closed:
            while len(pts) > 1 and np.linalg.norm(pts[-1] - pts[0]) <= 1e-9:  # a loop written back to its start
                pts = pts[:-1]
            if len(pts) < 3:
                raise ValueError("a closed rail needs at least 3 distinct points")
        if len(pts) < 2:
            raise ValueError("a rail needs at least 2 distinct points")
        self.points = pts
        closing = [np.linalg.norm(pts[0] - pts[-1])] if self.closed else []
        chord_m = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)) + sum(closing))
        if len(pts) == 2:
            self.length_m = chord_m
            direction = (pts[1] - pts[0]) / self.length_m
            theta = np.array([0.0, self.length_m])
            spline = CubicSpline(theta, np.stack([pts[0], pts[1]]), bc_type=((1, direction), (1, direction)))
        else:
            n = max(_MIN_SAMPLES, int(chord_m * _SAMPLES_PER_METRE))
            segments = len(pts) if self.closed else len(pts) - 1
            dense = _catmull_rom(pts, max(16, 8 * n // segments), self.closed)
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
            keep = np.concatenate([[True], np.diff(arc) > 1e-12])
            dense, arc = dense[keep], arc[keep]
            self.length_m = float(arc[-1])
            theta = np.linspace(0.0, self.length_m, n + 1)
            samples = np.stack([np.interp(theta, arc, dense[:, i]) for i in range(3)], axis=1)
            if self.closed:
                samples[-1] = samples[0]
                spline = CubicSpline(theta, samples, bc_type="periodic")
            else:
                spline = CubicSpline(theta, samples, bc_type="natural")
        self._spline = _Piecewise(spline)
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)
        n_grid = max(_MIN_SAMPLES, int(self.length_m * _SAMPLES_PER_METRE)) + 1
        self._grid = np.linspace(0.0, self.length_m, n_grid)
        if self.closed:
            self._grid = self._grid[:-1]  # theta = length is theta = 0
        self._grid_points = self._spline(self._grid)
        self._ring_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._grid_list: list[float] = self._grid.tolist()

    def clamp(self, theta):
        """theta inside the rail: clipped to [0, length] (open), wrapped onto [0, length) (closed)."""
        if self.closed:
            return np.mod(theta, self.length_m)
        return np.minimum(np.maximum(theta, 0.0), self.length_m)   # np.clip's numbers, without its overhead

    def position(self, theta) -> np.ndarray:
        """s(theta); beyond an open rail's ends the rail continues straight along its end tangent."""
        theta = np.asarray(theta, dtype=float)
        t = self.clamp(theta)
        p = self._spline(t)
        if self.closed:
            return p
        over = (theta - t)[..., None]
        return p + over * self.tangent(t)

    def tangent(self, theta) -> np.ndarray:
        """Unit tangent s'(theta)/|s'(theta)|."""
        d = self._d1(self.clamp(np.asarray(theta, dtype=float)))
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def expansion(self, theta_bar) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, s', s'') at each theta_bar (scalar or array): the second-order rail the MPCC uses near theta_bar.

        Beyond an open rail's ends the rail is continued as a straight line (no curvature); a
        closed rail wraps.
        """
        theta_bar = np.asarray(theta_bar, dtype=float)
        t = self.clamp(theta_bar)
        d1 = self._d1(t)
        if self.closed:
            return self._spline(t), d1, self._d2(t)
        inside = (theta_bar == t)[..., None]
        s0 = self._spline(t) + (theta_bar - t)[..., None] * d1 / row_norms(d1)
        return s0, d1, np.where(inside, self._d2(t), 0.0)

    def _window(self, theta_guess: float | None, window_m: float | None) -> tuple[np.ndarray, np.ndarray]:
        """(thetas, points) of the rail's samples within window_m of theta_guess (all of them without a window, or
        where fewer than two lie in it)."""
        grid, pts = self._grid, self._grid_points
        if theta_guess is not None and window_m is not None:
            if self.closed:
                gap = np.abs((grid - theta_guess + 0.5 * self.length_m) % self.length_m - 0.5 * self.length_m)
                sel = gap <= window_m
            elif math.isfinite(theta_guess) and math.isfinite(window_m):
                # |grid - theta_guess| <= window_m, in floats: the grid rises, so the samples within are a run of
                # them, found by bisection (the same test on the same numbers, not one on each sample)
                g, w = float(theta_guess), float(window_m)
                i0 = bisect.bisect_left(self._grid_list, -w, key=lambda x: x - g)
                i1 = bisect.bisect_right(self._grid_list, w, key=lambda x: x - g)
                if i1 - i0 >= 2:
                    grid, pts = grid[i0:i1], pts[i0:i1]
                return grid, pts
            else:
                sel = np.abs(grid - theta_guess) <= window_m
            if np.count_nonzero(sel) >= 2:
                grid, pts = grid[sel], pts[sel]
        return grid, pts

    def locate(self, p, theta_guess: float, window_m: float) -> float:
        """The theta of the rail's sample nearest to p within window_m of theta_guess: :meth:`project` to the
        sampling's resolution (5 cm), without its refinement, for following a drone along its rail every tick."""
        grid, pts = self._window(theta_guess, window_m)
        d = pts - np.asarray(p, dtype=float)
        return float(grid[int(np.argmin(np.einsum("ij,ij->i", d, d)))])

    def _candidates(self, p: np.ndarray, theta_guess: float | None, window_m: float | None):
        """(thetas, squared distances) of the best few local minima of |s(theta) - p| on the grid, refined."""
        grid, pts = self._window(theta_guess, window_m)
        d2 = np.sum((pts - p) ** 2, axis=1)
        # start from the grid's best few local minima: where the rail passes close to itself the
        # nearest grid point can lie on the other branch
        if len(d2) > 2:
            interior = np.flatnonzero((d2[1:-1] <= d2[:-2]) & (d2[1:-1] <= d2[2:])) + 1
            ends = [k for k, ok in ((0, d2[0] <= d2[1]), (len(d2) - 1, d2[-1] <= d2[-2])) if ok]
            starts = np.concatenate([interior, ends]).astype(int)
        else:
            starts = np.arange(len(d2))
        starts = starts[np.argsort(d2[starts])][:3] if len(starts) else np.array([int(np.argmin(d2))])
        out = [self._refine(p, float(grid[k])) for k in starts]
        return np.array([o[0] for o in out]), np.array([o[1] for o in out])

    def project(self, p, theta_guess: float | None = None, window_m: float | None = None) -> float:
        """theta* = argmin_theta |s(theta) - p| (paper Eq. 4), optionally searched only near theta_guess.

        On a closed rail the result lies in [0, length); see :meth:`unwrap_near` for a theta that
        continues a lap count.
        """
        thetas, errs = self._candidates(np.asarray(p, dtype=float), theta_guess, window_m)
        return float(thetas[int(np.argmin(errs))])

    def project_start(self, p) -> float:
        """Where a drone at p takes the rail up: the nearest point, or, where several stretches are about as
        near (the two ends of a rail that almost closes), the earliest of them."""
        thetas, errs = self._candidates(np.asarray(p, dtype=float), None, None)
        d = np.sqrt(np.maximum(errs, 0.0))
        near = d <= d.min() + START_TOLERANCE_M
        return float(np.min(thetas[near]))

    def unwrap_near(self, theta_wrapped: float, reference: float) -> float:
        """On a closed rail, the theta equal to theta_wrapped (mod length) nearest to reference (identity when open)."""
        if not self.closed:
            return float(theta_wrapped)
        L = self.length_m
        return float(reference + ((theta_wrapped - reference + 0.5 * L) % L) - 0.5 * L)

    def track(self, positions, window_m: float = 2.0) -> np.ndarray:
        """The rail parameter of each of a sequence of positions, followed continuously (unwrapped on a closed
        rail: it counts laps): each one projected near the previous one, the first with :meth:`project_start`."""
        out = np.zeros(len(positions))
        prev = None
        for i, p in enumerate(positions):
            p = np.asarray(p, dtype=float)
            if not np.all(np.isfinite(p)):
                out[i] = prev if prev is not None else 0.0
                continue
            if prev is None:
                theta = self.project_start(p)
            else:
                theta = self.unwrap_near(self.project(p, self.clamp(prev), window_m), prev)
            out[i] = prev = theta
        return out

    def _refine(self, p: np.ndarray, theta: float) -> tuple[float, float]:
        """A few Newton steps on 0.5 |s(theta) - p|^2 from theta, each kept only if it gets closer
        (near a tight bend a full step can overshoot onto the far side); (theta, squared error)."""
        e = self._spline(theta) - p
        err = float(e @ e)
        for _ in range(8):
            d1 = self._d1(theta)
            d2 = self._d2(theta)
            grad = float(e @ d1)
            hess = float(d1 @ d1 + e @ d2)
            if hess <= 1e-9:
                break
            step = grad / hess
            for _ in range(6):
                new = float(self.clamp(theta - step))
                e_new = self._spline(new) - p
                if float(e_new @ e_new) <= err:
                    break
                step *= 0.5
            else:
                break
            done = abs(new - theta) < 1e-9
            theta, e, err = new, e_new, float(e_new @ e_new)
            if done:
                break
        return theta, err

    def distance(self, p) -> float:
        """The contour error: distance from p to the closest point of the rail."""
        theta = self.project(p)
        return float(np.linalg.norm(self._spline(theta) - np.asarray(p, dtype=float)))

    def around(self, theta: float, reach_m: float, band_m: float, step_m: float = 0.25) -> np.ndarray:
        """Places near s(theta): along the rail within reach_m (every step_m), and across it (sideways and in
        height) within band_m, on two rings of eight and the rail itself. (K, 3)."""
        if self.closed:
            reach_m = min(reach_m, self.length_m / 2)
            lo, hi = theta - reach_m, theta + reach_m
        else:
            lo, hi = max(0.0, theta - reach_m), min(self.length_m, theta + reach_m)
        thetas = self.clamp(_linspace(lo, hi, max(3, int((hi - lo) / step_m) + 1)))   # on the rail: no extension
        pts = self._spline(thetas)
        t = self._d1(thetas)
        t /= row_norms(t)
        k = len(t)
        side = np.empty((k, 3))
        np.negative(t[:, 1], out=side[:, 0])
        side[:, 1] = t[:, 0]
        side[:, 2] = 0.0
        side /= np.maximum(row_norms(side), 1e-9)
        # t x side, written out (np.cross's numbers, a tenth of its time); side has no height
        t0, t1, t2 = t[:, 0], t[:, 1], t[:, 2]
        s0, s1, s2 = side[:, 0], side[:, 1], side[:, 2]
        up = np.empty((k, 3))
        np.subtract(t1 * s2, t2 * s1, out=up[:, 0])
        np.subtract(t2 * s0, t0 * s2, out=up[:, 1])
        np.subtract(t0 * s1, t1 * s0, out=up[:, 2])
        a, b = self._rings(band_m)   # the rail itself, then the two rings
        out = a * side[None]
        out += pts[None]
        out += b * up[None]
        return out.reshape(-1, 3)

    def _rings(self, band_m: float) -> tuple[np.ndarray, np.ndarray]:
        """The offsets of :meth:`around`'s places across the rail (sideways, up), (17, 1, 1) each, for a band."""
        rings = self._ring_cache.get(band_m)
        if rings is None:
            f = _RING_F * band_m
            rings = (np.concatenate([[0.0], f * _RING_COS])[:, None, None],
                     np.concatenate([[0.0], f * _RING_SIN])[:, None, None])
            if len(self._ring_cache) < 8:
                self._ring_cache[band_m] = rings
        return rings

    def sample(self, n: int = 200) -> np.ndarray:
        """n points along the rail, for pictures (a closed rail's last sample is its first again)."""
        return self._spline(np.linspace(0.0, self.length_m, n))
