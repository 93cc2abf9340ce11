"""Zenoh session set-up from the common flags, and the one bridge from Zenoh's callback threads into asyncio.

Topology and defaults
---------------------
skyrail processes meet through explicit endpoints; multicast scouting is always off and
``scouting/delay`` is 0 (otherwise every open waits 500 ms). With no flags and no config file:

- every process is a **client** of a router at ``tcp/127.0.0.1:7447`` (``skyrail demo``
  starts that router first). One meeting point is the simplest robust layout: it is the same
  on one machine and on several (point ``--connect`` at the router's host), clients reconnect
  on their own when the router restarts, and a client with no router fails at once with a
  clear error instead of running deaf;
- ``--mode router`` listens on ``tcp/127.0.0.1:7447`` (loopback only unless ``--listen`` says
  otherwise);
- ``--mode peer`` connects to ``tcp/127.0.0.1:7447`` and listens on an ephemeral loopback
  port (``tcp/127.0.0.1:0``).

``--connect``/``--listen`` replace these defaults (they are repeatable). ``--config FILE``
loads a Zenoh JSON5 config as the base; flags given on the command line override it, and the
file's own mode and endpoints are kept where no flag is given. The two scouting settings
above are applied on top of any file.

``--secure DIR --identity NAME``: mutual TLS with the certificates ``skyrail certs`` made in DIR
(trust ``DIR/ca.pem`` only, present ``DIR/NAME.pem``); the endpoints must be ``tls/`` (default
``tls/localhost:7447``) and no other protocol is accepted; clients and routers only (a peer
would take other peers' messages past the router's access control). Each command has its own
default identity (the agent its drone, ``set`` operator, ``monitor``/``record``/``view``
observer, ``router`` router). A secured router enforces the
shot's access-control list (:mod:`protocol.acl`).

A hung peer is noticed when its lease expires (about 0.75-1 x the lease of the *hung*
process, default 10 s): processes that must be dropped quickly pass ``lease_ms``.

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
import json
import logging
import os
import queue
import re
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, NamedTuple

import zenoh

from protocol import messages

__all__ = [
    "AsyncBridge",
    "LivelinessToken",
    "Publisher",
    "ZenohConfig",
    "ZenohSession",
    "blocking_publisher",
    "undeclare_all",
    "BoundedInbox",
    "DEFAULT_ENDPOINT",
    "SECURE_ENDPOINT",
    "LivelinessEvent",
    "MODES",
    "QueryReply",
    "Received",
    "Request",
    "SessionError",
    "Stamped",
    "add_zenoh_arguments",
    "config_from_flags",
    "describe",
    "listen_endpoints",
    "open_bridge",
    "open_session",
    "request",
    "zenoh_config",
]

log = logging.getLogger(__name__)

# Zenoh's own types, for the roles' annotations: nothing outside ``protocol`` imports zenoh
ZenohConfig = zenoh.Config
ZenohSession = zenoh.Session
Publisher = zenoh.Publisher
LivelinessToken = zenoh.LivelinessToken

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the router listens and where clients and peers connect, unless told otherwise."""

PEER_LISTEN = "tcp/127.0.0.1:0"
SECURE_ENDPOINT = "tls/localhost:7447"
"""The default endpoint of a secured studio (the router's certificate names localhost and 127.0.0.1)."""
MODES = ("peer", "client", "router")
DEFAULT_MODE = "client"


class SessionError(ConnectionError):
    """A Zenoh session that could not be opened (no router, address in use, ...); ``str()`` is one line."""


# --------------------------------------------------------------------------- flags and config
def add_zenoh_arguments(parser: argparse.ArgumentParser, *, mode: bool = True,
                        identity: str | None = None) -> argparse.ArgumentParser:
    """Add the common Zenoh flags ``--mode --connect --listen --config --secure --identity`` (``mode=False`` leaves out ``--mode``).

    `identity` is the ``--identity`` a command takes when ``--secure`` is given without one
    (``None``: the command says, or ``--identity`` is required).
    """
    g = parser.add_argument_group("zenoh")
    if mode:
        g.add_argument("--mode", choices=MODES, default=None,
                       help=f"Zenoh session mode (default: {DEFAULT_MODE}, or the config file's mode)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to connect to, repeatable (default: {DEFAULT_ENDPOINT} for clients and peers)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default: {DEFAULT_ENDPOINT} for the router, "
                        f"{PEER_LISTEN} for peers; clients do not listen)")
    g.add_argument("--config", default=None, metavar="FILE",
                   help="Zenoh JSON5 config file; flags override it; multicast scouting stays off")
    g.add_argument("--secure", default=None, metavar="DIR",
                   help="mutual TLS with the certificates in DIR (skyrail certs): DIR/ca.pem, DIR/IDENTITY.pem and .key; "
                        f"endpoints are tls/ (default {SECURE_ENDPOINT})")
    parser.set_defaults(default_identity=identity)
    g.add_argument("--identity", default=None, metavar="NAME",
                   help="with --secure: whose certificate this process presents"
                        + (f" (default {identity})" if identity else ""))
    return parser


