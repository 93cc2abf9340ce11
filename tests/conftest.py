"""Fixtures shared by the test modules, and the hypothesis profiles.

The "ci" profile is loaded unless ``HYPOTHESIS_PROFILE`` names another: the same examples on
every run (derandomised, no example database), a fixed budget, no per-example deadline (a
busy machine is not a failure) and the failing example's blob printed for ``@reproduce_failure``.
``HYPOTHESIS_PROFILE=dev`` searches randomly instead, with the example database, to find new
counterexamples. A test's own ``@settings(max_examples=...)`` still sets its budget.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from hypothesis import settings

from protocol.zenoh_glue import open_session, zenoh_config
from studio.run.cluster import free_port

settings.register_profile("ci", derandomize=True, database=None, max_examples=100, deadline=None, print_blob=True)
settings.register_profile("dev", derandomize=False, deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def router_ep() -> Iterator[str]:
    """A router session in this process, on a free loopback port."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(zenoh_config(mode="router", listen=[ep]))
    yield ep
    session.close()


@pytest.fixture(scope="session", autouse=True)
def solver_cache(tmp_path_factory) -> Iterator[object]:
    """Compiled solvers in a directory of this run, not the user's cache (hermetic); every process a test starts
    inherits it. A ``SKYRAIL_CACHE`` set by whoever runs the suite is kept (to reuse builds between runs)."""
    if os.environ.get("SKYRAIL_CACHE"):
        yield os.environ["SKYRAIL_CACHE"]
        return
    where = tmp_path_factory.mktemp("solver-cache")
    os.environ["SKYRAIL_CACHE"] = str(where)
    try:
        yield where
    finally:
        os.environ.pop("SKYRAIL_CACHE", None)
