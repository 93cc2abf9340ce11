"""``skyrail router``: a Zenoh router in a Python process (no ``zenohd`` can be installed), the meeting point of every skyrail process.

It holds no application logic: it listens (default ``tcp/127.0.0.1:7447``), optionally
connects to other routers, routes, and exits 0 on SIGINT or SIGTERM after closing its
session. Also runnable as ``python -m coordinator.router``.

``--secure DIR --shot SHOT``: mutual TLS with the certificates of ``skyrail certs`` (it presents
``DIR/router.pem``; endpoints ``tls/``, default ``tls/localhost:7447``) and the access-control
list :func:`protocol.acl.acl_for_shot` generates from the shot, enforced by client certificate
common name (default deny).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from protocol.acl import acl_for_shot
from protocol.shell import EXIT_BAD_INPUT, EXIT_FAILED, stop_on_signals
from protocol.shot import ShotError, resolve_shot
from protocol.zenoh_glue import SessionError, add_zenoh_arguments, config_from_flags, listen_endpoints, open_session

__all__ = ["add_arguments", "main", "run"]

log = logging.getLogger(__name__)

CLOSE_S = 5.0   # a clean close takes milliseconds; a router asked to stop does not wait on one longer than this


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The router's flags: the common Zenoh ones without ``--mode`` (it is always a router), and ``--shot`` for ``--secure``."""
    parser.add_argument("--shot", default=None,
                        help="with --secure: the shot whose access-control list the router enforces (shot file or shipped name)")
    parser.add_argument("--revoke", action="append", default=[], metavar="NAME",
                        help="with --secure: deny everything to this identity (its certificate still passes TLS: Zenoh has "
                             "no revocation list); repeatable")
    return add_zenoh_arguments(parser, mode=False, identity="router")


def _access_control(args: argparse.Namespace) -> dict | None:
    """The ACL of ``--shot`` for a ``--secure`` router (None without --secure); ValueError if --shot is missing or bad."""
    if getattr(args, "secure", None) is None:
        if getattr(args, "shot", None) is not None or getattr(args, "revoke", None):
            raise ValueError("--shot, --revoke: only with --secure DIR (a plain router enforces no access control)")
        return None
    if getattr(args, "shot", None) is None:
        raise ValueError("--secure: --shot SHOT is required (the access-control list is generated from the shot)")
    try:
        return acl_for_shot(resolve_shot(args.shot), revoked=getattr(args, "revoke", None) or ())
    except ShotError as exc:
        raise ValueError(str(exc)) from None


def run(args: argparse.Namespace, *, stop: threading.Event | None = None) -> int:
    """Serve as a router until SIGINT/SIGTERM (or until `stop` is set); 0 on a clean stop, 2 on bad flags, 1 if it cannot open."""
    stop = stop if stop is not None else threading.Event()
    try:
        cfg = config_from_flags(args, mode="router", access_control=_access_control(args))
    except ValueError as exc:
        print(f"skyrail router: {exc}", file=sys.stderr, flush=True)
        return EXIT_BAD_INPUT

    with stop_on_signals(stop):
        try:
            session = open_session(cfg)
        except SessionError as exc:
            print(f"skyrail router: {exc}", file=sys.stderr, flush=True)
            return EXIT_FAILED
        try:
            endpoints = listen_endpoints(cfg)
            revoked = f", revoked: {', '.join(args.revoke)}" if getattr(args, "revoke", None) else ""
            acl = f", access control for shot {args.shot!r} (default deny{revoked})" if getattr(args, "secure", None) else ""
            print(f"skyrail router: listening on {', '.join(endpoints) or '(no endpoints)'}{acl}", flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            if not _close(session):
                print(f"skyrail router: the Zenoh session did not close within {CLOSE_S:g} s; stopping without it",
                      file=sys.stderr, flush=True)
        log.info("router stopped")
        return 0


def _close(session) -> bool:
    """Close the session, waiting at most CLOSE_S; False if it did not close by then (it goes on in the background)."""
    closing = threading.Thread(target=session.close, name="router-close", daemon=True)
    closing.start()
    closing.join(CLOSE_S)
    return not closing.is_alive()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="skyrail router", description="A Zenoh router for skyrail processes.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
