"""Checks of the deployment (deploy/).

The compose file, the Zenoh configurations, the image recipe, and the compose services run as local processes.

No Docker engine exists on these machines, so nothing here builds an image or starts a
container. Instead: the compose file is validated against the Compose specification
(check-jsonschema's vendored schema, offline); what the schema cannot see (references between
services, the shot's drones, config files, ports, paths inside the image) is checked here; the
Zenoh config files open real sessions on loopback; and every compose service's command line is
run as a local OS process, with only the router's endpoint rewritten to a free loopback port,
while the demo shot is flown to the end.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path, PurePosixPath
from typing import Any

import pytest
from ruamel.yaml import YAML

from helpers import wait_until
from protocol.shot import load_shot
from protocol.zenoh_glue import zenoh_config
from studio.run.cluster import free_port

pytestmark = pytest.mark.slow   # real processes over Zenoh

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
COMPOSE = DEPLOY / "docker-compose.yml"
DOCKERFILE = DEPLOY / "Dockerfile"
ZENOH_DIR = DEPLOY / "zenoh"
ROUTER_PORT = 7447
ROUTER_HOST = "router"  # the router's service name, which is its host name on the compose network
HUNG_NOTICED_S = 2.0  # the issue: a hung agent is noticed within 2 s


# --------------------------------------------------------------------------- reading the files
def load_compose(path: Path = COMPOSE) -> dict[str, Any]:
    """The compose file as plain data, YAML anchors and merge keys resolved (as Compose does)."""
    return YAML(typ="safe").load(path.read_text())


COMPOSE_DATA = load_compose()
SERVICES: dict[str, dict[str, Any]] = COMPOSE_DATA["services"]


def argv_of(service: dict[str, Any]) -> list[str]:
    """A service's command as argv: a string command is split like Compose does (shell words, no shell)."""
    cmd = service.get("command")
    if isinstance(cmd, str):
        return shlex.split(cmd)
    return list(cmd or [])


def options(argv: list[str], flag: str) -> list[str]:
    """Every value given to `flag` (``--flag VALUE`` or ``--flag=VALUE``) in argv."""
    out = []
    for i, a in enumerate(argv):
        if a == flag and i + 1 < len(argv):
            out.append(argv[i + 1])
        elif a.startswith(flag + "="):
            out.append(a.split("=", 1)[1])
    return out


def option(argv: list[str], flag: str) -> str | None:
    values = options(argv, flag)
    assert len(values) <= 1, f"{flag} given {len(values)} times in {argv}"
    return values[0] if values else None


SERVICES_ARGV = {n: argv_of(s) for n, s in SERVICES.items()}


def subcommand(name: str) -> str:
    return argv_of(SERVICES[name])[1]


def services_running(sub: str) -> dict[str, list[str]]:
    """``service name -> argv`` of the services whose command is ``skyrail <sub> ...``."""
    return {n: argv_of(s) for n, s in SERVICES.items() if argv_of(s)[1:2] == [sub]}


def dockerfile_instructions() -> list[tuple[str, str]]:
    """``(INSTRUCTION, arguments)`` of the Dockerfile, continuation lines joined, comments dropped."""
    lines: list[str] = []
    pending = ""
    for raw in DOCKERFILE.read_text().splitlines():
        s = raw.strip()
        if not pending and (not s or s.startswith("#")):
            continue
        if pending and s.startswith("#"):
            continue
        if s.endswith("\\"):
            pending += s[:-1] + " "
            continue
        lines.append(pending + s)
        pending = ""
    out = []
    for line in lines:
        instr, _, rest = line.partition(" ")
        out.append((instr.upper(), rest.strip()))
    return out


def dockerfile(instr: str) -> list[str]:
    return [rest for i, rest in dockerfile_instructions() if i == instr]


WORKDIR = PurePosixPath(dockerfile("WORKDIR")[-1])


def dockerfile_env() -> dict[str, str]:
    env: dict[str, str] = {}
    for rest in dockerfile("ENV"):
        for word in shlex.split(rest):
            key, _, value = word.partition("=")
            env[key] = value
    return env


def repo_path(arg: str) -> Path:
    """Where a relative path of a command line (resolved in the image's WORKDIR) is in this checkout.

    The image's working directory is a copy of the checkout (``COPY . .``), and the compose file's
    bind mounts put checkout folders at the same places, so a relative path names the same file.
    """
    assert not PurePosixPath(arg).is_absolute(), f"{arg}: use a path relative to {WORKDIR} (the checkout)"
    return REPO / arg


# --------------------------------------------------------------------------- (1) the schema
def check_jsonschema(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "check_jsonschema", "--builtin-schema", "vendor.compose-spec",
                           str(path)], capture_output=True, text=True, timeout=60)


def test_compose_file_validates_against_the_compose_specification():
    r = check_jsonschema(COMPOSE)
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_schema_check_catches_a_broken_compose_file(tmp_path):
    """The validator really validates: a copy with a string `ports` and an unknown key is rejected."""
    broken = load_compose()
    broken["services"]["router"]["ports"] = "7447:7447"
    broken["services"]["router"]["bogus_key"] = True
    bad = tmp_path / "bad.yml"
    bad.write_text(json.dumps(broken))  # JSON is YAML
    r = check_jsonschema(bad)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "bogus_key" in r.stdout + r.stderr


