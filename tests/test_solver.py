"""The compiled solver: built once per problem shape, cached on disk by what it was built from, same answers."""

from __future__ import annotations

import numpy as np
import pytest
from test_planner import HOVER_SHOT, predictions

from agent.codegen import SolverCache, build_key
from agent.mpcc.planner import Planner
from agent.mpcc.problem import Shape
from agent.mpcc.solver import RtiSolver
from helpers import shot_from_toml
from vehicle import model


def test_cache_key_follows_what_the_solver_is_built_from():
    a = Shape(horizon=20, subjects=2, obstacles=0, neighbours=1)
    assert build_key(a, "rti") == build_key(Shape(20, 2, 0, 1), "rti")
    assert build_key(a, "rti") != build_key(Shape(20, 2, 0, 2), "rti")
    assert build_key(a, "rti") != build_key(Shape(15, 2, 0, 1), "rti")
    assert build_key(a, "rti") != build_key(a, "other")


@pytest.mark.slow
def test_compiled_solver_is_cached_and_solves_like_the_uncompiled_one(tmp_path):
    shape = Shape(horizon=20, subjects=1, obstacles=0, neighbours=0)
    notices = []
    first = RtiSolver(shape, compiler=SolverCache(tmp_path, notices.append))
    assert not first.cache_hit and first.compile_s > 0 and notices == [shape]
    assert len(list(tmp_path.glob("solver-*/qp_model.so"))) == 1
    second = RtiSolver(shape, compiler=SolverCache(tmp_path, notices.append))
    # a second start loads the library instead of compiling: no compile notice, no second build
    assert second.cache_hit and second.compile_s == 0.0 and notices == [shape]
    assert len(list(tmp_path.glob("solver-*/qp_model.so"))) == 1

    shot = shot_from_toml(HOVER_SHOT.replace("path = [[0.0, 0.0, 0.0, 1.5]]", "path = [[0.0, 1.0, 0.0, 1.2]]"))
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=np.pi / 2)
    plain = Planner.for_shot(shot, "cam", solver=RtiSolver(shape))
    compiled = Planner.for_shot(shot, "cam", solver=second)
    for k in range(5):
        a = plain.plan(0.05 * k, x0, predictions(shot, 0.05 * k))
        b = compiled.plan(0.05 * k, x0, predictions(shot, 0.05 * k))
        np.testing.assert_allclose(a.states, b.states, atol=1e-8)
        np.testing.assert_allclose(a.inputs, b.inputs, atol=1e-8)


def test_the_qp_solvers_status_is_read_and_a_qp_that_did_not_converge_is_reported():
    shape = Shape(horizon=20, subjects=1, obstacles=0, neighbours=0)
    shot = shot_from_toml(HOVER_SHOT.replace("path = [[0.0, 0.0, 0.0, 1.5]]", "path = [[0.0, 3.0, 0.0, 1.2]]"))
    x0 = model.hover_state((0.0, -4.0, 1.5), yaw=0.0)
    # one interior-point iteration cannot converge on a cold start far from the answer
    starved = Planner.for_shot(shot, "cam", solver=RtiSolver(shape, qp_iter_max=1))
    plan = starved.plan(0.0, x0, predictions(shot, 0.0))
    assert starved.qp_not_converged >= 1 and not plan.qp_converged
    assert plan.status.startswith("fallback")          # and the fallback chain acts on it
    assert np.all(np.isfinite(plan.inputs))
    healthy = Planner.for_shot(shot, "cam", solver=RtiSolver(shape))
    plan = healthy.plan(0.0, x0, predictions(shot, 0.0))
    assert healthy.qp_not_converged == 0 and plan.qp_converged and plan.status == "ok"
