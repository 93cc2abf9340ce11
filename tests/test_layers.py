"""The layers as checks: the import contracts (.importlinter), no cycle between packages, a planner core without I/O,
CasADi only where a solver is built, and the linters (ruff, mypy on the pure cores) clean."""

from __future__ import annotations

import pathlib
import re
import shutil
import subprocess
import sys

import grimp
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("protocol", "agent", "coordinator", "bebop_bridge", "studio", "benchmarks")


def _run(*cmd: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _script(name: str) -> str:
    """A console script of the test extras (installed beside this Python, else on PATH); a missing one fails."""
    here = pathlib.Path(sys.executable).parent / name
    found = str(here) if here.exists() else shutil.which(name)
    assert found, f"{name} is not installed: pip install -e '.[test]'"
    return found


def test_the_import_contracts_hold():
    r = _run(_script("lint-imports"), "--config", str(ROOT / ".importlinter"), "--no-cache")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout


def _layer(module: str) -> str:
    """A module's layer: its top-level package, the planner core (agent.mpcc) counted as a package of its own."""
    return "agent.mpcc" if module == "agent.mpcc" or module.startswith("agent.mpcc.") else module.split(".")[0]


def test_no_cycle_between_packages_with_the_planner_core_a_layer_of_its_own():
    graph = grimp.build_graph(*PACKAGES, cache_dir=None)
    edges: dict[str, set[str]] = {}
    for module in graph.modules:
        for imported in graph.find_modules_directly_imported_by(module):
            a, b = _layer(module), _layer(imported)
            if a != b and b in (*PACKAGES, "agent.mpcc"):
                edges.setdefault(a, set()).add(b)
    # a depth-first search for a cycle, naming it if there is one
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                raise AssertionError("a cycle between packages: " + " -> ".join([*path, node, nxt]))
            if nxt not in state:
                visit(nxt, [*path, node])
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node, [])
    # and the order the README draws: each layer imports only those below it
    order = ["studio", "benchmarks", "agent", "coordinator", "bebop_bridge", "agent.mpcc", "protocol"]
    for a, targets in edges.items():
        for b in targets:
            assert order.index(b) > order.index(a) or {a, b} == {"agent", "coordinator"}, f"{a} imports {b}"


_IO = re.compile(r"\bos\.(environ|getenv|chdir|system)|\bsubprocess\b|\bsocket\b|\bopen\(|\bprint\(|\bzenoh\b|"
                 r"\bPath\(|\btime\.sleep\b")


def test_the_planner_core_does_no_io():
    found = [f"{p.name}:{i}: {line.strip()}" for p in sorted((ROOT / "agent" / "mpcc").glob("*.py"))
             for i, line in enumerate(p.read_text().splitlines(), 1) if _IO.search(line)]
    assert not found, "I/O in the planner core (agent/mpcc):\n" + "\n".join(found)


def test_links_messages_shots_and_the_relay_need_no_casadi_at_run_time():
    code = """
import sys
from bebop_bridge.link import drivers, parse_link_uri
from protocol.messages import PlanMsg, decode, encode, DecodeStats
from protocol.shot import builtin_shot, load_shot
from agent.relay import TokenRelay
from agent.records import DroneTrace
from agent.edits import check_command
for uri in ("fake://?noise=0.1", "bebop://192.168.42.1", "bebop-emulator://?telemetry_hz=5"):
    parse_link_uri(uri)
assert sorted(drivers()) == ["bebop", "bebop-emulator", "fake"], sorted(drivers())
msg = PlanMsg(drone="a", tick=0, t0=0.0, dt=0.05, n=1, nx=1, nu=1, states=[0.0, 0.0], inputs=[0.0], theta=[0.0, 0.0],
              radius_m=0.4)
assert decode(encode(msg), PlanMsg, "k", DecodeStats()) == msg
load_shot(builtin_shot("demo"))
TokenRelay("s", ["a", "b"], "a")
print("casadi" in sys.modules)
"""
    r = _run(sys.executable, "-c", code, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False", "CasADi was imported to read a URI, a message or a shot"


@pytest.mark.parametrize("tool", [("ruff", "check", "."), ("mypy",)], ids=["ruff", "mypy"])
def test_the_linters_are_clean(tool):
    r = _run(sys.executable, "-m", *tool, timeout=900)
    assert r.returncode == 0, (r.stdout + r.stderr)[-6000:]
