"""``skyrail router``: a Zenoh router in a Python process (no ``zenohd`` can be installed), the meeting point of every skyrail process.

It holds no application logic: it listens (default ``tcp/127.0.0.1:7447``), optionally
connects to other routers, routes, and exits 0 on SIGINT or SIGTERM after closing its
session. Also runnable as ``python -m coordinator.router``.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from protocol.shell import EXIT_BAD_INPUT, EXIT_FAILED, stop_on_signals
from protocol.zenoh_glue import SessionError, add_zenoh_arguments, listen_endpoints, open_session, zenoh_config

__all__ = ["add_arguments", "main", "run"]

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The router's flags: the common Zenoh ones without ``--mode`` (it is always a router)."""
    return add_zenoh_arguments(parser, mode=False)


def run(args: argparse.Namespace, *, stop: threading.Event | None = None) -> int:
    """Serve as a router until SIGINT/SIGTERM (or until `stop` is set); 0 on a clean stop, 2 on bad flags, 1 if it cannot open."""
    stop = stop if stop is not None else threading.Event()
    try:
        cfg = zenoh_config(mode="router", connect=getattr(args, "connect", None),
                           listen=getattr(args, "listen", None), config_file=getattr(args, "config", None))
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
            print(f"skyrail router: listening on {', '.join(endpoints) or '(no endpoints)'}", flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            session.close()
        log.info("router stopped")
        return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="skyrail router", description="A Zenoh router for skyrail processes.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
