"""The agent's causal inbox: the other drones' newest plans and the subjects' motion capture, waited for in order.

zenoh-python runs each subscription's callback on its own thread, so plans, motion capture and
the token reach an agent in no guaranteed order, and in a peer mesh they do not even travel the
same path. A turn therefore checks causality itself. The token traffic (one subscription, in
order: :class:`agent.relay.TokenRelay`) says the newest tick in which each other drone was handed
the token; a drone that completed that turn published its plan before handing the token on, i.e.
before this turn's token existed, so :meth:`Inbox.gather` waits (bounded) until it holds that
plan. A drone whose plan does not come (it was skipped) is marked lagging and not waited for
again until a newer token goes to it. The same for this tick's motion capture: once the scene
has published capture for a tick (the token says so) or did last tick, the turn waits for it.

No I/O: the service's subscriptions call :meth:`Inbox.on_plan` and :meth:`Inbox.on_mocap` on
Zenoh's threads; a turn calls :meth:`Inbox.gather` and :meth:`Inbox.plans` on its own. One
condition variable guards it all.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

from agent.core import plan_from_msg
from agent.edits import check_plan
from protocol.messages import MocapMsg, PlanMsg
from vehicle import model

__all__ = ["Inbox", "MOCAP_KEPT"]

log = logging.getLogger(__name__)

MOCAP_KEPT = 32
"""Motion-capture measurements kept per subject (the turn looks its tick's up among them)."""


@dataclass
class _Newest:
    msg: PlanMsg
    plan: Any = None

    def get(self) -> Any:
        """The plan as arrays, converted once, by the first turn that needs it (a hand-over is no time to compete
        for the CPU)."""
        if self.plan is None:
            self.plan = plan_from_msg(self.msg)
        return self.plan


@dataclass
class InboxCounters:
    mocap_missing: int = 0   # turns that planned without some subject's capture of their tick
    plans_late: int = 0      # plans a turn waited for in vain (their drone was skipped, or slow)
    foreign_plans: int = 0   # plans of no drone of the shot, or on another drone's key
    insane_plans: int = 0    # plans of a drone of the shot that made no sense (size, radius, a NaN): ignored

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class Inbox:
    """What one drone's turn plans with, from the others (see the module docstring)."""

    def __init__(self, shot: Any, me: str) -> None:
        self.shot = shot
        self.me = me
        self.order = [d.name for d in shot.drones]
        self.subjects = [s.name for s in shot.subjects]
        self.counters = InboxCounters()
        self._cv = threading.Condition()
        self._newest: dict[str, _Newest] = {}
        self._mocap: dict[str, collections.deque[MocapMsg]] = {
            s: collections.deque(maxlen=MOCAP_KEPT) for s in self.subjects}
        self.mocap_active = False   # the scene publishes capture (it did for the last tick gathered)
        self.lagging: dict[str, int] = {}   # other drone -> a tick whose plan did not come (not waited for again)
        self._position_fix = None

    # ------------------------------------------------------------------ in (Zenoh's threads)
    def on_plan(self, key: str, msg: PlanMsg) -> None:
        """A plan heard on `key`: kept if it is another drone's, on its own key, and sane; a waiting turn told."""
        if msg.drone == self.me:
            return
        if msg.drone not in self.order or not key.endswith("/" + msg.drone):
            self.counters.foreign_plans += 1
            return
        why = check_plan(msg, self.shot, model.NX, model.NU)
        if why is not None:
            self.counters.insane_plans += 1
            if self.counters.insane_plans == 1 or self.counters.insane_plans % 100 == 0:
                log.warning("%s: ignored %s on %s (%d so far)", self.me, why, key, self.counters.insane_plans)
            return
        with self._cv:
            self._newest[msg.drone] = _Newest(msg)
            self._cv.notify_all()

    def on_mocap(self, msg: MocapMsg) -> None:
        """A motion-capture measurement: a subject's is kept; one of this drone itself is a position fix (a
        studio's capture of the drone: a Bebop 2 reports no position, so its link dead-reckons between fixes)."""
        if msg.name == self.me:
            self._position_fix = msg.position
            return
        with self._cv:
            dq = self._mocap.get(msg.name)
            if dq is not None:
                dq.append(msg)
                self._cv.notify_all()

    # ------------------------------------------------------------------ out (a turn)
    def take_position_fix(self):
        """The newest fix of this drone since the last call, or None."""
        fix, self._position_fix = self._position_fix, None
        return fix

    def newest_mocap_times(self) -> dict[str, float]:
        """Subject -> the shot time of its newest capture (``-inf`` for none yet)."""
        with self._cv:
            return {s: (self._mocap[s][-1].t if self._mocap[s] else -math.inf) for s in self.subjects}

    def _mocap_at(self, name: str, t: float) -> MocapMsg | None:
        for m in reversed(self._mocap.get(name, ())):
            if abs(m.tick_t - t) < 1e-6:
                return m
        return None

    def gather(self, t: float, handed: dict[str, int], wait_s: float, *, mocap: bool = True, plans: bool = True,
               scene: bool = False) -> dict[str, MocapMsg]:
        """Wait (`wait_s` at most) until the inbox holds this tick's capture of every subject (`mocap`) and/or the
        plan of every other drone's newest turn (`plans`; `handed`: drone -> the newest tick it held the token in);
        `scene`: the token says the scene published this tick's capture. The capture of shot time `t` found."""
        end = time.monotonic() + wait_s
        with self._cv:
            while True:
                found = {s: self._mocap_at(s, t) for s in self.subjects} if mocap else {}
                mocap_missing = mocap and (scene or self.mocap_active) and any(m is None for m in found.values())
                plans_missing = [j for j, k in handed.items()
                                 if self.lagging.get(j, -1) < k
                                 and (j not in self._newest or self._newest[j].msg.tick < k)] if plans else []
                if not (mocap_missing or plans_missing):
                    break
                left = end - time.monotonic()
                if left <= 0:
                    for j in plans_missing:
                        self.lagging[j] = handed[j]
                        self.counters.plans_late += 1
                        log.warning("%s: no plan of %s for tick %d: planning around its older plan", self.me, j,
                                    handed[j])
                    break
                self._cv.wait(left)
        if not mocap:
            return {}
        got = {s: m for s, m in found.items() if m is not None}
        if len(got) < len(self.subjects):
            self.counters.mocap_missing += 1
        self.mocap_active = bool(got)
        return got

    def plans(self) -> tuple[dict[str, Any], dict[str, int]]:
        """The newest plan of every other drone (as arrays) and the tick each was made in."""
        with self._cv:
            held = dict(self._newest)
        return {n: v.get() for n, v in held.items()}, {n: int(v.msg.tick) for n, v in held.items()}
