"""Solvers for the MPCC: real-time-iteration SQP with HPIPM and a Gauss-Newton Hessian.

The QP's data come from one CasADi function of the built problem; given a ``compiler`` (the
caller's: :class:`agent.codegen.SolverCache` builds it into C and caches it on disk) the solver
evaluates the compiled form, else CasADi's own. No I/O here. The baseline is CasADi with IPOPT,
default options, nothing compiled.
"""

from __future__ import annotations

import logging
import threading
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
        self._local = threading.local()   # each thread's buffers (:class:`_RtiBuffers`)
        self.build_s = time.perf_counter() - t0

    def _buffers(self) -> _RtiBuffers:
        buffers = getattr(self._local, "buffers", None)
        if buffers is None:
            buffers = self._local.buffers = _RtiBuffers(self.model, self.qp)
        return buffers

    def solve(self, w0, p, lbw, ubw, lbg, ubg) -> SolveResult:
        t = time.perf_counter()
        b = self._buffers()
        b.w[:] = w0
        b.p[:] = p
        try:   # CasADi raises on an ill-posed QP (NaN bounds, ...)
            b.evaluate_model()
            if b.model.ret() != 0:   # an evaluation error (NaN in a function, ...)
                raise RuntimeError(f"{self.model.name()} failed ({b.model.ret()})")
            np.subtract(lbg, b.g, out=b.lba)
            np.subtract(ubg, b.g, out=b.uba)
            np.subtract(lbw, b.w, out=b.lbx)
            np.subtract(ubw, b.w, out=b.ubx)
            qp = b.solve_qp()
            if qp.ret() != 0:
                raise RuntimeError(f"{self.qp.name()} failed ({qp.ret()})")
        except RuntimeError as exc:
            return SolveResult(b.w.copy(), False, f"error: {exc}", time.perf_counter() - t, False, 0)
        dt = time.perf_counter() - t
        w = b.w + b.step
        stats = qp.stats()
        code = int(stats.get("return_status", -1))
        status = HPIPM_STATUS.get(code, f"hpipm-{code}")
        finite = bool(np.isfinite(w).all())
        return SolveResult(w, finite and code != 3, status if finite else "nan", dt, code == 0,
                           int(stats.get("iter_count", 0)))


class _RtiBuffers:
    """One thread's buffers of a :class:`RtiSolver`: the QP model and the QP solver evaluated on NumPy arrays in
    place (CasADi's buffer interface), the model's outputs bound as the QP's inputs, so a solve converts nothing.

    The numbers are those of calling the functions on CasADi matrices (the same nonzeros, the same sparsity)."""

    def __init__(self, model: ca.Function, qp: ca.Function) -> None:
        self.w, self.p = np.zeros(model.nnz_in(0)), np.zeros(model.nnz_in(1))
        # the model's outputs in its order: f, grad, g, jac_g, hess (problem.qp_model_function)
        self.f, self.grad, self.g, self.jac, self.hess = (np.zeros(model.nnz_out(i)) for i in range(5))
        self.lba, self.uba = np.zeros(self.g.size), np.zeros(self.g.size)
        self.lbx, self.ubx = np.zeros(self.w.size), np.zeros(self.w.size)
        self.model, self.evaluate_model = model.buffer()
        for i, a in enumerate((self.w, self.p)):
            self.model.set_arg(i, memoryview(a))
        for i, a in enumerate((self.f, self.grad, self.g, self.jac, self.hess)):
            self.model.set_res(i, memoryview(a))
        self.step = np.zeros(qp.nnz_out(qp.index_out("x")))
        given = {"h": self.hess, "g": self.grad, "a": self.jac, "lba": self.lba, "uba": self.uba, "lbx": self.lbx,
                 "ubx": self.ubx}   # the rest (the initial guess and multipliers) zero, as when not given
        self._qp_args = [given.get(qp.name_in(i), np.zeros(qp.nnz_in(i))) for i in range(qp.n_in())]
        self._qp_res = [self.step if qp.name_out(i) == "x" else np.zeros(qp.nnz_out(i)) for i in range(qp.n_out())]
        self._qp = qp

    def solve_qp(self) -> ca.FunctionBuffer:
        """Solve the QP at the bound data (the step into ``step``); the evaluation's buffer (its ``ret()``, ``stats()``).

        A new buffer each time, on zeroed outputs, as a call on CasADi matrices has them: HPIPM's interface leaves
        something in its work vectors that a reused buffer would carry into the next QP (not the same numbers)."""
        buf, evaluate = self._qp.buffer()
        for i, a in enumerate(self._qp_args):
            buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._qp_res):
            a.fill(0.0)
            buf.set_res(i, memoryview(a))
        evaluate()
        return buf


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