_ZENOH_TRAILER = re.compile(r"\s+at /\S+\.rs:\d+\.?")
_JSON5_MSG = re.compile(r'msg: "(?P<msg>(?:[^"\\]|\\.)*)"(?:.*?line: (?P<line>\d+), column: (?P<col>\d+))?', re.S)
_PEST = re.compile(r"-->\s*(?P<line>\d+):(?P<col>\d+).*?^\s*=\s*(?P<msg>.+?)$", re.S | re.M)


def _one_line(exc: BaseException, locate: bool = True) -> str:
    """A Zenoh error as one readable line (without its Rust source locations or source excerpts)."""
    text = _ZENOH_TRAILER.sub("", str(exc))
    m = _JSON5_MSG.search(text) or _PEST.search(text)
    if m:
        text = m["msg"] + (f" (line {m['line']}, column {m['col']})" if locate and m["line"] else "")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not set(ln.strip()) <= set("|-^> ")]
    out = " ".join(lines) if len(lines) <= 4 else " ".join(lines[:4]) + " ..."
    return re.sub(r"\s+", " ", out).strip() or type(exc).__name__


def _insert(cfg: zenoh.Config, key: str, value: Any, what: str) -> None:
    try:
        cfg.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise ValueError(f"{what}: {_one_line(exc, locate=False)}") from None


def _load_file(path: str | os.PathLike[str]) -> zenoh.Config:
    p = os.fspath(path)
    if not os.path.exists(p):
        raise ValueError(f"zenoh config {p}: no such file")
    if not os.path.isfile(p):
        raise ValueError(f"zenoh config {p}: not a file")
    try:
        return zenoh.Config.from_file(p)
    except zenoh.ZError as exc:
        raise ValueError(f"zenoh config {p}: {_one_line(exc)}") from None


def _endpoints(cfg: zenoh.Config, key: str, mode: str) -> list[str]:
    """The endpoints a config holds under `key` for `mode` (Zenoh allows a per-mode table)."""
    value = json.loads(cfg.get_json(key))
    if isinstance(value, dict):
        value = value.get(mode, [])
    return list(value or [])


