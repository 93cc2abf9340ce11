"""Solvers for the MPCC: real-time-iteration SQP with HPIPM and a Gauss-Newton Hessian.

The QP's data come from one CasADi function of the built problem; given a ``compiler`` (the
caller's: :class:`agent.codegen.SolverCache` builds it into C and caches it on disk) the solver
evaluates the compiled form, else CasADi's own. No I/O here. The baseline is CasADi with IPOPT,
default options, nothing compiled.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from agent.mpcc import problem
from agent.mpcc.problem import NXA, Shape

log = logging.getLogger(__name__)

@dataclass
class SolveResult:
    w: np.ndarray
    ok: bool
    status: str
    solve_s: float
    qp_converged: bool = True   # the QP solver met its tolerances (always True for the baseline)
    qp_iterations: int = 0


HPIPM_STATUS = {0: "ok", 1: "max-iterations", 2: "min-step", 3: "nan", 4: "inconsistent-equalities"}


class RtiSolver:
    """One SQP iteration per call (real-time iteration): the Gauss-Newton QP at the guess, solved by HPIPM.

    Each call evaluates the QP's data at the guess ``w0`` (one compiled function: cost, its
    gradient, the constraints, their Jacobian and the Gauss-Newton Hessian), solves the QP for
    the step with HPIPM's Riccati-based interior point method and returns ``w0 + step``. The QP
    solver's own status is read on every call: a QP that did not converge is reported
    (``qp_converged``) for the planner's fallback to act on.
    """

    kind = "rti-hpipm-gn-qp"

    def __init__(self, shape: Shape, nlp: dict | None = None, *, compiler=None, qp_iter_max: int = 50,
                 qp_tol: float = 1e-4):
        self.shape = shape
        self.build_s = 0.0
        self.compile_s = 0.0
        self.cache_hit = False
        t0 = time.perf_counter()
        nlp = nlp if nlp is not None else problem.build(shape)   # the built problem, or built here
        self.nlp = nlp
        qp_model = problem.qp_model_function(nlp)
        if compiler is not None:
            built = compiler(shape, self.kind, "qp_model", qp_model)
            self.model, self.compile_s, self.cache_hit = built.function, built.compile_s, built.cache_hit
        else:
            self.model = qp_model
        N, nrows = shape.horizon, shape.n_path_rows
        self.qp = ca.conic("qp", "hpipm", {"h": qp_model.sparsity_out("hess"), "a": qp_model.sparsity_out("jac_g")}, {
            "error_on_fail": False,
            "N": N, "nx": [NXA] * (N + 1), "nu": [shape.nua] * N + [0], "ng": [nrows] * N + [0],
            # speed_abs: the interior point stops on its complementarity gap alone (no residuals each
            # iteration): a third faster here, the same closed loop (measured on the shipped shots)
            "hpipm": {"mode": "speed_abs", "iter_max": int(qp_iter_max), "warm_start": 0,
                      "res_g_max": qp_tol, "res_b_max": qp_tol, "res_d_max": qp_tol, "res_m_max": qp_tol},
        })
        self.build_s = time.perf_counter() - t0

    def solve(self, w0, p, lbw, ubw, lbg, ubg) -> SolveResult:
        t = time.perf_counter()
        w0 = np.asarray(w0, dtype=float)
        try:
            _, grad, g, jac, hess = self.model(w0, p)
            g = np.asarray(g).reshape(-1)
            sol = self.qp(h=hess, g=grad, a=jac, lba=lbg - g, uba=ubg - g, lbx=lbw - w0, ubx=ubw - w0)
        except RuntimeError as exc:  # CasADi raises on evaluation errors (NaN in a function, ...)
            return SolveResult(w0, False, f"error: {exc}", time.perf_counter() - t, False, 0)
        dt = time.perf_counter() - t
        w = w0 + np.asarray(sol["x"]).reshape(-1)
        stats = self.qp.stats()
        code = int(stats.get("return_status", -1))
        status = HPIPM_STATUS.get(code, f"hpipm-{code}")
        finite = bool(np.all(np.isfinite(w)))
        return SolveResult(w, finite and code != 3, status if finite else "nan", dt, code == 0,
                           int(stats.get("iter_count", 0)))


class IpoptSolver:
    """The baseline: CasADi with IPOPT, default options, nothing compiled (solved to convergence)."""

    kind = "ipopt-default"

    def __init__(self, shape: Shape, nlp: dict | None = None, **_):
        self.shape = shape
        self.cache_hit = False
        self.compile_s = 0.0
        t0 = time.perf_counter()
        nlp = nlp if nlp is not None else problem.build(shape)   # the built problem, or built here
        self.nlp = nlp
        nlp_dict = {k: nlp[k] for k in ("x", "p", "f", "g")}
        self.solver = ca.nlpsol("S", "ipopt", nlp_dict, {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                                                           "error_on_fail": False, "calc_lam_p": False})
        self.build_s = time.perf_counter() - t0

    def solve(self, w0, p, lbw, ubw, lbg, ubg) -> SolveResult:
        t = time.perf_counter()
        try:
            sol = self.solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        except RuntimeError as exc:
            return SolveResult(np.asarray(w0, dtype=float), False, f"error: {exc}", time.perf_counter() - t)
        dt = time.perf_counter() - t
        w = np.asarray(sol["x"]).reshape(-1)
        status = str(self.solver.stats().get("return_status", "unknown"))
        ok = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and bool(np.all(np.isfinite(w)))
        return SolveResult(w, ok, status, dt)


_SOLVERS: dict[tuple, object] = {}


_PROBLEMS: dict[Shape, dict] = {}


def get_solver(shape: Shape, kind: str = "rti", **kwargs):
    """A solver for this shape, built once per process and shared by every planner of that shape (the problem too)."""
    key = (shape, kind, tuple(sorted((k, repr(v)) for k, v in kwargs.items())))
    if key not in _SOLVERS:
        if shape not in _PROBLEMS:
            _PROBLEMS[shape] = problem.build(shape)
        cls = RtiSolver if kind == "rti" else IpoptSolver
        _SOLVERS[key] = cls(shape, _PROBLEMS[shape], **kwargs)
    return _SOLVERS[key]
