"""The process-shell convention (protocol/shell.py) held by the long-running commands: SIGTERM and SIGINT stop them
cleanly with exit 0, after they said they were serving."""

from __future__ import annotations

import pathlib
import re
import signal
import subprocess
import sys

import pytest

from helpers import wait_until
from studio.run.cluster import free_port

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "studio.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _first_line(proc: subprocess.Popen) -> str:
    line = proc.stdout.readline()   # blocks until the command printed its first line (or died)
    assert line, f"the command said nothing and exited {proc.poll()}: {proc.stderr.read()[-2000:]}"
    return line


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_the_monitor_stops_with_exit_0_on_a_signal(router_ep, sig):
    with _spawn("monitor", "--connect", router_ep, "--period", "0.1") as proc:
        try:
            assert "no drone alive" in _first_line(proc) + proc.stdout.readline()
            proc.send_signal(sig)
            assert proc.wait(timeout=20) == 0, proc.stderr.read()[-2000:]
        finally:
            proc.kill()


@pytest.mark.parametrize("args", [
    ("router", "--listen", "tcp/127.0.0.1:{port}"),
    ("bebop-emulator", "--port", "0"),
], ids=["router", "bebop-emulator"])
def test_servers_stop_with_exit_0_on_sigterm(args):
    port = free_port()
    with _spawn(*(a.format(port=port) for a in args)) as proc:
        try:
            assert "listening on" in _first_line(proc)
            proc.send_signal(signal.SIGTERM)
            wait_until(lambda: proc.poll() is not None, 20, f"skyrail {args[0]} to exit after SIGTERM")
            assert proc.returncode == 0, proc.stderr.read()[-2000:]
        finally:
            proc.kill()


@pytest.mark.slow
def test_a_test_that_hangs_fails_at_its_timeout_and_the_run_goes_on(tmp_path):
    """pytest-timeout is wired by the project's own configuration (pyproject's [tool.pytest.ini_options]): a run under
    it reports a per-test timeout of at most 15 minutes with the signal method (without the setting there is none, and
    this fails), and a hang under that configuration, its timeout only shortened, is a failure, not a stuck CI."""
    config = str(ROOT / "pyproject.toml")
    (tmp_path / "test_hang.py").write_text("import time\n\ndef test_hangs():\n    time.sleep(60)\n\n"
                                           "def test_after():\n    assert True\n")
    base = [sys.executable, "-m", "pytest", "-c", config, "--rootdir", str(tmp_path), "-p", "no:cacheprovider"]
    header = subprocess.run([*base, "--co", str(tmp_path)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    configured = re.search(r"^timeout: ([0-9.]+)s$", header.stdout, re.M)
    assert configured and 0 < float(configured[1]) <= 900, header.stdout[-2000:]
    assert re.search(r"^timeout method: signal$", header.stdout, re.M), header.stdout[-2000:]
    r = subprocess.run([*base, "-q", "-o", "timeout=2", str(tmp_path)], capture_output=True, text=True, timeout=120,
                       cwd=tmp_path)
    assert r.returncode == 1, r.stdout[-2000:]
    assert "Timeout" in r.stdout and "1 failed, 1 passed" in r.stdout, r.stdout[-2000:]


def test_the_director_says_where_it_serves_and_stops_with_exit_0_on_sigterm(router_ep):
    port = free_port()
    with _spawn("director", "demo", "--port", str(port), "--connect", router_ep) as proc:
        try:
            lines = [_first_line(proc)]
            while "studio on" not in lines[-1]:   # viser's own banner comes first
                lines.append(_first_line(proc))
            assert lines[-1].strip() == (f"skyrail director: studio on http://127.0.0.1:{port} (open it in a browser); "
                                         "ctrl-C to stop")
            proc.send_signal(signal.SIGTERM)
            wait_until(lambda: proc.poll() is not None, 20, "skyrail director to exit after SIGTERM")
            assert proc.returncode == 0, proc.stderr.read()[-2000:]
            assert proc.stdout.read().strip().endswith("skyrail director: stopped")
        finally:
            proc.kill()
