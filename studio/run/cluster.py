"""The child processes of a distributed run: ``python -m studio.cli ...`` commands pointed at one router, each one's
output in its own log, stopped in order (SIGTERM, then SIGKILL after a grace period), and a child that exits
unasked named with its last log lines. ``skyrail demo`` (:mod:`studio.run.launcher`) starts its processes with it
(a soak watches them through it), and so do the tests.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from protocol.zenoh_glue import zenoh_config

__all__ = ["GRACE_S", "Child", "ChildFailed", "Cluster", "free_port"]

log = logging.getLogger(__name__)

GRACE_S = 3.0
TAIL_LINES = 15


def free_port() -> int:
    """A TCP port free on loopback right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ChildFailed(RuntimeError):
    """A child process of the run failed: ``str()`` names it and quotes its last log lines."""


@dataclass
class Child:
    name: str
    args: list[str]
    log_path: Path
    proc: subprocess.Popen
    expected_exit: bool = False

    def ask_to_stop(self) -> None:
        """SIGTERM it if it runs (after SIGCONT: a stopped child cannot handle SIGTERM); its exit is expected now."""
        self.expected_exit = True
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGCONT)
                self.proc.terminate()

    def reap(self, timeout_s: float, grace_s: float) -> int | None:
        """Wait up to `timeout_s` for it to exit, then SIGKILL it (saying it ignored `grace_s`); its exit code."""
        try:
            self.proc.wait(timeout=max(0.0, timeout_s))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop within %.1f s: killing it", self.name, grace_s)
            self.proc.kill()
            self.proc.wait(timeout=10)
        return self.proc.returncode

    def tail(self, n: int = TAIL_LINES) -> list[str]:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return []
        return text.splitlines()[-n:]

    def describe_failure(self) -> str:
        rc = self.proc.poll()
        how = f"exited with code {rc}" if rc is not None and rc >= 0 else f"was killed by signal {-rc}" if rc else "failed"
        lines = self.tail()
        quoted = "\n".join("    " + ln for ln in lines) if lines else "    (its log is empty)"
        return f"{self.name} {how}; last lines of {self.log_path}:\n{quoted}"


class Cluster:
    """The child processes of a distributed run, all pointed at one router endpoint; logs in `log_dir`.

    Children run in their own session (Ctrl-C reaches only the launcher, which stops them in
    order) with ``SKYRAIL_EXIT_WITH_PARENT=1`` (they stop if the launcher dies).
    """

    def __init__(self, log_dir: Path, *, endpoint: str | None = None, env: dict[str, str] | None = None,
                 prefix: list[str] | None = None, secure: Path | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.secure = None if secure is None else Path(secure).resolve()
        self.endpoint = endpoint or f"{'tls/localhost' if secure is not None else 'tcp/127.0.0.1'}:{free_port()}"
        self.env = dict(os.environ, PYTHONUNBUFFERED="1", SKYRAIL_EXIT_WITH_PARENT="1", **(env or {}))
        self.prefix = list(prefix or [])  # e.g. ["ip", "netns", "exec", "ns1"]
        self.children: dict[str, Child] = {}

    def start(self, name: str, args: list[str], *, prefix: list[str] | None = None, connect: bool = True) -> Child:
        """Start ``python -m studio.cli ARGS`` (plus ``--connect ENDPOINT``, and ``--secure DIR`` in a secured
        cluster: each command's own identity) as `name`; a running child of that name is an error."""
        old = self.children.get(name)
        if old is not None and old.proc.poll() is None:
            raise RuntimeError(f"{name} is already running")
        cmd = [*(self.prefix if prefix is None else prefix), sys.executable, "-m", "studio.cli", *args]
        if connect:
            cmd += ["--connect", self.endpoint]
        if self.secure is not None:
            cmd += ["--secure", str(self.secure)]
        return self._spawn(name, cmd, self.log_dir / f"{name}.log", " ".join(cmd))

    def restart(self, name: str) -> Child:
        """Start `name` again with the command it last ran (it must have exited; its log goes on)."""
        old = self.children[name]
        if old.proc.poll() is None:
            raise RuntimeError(f"{name} is still running")
        return self._spawn(name, list(old.args), old.log_path, "restarted: " + " ".join(old.args))

    def _spawn(self, name: str, cmd: list[str], log_path: Path, header: str) -> Child:
        with open(log_path, "ab") as fh:
            fh.write(f"--- {time.strftime('%H:%M:%S')} {header}\n".encode())
            fh.flush()
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT, env=self.env,
                                    start_new_session=True)
        child = Child(name, cmd, log_path, proc)
        self.children[name] = child
        return child

    def start_router(self, *, listen: str | None = None, prefix: list[str] | None = None, shot_arg: str | None = None) -> Child:
        """The router; a secured cluster's enforces the access-control list of `shot_arg` (required then)."""
        if self.secure is not None and shot_arg is None:
            raise ValueError("a secured cluster's router needs the shot (its access-control list)")
        extra = ["--shot", shot_arg] if self.secure is not None and shot_arg is not None else []
        return self.start("router", ["router", "--listen", listen or self.endpoint, *extra], prefix=prefix, connect=False)

    def client_config(self, identity: str = "observer"):
        """The Zenoh config of a client of this cluster's router (with `identity`'s certificate in a secured one)."""
        if self.secure is None:
            return zenoh_config(mode="client", connect=[self.endpoint])
        return zenoh_config(mode="client", connect=[self.endpoint], secure=self.secure, identity=identity)

    def signal(self, name: str, sig: int) -> None:
        child = self.children[name]
        if child.proc.poll() is None:
            child.proc.send_signal(sig)

    def kill(self, name: str) -> None:
        """SIGKILL `name` and reap it (an expected death: not a failure)."""
        child = self.children[name]
        child.expected_exit = True
        if child.proc.poll() is None:
            child.proc.kill()
        child.proc.wait(timeout=10)

    def stop(self, name: str, grace_s: float = GRACE_S) -> int | None:
        """SIGTERM `name`, SIGKILL after `grace_s`; its exit code."""
        child = self.children[name]
        child.ask_to_stop()
        return child.reap(grace_s, grace_s)

    def stop_all(self, grace_s: float = GRACE_S, order: list[str] | None = None) -> None:
        """Stop every child: SIGTERM all (`order` first), wait up to `grace_s`, SIGKILL the rest; the router last."""
        names = [n for n in (order or []) if n in self.children]
        names += [n for n in self.children if n not in names and n != "router"]
        for group in (names, ["router"] if "router" in self.children else []):
            for name in group:
                self.children[name].ask_to_stop()
            end = time.monotonic() + grace_s
            for name in group:
                self.children[name].reap(end - time.monotonic(), grace_s)

    def failed(self) -> Child | None:
        """The first child that exited without being asked to (any exit code), or None."""
        for child in self.children.values():
            if not child.expected_exit and child.proc.poll() is not None:
                return child
        return None

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()
