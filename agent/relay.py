"""The agent's side of the token ring as a pure state machine: token traffic in, this drone's turns out.

In the style of :mod:`coordinator.ring`: no clock, no I/O, no Zenoh. The agent service feeds it
every message of the token traffic (the coordinator's ``TokenMsg`` s and every holder's
``TokenDoneMsg`` in one ordered stream) and acts on what :meth:`TokenRelay.on_traffic` returns:

- :class:`Turn`: this drone holds the token (named as holder, or handed on by its predecessor's
  done when a token's ``chain`` puts it next: the hand-over goes agent to agent, the coordinator
  only follows);
- :class:`Prepare`: this drone plans later in this tick (it is in the chain): it can do
  everything but the others' plans now;
- None: nothing to do (another drone's traffic, a duplicate, a stale token, another shot).

It also keeps what the causal wait needs: :attr:`TokenRelay.handed`, the newest tick in which
each other drone held the token (so the turn knows whose plan it must hold before planning).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from protocol.messages import TokenDoneMsg, TokenMsg

__all__ = ["TokenRelay", "Turn", "Prepare", "MAX_PENDING_RELAYS"]

MAX_PENDING_RELAYS = 64
"""Hand-overs waited for at most (older ones never came: their predecessor was skipped)."""


@dataclass(frozen=True)
class Turn:
    """This drone's turn: plan with `token` (its tick, time, seq and the chain after it)."""

    token: TokenMsg


@dataclass(frozen=True)
class Prepare:
    """This drone plans later in `tick` (at shot time `t`): prepare its step while the others plan."""

    tick: int
    t: float
    scene: bool


Trigger = tuple[str, int, int]   # (the predecessor, tick, the predecessor's seq)


class TokenRelay:
    """Which token traffic is this drone's turn (see the module docstring)."""

    def __init__(self, shot: str, order: list[str], me: str) -> None:
        if me not in order:
            raise KeyError(f"unknown drone {me!r} (the shot has {', '.join(order)})")
        self.shot = shot
        self.order = list(order)
        self.me = me
        self.clock_tick = -1               # the coordinator's newest tick
        self.handed: dict[str, int] = {}   # other drone -> newest tick it was handed the token in
        self.duplicates = 0                # the same turn offered twice (a relay and an explicit token)
        self.stale = 0                     # tokens of a tick already over
        self._relays: dict[Trigger, tuple[TokenMsg, list[str]]] = {}   # -> (my token, the drones before me)
        self._dones_seen: deque[Trigger] = deque(maxlen=MAX_PENDING_RELAYS)
        self._taken: deque[tuple[int, int]] = deque(maxlen=8)   # (tick, seq) of turns taken

    def on_traffic(self, item: TokenMsg | TokenDoneMsg, *, ready: bool = True) -> Turn | Prepare | None:
        """One message of the token traffic, in order; what this drone should do (nothing while not `ready`)."""
        tok = self._note(item)
        if not ready:
            return None
        if tok is None:
            if isinstance(item, TokenMsg) and item.shot == self.shot and self.me in item.chain:
                return Prepare(int(item.tick), float(item.t), bool(item.scene))
            return None
        if int(tok.tick) < self.clock_tick:
            self.stale += 1
            return None
        self._taken.append((int(tok.tick), int(tok.seq)))
        return Turn(tok)

    def _saw(self, name: str, tick: int) -> None:
        if name != self.me and name in self.order:
            self.handed[name] = max(self.handed.get(name, -1), tick)

    def _note(self, item: TokenMsg | TokenDoneMsg) -> TokenMsg | None:
        """Note one token or done; the token it gives this drone, if any (a duplicate of a turn taken: None)."""
        tok: TokenMsg | None = None
        if isinstance(item, TokenMsg):
            if item.shot != self.shot:
                return None
            tick = int(item.tick)
            self.clock_tick = tick  # the coordinator's newest tick (also after a restart at an earlier one)
            if item.holder == self.me:
                tok = item
            else:
                self._saw(item.holder, tick)
            # a token sent again in a tick replaces its group's chain: hand-overs it does not name are void
            # (a member it skipped may still be running and hand on a token that is not its own); another
            # group's chain of the same tick (parallel turns) stands
            for trig in [t for t, (r, _) in self._relays.items() if t[1] == tick and r.same_group(item.group)]:
                del self._relays[trig]
            chain = [item.holder, *item.chain]
            if self.me in chain[1:]:
                j = chain.index(self.me)
                trigger = (chain[j - 1], tick, int(item.seq) + j - 1)
                relay = TokenMsg(shot=item.shot, tick=item.tick, t=item.t, holder=self.me, seq=item.seq + j,
                                 deadline_s=item.deadline_s, chain=chain[j + 1:], scene=item.scene, group=item.group)
                self._relays[trigger] = (relay, chain[:j])
                while len(self._relays) > MAX_PENDING_RELAYS:
                    del self._relays[next(iter(self._relays))]
                if trigger in self._dones_seen:  # its done overtook the token (another path in a peer mesh)
                    tok = self._take(trigger)
        elif isinstance(item, TokenDoneMsg) and item.holder in self.order:
            key = (item.holder, int(item.tick), int(item.seq))
            self._saw(item.holder, int(item.tick))
            self._dones_seen.append(key)
            if key in self._relays:
                tok = self._take(key)
        if tok is None:
            return None
        for trig in [t for t in self._relays if t[1] < int(tok.tick)]:
            del self._relays[trig]
        if (int(tok.tick), int(tok.seq)) in self._taken:
            self.duplicates += 1
            return None
        return tok

    def group_of(self, tok: TokenMsg) -> tuple[str, ...]:
        """The drones `tok`'s holder plans among this tick (the shot's order when the token names no group)."""
        return tuple(tok.group) if tok.group else tuple(self.order)

    def _take(self, trigger: Trigger) -> TokenMsg:
        """This drone's token from its predecessor's done; every drone before it in the chain planned this tick."""
        relay, before = self._relays.pop(trigger)
        for name in before:  # (in a peer mesh their dones may come later than the one that hands on)
            self._saw(name, int(relay.tick))
        return relay
