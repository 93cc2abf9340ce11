"""The compose demo under a real Docker engine: build the image, `up --exit-code-from coordinator` to the shot's end.

Marked ``docker``; it runs wherever an engine answers (``source ../shared/tools/docker-engine.sh``
starts one on this machine kind, see deploy/README.md) and is skipped, saying so, only where none
is reachable.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "deploy" / "docker-compose.yml"
PROJECT = "skyrail-test"

pytestmark = pytest.mark.docker


def _engine() -> str | None:
    """Why no engine can be used here, or None."""
    if shutil.which("docker") is None:
        return "no docker CLI (source ../shared/tools/docker-engine.sh installs and starts one)"
    r = subprocess.run(["docker", "version", "--format", "{{.Server.Version}}"], capture_output=True, text=True,
                       timeout=30)
    if r.returncode != 0:
        return f"no Docker engine reachable ({(r.stderr.strip().splitlines() or ['?'])[-1]})"
    if subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=30).returncode != 0:
        return "no Compose v2 plugin"
    return None


@pytest.mark.timeout(2400)
def test_the_compose_demo_flies_the_demo_shot_to_its_end_in_containers():
    why = _engine()
    if why is not None:
        pytest.skip(why)
    build = subprocess.run(["docker", "build", "--network", "host", "-f", "deploy/Dockerfile", "-t", "skyrail:latest",
                            "."], cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    compose = ["docker", "compose", "-p", PROJECT, "-f", str(COMPOSE)]
    try:
        up = subprocess.run([*compose, "up", "--exit-code-from", "coordinator"], cwd=ROOT, capture_output=True,
                            text=True, timeout=900)
        out = up.stdout + up.stderr
        assert up.returncode == 0, out[-4000:]
        assert "shot complete: 400 tick(s), 0 missed deadline(s); planned: cam1 400, cam2 400" in out, out[-4000:]
        assert "agent-cam1-1 exited with code 0" in out and "agent-cam2-1 exited with code 0" in out, out[-4000:]
    finally:
        subprocess.run([*compose, "down", "-v"], cwd=ROOT, capture_output=True, timeout=300)
