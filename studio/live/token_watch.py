"""Who holds the planning token, for whoever watches a shot (the live scene of the monitor, the director's studio and
the Foxglove scene): one model of it.

Pure: fed the token traffic in order (the coordinator's ``TokenMsg`` s and every holder's
``TokenDoneMsg``) with the time ``now``. A token names its holder and the chain after it; each
done hands the token on along that chain (agent to agent: the coordinator sends nothing more
unless the chain breaks), so the holder is followed through the hand-backs, not only through the
tokens. With parallel turns a tick has a token per group (``TokenMsg.group``), each followed on
its own; a token sent again within a group replaces that group's chain. A newer tick starts
afresh. A holder not heard of for ``fresh_s`` (None: never stale) is nobody's any more.
"""

from __future__ import annotations

from typing import Any

from protocol.messages import TokenDoneMsg, TokenMsg

__all__ = ["TokenWatch", "TOKEN_FRESH_S"]

TOKEN_FRESH_S = 1.0


class TokenWatch:
    """The token holders now, one per group of the newest tick (see the module docstring)."""

    def __init__(self, fresh_s: float | None = TOKEN_FRESH_S) -> None:
        self.fresh_s = fresh_s
        self.tick = -1
        self._chains: dict[tuple[str, ...], list[Any]] = {}   # group -> [chain, index of its holder, heard at]

    def feed(self, msg: Any, now: float = 0.0) -> bool:
        """One message of the token traffic; whether it changed who holds a token."""
        if isinstance(msg, TokenMsg):
            tick = int(msg.tick)
            if tick < self.tick:
                return False
            if tick > self.tick:
                self.tick, self._chains = tick, {}
            for g in [g for g in self._chains if msg.same_group(g)]:
                del self._chains[g]
            self._chains[tuple(msg.group)] = [[msg.holder, *msg.chain], 0, now]
            return True
        if isinstance(msg, TokenDoneMsg) and int(msg.tick) == self.tick:
            for entry in self._chains.values():
                chain, k, _ = entry
                if k < len(chain) and chain[k] == msg.holder:
                    entry[1], entry[2] = k + 1, now
                    return True
        return False

    def holders(self, now: float = 0.0) -> tuple[str, ...]:
        """Who holds a token now (empty: nobody; several with parallel turns), in the order their tokens came."""
        return tuple(chain[k] for chain, k, at in self._chains.values()
                     if k < len(chain) and (self.fresh_s is None or now - at <= self.fresh_s))

    def holder(self, now: float = 0.0) -> str | None:
        """The first of :meth:`holders`, or None."""
        got = self.holders(now)
        return got[0] if got else None
