"""``skyrail demo``: the distributed run on one machine (router, coordinator, scene, one agent process per drone) and its collector.

:func:`run_distributed` starts ``skyrail router`` on a free loopback port, the scene and one
``skyrail agent`` per drone (real OS processes, ``python -m studio.cli ...``, each one's output
in ``DIR/logs/NAME.log``), waits until all are alive (their liveliness tokens), then starts the
coordinator; a :class:`Collector` in this process subscribes to the run's messages and builds
the :class:`~agent.records.ShotLog` the report is computed from (true states, inputs, slack,
solve times, statuses, framing setpoints and rails in force, plans; round times and missed
deadlines from the coordinator's records). Every child is stopped at the end (SIGTERM, then
SIGKILL after a grace period), also on Ctrl-C; a child that fails makes the run fail with its
name and its last log lines. When the shot's solver is compiled it is built (or loaded from the
cache) here first, so agents sharing its shape do not all compile at once.

The processes are a :class:`~studio.run.cluster.Cluster`; it and the :class:`Collector` are reused by the benchmark,
the soak and the tests.
"""

from __future__ import annotations

import asyncio
import io
import logging
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.codegen import prebuild
from agent.records import IDEAL_PLANT, RunRecords, TurnTally
from bebop_bridge.link import is_simulated, parse_link_uri
from protocol.keys import ShotKeys
from protocol.messages import PlanMsg
from protocol.progress import ProgressBar, compile_notice
from protocol.runtime import ExtKeys, HealthMsg, RoundMsg, TraceMsg, decode_ext
from protocol.shot_toml import shot_to_toml
from protocol.zenoh_glue import AsyncBridge, SessionError, open_session
from studio.measure.metrics import compute_metrics, write_metrics
from studio.ops.certs import make_studio
from studio.recording.record import record
from studio.report.report import log_of_recording, write_report
from studio.run.cluster import ChildFailed, Cluster

__all__ = ["Collector", "DemoConfig", "RunResult", "run_distributed", "main"]

log = logging.getLogger(__name__)

START_TIMEOUT_S = 120.0


# --------------------------------------------------------------------------- the collector
class Collector(RunRecords):
    """Everything a run publishes that the report needs, gathered from plain subscriptions (the traces, plans and
    rounds as :class:`agent.records.RunRecords`, the processes' health, who is alive), and the ShotLog built from it.

    ``keep_turns=False`` (a soak's hours): the turns and rounds are counted (:class:`agent.records.TurnTally`), not
    kept, and the log is built from the run's recording afterwards (:meth:`build_log` refuses)."""

    def __init__(self, shot, bridge: AsyncBridge, *, plans: bool = True, keep_turns: bool = True) -> None:
        super().__init__()
        self.shot = shot
        self.tally = None if keep_turns else TurnTally([d.name for d in shot.drones], shot.ticks)
        self.keys = ShotKeys.for_shot(shot)
        self.ext = ExtKeys(self.keys)
        self.bridge = bridge
        self.health: dict[str, HealthMsg] = {}
        self._round_q = bridge.subscribe(self.ext.round)
        self._trace_q = bridge.subscribe(self.ext.all_traces)
        self._health_q = bridge.subscribe(self.ext.all_health)
        self._plan_q = bridge.subscribe(self.keys.all_plans, PlanMsg) if plans else asyncio.Queue()  # for the pictures
        self.alive_q = bridge.liveliness(self.keys.all_agents, history=True)
        self.scene_q = bridge.liveliness(self.ext.scene_alive, history=True)
        self.alive: set[str] = set()
        self.scene_alive = False

    def drain(self) -> None:
        for queue, kind in ((self._round_q, RoundMsg), (self._trace_q, TraceMsg), (self._health_q, HealthMsg)):
            while not queue.empty():
                key, data = queue.get_nowait()
                msg = decode_ext(data, kind, key=key)
                if isinstance(msg, HealthMsg):
                    self.health[msg.process] = msg
                elif msg is not None:
                    self.add(msg)
        while not self._plan_q.empty():
            self.add(self._plan_q.get_nowait()[1])
        while not self.alive_q.empty():
            ev = self.alive_q.get_nowait()
            name = ev.key.rsplit("/", 1)[-1]
            (self.alive.add if ev.alive else self.alive.discard)(name)
        while not self.scene_q.empty():
            self.scene_alive = self.scene_q.get_nowait().alive

    def add(self, msg) -> None:
        if self.tally is None:
            super().add(msg)
        else:
            self.tally.add(msg)

    @property
    def round_count(self) -> int:
        """The ticks with a round so far."""
        return len(self.rounds) if self.tally is None else self.tally.rounds

    @property
    def trace_count(self) -> int:
        """The (drone, tick) turn records so far."""
        return len(self.traces) if self.tally is None else self.tally.traces

    def has_round(self, tick: int) -> bool:
        return int(tick) in self.rounds if self.tally is None else self.tally.has_round(tick)

    @property
    def missed_deadlines(self) -> int:
        return super().missed_deadlines if self.tally is None else self.tally.missed_deadlines

    def missing_traces(self, ticks: int) -> list[tuple[str, int]]:
        if self.tally is not None:
            return self.tally.missing(ticks)
        out = []
        for i in range(ticks):
            r = self.rounds.get(i)
            if r is None:
                continue
            out += [(n, i) for n in [*r.planned, *r.failed] if (n, i) not in self.traces]
        return out

    def build_log(self, ticks: int):
        """The ShotLog of ticks ``0..ticks-1`` (:func:`agent.records.shot_log`, the builder the sim uses too)."""
        if self.tally is not None:
            raise RuntimeError("the turns were counted, not kept: build the log from the recording")
        return self.shot_log(self.shot, ticks)


