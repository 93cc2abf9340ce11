"""The simulated set, once: the scripted actors, the shot's events when they fall due, and motion capture.

One piece of code for both runs of a shot: the in-process simulator (:mod:`agent.simulate`)
calls it each tick; the scene service (``skyrail scene``) runs it behind Zenoh and publishes what
it measures as ``MocapMsg`` s. So ``demo --noise S --latency-ms L --seed N`` measures the actors
exactly as ``sim`` with the same flags does.

Motion capture is each scripted position ``latency_s`` late (its time stamp says when it was
taken), with Gaussian noise from one seeded generator drawn subject by subject, tick by tick.
The agent takes a measurement's age as its tick's time minus the stamp (``MocapMsg.age``). No I/O, no clock.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from protocol.messages import MocapMsg

__all__ = ["World", "MOCAP_SEED_OFFSET", "EVENT_SLACK_S"]

MOCAP_SEED_OFFSET = 104729
"""The motion capture's noise is seeded with the run's seed plus this (the drones' links use seed + their index)."""
EVENT_SLACK_S = 1e-9
"""An event at ``at`` falls due in the first tick whose time is at least ``at`` less this."""


class World:
    """The shot's actors, events and motion capture (see the module docstring)."""

    def __init__(self, shot: Any, *, noise_std: float = 0.0, latency_s: float = 0.0, seed: int = 0) -> None:
        if not (noise_std >= 0.0 and latency_s >= 0.0):
            raise ValueError(f"noise {noise_std!r} and latency {latency_s!r} must be >= 0")
        self.subjects = list(shot.subjects)
        self.events = sorted(shot.events, key=lambda e: e.at)   # stable: events at one time keep the file's order
        self.next_event = 0
        self.noise_std = float(noise_std)
        self.latency_s = float(latency_s)
        self._rng = np.random.default_rng(int(seed) + MOCAP_SEED_OFFSET)

    def due(self, t: float) -> Iterator[tuple[int, Any]]:
        """The events that fall due by shot time `t` and were not given yet, each with its index in time order."""
        while self.next_event < len(self.events) and self.events[self.next_event].at <= t + EVENT_SLACK_S:
            index = self.next_event
            self.next_event += 1
            yield index, self.events[index]

    def measure(self, t: float) -> list[MocapMsg]:
        """Motion capture of every actor for the tick at shot time `t` (once per tick: it draws the noise), as the
        scene publishes it: stamped when taken (``t``), and ``at`` the tick's time when that is later."""
        stamp = max(0.0, t - self.latency_s)
        out = []
        for s in self.subjects:
            p = np.asarray(s.position(stamp), dtype=float)
            if self.noise_std > 0:
                p = p + self._rng.normal(0.0, self.noise_std, 3)
            v = s.velocity(stamp)
            out.append(MocapMsg(name=s.name, t=stamp, position=(float(p[0]), float(p[1]), float(p[2])),
                                velocity=(float(v[0]), float(v[1]), float(v[2])), at=None if stamp == t else float(t)))
        return out
