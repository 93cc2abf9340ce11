"""One drone's planner: turns its estimate, the subjects' predictions and the other drones' plans into a plan.

Pure: no clocks but the solve timer, no I/O. The agent service and the in-process simulator
both drive it the same way: ``plan(t, x_meas, subjects, neighbours)`` once per tick, and
``set_rail`` / ``set_framing`` / ``land`` for the operator's live edits (paper Algorithm 1).

One idea, the planner, in one class (about 700 lines: its parameters, warm start, solve, recovery and fallbacks
share its state); what it plans with and hands over is in :mod:`agent.mpcc.plans`, its rail heuristics (detours,
the passing rule) in :mod:`agent.mpcc.passing`. Those names are importable from here as well.
"""

from __future__ import annotations

import logging
import operator
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agent.mpcc import problem
from agent.mpcc.passing import KEEP_RIGHT_M, PassingRule, detour
from agent.mpcc.plans import FramingGoal, Neighbour, Plan, Prepared, SubjectPrediction
from agent.mpcc.plans import OwnParams as _OwnParams
from agent.mpcc.problem import GLOBAL, NU_BASE, NXA, THETA, THETA_DOT, Shape
from agent.mpcc.solver import IpoptSolver, RtiSolver, SolveResult, get_solver
from agent.mpcc.spec import DroneSpec, ObstacleSpec, SolverSpec, WeightsSpec
from vehicle import camera, dynamics, model
from vehicle.rail import Rail, row_norms
from vehicle.spec import CameraSpec, VehicleSpec

log = logging.getLogger(__name__)

FREE_PROGRESS_WEIGHT = 0.5   # the theta_dot penalty of a subject-driven rail (speed 0): theta follows the drone
DETOUR_CLEARANCE = 1.15   # rail detours pass this far outside an ellipsoid (times its safety margin)
CLEAR_REACH_FREE_M = 5.0   # how far along a free rail (speed 0) a camera looks for a place out of another's picture
CLEAR_REACH_TIMED_M = 0.5  # ... along a rail with a speed (its timing)
CLEAR_GATE_RATE = 0.25     # how fast the will to clear a picture follows whether it can be cleared (per tick)
STALL_WINDOW_S = 1.0       # a camera on a rail with a speed that went less than STALL_FRACTION of it over this long
STALL_FRACTION = 0.5       # ... is held up: its will to keep pictures clear fades (the move ranks above them), and
                           # comes back at the same rate once it moves again (CLEAR_GATE_RATE per tick)
PROGRESS_WINDOW_M = 2.0    # ... its place along the rail found within this of where it was
STALL_END_M = 0.3          # ... at an open rail's end stopping is arriving
WARMUP_ITERATIONS = 8
NEAR_STAGES = 5   # the stages (0.25 s at 20 Hz) whose collision slack says a conflict is at hand
UNYIELDING_MARGIN = 0.3   # a drone that does not plan against me (priority) is kept this much further away (a fraction
                          # of its radius): it will not swerve, so I swerve earlier
TOUCHDOWN_M = 0.15  # a landing drone this close above its lowest flying height goes straight down to the ground
MAX_WARM_SHIFT = 3
"""A previous plan at most this many ticks old is a warm start (moved on); an older one means a cold start."""
# an other drone's columns of the stage parameters, from its first (problem.stage_layout's order)
_NB_OFFSETS = {"pos": 0, "heading": 3, "tilt": 4, "radius": 5, "collide": 6, "vis_theirs": 7, "vis_mine": 8, "sense": 9}
_NB_FIELDS = _NB_OFFSETS["sense"] + 1
_NB_POS = slice(_NB_OFFSETS["pos"], _NB_OFFSETS["pos"] + 3)
_NB_HEADING, _NB_TILT, _NB_RADIUS, _NB_COLLIDE, _NB_VIS_THEIRS, _NB_VIS_MINE, _NB_SENSE = (
    _NB_OFFSETS[f] for f in ("heading", "tilt", "radius", "collide", "vis_theirs", "vis_mine", "sense"))
RATE_STEP_FRACTION = 1 / 3   # one SQP iteration moves a turn rate (yaw, gimbal tilt and pan) by at most this fraction
# of its limit at any stage (yaw 0.52 rad/s of 1.57): a trust region. Without it a late drone's real-time iteration
# can flip its whole horizon of yaw rate from one limit to the other every tick (a guess swung far off is linearised
# badly, the step swings it as far back), the camera shaking on the spot instead of turning to its subject
RECOVER_SPEED_FRACTION = 0.9   # a failed solve is tried again without the trust region; from this fraction of the
# speed limit up also relaxed: that limit lifted for the stages within the attitude lag (a drone already at its limit
# and still tilted cannot stop accelerating at once: a model that is not the drone's, or a gust, leaves it there)


@dataclass(frozen=True)
class PlannerConfig:
    """What one drone's planner is told: its drone (rail, framing, radius, start), the scene's fixed parts, weights and limits.

    The shot's parts are passed as they are (``protocol.shot`` records, typed by what the planner reads of them:
    :mod:`agent.mpcc.spec`, :mod:`vehicle.spec`; the planner imports no schema); :meth:`from_shot` picks them out of a
    whole shot.
    """

    drone: DroneSpec
    others: tuple[str, ...]    # the other drones, in the shot's order
    subjects: tuple[str, ...]
    obstacles: tuple[ObstacleSpec, ...]
    horizon: int
    dt: float
    camera: CameraSpec
    vehicle: VehicleSpec
    weights: WeightsSpec
    solver: SolverSpec
    mutual_visibility: bool = True

    @property
    def shape(self) -> Shape:
        """The problem's shape: what its compiled solver is built for."""
        return Shape(horizon=self.horizon, subjects=len(self.subjects), obstacles=len(self.obstacles),
                     neighbours=len(self.others))

    @classmethod
    def from_shot(cls, shot: Any, drone_name: str) -> PlannerConfig:   # a protocol.shot Shot (the core imports no schema)
        names = [d.name for d in shot.drones]
        if drone_name not in names:
            raise KeyError(f"unknown drone {drone_name!r} (shot has {', '.join(names)})")
        return cls(drone=shot.drones[names.index(drone_name)], others=tuple(n for n in names if n != drone_name),
                   subjects=tuple(s.name for s in shot.subjects), obstacles=tuple(shot.obstacles),
                   horizon=int(shot.horizon), dt=float(shot.dt), camera=shot.camera, vehicle=shot.vehicle,
                   weights=shot.weights, solver=shot.solver, mutual_visibility=bool(shot.options.mutual_visibility))


