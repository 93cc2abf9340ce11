"""Helpers for tests: shots from TOML snippets (solver uncompiled unless asked), client flags, bounded waits on events,
and child processes reaped whatever the test did."""

from __future__ import annotations

import asyncio
import contextlib
import time

import msgspec

from protocol.shot import builtin_shot, load_shot, loads_shot

# The only reasons a test may skip where CI's .ci/run runs (SKYRAIL_STRICT_SKIPS, checked in conftest.py): a skip's
# reason starts with one of these, and any other skip fails the run there.
MISSING_ENGINE = "missing Docker engine"
MISSING_BROWSER = "missing browser"


def shot_from_toml(text: str, *, compiled: bool = False):
    """A shot from TOML text; tests use the uncompiled solver (same functions, no gcc) unless compiled=True."""
    shot = loads_shot(text)
    return msgspec.structs.replace(shot, solver=msgspec.structs.replace(shot.solver, compiled=compiled))


def shipped(name: str, *, compiled: bool = False, **options):
    """A shipped shot, optionally with [options] overridden (mutual_visibility, coordination)."""
    shot = load_shot(builtin_shot(name))
    shot = msgspec.structs.replace(shot, solver=msgspec.structs.replace(shot.solver, compiled=compiled))
    if options:
        shot = msgspec.structs.replace(shot, options=msgspec.structs.replace(shot.options, **options))
    return shot


def client_args(ep: str):
    """Parsed common Zenoh flags of a client of the router at `ep` (what ``--connect EP`` gives)."""
    import argparse

    return argparse.Namespace(mode=None, connect=[ep], listen=None, config=None)


def wait_until(predicate, timeout: float, what: str, *, poll_s: float = 0.01):
    """Poll `predicate` until it returns something truthy (returned) or `timeout` s pass (fails naming `what`)."""
    end = time.monotonic() + timeout
    while not (got := predicate()):
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:.1f} s waiting for {what}")
        time.sleep(poll_s)
    return got


async def await_until(predicate, timeout: float, what: str, *, poll_s: float = 0.01):
    """:func:`wait_until` for a coroutine: polls with ``asyncio.sleep`` so the event loop keeps running."""
    end = time.monotonic() + timeout
    while not (got := predicate()):
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:.1f} s waiting for {what}")
        await asyncio.sleep(poll_s)
    return got


@contextlib.contextmanager
def reaped(proc):
    """``with reaped(subprocess.Popen(...)) as proc:``: the process, killed and waited for on the way out if it is still
    running (a test that failed before stopping it leaves no child behind)."""
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
