"""What an agent reports of a turn, as messages: pure functions of the turn's record, observation and setpoints.

``DroneStateMsg`` (the measured state and the link's flying state), ``SolveStatsMsg`` (what
``skyrail monitor`` shows: the solve, the framing error and the clearances as the drone saw
them this tick), and the heartbeat's repetition of both. The agent service only publishes them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from agent.step import Observation, Setpoints
from protocol.messages import DroneStateMsg, SolveStatsMsg
from protocol.runtime import TraceMsg
from vehicle import camera, model

__all__ = ["state_msg", "stats_msg", "heartbeat"]


def state_msg(drone: str, tick: int, t: float, link_state: Any) -> DroneStateMsg:
    """The drone's measured state and the link's report of it."""
    battery = link_state.battery_percent
    return DroneStateMsg(drone=drone, tick=tick, t=t, x=np.asarray(link_state.x, dtype=float).tolist(),
                         flying_state=link_state.flying_state, battery=None if battery is None else float(battery),
                         link_ok=bool(link_state.link_ok))


def _clearance(p: np.ndarray, center, radii) -> float:
    return float(np.sqrt(np.sum(((p - np.asarray(center, dtype=float)) / np.asarray(radii, dtype=float)) ** 2)))


def stats_msg(shot: Any, rec: TraceMsg, obs: Observation, setpoints: Setpoints,
              others: Mapping[str, Any]) -> SolveStatsMsg:
    """The turn's statistics: framing error of the subjects measured, clearances to them, the obstacles and the others' plans.

    ``others``: the other drones' plans this turn planned against (their position at the turn's
    time is read from them).
    """
    x = np.asarray(rec.x_meas, dtype=float)
    p = x[model.PX:model.PZ + 1]
    intr = camera.intrinsics_of(shot.camera)
    seen = obs.seen
    framing_px = [float(camera.pixel_error(x, np.asarray(seen[f.subject], dtype=float), f.screen, intr))
                  for f in setpoints.framing if f.subject in seen and f.weight > 0]
    radii = {s.name: s.radii for s in shot.subjects}
    subj = [_clearance(p, seen[s], radii[s]) for s in seen]
    obst = [_clearance(p, o.center, o.radii) for o in shot.obstacles]
    seps = []
    for other in others.values():
        k = int(np.clip(round((rec.t - other.t0) / float(shot.dt)), 0, len(other.states) - 1))
        seps.append(float(np.linalg.norm(other.positions[k] - p)))
    return SolveStatsMsg(
        drone=rec.drone, tick=rec.tick, solve_ms=rec.solve_ms, status=rec.status, slack_max=rec.slack_max,
        framing_px=max(framing_px) if framing_px else None, min_subject_clearance=min(subj) if subj else None,
        min_obstacle_clearance=min(obst) if obst else None, min_drone_separation_m=min(seps) if seps else None,
        failures=setpoints.failures)


def heartbeat(drone: str, tick: int, prev: SolveStatsMsg | None, *, hovering: bool, failures: int,
              status: str | None = None) -> SolveStatsMsg:
    """The newest statistics again (status `status` if given, ``hover`` while hovering, ``idle`` before the first turn)."""
    status = status or ("hover" if hovering else ("idle" if prev is None else prev.status))
    return SolveStatsMsg(drone=drone, tick=tick, solve_ms=prev.solve_ms if prev else 0.0, status=status,
                         slack_max=prev.slack_max if prev else 0.0, framing_px=prev.framing_px if prev else None,
                         min_subject_clearance=prev.min_subject_clearance if prev else None,
                         min_obstacle_clearance=prev.min_obstacle_clearance if prev else None,
                         min_drone_separation_m=prev.min_drone_separation_m if prev else None, failures=failures)
