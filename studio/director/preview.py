"""A flown shot to scrub through: every drone and actor at any moment, and the moments where a bound failed.

The director's "Fly it" flies a draft in the in-process simulator; :class:`Preview` is what the
page then shows of it: the flown trajectories (the path as it will be flown, not as drawn), each
drone's state and each actor's position at the sample nearest a moment, and :class:`Mark` s on
the timeline where the director's bounds failed, judged on the simulated true states by the
report's own measures:

- ``safety``: a drone inside an actor's or obstacle's ellipsoid, or two drones closer than their
  radii (:func:`studio.measure.metrics.safety_samples`);
- ``framing``: a camera's framed actor more than :data:`FRAMING_BOUND_PX` off where the shot
  wants it (:func:`studio.measure.metrics.pictures_of`, as the cut judges a picture);
- ``in view``: another drone in a camera's picture.

One mark per stretch of failing samples (a stretch goes on over gaps shorter than
:data:`MERGE_S`), at the stretch's start, with how long it lasted. Pure: no I/O.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from studio.measure.metrics import ellipsoid_clearance, pictures_of, safety_samples, subject_positions

__all__ = ["FRAMING_BOUND_PX", "MERGE_S", "Mark", "Preview"]

FRAMING_BOUND_PX = 40.0
"""A framed actor further off its place than this (px) fails the director's framing bound (the eval's p90 bound)."""
MERGE_S = 0.25
"""Failing samples closer than this (s) are one stretch, one mark."""


@dataclass(frozen=True)
class Mark:
    """A stretch of a flown shot where a bound failed: from ``t`` for ``duration_s``, of ``kind``
    (``safety``, ``framing``, ``in view``), and what failed (``what``: the drone or the pair)."""

    t: float
    duration_s: float
    kind: str
    what: str

    @property
    def label(self) -> str:
        return f"{self.t:.2f} s {self.kind}: {self.what} ({self.duration_s:.2f} s)"


def _stretches(flags: np.ndarray, dt_s: float) -> list[tuple[int, int]]:
    """(first, last) sample of each run of True in ``flags``, runs closer than MERGE_S joined."""
    idx = np.flatnonzero(flags)
    if idx.size == 0:
        return []
    gap = max(1, int(round(MERGE_S / dt_s)))
    out = [[int(idx[0]), int(idx[0])]]
    for i in idx[1:]:
        if i - out[-1][1] <= gap:
            out[-1][1] = int(i)
        else:
            out.append([int(i), int(i)])
    return [(a, b) for a, b in out]


class Preview:
    """A flown shot's samples (``times`` (n,), ``drones`` name -> states (n, NX), ``subjects`` name -> (n, 3)) and its
    :attr:`marks`, made by :meth:`of` from a shot and the :class:`~agent.records.ShotLog` it was flown into."""

    def __init__(self, times: np.ndarray, drones: dict[str, np.ndarray], subjects: dict[str, np.ndarray],
                 marks: Iterable[Mark] = ()) -> None:
        self.times = np.asarray(times, dtype=float)
        self.drones = drones
        self.subjects = subjects
        self.marks = sorted(marks, key=lambda m: (m.t, m.kind, m.what))

    @property
    def duration_s(self) -> float:
        return float(self.times[-1]) if self.times.size else 0.0

    @property
    def dt_s(self) -> float:
        return float(self.times[1] - self.times[0]) if self.times.size > 1 else 0.0

    def index(self, t: float) -> int:
        """The sample nearest ``t`` (clamped to the shot)."""
        if self.times.size == 0:
            raise ValueError("an empty preview has no moments")
        k = int(np.searchsorted(self.times, float(t)))
        if k >= self.times.size:
            return self.times.size - 1
        if k > 0 and float(t) - self.times[k - 1] < self.times[k] - float(t):
            return k - 1
        return k

    def at(self, t: float) -> tuple[int, dict[str, np.ndarray], dict[str, np.ndarray]]:
        """The sample nearest ``t``: its index, every drone's state and every actor's position then."""
        k = self.index(t)
        drones = {n: s[min(k, len(s) - 1)] for n, s in self.drones.items() if len(s)}
        subjects = {n: p[min(k, len(p) - 1)] for n, p in self.subjects.items() if len(p)}
        return k, drones, subjects

    def paths(self) -> dict[str, np.ndarray]:
        """Each drone's flown positions (n, 3): its trajectory."""
        return {n: np.asarray(s, dtype=float)[:, :3] for n, s in self.drones.items()}

    def failing(self, t: float) -> list[Mark]:
        """The marks whose stretch holds ``t`` (within half a sample)."""
        h = 0.5 * self.dt_s + 1e-9
        return [m for m in self.marks if m.t - h <= t <= m.t + m.duration_s + h]

    @classmethod
    def of(cls, shot, log) -> Preview:
        dt = float(log.dt_s)
        drones = {d.name: np.asarray(d.states, dtype=float) for d in log.drones if d.states}
        n = min((len(s) for s in drones.values()), default=0)
        times = np.asarray(log.times[:n], dtype=float) if len(log.times) >= n else np.arange(n) * dt
        subjects = {name: np.asarray(path[:n], dtype=float).reshape(-1, 3)
                    for name, path in subject_positions(shot, log).items()}
        marks: list[Mark] = []

        def add(flags: np.ndarray, kind: str, what: str, offset: int = 0) -> None:
            for a, b in _stretches(flags, dt):
                a, b = min(a + offset, n - 1), min(b + offset, n - 1)
                marks.append(Mark(float(times[a]), float(times[b] - times[a]), kind, what))

        radii = {s.name: np.asarray(s.radii, dtype=float) for s in shot.subjects}
        for name, d in drones.items():
            p = d[:n, :3]
            for s, r in radii.items():
                if s in subjects and len(subjects[s]) >= n:
                    add(ellipsoid_clearance(p, subjects[s][:n], r) < 1.0, "safety", f"{name} in {s}'s keep-out")
            for j, ob in enumerate(getattr(shot, "obstacles", []) or []):
                add(ellipsoid_clearance(p, ob.center, ob.radii) < 1.0, "safety", f"{name} in obstacle {j}")
        for a, b, sep, r in safety_samples(shot, log).pairs:
            add(sep[:n] < r, "safety", f"{a} and {b} closer than their radii")
        pictures = pictures_of(shot, log)   # tick k: the state at sample k + 1
        if pictures:
            for name in drones:
                framing = np.array([bool(p.get(name) and p[name].framing_px
                                         and max(p[name].framing_px) > FRAMING_BOUND_PX) for p in pictures])
                add(framing, "framing", name, offset=1)
                seen = np.array([bool(p.get(name) and p[name].drones_in_view > 0) for p in pictures])
                add(seen, "in view", f"{name} sees another drone", offset=1)
        return cls(times, {k: v[:n] for k, v in drones.items()}, subjects, marks)