# --------------------------------------------------------------------------- the run
@dataclass
class DemoConfig:
    """A distributed run: the shot (`shot_arg` as the children get it), where the report goes, the clock and the links."""

    shot: Any
    shot_arg: str
    out: Path
    realtime: bool = False
    link: str = "fake://"
    pictures: bool = True
    report: bool = True
    progress: bool = True
    coordinator_args: list[str] = field(default_factory=list)
    label: str = "demo"
    plant: dict | None = None     # what flies the links (metrics.json "plant"); None: the ideal twin
    secure: bool = False
    """Mutual TLS: certificates made in ``OUT/certs``, every process on its own identity, the router enforcing the ACL."""
    director_port: int | None = None   # also run `skyrail director` on the shot, serving on this port
    agent_args: list[str] = field(default_factory=list)   # more flags for every agent (e.g. --assume-latency-ms)
    agent_links: dict[str, str] | None = None   # a link per drone (e.g. bebop://HOST:PORT of its own drone), else `link`
    seed: int = 0   # the run's seed: drone i's link flies seed + i, the scene's motion capture seed (as in sim)
    watch: Any = None   # called with the Cluster and the Collector as the run waits for its shot (often: skyrail soak)
    keep_turns: bool = True
    """False (a soak's hours): the launcher counts the turns as they come and builds the report's log from the
    recording once the shot is over, so that its memory does not grow with the shot."""


@dataclass
class RunResult:
    log: Any
    collector: Collector
    metrics: dict | None
    wall_s: float
    recording: Any = None   # the recording's RecordSummary (None: not recorded, or it failed)


def seeded_link(uri: str, seed: int) -> str:
    """A simulated link's URI with its noise and gusts seeded `seed` (drone i of a run: the run's seed + i, as the
    in-process simulator seeds its links); a real drone's as it is."""
    if not is_simulated(uri) or "seed=" in uri:
        return uri
    return f"{uri}{'&' if '?' in uri else '?'}seed={int(seed)}"


def scene_flags(cfg: DemoConfig) -> list[str]:
    """The scene's motion-capture flags of a run: the sim's noise, latency and seed for the actors."""
    flags = ["--seed", str(int(cfg.seed))] if cfg.seed else []
    plant = cfg.plant or {}   # what the links fly: the actors are measured with the same noise and latency
    if plant.get("noise"):
        flags += ["--noise", f"{plant['noise']:g}"]
    if plant.get("latency_ms"):
        flags += ["--latency-ms", f"{plant['latency_ms']:g}"]
    return flags


def prebuild_solver(shot, stream=None) -> None:
    """Build the compiled solver of the shot's problem shape once, before the agents start (a cached one is left)."""
    prebuild(shot, compile_notice(stream))


