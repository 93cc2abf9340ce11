"""Solvers for the MPCC: real-time-iteration SQP with HPIPM and a Gauss-Newton Hessian, compiled once and cached.

The compiled form is CasADi's generated C for the NLP's functions, built with gcc into shared
libraries under a cache folder keyed by a hash of everything it was built from (problem shape,
the source of the problem modules, CasADi's version, compiler flags). A second start loads the
libraries in milliseconds. The baseline is CasADi with IPOPT, default options, nothing compiled.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from agent.mpcc import problem
from agent.mpcc.problem import NXA, Shape

log = logging.getLogger(__name__)

CFLAGS = ("-O1", "-fPIC", "-shared")
_SOURCES = ("model.py", "camera.py", "layout.py", "problem.py", "solver.py")


def default_cache_dir() -> Path:
    """``$SKYRAIL_CACHE`` or ``$XDG_CACHE_HOME/skyrail`` or ``~/.cache/skyrail``."""
    env = os.environ.get("SKYRAIL_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "skyrail"


def build_key(shape: Shape, kind: str) -> str:
    """Hash of what a compiled solver is built from."""
    h = hashlib.sha256()
    h.update(json.dumps({"shape": shape.as_dict(), "kind": kind, "casadi": ca.__version__, "cflags": CFLAGS}).encode())
    here = Path(__file__).parent
    for name in _SOURCES:
        h.update((here / name).read_bytes())
    return h.hexdigest()[:20]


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

    def __init__(self, shape: Shape, *, compiled: bool = True, cache_dir: Path | None = None,
                 qp_iter_max: int = 50, qp_tol: float = 1e-4, on_compile=None):
        self.shape = shape
        self.build_s = 0.0
        self.compile_s = 0.0
        self.cache_hit = False
        t0 = time.perf_counter()
        nlp = problem.build(shape)
        self.nlp = nlp
        qp_model = problem.qp_model_function(nlp)
        if compiled:
            key = build_key(shape, self.kind)
            folder = Path(cache_dir or default_cache_dir()) / f"solver-{key}"
            so = folder / "qp_model.so"
            if not so.exists():
                if on_compile is not None:
                    on_compile(shape)
                tc = time.perf_counter()
                _compile_into(folder, [("qp_model", qp_model)])
                self.compile_s = time.perf_counter() - tc
                log.info("compiled the solver for %s in %.1f s into %s", shape, self.compile_s, folder)
                if on_compile is not None and hasattr(on_compile, "done"):
                    on_compile.done(shape, self.compile_s, folder)
            else:
                self.cache_hit = True
            self.model = ca.external("qp_model", str(so))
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

    def __init__(self, shape: Shape, **_):
        self.shape = shape
        self.cache_hit = False
        self.compile_s = 0.0
        t0 = time.perf_counter()
        nlp = problem.build(shape)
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


def _compile_into(folder: Path, functions) -> None:
    """Generate C for each CasADi function and build <name>.so into folder, atomically."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise RuntimeError("no C compiler (gcc or cc) found to compile the solver; set [solver] compiled = false")
    tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
    try:
        for name, function in functions:
            gen = ca.CodeGenerator(f"{name}.c")
            gen.add(function)
            c_file = gen.generate(str(tmp) + os.sep)
            subprocess.run([cc, *CFLAGS, c_file, "-o", str(tmp / f"{name}.so"), "-lm"], check=True,
                           capture_output=True)
        try:
            os.replace(tmp, folder)  # atomic when folder does not exist yet
        except OSError:
            if not folder.exists():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


_SOLVERS: dict[tuple, object] = {}


def get_solver(shape: Shape, kind: str = "rti", **kwargs):
    """A solver for this shape, built once per process and shared by every planner of that shape."""
    key = (shape, kind, tuple(sorted((k, str(v)) for k, v in kwargs.items() if k != "on_compile")))
    if key not in _SOLVERS:
        cls = RtiSolver if kind == "rti" else IpoptSolver
        _SOLVERS[key] = cls(shape, **kwargs)
    return _SOLVERS[key]



