"""Compiled solvers: CasADi's generated C built with gcc into shared libraries, cached on disk by what they were built from.

The planner core (:mod:`agent.mpcc`) does no I/O: it takes a :class:`SolverCache` as its
``compiler`` and calls it with each function it wants compiled. The cache folder is keyed by a
hash of everything the code is built from (problem shape, the planner core's sources, CasADi's
version, compiler flags), so a second start loads the libraries in milliseconds and a changed
planner never loads a stale one.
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

import agent.mpcc
import vehicle
from agent.mpcc.planner import PlannerConfig
from agent.mpcc.solver import RtiSolver

log = logging.getLogger(__name__)

__all__ = ["CFLAGS", "Compiled", "SolverCache", "build", "build_key", "default_cache_dir", "prebuild"]

CFLAGS = ("-O1", "-fPIC", "-shared")
SOURCES = (("vehicle", "model.py"), ("vehicle", "dynamics.py"), ("vehicle", "camera.py"),
           ("agent.mpcc", "layout.py"), ("agent.mpcc", "problem.py"), ("agent.mpcc", "solver.py"))
"""The modules a compiled solver is built from, (package, file): the vehicle's and the planner core's (a change to
any of them is a new build)."""


def default_cache_dir() -> Path:
    """``$SKYRAIL_CACHE`` or ``$XDG_CACHE_HOME/skyrail`` or ``~/.cache/skyrail``."""
    env = os.environ.get("SKYRAIL_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "skyrail"


def build_key(shape, kind: str) -> str:
    """Hash of what a compiled solver is built from."""
    h = hashlib.sha256()
    h.update(json.dumps({"shape": shape.as_dict(), "kind": kind, "casadi": ca.__version__, "cflags": CFLAGS}).encode())
    folders = {"vehicle": Path(vehicle.__file__).parent, "agent.mpcc": Path(agent.mpcc.__file__).parent}
    for package, name in SOURCES:
        h.update((folders[package] / name).read_bytes())
    return h.hexdigest()[:20]


@dataclass(frozen=True)
class Compiled:
    """A compiled function, and whether it took a build (``compile_s`` > 0) or came from the cache."""

    function: ca.Function
    folder: Path
    compile_s: float
    cache_hit: bool


class SolverCache:
    """Compiles CasADi functions into ``cache_dir`` (default :func:`default_cache_dir`) once, loads them after.

    ``on_compile(shape)`` is called before a build (a notice: it takes 10-30 s), and
    ``on_compile.done(shape, seconds, folder)`` after it if it has one.
    """

    def __init__(self, cache_dir: str | os.PathLike | None = None, on_compile=None) -> None:
        self.cache_dir = Path(cache_dir) if cache_dir else default_cache_dir()
        self.on_compile = on_compile

    def __repr__(self) -> str:   # planners sharing a solver share it per cache folder, whoever is told of builds
        return f"SolverCache({str(self.cache_dir)!r})"

    def folder(self, shape, kind: str) -> Path:
        return self.cache_dir / f"solver-{build_key(shape, kind)}"

    def has(self, shape, kind: str, name: str) -> bool:
        return (self.folder(shape, kind) / f"{name}.so").exists()

    def __call__(self, shape, kind: str, name: str, function: ca.Function) -> Compiled:
        folder = self.folder(shape, kind)
        so = folder / f"{name}.so"
        compile_s, hit = 0.0, so.exists()
        if not hit:
            if self.on_compile is not None:
                self.on_compile(shape)
            t0 = time.perf_counter()
            compile_into(folder, [(name, function)])
            compile_s = time.perf_counter() - t0
            log.info("compiled the solver for %s in %.1f s into %s", shape, compile_s, folder)
            if self.on_compile is not None and hasattr(self.on_compile, "done"):
                self.on_compile.done(shape, compile_s, folder)
        return Compiled(ca.external(name, str(so)), folder, compile_s, hit)


def compile_into(folder: Path, functions) -> None:
    """Generate C for each ``(name, CasADi function)`` and build <name>.so into folder, atomically."""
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


def build(shape, cache_dir: str | os.PathLike | None = None, on_compile=None) -> float:
    """Build the real-time solver's compiled model for ``shape`` into ``cache_dir`` (the default if None) unless it is
    there already; the seconds spent compiling (0 when it was cached)."""
    cache = SolverCache(cache_dir, on_compile)
    if cache.has(shape, RtiSolver.kind, "qp_model"):
        return 0.0
    return RtiSolver(shape, compiler=cache).compile_s


def prebuild(shot, on_compile=None) -> float:
    """The compiled solver of a shot's problem, built where its agents will look for it (the shot's
    ``[solver] cache_dir``) before they start: every pre-build (the demo's, the eval's) is this one."""
    if not shot.solver.compiled:
        return 0.0
    return build(PlannerConfig.from_shot(shot, shot.drones[0].name).shape, shot.solver.cache_dir, on_compile)
