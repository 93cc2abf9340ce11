"""The one bridge from Zenoh's callback threads into asyncio (:class:`AsyncBridge`), and blocking queries.

The asyncio bridge
------------------
Zenoh calls back on its own threads; :class:`AsyncBridge` is the only place that hands what
arrives to an event loop, with ``loop.call_soon_threadsafe`` onto ``asyncio.Queue`` s. It
declares subscribers, liveliness subscribers and tokens, publishers and queryables with async
handlers, keeps them, and undeclares them all on ``close()``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, NamedTuple

import zenoh

from protocol import messages
from protocol.zenoh_config import open_session
from protocol.zenoh_threads import undeclare_all

__all__ = [
    "AsyncBridge",
    "LivelinessEvent",
    "QueryReply",
    "Received",
    "Request",
    "Stamped",
    "open_bridge",
    "request",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- the asyncio bridge
class Received(NamedTuple):
    """A sample from a subscription: its concrete key and its payload (bytes, or the decoded message)."""

    key: str
    payload: Any


class Stamped(NamedTuple):
    """A sample from a ``stamped`` subscription: key, payload and ``at``, ``time.monotonic()`` when Zenoh handed it over."""

    key: str
    payload: Any
    at: float


class LivelinessEvent(NamedTuple):
    """A liveliness token appeared (``alive``) or vanished, at `key`."""

    key: str
    alive: bool


class Request(NamedTuple):
    """A query as an async queryable handler sees it."""

    key: str
    parameters: str
    payload: bytes | None


class QueryReply(NamedTuple):
    """One reply to a query: the replying key (``None`` for an error reply), payload bytes, and ``ok``."""

    key: str | None
    payload: bytes
    ok: bool


Handler = Callable[[Request], Awaitable[bytes | tuple[str, bytes] | None]]


def _is_wild(key: str) -> bool:
    return "*" in key


def _reply_key(declared: str, query_key: str) -> str:
    """The concrete key to reply on: the queryable's own key if concrete, else the query's."""
    if not _is_wild(declared):
        return declared
    if not _is_wild(query_key):
        return query_key
    raise ValueError(f"a query on {query_key!r} to the queryable {declared!r}: both are wildcards, "
                     "so the handler must return (concrete_key, payload)")


class AsyncBridge:
    """The one bridge from Zenoh's callback threads into an asyncio event loop.

    Build it inside the loop (or pass `loop`). Everything declared through it is kept and
    undeclared by :meth:`close` (also on leaving ``with``); the session itself stays open and
    belongs to the caller (see :func:`open_bridge` for both at once). After ``close`` late
    Zenoh callbacks are ignored, and a callback that comes after the loop has closed is
    dropped quietly.

    Queues are unbounded by default; with ``maxsize`` they keep the newest items, dropping the
    oldest (counted in ``overflows``), which suits "newest plan wins" consumers.
    """

    def __init__(self, session: zenoh.Session, loop: asyncio.AbstractEventLoop | None = None,
                 stats: messages.DecodeStats | None = None) -> None:
        self.session = session
        self.loop = loop if loop is not None else asyncio.get_running_loop()
        self.stats = stats if stats is not None else messages.STATS
        self.overflows = 0
        self._declared: list[Any] = []
        self._tasks: set[asyncio.Task[None]] = set()
        self._closed = False

    # -- plumbing
    def _post(self, fn: Callable[..., Any], *args: Any) -> bool:
        """Run fn(*args) on the loop thread; False if the bridge or the loop is closed."""
        if self._closed:
            return False
        try:
            self.loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop is closed
            return False
        return True

    def _putter(self, queue: asyncio.Queue[Any]) -> Callable[[Any], None]:
        def put(item: Any) -> None:  # on the loop thread
            if queue.maxsize and queue.full():
                queue.get_nowait()
                self.overflows += 1
            queue.put_nowait(item)
        return put

    def _keep(self, obj: Any) -> Any:
        self._declared.append(obj)
        return obj

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("AsyncBridge is closed")

    # -- pub/sub
    def subscribe(self, key: str, kind: Any = None, *, maxsize: int = 0, stamped: bool = False) -> asyncio.Queue[Received]:
        """A queue of ``Received(key, payload)`` for every PUT on `key` (wildcards allowed).

        Without `kind` the payload is bytes. With a message `kind` (e.g. ``PlanMsg``) it is
        decoded on the Zenoh thread and the payload is the message; undecodable ones are dropped,
        counted in ``self.stats`` and logged once per key. DELETE samples are ignored.
        ``stamped``: items are :class:`Stamped`, with the arrival time (for latency figures).
        """
        self._check_open()
        queue: asyncio.Queue[Received] = asyncio.Queue(maxsize)
        put = self._putter(queue)

        def deliver(item: Stamped) -> None:
            self._post(put, item if stamped else Received(item.key, item.payload))

        self._declare_decoding(key, kind, deliver)
        return queue

    def subscribe_direct(self, key: str, kind: Any, handler: Callable[[Stamped], None]) -> zenoh.Subscriber:
        """Call ``handler(Stamped(key, msg, at))`` on Zenoh's thread for every decodable PUT on `key`.

        For a critical path that must not wait for the event loop to wake up (an agent's turn).
        Each subscription has its own thread: a handler that blocks holds up only its own
        subscription, whose samples wait in order. Undecodable payloads are dropped and counted
        as in :meth:`subscribe`; an exception in `handler` is logged, never raised into Zenoh;
        after :meth:`close` nothing is called.
        """
        self._check_open()
        return self._declare_decoding(key, kind, handler)

    def _declare_decoding(self, key: str, kind: Any, deliver: Callable[[Stamped], None]) -> zenoh.Subscriber:
        """A subscriber on `key` calling ``deliver(Stamped)`` on Zenoh's thread for every PUT (decoded to `kind`
        unless it is None; undecodable ones dropped and counted), never after :meth:`close`, never raising."""
        stats = self.stats

        def on_sample(sample: zenoh.Sample) -> None:
            if self._closed:
                return
            try:
                if sample.kind != zenoh.SampleKind.PUT:
                    return
                at = time.monotonic()
                k = str(sample.key_expr)
                data = sample.payload.to_bytes()
                if kind is not None:
                    data = messages.decode(data, kind, key=k, stats=stats)
                    if data is None:
                        return
                deliver(Stamped(k, data, at))
            except Exception:  # noqa: BLE001 - never let a callback die on Zenoh's thread
                log.exception("subscriber callback on %s failed", key)

        return self._keep(self.session.declare_subscriber(key, on_sample))

    def publisher(self, key: str, *, express: bool = True, block: bool = False,
                  priority: zenoh.Priority | None = None, remote_only: bool = False) -> zenoh.Publisher:
        """A declared publisher on `key` (undeclared on close); ``pub.put(messages.encode(msg))``.

        ``block=True`` sets congestion control to BLOCK, for messages that must arrive (tick,
        token, plan, mocap, ...): Zenoh's default, DROP, discards a sample that waits more than
        about 1 ms for a link's small queue, and in a burst of express puts most are lost
        (measured: 11 of 300 arrived); a lost token or plan would stall a lockstep shot. Keep the
        default (DROP) for monitoring data, so that a frozen subscriber never holds a publisher up.

        ``priority``: Zenoh keeps a queue per priority on every link, so a burst on a low priority
        never holds up a higher one (and order is kept only within one priority). ``remote_only``:
        not delivered to this session's own subscribers (a process that does not need its own
        messages back is not woken by them).

        Note: samples on *different* subscriptions arrive in no guaranteed order relative to each
        other (each subscription's callback runs on its own Zenoh thread).
        """
        self._check_open()
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        extra: dict[str, Any] = {} if priority is None else {"priority": priority}
        if remote_only:
            extra["allowed_destination"] = zenoh.Locality.REMOTE
        return self._keep(self.session.declare_publisher(key, express=express, congestion_control=cc, **extra))

    async def wait_matching(self, entity: zenoh.Publisher | zenoh.Querier, timeout: float = 2.0) -> bool:
        """Wait (at most `timeout` s) until a publisher has a matching subscriber, or a querier a queryable.

        A subscriber declared elsewhere a moment ago is not yet known to this session, and a put
        made before it is would not reach it; True once it is known, False at the timeout.
        """
        end = self.loop.time() + timeout
        while not entity.matching_status.matching:
            if self.loop.time() >= end:
                return False
            await asyncio.sleep(0.002)
        return True

    # -- liveliness
    def declare_token(self, key: str) -> zenoh.LivelinessToken:
        """Declare a liveliness token on `key` (undeclared on close)."""
        self._check_open()
        return self._keep(self.session.liveliness().declare_token(key))

    def liveliness(self, key: str, *, history: bool = True, maxsize: int = 0) -> asyncio.Queue[LivelinessEvent]:
        """A queue of ``LivelinessEvent(key, alive)``: PUT (alive) and DELETE of tokens matching `key`.

        With `history` the tokens alive when subscribing are reported first, as PUTs.
        """
        self._check_open()
        queue: asyncio.Queue[LivelinessEvent] = asyncio.Queue(maxsize)
        put = self._putter(queue)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                self._post(put, LivelinessEvent(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))
            except Exception:  # noqa: BLE001
                log.exception("liveliness callback on %s failed", key)

        self._keep(self.session.liveliness().declare_subscriber(key, on_sample, history=history))
        return queue

    # -- queries
    def queryable(self, key: str, handler: Handler, *, complete: bool = True) -> zenoh.Queryable:
        """Serve queries on `key` with the async `handler(Request)`, run on the loop.

        The handler returns the reply payload (bytes), sent on the concrete key (the
        queryable's own key if it has no wildcard, else the query's key); or ``(key, payload)``
        to choose the key; or None for no reply. An exception becomes an error reply. Every
        query is finalized (dropped) when its handler ends, so the querier is not kept waiting.
        """
        self._check_open()

        def on_query(query: zenoh.Query) -> None:
            try:
                payload = query.payload
                req = Request(str(query.key_expr), str(query.parameters),
                              payload.to_bytes() if payload is not None else None)
            except Exception:  # noqa: BLE001
                log.exception("queryable callback on %s failed", key)
                query.drop()
                return
            if not self._post(self._start_serving, query, req, handler, key):
                query.drop()

        return self._keep(self.session.declare_queryable(key, on_query, complete=complete))

    def _start_serving(self, query: zenoh.Query, req: Request, handler: Handler, declared: str) -> None:
        if self._closed:
            query.drop()
            return
        task = self.loop.create_task(self._serve(query, req, handler, declared))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _serve(self, query: zenoh.Query, req: Request, handler: Handler, declared: str) -> None:
        try:
            result = await handler(req)
            if result is not None:
                if isinstance(result, tuple):
                    rkey, data = result
                else:
                    rkey, data = _reply_key(declared, req.key), result
                query.reply(rkey, data)
        except asyncio.CancelledError:
            with contextlib.suppress(Exception):
                query.reply_err(b"cancelled: the service is shutting down")
            raise
        except Exception as exc:  # noqa: BLE001 - the querier gets the error, the service lives on
            log.exception("handler for query %s failed", req.key)
            with contextlib.suppress(Exception):
                query.reply_err(f"error: {exc}".encode())
        finally:
            with contextlib.suppress(Exception):
                query.drop()

    async def query(self, selector: str, payload: bytes | None = None, *, timeout: float = 2.0) -> list[QueryReply]:
        """Send a query and collect its replies without blocking the loop (at most `timeout` s)."""
        self._check_open()
        queue: asyncio.Queue[Any] = asyncio.Queue()
        put = queue.put_nowait
        done = object()

        def on_reply(reply: zenoh.Reply) -> None:
            try:
                self._post(put, _to_query_reply(reply))
            except Exception:  # noqa: BLE001
                log.exception("reply callback for %s failed", selector)

        def on_done() -> None:
            self._post(put, done)

        self.session.get(selector, zenoh.handlers.Callback(on_reply, on_done), payload=payload, timeout=timeout)
        replies: list[QueryReply] = []
        try:
            async with asyncio.timeout(timeout + 1.0):
                while (item := await queue.get()) is not done:
                    replies.append(item)
        except TimeoutError:
            log.warning("query %s: no end of replies after %.1f s", selector, timeout + 1.0)
        return replies

    # -- life cycle
    def close(self) -> None:
        """Undeclare everything declared through the bridge (newest first) and cancel running handlers."""
        if self._closed:
            return
        self._closed = True
        for task in list(self._tasks):
            task.cancel()
        undeclare_all(self._declared)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> AsyncBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _to_query_reply(reply: zenoh.Reply) -> QueryReply:
    ok = reply.ok
    if ok is not None:
        return QueryReply(str(ok.key_expr), ok.payload.to_bytes(), True)
    err = reply.err
    return QueryReply(None, err.payload.to_bytes() if err is not None else b"", False)


def request(session: zenoh.Session, selector: str, payload: bytes | None = None, *, timeout: float = 2.0) -> list[QueryReply]:
    """A blocking query for plain scripts such as ``skyrail set`` (no event loop): all replies within `timeout` s."""
    return [_to_query_reply(r) for r in session.get(selector, payload=payload, timeout=timeout)]


@contextlib.asynccontextmanager
async def open_bridge(source: argparse.Namespace | zenoh.Config, **overrides: Any) -> AsyncIterator[AsyncBridge]:
    """``async with open_bridge(args) as bridge:`` a session (``bridge.session``) and its bridge, both closed on exit."""
    session = await asyncio.to_thread(open_session, source, **overrides)
    try:
        with AsyncBridge(session) as bridge:
            yield bridge
    finally:
        await asyncio.to_thread(session.close)
