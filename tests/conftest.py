"""Fixtures shared by the test modules, and the hypothesis profiles.

The "ci" profile is loaded unless ``HYPOTHESIS_PROFILE`` names another: the same examples on
every run (derandomised, no example database), a fixed budget, no per-example deadline (a
busy machine is not a failure) and the failing example's blob printed for ``@reproduce_failure``.
``HYPOTHESIS_PROFILE=dev`` searches randomly instead, with the example database, to find new
counterexamples. A test's own ``@settings(max_examples=...)`` still sets its budget.

Every skip is listed with its reason at the end of the run. Under ``SKYRAIL_STRICT_SKIPS`` (CI's ``.ci/run`` sets it)
a skip for any reason but a missing Docker engine or browser (``helpers.MISSING_ENGINE``, ``helpers.MISSING_BROWSER``)
fails the run: what the README says is run may not quietly not run.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from hypothesis import settings

from helpers import MISSING_BROWSER, MISSING_ENGINE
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
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):   # under pytest-xdist: one cache for the run, shared by its workers
        base = base.parent                      # (each worker's base is <run>/popen-gwN; builds are atomic renames)
    where = base / "solver-cache"
    where.mkdir(exist_ok=True)
    os.environ["SKYRAIL_CACHE"] = str(where)
    try:
        yield where
    finally:
        os.environ.pop("SKYRAIL_CACHE", None)


_SKIPS: list[tuple[str, str]] = []   # (test id, reason) of every skipped test of this run, in order


def _skip_reason(report: pytest.TestReport) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple):   # (path, line, "Skipped: reason")
        return str(longrepr[2]).removeprefix("Skipped: ")
    return str(longrepr)


def _not_allowed(skips: list[tuple[str, str]]) -> list[tuple[str, str]]:
    return [(test, why) for test, why in skips if not why.startswith((MISSING_ENGINE, MISSING_BROWSER))]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist (``-n 2``; ``--dist loadgroup`` is configured) every ``slow`` test runs on one worker, one
    after another as without xdist: the real-time flights, the studio in a browser and the docker demo never share the
    machine with each other, only with the fast tests the other worker takes, module by module (a module's fixtures
    are built once). The whole suite is not run so by default: on two cores the real-time
    tests beside a busy worker ran slower than alone and missed turns (a soak's count), and the run took longer."""
    for item in items:
        group = "slow" if item.get_closest_marker("slow") else item.nodeid.split("::", 1)[0]
        item.add_marker(pytest.mark.xdist_group(group))


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.skipped and not hasattr(report, "wasxfail"):
        _SKIPS.append((report.nodeid, _skip_reason(report)))


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if os.environ.get("SKYRAIL_STRICT_SKIPS") and _not_allowed(_SKIPS) and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


@pytest.hookimpl(trylast=True)
def pytest_terminal_summary(terminalreporter, exitstatus: int) -> None:
    write = terminalreporter.write_line
    if not _SKIPS:
        write("skips: none")
        return
    reasons: dict[str, int] = {}
    for _, why in _SKIPS:
        reasons[why] = reasons.get(why, 0) + 1
    write(f"skips: {len(_SKIPS)}: " + "; ".join(f"{n} x {why}" for why, n in reasons.items()))
    if os.environ.get("SKYRAIL_STRICT_SKIPS") and (bad := _not_allowed(_SKIPS)):
        write(f"SKYRAIL_STRICT_SKIPS: {len(bad)} test(s) skipped for a reason other than a missing engine or browser "
              "(the run fails):", red=True)
        for test, why in bad:
            write(f"  {test}: {why}", red=True)
