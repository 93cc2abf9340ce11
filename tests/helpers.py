"""Building shots for tests: TOML snippets around the shot-file contract, with the solver uncompiled unless asked."""

from __future__ import annotations

import msgspec

from protocol.shot import builtin_shot, load_shot, loads_shot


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