# --------------------------------------------------------------------------- (2) what the schema cannot check
def test_every_service_command_is_a_plain_skyrail_command_line():
    for name, service in SERVICES.items():
        argv = argv_of(service)
        assert argv[:1] == ["skyrail"], f"{name}: command {argv} does not start with skyrail"
        assert len(argv) >= 2 and not argv[1].startswith("-"), f"{name}: no sub-command in {argv}"
        assert "entrypoint" not in service, f"{name}: the image's entrypoint runs `skyrail ...` command lines as they are"


def test_the_compose_file_has_every_part_of_the_demo():
    subs = sorted(subcommand(n) for n in SERVICES)
    for sub in ("router", "coordinator", "scene", "agent", "monitor"):
        assert sub in subs, f"no `skyrail {sub}` service"
    assert subs.count("router") == 1


def test_every_depends_on_target_exists_and_health_conditions_have_a_healthcheck():
    for name, service in SERVICES.items():
        deps = service.get("depends_on") or {}
        if isinstance(deps, list):
            deps = {d: {"condition": "service_started"} for d in deps}
        for target, spec in deps.items():
            assert target in SERVICES, f"{name} depends on {target!r}, which is not a service"
            assert target != name, f"{name} depends on itself"
            if (spec or {}).get("condition") == "service_healthy":
                assert "healthcheck" in SERVICES[target], f"{name} waits for {target} to be healthy, which has no healthcheck"


def test_everything_but_the_router_starts_after_the_router_is_healthy():
    (router_name,) = services_running("router")
    for name, service in SERVICES.items():
        if name == router_name:
            continue
        deps = service.get("depends_on") or {}
        assert isinstance(deps, dict) and deps.get(router_name, {}).get("condition") == "service_healthy", \
            f"{name} does not wait for the router to be healthy"


def test_every_drone_of_the_shot_has_exactly_one_agent_service():
    shots = {option(argv, "--shot") for argv in SERVICES_ARGV.values() if option(argv, "--shot")}
    assert shots, "no service names a shot"
    agents = services_running("agent")
    for shot_arg in shots:
        shot = load_shot(repo_path(shot_arg))
        drones = {d.name for d in shot.drones}
        flown = [option(argv, "--drone") for argv in agents.values() if option(argv, "--shot") == shot_arg]
        assert sorted(flown) == sorted(drones), f"{shot_arg}: drones {sorted(drones)}, agent services for {sorted(flown)}"
        for sub in ("coordinator", "scene"):
            mine = [n for n, argv in services_running(sub).items() if option(argv, "--shot") == shot_arg]
            assert len(mine) == 1, f"{shot_arg}: {len(mine)} {sub} services"
    for name, argv in agents.items():
        assert option(argv, "--shot") in shots and option(argv, "--drone"), f"{name}: {argv}"
        link = option(argv, "--link")
        assert link is None or link.startswith("fake://"), f"{name}: the compose demo flies simulated twins, not {link}"



def test_every_config_file_a_service_names_exists_in_deploy_zenoh():
    named = set()
    for name, argv in SERVICES_ARGV.items():
        for cfg in options(argv, "--config"):
            path = repo_path(cfg)
            assert path.is_file(), f"{name}: --config {cfg}: no such file ({path})"
            assert path.parent == ZENOH_DIR, f"{name}: --config {cfg} is not in deploy/zenoh"
            named.add(path.name)
    assert {"router.json5", "client.json5"} <= named


def test_bind_mounts_put_checkout_folders_where_the_command_lines_expect_them():
    """A bind mount ``SRC:DST`` must make DST (in the image's WORKDIR) the checkout folder SRC, or the
    paths the command lines use would mean something else in the container than in a checkout."""
    for name, service in SERVICES.items():
        for vol in service.get("volumes", []):
            if isinstance(vol, dict):
                src, dst, kind = vol.get("source"), vol["target"], vol.get("type")
            else:
                src, dst = vol.split(":")[:2]
                kind = "bind" if src.startswith((".", "/")) else "volume"
            if kind != "bind":
                assert src in COMPOSE_DATA.get("volumes", {}), f"{name}: volume {src!r} is not declared"
                continue
            rel = PurePosixPath(dst).relative_to(WORKDIR)
            assert (DEPLOY / src).resolve() == (REPO / rel).resolve(), f"{name}: {vol} does not mirror the checkout"


def test_router_endpoints_ports_and_healthcheck_agree():
    ((router_name, router_argv),) = services_running("router").items()
    router = SERVICES[router_name]
    assert option(router_argv, "--listen") == f"tcp/0.0.0.0:{ROUTER_PORT}"
    assert router_name == ROUTER_HOST
    assert any(str(p).split(":")[-1] == str(ROUTER_PORT) for p in router.get("ports", [])), "7447 is not published"
    assert str(ROUTER_PORT) in " ".join(router["healthcheck"]["test"]), "the healthcheck does not probe the router's port"
    for name, argv in SERVICES_ARGV.items():
        if name == router_name:
            continue
        assert options(argv, "--connect") == [f"tcp/{ROUTER_HOST}:{ROUTER_PORT}"], f"{name} does not connect to the router"