async def _wait_router(endpoint: str, deadline: float, cluster: Cluster):
    cfg = cluster.client_config("observer")
    while True:
        try:
            return await asyncio.to_thread(open_session, cfg)
        except SessionError:
            failed = cluster.failed()
            if failed is not None:
                raise ChildFailed(failed.describe_failure()) from None
            if time.monotonic() > deadline:
                raise ChildFailed(f"the router did not come up on {endpoint}; " + cluster.children["router"].describe_failure()) from None
            await asyncio.sleep(0.05)


async def run_distributed(cfg: DemoConfig, stream=None) -> RunResult:
    """Run the shot with real processes over Zenoh and return its log (and the report's metrics if written)."""
    stream = stream or sys.stdout
    shot = cfg.shot
    ticks = shot.ticks
    order = [d.name for d in shot.drones]
    logs = Path(cfg.out) / "logs"
    t_start = time.monotonic()
    await asyncio.to_thread(prebuild_solver, shot)
    certs = None
    if cfg.secure:
        certs = Path(cfg.out) / "certs"
        await asyncio.to_thread(make_studio, certs, shot, force=True)
    cluster = Cluster(logs, secure=certs)
    mode = "real time" if cfg.realtime else "lockstep"
    tls = f", mutual TLS and the shot's access control (certificates in {certs})" if certs is not None else ""
    print(f"skyrail {cfg.label}: router on {cluster.endpoint}, scene, coordinator ({mode}) and {len(order)} agent "
          f"process(es) ({cfg.link} links){tls}; logs in {logs}", file=stream, flush=True)
    session = None
    stop_recording = threading.Event()
    recording = None
    try:
        cluster.start_router(shot_arg=cfg.shot_arg)
        session = await _wait_router(cluster.endpoint, time.monotonic() + 20.0, cluster)
        if cfg.director_port is not None:
            cluster.start("director", ["director", cfg.shot_arg, "--port", str(cfg.director_port),
                                       "--out", str(Path(cfg.out) / "director")])
            print(f"skyrail {cfg.label}: the director's studio on http://127.0.0.1:{cfg.director_port} (open it in a "
                  f"browser; it stops with the demo)", file=stream, flush=True)
        if cfg.report:  # every run is recorded to DIR/shot.mcap
            Path(cfg.out).mkdir(parents=True, exist_ok=True)
            recording = asyncio.create_task(asyncio.to_thread(
                record, session, Path(cfg.out) / "shot.mcap", stop_event=stop_recording, shot=shot, overwrite=True))
        with AsyncBridge(session) as bridge:
            if not cfg.keep_turns and not cfg.report:
                raise ValueError("a run that keeps no turns builds its log from its recording: it needs report=True")
            col = Collector(shot, bridge, plans=cfg.report and cfg.pictures and cfg.keep_turns, keep_turns=cfg.keep_turns)
            cluster.start("scene", ["scene", "--shot", cfg.shot_arg, *scene_flags(cfg)])
            for i, name in enumerate(order):
                cluster.start(f"agent-{name}", ["agent", "--drone", name, "--shot", cfg.shot_arg,
                                                "--link", seeded_link((cfg.agent_links or {}).get(name, cfg.link), cfg.seed + i),
                                                *cfg.agent_args])
            end = time.monotonic() + START_TIMEOUT_S
            while not (col.alive >= set(order) and col.scene_alive):
                await asyncio.sleep(0.05)
                col.drain()
                failed = cluster.failed()
                if failed is not None:
                    raise ChildFailed(failed.describe_failure())
                if time.monotonic() > end:
                    missing = sorted(set(order) - col.alive) + ([] if col.scene_alive else ["scene"])
                    raise ChildFailed(f"not alive after {START_TIMEOUT_S:.0f} s: {', '.join(missing)}")
            cluster.start("coordinator", ["coordinator", "--shot", cfg.shot_arg,
                                          *(["--realtime"] if cfg.realtime else []), *cfg.coordinator_args])
            bar = ProgressBar(f"{cfg.label} {shot.name!r}", ticks) if cfg.progress else None
            shown = 0
            last_round_at = None
            while True:
                await asyncio.sleep(0.05)
                col.drain()
                if cfg.watch is not None:
                    cfg.watch(cluster, col)
                n = col.round_count
                if bar is not None and n != shown:
                    bar(min(n, ticks), ticks)
                    shown = n
                coord = cluster.children["coordinator"]
                if coord.proc.poll() == 0:
                    coord.expected_exit = True
                    last_round_at = last_round_at or time.monotonic()
                failed = cluster.failed()
                if failed is not None:
                    raise ChildFailed(failed.describe_failure())
                if col.has_round(ticks - 1):
                    last_round_at = last_round_at or time.monotonic()
                if last_round_at is not None and (not col.missing_traces(ticks) or time.monotonic() - last_round_at > 5.0):
                    break
            if bar is not None and shown < ticks:
                bar(ticks, ticks)
            missing = col.missing_traces(ticks)
            if missing:
                log.warning("%d drone-tick trace(s) never arrived, e.g. %s", len(missing), missing[:3])
            shot_log = col.build_log(ticks) if cfg.keep_turns else None
    finally:
        cluster.stop_all(order=["coordinator", "scene", *[f"agent-{n}" for n in order]])
        stop_recording.set()
        summary = None
        if recording is not None:
            try:
                summary = await recording
            except Exception as exc:  # a recording problem must not hide the run's own outcome
                log.warning("recording %s failed: %s", Path(cfg.out) / "shot.mcap", exc)
        if session is not None:
            await asyncio.to_thread(session.close)
    if shot_log is None:   # counted, not kept: the log read back from the recording (which shows it readable)
        shot_log = await asyncio.to_thread(log_of_recording, shot, Path(cfg.out) / "shot.mcap")
        shot_log.missed_deadlines = max(shot_log.missed_deadlines, col.missed_deadlines)
        shot_log.plant = dict(IDEAL_PLANT)
    if cfg.plant is not None:
        shot_log.plant = dict(cfg.plant)
    metrics = None
    if cfg.report:
        metrics = await asyncio.to_thread(_report, shot, shot_log, Path(cfg.out), stream, cfg.pictures)
        print(f"logs: {logs}", file=stream, flush=True)
    return RunResult(shot_log, col, metrics, time.monotonic() - t_start, summary)


