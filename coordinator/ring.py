"""The token ring that orders planning within a tick (sequential consensus, paper Algorithm 2), as a pure state machine.

No Zenoh and no clock: the service feeds it events with the current time ``now`` (seconds on
any monotonic clock; only differences matter) and carries out the :data:`Action` each one
returns: send the token, or report the tick complete (``None``: nothing to do).

Semantics
---------
- *Order*: the shot's drone order. Only names in it take part; a join of any other name is
  ignored (and counted in ``ignored_joins``).
- *Members*: the live agents, from liveliness joins and leaves.
- *A tick* (``start_tick``) gives the token to each member live at its start, one at a time,
  in order. A holder has ``budget_s`` seconds (its deadline is ``now + budget_s`` when the
  token is sent). It ends its turn with a matching ``on_done``; if it misses its deadline
  (``on_timeout``) or disappears (``on_leave``), it is skipped and recorded. A member that
  leaves before its turn is skipped too. A member that joins during a tick (a newcomer, or
  one that left and came back) takes part from the next tick.
- *Lockstep*: the tick completes when every member live at its start has planned or been
  skipped; the :class:`TickRecord` in :class:`TickComplete` says who planned, failed (done
  with ``ok=False``), missed its deadline, left, or was absent. Every name in the order
  appears in exactly one of those.
- *Real time*: a ``start_tick`` while the previous tick is still running is a late round:
  it is counted (``late_rounds``) and dropped, never queued up; the running tick carries on.
  With ``shared`` deadlines (the coordinator's real-time clock) the holders share the tick: the
  k-th hand-out of a tick is due ``k * budget_s`` after the tick started, so a holder may use
  what the ones before it left over, but never less than ``budget_s / 2`` from its hand-out.
- *Relay*: every token sent names the holders that follow it this tick (``chain``), each with
  the next seq. The agents hand the token straight on: the next in the chain takes the token
  from its predecessor's done (``TokenDoneMsg`` of that holder, tick and seq) without waiting
  for the coordinator, and the ring records that hand-over as a ``SendToken`` with
  ``relayed=True`` (nothing to send; the deadline runs from the done). Whenever the chain the
  agents know is broken (a holder skipped at its deadline or gone, a member gone before its
  turn) the ring sends an explicit token to the next holder, with a fresh chain. Either way the
  holder's seq is the same: its predecessor's seq plus one.
- *Stale* dones (wrong holder, tick or seq, or no tick running) are ignored and counted
  (``stale_dones``); a matching done after the deadline but before ``on_timeout`` is still
  taken (nobody else holds the token yet) and counted in ``late_dones``.

``missed_deadlines`` = holders skipped at their deadline + late rounds: every deadline the
ring saw missed, the report's ``timing.missed_deadlines``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

__all__ = ["Action", "SendToken", "TickComplete", "TickRecord", "TokenRing"]


@dataclass(frozen=True)
class SendToken:
    """Give the token to `holder` for `tick`; it must hand it back by `deadline` (``now`` units) quoting `seq`.

    `chain`: the holders after it this tick, in order (they take the token from each other's
    dones). ``relayed``: the holder already has it from its predecessor's done; send nothing.
    `group`: the drones it plans among this tick (:mod:`coordinator.groups`; empty: every drone).
    """

    tick: int
    holder: str
    seq: int
    deadline: float
    budget_s: float
    chain: tuple[str, ...] = ()
    relayed: bool = False
    group: tuple[str, ...] = ()


@dataclass(frozen=True)
class TickRecord:
    """What happened in one tick; every name of the order is in exactly one of the outcome tuples."""

    tick: int
    started: float
    ended: float
    planned: tuple[str, ...] = ()
    failed: tuple[str, ...] = ()
    missed: tuple[str, ...] = ()
    left: tuple[str, ...] = ()
    absent: tuple[str, ...] = ()

    @property
    def round_s(self) -> float:
        """How long the tick took, s."""
        return self.ended - self.started

    @property
    def skipped(self) -> tuple[str, ...]:
        """Members live at the start that did not take their turn (missed their deadline or left)."""
        return self.missed + self.left


@dataclass(frozen=True)
class TickComplete:
    """The tick is over (lockstep: the world may advance)."""

    record: TickRecord


Action = SendToken | TickComplete | None

_PLANNED, _FAILED, _MISSED, _LEFT, _ABSENT = "planned", "failed", "missed", "left", "absent"


class TokenRing:
    """The token ring: see the module docstring for the rules.

    `order` is the shot's drone order (unique names); `budget_s` each holder's time to plan;
    `seq_start` the first token seq minus one (a restarted coordinator can start elsewhere,
    so dones meant for its predecessor do not match).
    """

    def __init__(self, order: Sequence[str], budget_s: float, *, members: Iterable[str] = (), seq_start: int = 0,
                 shared: bool = False) -> None:
        order = tuple(order)
        if len(set(order)) != len(order):
            raise ValueError(f"the planning order has duplicate names: {list(order)}")
        if not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
            raise ValueError(f"budget_s must be a positive number of seconds, got {budget_s!r}")
        self.order = order
        self.budget_s = float(budget_s)
        self.shared = bool(shared)
        self._handed_out = 0                 # hand-outs in the running tick
        self._in_order = frozenset(order)
        self._members: set[str] = set()
        self._seq = seq_start
        self._tick: int | None = None        # the running tick
        self._last_tick: int | None = None   # the newest tick started
        self._started = 0.0
        self._queue: list[str] = []          # members still to hold the token this tick
        self._holder: str | None = None
        self._deadline: float | None = None
        self._outcome: dict[str, str] = {}
        self._successor: dict[str, str] = {}  # holder -> who takes the token from its done (the chain sent)
        self.relayed = 0
        self.stale_dones = 0
        self.late_dones = 0
        self.holder_timeouts = 0
        self.late_rounds = 0
        self.ignored_joins = 0
        self.ticks_completed = 0
        for name in members:
            self.on_join(name, 0.0)

    # ------------------------------------------------------------------ state
    @property
    def members(self) -> tuple[str, ...]:
        """The live members, in planning order."""
        return tuple(n for n in self.order if n in self._members)

    @property
    def busy(self) -> bool:
        """Whether a tick is running."""
        return self._tick is not None

    @property
    def tick(self) -> int | None:
        """The running tick (None between ticks)."""
        return self._tick

    @property
    def holder(self) -> str | None:
        """Who holds the token now (None between ticks)."""
        return self._holder

    @property
    def seq(self) -> int:
        """The seq of the newest token sent."""
        return self._seq

    @property
    def deadline(self) -> float | None:
        """When the holder's time is up (None between ticks): call ``on_timeout`` then."""
        return self._deadline

    @property
    def missed_deadlines(self) -> int:
        return self.holder_timeouts + self.late_rounds

    def counters(self) -> dict[str, int]:
        """Every counter, for logs and reports."""
        return {
            "ticks_completed": self.ticks_completed, "missed_deadlines": self.missed_deadlines,
            "holder_timeouts": self.holder_timeouts, "late_rounds": self.late_rounds,
            "stale_dones": self.stale_dones, "late_dones": self.late_dones, "ignored_joins": self.ignored_joins,
            "relayed": self.relayed,
        }

    # ------------------------------------------------------------------ events
    def start_tick(self, tick: int, now: float) -> Action:
        """Start `tick` (greater than any tick started before): the token goes to the first live member.

        While a tick is running this is a late round: counted, dropped, returns None.
        """
        if self._tick is not None:
            self.late_rounds += 1
            return None
        if self._last_tick is not None and tick <= self._last_tick:
            raise ValueError(f"tick {tick} does not follow tick {self._last_tick}")
        self._tick = self._last_tick = tick
        self._started = now
        self._handed_out = 0
        self._queue = [n for n in self.order if n in self._members]
        self._outcome = {n: _ABSENT for n in self.order if n not in self._members}
        return self._advance(now)

    def on_done(self, holder: str, tick: int, seq: int, now: float, ok: bool = True) -> Action:
        """The holder hands the token back; a done that does not match the current token is stale (None)."""
        if self._holder is None or holder != self._holder or tick != self._tick or seq != self._seq:
            self.stale_dones += 1
            return None
        if self._deadline is not None and now > self._deadline:
            self.late_dones += 1
        self._outcome[holder] = _PLANNED if ok else _FAILED
        return self._advance(now, after=holder)

    def on_timeout(self, now: float) -> Action:
        """The holder's deadline may have passed: skip it if so (a call before the deadline does nothing)."""
        if self._holder is None or self._deadline is None or now < self._deadline:
            return None
        self.holder_timeouts += 1
        self._outcome[self._holder] = _MISSED
        return self._advance(now)

    def on_leave(self, name: str, now: float) -> Action:
        """`name`'s liveliness token vanished: skip it in this tick (now if it holds the token)."""
        self._members.discard(name)
        if self._tick is None or name not in self._in_order:
            return None
        if name == self._holder:
            self._outcome[name] = _LEFT
            return self._advance(now)
        if name in self._queue:
            self._queue.remove(name)
            self._outcome[name] = _LEFT
        return None

    def on_join(self, name: str, now: float) -> Action:
        """`name`'s liveliness token appeared: a member from the next tick (ignored if not in the order)."""
        if name not in self._in_order:
            self.ignored_joins += 1
            return None
        self._members.add(name)
        return None

    # ------------------------------------------------------------------ internals
    def _advance(self, now: float, after: str | None = None) -> Action:
        """Token to the next member in the queue, or the tick is complete.

        `after`: the holder whose done this is; if the next member is its successor in the chain
        the agents were sent, they hand the token on themselves (``relayed``).
        """
        assert self._tick is not None, "no tick in progress"
        if self._queue:
            holder = self._queue.pop(0)
            self._seq += 1
            self._holder = holder
            self._handed_out += 1
            self._deadline = now + self.budget_s
            if self.shared:
                self._deadline = max(self._started + self._handed_out * self.budget_s, now + 0.5 * self.budget_s)
            chain = tuple(self._queue)
            relayed = after is not None and self._successor.get(after) == holder
            if relayed:
                self.relayed += 1
            else:
                self._successor = dict(zip((holder, *chain), chain))
            return SendToken(tick=self._tick, holder=holder, seq=self._seq, deadline=self._deadline,
                             budget_s=self._deadline - now if self.shared else self.budget_s, chain=chain,
                             relayed=relayed)
        by = {k: tuple(n for n in self.order if self._outcome.get(n) == k) for k in (_PLANNED, _FAILED, _MISSED, _LEFT, _ABSENT)}
        record = TickRecord(tick=self._tick, started=self._started, ended=now, planned=by[_PLANNED],
                            failed=by[_FAILED], missed=by[_MISSED], left=by[_LEFT], absent=by[_ABSENT])
        self._tick = self._holder = self._deadline = None
        self._queue = []
        self._outcome = {}
        self._successor = {}
        self.ticks_completed += 1
        return TickComplete(record)
