"""Separate machines: router, coordinator (with the scene) and each agent in its own network namespace, joined by veth links.

The layout of NOTES-zenoh.md: a namespace holding the router and a bridge ``br0`` (10.99.0.1),
and one namespace per other machine with a veth pair into the bridge (10.99.0.2, ...); Zenoh
over TCP between them, every process a client of the router. The namespaces are this test's own
(unique names), only 10.99.x addresses inside them are used, and they are deleted in a
``finally``. Where ``ip netns add`` is not permitted the test skips with that reason.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time

import pytest
from test_distributed_support import short_shot, write_shot

from studio.run.cluster import Cluster

pytestmark = pytest.mark.slow   # real processes over Zenoh


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r


class Namespaces:
    """A router namespace with a bridge and one namespace per machine, each with a veth into the bridge."""

    def __init__(self, machines: list[str]) -> None:
        tag = f"sk{os.getpid() % 100000}"
        self.router = f"{tag}r"
        self.machines = {m: f"{tag}{m}" for m in machines}
        self.created: list[str] = []
        self.addresses: dict[str, str] = {}
        ip("netns", "add", self.router)
        self.created.append(self.router)
        ex = ["netns", "exec", self.router]
        ip(*ex, "ip", "link", "add", "br0", "type", "bridge")
        ip(*ex, "ip", "link", "set", "br0", "up")
        ip(*ex, "ip", "link", "set", "lo", "up")
        ip(*ex, "ip", "addr", "add", "10.99.0.1/24", "dev", "br0")
        for i, (m, ns) in enumerate(self.machines.items(), start=2):
            ip("netns", "add", ns)
            self.created.append(ns)
            veth, peer = f"v{tag}{m}", f"v{tag}{m}b"
            ip("link", "add", veth, "type", "veth", "peer", "name", peer)
            ip("link", "set", veth, "netns", ns)
            ip("link", "set", peer, "netns", self.router)
            ip(*ex, "ip", "link", "set", peer, "master", "br0")
            ip(*ex, "ip", "link", "set", peer, "up")
            ip("netns", "exec", ns, "ip", "link", "set", "lo", "up")
            ip("netns", "exec", ns, "ip", "link", "set", veth, "up")
            self.addresses[m] = f"10.99.0.{i}"
            ip("netns", "exec", ns, "ip", "addr", "add", f"10.99.0.{i}/24", "dev", veth)

    def exec_prefix(self, machine: str | None) -> list[str]:
        return ["ip", "netns", "exec", self.router if machine is None else self.machines[machine]]

    def close(self) -> None:
        for ns in reversed(self.created):
            pids = ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            ip("netns", "del", ns, check=False)


def test_router_coordinator_and_agents_on_separate_machines_fly_a_shot(tmp_path):
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command on this machine")
    probe = subprocess.run(["ip", "netns", "add", f"skprobe{os.getpid() % 100000}"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"network namespaces are not permitted here: {probe.stderr.strip()}")
    subprocess.run(["ip", "netns", "del", f"skprobe{os.getpid() % 100000}"], capture_output=True)

    shot = short_shot(1.2)  # 24 ticks, with a rail change and framing changes sent across machines
    path = write_shot(tmp_path / "shot.toml", shot)
    nets = Namespaces(["c", "a", "b"])
    cluster = Cluster(tmp_path / "logs", endpoint="tcp/10.99.0.1:7447")
    try:
        router = cluster.start_router(prefix=nets.exec_prefix(None))
        end = time.monotonic() + 30
        while "listening on" not in router.log_path.read_text():  # clients fail at once without a router
            assert router.proc.poll() is None and time.monotonic() < end, router.describe_failure()
            time.sleep(0.05)
        cluster.start("scene", ["scene", "--shot", str(path)], prefix=nets.exec_prefix("c"))
        cluster.start("agent-cam1", ["agent", "--drone", "cam1", "--shot", str(path)], prefix=nets.exec_prefix("a"))
        cluster.start("agent-cam2", ["agent", "--drone", "cam2", "--shot", str(path)], prefix=nets.exec_prefix("b"))
        coord = cluster.start("coordinator", ["coordinator", "--shot", str(path), "--wait", "90"],
                              prefix=nets.exec_prefix("c"))
        end = time.monotonic() + 150
        while coord.proc.poll() is None:
            failed = cluster.failed()
            if failed is not None and failed.name != "coordinator":
                raise AssertionError(failed.describe_failure())
            assert time.monotonic() < end, "the shot did not complete:\n" + coord.describe_failure()
            time.sleep(0.1)
        coord.expected_exit = True
        log = coord.log_path.read_text()
        assert coord.proc.returncode == 0, log
        assert "shot complete: 24 tick(s), 0 missed deadline(s); planned: cam1 24, cam2 24" in log, log
        assert "applied rail command" in (tmp_path / "logs" / "agent-cam1.log").read_text()
        assert "applied framing command" in (tmp_path / "logs" / "agent-cam2.log").read_text()
    finally:
        cluster.stop_all(order=["coordinator", "scene"])
        nets.close()
    assert not any(ns in ip("netns", "list").stdout for ns in nets.created)