def _report(shot, shot_log, out: Path, stream, pictures: bool) -> dict:
    if pictures:
        return write_report(shot, shot_log, out, stream=stream)
    metrics = compute_metrics(shot, shot_log)
    write_metrics(out / "metrics.json", metrics)
    return metrics


def check_bebop_emulators() -> str | None:
    """Why ``--bebop-emulators`` cannot run here, or None if the link module supports ``bebop-emulator://``."""
    try:
        parse_link_uri("bebop-emulator://")
        import bebop_bridge.emulator  # noqa: F401 - in the try: a missing or broken emulator is the reason said, not a crash
    except Exception as exc:  # noqa: BLE001 - any reason is a reason not to run
        return f"the bebop-emulator:// link is not available ({exc})"
    return None


def main(cfg: DemoConfig, stream=None) -> int:
    """``skyrail demo``: 0 on success, 1 if a child failed (named, with its last log lines), 130 on Ctrl-C."""
    stream = stream or sys.stdout

    async def runner() -> int:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        interrupted = []

        def on_signal() -> None:
            interrupted.append(True)
            task.cancel()

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal)
        try:
            await run_distributed(cfg, stream)
            return 0
        except asyncio.CancelledError:
            if interrupted:
                print(f"skyrail {cfg.label}: interrupted; every child process stopped", file=sys.stderr, flush=True)
                return 130
            raise
        except ChildFailed as exc:
            print(f"skyrail {cfg.label}: {exc}", file=sys.stderr, flush=True)
            return 1

    return asyncio.run(runner())


def fly_for_bench(shot, realtime: bool, workdir, *, sequential: bool = False) -> Collector:
    """``skyrail bench --distributed``'s run: the shot by real processes, no report; what collected their traffic
    (`sequential`: the coordinator plans every drone in one order, no parallel groups)."""
    path = Path(workdir) / "shot.toml"
    path.write_text(shot_to_toml(shot))
    cfg = DemoConfig(shot=shot, shot_arg=str(path), out=Path(workdir), realtime=realtime, report=False, progress=False,
                     label="bench", coordinator_args=["--sequential"] if sequential else [])
    return asyncio.run(run_distributed(cfg, stream=io.StringIO())).collector
