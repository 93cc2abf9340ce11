"""Bridge-side safety rules without I/O: input sanitising and the stale-input watchdog (the planner-health landing
policy is the agent's: ``agent.landing``)."""

from __future__ import annotations

import logging

import numpy as np

from vehicle import model

__all__ = [
    "STALE_INPUT_S",
    "sanitize_inputs",
    "InputWatchdog",
]

log = logging.getLogger(__name__)

STALE_INPUT_S = 0.2
"""Inputs older than this become a hover command (bebop_autonomy's cmd_vel_timeout)."""

def sanitize_inputs(u) -> np.ndarray:
    """A copy of ``u`` as an (NU,) float array; any non-finite entry makes the whole vector hover (zeros).

    Raises ValueError for a vector of the wrong size (a programming error, not a flight condition).
    """
    arr = np.array(u, dtype=float).reshape(-1)
    if arr.shape != (model.NU,):
        raise ValueError(f"an input vector has {model.NU} entries {model.INPUT_NAMES}, got shape {np.shape(u)}")
    if not np.isfinite(arr).all():
        return np.zeros(model.NU)
    return arr


class InputWatchdog:
    """Holds the newest input and turns it into hover once it is older than ``timeout_s`` (time passed in)."""

    def __init__(self, timeout_s: float = STALE_INPUT_S) -> None:
        if not timeout_s > 0:
            raise ValueError("timeout_s must be positive")
        self.timeout_s = float(timeout_s)
        self._u = np.zeros(model.NU)
        self._fed_at: float | None = None
        self.stale_events = 0  # how many times inputs went stale
        self._was_stale = True

    def feed(self, u, now_s: float) -> None:
        """A new input vector arrived at ``now_s`` (sanitised: non-finite -> hover)."""
        self._u = sanitize_inputs(u)
        self._fed_at = float(now_s)

    def stale(self, now_s: float) -> bool:
        """True if no input arrived within the last ``timeout_s`` (or none ever)."""
        return self._fed_at is None or now_s - self._fed_at > self.timeout_s

    def command(self, now_s: float) -> np.ndarray:
        """The input to fly now: the newest one, or hover (zeros) if it is stale."""
        stale = self.stale(now_s)
        if stale and not self._was_stale:
            self.stale_events += 1
            log.info("no input for %.2f s: hovering", self.timeout_s)
        self._was_stale = stale
        return np.zeros(model.NU) if stale else self._u.copy()

    def reset(self) -> None:
        """Forget the newest input (next command is hover)."""
        self._u = np.zeros(model.NU)
        self._fed_at = None
