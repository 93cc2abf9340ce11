"""Support for the distributed-runtime tests: short test shots, a running system of real processes, and a watcher.

No tests here. :class:`System` starts a router on a free loopback port, the scene, one agent
process per drone and the coordinator (``python -m studio.cli ...``, the launcher's
:class:`~studio.run.cluster.Cluster`), and a :class:`Watcher` (a plain Zenoh client in the test
process) records every round, stats, state, trace and health message with its arrival time.
Every wait is bounded; everything is stopped in ``close()``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from helpers import wait_until
from protocol import messages as m
from protocol.keys import ShotKeys
from protocol.runtime import ExtKeys, HealthMsg, RoundMsg, TraceMsg, decode_ext
from protocol.shot import Event, FramingChange, builtin_shot, load_shot
from protocol.shot_toml import shot_to_toml
from protocol.zenoh_glue import zenoh_config
from studio.run.cluster import Cluster

WAIT_ALIVE_S = 60.0


def short_shot(duration: float = 2.0, *, events: bool = True, name: str | None = None, **kw):
    """The built-in demo shot (two actors, two drones), cut to `duration` s, uncompiled solver, with two events."""
    shot = load_shot(builtin_shot("demo"))
    evs = []
    if events:
        evs = [Event(at=0.5, drone="cam1", rail=[(-5.0, 5.0, 2.2), (5.0, 5.0, 2.2)],
                     framing=[FramingChange(subject="alice", distance=4.2)]),
               Event(at=1.0, drone="cam2", framing=[FramingChange(subject="bob", screen=(0.65, 0.5))])]
    shot = msgspec.structs.replace(shot, duration=duration, events=evs,
                                   solver=msgspec.structs.replace(shot.solver, compiled=False), **kw)
    if name is not None:
        shot = msgspec.structs.replace(shot, name=name)
    return shot


def write_shot(path: Path, shot) -> Path:
    path.write_text(shot_to_toml(shot))
    return path


class Watcher:
    """A Zenoh client recording what a run publishes (thread-safe lists of ``(arrival_time, message)``); in a secured
    studio (`secure`: its certificates) as `identity`."""

    def __init__(self, endpoint: str, shot, *, secure: Path | None = None, identity: str = "observer") -> None:
        self.keys = ShotKeys.for_shot(shot)
        self.ext = ExtKeys(self.keys)
        self.lock = threading.Lock()
        self.rounds: list[tuple[float, RoundMsg]] = []
        self.stats: list[tuple[float, m.SolveStatsMsg]] = []
        self.states: list[tuple[float, m.DroneStateMsg]] = []
        self.traces: list[tuple[float, TraceMsg]] = []
        self.plans: list[tuple[float, m.PlanMsg]] = []
        self.health: dict[str, HealthMsg] = {}
        self.alive: dict[str, bool] = {}
        self.stats_drops = m.DecodeStats()
        self.session = zenoh.open(zenoh_config(mode="client", connect=[endpoint], secure=secure,
                                               identity=identity if secure is not None else None))
        s = self.session
        self._subs = [
            s.declare_subscriber(self.ext.round, self._cb(self.rounds, RoundMsg, ext=True)),
            s.declare_subscriber(self.ext.all_traces, self._cb(self.traces, TraceMsg, ext=True)),
            s.declare_subscriber(self.keys.all_stats, self._cb(self.stats, m.SolveStatsMsg)),
            s.declare_subscriber(self.keys.all_states, self._cb(self.states, m.DroneStateMsg)),
            s.declare_subscriber(self.keys.all_plans, self._cb(self.plans, m.PlanMsg)),
            s.declare_subscriber(self.ext.all_health, self._on_health),
            s.liveliness().declare_subscriber(self.keys.all_agents, self._on_live, history=True),
        ]

    def _cb(self, into: list, kind: Any, ext: bool = False) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            data = sample.payload.to_bytes()
            msg = decode_ext(data, kind, key, self.stats_drops) if ext else m.decode(data, kind, key, self.stats_drops)
            if msg is not None:
                with self.lock:
                    into.append((time.time(), msg))
        return on_sample

    def _on_health(self, sample: zenoh.Sample) -> None:
        msg = decode_ext(sample.payload.to_bytes(), HealthMsg, str(sample.key_expr), self.stats_drops)
        if msg is not None:
            with self.lock:
                self.health[msg.process] = msg

    def _on_live(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.alive[str(sample.key_expr).rsplit("/", 1)[-1]] = sample.kind == zenoh.SampleKind.PUT

    def snapshot(self, name: str) -> list:
        with self.lock:
            return list(getattr(self, name))

    def wait_for(self, what: str, predicate: Callable[[], Any], timeout: float) -> Any:
        return wait_until(predicate, timeout, what, poll_s=0.02)

    def rounds_after(self, wall: float) -> list[RoundMsg]:
        return [r for _, r in self.snapshot("rounds") if r.wall_start > wall]

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self.session.close()


class System:
    """Router, scene, agents and coordinator as real processes on loopback, plus a :class:`Watcher`."""

    def __init__(self, tmp_path: Path, shot, *, realtime: bool = False, coordinator_args: list[str] = (),
                 agent_args: dict[str, list[str]] | None = None, start_coordinator: bool = True) -> None:
        self.tmp = tmp_path
        self.shot = shot
        self.shot_path = write_shot(tmp_path / "shot.toml", shot)
        self.realtime = realtime
        self.coordinator_args = list(coordinator_args)
        self.agent_args = agent_args or {}
        self.cluster = Cluster(tmp_path / "logs")
        self.endpoint = self.cluster.endpoint
        self.watcher: Watcher | None = None
        try:
            self.cluster.start_router()
            self.watcher = self._open_watcher()
            self.cluster.start("scene", ["scene", "--shot", str(self.shot_path)])
            for d in shot.drones:
                self.start_agent(d.name)
            self.wait_alive([d.name for d in shot.drones])
            if start_coordinator:
                self.start_coordinator()
        except BaseException:
            self.close()
            raise

    def _open_watcher(self) -> Watcher:
        end = time.monotonic() + 20
        while True:
            try:
                return Watcher(self.endpoint, self.shot)
            except zenoh.ZError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.05)

    def start_agent(self, name: str, extra: list[str] | None = None):
        args = ["agent", "--drone", name, "--shot", str(self.shot_path), *self.agent_args.get(name, []), *(extra or [])]
        return self.cluster.start(f"agent-{name}", args)

    def start_coordinator(self, extra: list[str] | None = None):
        args = ["coordinator", "--shot", str(self.shot_path), *(["--realtime"] if self.realtime else []),
                *self.coordinator_args, *(extra or [])]
        return self.cluster.start("coordinator", args)

    def wait_alive(self, names: list[str], timeout: float = WAIT_ALIVE_S) -> None:
        def ok():
            self.check()
            with self.watcher.lock:
                return all(self.watcher.alive.get(n) for n in names)
        self.watcher.wait_for(f"{', '.join(names)} alive", ok, timeout)

    def check(self) -> None:
        """Fail with a child's log tail if any child died unasked."""
        failed = self.cluster.failed()
        if failed is not None:
            raise AssertionError(failed.describe_failure())

    def running(self, name: str) -> bool:
        return self.cluster.children[name].proc.poll() is None

    def log_text(self, name: str) -> str:
        return (self.cluster.log_dir / f"{name}.log").read_text(errors="replace")

    def wait_rounds(self, n: int, timeout: float = 30.0, planned: set[str] | None = None) -> list[RoundMsg]:
        def ok():
            self.check()
            rs = [r for _, r in self.watcher.snapshot("rounds") if planned is None or planned <= set(r.planned)]
            return rs if len(rs) >= n else None
        return self.watcher.wait_for(f"{n} rounds", ok, timeout)

    def close(self) -> None:
        try:
            if self.watcher is not None:
                self.watcher.close()
        finally:
            self.cluster.stop_all(order=["coordinator", "scene"])
