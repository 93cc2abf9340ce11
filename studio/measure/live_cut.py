"""The cut made live: the agents' traces and the motion capture, as they arrive, into the shot on air.

:class:`LiveCut` assembles the moments of a shot from what the studio hears and steps a
:class:`studio.measure.cut.Cutter` through them, moment after moment, exactly as the report cuts the
flown log after the fact (:func:`studio.measure.metrics.cut_of`): the cut's tick ``k`` (at ``k * dt``)
pictures sample ``k + 1``, every drone's state after its turn of tick ``k`` (``TraceMsg.x_next``,
the simulated twin's true state; a real drone's measured state at its turn) with the framing it
flew in tick ``k``, and every actor where motion capture saw it at ``(k + 1) * dt``.

A moment is cut once every drone's trace of its tick and every actor's measurement of its time
have come (the shot's last moment needs no measurement: no tick comes to make it), or once a
later one has (the missing drone did not plan: it holds its state and its framing, as the
report's log holds it; a missing actor is where it was last seen, moved on by its measured
velocity). :meth:`LiveCut.finish` cuts what is left when the shot ends. The
director's take and hand-back (:meth:`take`, :meth:`release`) act from the next moment cut.

Pure: the scene service (:mod:`studio.run.scene`) feeds it and publishes what it returns.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from agent.records import FramingSetpoint, shot_framing, wire_framing
from protocol.runtime import CutMsg
from studio.measure.cut import CutEntry, Cutter
from studio.measure.pictures import PictureMaker, plans_lead_s, subjects_ahead
from vehicle import model

__all__ = ["LiveCut", "cut_message"]


def cut_message(entry: CutEntry, dt_s: float, *, taken: bool = False) -> CutMsg:
    """The ``CutMsg`` of a shot put on air (its tick from its time), as the scene publishes it and the sim records it."""
    return CutMsg(t=float(entry.t), tick=int(round(entry.t / dt_s)), camera=entry.camera, reason=entry.reason,
                  taken=bool(taken))


class LiveCut:
    """The live cut of one shot (see the module docstring)."""

    def __init__(self, shot: Any) -> None:
        self.shot = shot
        self.dt = float(shot.dt)
        self.ticks = int(shot.ticks)
        self.cameras = [d.name for d in shot.drones]
        self.subjects = [s.name for s in shot.subjects]
        self.maker = PictureMaker.for_shot(shot)
        self.cutter = Cutter(self.cameras, min_hold_s=float(shot.cut.min_hold_s))
        self.state = {d.name: model.hover_state(d.start, d.yaw, d.gimbal_tilt) for d in shot.drones}
        self.framing = {d.name: shot_framing(d) for d in shot.drones}
        self._traces: dict[tuple[str, int], tuple[np.ndarray, tuple[FramingSetpoint, ...], np.ndarray | None]] = {}
        self._newest_trace: dict[str, int] = {}
        self._seen: dict[str, tuple[float, np.ndarray, np.ndarray]] = {}   # actor -> newest (t, position, velocity)
        self._mocap: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}   # (actor, sample) -> (position, velocity)
        self.lead_s = plans_lead_s(shot)
        self.next_tick = 0          # the next cut tick (it pictures sample next_tick + 1)
        self.pictures = 0

    @property
    def entries(self) -> list[CutEntry]:
        return self.cutter.entries

    @property
    def on_air(self) -> str | None:
        return self.cutter.on_air

    @property
    def taken(self) -> str | None:
        return self.cutter.taken

    def take(self, camera: str) -> None:
        self.cutter.take(camera)

    def release(self) -> None:
        self.cutter.release()

    # ------------------------------------------------------------------ what arrives
    def trace(self, drone: str, tick: int, x: Sequence[float] | None,
              framing: Sequence[Sequence[Any]], plan_end: Sequence[float] | None = None) -> list[CutEntry]:
        """A drone's turn of `tick`: its state after the turn (None: keep the one it had), its framing in force
        (``[subject, screen_x, screen_y, distance_m, weight]`` each, as in ``TraceMsg``) and its plan's last state
        (``TraceMsg.plan_end``; None: none known). The entries it completes."""
        if drone not in self.state or tick < self.next_tick:
            return []
        xs = self.state[drone] if x is None else np.asarray(x, dtype=float)
        end = None if plan_end is None else np.asarray(plan_end, dtype=float)
        self._traces[(drone, int(tick))] = (xs, wire_framing(framing), end)
        self._newest_trace[drone] = max(int(tick), self._newest_trace.get(drone, -1))
        return self._advance()

    def mocap(self, subject: str, t: float, position: Sequence[float],
              velocity: Sequence[float] = (0.0, 0.0, 0.0)) -> list[CutEntry]:
        """An actor measured at shot time `t`. The entries it completes."""
        if subject not in self.subjects:
            return []
        p, v = np.asarray(position, dtype=float), np.asarray(velocity, dtype=float)
        sample = int(round(float(t) / self.dt))
        self._mocap[(subject, sample)] = (p, v)
        if subject not in self._seen or t >= self._seen[subject][0]:
            self._seen[subject] = (float(t), p, v)
        return self._advance()

    def finish(self, ticks: int | None = None) -> list[CutEntry]:
        """The shot ended: cut every moment left up to `ticks` (default: every tick any trace reached)."""
        last = max(self._newest_trace.values(), default=-1) + 1 if ticks is None else int(ticks)
        out = []
        while self.next_tick < last:
            out += self._cut(self.next_tick)
        return out

    # ------------------------------------------------------------------ the moments
    def _ready(self, k: int) -> bool:
        drones = all((n, k) in self._traces or self._newest_trace.get(n, -1) > k for n in self.cameras)
        later = any(s > k + 1 for (_, s) in self._mocap)
        last = k + 1 >= self.ticks     # the shot's last sample: no tick comes to measure its actors
        actors = all((s, k + 1) in self._mocap for s in self.subjects) or later or last
        return drones and actors

    def _advance(self) -> list[CutEntry]:
        out = []
        while self._ready(self.next_tick):
            out += self._cut(self.next_tick)
        return out

    def _cut(self, k: int) -> list[CutEntry]:
        ahead: dict[str, np.ndarray | None] = {}
        for n in self.cameras:
            got = self._traces.pop((n, k), None)
            if got is not None:
                self.state[n], self.framing[n], ahead[n] = got
        t_sample = (k + 1) * self.dt
        actors, velocities = {}, {}
        for s in self.subjects:
            got = self._mocap.get((s, k + 1))
            if got is None and s in self._seen:
                t_seen, p_seen, v_seen = self._seen[s]
                got = (p_seen + v_seen * (t_sample - t_seen), v_seen)
            if got is not None:
                actors[s], velocities[s] = got
        for key in [key for key in self._mocap if key[1] <= k + 1]:
            del self._mocap[key]
        framed = self.cutter.on_air is None   # only the opening shot asks what a picture is about to hold
        later = subjects_ahead(actors, velocities, self.lead_s) if framed else None
        pics = self.maker.at(self.state, self.framing, actors, framed=framed, ahead=ahead, subjects_ahead=later)
        self.pictures += 1
        self.next_tick = k + 1
        entry = self.cutter.step(k * self.dt, pics)
        return [] if entry is None else [entry]
