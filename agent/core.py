"""One drone's brain without I/O: estimators, planner and the operator's edits (paper Algorithm 1).

The in-process simulator and the distributed agent service drive the same :class:`DroneBrain`,
so a shot flown either way makes the same decisions.
"""

from __future__ import annotations

from collections.abc import Collection
from statistics import NormalDist

import numpy as np

from agent.codegen import SolverCache
from agent.delay import MARGIN_QUANTILE, MAX_MARGIN_M, PredictionErrors, RunningQuantiles, StageErrors
from agent.estimation import DroneEstimator, SubjectFilter
from agent.hold import hold_input
from agent.landing import SafetyMonitor
from agent.mpcc.planner import Neighbour, Plan, Planner, Prepared, SubjectPrediction
from protocol.messages import PlanMsg
from vehicle import model


def plan_from_msg(msg: PlanMsg) -> Plan:
    """The planner's :class:`Plan` carried by a plan message (another drone's, off the wire)."""
    return Plan(
        drone=msg.drone, t0=msg.t0, states=msg.states_array(), inputs=msg.inputs_array(),
        theta=np.asarray(msg.theta, dtype=float), radius_m=msg.radius_m, status=msg.status,
        slack_max=msg.slack_max, solve_ms=msg.solve_ms,
        margin_m=float(np.clip(msg.margin_m, 0.0, MAX_MARGIN_M)) if np.isfinite(msg.margin_m) else MAX_MARGIN_M,
        slack_near=float(np.clip(msg.slack_near, 0.0, 1.0)) if np.isfinite(msg.slack_near) else 1.0,
        passes={k: (1.0 if v > 0 else -1.0) for k, v in msg.passes.items() if np.isfinite(v) and v != 0},
    )


def select_neighbours(mode: str, order: list[str], me: str, newest: dict[str, Plan], *,
                      mutual_visibility: bool = True, group: Collection[str] | None = None) -> dict[str, Neighbour]:
    """Which other drones' plans a drone plans against (paper Algorithm 2 and Fig. 4).

    ``consensus``: every other drone's newest plan; ``priority``: only the drones before it in
    the order, and, for collision alone, a later one in distress (:func:`in_distress`: landing, or
    needing collision slack in its near stages, so that it cannot get out of the way by itself);
    ``none``: nobody. ``group``: the drones of its group this tick (parallel turns,
    :func:`vehicle.reach.groups`): no drone outside it is planned against; None: every drone.
    """
    if mode == "none":
        return {}
    mine = order.index(me)
    out = {}
    for name, plan in newest.items():
        if name == me or (group is not None and name not in group):
            continue
        if mode == "priority" and (name not in order or order.index(name) > mine):
            if in_distress(plan):   # it cannot keep clear of me by itself: I make room too, as in consensus
                out[name] = Neighbour(plan, collide=True, visibility=False, reciprocal=True)
            continue
        # in priority coordination the drones before me do not plan against me
        out[name] = Neighbour(plan, collide=True, visibility=mutual_visibility, reciprocal=mode == "consensus")
    return out


DISTRESS_SLACK = 0.1
"""A plan whose first stages need more collision slack than this (against the shot's radii) says its drone cannot
keep clear alone: in priority coordination the drones before it then plan against it too."""


def in_distress(plan: Plan) -> bool:
    """The drone of `plan` cannot keep clear by itself: it is landing, or its near stages need collision slack."""
    return plan.status == "landing" or not plan.slack_near <= DISTRESS_SLACK


_MARGIN_Z = NormalDist().inv_cdf(MARGIN_QUANTILE)
"""The margin's quantile of a normal miss, in standard deviations."""

FRESHEST_QUANTILE = 0.1
"""The quantile of the drone state's measured age taken for the link's delay."""


