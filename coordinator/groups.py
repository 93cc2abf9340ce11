"""Parallel turns: one token ring per group of drones that can affect each other, all of a tick's groups at once.

A pure state machine with the interface of :class:`coordinator.ring.TokenRing` (the service feeds it
the same events with the time ``now``), except that a tick starts with its *groups* (the connected
components of :func:`vehicle.reach.groups`: drones that cannot meet or see each other within the
horizon are in different groups) and every event returns a list of actions. Each group is a
:class:`TokenRing` of its own for the tick: its members take the token in the shot's order, hand it
on along their chain, are skipped at their deadline or when they leave, exactly as in one ring; the
groups run side by side, so a round costs the longest group's turns, not the sum of all. The tick
is complete when every group is; its record merges theirs (every name of the order in exactly one
outcome). One group holding every drone is the paper's sequential consensus, the ring as before.

Every token sent names its group (``SendToken.group``: the drones a holder plans against and
waits for). Seqs are unique in a tick: each group's seqs are a range of its own.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence

from coordinator.ring import Action, SendToken, TickComplete, TickRecord, TokenRing

__all__ = ["GroupRing"]

_OUTCOMES = ("planned", "failed", "missed", "left", "absent")
_SUMMED = ("relayed", "stale_dones", "late_dones", "holder_timeouts")


class GroupRing:
    """A tick's groups, each a token ring, side by side (see the module docstring)."""

    def __init__(self, order: Sequence[str], budget_s: float, *, members: Iterable[str] = (), seq_start: int = 0,
                 shared: bool = False) -> None:
        TokenRing(order, budget_s, shared=shared)   # the same checks of the order and the budget
        self.order = tuple(order)
        self._in_order = frozenset(self.order)
        self._budget_s = float(budget_s)
        self.shared = bool(shared)
        self._members: set[str] = set()
        self._seq = seq_start                 # the newest seq handed out (a group's range starts after it)
        self._rings: list[TokenRing] = []     # the running tick's groups
        self._records: dict[int, TickRecord] = {}   # group index -> its record, once complete
        self._tick: int | None = None
        self._last_tick: int | None = None
        self._started = 0.0
        self.groups: tuple[tuple[str, ...], ...] = ()   # the running (or last) tick's groups
        self._totals = dict.fromkeys(_SUMMED, 0)
        self.late_rounds = 0
        self.ignored_joins = 0
        self.ticks_completed = 0
        for name in members:
            self.on_join(name, 0.0)

    # ------------------------------------------------------------------ state
    @property
    def budget_s(self) -> float:
        return self._budget_s

    @budget_s.setter
    def budget_s(self, value: float) -> None:
        """Each holder's time to plan, from the next hand-out on (the running groups' too)."""
        self._budget_s = float(value)
        for r in self._rings:
            r.budget_s = self._budget_s

    @property
    def members(self) -> tuple[str, ...]:
        return tuple(n for n in self.order if n in self._members)

    @property
    def busy(self) -> bool:
        return self._tick is not None

    @property
    def tick(self) -> int | None:
        return self._tick

    @property
    def holders(self) -> tuple[str, ...]:
        """Who holds a token now, one per group still planning (empty between ticks)."""
        return tuple(r.holder for r in self._rings if r.holder is not None)

    @property
    def seq(self) -> int:
        return self._seq

    @property
    def deadline(self) -> float | None:
        """The earliest deadline of a holder (None between ticks): call ``on_timeout`` then."""
        due = [r.deadline for r in self._rings if r.deadline is not None]
        return min(due) if due else None

    def _total(self, name: str) -> int:
        return self._totals[name] + sum(getattr(r, name) for r in self._rings)

    @property
    def relayed(self) -> int:
        return self._total("relayed")

    @property
    def stale_dones(self) -> int:
        return self._total("stale_dones")

    @property
    def late_dones(self) -> int:
        return self._total("late_dones")

    @property
    def holder_timeouts(self) -> int:
        return self._total("holder_timeouts")

    @property
    def missed_deadlines(self) -> int:
        return self.holder_timeouts + self.late_rounds

    def counters(self) -> dict[str, int]:
        """Every counter, for logs and reports (as :meth:`TokenRing.counters`)."""
        return {
            "ticks_completed": self.ticks_completed, "missed_deadlines": self.missed_deadlines,
            "holder_timeouts": self.holder_timeouts, "late_rounds": self.late_rounds,
            "stale_dones": self.stale_dones, "late_dones": self.late_dones,
            "ignored_joins": self.ignored_joins, "relayed": self.relayed,
        }

    # ------------------------------------------------------------------ events
    def start_tick(self, tick: int, now: float, groups: Sequence[Sequence[str]] | None = None) -> list[Action]:
        """Start `tick` with its `groups` (a partition of the order, each in the shot's order; None: one group of
        every drone): each group's first live member gets a token. While a tick runs: a late round, dropped."""
        if self._tick is not None:
            self.late_rounds += 1
            return []
        if self._last_tick is not None and tick <= self._last_tick:
            raise ValueError(f"tick {tick} does not follow tick {self._last_tick}")
        groups = (self.order,) if groups is None else tuple(tuple(g) for g in groups)
        flat = [n for g in groups for n in g]
        if sorted(flat) != sorted(self.order) or any(list(g) != [n for n in self.order if n in g] for g in groups) \
                or any(not g for g in groups):
            raise ValueError(f"groups {groups} are not a partition of the order {self.order} in its order")
        self._tick = self._last_tick = tick
        self._started = now
        self.groups = groups
        self._records = {}
        self._rings = []
        for g in groups:
            self._rings.append(TokenRing(g, self._budget_s, members=[n for n in g if n in self._members],
                                         seq_start=self._seq, shared=self.shared))
            self._seq += len(g)
        out: list[Action] = []
        for k, r in enumerate(self._rings):
            out += self._wrap(k, r.start_tick(tick, now), now)
        return out

    def on_done(self, holder: str, tick: int, seq: int, now: float, ok: bool = True) -> list[Action]:
        """A holder hands its token back; one that holds no token of this tick is stale."""
        for k, r in enumerate(self._rings):
            if r.holder == holder and k not in self._records:
                return self._wrap(k, r.on_done(holder, tick, seq, now, ok=ok), now)
        self._totals["stale_dones"] += 1
        return []

    def on_timeout(self, now: float) -> list[Action]:
        """Skip every holder whose deadline has passed."""
        out: list[Action] = []
        for k, r in enumerate(self._rings):
            if k not in self._records:
                out += self._wrap(k, r.on_timeout(now), now)
        return out

    def on_leave(self, name: str, now: float) -> list[Action]:
        self._members.discard(name)
        for k, r in enumerate(self._rings):
            if name in r.order and k not in self._records:
                return self._wrap(k, r.on_leave(name, now), now)
        return []

    def on_join(self, name: str, now: float) -> list[Action]:
        if name not in self._in_order:
            self.ignored_joins += 1
            return []
        self._members.add(name)
        return []

    # ------------------------------------------------------------------ internals
    def _wrap(self, k: int, action: Action, now: float) -> list[Action]:
        """A group's action as the tick's: its tokens name the group; the tick completes with its last group."""
        if isinstance(action, SendToken):
            return [dataclasses.replace(action, group=self._rings[k].order)]
        if not isinstance(action, TickComplete):
            return []
        self._records[k] = action.record
        if len(self._records) < len(self._rings):
            return []
        by = {o: {n for rec in self._records.values() for n in getattr(rec, o)} for o in _OUTCOMES}
        record = TickRecord(tick=self._tick, started=self._started, ended=now,
                            **{o: tuple(n for n in self.order if n in by[o]) for o in _OUTCOMES})
        for name in _SUMMED:
            self._totals[name] += sum(getattr(r, name) for r in self._rings)
        self._rings = []
        self._records = {}
        self._tick = None
        self.ticks_completed += 1
        return [TickComplete(record)]
