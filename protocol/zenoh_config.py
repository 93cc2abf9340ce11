"""Zenoh sessions from the common flags: config files, endpoints, modes, mutual TLS, and the session itself.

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
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
from typing import Any

import zenoh

__all__ = [
    "LivelinessToken",
    "Publisher",
    "ZenohConfig",
    "ZenohSession",
    "DEFAULT_ENDPOINT",
    "SECURE_ENDPOINT",
    "MODES",
    "SessionError",
    "add_zenoh_arguments",
    "config_from_flags",
    "describe",
    "listen_endpoints",
    "open_session",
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
