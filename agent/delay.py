"""Delay compensation without I/O: the inputs an agent sent, the model run forward over them, and what the delays measure.

A drone's state reaches its agent late (the link's and the motion capture's latency) and the
input planned from it acts later still (the command link's latency). The agent therefore
plans for the moment its input takes effect: :class:`InputHistory` keeps each input it sent
with the time it takes effect at the drone, and :func:`propagate` runs the planner's own model
(:func:`vehicle.dynamics.step`, with the estimated disturbance) from the estimate's time to
that moment through the inputs in effect meanwhile. :class:`RunningQuantiles` keeps a window
of measured figures (ages, tracking errors) for the health report and the margins.

Times are the agent's shot clock in seconds; an input sent at ``t`` with an input delay ``D``
acts from ``t + D`` until the next one acts.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np

from protocol.messages import PLAN_MARGIN_MAX_M
from vehicle import dynamics, model

__all__ = ["MARGIN_QUANTILE", "MAX_MARGIN_M", "InputHistory", "PredictionErrors", "RunningQuantiles", "StageErrors", "propagate",
           "MAX_PREDICT_S", "TUBE_MIN_SAMPLES"]

MAX_PREDICT_S = 1.0
"""The longest prediction the agent makes (s): a state older than this is treated as this old (a stalled link is
the failsafes' business, not the predictor's)."""

MAX_MARGIN_M = PLAN_MARGIN_MAX_M
"""The most a drone adds to its collision radius for its tracking error (m): beyond that the failsafes act."""
MARGIN_QUANTILE = 0.9
"""A margin covers this quantile of the measured tracking error."""

TUBE_MIN_SAMPLES = 20
"""A stage of the tube goes by its measured miss alone once it has this many (a second of plans at 20 Hz); before,
no less than its prior (:meth:`StageErrors.tube`)."""

_EPS = 1e-9


class InputHistory:
    """The inputs sent, each with the time it takes effect; the zero input (hover) before the first."""

    def __init__(self, keep_s: float = 3.0) -> None:
        self.keep_s = float(keep_s)
        self._items: deque[tuple[float, np.ndarray]] = deque()

    def __len__(self) -> int:
        return len(self._items)

    def add(self, t_effect: float, u) -> None:
        """An input that acts from ``t_effect`` on (a later one that acts earlier replaces what it overtakes)."""
        u = np.asarray(u, dtype=float).reshape(model.NU).copy()
        if not np.isfinite(u).all():
            u = np.zeros(model.NU)   # what the drone flies for a non-finite input: hover
        while self._items and self._items[-1][0] >= t_effect - _EPS:
            self._items.pop()
        self._items.append((float(t_effect), u))
        # forget what no prediction reaches back to, but keep the input in effect then
        while len(self._items) > 1 and self._items[1][0] <= t_effect - self.keep_s:
            self._items.popleft()

    def at(self, t: float) -> np.ndarray:
        """The input in effect at time ``t``."""
        u = np.zeros(model.NU)
        for t_eff, ui in self._items:
            if t_eff <= t + _EPS:
                u = ui
            else:
                break
        return u

    def pieces(self, t_a: float, t_b: float) -> list[tuple[float, float, np.ndarray]]:
        """``[(start, end, u), ...]``: the inputs in effect over ``[t_a, t_b]``, piece by piece."""
        out: list[tuple[float, float, np.ndarray]] = []
        if t_b <= t_a + _EPS:
            return out
        start, u = t_a, self.at(t_a)
        for t_eff, ui in self._items:
            if t_eff <= t_a + _EPS:
                continue
            if t_eff >= t_b - _EPS:
                break
            out.append((start, t_eff, u))
            start, u = t_eff, ui
        out.append((start, t_b, u))
        return out


def propagate(x, t_a: float, t_b: float, inputs: InputHistory, mp, dist=None, max_step_s: float = 0.05) -> np.ndarray:
    """The model state at ``t_b`` from ``x`` at ``t_a``, flown through the inputs in effect (steps of at most
    ``max_step_s``); ``x`` itself when ``t_b <= t_a``."""
    x = np.asarray(x, dtype=float).reshape(model.NX).copy()
    t_b = min(t_b, t_a + MAX_PREDICT_S)
    for start, end, u in inputs.pieces(t_a, t_b):
        span = end - start
        n = max(1, int(math.ceil(span / max_step_s - 1e-6)))
        h = span / n
        for _ in range(n):
            x = dynamics.step(x, u, mp, h, dist)
    return x


class RunningQuantiles:
    """The last ``size`` values of a measured figure, and their quantiles (0 before the first; interpolated
    linearly between order statistics, as ``numpy.quantile`` does). Kept sorted as they come: a quantile is a
    look-up, asked every tick."""

    def __init__(self, size: int = 200) -> None:
        self._values: deque[float] = deque(maxlen=int(size))
        self._sorted: list[float] = []

    def __len__(self) -> int:
        return len(self._values)

    def add(self, value: float) -> None:
        if not math.isfinite(value):
            return
        value = float(value)
        if len(self._values) == self._values.maxlen:
            del self._sorted[bisect.bisect_left(self._sorted, self._values[0])]
        self._values.append(value)
        bisect.insort(self._sorted, value)

    def quantile(self, q: float) -> float:
        s = self._sorted
        if not s:
            return 0.0
        pos = min(max(float(q), 0.0), 1.0) * (len(s) - 1)
        lo = int(math.floor(pos))
        hi = min(lo + 1, len(s) - 1)
        return s[lo] + (s[hi] - s[lo]) * (pos - lo)

    def median(self) -> float:
        return self.quantile(0.5)


class PredictionErrors:
    """How far what was predicted misses what is measured later: the tracking error a margin is sized from.

    :meth:`predicted` keeps a predicted trajectory (positions at ``t0 + k dt``, k = 0..);
    :meth:`measured` scores a measurement of time ``t`` against every kept trajectory that
    reaches ``t`` within its first ``stages`` stages, and keeps the worst miss (m) in a window.
    """

    def __init__(self, dt_s: float, *, stages: int = 2, keep: int = 8, window: int = 100) -> None:
        self.dt_s = float(dt_s)
        self.stages = int(stages)
        self._plans: deque[tuple[float, np.ndarray]] = deque(maxlen=int(keep))
        self.errors = RunningQuantiles(window)

    def predicted(self, t0: float, positions) -> None:
        p = np.asarray(positions, dtype=float).reshape(-1, 3)
        if np.isfinite(p).all() and math.isfinite(t0):
            self._plans.append((float(t0), p[: self.stages + 1].copy()))

    def measured(self, t: float, position) -> float | None:
        """The worst miss of this measurement (m), or None when no kept trajectory reaches it."""
        p = np.asarray(position, dtype=float).reshape(3)
        worst = None
        for t0, traj in self._plans:
            k = (t - t0) / self.dt_s
            j = int(round(k))
            if 0 <= j < len(traj) and abs(k - j) < 0.25:
                e = float(np.linalg.norm(p - traj[j]))
                worst = e if worst is None else max(worst, e)
        if worst is not None:
            self.errors.add(worst)
        return worst


class StageErrors:
    """How far each stage of a plan misses where the drone was when that stage came: the tube a plan keeps.

    :class:`PredictionErrors` sizes the margin from a plan's first stages; a plan's later stages miss by more
    (each tick plans again from where the drone is, and a drone that answers its inputs later than the
    planner's model says brakes later than planned: on rotorpy with 100 ms latency the 90th percentile
    grows from 4 cm at the first stage to 14 cm at the tenth and 30 cm at the twentieth, on the planner's
    own twin it stays under 1 cm to the tenth). :meth:`tube` gives each stage the margin its own measured
    miss asks for, so that a plan that has to stop short of an obstacle or an actor stops short of it
    by what the drone will overshoot, and brakes early enough to; near the drone the tube is the margin. The miss
    holds the plans' own changes too (a later plan going elsewhere): the planner keeps the tube against what does
    not plan (actors, obstacles), not against other drones.

    :meth:`predicted` keeps the last ``stages + 1`` plans (positions at ``t0 + k dt``, k = 0..stages);
    :meth:`measured` scores a measurement of time ``t`` against every kept plan at the stage that reaches ``t``.
    """

    def __init__(self, dt_s: float, stages: int, *, window: int = 100) -> None:
        self.dt_s = float(dt_s)
        self.stages = int(stages)
        self._plans: deque[tuple[float, np.ndarray]] = deque(maxlen=self.stages + 1)
        self._errors = [RunningQuantiles(window) for _ in range(self.stages + 1)]
        self.measurements = 0   # finite measurements taken

    def predicted(self, t0: float, positions) -> None:
        p = np.asarray(positions, dtype=float).reshape(-1, 3)
        if np.isfinite(p).all() and math.isfinite(t0):
            self._plans.append((float(t0), p[: self.stages + 1].copy()))

    def measured(self, t: float, position) -> None:
        p = np.asarray(position, dtype=float).reshape(3)
        if not np.isfinite(p).all():
            return
        self.measurements += 1
        for t0, traj in self._plans:
            k = (t - t0) / self.dt_s
            j = int(round(k))
            if 0 <= j < len(traj) and abs(k - j) < 0.25:
                d = traj[j] - p
                self._errors[j].add(math.sqrt(float(d @ d)))

    @property
    def wants_prior(self) -> bool:
        """Whether :meth:`tube` may still take a prior: for its first ``TUBE_MIN_SAMPLES + stages`` measurements."""
        return self.measurements < TUBE_MIN_SAMPLES + self.stages

    def tube(self, q: float, floor: float, cap: float, prior=None) -> np.ndarray:
        """Per stage (``stages + 1``): the ``q`` quantile of its measured miss, never less than an earlier stage's
        nor than ``floor`` (the near stages' margin), at most ``cap``; a stage not yet measured takes the one
        before it. ``prior`` (per stage, optional): what a stage's miss is expected to be before it is measured;
        it holds where a stage has fewer than :data:`TUBE_MIN_SAMPLES` measured misses, for the first
        ``TUBE_MIN_SAMPLES + stages`` measurements at most (a plan's last stages are never measured when the
        measurements come later than the plans start, by more than the kept plans reach: they then take the
        last measured stage's, as before)."""
        out = np.empty(self.stages + 1)
        prev = float(floor)
        pr = None if prior is None or not self.wants_prior else np.asarray(prior, dtype=float).reshape(-1)
        if pr is not None and (pr.shape != out.shape or not np.isfinite(pr).all()):
            pr = None
        for j, e in enumerate(self._errors):
            if len(e):
                prev = max(prev, e.quantile(q))
            if pr is not None and len(e) < TUBE_MIN_SAMPLES:
                prev = max(prev, float(pr[j]))
            out[j] = prev
        return np.minimum(out, max(float(cap), float(floor)))