def test_router_healthcheck_probes_a_listening_port_and_fails_without_one():
    test = SERVICES["router"]["healthcheck"]["test"]
    assert test[0] == "CMD" and test[1] == "python"
    code = test[test.index("-c") + 1]
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        port = srv.getsockname()[1]
        probe = code.replace(str(ROUTER_PORT), str(port))
        assert subprocess.run([sys.executable, "-c", probe], capture_output=True, timeout=10).returncode == 0
    # the port is closed now
    assert subprocess.run([sys.executable, "-c", probe], capture_output=True, timeout=10).returncode != 0


def test_the_solver_cache_is_a_volume_at_skyrail_cache():
    env = dockerfile_env()
    cache = env["SKYRAIL_CACHE"]
    assert cache in " ".join(dockerfile("VOLUME")), "the Dockerfile does not declare the cache as a volume"
    for name, service in SERVICES.items():
        if subcommand(name) != "agent":
            continue
        assert service.get("environment", {}).get("SKYRAIL_CACHE", cache) == cache
        mounts = {v.split(":")[1]: v.split(":")[0] for v in service["volumes"] if isinstance(v, str)}
        assert mounts.get(cache) in COMPOSE_DATA["volumes"], f"{name}: no named volume at {cache}"


def test_the_image_recipe():
    (base,) = dockerfile("FROM")
    assert re.fullmatch(r"python:3\.11-slim(-\w+)?", base), base
    runs = " ".join(dockerfile("RUN"))
    assert "gcc" in runs and "libc6-dev" in runs, "gcc (and the C headers) must be in the image: the solver compiles at run time"
    instrs = dockerfile_instructions()
    assert instrs[-1][0] == "COPY" and instrs[-1][1].split()[0] == ".", "the checkout's copy must be the last layer"
    assert str(WORKDIR) in dockerfile_env().get("PYTHONPATH", "").split(":"), "skyrail does not run from the checkout"
    users = dockerfile("USER")
    assert users and users[-1] not in ("root", "0"), "the image must run as a non-root user"
    names = [i for i, _ in instrs]
    assert names.index("USER") > max(i for i, x in enumerate(names) if x == "RUN"), "USER must come after the last RUN"
    assert json.loads(dockerfile("ENTRYPOINT")[-1]) == ["skyrail-entrypoint"]


def test_the_dependency_layer_lists_the_projects_dependencies():
    """The image installs its dependencies from deploy/requirements.txt before copying the sources: the same list as
    pyproject.toml's, so the image has what ``pip install .`` needs (its ``pip check`` would fail on a missing one)."""
    import tomllib

    assert any("deploy/requirements.txt" in c for c in dockerfile("COPY"))
    assert any("pip install -r /tmp/requirements.txt" in r for r in dockerfile("RUN"))
    instrs = [i for i, _ in dockerfile_instructions()]
    copies = [i for i, x in enumerate(instrs) if x == "COPY"]
    assert len(copies) == 2 and instrs[copies[0] + 1] == "RUN", "the dependencies' layer must come before the checkout"
    listed = [ln.strip() for ln in (DEPLOY / "requirements.txt").read_text().splitlines()
              if ln.strip() and not ln.startswith("#")]
    expected = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    assert listed == expected, "deploy/requirements.txt differs from pyproject.toml's [project] dependencies"


