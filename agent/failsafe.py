"""The agent's failsafe policy as a pure state machine: what the drone's process hears in, hover and land out.

In the style of :mod:`agent.relay`: no clock (the caller passes ``now``), no I/O, no threads. The
agent service tells it what it hears (token traffic and ticks, the coordinator's liveliness, each
turn's link and motion-capture state, the battery) and carries out what it returns:

- :class:`Hover`: command hover through the link (then :meth:`FailsafePolicy.hovered` once the
  link took it: a broken link leaves the policy asking again);
- :class:`Land`: land through the link, once, the planner off its rail (a failsafe landing: the
  monitor shows ``landing``).

The rules, as PX4 and a Bebop's own firmware have them: while flying, no token or tick for
``watchdog_s`` (or the coordinator's liveliness token gone) means hover at once; hovering that
long without either for ``land_after_s`` means land; a battery under ``land_below_pct`` means
land. A turn does not plan while its link is lost (the drone is left to its own failsafe) or
while a subject's motion capture is older than :data:`MOCAP_STALE_S` of shot time (its estimate
would extrapolate on without end: it hovers until the capture comes back).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FailsafePolicy", "Hover", "Land", "HeldBack", "MOCAP_STALE_S", "HELD_BACK"]

MOCAP_STALE_S = 1.0
"""No motion capture of a subject for this long (shot time): the drone hovers instead of planning on a guess."""
HELD_BACK = ("link-lost", "mocap-stale")
"""Why a turn may not plan (the monitor's status while it lasts)."""
HELD_BACK_TEXT = {"link-lost": "the link to the drone is lost",
                  "mocap-stale": f"no motion capture for {MOCAP_STALE_S:g} s"}


@dataclass(frozen=True)
class Hover:
    """Command hover: `why`."""

    why: str


@dataclass(frozen=True)
class Land:
    """Land the drone (once), the planner off its rail: `why`."""

    why: str


@dataclass(frozen=True)
class HeldBack:
    """This turn must not plan: `why` (one of :data:`HELD_BACK`); `new` the first turn of it (say so, and `hover`)."""

    why: str
    new: bool
    hover: Hover | None = None


class FailsafePolicy:
    """When one drone hovers and lands on its own (see the module docstring)."""

    def __init__(self, *, watchdog_s: float, land_after_s: float, land_below_pct: float | None = None) -> None:
        self.watchdog_s = float(watchdog_s)
        self.land_after_s = float(land_after_s)
        self.land_below_pct = land_below_pct
        self.flying = False           # a turn has planned: the drone flies its plans
        self.hovering = False         # hover commanded (until the next planned turn)
        self.status: str | None = None   # "landing" once a failsafe landed it, else a HELD_BACK reason or None
        self.landing_commanded = False   # a landing went to the link (failsafe, operator or planner): not again
        self.last_heard_s = 0.0       # the newest token traffic, tick or coordinator liveliness (caller's clock)
        self.coordinator_seen = False
        self.coordinator_alive = False

    # ------------------------------------------------------------------ what it hears
    def heard(self, now: float) -> None:
        """Token traffic or a tick: the coordinator is there."""
        self.last_heard_s = now

    def coordinator(self, alive: bool, now: float) -> Hover | None:
        """The coordinator's liveliness token appeared (`alive`) or vanished."""
        self.coordinator_alive = alive
        if alive:
            self.coordinator_seen = True
            self.last_heard_s = now
            return None
        return self.hover("the coordinator's liveliness token vanished")

    def hover(self, why: str) -> Hover | None:
        """Hover for `why`, if flying and not hovering already."""
        return Hover(why) if self.flying and not self.hovering else None

    def hovered(self) -> None:
        """The link took a :class:`Hover`."""
        self.hovering = True

    def land(self, why: str) -> Land | None:
        """A failsafe landing for `why`, unless one was commanded already."""
        if self.landing_commanded:
            return None
        self.landing_commanded = True
        self.status = "landing"
        return Land(why)

    def take_landing(self) -> bool:
        """A landing not from the failsafe (the operator's, the planner's own descent on a real drone): True if it
        is the first, so the caller sends it; it is not sent again either way."""
        first = not self.landing_commanded
        self.landing_commanded = True
        return first

    # ------------------------------------------------------------------ a turn
    def held_back(self, *, link_ok: bool, t: float, newest_mocap: dict[str, float]) -> HeldBack | None:
        """Whether the turn at shot time `t` must not plan: the link lost, or a subject's newest motion capture
        (`newest_mocap`: subject -> its shot time, ``-inf`` for none yet) older than :data:`MOCAP_STALE_S`."""
        why = None
        if not link_ok:
            why = "link-lost"
        elif newest_mocap and t > MOCAP_STALE_S:
            if any(t - m > MOCAP_STALE_S for m in newest_mocap.values()):
                why = "mocap-stale"
        if why is None:
            return None
        new = self.status != why and self.status != "landing"
        hover = None
        if new:
            hover = self.hover("motion capture stale") if why == "mocap-stale" else None
            self.status = why
        return HeldBack(why, new, hover)

    def planning(self) -> None:
        """The turn plans: a held-back status is over (a landing's is not)."""
        if self.status in HELD_BACK:
            self.status = None

    def planned(self) -> None:
        """The turn planned and flew its input: flying, not hovering."""
        self.flying = True
        self.hovering = False

    def after_turn(self) -> Hover | None:
        """A turn is over: a hover if the coordinator's liveliness token vanished meanwhile (the hover could not
        be commanded during the turn)."""
        if self.coordinator_seen and not self.coordinator_alive:
            return self.hover("the coordinator is gone")
        return None

    # ------------------------------------------------------------------ between turns
    def watchdog(self, now: float, battery_percent: float | None = None) -> Hover | Land | None:
        """Every few tens of milliseconds between turns: the first failsafe action due now, or None."""
        quiet = now - self.last_heard_s
        if self.flying and not self.hovering and quiet > self.watchdog_s:
            return Hover(f"no token or tick for {self.watchdog_s:.2f} s")
        if self.flying and self.hovering and quiet > self.land_after_s:
            got = self.land(f"no token or tick for {self.land_after_s:g} s")
            if got is not None:
                return got
        floor = self.land_below_pct
        if floor is not None and self.flying and battery_percent is not None and battery_percent < floor:
            return self.land(f"battery {battery_percent:g} % below the floor of {floor:g} %")
        return None