class Planner:
    """The MPCC of one drone of a shot (paper Eq. 8, with Eq. 9 and 10 against the other drones).

    ``compiler``: turns the QP model into compiled code (``agent.codegen``); without one the
    planner evaluates CasADi's functions itself (no I/O in the planner: compiling and caching are
    its caller's). ``solver``: a solver to share (planners of one shape can share one).
    """

    @classmethod
    def for_shot(cls, shot: Any, drone_name: str, **kwargs: Any) -> Planner:
        """The planner of `drone_name` in a whole shot (its :class:`PlannerConfig` picked out of it)."""
        return cls(PlannerConfig.from_shot(shot, drone_name), **kwargs)

    def __init__(self, config: PlannerConfig, *, solver_kind: str = "rti", solver: RtiSolver | IpoptSolver | None = None,
                 compiler: Callable[..., Any] | None = None) -> None:
        self.config = config
        self.drone = config.drone
        self.name = config.drone.name
        self.others = list(config.others)
        self.subject_names = list(config.subjects)
        self.shape = config.shape
        self.layout = problem.stage_layout(self.shape)
        self._stages = np.arange(config.horizon + 1)
        settings = config.solver
        if solver is None:
            kwargs: dict[str, Any] = {}
            if solver_kind == "rti":
                kwargs = dict(compiler=compiler if settings.compiled else None, qp_iter_max=settings.qp_iter_max,
                              qp_tol=settings.qp_tol)
            solver = get_solver(self.shape, solver_kind, **kwargs)
        self.solver = solver
        self.N = config.horizon
        self.dt = config.dt
        self.intrinsics = camera.intrinsics_of(config.camera)
        self.lbx, self.ubx = model.state_bounds(config.vehicle)
        self.lbu, self.ubu = model.input_bounds(config.vehicle)
        self._lbu_tol, self._ubu_tol = (self.lbu - 1e-6).tolist(), (self.ubu + 1e-6).tolist()   # a solve's first input
        self.rail = Rail(self.drone.rail, closed=self.drone.closed)
        self.rail_version = 0
        self.edits = 0  # counts the operator's edits (rail, framing, land): a prepared step older than one is redone
        self.framing: dict[str, FramingGoal] = {
            f.subject: FramingGoal((float(f.screen[0]), float(f.screen[1])), f.distance, f.weight) for f in self.drone.framing
        }
        self.landing = False
        self.descending = False   # landing, and still planning: down a vertical rail, still clear of everything
        self.failures = 0
        self.solves = 0
        self.recovered = 0   # failed solves that a recovery solve (no trust region; at the speed limit, that limit
        # lifted within the attitude lag) saved
        self.qp_not_converged = 0
        self.prev: Plan | None = None
        self.u_applied = np.zeros(model.NU)   # the first input of the newest plan: what the drone flies now
        self._w: np.ndarray | None = None
        self._globals = self._global_params()
        self._nw_stage = NXA + self.shape.nua
        # the turn-rate inputs of every stage (indices into w) and the trust region's largest step of each
        turns = (model.U_YAW_RATE, model.U_TILT_RATE, model.U_PAN_RATE)
        self._rate_idx = np.array([k * self._nw_stage + NXA + i for k in range(self.N) for i in turns])
        self._rate_step = RATE_STEP_FRACTION * np.tile(self.ubu[list(turns)], self.N)
        self._stage_cost = dynamics.NumericCall(problem.stage_cost_function(self.shape))
        self.passing = PassingRule()
        self._clear_gate: dict[tuple[str, str], float] = {}   # (other drone, "theirs" | "mine") -> [0, 1]
        self._progress: deque[tuple[float, float]] = deque()   # (t, theta) of recent plans: is the move held up?
        self._progress_rail: int | None = None   # the rail version those thetas are on
        self._move_gate = 1.0   # [0, 1]: the will to keep pictures clear, given the move (see STALL_WINDOW_S)
        self._bounds_for: int | None = None   # rail version the cached bounds were built for
        self._bounds_template: tuple = ()
        self._last_stage0: np.ndarray | None = None
        # what the agent's estimator measured (set before each prepare): the disturbance the model carries over
        # the horizon, and the margins for this drone's tracking error and for each subject's prediction error
        self.disturbance = np.zeros(model.NDIST)
        self.margin_m = 0.0
        self.stage_margins: np.ndarray | None = None   # per stage (N+1): the tube against actors and obstacles
        self.subject_margins: dict[str, float] = {}
        self._inflation: np.ndarray | None = None   # per collision row: its keep-out with the margins / without
        self._candidates: tuple | None = None   # (theta, rail version, places to clear a picture from) of this tick
        # the parameters' columns by subject, obstacle and other drone (looked up once, not by name each tick)
        L = self.layout
        self._subject_cols = [self._fields(f"subject{i}") for i in range(len(self.subject_names))]
        self._obstacle_radii_cols = np.array([np.arange(L[f"obstacle{i}.radii"].start, L[f"obstacle{i}.radii"].stop)
                                              for i in range(len(config.obstacles))], dtype=int).reshape(-1)
        self._obstacle_radii = np.array([np.asarray(ob.radii, dtype=float) for ob in config.obstacles]).reshape(-1)
        self._template: np.ndarray | None = None   # the stage parameters that change only with an edit ...
        self._template_key: tuple | None = None     # ... (edits, which subjects are seen) they were built for
        self._tan_half_fov = camera.half_fov_tans(self.intrinsics)
        # the solver's parameter vector, built in place: the globals, then the stage parameters (N+1, L.size) as a view
        self._p = np.zeros(self.shape.n_params)
        self._P = self._p[GLOBAL.size:].reshape(self.N + 1, L.size)
        # views of it: the rail's expansion (s0, s1, s2, theta_bar), and each other drone's columns (stage, drone, field)
        assert [L[f].start for f in ("rail.s0", "rail.s1", "rail.s2", "rail.theta_bar")] == [0, 3, 6, 9]
        self._rail_block = self._P[:, 0:10]
        first = L["neighbour0.pos"].start if self.others else L.size
        assert all(L[f"neighbour{j}.{f}"].start == first + _NB_FIELDS * j + k
                   for j in range(len(self.others)) for f, k in _NB_OFFSETS.items())
        self._neighbour_block = self._P[:, first:first + _NB_FIELDS * len(self.others)].reshape(
            self.N + 1, len(self.others), _NB_FIELDS)
        self._stage_indices: dict[tuple[int, int], np.ndarray] = {}
        self._others_buf = np.zeros((len(self.others), self.N + 1, model.NX))   # the others' plans at my stages

    def _fields(self, prefix: str) -> dict[str, slice]:
        """The columns of one subject's or other drone's fields in the stage parameters, by field (``pos``, ...)."""
        return {name.split(".", 1)[1]: self.layout[name] for name in self.layout.names
                if name.startswith(prefix + ".")}

    # ----- operator edits -------------------------------------------------------------
    def set_rail(self, points: Sequence[Sequence[float]], closed: bool = False) -> None:
        """Replace the rail while flying; the warm start's progress is re-projected onto the new rail."""
        rail = Rail(points, closed=closed)
        self.rail = rail
        self.rail_version += 1
        self.edits += 1
        if self._w is not None:
            W = self._stage_view(self._w)
            p = W["x"][:, model.PX:model.PZ + 1]
            guess = None
            for k in range(self.N + 1):
                if guess is None:
                    guess = rail.project_start(p[k])
                else:
                    guess = rail.unwrap_near(rail.project(p[k], rail.clamp(guess), 1.0), guess)
                W["x"][k, THETA] = guess
            if self.prev is not None:
                self.prev.theta = W["x"][:, THETA].copy()

    def set_framing(self, subject: str, screen: tuple[float, float] | None = None, distance_m: float | None = None,
                    weight: float | None = None) -> None:
        """Change (or add) the framing goal of one subject; None keeps the current value."""
        if subject not in self.subject_names:
            raise KeyError(f"unknown subject {subject!r}")
        cur = self.framing.get(subject, FramingGoal((0.5, 0.5), 4.0, 0.0 if weight is None else weight))
        self.framing[subject] = FramingGoal(
            (screen[0], screen[1]) if screen is not None else cur.screen,
            float(distance_m) if distance_m is not None else cur.distance_m,
            float(weight) if weight is not None else (cur.weight if subject in self.framing else 1.0),
        )
        self.edits += 1

    def land(self) -> None:
        """Land: from the next step the drone descends a vertical rail, still avoiding actors, obstacles and the
        other drones (a drone landing in a crowded crossing must not drop through the others), framing nothing;
        near its lowest flying height it goes straight down."""
        self.landing = True
        self.edits += 1

    # ----- parameters -----------------------------------------------------------------
    def _global_params(self, descent: bool = False) -> np.ndarray:
        sw, veh = self.config.weights, self.config.vehicle
        g = np.zeros(GLOBAL.size)

        def put(name, value):
            g[GLOBAL[name]] = value

        put("w_lag", sw.lag)
        put("w_contour", sw.contour)
        put("contour_tol_m", sw.contour_tolerance)
        put("w_contour_out", sw.contour_outside)
        put("w_image", 0.0 if descent else sw.image)
        put("w_distance", 0.0 if descent else sw.distance)
        speed = self.descent_mps if descent else self.drone.speed
        if speed > 0:
            # the director's speed, held in proportion: stopping costs the same at any speed
            put("w_theta_dot", sw.progress / (speed * speed))
        else:
            put("w_theta_dot", FREE_PROGRESS_WEIGHT)
        put("theta_dot_ref", speed)
        put("w_terminal", sw.terminal)
        put("w_in", sw.input)
        put("w_du", sw.input_rate)
        put("w_slack_lin", sw.slack_linear)
        put("w_slack_quad", sw.slack_quadratic)
        put("w_vis", sw.visibility if self.config.mutual_visibility and not descent else 0.0)
        put("margin", sw.margin)
        tx, ty = camera.half_fov_tans(self.intrinsics)
        put("tan_half_fov_x", tx)
        put("tan_half_fov_y", ty)
        put("mp", model.model_params(veh))
        put("dt", self.config.dt)
        put("keep_right_m", KEEP_RIGHT_M)
        put("radius_m", self.drone.radius)
        put("max_speed", veh.max_speed)
        put("max_tilt", veh.max_tilt)
        return g

    def _stage_params(self, x_guess: np.ndarray, subjects: list[SubjectPrediction],
                      neighbours: dict[str, Neighbour], t: float) -> np.ndarray:
        return self._with_neighbours(self._own_params(x_guess, subjects), x_guess, neighbours, t)

    def _own_params(self, x_guess: np.ndarray, subjects: list[SubjectPrediction]) -> _OwnParams:
        """Every stage parameter that does not depend on the other drones' plans."""
        L = self.layout
        by_name = {s.name: s for s in subjects}
        seen = tuple(name in by_name for name in self.subject_names)
        P = self._own_template(seen).copy()
        theta_bar = x_guess[:, THETA]
        s0, s1, s2 = self.rail.expansion(theta_bar)
        P[:, L["rail.p_bar"]] = x_guess[:, model.PX:model.PZ + 1]
        np.add(x_guess[:, model.YAW], x_guess[:, model.PAN], out=P[:, L.index("rail.heading_bar")])
        P[:, L.index("rail.yaw_bar")] = x_guess[:, model.YAW]
        P[:, L.index("rail.tilt_bar")] = x_guess[:, model.TILT]
        tube = self._tube()[:, None]
        for i, name in enumerate(self.subject_names):
            pred = by_name.get(name)
            if pred is not None:
                cols = self._subject_cols[i]
                P[:, cols["pos"]] = pred.positions[: self.N + 1]
                m = self.subject_margins.get(name, 0.0)
                P[:, cols["radii"]] = np.asarray(pred.radii, dtype=float)[None, :] + m + tube
        if self.config.obstacles:
            P[:, self._obstacle_radii_cols] = self._obstacle_radii[None, :] + tube
        tangent = s1 / np.maximum(row_norms(s1), 1e-9)
        return _OwnParams(P, s0, s1, s2, theta_bar, tangent)

    def _tube(self) -> np.ndarray:
        """The margin for this drone's tracking error at each stage (N+1,) against actors and obstacles: the measured
        tube where there is one (:class:`agent.delay.StageErrors`), never under the near stages' margin; else that
        margin at every stage. Not against other drones: their rows keep both drones' near margins, as each plans
        again against the other every tick (a tube there, grown from one drone's plans changing as the other's do,
        held a four-camera crossing on the planner's own twin off its picture, 17 -> 142 px)."""
        tube = self.stage_margins
        if tube is None or tube.shape != (self.N + 1,) or not np.isfinite(tube).all():
            return np.full(self.N + 1, self.margin_m)
        return np.maximum(tube, self.margin_m)

    @property
    def horizon_margin_m(self) -> float:
        """The tube's end: the margin of the plan's last stage against actors and obstacles (:meth:`_tube`)."""
        return float(self._tube()[-1])

    def _own_template(self, seen: tuple[bool, ...]) -> np.ndarray:
        """The stage parameters that change only with an edit or with which subjects are seen (framing, obstacles'
        centres, the switches), built once for each; :meth:`_own_params` fills in the rest each tick."""
        key = (self.edits, seen)
        if self._template_key != key:
            L, N = self.layout, self.N
            P = np.zeros((N + 1, L.size))
            P[:, L["rail.vis_along"]] = 0.0 if self.drone.speed > 0 else 1.0
            P[1:, L["speed_row"]] = 1.0
            for i, name in enumerate(self.subject_names):
                if seen[i]:
                    P[:, L[f"subject{i}.active"]] = 1.0
                else:  # not seen yet: no constraint, no framing
                    P[:, L[f"subject{i}.radii"]] = 1.0
                goal = self.framing.get(name)
                if goal is not None and seen[i] and goal.weight > 0:
                    P[:, L[f"framing{i}.ray"]] = camera.desired_ray(goal.screen, self.intrinsics)
                    P[:, L[f"framing{i}.distance"]] = goal.distance_m
                    P[:, L[f"framing{i}.weight"]] = goal.weight
                else:
                    P[:, L[f"framing{i}.ray"]] = (0.0, 0.0, 1.0)
                    P[:, L[f"framing{i}.distance"]] = 1.0
            for i, ob in enumerate(self.config.obstacles):
                P[:, L[f"obstacle{i}.center"]] = ob.center
                P[:, L[f"obstacle{i}.active"]] = 1.0
            self._template, self._template_key = P, key
        template = self._template
        assert template is not None   # built with its key above
        return template

    def _with_neighbours(self, own: _OwnParams, x_guess: np.ndarray, neighbours: dict[str, Neighbour],
                         t: float) -> np.ndarray:
        """The whole stage parameter matrix: `own` plus the other drones' plans, the passing offsets and detours (written
        in place: the stages of the solver's parameter vector)."""
        P = self._P
        P[:] = own.P
        s0 = own.s0
        N = self.N
        block = self._neighbour_block   # (stage, other drone, field): the others' columns in the layout's order
        radii: list[float] = []          # per other drone: its radius in my rows, and the pair's tracking margins
        pair_margins: list[float] = []
        present: list[tuple[int, str, Neighbour, float]] = []   # (index, name, neighbour, radius in my rows)
        others = self._others_buf
        v_mine = x_guess[0, model.VX:model.VY + 1]
        for j, name in enumerate(self.others):
            nb = neighbours.get(name)
            if nb is None:
                block[:, j, _NB_POS] = (1e3 * (j + 1), 1e3, 1e3)
                block[:, j, _NB_RADIUS] = 0.1
                radii.append(0.1)
                pair_margins.append(0.0)
                continue
            plan = nb.plan
            states = plan.states
            exact = (t - plan.t0) / self.dt
            offset = int(round(exact))
            other = others[len(present)]   # its plan at my stages' times
            if offset == 0 and len(states) == N + 1:
                other[:] = states
            else:
                np.take(states, self._stage_index(offset, len(states)), axis=0, out=other)
            radius_j = plan.radius_m * (1.0 if nb.reciprocal else 1.0 + UNYIELDING_MARGIN)
            # both drones' tracking margins, and the relative speed over what rounding the plans' times leaves
            dv = v_mine - other[0, model.VX:model.VY + 1]
            v_rel = np.hypot(dv[0], dv[1])
            pm = self.margin_m + plan.margin_m
            pair_margins.append(pm)
            radius_j += pm + v_rel * abs(exact - offset) * self.dt
            radius_j = float(radius_j)
            radii.append(radius_j)
            present.append((j, name, nb, radius_j))
        passing: list[np.ndarray] = []
        if present:
            M = len(present)
            at = [j for j, _, _, _ in present] if M < len(self.others) else slice(None)
            planned = others[:M]
            Q = block[:, at]   # a copy where some are missing: written back below
            Q[:, :, _NB_POS] = planned[:, :, model.PX:model.PZ + 1].transpose(1, 0, 2)
            np.add(planned[:, :, model.YAW].T, planned[:, :, model.PAN].T, out=Q[:, :, _NB_HEADING])
            Q[:, :, _NB_TILT] = planned[:, :, model.TILT].T
            Q[:, :, _NB_RADIUS] = [r for _, _, _, r in present]
            Q[:, :, _NB_COLLIDE] = [1.0 if nb.collide else 0.0 for _, _, nb, _ in present]
            colliding = [k for k, (_, _, nb, _) in enumerate(present) if nb.collide]
            passes: dict[int, tuple[np.ndarray, float, np.ndarray]] = {}
            if colliding:
                margin = 1 + self.config.weights.margin
                found = self.passing.offsets_of(
                    [present[k][1] for k in colliding], x_guess, planned if len(colliding) == M else planned[colliding],
                    [(self.drone.radius + present[k][3]) * margin for k in colliding],
                    [0.5 if present[k][2].reciprocal else 1.0 for k in colliding],
                    [present[k][2].plan.passes.get(self.name) if present[k][1] < self.name else None
                     for k in colliding], own.tangent)
                passes = dict(zip(colliding, found))
            gate = self._move_gate
            for k, (_, name, nb, _) in enumerate(present):
                engaged = None
                if k in passes:
                    pass_offset, sense, engaged = passes[k]
                    if sense:   # a pass not engaged adds nothing (its offset is zero) ...
                        passing.append(pass_offset)
                    else:       # ... nor takes anything from the visibility terms (its engagement is zero)
                        engaged = None
                    Q[:, k, _NB_SENSE] = sense
                if nb.visibility:
                    # two drones passing each other: getting through comes first, they may see each other meanwhile
                    theirs, mine = self._clearability(name, x_guess, planned[k], nb.plan.radius_m, not nb.reciprocal)
                    free = gate if engaged is None else (1.0 - engaged) * gate
                    Q[:, k, _NB_VIS_THEIRS] = free * theirs
                    Q[:, k, _NB_VIS_MINE] = 0.0 if nb.reciprocal else free * mine
            if M < len(self.others):
                block[:, at] = Q
        s0 = s0 + PassingRule.combine(passing)
        clearance = (1 + self.config.weights.margin) * DETOUR_CLEARANCE
        tangent = own.tangent
        # a drone rounding an obstacle or an actor on its rail still keeps out of the pictures (a camera it holds back
        # there lets go of them by the held-up watch, _watch_progress)
        for cols in self._subject_cols:
            if P[0, cols["active"]][0] > 0:
                s0 = detour(s0, tangent, P[:, cols["pos"]], P[0, cols["radii"]], clearance)
        for ob in self.config.obstacles:
            s0 = detour(s0, tangent, np.broadcast_to(np.asarray(ob.center, dtype=float), s0.shape),
                        np.asarray(ob.radii, dtype=float) + self.margin_m, clearance)
        self._inflation = self._row_inflation(P, radii, pair_margins)
        rail = self._rail_block   # s0, s1, s2, theta_bar: the layout's first columns
        rail[:, 0:3] = s0
        rail[:, 3:6] = own.s1
        rail[:, 6:9] = own.s2
        rail[:, 9] = own.theta_bar
        return P

    def _stage_index(self, offset: int, n: int) -> np.ndarray:
        """The rows of a plan of n stages at my stages' times, its t0 `offset` ticks before mine (clipped to it)."""
        key = (offset, n)
        idx = self._stage_indices.get(key)
        if idx is None:
            if len(self._stage_indices) > 64:   # plans of many ages (a stalled neighbour's): not kept for ever
                self._stage_indices.clear()
            idx = self._stage_indices[key] = np.minimum(np.maximum(self._stages + offset, 0), n - 1)
        return idx

    def _row_inflation(self, P: np.ndarray, radii: Sequence[float], pair_margins: Sequence[float]) -> np.ndarray:
        """Per near stage and collision row (subjects, obstacles, neighbours), (NEAR_STAGES, rows): how much the
        measured margins enlarge its keep-out there (the smallest ratio of the radius with them to the radius without,
        over the axes; the tube's for actors and obstacles); `radii`: the other drones' radii in my rows, with both
        drones' near margins, `pair_margins`."""
        tube = self._tube()[:NEAR_STAGES]
        cols = []
        for i, name in enumerate(self.subject_names):
            R = P[:NEAR_STAGES, self._subject_cols[i]["radii"]]
            m = (tube + self.subject_margins.get(name, 0.0))[:, None]
            cols.append((R / np.maximum(R - m, 1e-3)).min(axis=1))
        if self.config.obstacles:
            r = np.maximum(self._obstacle_radii.reshape(-1, 3), 1e-3)
            cols.extend(((r[None, :, :] + tube[:, None, None]) / r[None, :, :]).min(axis=2).T)
        if radii:
            r_pair = self.drone.radius + np.asarray(radii, dtype=float)
            ratio = r_pair / np.maximum(r_pair - np.asarray(pair_margins, dtype=float), 1e-3)
            cols.extend(np.broadcast_to(ratio, (NEAR_STAGES, len(ratio))).T)
        if not cols:
            return np.ones((NEAR_STAGES, 0))
        return np.stack(cols, axis=1)

    def _true_slack(self, slack: np.ndarray) -> np.ndarray:
        """The slack each row would need against the shot's own keep-out (without the measured margins): a row
        ``(d / R)^2 - 1 + s >= 0`` at ``d^2 = R^2 (1 - s)`` is ``max(0, 1 - (1 - s) (R / r)^2)`` against radius r."""
        q = self._inflation
        if q is None or q.ndim != 2 or q.shape[1] != slack.shape[1] or q.shape[0] < slack.shape[0]:
            return slack
        return np.maximum(0.0, 1.0 - (1.0 - slack) * q[:slack.shape[0]] ** 2)

    def _clear_candidates(self, theta: float) -> np.ndarray:
        """Where this drone could be to clear a picture: along its rail within reach of theta, across it to the edge of
        the contour band (where the eval's judge looks too: a place 0.76 m out said "cannot" where 0.8 m was out of the
        picture, and the camera gave up and dropped back into it)."""
        reach = CLEAR_REACH_TIMED_M if self.drone.speed > 0 else CLEAR_REACH_FREE_M
        return self.rail.around(theta, reach, self.config.weights.contour_tolerance)

    @property
    def move_gate(self) -> float:
        """[0, 1]: how much of the visibility term this drone's move leaves it (0 while it is held up)."""
        return self._move_gate

    def _watch_progress(self, t: float, p: np.ndarray, theta_plan: float, first: bool) -> None:
        """Follow this drone's progress along a rail with a speed; the visibility term's gates are eased to 0
        while it is held up (less than STALL_FRACTION of its speed over STALL_WINDOW_S, short of an open rail's
        end), back to 1 once it moves: keeping another camera's picture clear never stalls the move. A rail without
        a speed has no move to hold up (its gate stays 1); a tick prepared again (an edit between prepare and
        finish) is not watched twice."""
        speed = self.drone.speed
        if speed <= 0:
            return
        same_rail = bool(self._progress) and self._progress_rail == self.rail_version
        if same_rail and t <= self._progress[-1][0]:
            return
        if first or not same_rail:
            self._progress.clear()
            self._progress_rail = self.rail_version
            theta = self.rail.locate(p, self.rail.clamp(theta_plan), PROGRESS_WINDOW_M)
        else:   # where the drone is along its rail (the plan's theta runs on ahead of a drone held up)
            theta = self.rail.unwrap_near(self.rail.locate(p, self.rail.clamp(self._progress[-1][1]),
                                                           PROGRESS_WINDOW_M), self._progress[-1][1])
        self._progress.append((t, theta))
        while len(self._progress) > 1 and self._progress[1][0] <= t - STALL_WINDOW_S:
            self._progress.popleft()
        t_a, theta_a = self._progress[0]
        at_end = not self.rail.closed and theta >= self.rail.length_m - STALL_END_M
        slow = t - t_a >= STALL_WINDOW_S - 1e-9 and theta - theta_a < STALL_FRACTION * speed * (t - t_a)
        held = not self.descending and not at_end and slow
        self._move_gate += CLEAR_GATE_RATE * ((0.0 if held else 1.0) - self._move_gate)

    def _clear_gate_for(self, name: str, which: str, clearable: bool) -> float:
        """The will to clear another drone's picture (or it out of mine), eased towards whether it can be done."""
        key = (name, which)
        gate = self._clear_gate.get(key, 1.0)
        gate += CLEAR_GATE_RATE * ((1.0 if clearable else 0.0) - gate)
        self._clear_gate[key] = gate
        return gate

    def _clearability(self, name: str, x_guess: np.ndarray, other: np.ndarray, other_radius: float,
                      mine: bool) -> tuple[float, float]:
        """(gate for "I am in its picture", gate for "it is in mine"): 1 while the picture can be cleared within this
        drone's reach (a place within reach, at the horizon's end, out of the picture), easing to 0 where it cannot:
        a camera that cannot get out of a picture keeps to its framing instead of straining against a rail's end."""
        tx, ty = self._tan_half_fov
        theta = float(x_guess[-1, THETA])
        if self._candidates is None or self._candidates[:2] != (theta, self.rail_version):
            self._candidates = (theta, self.rail_version, self._clear_candidates(theta))   # the same for every drone
        cand = self._candidates[2]
        pj = other[-1, model.PX:model.PZ + 1]
        heading_j, tilt_j = other[-1, model.YAW] + other[-1, model.PAN], other[-1, model.TILT]
        seen = camera.all_in_pyramid(pj, heading_j, tilt_j, cand, self.drone.radius, tx, ty)
        theirs = self._clear_gate_for(name, "theirs", not seen)
        gate_mine = 1.0
        if mine:
            heading, tilt = x_guess[-1, model.YAW] + x_guess[-1, model.PAN], x_guess[-1, model.TILT]
            sees = camera.all_in_pyramid(cand, heading, tilt, pj, other_radius, tx, ty)   # from each place in turn
            gate_mine = self._clear_gate_for(name, "mine", not sees)
        return theirs, gate_mine

    # ----- decision-vector layout -----------------------------------------------------
    def _stage_view(self, w: np.ndarray) -> dict:
        N, ns = self.N, self._nw_stage
        return {"x": self._states(w), "u": w[: N * ns].reshape(N, ns)[:, NXA:]}

    def _states(self, w: np.ndarray) -> np.ndarray:
        """The (N+1, NXA) states of `w` (a new array)."""
        return self._stages_of(w).copy()

    def _stages_of(self, w: np.ndarray) -> np.ndarray:
        """The (N+1, NXA) states of `w`, a view of it (of a contiguous copy if it is not): ``_nw_stage`` apart."""
        w = np.ascontiguousarray(w, dtype=np.float64)
        return np.ndarray((self.N + 1, NXA), dtype=np.float64, buffer=w, strides=(self._nw_stage * w.itemsize,
                                                                                    w.itemsize))

    def _pack(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        N = self.N
        return np.concatenate([np.hstack([x[:N], u]).reshape(-1), x[N]])

    def _bounds(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lbw, ubw, lbg, ubg) for this tick: the box and row bounds, with stage 0 fixed to x0.

        Everything but x0 depends only on the limits and the rail (its length, whether it is
        closed), so it is built once per rail and copied each tick.
        """
        if self._bounds_for != self.rail_version:
            N, nc = self.N, self.shape.n_constraints
            if self.rail.closed:
                theta_lb, theta_ub = -np.inf, np.inf
            else:
                theta_lb, theta_ub = 0.0, self.rail.length_m
            lx = np.concatenate([self.lbx, [theta_lb], self.lbu])
            ux = np.concatenate([self.ubx, [theta_ub], self.ubu])
            vmax = self.config.vehicle.max_speed
            lu = np.concatenate([self.lbu, [-vmax], np.zeros(nc)])
            uu = np.concatenate([self.ubu, [vmax], np.full(nc, np.inf)])
            lbw = self._pack(np.tile(lx, (N + 1, 1)), np.tile(lu, (N, 1)))
            ubw = self._pack(np.tile(ux, (N + 1, 1)), np.tile(uu, (N, 1)))
            # per stage: NXA dynamics rows (= 0), nc collision rows (>= 0), the speed row (<= 0), the tilt rows (in [-1, 1])
            tilt = len(problem.TILT_DIRECTIONS)
            lbg = np.tile(np.concatenate([np.zeros(NXA), np.zeros(nc), [-np.inf], np.full(tilt, -1.0)]), N)
            ubg = np.tile(np.concatenate([np.zeros(NXA), np.full(nc, np.inf), [0.0], np.ones(tilt)]), N)
            for a in (lbg, ubg):   # shared by every tick's bounds (read, never written)
                a.flags.writeable = False
            self._bounds_template = (lbw, ubw, lbg, ubg)
            self._bounds_for = self.rail_version
        lbw, ubw, lbg, ubg = self._bounds_template
        lbw, ubw = lbw.copy(), ubw.copy()
        lbw[:NXA] = x0
        ubw[:NXA] = x0
        return lbw, ubw, lbg, ubg

    # ----- planning ---------------------------------------------------------------------
    def _initial_guess(self, x0: np.ndarray) -> np.ndarray:
        N = self.N
        x = np.tile(x0, (N + 1, 1))
        u = np.zeros((N, self.shape.nua))
        return self._pack(x, u)

    def _shifted(self, w: np.ndarray, k: int = 1) -> np.ndarray:
        """The plan `w` moved on by `k` ticks (0 <= k <= N), its last stage repeated (a new array)."""
        N, ns = self.N, self._nw_stage
        body, last = w[:N * ns].reshape(N, ns), w[N * ns:]
        out = np.empty_like(w)
        moved = out[:N * ns].reshape(N, ns)
        moved[:N - k] = body[k:]
        moved[N - k:, :NXA] = last           # the last state ...
        moved[N - k:, NXA:] = body[-1, NXA:]  # ... and the last input, repeated
        out[N * ns:] = last
        return out

    def _measured(self, x_meas: ArrayLike) -> np.ndarray:
        x = np.array(x_meas, dtype=float).reshape(model.NX)
        if self.prev is not None:  # unwrap yaw onto the plan's branch
            ref = self.prev.states[min(1, len(self.prev.states) - 1), model.YAW]
            x[model.YAW] = ref + (x[model.YAW] - ref + np.pi) % (2 * np.pi) - np.pi
        return np.clip(x, self.lbx, self.ubx)

    def plan(self, t: float, x_meas: ArrayLike, subjects: list[SubjectPrediction],
             neighbours: dict[str, Neighbour] | None = None) -> Plan:
        """Plan from time t and measured state x_meas; returns a plan whose first input is safe to apply."""
        return self.finish(self.prepare(t, x_meas, subjects), neighbours)

    def prepare(self, t: float, x_meas: ArrayLike, subjects: list[SubjectPrediction]) -> Prepared:
        """The part of :meth:`plan` that does not need the other drones' plans (done while they plan).

        ``finish(prepare(...), neighbours)`` is exactly ``plan(...)``; a prepared step is stale
        once the rail, the framing or landing change (``edits``): :meth:`finish` then redoes it.
        """
        x_m = self._measured(x_meas)
        prep = Prepared(t=t, x_m=x_m, subjects=subjects, edits=self.edits)
        if not np.isfinite(x_m).all():
            prep.early = "bad-measurement"
            return prep
        if self.landing:
            if x_m[model.PZ] <= self.lbx[model.PZ] + TOUCHDOWN_M:
                prep.early = "landing"
                return prep
            if not self.descending:   # the descent's rail: straight down from here
                p = x_m[model.PX:model.PZ + 1]
                self.set_rail([tuple(p), (p[0], p[1], self.lbx[model.PZ])])
                self.descending = True
                self._globals = self._global_params(descent=True)
                prep.edits = self.edits
        # a cold start, or a warm start gone stale (no plan for a while: failed solves, or turns
        # skipped in real time): start from hover; a plan a few ticks old is moved on by as many
        k = 1 if self.prev is None else max(1, int(round((t - self.prev.t0) / self.dt)))
        first = self._w is None or self.prev is None or k > MAX_WARM_SHIFT
        self._globals[GLOBAL["disturbance"]] = self.disturbance
        u_prev = np.clip(self.u_applied, self.lbu, self.ubu)
        if first:
            w0 = self._initial_guess(np.concatenate([x_m, [0.0], u_prev]))
        else:
            assert self._w is not None   # not first: a warm start
            w0 = self._shifted(self._w, k)
        p_m = x_m[model.PX:model.PZ + 1]
        if first:
            if self.prev is not None:  # back from a gap: take the rail up near where the drone was on it
                theta0 = self.rail.unwrap_near(self.rail.project(p_m, self.rail.clamp(self.prev.theta[0]), 3.0),
                                               self.prev.theta[0])
            else:
                theta0 = self.rail.project_start(p_m)
            w0[THETA:self.N * self._nw_stage:self._nw_stage] = theta0   # every stage's theta (w is stage by stage)
            w0[self.N * self._nw_stage + THETA] = theta0
        else:
            assert self.prev is not None   # not first: a previous plan
            theta0 = float(self.prev.theta[min(k, len(self.prev.theta) - 1)])
            if not self.rail.closed and not 0.0 < theta0 < self.rail.length_m:   # (inside, clipping keeps it)
                theta0 = float(np.clip(theta0, 0, self.rail.length_m))
        self._watch_progress(t, p_m, theta0, first)
        x0a = np.concatenate([x_m, [theta0], u_prev])
        w0[:NXA] = x0a   # stage 0's state
        prep.bounds = self._bounds(x0a)
        prep.w = np.clip(w0, prep.bounds[0], prep.bounds[1], out=w0)
        prep.first = first
        prep.x = self._stages_of(prep.w)   # a view (w is not written once prepared): read-only
        prep.x.flags.writeable = False
        prep.own = self._own_params(prep.x, subjects)
        return prep

    def finish(self, prep: Prepared, neighbours: dict[str, Neighbour] | None = None) -> Plan:
        """The rest of :meth:`plan`: the other drones' plans into the parameters, the solve and its checks."""
        neighbours = neighbours or {}
        if prep.edits != self.edits:  # the operator changed the shot since: prepare again
            prep = self.prepare(prep.t, prep.x_m, prep.subjects)
        t, x_m = prep.t, prep.x_m
        if prep.early == "bad-measurement":
            return self._fallback(t, x_m, "bad-measurement")
        if prep.early == "landing":
            return self._landing_plan(t, x_m)
        res, total_s = self._solve(prep, neighbours)
        if not (res.ok and res.qp_converged):
            # once more with the turn rates free of the trust region (a camera held at its pan or tilt stop may
            # need a rate the region excludes) and, at the speed limit, that limit lifted within the attitude lag
            relax = self._relax_stages(x_m) if self._near_speed_limit(x_m) else 0
            again, spent = self._solve(prep, neighbours, relax_stages=relax, trust_region=False)
            total_s += spent
            if again.ok and again.qp_converged:
                self.recovered += 1
                res = again
        self.solves += 1
        if not res.qp_converged:
            self.qp_not_converged += 1
        N, ns = self.N, self._nw_stage
        body = res.w[:N * ns].reshape(N, ns)
        u0 = body[0, NXA:NXA + model.NU]
        u0_list = u0.tolist()   # the limits compared in floats (six numbers)
        in_bounds = all(map(operator.ge, u0_list, self._lbu_tol)) and all(map(operator.le, u0_list, self._ubu_tol))
        good = res.ok and res.qp_converged and in_bounds and bool(np.isfinite(res.w).all())
        if not good and self.descending:
            self.failures += 1   # a landing that cannot be planned goes straight down
            plan = self._landing_plan(t, x_m)
            plan.qp_converged = bool(res.qp_converged)   # the record says the QP failed, as a fallback's does
            plan.failed = True
            return plan
        if not good:
            why = res.status if res.ok else f"{res.status}"
            if res.ok and res.qp_converged and not in_bounds:
                why = "input-out-of-bounds"
            log.warning("%s: solve failed at t=%.2f (%s); falling back", self.name, t, why)
            plan = self._fallback(t, x_m, why, total_s)
            plan.qp_converged = bool(res.qp_converged)
            plan.out_of_bounds = why == "input-out-of-bounds"
            return plan
        nc = self.shape.n_constraints
        slack = body[:, NXA + NU_BASE:NXA + NU_BASE + nc]
        x = self._stages_of(res.w)
        plan = Plan(self.name, t, x[:, :model.NX].copy(), body[:, NXA:NXA + model.NU].copy(), x[:, THETA].copy(),
                    self.drone.radius, "landing" if self.descending else "ok", float(slack.max()) if nc else 0.0,
                    total_s * 1e3,
                    u0_commanded=np.array(u0, dtype=float), qp_converged=True,
                    slack_near=float(self._true_slack(slack[:NEAR_STAGES]).max()) if nc else 0.0,
                    margin_m=self.margin_m, horizon_margin_m=self.horizon_margin_m,
                    passes={k: v for k, v in self.passing.sense.items() if v})
        plan.inputs[0] = np.clip(plan.inputs[0], self.lbu, self.ubu)
        self._w = res.w
        self.prev = plan
        self.u_applied = plan.inputs[0].copy()
        return plan

    def _solve(self, prep: Prepared, neighbours: dict[str, Neighbour], relax_stages: int = 0,
               trust_region: bool = True) -> tuple[SolveResult, float]:
        """The QP iterations of one tick (several warm-up ones on a first plan); ``relax_stages``: the speed
        limit lifted on stages 1..relax_stages, ``trust_region=False``: the turn rates free of the trust region
        (a recovery solve). Returns the last result and the time spent."""
        assert prep.bounds is not None and prep.w is not None   # prepared for a solve (not an early step)
        lbw, ubw, lbg, ubg = prep.bounds
        w = prep.w
        if relax_stages:  # the horizontal velocity of stages 1..relax_stages unbounded (w is stage by stage)
            ns = self._nw_stage
            at = [k * ns + i for k in range(1, relax_stages + 1) for i in (model.VX, model.VY)]
            lbw, ubw = lbw.copy(), ubw.copy()
            lbw[at], ubw[at] = -np.inf, np.inf
        own = prep.own
        total_s = 0.0
        res: SolveResult | None = None
        rates = self._rate_idx
        step = self._rate_step if trust_region else np.inf
        for _ in range(WARMUP_ITERATIONS if prep.first else 1):
            lbw_i, ubw_i = lbw.copy(), ubw.copy()
            w_rates = w[rates]
            lbw_i[rates] = np.maximum(lbw[rates], w_rates - step)
            ubw_i[rates] = np.minimum(ubw[rates], w_rates + step)
            x_guess = prep.x if w is prep.w and prep.x is not None else self._states(w)
            if own is None:
                own = self._own_params(x_guess, prep.subjects)
            P = self._with_neighbours(own, x_guess, neighbours, prep.t)
            own = None  # a further (warm-up) iteration starts from its own guess
            if relax_stages:
                P[1:relax_stages + 1, self.layout["speed_row"]] = 0.0
            self._p[:GLOBAL.size] = self._globals
            self._last_stage0 = P[0].copy()
            res = self.solver.solve(w, self._p, lbw_i, ubw_i, lbg, ubg)
            total_s += res.solve_s
            if not res.ok:
                break
            w = res.w
        assert res is not None   # at least one iteration
        return res, total_s

    def _near_speed_limit(self, x_m: np.ndarray) -> bool:
        return bool(np.hypot(x_m[model.VX], x_m[model.VY]) >= RECOVER_SPEED_FRACTION * self.config.vehicle.max_speed)

    def _lag_stages(self) -> int:
        """The stages within one attitude time constant: the drone cannot yet change its acceleration much."""
        v = self.config.vehicle
        return max(1, min(self.N - 1, int(np.ceil(max(v.tau_roll, v.tau_pitch) / self.dt))))

    def _relax_stages(self, x_m: np.ndarray) -> int:
        """The stages a recovery solve lifts the speed limit on: the attitude lag, and the time it takes to shed a
        speed above the limit braking at full tilt (a gust or a plant that is not the model can push a drone past it;
        measured 2.8 m/s on a 2 m/s limit on rotorpy in 2 m/s of wind)."""
        v = self.config.vehicle
        excess = max(0.0, float(np.hypot(x_m[model.VX], x_m[model.VY])) - v.max_speed)
        braking = model.GRAVITY * np.tan(v.max_tilt)
        return min(self.N - 1, self._lag_stages() + int(np.ceil(excess / braking / self.dt)))

    def stage_cost(self, x_true: ArrayLike, u_applied: ArrayLike) -> float:
        """The stage cost (no slack) of a true state and the input applied, under this tick's parameters.

        Summed over a shot, this is the closed-loop cost that compares solvers.
        """
        if self._last_stage0 is None:
            return 0.0
        theta = self.prev.theta[0] if self.prev is not None else 0.0
        u_prev = self.prev.inputs[0] if self.prev is not None else np.zeros(model.NU)
        xa = np.concatenate([np.asarray(x_true, dtype=float), [theta], u_prev])
        ua = np.zeros(self.shape.nua)
        ua[:model.NU] = u_applied
        ua[THETA_DOT] = self.prev.theta[1] - self.prev.theta[0] if self.prev is not None else 0.0
        ua[THETA_DOT] /= self.dt
        return float(self._stage_cost(xa, ua, self._globals, self._last_stage0)[0])

    def _fallback(self, t: float, x_m: np.ndarray, why: str, solve_s: float = 0.0) -> Plan:
        """The shifted previous plan when there is one, else hover; never NaN, never out of bounds."""
        self.failures += 1
        prev = self.prev
        N = self.N
        if prev is not None and len(prev.inputs) > 1 and t - prev.t0 < N * self.dt / 2:
            k = int(round((t - prev.t0) / self.dt))
            k = max(1, min(k, len(prev.inputs) - 1))
            inputs = np.vstack([prev.inputs[k:], np.repeat(prev.inputs[-1:], k, axis=0)])
            states = np.vstack([prev.states[k:], np.repeat(prev.states[-1:], k, axis=0)])
            theta = np.concatenate([prev.theta[k:], np.repeat(prev.theta[-1:], k)])
            status = "fallback-shift"
        else:
            inputs = np.zeros((N, model.NU))
            states = np.tile(np.nan_to_num(x_m), (N + 1, 1))
            theta = np.full(N + 1, self.rail.project_start(np.nan_to_num(x_m[model.PX:model.PZ + 1])))
            status = "fallback-hover"
        commanded = np.nan_to_num(inputs[0]).copy()
        inputs = np.clip(np.nan_to_num(inputs), self.lbu, self.ubu)
        plan = Plan(self.name, t, states, inputs, theta, self.drone.radius, status,
                    prev.slack_max if prev is not None else 0.0, solve_s * 1e3, u0_commanded=commanded,
                    slack_near=prev.slack_near if prev is not None else 0.0, margin_m=self.margin_m,
                    horizon_margin_m=self.horizon_margin_m, failed=True)
        self.u_applied = plan.inputs[0].copy()
        return plan

    @property
    def descent_mps(self) -> float:
        return 0.5 * self.config.vehicle.max_vz

    def _landing_plan(self, t: float, x_m: np.ndarray) -> Plan:
        N = self.N
        u = np.zeros((N, model.NU))
        u[:, model.U_VZ] = -self.descent_mps
        states = np.tile(x_m, (N + 1, 1))
        theta = np.full(N + 1, self.prev.theta[0] if self.prev is not None else 0.0)
        plan = Plan(self.name, t, states, np.clip(u, self.lbu, self.ubu), theta, self.drone.radius, "landing",
                    margin_m=self.margin_m, horizon_margin_m=self.horizon_margin_m)
        plan.u0_commanded = plan.inputs[0].copy()
        self.u_applied = plan.inputs[0].copy()
        return plan