def test_the_image_entrypoint_runs_skyrail_command_lines_as_they_are(tmp_path):
    """The entrypoint script the Dockerfile writes: ``IMAGE demo`` and ``IMAGE skyrail demo`` both run ``skyrail demo``."""
    (run,) = [r for r in dockerfile("RUN") if "skyrail-entrypoint" in r and "printf" in r]
    script = tmp_path / "skyrail-entrypoint"
    make = run.split(" > /usr/local/bin/skyrail-entrypoint", 1)[0] + f" > {shlex.quote(str(script))}"
    subprocess.run(["sh", "-c", make], check=True, timeout=10)
    fake = tmp_path / "bin" / "skyrail"
    fake.parent.mkdir()
    fake.write_text('#!/bin/sh\necho "skyrail called with: $*"\n')
    fake.chmod(0o755)
    env = dict(os.environ, PATH=f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    for args in (["demo", "--out", "x y"], ["skyrail", "demo", "--out", "x y"]):
        out = subprocess.run(["sh", str(script), *args], env=env, capture_output=True, text=True, timeout=10)
        assert out.stdout.strip() == "skyrail called with: demo --out x y", (args, out)


def test_the_images_skyrail_is_the_checkouts_command_line(tmp_path):
    """``skyrail`` in the image (the script the Dockerfile writes) runs the command line of the checkout it is given
    on PYTHONPATH: here this checkout's, whose ``--help`` lists the subcommands."""
    (run,) = [r for r in dockerfile("RUN") if "/usr/local/bin/skyrail " in r + " " and "printf" in r]
    script = tmp_path / "skyrail"
    make = run.split(" > /usr/local/bin/skyrail", 1)[0] + f" > {shlex.quote(str(script))}"
    subprocess.run(["sh", "-c", make], check=True, timeout=10)
    python = tmp_path / "bin" / "python"   # the image's python
    python.parent.mkdir()
    python.symlink_to(sys.executable)
    env = dict(os.environ, PATH=f"{python.parent}{os.pathsep}{os.environ['PATH']}", PYTHONPATH=str(REPO))
    out = subprocess.run(["sh", str(script), "--help"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "demo" in out.stdout and "agent" in out.stdout, out


def _glob(pattern: str) -> re.Pattern[str]:
    """A .dockerignore pattern as a regex: ``**`` spans folders, ``*`` and ``?`` stay within one."""
    out, i = "", 0
    while i < len(pattern):
        if pattern.startswith("**/", i):
            out, i = out + "(?:.*/)?", i + 3
        elif pattern.startswith("**", i):
            out, i = out + ".*", i + 2
        elif pattern[i] == "*":
            out, i = out + "[^/]*", i + 1
        elif pattern[i] == "?":
            out, i = out + "[^/]", i + 1
        elif pattern[i] == "[" and "]" in pattern[i:]:
            j = pattern.index("]", i)
            out, i = out + pattern[i:j + 1], j + 1
        else:
            out, i = out + re.escape(pattern[i]), i + 1
    return re.compile(out + r"\Z")


def _ignored(rel: str, patterns: list[str]) -> bool:
    """Whether .dockerignore excludes `rel`, itself or through a folder above it (Docker's rules without `!`)."""
    parts = rel.split("/")
    prefixes = ["/".join(parts[:i]) for i in range(1, len(parts) + 1)]
    return any(_glob(p.strip("/")).match(prefix) for p in patterns for prefix in prefixes)


def test_dockerignore_keeps_what_the_image_needs_and_drops_the_rest():
    patterns = [ln.strip() for ln in (REPO / ".dockerignore").read_text().splitlines()
                if ln.strip() and not ln.startswith("#")]
    assert not any(p.startswith("!") for p in patterns), "update _ignored() for exceptions"
    needed = ["pyproject.toml", "README.md", "shots/demo.toml", "deploy/zenoh/client.json5",
              "deploy/zenoh/router.json5", "protocol/shot.py", "agent/mpcc/solver.py", "studio/cli.py",
              "coordinator/router.py", "bebop_bridge/link.py", "benchmarks/solve_time.py"]
    for rel in needed:
        assert (REPO / rel).exists(), rel
        assert not _ignored(rel, patterns), f".dockerignore drops {rel}, which the image needs"
    for rel in (".git/HEAD", "tests/test_deploy.py", "protocol/__pycache__/shot.cpython-311.pyc",
                "skyrail.egg-info/PKG-INFO", ".hypothesis/x", "tests/.hypothesis/x", "skyrail-out/metrics.json",
                "deploy/docker-compose.yml", "deploy/docker-compose.secure.yml", "deploy/certs/cam1.key"):
        assert _ignored(rel, patterns), f".dockerignore keeps {rel}"


def _cli_parser():
    from studio.cli import build_parser

    return build_parser()


def _parse(line_argv: list[str], where: str):
    """Parse a ``skyrail ...`` argv with the real CLI's parser; fail with `where` instead of exiting."""
    import contextlib
    import io

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return _cli_parser().parse_args(line_argv[1:])
    except SystemExit:
        pytest.fail(f"{where}: `{shlex.join(line_argv)}` does not parse: {err.getvalue().strip()}")


def test_every_compose_command_line_parses_with_the_real_cli():
    from bebop_bridge.link import parse_link_uri

    for name, argv in SERVICES_ARGV.items():
        args = _parse(argv, f"service {name}")
        if getattr(args, "link", None):
            parse_link_uri(args.link)


def test_the_secure_override_gives_every_service_tls_and_its_own_certificates(tmp_path):
    """deploy/docker-compose.secure.yml: every service of the demo, its command the plain one with tls/ endpoints and
    --secure (the router also --shot, the shot of the others), the certificates mounted read-only, and each
    command line parses with the real CLI; merged onto the base file it still validates."""
    secure_path = DEPLOY / "docker-compose.secure.yml"
    secure = load_compose(secure_path)["services"]
    assert set(secure) == set(SERVICES)
    shot = option(SERVICES_ARGV["coordinator"], "--shot")
    for name, service in secure.items():
        argv = argv_of(service)
        plain = SERVICES_ARGV[name]
        assert argv[:2] == plain[:2], name
        assert option(argv, "--secure") == "deploy/certs", name
        assert "./certs:/opt/skyrail/deploy/certs:ro" in service["volumes"], name
        assert option(argv, "--shot") == shot, name
        eps = options(argv, "--listen" if name == "router" else "--connect")
        assert eps and all(e.startswith("tls/") for e in eps), (name, eps)
        _parse(argv, f"secure service {name}")
    merged = dict(COMPOSE_DATA)
    merged["services"] = {n: {**s, "command": secure[n]["command"], "volumes": [*s.get("volumes", []), *secure[n]["volumes"]]}
                          for n, s in COMPOSE_DATA["services"].items()}
    out = tmp_path / "merged.yml"
    out.write_text(json.dumps(merged))
    r = check_jsonschema(out)
    assert r.returncode == 0, r.stdout + r.stderr


def bebop_variant_text() -> str:
    """The compose file with its commented Bebop services uncommented (renamed ``bebop-agent-...`` beside the fake ones)."""
    out, in_block = [], False
    for line in COMPOSE.read_text().splitlines():
        in_block = in_block or "Real Bebop 2 drones" in line
        service = re.match(r"^  # (agent-[\w-]+:.*)$", line) if in_block else None
        body = re.match(r"^  #   (\S.*)$", line) if in_block else None
        if service:
            out.append("  bebop-" + service.group(1))
        elif body:
            out.append("    " + body.group(1))
        else:
            out.append(line)
    return "\n".join(out) + "\n"


def test_the_commented_bebop_variant_is_valid_and_real(tmp_path):
    """The commented services for real Bebops, uncommented: the file still validates, each runs `skyrail agent` on
    bebop://192.168.42.1 with host networking and no restart, one per drone of the shot, and its command line parses."""
    variant = tmp_path / "bebop.yml"
    variant.write_text(bebop_variant_text())
    r = check_jsonschema(variant)
    assert r.returncode == 0, r.stdout + r.stderr
    services = {n: s for n, s in load_compose(variant)["services"].items() if n.startswith("bebop-")}
    assert services, "no commented Bebop variant in the compose file"
    shot = load_shot(repo_path(option(SERVICES_ARGV["coordinator"], "--shot")))
    drones = []
    for name, s in services.items():
        argv = argv_of(s)
        assert argv[:2] == ["skyrail", "agent"], (name, argv)
        assert option(argv, "--link") == "bebop://192.168.42.1", (name, argv)
        assert s.get("network_mode") == "host" and "networks" not in s and "ports" not in s, name
        assert s.get("restart") == "no", f"{name}: a real drone's agent must not restart on its own"
        assert "depends_on" not in s, f"{name} runs on the drone's machine, without the router's service"
        assert repo_path(option(argv, "--config")).is_file()
        drones.append(option(argv, "--drone"))
        from bebop_bridge.link import parse_link_uri

        args = _parse(argv, f"commented service {name}")
        assert parse_link_uri(args.link)[:3] == ("bebop", "192.168.42.1", 44444)
    assert sorted(drones) == sorted(d.name for d in shot.drones)
    assert "--realtime" in COMPOSE.read_text().split("Real Bebop 2 drones", 1)[1]


def _readme_command_lines() -> list[tuple[str, list[str]]]:
    """Every ``skyrail SUBCOMMAND ...`` in deploy/README.md: in code blocks (continuations joined) and in inline code."""
    text = (DEPLOY / "README.md").read_text()
    chunks: list[str] = []
    for block in re.findall(r"^ *```[a-z]*\n(.*?)^ *```", text, re.S | re.M):
        chunks += block.replace("\\\n", " ").splitlines()
    prose = re.sub(r"^ *```[a-z]*\n.*?^ *```", "", text, flags=re.S | re.M)
    chunks += [span for span in re.findall(r"`([^`]+)`", prose.replace("\n", " ")) if "..." not in span]
    subs = set(_cli_parser()._subparsers._group_actions[0].choices)
    found = []
    for chunk in chunks:
        if not re.search(r"\bskyrail [a-z]", chunk):
            continue
        tokens = shlex.split(chunk, comments=True)
        for i, tok in enumerate(tokens):
            if tok == "skyrail" and i + 1 < len(tokens) and tokens[i + 1] in subs and len(tokens) - i > 2:
                found.append((chunk.strip(), tokens[i:]))
    return found


def test_every_command_line_in_the_deploy_readme_parses_with_the_real_cli():
    lines = _readme_command_lines()
    assert len(lines) >= 15, [c for c, _ in lines]
    subs_seen = set()
    for chunk, argv in lines:
        args = _parse(argv, "deploy/README.md")
        subs_seen.add(args.command)
        for flag in ("config",):
            value = getattr(args, flag, None)
            if value:
                assert repo_path(value).is_file(), f"deploy/README.md: {chunk}: no file {value}"
        if getattr(args, "shot", None) and str(args.shot).endswith(".toml"):
            assert repo_path(args.shot).is_file(), f"deploy/README.md: {chunk}: no shot {args.shot}"
    assert {"router", "coordinator", "scene", "agent", "monitor", "pilot", "set"} <= subs_seen


# --------------------------------------------------------------------------- (3) the Zenoh configs
def loopback_copy(name: str, port: int, folder: Path) -> Path:
    """A copy of deploy/zenoh/NAME with its endpoints moved to 127.0.0.1:PORT (nothing else changed)."""
    text = (ZENOH_DIR / name).read_text()
    new = text.replace(f"0.0.0.0:{ROUTER_PORT}", f"127.0.0.1:{port}").replace(f"{ROUTER_HOST}:{ROUTER_PORT}", f"127.0.0.1:{port}")
    assert new != text, f"{name}: no endpoint to rewrite"
    out = folder / name
    out.write_text(new)
    return out


def cfg_get(cfg, key: str) -> Any:
    return json.loads(cfg.get_json(key))


@pytest.mark.parametrize("name, mode", [("router.json5", "router"), ("client.json5", "client")])
def test_zenoh_config_files_load_through_zenoh_config(name, mode):
    cfg = zenoh_config(config_file=ZENOH_DIR / name)
    assert cfg_get(cfg, "mode") == mode
    assert cfg_get(cfg, "scouting/multicast/enabled") is False
    assert cfg_get(cfg, "scouting/delay") == 0
    lease = cfg_get(cfg, "transport/link/tx/lease")
    keep_alive = cfg_get(cfg, "transport/link/tx/keep_alive")
    # a hung process is dropped after about 0.75-1 x its lease (measured, NOTES-zenoh.md)
    assert lease <= HUNG_NOTICED_S * 1000 * 0.75, f"{name}: lease {lease} ms is too long to notice a hang within 2 s"
    assert keep_alive >= 3 and lease / keep_alive >= 100, f"{name}: keep_alive {keep_alive} for lease {lease}"
    endpoints = cfg_get(cfg, "listen/endpoints" if mode == "router" else "connect/endpoints")
    assert endpoints == [f"tcp/0.0.0.0:{ROUTER_PORT}" if mode == "router" else f"tcp/{ROUTER_HOST}:{ROUTER_PORT}"]
    # the router's own command (mode forced) and a client's (flags override the file)
    forced = zenoh_config(mode=mode, config_file=ZENOH_DIR / name, **(
        {"listen": ["tcp/127.0.0.1:7999"]} if mode == "router" else {"connect": ["tcp/10.0.0.1:7447"]}))
    assert cfg_get(forced, "transport/link/tx/lease") == lease


def test_a_client_from_client_json5_waits_for_a_router_that_starts_late(tmp_path):
    """connect/timeout_ms: a client opened before its router retries until the router is up (start order is free)."""
    import threading

    import zenoh

    port = free_port()
    client_file = loopback_copy("client.json5", port, tmp_path)
    router_file = loopback_copy("router.json5", port, tmp_path)
    result: dict[str, Any] = {}

    def open_client() -> None:
        try:
            result["session"] = zenoh.open(zenoh_config(config_file=client_file))
        except Exception as exc:  # noqa: BLE001 - reported below
            result["error"] = exc

    th = threading.Thread(target=open_client)
    th.start()
    th.join(1.5)  # the router starts late: the client is still opening, neither connected nor failed
    assert th.is_alive() and not result, f"the client did not wait for its router: {result}"
    router = zenoh.open(zenoh_config(mode="router", config_file=router_file))
    try:
        th.join(15)
        assert not th.is_alive(), "the client did not connect within 15 s of the router's start"
        assert "error" not in result, result.get("error")
        result["session"].close()
    finally:
        router.close()


_HOLDER = textwrap.dedent("""
    import sys, time, zenoh
    from protocol.zenoh_glue import zenoh_config
    session = zenoh.open(zenoh_config(config_file=sys.argv[1]))
    token = session.liveliness().declare_token("skyrail/deploy-test/agents/cam1")
    pub = session.declare_publisher("skyrail/deploy-test/hello")
    print("ready", flush=True)
    while True:
        pub.put(b"hi")
        time.sleep(0.05)
""")


@pytest.fixture
def procs() -> Iterator[list[subprocess.Popen]]:
    """Subprocesses to clean up whatever happens: SIGCONT (they may be stopped), SIGTERM, then SIGKILL."""
    made: list[subprocess.Popen] = []
    yield made
    stop_all(made)


def stop_all(made: list[subprocess.Popen], grace_s: float = 5.0) -> None:
    for p in made:
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGCONT)
                p.terminate()
            except ProcessLookupError:
                pass
    end = time.monotonic() + grace_s
    for p in made:
        try:
            p.wait(max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
        for f in (p.stdin, p.stdout, p.stderr):
            if f is not None:
                f.close()


def test_zenoh_configs_open_real_sessions_and_a_hung_client_is_noticed_at_the_files_lease(tmp_path, procs):
    """Router from router.json5, two clients from client.json5 (endpoints moved to loopback): data flows
    through the router, and a client frozen with SIGSTOP loses its liveliness token at the lease of the file
    (which test_zenoh_config_files_load_through_zenoh_config holds short enough for 2 s), not Zenoh's default."""
    import zenoh

    port = free_port()
    router_file = loopback_copy("router.json5", port, tmp_path)
    client_file = loopback_copy("client.json5", port, tmp_path)
    router = zenoh.open(zenoh_config(mode="router", config_file=router_file))
    watcher = None
    try:
        watcher = zenoh.open(zenoh_config(config_file=client_file))
        events: list[str] = []
        got: list[bytes] = []
        watcher.liveliness().declare_subscriber(
            "skyrail/deploy-test/agents/*", lambda s: events.append(str(s.kind)), history=True)
        watcher.declare_subscriber("skyrail/deploy-test/hello", lambda s: got.append(s.payload.to_bytes()))

        holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(client_file)], cwd=REPO,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(holder)
        assert holder.stdout.readline().strip() == "ready", holder.stderr.read() if holder.poll() is not None else ""
        wait_until(lambda: got, 5, "data from the client through the router")
        wait_until(lambda: any("PUT" in k for k in events), 5, "the client's liveliness token")

        holder.send_signal(signal.SIGSTOP)
        # noticed at the file's lease (<= 1.5 s, checked above), not at Zenoh's default 10 s (after 7.5-10 s):
        # the bound tells the two apart with room for a busy machine; the figure itself is in NOTES-zenoh.md
        wait_until(lambda: any("DELETE" in k for k in events), 5, "the frozen client's token to go (its lease)")
    finally:
        if watcher is not None:
            watcher.close()
        router.close()


# --------------------------------------------------------------------------- (4) the services as local processes
SHOT_TIMEOUT_S = 100.0  # the demo shot (400 lockstep ticks) takes about 7-15 s here; bounded well below 2 min
HEALTHY_TIMEOUT_S = 20.0  # the router's healthcheck: retries x interval + start period in the compose file


def assert_the_cli_runs() -> None:
    """`skyrail agent --help` works as a process: a broken CLI fails here with its own error, not later in a service log."""
    r = subprocess.run([sys.executable, "-m", "studio.cli", "agent", "--help"], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, f"`skyrail agent --help` exited {r.returncode}:\n{r.stderr[-2000:]}"


def local_argv(argv: list[str], port: int) -> list[str]:
    """A compose command line as a local process: ``python -m studio.cli`` for ``skyrail``, and the router's
    endpoints (``tcp/0.0.0.0:7447`` it listens on, ``tcp/router:7447`` the others connect to) moved to
    ``tcp/127.0.0.1:PORT``. Nothing else changes."""
    assert argv[0] == "skyrail"
    moved = {f"tcp/0.0.0.0:{ROUTER_PORT}": f"tcp/127.0.0.1:{port}",
             f"tcp/{ROUTER_HOST}:{ROUTER_PORT}": f"tcp/127.0.0.1:{port}"}
    return [sys.executable, "-m", "studio.cli", *(moved.get(a, a) for a in argv[1:])]


class Service:
    """One compose service run as a local process, its output in a file (never a pipe that could fill up)."""

    def __init__(self, name: str, argv: list[str], log_dir: Path) -> None:
        self.name = name
        self.argv = argv
        self.log_path = log_dir / f"{name}.log"
        with open(self.log_path, "wb") as fh:
            self.proc = subprocess.Popen(argv, cwd=REPO, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                         env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)

    def log(self, lines: int = 20) -> str:
        text = self.log_path.read_text(errors="replace").splitlines()
        return "\n".join(text[-lines:])

    def describe(self) -> str:
        return f"{self.name} (rc={self.proc.poll()}): {' '.join(self.argv[3:])}\n{self.log()}"


def wait_healthy(test: list[str], port: int, router: Service) -> None:
    """Run the router's compose healthcheck (its port moved like the endpoints) until it passes, as depends_on does."""
    assert test[0] == "CMD"
    probe = [sys.executable if a == "python" else a.replace(str(ROUTER_PORT), str(port)) for a in test[1:]]
    end = time.monotonic() + HEALTHY_TIMEOUT_S
    while subprocess.run(probe, capture_output=True, timeout=10).returncode != 0:
        assert router.proc.poll() is None, f"the router exited: {router.describe()}"
        assert time.monotonic() < end, f"the router was not healthy after {HEALTHY_TIMEOUT_S:.0f} s: {router.describe()}"
        time.sleep(0.2)


def stop_services(services: list[Service], grace_s: float = 5.0) -> dict[str, int]:
    """SIGTERM every running service (SIGCONT first), SIGKILL those still running after `grace_s`; their exit codes."""
    for s in services:
        if s.proc.poll() is None:
            try:
                os.kill(s.proc.pid, signal.SIGCONT)
                s.proc.terminate()
            except ProcessLookupError:
                pass
    end = time.monotonic() + grace_s
    for s in services:
        try:
            s.proc.wait(max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            s.proc.kill()
            s.proc.wait(10)
    return {s.name: s.proc.returncode for s in services}


async def _fly(shot, port: int, log_dir: Path) -> dict[str, Any]:
    """Start the compose services as local processes, observe the shot to its end, stop them; what was seen."""
    import zenoh

    from protocol.zenoh_glue import AsyncBridge
    from studio.run.launcher import Collector

    ticks = shot.ticks
    (router_name,) = services_running("router")
    started: list[Service] = []
    seen: dict[str, Any] = {"monitor_once": None}
    session = None
    try:
        router = Service(router_name, local_argv(SERVICES_ARGV[router_name], port), log_dir)
        started.append(router)
        await asyncio.to_thread(wait_healthy, SERVICES[router_name]["healthcheck"]["test"], port, router)
        # an observer of the run, like `skyrail demo`'s collector: the true states, inputs and rounds
        session = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        with AsyncBridge(session) as bridge:
            col = Collector(shot, bridge)
            # the others start together once the router is healthy (depends_on: service_healthy)
            for name in SERVICES:
                if name != router_name:
                    started.append(Service(name, local_argv(SERVICES_ARGV[name], port), log_dir))
            by_name = {s.name: s for s in started}
            (coord_name,) = services_running("coordinator")
            coordinator = by_name[coord_name]
            probe = None
            end = time.monotonic() + SHOT_TIMEOUT_S
            while coordinator.proc.poll() is None:
                await asyncio.sleep(0.05)
                col.drain()
                for s in started:
                    assert s is coordinator or s.proc.poll() is None, f"a service stopped during the shot: {s.describe()}"
                assert time.monotonic() < end, (f"the shot did not end within {SHOT_TIMEOUT_S:.0f} s "
                                                f"({len(col.rounds)} of {ticks} ticks): {coordinator.describe()}")
                if probe is None and len(col.rounds) >= 20:
                    # an operator's view during the shot, from outside the compose project
                    probe = subprocess.Popen(local_argv(["skyrail", "monitor", "--once", "--json", "--connect",
                                                         f"tcp/{ROUTER_HOST}:{ROUTER_PORT}"], port),
                                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                    seen["monitor_ticks_before"] = len(col.rounds)
            # the last traces may trail the coordinator's exit by a few ms
            t_exit = time.monotonic()
            while col.missing_traces(ticks) and time.monotonic() - t_exit < 5.0:
                await asyncio.sleep(0.05)
                col.drain()
            col.drain()
            if probe is not None:
                out, err = await asyncio.to_thread(probe.communicate, timeout=30)
                seen["monitor_once"] = (probe.returncode, out, err)
            seen["coordinator_rc"] = coordinator.proc.returncode
            seen["coordinator_log"] = coordinator.log_path.read_text(errors="replace")
            seen["still_running"] = [s.name for s in started if s.proc.poll() is None]
            seen["rounds"] = dict(col.rounds)
            seen["missing_traces"] = col.missing_traces(ticks)
            seen["log"] = col.build_log(ticks)
            seen["monitor_log"] = by_name["monitor"].log_path.read_text(errors="replace") if "monitor" in by_name else ""
            # `docker compose stop`: SIGTERM to every service, the router last
            others = [s for s in started if s is not router]
            seen["stop_rc"] = stop_services(others)
            seen["stop_rc"].update(stop_services([router]))
            seen["logs"] = {s.name: s.log(8) for s in started}
    finally:
        stop_services(started)
        if session is not None:
            session.close()
    return seen


def test_compose_services_fly_the_demo_shot_as_local_processes(tmp_path):
    """Each compose service's command line, run as a local process (router endpoint on a free loopback port,
    nothing else changed), flies the demo shot to its end, and the safety figures hold on the true states."""
    assert_the_cli_runs()
    from agent.landing import SafetyPolicy
    from studio.measure.metrics import compute_metrics
    from studio.run.launcher import prebuild_solver

    (shot_arg,) = {option(a, "--shot") for a in services_running("coordinator").values()}
    shot = load_shot(repo_path(shot_arg))
    order = [d.name for d in shot.drones]
    # The first start compiles the solver (10-30 s; the compose coordinator's --wait allows for it):
    # build it here first so that the time measured is the shot's.
    prebuild_solver(shot)

    seen = asyncio.run(_fly(shot, free_port(), tmp_path))
    logs = "\n".join(f"--- {n}\n{text}" for n, text in seen["logs"].items())

    # the coordinator ended the shot by itself, after every tick, and everything else was still up
    assert seen["coordinator_rc"] == 0, logs
    assert f"shot complete: {shot.ticks} tick(s)" in seen["coordinator_log"], seen["coordinator_log"][-2000:]
    assert sorted(seen["still_running"]) == sorted(n for n in SERVICES if subcommand(n) != "coordinator"), logs
    # every drone planned in every tick
    assert sorted(seen["rounds"]) == list(range(shot.ticks)), logs
    for tick, r in seen["rounds"].items():
        assert sorted(r.planned) == sorted(order), f"tick {tick}: planned {r.planned}, missed {r.missed}, absent {r.absent}"
    assert not seen["missing_traces"], seen["missing_traces"][:5]

    # the safety figures, measured on the simulated true states (the report's metrics)
    m = compute_metrics(shot, seen["log"])
    safety = m["safety"]
    radii = sorted(d.radius for d in shot.drones)
    assert safety["min_subject_clearance"] >= 1.0, safety
    assert safety["min_obstacle_clearance"] is None or safety["min_obstacle_clearance"] >= 1.0, safety
    if len(order) > 1:
        assert safety["min_drone_separation_m"] >= radii[-1] + radii[-2], safety
    assert safety["input_bound_violations"] == 0, safety
    assert safety["slack_max"] < SafetyPolicy().slack_land, safety  # the bridge's policy would not land anyone
    assert m["timing"]["solver_failures"] == 0, m["timing"]

    # an operator's `skyrail monitor --once --json` during the shot saw every drone alive and healthy
    assert seen["monitor_once"] is not None, "the shot ended before the monitor probe could start"
    rc, out, err = seen["monitor_once"]
    assert rc == 0, err
    snap = json.loads(out)
    assert sorted(snap["drones"]) == sorted(order), snap
    for name, d in snap["drones"].items():
        assert d["alive"] is True and isinstance(d["tick"], int), (name, d)
        assert d["failures"] == 0 and d["slack_max"] < SafetyPolicy().slack_land, (name, d)
    # the monitor service's own live table showed the drones
    if "monitor" in SERVICES:
        for name in order:
            assert re.search(rf"^{name}\s+yes\s", seen["monitor_log"], re.M), seen["monitor_log"][-1500:]

    # `docker compose stop` (SIGTERM): the services stop cleanly
    for name, code in seen["stop_rc"].items():
        if subcommand(name) == "monitor":
            continue  # a viewer; see the report
        assert code == 0, f"{name} exited {code} on SIGTERM:\n{seen['logs'][name]}"
