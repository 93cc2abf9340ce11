"""The agent's landing policy on its planner's health, without I/O: a failure streak or a collision slack the planner
cannot plan its way out of lands the drone (the bridge below only sanitises inputs and hovers on stale ones)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["Decision", "SafetyPolicy", "SafetyMonitor"]

log = logging.getLogger(__name__)

Decision = Literal["ok", "land"]


@dataclass(frozen=True, slots=True)
class SafetyPolicy:
    """When the bridge should land the drone because its planner is unhealthy.

    ``slack_land``: a collision slack larger than this means the plan no longer keeps the drone
    out of an actor, obstacle or other drone (the planner's slack is dimensionless: it relaxes a
    row ``(d / r)^2 - 1 >= 0``, so 0.3 lets the drone reach about 84 % of the keep-out radius);
    ``max_consecutive_failures``: that many solver failures in a row mean the planner cannot
    produce inputs. A non-finite slack counts as too large. ``slack_ticks``: the slack must stay
    above ``slack_land`` that many ticks in a row (a conflict the planner cannot plan its way out
    of, not one plan's passing squeeze in a crowded crossing: landing there, in the others' way,
    is the worse choice); the slack the planner reports for this is that of its near stages.
    """

    slack_land: float = 0.3
    max_consecutive_failures: int = 5
    slack_ticks: int = 3

    def __post_init__(self) -> None:
        if not self.slack_land > 0:
            raise ValueError("slack_land must be positive")
        if self.max_consecutive_failures < 1:
            raise ValueError("max_consecutive_failures must be >= 1")
        if self.slack_ticks < 1:
            raise ValueError("slack_ticks must be >= 1")

    def check(self, slack_max: float, consecutive_failures: int) -> Decision:
        """``"land"`` if the slack or the failure streak is beyond the policy, else ``"ok"``."""
        if not math.isfinite(slack_max) or slack_max > self.slack_land:
            return "land"
        if consecutive_failures >= self.max_consecutive_failures:
            return "land"
        return "ok"


class SafetyMonitor:
    """Applies a :class:`SafetyPolicy` tick by tick: counts the failure streak and latches a landing decision."""

    def __init__(self, policy: SafetyPolicy | None = None) -> None:
        self.policy = policy or SafetyPolicy()
        self.consecutive_failures = 0
        self.slack_streak = 0
        self.decision: Decision = "ok"
        self.reason = ""

    def update(self, slack_max: float, solver_ok: bool) -> Decision:
        """One planning tick's health; returns ``"land"`` from the bad tick on (until :meth:`reset`): a failure
        streak, a non-finite slack, or a slack above the policy's for ``slack_ticks`` ticks in a row."""
        self.consecutive_failures = 0 if solver_ok else self.consecutive_failures + 1
        over = not math.isfinite(slack_max) or slack_max > self.policy.slack_land
        self.slack_streak = self.slack_streak + 1 if over else 0
        persistent = not math.isfinite(slack_max) or self.slack_streak >= self.policy.slack_ticks
        if self.decision == "ok" and self.policy.check(slack_max if persistent else 0.0,
                                                       self.consecutive_failures) == "land":
            self.decision = "land"
            if not math.isfinite(slack_max) or slack_max > self.policy.slack_land:
                self.reason = f"collision slack {slack_max:.3g} above {self.policy.slack_land:g}"
            else:
                self.reason = f"{self.consecutive_failures} solver failures in a row"
            log.warning("safety policy: landing (%s)", self.reason)
        return self.decision

    def reset(self) -> None:
        self.consecutive_failures = 0
        self.slack_streak = 0
        self.decision = "ok"
        self.reason = ""
