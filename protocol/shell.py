"""The convention every ``skyrail`` command's process follows: its exit codes and how it stops.

- exit 0 on success, :data:`EXIT_FAILED` (1) when something it needs cannot be reached or opened
  (Zenoh, a link, a socket), :data:`EXIT_BAD_INPUT` (2) on bad input (a bad file, flag or drone),
  with one line on stderr naming what is wrong (``ARCHITECTURE.md``'s CLI contract);
- SIGINT and SIGTERM ask it to stop cleanly: a threaded command waits on a :class:`threading.Event`
  that :func:`stop_on_signals` sets, an asyncio service on the event :func:`protocol.runtime.run_service`
  sets; either way it finishes what it is doing, closes its sessions and exits 0.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

__all__ = ["EXIT_OK", "EXIT_FAILED", "EXIT_BAD_INPUT", "STOP_SIGNALS", "stop_on_signals"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[threading.Event]:
    """While inside, SIGINT and SIGTERM set `stop` (the previous handlers come back after).

    Signals reach only the main thread: called from another one this changes nothing, and only
    `stop` itself ends the command (tests run commands on threads that way).
    """
    previous: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            previous[sig] = signal.signal(sig, lambda _signum, _frame: stop.set())
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