class DroneBrain:
    """Estimator -> delay compensation -> MPCC for one drone of a shot.

    Every measurement comes with its age (s). The drone's estimate (:class:`DroneEstimator`)
    describes the time of its newest measurement; each plan starts at the moment its first
    input takes effect, ``t + input_delay_s``, from the estimate flown on to then through the
    inputs already sent, and the subjects are predicted from their measurements' times to the
    same moments. ``assume_latency_s``: the command link's delay as an operator states it;
    None takes the measured age of the drone's state (a link as late both ways).
    """

    def __init__(self, shot, name: str, *, solver_kind: str = "rti", on_compile=None,
                 assume_latency_s: float | None = None):
        self.shot = shot
        self.name = name
        self.dt = float(shot.dt)
        self.planner = Planner.for_shot(shot, name, solver_kind=solver_kind,
                                        compiler=SolverCache(shot.solver.cache_dir, on_compile))
        d = self.planner.drone
        self.filter = DroneEstimator(shot.dt, model.hover_state(d.start, d.yaw, d.gimbal_tilt),
                                     model.model_params(shot.vehicle))
        self.subject_filters: dict[str, SubjectFilter] = {}
        self.subject_t: dict[str, float] = {}
        self.subject_errors: dict[str, PredictionErrors] = {}
        self.radii = {s.name: tuple(s.radii) for s in shot.subjects}
        self.safety = SafetyMonitor()
        self.assume_latency_s = None if assume_latency_s is None else float(assume_latency_s)
        self.ages = RunningQuantiles()            # the age of each new report of the drone's state as it came (s)
        self.planned_ages = RunningQuantiles()    # the age of the state each tick planned from (s)
        self.tracking = PredictionErrors(shot.dt)  # its plans against where it then was
        self.stage_errors = StageErrors(shot.dt, shot.horizon)   # ... stage by stage over the horizon
        self.margin_m = 0.0
        self.horizon_margin_m = 0.0   # the tube's end: the margin of a plan's last stage against actors and obstacles

    # ----- measurements -------------------------------------------------------------
    def observe_subject(self, name: str, position, t_meas: float | None = None) -> bool:
        """A motion-capture measurement of a subject (of time ``t_meas``); False if unknown, not finite or not newer."""
        if name not in self.radii:
            return False
        f = self.subject_filters.get(name)
        try:
            p = np.asarray(position, dtype=float).reshape(-1) if position is not None else None
        except (TypeError, ValueError):
            p = None
        if f is None:
            if p is None or p.shape != (3,) or not np.all(np.isfinite(p)):
                return False
            self.subject_filters[name] = SubjectFilter(self.dt, p)
            self.subject_t[name] = 0.0 if t_meas is None else float(t_meas)
            self.subject_errors[name] = PredictionErrors(self.dt)
            return True
        if t_meas is None:   # untimed: one tick after the filter's time
            t_meas = self.subject_t[name] + self.dt
        h = float(t_meas) - self.subject_t[name]
        if not (h > 1e-9):
            return False   # no newer than what the filter holds (or not a time)
        f.predict(h)
        self.subject_t[name] = float(t_meas)
        if p is not None and p.shape == (3,) and np.all(np.isfinite(p)):
            self.subject_errors[name].measured(float(t_meas), p)
        return f.update(position)

    def observe_self(self, x_meas, t_meas: float | None = None, age_s: float = 0.0) -> bool:
        """The drone's measured state, of time ``t_meas`` (``age_s`` old when it came)."""
        if t_meas is None:   # untimed: one tick after the estimate
            t_meas = (self.filter.t + self.dt) if self.filter.t is not None else 0.0
        ok = self.filter.update(x_meas, t_meas)
        if ok or self.filter.t == t_meas:   # a new report, or the newest one again
            self.planned_ages.add(max(0.0, float(age_s)))
        if ok:
            self.ages.add(max(0.0, float(age_s)))
            self.tracking.measured(float(t_meas), self.filter.x[model.PX:model.PZ + 1])
            self.stage_errors.measured(float(t_meas), self.filter.x[model.PX:model.PZ + 1])
        return ok

    # ----- what the delays measure --------------------------------------------------
    @property
    def input_delay_s(self) -> float:
        """How long after it is sent an input takes effect: as assumed, else the drone state's measured age at its
        freshest (its low quantile: a link that reports less often than the agent plans also hands over reports
        that waited, and that wait is not the link's delay)."""
        if self.assume_latency_s is not None:
            return self.assume_latency_s
        return self.ages.quantile(FRESHEST_QUANTILE)

    def latency_ms(self) -> dict[str, float]:
        """The measured age of the drone's state the ticks planned from: median and p99, ms."""
        return {"median": 1e3 * self.planned_ages.median(), "p99": 1e3 * self.planned_ages.quantile(0.99)}

    @staticmethod
    def _margin_of(errors: PredictionErrors) -> float:
        """The margin a measured prediction error asks for: its quantile, bounded."""
        return float(min(MAX_MARGIN_M, errors.errors.quantile(MARGIN_QUANTILE)))

    def tube_prior(self, t_plan: float) -> np.ndarray:
        """What each stage of a plan from ``t_plan`` should expect to miss by before its miss is measured: the drift of
        a push the estimate does not know yet, ``z * sd * tau^2 / 2`` over the time ``tau`` from the estimate's
        measurement to the stage (``sd``: :attr:`DroneEstimator.disturbance_sd`; ``z``: the margin's quantile).
        At the start (the wind's push not yet estimated: the plans, going by a calm, drifted into a pillar on
        rotorpy in wind) it asks the far stages to keep clear by up to the tube's cap. The estimate's ``sd``
        settles where the filter's process noise holds it (about 0.5 m/s^2 at 20 Hz), so what ends the prior is
        each stage's own measured miss (:meth:`StageErrors.tube`: its first TUBE_MIN_SAMPLES misses)."""
        t_est = self.filter.t if self.filter.t is not None else t_plan
        tau = max(0.0, t_plan - t_est) + self.dt * np.arange(self.shot.horizon + 1)
        return _MARGIN_Z * 0.5 * self.filter.disturbance_sd * tau * tau

    # ----- planning -----------------------------------------------------------------
    def subject_predictions(self, t_plan: float | None = None) -> list[SubjectPrediction]:
        """Each subject's positions at ``t_plan + k dt`` (k = 0..N), from its filter's time on."""
        N = self.shot.horizon
        out = []
        for n, f in self.subject_filters.items():
            lead = 0.0 if t_plan is None else max(0.0, t_plan - self.subject_t[n])
            pos = f.predict_positions(N, self.dt) + lead * f.velocity[None, :]
            if t_plan is not None:
                self.subject_errors[n].predicted(t_plan, pos)
            out.append(SubjectPrediction(n, pos, self.radii[n]))
        return out

    def plan(self, t: float, neighbours: dict[str, Neighbour]) -> Plan:
        """Plan this tick; the bridge's safety policy lands the drone on large collision slack or repeated failures."""
        return self.finish(self.prepare(t), neighbours)

    def prepare(self, t: float) -> Prepared:
        """The planning step up to the other drones' plans (after this tick's observations); see :meth:`finish`."""
        t_plan = t + self.input_delay_s
        x0 = self.filter.state_at(t_plan)
        planner = self.planner
        planner.disturbance = self.filter.d.copy()
        self.margin_m = self._margin_of(self.tracking)
        planner.margin_m = self.margin_m
        prior = self.tube_prior(t_plan) if self.stage_errors.wants_prior else None   # not computed once it cannot hold
        planner.stage_margins = self.stage_errors.tube(MARGIN_QUANTILE, self.margin_m, MAX_MARGIN_M, prior=prior)
        self.horizon_margin_m = planner.horizon_margin_m
        planner.subject_margins = {n: self._margin_of(e) for n, e in self.subject_errors.items()}
        return planner.prepare(t_plan, x0, self.subject_predictions(t_plan))

    def hold(self, t: float) -> np.ndarray:
        """Before the shot: the input that holds the drone still at its start (:func:`agent.hold.hold_input`), sent at
        ``t`` and recorded as sent, so that the estimator finds the wind's push while the drone waits for action."""
        t_eff = t + self.input_delay_s
        d = self.planner.drone
        u = hold_input(self.filter.state_at(t_eff), self.filter.d, d.start, d.yaw, self.filter.mp, self.shot.vehicle)
        self.filter.inputs.add(t_eff, u)
        return u

    def finish(self, prep: Prepared, neighbours: dict[str, Neighbour]) -> Plan:
        """Finish a prepared step with the other drones' plans: ``finish(prepare(t), nb)`` is ``plan(t, nb)``."""
        plan = self.planner.finish(prep, neighbours)
        if plan.status != "landing" and self.safety.update(plan.slack_near, plan.status == "ok") == "land":
            self.planner.land()
        self.filter.inputs.add(plan.t0, plan.u0)
        self.tracking.predicted(plan.t0, plan.positions)
        self.stage_errors.predicted(plan.t0, plan.positions)
        return plan
