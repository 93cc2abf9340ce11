"""One drone's brain without I/O: estimators, planner and the operator's edits (paper Algorithm 1).

The in-process simulator and the distributed agent service drive the same :class:`DroneBrain`,
so a shot flown either way makes the same decisions.
"""

from __future__ import annotations

import numpy as np

from agent.estimation import DroneFilter, SubjectFilter
from agent.mpcc.planner import Neighbour, Plan, Planner, Prepared, SubjectPrediction
from protocol.messages import PlanMsg


def plan_from_msg(msg: PlanMsg) -> Plan:
    """The planner's :class:`Plan` carried by a plan message (another drone's, off the wire)."""
    return Plan(
        drone=msg.drone, t0=msg.t0, states=msg.states_array(), inputs=msg.inputs_array(),
        theta=np.asarray(msg.theta, dtype=float), radius_m=msg.radius_m, status=msg.status,
        slack_max=msg.slack_max, solve_ms=msg.solve_ms,
    )


def select_neighbours(mode: str, order: list[str], me: str, newest: dict[str, Plan], *,
                      mutual_visibility: bool = True) -> dict[str, Neighbour]:
    """Which other drones' plans a drone plans against (paper Algorithm 2 and Fig. 4).

    ``consensus``: every other drone's newest plan; ``priority``: only the drones before it in
    the order; ``none``: nobody.
    """
    if mode == "none":
        return {}
    mine = order.index(me)
    out = {}
    for name, plan in newest.items():
        if name == me:
            continue
        if mode == "priority" and (name not in order or order.index(name) > mine):
            continue
        # in priority coordination the drones before me do not plan against me
        out[name] = Neighbour(plan, collide=True, visibility=mutual_visibility, reciprocal=mode == "consensus")
    return out


class DroneBrain:
    """Estimator (filterpy Kalman filters) -> MPCC for one drone of a shot."""

    def __init__(self, shot, name: str, *, solver_kind: str = "rti", on_compile=None):
        self.shot = shot
        self.name = name
        from agent.codegen import SolverCache

        self.planner = Planner.for_shot(shot, name, solver_kind=solver_kind,
                                        compiler=SolverCache(shot.solver.cache_dir, on_compile))
        d = self.planner.drone
        from agent.mpcc import model

        self.filter = DroneFilter(shot.dt, model.hover_state(d.start, d.yaw, d.gimbal_tilt))
        self.subject_filters: dict[str, SubjectFilter] = {}
        self.radii = {s.name: tuple(s.radii) for s in shot.subjects}
        from bebop_bridge.safety import SafetyMonitor

        self.safety = SafetyMonitor()

    def observe_subject(self, name: str, position) -> bool:
        """A motion-capture measurement of a subject; False if unknown or not finite."""
        if name not in self.radii:
            return False
        f = self.subject_filters.get(name)
        if f is None:
            p = np.asarray(position, dtype=float).reshape(-1)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                return False
            self.subject_filters[name] = SubjectFilter(self.shot.dt, p)
            return True
        return f.update(position)

    def observe_self(self, x_meas) -> bool:
        return self.filter.update(x_meas)

    def predict(self) -> None:
        """Advance every filter by one tick (call once per tick, after planning)."""
        self.filter.predict()
        for f in self.subject_filters.values():
            f.predict()

    def subject_predictions(self) -> list[SubjectPrediction]:
        N = self.shot.horizon
        return [SubjectPrediction(n, f.predict_positions(N), self.radii[n]) for n, f in self.subject_filters.items()]

    def plan(self, t: float, neighbours: dict[str, Neighbour]) -> Plan:
        """Plan this tick; the bridge's safety policy lands the drone on large collision slack or repeated failures."""
        return self.finish(self.prepare(t), neighbours)

    def prepare(self, t: float) -> Prepared:
        """The planning step up to the other drones' plans (after this tick's observations); see :meth:`finish`."""
        return self.planner.prepare(t, self.filter.state, self.subject_predictions())

    def finish(self, prep: Prepared, neighbours: dict[str, Neighbour]) -> Plan:
        """Finish a prepared step with the other drones' plans: ``finish(prepare(t), nb)`` is ``plan(t, nb)``."""
        plan = self.planner.finish(prep, neighbours)
        if plan.status != "landing" and self.safety.update(plan.slack_near, plan.status == "ok") == "land":
            self.planner.land()
        return plan
