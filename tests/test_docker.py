"""The compose demo under a real Docker engine: build the image, `up --exit-code-from coordinator` to the shot's end.

Marked ``docker``; it runs wherever an engine answers (``source ../shared/tools/docker-engine.sh``
starts one on this machine kind, see deploy/README.md) and is skipped, saying so, only where none
is reachable, except under ``SKYRAIL_REQUIRE_DOCKER`` (CI's ``.ci/run`` sets it when it has an engine): there a missing
engine is a failure.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import MISSING_ENGINE

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "deploy" / "docker-compose.yml"
SECURE = ROOT / "deploy" / "docker-compose.secure.yml"
CERTS = ROOT / "deploy" / "certs"
IMAGE_UID = 10001   # the image's user, who reads the keys (mode 0600)
PROJECT = "skyrail-test"
BUILD_LABEL = "org.skyrail.built-by=tests/test_docker.py"

pytestmark = [pytest.mark.docker, pytest.mark.slow]


def _engine() -> str | None:
    """Why no engine can be used here, or None."""
    if shutil.which("docker") is None:
        return f"{MISSING_ENGINE}: no docker CLI (source ../shared/tools/docker-engine.sh installs and starts one)"
    r = subprocess.run(["docker", "version", "--format", "{{.Server.Version}}"], capture_output=True, text=True,
                       timeout=30)
    if r.returncode != 0:
        return f"{MISSING_ENGINE}: none reachable ({(r.stderr.strip().splitlines() or ['?'])[-1]})"
    if subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=30).returncode != 0:
        return f"{MISSING_ENGINE}: no Compose v2 plugin"
    return None


def _make_certs() -> None:
    """The secured studio's certificates in deploy/certs, as deploy/README.md (6) issues them, readable by the image's user."""
    r = subprocess.run([sys.executable, "-m", "studio.cli", "certs", str(CERTS), "--shot", "shots/demo.toml", "--host", "router",
                        "--force"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for path in [CERTS, *CERTS.iterdir()]:
        os.chown(path, IMAGE_UID, -1)


@pytest.mark.timeout(2400)
@pytest.mark.parametrize("secure", [False, True], ids=["plain", "secure"])
def test_the_compose_demo_flies_the_demo_shot_to_its_end_in_containers(secure):
    why = _engine()
    if why is not None and os.environ.get("SKYRAIL_REQUIRE_DOCKER"):   # CI (.ci/run) started an engine: it must answer
        pytest.fail(f"{why}; SKYRAIL_REQUIRE_DOCKER is set, so the docker tests may not skip")
    if why is not None:
        pytest.skip(why)
    if secure and os.geteuid() != 0:
        pytest.skip("the secured compose demo hands the keys to the image's user (uid 10001): needs root to chown them")
    build = subprocess.run(["docker", "build", "--network", "host", "-f", "deploy/Dockerfile", "-t", "skyrail:latest",
                            "--label", BUILD_LABEL, "."], cwd=ROOT, capture_output=True, text=True, timeout=1800)
    # the image this build untagged, if an earlier run of these tests built it: the engine's vfs storage keeps every
    # layer whole (some 20 GB an image), and a day of runs once filled the disk
    subprocess.run(["docker", "image", "prune", "-f", "--filter", f"label={BUILD_LABEL}"], capture_output=True, timeout=300)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    compose = ["docker", "compose", "-p", PROJECT, "-f", str(COMPOSE), *(["-f", str(SECURE)] if secure else [])]
    try:
        if secure:
            _make_certs()
        up = subprocess.run([*compose, "up", "--exit-code-from", "coordinator"], cwd=ROOT, capture_output=True,
                            text=True, timeout=900)
        out = up.stdout + up.stderr
        assert up.returncode == 0, out[-4000:]
        assert "shot complete: 400 tick(s), 0 missed deadline(s); planned: cam1 400, cam2 400" in out, out[-4000:]
        assert "agent-cam1-1 exited with code 0" in out and "agent-cam2-1 exited with code 0" in out, out[-4000:]
        if secure:
            assert "listening on tls/0.0.0.0:7447, access control for shot" in out, out[-4000:]
    finally:
        subprocess.run([*compose, "down", "-v"], cwd=ROOT, capture_output=True, timeout=300)
        if secure:
            shutil.rmtree(CERTS, ignore_errors=True)
