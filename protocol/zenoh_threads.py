"""Zenoh for tools with worker threads of their own: a bounded thread-safe inbox, a feed onto it, blocking
publishers, and undeclaring what was declared (no event loop here)."""

from __future__ import annotations

import logging
import queue
import time
from typing import Any

import zenoh

__all__ = [
    "feed_queue",
    "blocking_publisher",
    "undeclare_all",
    "BoundedInbox",
]

log = logging.getLogger(__name__)


class BoundedInbox:
    """A thread-safe queue of at most `maxsize` items that drops (and counts) what does not fit, never blocking Zenoh."""

    def __init__(self, maxsize: int) -> None:
        self._q: queue.Queue = queue.Queue(maxsize=maxsize)
        self.dropped = 0

    def put(self, item: Any) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def get(self, timeout: float | None = None) -> Any:
        return self._q.get(timeout=timeout)

    def get_nowait(self) -> Any:
        return self._q.get_nowait()


def feed_queue(session: zenoh.Session, key_expr: str, inbox: Any, what: str) -> list[Any]:
    """Every sample and liveliness change on `key_expr`, onto a thread-safe queue, for tools with their own worker thread.

    Puts ``("put", key, payload_bytes, t_ns)`` for each PUT sample and ``("live", key, alive, t_ns)``
    for each liveliness change (existing tokens included); `what` names the tool in log lines.
    Returns the declarations; undeclare them (or close the session) to stop.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            if sample.kind == zenoh.SampleKind.PUT:
                inbox.put(("put", str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))
        except Exception:  # noqa: BLE001 - never let a callback die on Zenoh's thread
            log.exception("%s: sample callback failed", what)

    def on_token(sample: zenoh.Sample) -> None:
        try:
            inbox.put(("live", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, time.time_ns()))
        except Exception:  # noqa: BLE001
            log.exception("%s: liveliness callback failed", what)

    return [session.declare_subscriber(key_expr, on_sample),
            session.liveliness().declare_subscriber(key_expr, on_token, history=True)]


def undeclare_all(declared: list[Any]) -> None:
    """Undeclare every subscriber, publisher, queryable or token in `declared`, newest first, emptying the list;
    one that fails (e.g. its session already closed) is logged and skipped."""
    while declared:
        obj = declared.pop()
        try:
            obj.undeclare()
        except Exception as exc:  # noqa: BLE001 - e.g. the session is already closed
            log.debug("undeclare %r: %s", obj, exc)


def blocking_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Express (no batching delay) and blocking: a publisher that never drops a sample of a burst (Zenoh's default drops)."""
    return session.declare_publisher(key, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
