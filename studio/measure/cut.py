"""The cut: which camera is on air at every moment, chosen as an editor would (issue "What the audience sees").

Each camera's picture at a moment is a :class:`Picture`: how far its framed actors sit from where
the shot wants them, whether another drone or an obstacle is in it, how fast its actors move
across it (motion blur). A picture is *clean* when no other drone is in it and every actor it
frames is within :data:`CLEAN_PX` of its place. :func:`score` ranks pictures (a clean one above
any other); :class:`Cutter` applies the editor's rules tick by tick:

- the first shot on air is the picture that, framed as the shot wants it, soonest holds no other drone (at
  the start every camera is still turning onto its actors and every drone is about to move: the picture it is
  about to have says more than the one it has; :attr:`Picture.clean_in_s`: looked at when the camera will
  have turned onto its actor, at its turn rates, and where the drones' first plans end, their horizon on, with
  everyone on the way there), then the one that holds none framed where the first plans end
  (:attr:`Picture.drones_if_framed`), then the best picture;
- a shot stays on air at least ``min_hold_s`` (the shot's ``[cut] min_hold_s``, default 1.5 s);
- after that it cuts to the best picture only when that one is clearly better (by
  :data:`BETTER_BY`), and never to a camera on nearly the same line of view (optical axes within
  :data:`SAME_LINE_DEG`: a jump cut), unless the picture on air is not clean and the other is;
- the director may take a camera (it stays on air until handed back) and hand back to the cut.

Pure: the pictures come from the caller (:func:`studio.measure.metrics.pictures_of` makes them from a shot's
log, on the true states, for the report and the eval).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["BETTER_BY", "CLEAN_PX", "SAME_LINE_DEG", "CutEntry", "Cutter", "Picture", "clean_shares", "cut_log",
           "on_air", "score"]

CLEAN_PX = 40.0
"""An actor within this many pixels of where the shot wants it is framed (the eval's framing bound)."""
BETTER_BY = 0.15
"""How much higher another picture must score to cut to it (a camera that just became best by a hair is not)."""
SAME_LINE_DEG = 30.0
"""Two cameras whose optical axes are within this angle film along nearly the same line: a cut between them jumps."""
BLUR_PX_S = 1500.0
"""Actors crossing the picture at this image speed (px/s) and faster cost a picture its whole motion-blur share."""


@dataclass(frozen=True)
class Picture:
    """One camera's picture at one moment.

    ``framing_px``: the pixel error of each actor it frames (empty: it frames none); ``drones_in_view`` and
    ``obstacles_in_view``: how many other drones and obstacles reach into it; ``image_speed_px_s``: how fast its
    framed actors cross it; ``axis``: its optical axis (world frame, unit); ``drones_if_framed``: how many other
    drones would be in it were the camera turned to frame its actor where the shot wants it, where the plans say
    the drones are about to be (None: not known, or no actor to frame), what the picture is about to hold while a
    camera is still turning onto its actors; ``clean_in_s``: how soon, framed, it holds no other drone (s: the time
    to turn onto its actor, or the plans' horizon; inf: not within it; None: not known).
    """

    camera: str
    framing_px: tuple[float, ...]
    drones_in_view: int
    obstacles_in_view: int = 0
    image_speed_px_s: float = 0.0
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    drones_if_framed: int | None = None
    clean_in_s: float | None = None

    @property
    def clean(self) -> bool:
        """No other drone in it, and every actor it frames within :data:`CLEAN_PX` of its place."""
        return self.drones_in_view == 0 and bool(self.framing_px) and all(
            math.isfinite(e) and e <= CLEAN_PX for e in self.framing_px)


def score(p: Picture) -> float:
    """How good a picture is to put on air, higher better: 1 for being clean, then its framing (1 at the actors'
    places, 0 from 4x the bound off), less for other drones, obstacles and motion blur in it."""
    if p.framing_px and all(math.isfinite(e) for e in p.framing_px):
        framing = float(np.mean([max(0.0, 1.0 - e / (4 * CLEAN_PX)) for e in p.framing_px]))
    else:
        framing = 0.0
    blur = min(1.0, max(0.0, p.image_speed_px_s) / BLUR_PX_S) if math.isfinite(p.image_speed_px_s) else 1.0
    return ((1.0 if p.clean else 0.0) + 0.5 * framing - 0.25 * min(p.drones_in_view, 2)
            - 0.1 * min(p.obstacles_in_view, 2) - 0.2 * blur)


def _soon(p: Picture) -> float:
    """:attr:`Picture.clean_in_s`, inf where it is not known."""
    s = p.clean_in_s
    return math.inf if s is None or not math.isfinite(s) else max(0.0, float(s))


def _angle_deg(a: Sequence[float], b: Sequence[float]) -> float:
    u, v = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    c = float(np.dot(u, v) / max(np.linalg.norm(u) * np.linalg.norm(v), 1e-12))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _why(p: Picture) -> str:
    """What keeps a picture from being clean, in words."""
    if p.drones_in_view:
        return f"another drone in {p.camera}'s picture" if p.drones_in_view == 1 else \
            f"{p.drones_in_view} other drones in {p.camera}'s picture"
    if not p.framing_px:
        return f"{p.camera} frames no actor"
    return f"{p.camera} frames its actors {max(p.framing_px):.0f} px off"


@dataclass(frozen=True)
class CutEntry:
    """A shot on air from ``t`` (s): ``camera``, and why it was chosen."""

    t: float
    camera: str
    reason: str

    def as_dict(self) -> dict:
        return {"t": round(float(self.t), 3), "camera": self.camera, "reason": self.reason}


class Cutter:
    """The cut as a state machine: :meth:`step` with every camera's picture at each moment, in time order; it
    returns the new :class:`CutEntry` when the shot on air changes (None otherwise)."""

    def __init__(self, cameras: Iterable[str], *, min_hold_s: float = 1.5, better_by: float = BETTER_BY,
                 same_line_deg: float = SAME_LINE_DEG) -> None:
        self.cameras = list(cameras)
        if not self.cameras:
            raise ValueError("a cut needs at least one camera")
        if not (math.isfinite(min_hold_s) and min_hold_s >= 0):
            raise ValueError(f"min_hold_s must be a non-negative number, got {min_hold_s!r}")
        self.min_hold_s, self.better_by, self.same_line_deg = float(min_hold_s), float(better_by), float(same_line_deg)
        self.on_air: str | None = None
        self.since = 0.0
        self.taken: str | None = None   # the director's choice, while it lasts
        self.entries: list[CutEntry] = []

    def take(self, camera: str) -> None:
        """The director puts `camera` on air (from the next step) until :meth:`release`."""
        if camera not in self.cameras:
            raise KeyError(f"unknown camera {camera!r} (the cut has {', '.join(self.cameras)})")
        self.taken = camera

    def release(self) -> None:
        """Hand back to the automatic cut."""
        self.taken = None

    def _put(self, t: float, camera: str, reason: str) -> CutEntry:
        self.on_air, self.since = camera, float(t)
        entry = CutEntry(float(t), camera, reason)
        self.entries.append(entry)
        return entry

    def step(self, t: float, pictures: dict[str, Picture]) -> CutEntry | None:
        known = {c: p for c, p in pictures.items() if c in self.cameras}
        if self.taken is not None:
            if self.on_air != self.taken:
                return self._put(t, self.taken, "the director took it")
            return None
        if not known:
            return None
        scores = {c: score(p) for c, p in known.items()}
        best = max(scores, key=lambda c: (scores[c], -self.cameras.index(c)))
        if self.on_air is None or self.on_air not in known:
            first = max(scores, key=lambda c: (-_soon(known[c]), known[c].drones_if_framed == 0, scores[c],
                                               -self.cameras.index(c)))
            what = "clean" if known[first].clean else _why(known[first])
            if not known[first].clean and math.isfinite(_soon(known[first])):
                what += f", and no other drone in it once framed, in {_soon(known[first]):.1f} s"
            elif known[first].drones_if_framed == 0 and not known[first].clean:
                what += ", and no other drone in it once framed"
            return self._put(t, first, f"the best picture ({what})")
        if best == self.on_air or t - self.since < self.min_hold_s - 1e-9:
            return None
        here, there = known[self.on_air], known[best]
        if scores[best] < scores[self.on_air] + self.better_by:
            return None
        rescue = there.clean and not here.clean
        if not rescue and _angle_deg(here.axis, there.axis) < self.same_line_deg:
            return None   # nearly the same line of view: a jump cut, and no picture to rescue
        if rescue:
            return self._put(t, best, f"{_why(here)}; {best}'s is clean")
        return self._put(t, best, f"{best}'s picture is clearly better ({scores[best]:.2f} against "
                                  f"{scores[self.on_air]:.2f})")


def cut_log(pictures: Sequence[dict[str, Picture]], dt_s: float, cameras: Sequence[str], *,
            min_hold_s: float = 1.5) -> list[CutEntry]:
    """The cut of a whole shot from its pictures, one dict per tick (tick k at time k * dt_s)."""
    cutter = Cutter(cameras, min_hold_s=min_hold_s)
    for k, pics in enumerate(pictures):
        cutter.step(k * float(dt_s), pics)
    return cutter.entries


def on_air(cut: Sequence[CutEntry], n_ticks: int, dt_s: float) -> list[str | None]:
    """The camera on air at each tick."""
    out: list[str | None] = []
    j = -1
    for k in range(n_ticks):
        t = k * float(dt_s)
        while j + 1 < len(cut) and cut[j + 1].t <= t + 1e-9:
            j += 1
        out.append(cut[j].camera if j >= 0 else None)
    return out


def clean_shares(cut: Sequence[CutEntry], pictures: Sequence[dict[str, Picture]], dt_s: float,
                 cameras: Sequence[str]) -> tuple[float, float]:
    """(the share of the shot's ticks with a clean picture on air, the best single camera's share of clean ticks)."""
    n = len(pictures)
    if n == 0:
        return 0.0, 0.0
    air = on_air(cut, n, dt_s)
    clean_on_air = sum(1 for k in range(n) if air[k] is not None and air[k] in pictures[k] and pictures[k][air[k]].clean)
    best = max((sum(1 for k in range(n) if c in pictures[k] and pictures[k][c].clean) for c in cameras), default=0)
    return clean_on_air / n, best / n
