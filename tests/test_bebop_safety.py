"""The bridge's pure safety rules: input sanitising, the stale-input watchdog and the planner-health landing policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.landing import SafetyMonitor, SafetyPolicy
from bebop_bridge.safety import InputWatchdog, sanitize_inputs
from vehicle import model


def test_sanitize_inputs() -> None:
    u = sanitize_inputs([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert u.dtype == float and u.shape == (model.NU,)
    assert np.all(sanitize_inputs([0, 0, math.nan, 0, 0, 0]) == 0)
    assert np.all(sanitize_inputs([0, 0, 0, -math.inf, 1, 1]) == 0)
    src = np.ones(model.NU)
    out = sanitize_inputs(src)
    out[0] = 5
    assert src[0] == 1  # a copy
    with pytest.raises(ValueError, match="6 entries"):
        sanitize_inputs([1.0, 2.0])


def test_watchdog_hovers_after_0_2_s_without_input() -> None:
    wd = InputWatchdog()
    assert wd.stale(0.0)
    assert np.all(wd.command(0.0) == 0)  # nothing yet: hover
    u = np.array([0.1, 0, 0.2, 0, 0, 0])
    wd.feed(u, 1.0)
    assert np.all(wd.command(1.0) == u)
    assert np.all(wd.command(1.2) == u)  # exactly 0.2 s old: still fresh
    assert not wd.stale(1.2)
    assert wd.stale(1.2001)
    assert np.all(wd.command(1.25) == 0)
    assert wd.stale_events == 1
    wd.feed(u, 1.3)
    assert np.all(wd.command(1.3) == u)
    wd.reset()
    assert np.all(wd.command(1.3) == 0)
    with pytest.raises(ValueError):
        InputWatchdog(0.0)


def test_watchdog_feeds_non_finite_as_hover() -> None:
    wd = InputWatchdog(0.5)
    wd.feed([0.1, 0.1, 0.1, 0.1, 0.1, math.nan], 0.0)
    assert np.all(wd.command(0.1) == 0)
    assert not wd.stale(0.1)  # it is a fresh (hover) input


def test_safety_policy() -> None:
    p = SafetyPolicy(slack_land=0.3, max_consecutive_failures=3)
    assert p.check(0.0, 0) == "ok"
    assert p.check(0.3, 2) == "ok"
    assert p.check(0.31, 0) == "land"
    assert p.check(0.0, 3) == "land"
    assert p.check(math.nan, 0) == "land"
    assert p.check(math.inf, 0) == "land"
    with pytest.raises(ValueError):
        SafetyPolicy(slack_land=0.0)
    with pytest.raises(ValueError):
        SafetyPolicy(max_consecutive_failures=0)


def test_safety_monitor_counts_streaks_and_latches() -> None:
    m = SafetyMonitor(SafetyPolicy(max_consecutive_failures=3))
    assert [m.update(0.0, ok) for ok in (False, False, True, False, False)] == ["ok"] * 5  # streak broken
    assert m.update(0.0, False) == "land"
    assert "3 solver failures" in m.reason
    assert m.update(0.0, True) == "land"  # latched
    m.reset()
    assert m.update(0.0, True) == "ok"
    # one plan's squeeze is not a reason to land; a slack that stays large is
    assert [m.update(1.0, True) for _ in range(2)] == ["ok", "ok"]
    assert m.update(0.0, True) == "ok"
    assert [m.update(1.0, True) for _ in range(3)] == ["ok", "ok", "land"]
    assert "slack" in m.reason
    m.reset()
    assert m.update(math.nan, True) == "land"   # a non-finite slack at once
