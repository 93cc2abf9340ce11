"""Argument types shared by the command-line flags of several commands (argparse ``type=`` callables).

Each raises ``argparse.ArgumentTypeError`` with one line, which argparse turns into the usual
``error: argument --flag: ...`` and exit 2.
"""

from __future__ import annotations

import argparse
import math

__all__ = ["finite", "percent", "port", "positive"]


def port(text: str) -> int:
    """A TCP/UDP port number, 0..65535 (0: any free port, where the command binds)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be between 0 and 65535, got {v}")
    return v


def finite(text: str) -> float:
    """Any finite number (the command checks its range, saying which flag)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def positive(text: str) -> float:
    """A finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def percent(text: str) -> float:
    """A percentage, 0..100."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a percentage, got {text!r}") from None
    if not (math.isfinite(v) and 0 <= v <= 100):
        raise argparse.ArgumentTypeError(f"must be a percentage between 0 and 100, got {text!r}")
    return v