def zenoh_config(
    mode: str | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config_file: str | os.PathLike[str] | None = None,
    lease_ms: int | None = None,
    connect_timeout_ms: int | None = None,
    secure: str | os.PathLike[str] | None = None,
    identity: str | None = None,
    access_control: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A ``zenoh.Config`` for the common flags (see the module docstring for the defaults).

    `secure` (a directory made by ``skyrail certs``) with `identity`: mutual TLS, presenting
    ``DIR/IDENTITY.pem`` and trusting only ``DIR/ca.pem``; every endpoint must be ``tls/``
    (default :data:`SECURE_ENDPOINT`), and no other protocol is accepted. `access_control`: Zenoh's
    ``access_control`` table (a router's, see :func:`protocol.acl.acl_for_shot`).

    `lease_ms` sets ``transport/link/tx/lease`` (how soon *others* notice this process hang);
    `connect_timeout_ms` sets ``connect/timeout_ms`` (-1: ``open`` waits for the router).
    A missing or invalid config file, a bad mode or endpoint raise ValueError with one line.
    """
    if mode is not None and mode not in MODES:
        raise ValueError(f"--mode: must be one of {', '.join(MODES)}, got {mode!r}")
    for flag, values in (("--connect", connect), ("--listen", listen)):
        if values is not None and (isinstance(values, str) or not all(isinstance(v, str) and v for v in values)):
            raise ValueError(f"{flag}: expected a list of endpoints like {DEFAULT_ENDPOINT!r}, got {values!r}")

    if identity is not None and secure is None:
        raise ValueError("--identity: only with --secure DIR")
    default_ep = SECURE_ENDPOINT if secure is not None else DEFAULT_ENDPOINT
    if config_file is not None:
        cfg = _load_file(config_file)
        file_mode = json.loads(cfg.get_json("mode"))
        effective = mode or file_mode or "peer"
    else:
        cfg = zenoh.Config()
        effective = mode or DEFAULT_MODE
        if connect is None and effective in ("client", "peer"):
            connect = [default_ep]
        if listen is None and effective == "router":
            listen = [default_ep]
        if listen is None and effective == "peer":
            listen = [PEER_LISTEN]

    if effective == "client" and listen:
        raise ValueError("--listen: a client does not listen; use --mode peer or --mode router")
    _insert(cfg, "mode", effective, "--mode")
    if connect is not None:
        _insert(cfg, "connect/endpoints", list(connect), f"--connect {' '.join(connect)}")
    if listen is not None:
        _insert(cfg, "listen/endpoints", list(listen), f"--listen {' '.join(listen)}")
    _insert(cfg, "scouting/multicast/enabled", False, "scouting/multicast/enabled")
    _insert(cfg, "scouting/delay", 0, "scouting/delay")
    if lease_ms is not None:
        if not isinstance(lease_ms, int) or isinstance(lease_ms, bool) or lease_ms <= 0:
            raise ValueError(f"lease_ms: must be a positive integer, got {lease_ms!r}")
        _insert(cfg, "transport/link/tx/lease", lease_ms, "transport/link/tx/lease")
    if connect_timeout_ms is not None:
        _insert(cfg, "connect/timeout_ms", int(connect_timeout_ms), "connect/timeout_ms")
    if secure is not None:
        _secure(cfg, effective, secure, identity)
    if access_control is not None:
        _insert(cfg, "access_control", access_control, "access_control")
    return cfg


def _secure(cfg: zenoh.Config, mode: str, secure: str | os.PathLike[str], identity: str | None) -> None:
    """Mutual TLS with the certificates of `secure` for `identity`; every endpoint tls/, no other protocol."""
    d = os.fspath(secure)
    if mode == "peer":
        raise ValueError("--secure: a peer takes other peers' messages directly, past the router's access control; "
                         "use --mode client (the default) or router")
    if identity is None:
        raise ValueError("--secure: --identity NAME is required (whose certificate this process presents)")
    if not os.path.isdir(d):
        raise ValueError(f"--secure {d}: no such directory (make one with skyrail certs {d} --shot SHOT)")
    files = {"ca": os.path.join(d, "ca.pem"), "cert": os.path.join(d, f"{identity}.pem"), "key": os.path.join(d, f"{identity}.key")}
    for path in files.values():
        if not os.path.isfile(path):
            raise ValueError(f"--secure {d}: no {os.path.basename(path)} (identity {identity!r}; skyrail certs makes one per identity)")
    for key in ("connect/endpoints", "listen/endpoints"):
        bad = [e for e in _endpoints(cfg, key, mode) if not e.startswith("tls/")]
        if bad:
            raise ValueError(f"--secure: every endpoint must be tls/HOST:PORT, got {' '.join(bad)}")
    _insert(cfg, "transport/link/protocols", ["tls"], "transport/link/protocols")
    _insert(cfg, "transport/link/tls", {
        "root_ca_certificate": files["ca"],
        "listen_private_key": files["key"], "listen_certificate": files["cert"],
        "connect_private_key": files["key"], "connect_certificate": files["cert"],
        "enable_mtls": True, "verify_name_on_connect": True,
    }, "transport/link/tls")


def config_from_flags(args: argparse.Namespace, *, default_identity: str | None = None, **overrides: Any) -> zenoh.Config:
    """:func:`zenoh_config` from parsed common flags (``--mode --connect --listen --config --secure --identity``); `overrides` win.

    With ``--secure`` and no ``--identity`` the identity is `default_identity`, else the command's
    own default (``add_zenoh_arguments(identity=...)``).
    """
    kwargs: dict[str, Any] = dict(
        mode=getattr(args, "mode", None), connect=getattr(args, "connect", None),
        listen=getattr(args, "listen", None), config_file=getattr(args, "config", None),
        secure=getattr(args, "secure", None), identity=getattr(args, "identity", None),
    )
    if kwargs["secure"] is not None and kwargs["identity"] is None:
        kwargs["identity"] = default_identity or getattr(args, "default_identity", None)
    kwargs.update(overrides)
    return zenoh_config(**kwargs)


def describe(cfg: zenoh.Config) -> str:
    """One line naming a config's mode and endpoints, for logs: ``client, connect tcp/127.0.0.1:7447``."""
    mode = json.loads(cfg.get_json("mode")) or "peer"
    parts = [mode]
    for key in ("connect", "listen"):
        eps = _endpoints(cfg, f"{key}/endpoints", mode)
        if eps:
            parts.append(f"{key} {' '.join(eps)}")
    return ", ".join(parts)


def listen_endpoints(cfg: zenoh.Config) -> list[str]:
    """The endpoints a config listens on (for the router's start-up line)."""
    mode = json.loads(cfg.get_json("mode")) or "peer"
    return _endpoints(cfg, "listen/endpoints", mode)


def open_session(source: argparse.Namespace | zenoh.Config, **overrides: Any) -> zenoh.Session:
    """Open a session from parsed flags (``--mode --connect --listen --config``) or from a ``zenoh.Config``.

    With flags, `overrides` go to :func:`zenoh_config` (e.g. ``lease_ms=2000``, or ``mode="router"``
    for a command without ``--mode``). Raises ValueError for bad flags or config, and
    :class:`SessionError` (a ConnectionError) with one line when Zenoh cannot open the session.
    """
    if isinstance(source, zenoh.Config):
        if overrides:
            raise TypeError("open_session: overrides apply to flags, not to a ready zenoh.Config")
        cfg = source
    else:
        cfg = config_from_flags(source, **overrides)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise SessionError(f"cannot open a Zenoh session ({describe(cfg)}): {_one_line(exc)}") from None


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
