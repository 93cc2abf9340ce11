"""The MPCC of the paper's Eq. (8) as a CasADi NLP whose shape is fixed and whose data are all parameters.

Decision variables are ordered stage by stage, ``w = [x0 u0 x1 u1 ... xN]``, for a
structure-exploiting QP solver. The augmented state (NXA = 17) is the model state, the rail
progress ``theta`` and the input applied in the stage before (so that input *changes* can be
penalised, a smooth cut, without coupling stages in the cost); the augmented input is the
model input plus ``theta_dot`` and one collision slack per ellipsoid (NUA = 7 + NC).
Constraints are, per stage k < N, the NXA dynamics gaps ``x_{k+1} - F(x_k, u_k)`` followed by
NC collision rows ``g >= 0``, one horizontal-speed row ``vx^2 + vy^2 <= max_speed^2`` and six tilt
rows ``|cos(a) roll_cmd + sin(a) pitch_cmd| <= max_tilt`` (a = 22.5, 45, 67.5, 112.5, 135, 157.5 deg):
with the input box ``|roll_cmd|, |pitch_cmd| <= max_tilt`` a 16-gon round the cone of the vehicle's
limit, never more than 2 % outside it. With the box alone the fastest way to accelerate sideways is
diagonal, 41 % more, and the drone yaws away from its subject to get there, its pan turning back
against the yaw until it reaches its stop. The rows are linear, so each QP holds them exactly; a
cone row ``roll_cmd^2 + pitch_cmd^2 <= max_tilt^2``, as before, is linearised at the guess and says
nothing at a guess near level flight: a drone starting a dodge from a hover took the box's corner
(``swap`` priority runs on rotorpy with 100 ms: the camera 13-20 degrees behind its subject, p90
65-130 px). An octagon (two rows) still left 8 % at its corners, and four-camera crossings yawed for it.

Every quantity a user may change while flying (weights, rail, framing setpoints, subject
predictions, other drones' plans, obstacles, limits, model parameters) enters through the
parameter vector, laid out by name in :data:`GLOBAL` and :func:`stage_layout`, so the compiled
solver is built once per :class:`Shape`. The cost is a sum of squared residuals (for a
Gauss-Newton Hessian) plus the linear slack penalty.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import casadi as ca

from agent.mpcc.layout import Layout
from vehicle import camera, dynamics, model

THETA = model.NX            # index of theta in the augmented state
TILT_DIRECTIONS = tuple((math.cos(a), math.sin(a)) for a in (math.pi * k / 8 for k in (1, 2, 3, 5, 6, 7)))
"""The directions of the tilt rows (the input box holds roll and pitch themselves): a regular 16-gon."""
U_PREV = model.NX + 1       # first index of the previous input in the augmented state
NXA = model.NX + 1 + model.NU
NU_BASE = model.NU + 1      # model input + theta_dot
THETA_DOT = model.NU        # index of theta_dot in the augmented input
PATH_ROWS_EXTRA = 1 + len(TILT_DIRECTIONS)   # the speed row and the tilt rows, after the collision rows

GLOBAL = Layout([
    ("w_lag", 1), ("w_contour", 1), ("contour_tol_m", 1), ("w_contour_out", 1),
    ("w_image", 1), ("w_distance", 1),
    ("w_theta_dot", 1), ("theta_dot_ref", 1), ("w_terminal", 1),
    ("w_in", model.NU), ("w_du", model.NU),
    ("w_slack_lin", 1), ("w_slack_quad", 1), ("w_vis", 1), ("margin", 1),
    ("tan_half_fov_x", 1), ("tan_half_fov_y", 1),
    ("mp", model.NMP), ("disturbance", model.NDIST), ("dt", 1), ("keep_right_m", 1), ("radius_m", 1), ("max_speed", 1), ("max_tilt", 1),
])
"""Parameters shared by every stage. ``w_theta_dot``/``theta_dot_ref``: the progress term
``w (theta_dot - ref)^2`` (the paper's ``-beta theta_dot`` plus a rate penalty, as a square);
``contour_tol_m``/``w_contour_out``: a contour error beyond the tolerance costs this much more;
``disturbance``: the estimator's disturbance (see :func:`vehicle.dynamics.ode`), held over the horizon."""


@dataclass(frozen=True)
class Shape:
    """What fixes the size of the problem: horizon and the number of subjects, obstacles, other drones."""

    horizon: int
    subjects: int
    obstacles: int
    neighbours: int

    @property
    def n_constraints(self) -> int:
        """Collision rows (and slacks) per stage."""
        return self.subjects + self.obstacles + self.neighbours

    @property
    def n_path_rows(self) -> int:
        """Inequality rows per stage: the collision rows, the speed row and the tilt rows."""
        return self.n_constraints + PATH_ROWS_EXTRA

    @property
    def nua(self) -> int:
        return NU_BASE + self.n_constraints

    @property
    def stage_params(self) -> int:
        return stage_layout(self).size

    @property
    def n_params(self) -> int:
        return GLOBAL.size + (self.horizon + 1) * self.stage_params

    @property
    def n_w(self) -> int:
        return self.horizon * (NXA + self.nua) + NXA

    def as_dict(self) -> dict:
        return asdict(self)


def stage_layout(shape: Shape) -> Layout:
    """The parameters of one stage, by name.

    ``rail.*``: the local second-order rail expansion (Eq. 5) at ``theta_bar``, the guessed
    position and camera orientation there (``p_bar``, ``heading_bar``, ``tilt_bar``: where the
    visibility terms are linearised) and ``vis_along`` (1: visibility may move the drone along
    its rail, 0: only across it); ``subject<i>.*``, ``framing<i>.*`` (desired ray in the camera
    frame, distance, weight), ``obstacle<i>.*``, ``neighbour<j>.*`` (its planned position and
    camera, radius, and switches: collide, stay out of its picture, keep it out of mine, passing
    sense); ``speed_row``: 1 where the speed row binds; ``rail.yaw_bar``: the guessed yaw, the heading of the body
    frame the dynamics tilt in.
    """
    fields = [("rail.s0", 3), ("rail.s1", 3), ("rail.s2", 3), ("rail.theta_bar", 1), ("rail.p_bar", 3),
              ("rail.heading_bar", 1), ("rail.tilt_bar", 1), ("rail.vis_along", 1), ("speed_row", 1),
              ("rail.yaw_bar", 1)]
    for i in range(shape.subjects):
        fields += [(f"subject{i}.pos", 3), (f"subject{i}.radii", 3), (f"subject{i}.active", 1)]
    for i in range(shape.subjects):
        fields += [(f"framing{i}.ray", 3), (f"framing{i}.distance", 1), (f"framing{i}.weight", 1)]
    for i in range(shape.obstacles):
        fields += [(f"obstacle{i}.center", 3), (f"obstacle{i}.radii", 3), (f"obstacle{i}.active", 1)]
    for j in range(shape.neighbours):
        fields += [(f"neighbour{j}.pos", 3), (f"neighbour{j}.heading", 1), (f"neighbour{j}.tilt", 1),
                   (f"neighbour{j}.radius", 1), (f"neighbour{j}.collide", 1), (f"neighbour{j}.vis_theirs", 1),
                   (f"neighbour{j}.vis_mine", 1), (f"neighbour{j}.sense", 1)]
    return Layout(fields)


def _norm(v, eps=1e-9):
    return ca.sqrt(ca.sumsqr(v) + eps)


def _relu(z, eps=0.05):
    """A smooth max(z, 0)."""
    return 0.5 * (z + ca.sqrt(z * z + eps * eps))


def _rail_errors(p, theta, pk, L):
    """Lag (scalar) and contour (3-vector) errors, paper Eq. (5a, 5b), on the local quadratic rail."""
    s0, s1, s2, theta_bar = pk[L["rail.s0"]], pk[L["rail.s1"]], pk[L["rail.s2"]], pk[L["rail.theta_bar"]]
    d = theta - theta_bar
    s = s0 + s1 * d + 0.5 * s2 * d * d
    tangent = s1 + s2 * d
    n = tangent / _norm(tangent)
    e = s - p
    lag = ca.dot(e, n)
    return lag, e - lag * n


VIEW_MARGIN = 0.03    # the penalised picture is this much wider than the image (a fraction of it) ...
VIEW_MARGIN_M = 0.1   # ... and this much more (m), so a drone held out of it is out of the picture


def in_view(p_cam, heading, tilt, p_other, radius_other, tan_x, tan_y):
    """How far a sphere is inside a camera's picture: 0 outside, about 1 at the centre of the image.

    The picture is the image's own pyramid (paper Eq. 10 and Appendix D use a circular cone
    around the axis, which for a 16:9 image either misses its corners or covers far too much
    above and below it). At the sphere's depth the picture reaches ``hx`` to either side and
    ``hy`` up and down (inflated by the radius and a margin, so a sphere near the edge counts).
    With ``fx``, ``fy`` the fractions by which the sphere lies inside across and up-down, the
    measure is the square root of ``fx fy / (fx + fy)``: zero as soon as the sphere is out on
    either side, about the nearer exit's fraction where one exit is much nearer, and its square
    (the cost) rises linearly from every edge and corner, so the pull out does not fade as the
    drone nears the edge; every exit contributes, so the drone leaves through whichever side the
    other costs make cheapest (sliding along a free rail, say), not only the nearest.
    """
    right, down, forward = camera.camera_axes(heading, tilt)
    r = p_other - p_cam
    xc, yc, zc = ca.dot(right, r), ca.dot(down, r), ca.dot(forward, r)
    hx = (1 + VIEW_MARGIN) * tan_x * zc + radius_other * ca.sqrt(1 + tan_x * tan_x) + VIEW_MARGIN_M
    hy = (1 + VIEW_MARGIN) * tan_y * zc + radius_other * ca.sqrt(1 + tan_y * tan_y) + VIEW_MARGIN_M
    fx = _relu(hx - ca.sqrt(xc * xc + 1e-4)) / _relu(hx, 0.2)
    fy = _relu(hy - ca.sqrt(yc * yc + 1e-4)) / _relu(hy, 0.2)
    eps = 0.05
    return ca.sqrt(fx * fy / (fx + fy + 1e-3) + eps * eps) - eps


def _stage_terms(shape: Shape, L: Layout, x, pk, g):
    """Residuals of the framing and rail terms at one stage (shared by stage and terminal costs)."""
    p = x[model.PX:model.PZ + 1]
    res = []
    lag, contour = _rail_errors(p, x[THETA], pk, L)
    beyond = _relu(_norm(contour) - g[GLOBAL["contour_tol_m"]])
    res += [("lag", ca.sqrt(g[GLOBAL["w_lag"]]) * lag), ("contour", ca.sqrt(g[GLOBAL["w_contour"]]) * contour),
            ("contour", ca.sqrt(g[GLOBAL["w_contour_out"]]) * beyond)]
    for i in range(shape.subjects):
        ps = pk[L[f"subject{i}.pos"]]
        ray, dist, weight = pk[L[f"framing{i}.ray"]], pk[L[f"framing{i}.distance"]], pk[L[f"framing{i}.weight"]]
        rc = camera.to_camera_frame(x, ps)
        res.append(("image", ca.sqrt(g[GLOBAL["w_image"]] * weight) * (rc / _norm(rc) - ray)))
        # the distance as a ratio (log of the subject's size on screen): a preference whose pull
        # stays bounded however far the rail takes the drone from it
        res.append(("distance", ca.sqrt(g[GLOBAL["w_distance"]] * weight)
                    * 0.5 * ca.log((ca.sumsqr(ps - p) + 1e-6) / (dist * dist))))
    return res


def _collision_rows(shape: Shape, L: Layout, x, pk, g):
    """Collision rows g(x) >= 0 (before slack) against subjects, obstacles and other drones (Eq. 3, 9)."""
    p = x[model.PX:model.PZ + 1]
    margin = g[GLOBAL["margin"]]
    rows = []
    for i in range(shape.subjects):
        c, radii, active = pk[L[f"subject{i}.pos"]], pk[L[f"subject{i}.radii"]], pk[L[f"subject{i}.active"]]
        rows.append(active * (ca.sumsqr((p - c) / radii) / (1 + margin) ** 2 - 1))
    for i in range(shape.obstacles):
        c, radii, active = pk[L[f"obstacle{i}.center"]], pk[L[f"obstacle{i}.radii"]], pk[L[f"obstacle{i}.active"]]
        rows.append(active * (ca.sumsqr((p - c) / radii) / (1 + margin) ** 2 - 1))
    for j in range(shape.neighbours):
        pj, radius_j = pk[L[f"neighbour{j}.pos"]], pk[L[f"neighbour{j}.radius"]]
        act_c, sense = pk[L[f"neighbour{j}.collide"]], pk[L[f"neighbour{j}.sense"]]
        # passing rule (see planner.PassingRule): shift the other drone slightly to the side
        # opposite to my swerve, so that the constraint's gradient already points the way the
        # pair has agreed to turn (sense +1: I keep right, -1: I keep left, 0: no shift).
        d = pj - p
        right = ca.vertcat(d[1], -d[0], 0) / ca.sqrt(d[0] ** 2 + d[1] ** 2 + 1e-4)
        shift = g[GLOBAL["keep_right_m"]] * sense
        r_min = (g[GLOBAL["radius_m"]] + radius_j) * (1 + margin) + ca.fabs(shift)
        rows.append(act_c * (ca.sumsqr(p - (pj - shift * right)) / r_min ** 2 - 1))
    return rows


def _speed_row(x, pk, L, g):
    """<= 0: the horizontal speed inside the vehicle's limit (per stage where ``speed_row`` is 1)."""
    vmax = g[GLOBAL["max_speed"]]
    return pk[L["speed_row"]] * ((x[model.VX] ** 2 + x[model.VY] ** 2) / (vmax * vmax) - 1)


def hover_trim(yaw, mp, dist):
    """The input that holds the drone still against the disturbance ``dist`` (NU,): the roll and pitch
    whose lean cancels its horizontal push at heading ``yaw``, the climb rate that cancels its bias.

    The input cost is on the input's distance from this (offset-free MPC): on the input itself, a
    drone leaning into a steady wind pays for the lean it needs to stay put and buys it back by
    drifting downwind, off its rail and its framing (``fig6``'s cam1 in 5 m/s: 0.8 m off its rail,
    then drifting downwind at 0.3 m/s). With no disturbance it is zero, so nothing else changes."""
    cy, sy = ca.cos(yaw), ca.sin(yaw)
    dbx = cy * dist[0] + sy * dist[1]          # the push in the yaw-only body frame
    dby = -sy * dist[0] + cy * dist[1]
    k_r, k_p = mp[2], mp[3]
    out = [0] * model.NU
    out[model.U_VZ] = -dist[2]
    out[model.U_ROLL] = ca.atan(dby / model.GRAVITY) / k_r
    out[model.U_PITCH] = ca.atan(-dbx / model.GRAVITY) / k_p
    return out


def _tilt_rows(u, g):
    """In [-1, 1]: the commanded tilt along each of TILT_DIRECTIONS inside the vehicle's limit, which with the
    input box make the 16-gon round its cone (see the module docstring)."""
    t = g[GLOBAL["max_tilt"]]
    return ca.vertcat(*[(c * u[model.U_ROLL] + s * u[model.U_PITCH]) / t for c, s in TILT_DIRECTIONS])


def _stage_residuals(shape: Shape, L: Layout, x, u, pk, g):
    """Residuals of one stage k < N: rail, framing, mutual visibility, inputs, input changes, progress (Eq. 6, 7, 10)."""
    xm = x[:model.NX]
    p = xm[model.PX:model.PZ + 1]
    res = _stage_terms(shape, L, x, pk, g)
    # visibility is judged at a position whose motion along the rail is frozen at the guess
    # unless the rail leaves that freedom (vis_along = 1): a camera on a rail with a speed
    # clears the picture across its rail, never by holding back its move
    s1, p_bar = pk[L["rail.s1"]], pk[L["rail.p_bar"]]
    t = s1 / _norm(s1)
    p_vis = p + (1 - pk[L["rail.vis_along"]]) * ca.dot(p_bar - p, t) * t
    heading_bar, tilt_bar = pk[L["rail.heading_bar"]], pk[L["rail.tilt_bar"]]
    tx, ty = g[GLOBAL["tan_half_fov_x"]], g[GLOBAL["tan_half_fov_y"]]
    for j in range(shape.neighbours):
        pj, heading_j, tilt_j = pk[L[f"neighbour{j}.pos"]], pk[L[f"neighbour{j}.heading"]], pk[L[f"neighbour{j}.tilt"]]
        radius_j = pk[L[f"neighbour{j}.radius"]]
        theirs, mine = pk[L[f"neighbour{j}.vis_theirs"]], pk[L[f"neighbour{j}.vis_mine"]]
        # "I am in j's picture": mine to clear, by moving. "j is in my picture": j's to clear
        # when it plans against me too; else (priority) mine, by moving, never by looking away
        # from my subject: my camera's orientation is the guess's here, not a variable.
        d_theirs = in_view(pj, heading_j, tilt_j, p_vis, g[GLOBAL["radius_m"]], tx, ty)
        d_mine = in_view(p_vis, heading_bar, tilt_bar, pj, radius_j, tx, ty)
        wv = g[GLOBAL["w_vis"]]
        res += [("visibility", ca.sqrt(wv * theirs) * d_theirs), ("visibility", ca.sqrt(wv * mine) * d_mine)]
    w_in, w_du = g[GLOBAL["w_in"]], g[GLOBAL["w_du"]]
    u_prev = x[U_PREV:U_PREV + model.NU]
    u_trim = hover_trim(pk[L["rail.yaw_bar"]], g[GLOBAL["mp"]], g[GLOBAL["disturbance"]])
    for i in range(model.NU):
        res.append(("input", ca.sqrt(w_in[i]) * (u[i] - u_trim[i])))
        res.append(("input-rate", ca.sqrt(w_du[i]) * (u[i] - u_prev[i])))
    res.append(("progress", ca.sqrt(g[GLOBAL["w_theta_dot"]]) * (u[THETA_DOT] - g[GLOBAL["theta_dot_ref"]])))
    return res


def build(shape: Shape) -> dict:
    """The NLP {x, p, f, g}, its residual vector (for the Gauss-Newton Hessian) and the stage layout."""
    N = shape.horizon
    nc = shape.n_constraints
    L = stage_layout(shape)
    xs = [ca.SX.sym(f"x{k}", NXA) for k in range(N + 1)]
    us = [ca.SX.sym(f"u{k}", shape.nua) for k in range(N)]
    P = ca.SX.sym("p", shape.n_params)
    g = P[:GLOBAL.size]
    stage = [P[GLOBAL.size + k * L.size: GLOBAL.size + (k + 1) * L.size] for k in range(N + 1)]
    mp = g[GLOBAL["mp"]]
    dist = g[GLOBAL["disturbance"]]
    dt = g[GLOBAL["dt"]]
    w, cons, res = [], [], []
    f_lin = 0
    for k in range(N):
        x, u, pk = xs[k], us[k], stage[k]
        w += [x, u]
        # the tilt acts in the body frame of the guess's yaw: the yaw steers the camera, never the thrust (with the
        # state's own yaw in that frame, a drone at its tilt limit turned its body to swing its thrust round at once,
        # faster than its tilt follows, and took its camera off its subject: the pan at its stop, 100-300 px)
        x_next = ca.vertcat(dynamics.rk4(x[:model.NX], u[:model.NU], mp, dt, dist, pk[L["rail.yaw_bar"]]),
                            x[THETA] + dt * u[THETA_DOT], u[:model.NU])
        cons.append(xs[k + 1] - x_next)
        res += _stage_residuals(shape, L, x, u, pk, g)
        rows = _collision_rows(shape, L, x, pk, g)
        if nc:
            slack = u[NU_BASE:]
            rows = ca.vertcat(*rows) + slack
            res.append(("slack", ca.sqrt(g[GLOBAL["w_slack_quad"]]) * slack))
            f_lin += g[GLOBAL["w_slack_lin"]] * ca.sum1(slack)
            cons.append(rows)
        cons.append(_speed_row(x, pk, L, g))
        cons.append(_tilt_rows(u, g))
    w.append(xs[N])
    res += [("terminal-" + name, ca.sqrt(g[GLOBAL["w_terminal"]]) * r)
            for name, r in _stage_terms(shape, L, xs[N], stage[N], g)]
    r = ca.vertcat(*(e for _, e in res))
    terms: dict[str, object] = {"slack-linear": f_lin}
    for name, e in res:
        terms[name] = terms.get(name, 0) + ca.sumsqr(e)
    return {"x": ca.vertcat(*w), "p": P, "f": ca.sumsqr(r) + f_lin, "g": ca.vertcat(*cons), "r": r,
            "terms": terms, "stage_layout": L}


def cost_terms_function(nlp: dict) -> tuple[list[str], ca.Function]:
    """(names, terms(w, p)): the objective split by term (rail, framing, inputs, ...), for reports and debugging."""
    names = list(nlp["terms"])
    return names, ca.Function("cost_terms", [nlp["x"], nlp["p"]], [ca.vertcat(*[nlp["terms"][n] for n in names])])


def stage_cost_function(shape: Shape) -> ca.Function:
    """cost(x_aug, u_aug, g, p_stage): one stage's cost without slack, to score closed-loop runs."""
    L = stage_layout(shape)
    x = ca.SX.sym("x", NXA)
    u = ca.SX.sym("u", shape.nua)
    g = ca.SX.sym("g", GLOBAL.size)
    pk = ca.SX.sym("pk", L.size)
    r = ca.vertcat(*(e for _, e in _stage_residuals(shape, L, x, u, pk, g)))
    return ca.Function("stage_cost", [x, u, g, pk], [ca.sumsqr(r)])


def gauss_newton_hessian(nlp: dict) -> ca.Function:
    """hess_lag(x, p, lam_f, lam_g) = lam_f * 2 J_r' J_r: the Gauss-Newton Hessian of the least-squares cost."""
    w, P, r = nlp["x"], nlp["p"], nlp["r"]
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", nlp["g"].shape[0])
    jr = ca.jacobian(r, w)
    hess = lam_f * 2 * ca.mtimes(jr.T, jr)
    return ca.Function("nlp_hess_l", [w, P, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


def qp_model_function(nlp: dict) -> ca.Function:
    """qp_model(w, p) -> (f, grad f, g, jac g, H): everything one real-time iteration's QP is made of.

    H is the Gauss-Newton Hessian ``2 J_r' J_r`` (the linear slack term has none).
    """
    w, P, r = nlp["x"], nlp["p"], nlp["r"]
    jr = ca.jacobian(r, w)
    hess = 2 * ca.mtimes(jr.T, jr)
    f, g = nlp["f"], nlp["g"]
    return ca.Function("qp_model", [w, P], [f, ca.gradient(f, w), g, ca.jacobian(g, w), hess],
                       ["w", "p"], ["f", "grad", "g", "jac_g", "hess"])
