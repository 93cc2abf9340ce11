"""The layers as checks: the import contracts (.importlinter), no cycle between packages, a planner core without I/O,
CasADi only where a solver is built, and the linters (ruff, mypy on the pure cores) clean."""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("vehicle", "protocol", "agent", "coordinator", "bebop_bridge", "studio", "benchmarks")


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


def _contract(config: str, name: str) -> str:
    """The text of one contract section of .importlinter."""
    m = re.search(rf"^\[importlinter:contract:{name}\]\n(.*?)(?=^\[|\Z)", config, re.S | re.M)
    assert m, f"no contract {name!r} in .importlinter"
    return m[1]


def test_the_layers_contract_covers_every_package_in_one_order():
    """Every package of the project is a root package and sits in the layers contract, so that a new one cannot
    escape the order (import-linter checks only what it is told about)."""
    config = (ROOT / ".importlinter").read_text()
    packages = sorted(p.parent.name for p in ROOT.glob("*/__init__.py") if p.parent.name not in ("tests", "shots"))
    roots = re.search(r"root_packages =\n((?:[ \t]+\S+\n)+)", config)[1].split()
    assert sorted(roots) == packages
    layers = re.search(r"layers =\n((?:[ \t]+.+\n)+)", _contract(config, "layers"))[1]
    named = sorted(x.strip() for line in layers.splitlines() for x in re.split(r"[|:]", line) if x.strip())
    assert named == packages
    assert "exhaustive = true" in _contract(config, "agent")   # every module of the agent in its inner order


def test_the_layers_contract_fails_on_an_upward_import(tmp_path):
    """The contract can fail: the vehicle (the bottom layer) importing the planner breaks it."""
    import shutil as sh

    copy = tmp_path / "repo"
    for name in (*PACKAGES, ".importlinter"):
        src = ROOT / name
        (sh.copytree(src, copy / name, ignore=sh.ignore_patterns("__pycache__")) if src.is_dir()
         else sh.copy(src, copy / name))
    model = copy / "vehicle" / "model.py"
    model.write_text(model.read_text() + "\nimport agent.mpcc.planner  # noqa: E402,F401\n")
    r = subprocess.run([_script("lint-imports"), "--config", str(copy / ".importlinter"), "--no-cache"], cwd=copy,
                       capture_output=True, text=True, timeout=600, env={**os.environ, "PYTHONPATH": str(copy)})
    assert r.returncode != 0 and "BROKEN" in r.stdout and "vehicle.model -> agent.mpcc.planner" in r.stdout, r.stdout[-3000:]


_IO = re.compile(r"\bos\.(environ|getenv|chdir|system)|\bsubprocess\b|\bsocket\b|\bopen\(|\bprint\(|\bzenoh\b|"
                 r"\bPath\(|\btime\.sleep\b")


def test_the_planner_core_and_the_vehicle_do_no_io():
    found = [f"{p.parent.name}/{p.name}:{i}: {line.strip()}"
             for p in sorted([*(ROOT / "agent" / "mpcc").glob("*.py"), *(ROOT / "vehicle").glob("*.py")])
             for i, line in enumerate(p.read_text().splitlines(), 1) if _IO.search(line)]
    assert not found, "I/O in the planner core (agent/mpcc) or the vehicle:\n" + "\n".join(found)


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


@pytest.mark.slow
@pytest.mark.parametrize("tool", [("ruff", "check", "."), ("mypy",)], ids=["ruff", "mypy"])
def test_the_linters_are_clean(tool):
    r = _run(sys.executable, "-m", *tool, timeout=900)
    assert r.returncode == 0, (r.stdout + r.stderr)[-6000:]
