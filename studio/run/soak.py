"""``skyrail soak SHOT --minutes M``: the studio flying one shot in real time for a long while, every process watched.

A crew's shot day is hours of flying; a leak that a ten-second test never sees ends it. The
soak flies SHOT looped for M minutes with the demo's real processes (router, scene,
coordinator, one agent per drone, and this process, which records ``shot.mcap`` and counts the
turns as they come: it keeps none of them, so that it stays flat for hours, and
``metrics.json`` is made from the recording once the shot is over, which also shows the
recording readable), and samples every process every few seconds from ``/proc``: resident
memory, open files, threads, and the recording's size. After a warm-up (the solvers compiled
and loaded, the first allocations made) it reports per process where memory, files and threads
started and ended, the turns flown, the deadlines missed and the messages lost (samples the
recorder dropped, and turns whose trace never arrived). A table, ``soak.png`` and JSON::

    {"minutes", "warmup_s", "processes": {NAME: {"rss_mb_start", "rss_mb_end", "rss_growth_pct",
     "open_files_growth", "threads_growth", "cpu_pct"}}, "turns", "missed_deadlines",
     "recording": {"messages", "lost", "bytes"}}

``cpu_pct`` is the share of one core the process used over the same stretch (user and system time from
``/proc/PID/stat``): where the cores went when deadlines were missed.

Looped: the soak's shot is SHOT with its duration M minutes, every actor walking its path
forth and back again (a path's time folded, so no actor jumps), and its events once, as
written; drones fly their rails as the shot says (a timed rail ends where it ends).

:func:`soak_shot`, :func:`proc_sample` and :func:`summarise` are pure or read-only; :func:`main`
is the shell.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from protocol.shot import resolve_shot
from protocol.shot_toml import shot_to_toml
from studio.run.cluster import ChildFailed
from studio.run.launcher import DemoConfig, run_distributed

__all__ = ["MAX_MINUTES", "Sample", "Sampler", "main", "proc_sample", "soak_shot", "summarise"]

MAX_MINUTES = 24 * 60.0
SAMPLE_PERIOD_S = 5.0
DEFAULT_WARMUP_S = 60.0
LAUNCHER = "launcher"   # this process: the recorder and the turns' tally


def soak_shot(shot: Any, minutes: float) -> Any:
    """SHOT flown for ``minutes``: the duration changed, every actor's path walked forth and back (folded in time)."""
    if not (math.isfinite(minutes) and 0 < minutes <= MAX_MINUTES):
        raise ValueError(f"--minutes: from more than 0 to {MAX_MINUTES:g}, got {minutes!r}")
    duration = 60.0 * float(minutes)
    subjects = [msgspec.structs.replace(s, path=_folded(s.path, duration)) for s in shot.subjects]
    return msgspec.structs.replace(shot, duration=duration, subjects=subjects, name=f"{shot.name} (soak)")


def _folded(path: list, duration: float) -> list:
    """Waypoints ``[t, x, y, z]`` walked forth, back, forth, ... until ``duration`` (a standing actor stays)."""
    pts = [tuple(float(v) for v in p) for p in path]
    if len(pts) < 2 or pts[-1][0] <= pts[0][0]:
        return [list(p) for p in pts]
    t0, span = pts[0][0], pts[-1][0] - pts[0][0]
    out = [list(p) for p in pts]
    forward = False
    while out[-1][0] < t0 + duration + span:
        leg = pts if forward else pts[::-1]
        base, start = out[-1][0], leg[0][0]
        for p in leg[1:]:
            t = base + abs(p[0] - start)
            if t > out[-1][0]:   # a pause at a turn is kept once
                out.append([t, p[1], p[2], p[3]])
            else:
                out[-1] = [t, p[1], p[2], p[3]]
        forward = not forward
    return out


@dataclass(frozen=True)
class Sample:
    """One process at one moment: resident memory (MB), open files, threads, the CPU time it has used (s); None where
    it was gone."""

    t_s: float
    rss_mb: float | None
    open_files: int | None
    threads: int | None
    cpu_s: float | None = None


_TICKS_PER_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _cpu_seconds(pid: int) -> float:
    """User plus system time of a process, from ``/proc/PID/stat`` (fields 14 and 15, after the command's parentheses,
    which may hold spaces)."""
    with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICKS_PER_S


def proc_sample(pid: int, t_s: float) -> Sample:
    """What ``/proc/PID`` says of a process now (Linux); a process gone is a sample of Nones."""
    try:
        rss = threads = None
        with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1]) / 1024.0
                elif line.startswith("Threads:"):
                    threads = int(line.split()[1])
        files = len(os.listdir(f"/proc/{pid}/fd"))
        cpu = _cpu_seconds(pid)
    except (FileNotFoundError, ProcessLookupError, PermissionError, ValueError, IndexError):
        return Sample(t_s, None, None, None)
    return Sample(t_s, rss, files, threads, cpu)


@dataclass
class Sampler:
    """Every process of the run sampled every ``period_s`` (call :meth:`maybe` often; it samples when due)."""

    period_s: float = SAMPLE_PERIOD_S
    recording: Path | None = None
    samples: dict[str, list[Sample]] = field(default_factory=dict)
    recording_bytes: list[tuple[float, int]] = field(default_factory=list)
    _t0: float | None = None   # the first sample's time: the clock (and the warm-up) starts once every process runs
    _next: float = 0.0

    def maybe(self, pids: dict[str, int]) -> None:
        if self._t0 is None:   # not at construction: a solver compiled before the processes start is no warm-up
            self._t0 = time.monotonic()
        now = time.monotonic() - self._t0
        if now < self._next:
            return
        self._next = now + self.period_s
        for name, pid in {**pids, LAUNCHER: os.getpid()}.items():
            self.samples.setdefault(name, []).append(proc_sample(pid, now))
        if self.recording is not None:
            try:
                self.recording_bytes.append((now, self.recording.stat().st_size))
            except FileNotFoundError:
                pass


def summarise(samples: dict[str, list[Sample]], warmup_s: float) -> dict[str, dict[str, float | int | None]]:
    """Per process, from its first sample at or after ``warmup_s`` to its last: memory, files, threads and the share
    of a core it used (None with a single sample or no CPU time)."""
    out: dict[str, dict[str, float | int | None]] = {}
    for name, ss in samples.items():
        alive = [s for s in ss if s.rss_mb is not None]
        after = [s for s in alive if s.t_s >= warmup_s] or alive[-1:]
        if not after:
            out[name] = {"rss_mb_start": None, "rss_mb_end": None, "rss_growth_pct": None,
                         "open_files_growth": None, "threads_growth": None, "cpu_pct": None}
            continue
        a, b = after[0], after[-1]
        cpu = (round(100.0 * (b.cpu_s - a.cpu_s) / (b.t_s - a.t_s), 1)
               if a.cpu_s is not None and b.cpu_s is not None and b.t_s > a.t_s else None)
        out[name] = {"rss_mb_start": round(a.rss_mb, 1), "rss_mb_end": round(b.rss_mb, 1),
                     "rss_growth_pct": round(100.0 * (b.rss_mb - a.rss_mb) / a.rss_mb, 2) if a.rss_mb else None,
                     "open_files_growth": b.open_files - a.open_files, "threads_growth": b.threads - a.threads,
                     "cpu_pct": cpu}
    return out


def format_table(processes: dict[str, dict]) -> str:
    head = (f"{'process':<16} {'RSS MB start':>12} {'end':>8} {'growth %':>9} {'files +':>8} {'threads +':>9} "
            f"{'cpu %':>6}")
    rows = [head, "-" * len(head)]
    for name, p in processes.items():
        def f(v, spec):
            return "-" if v is None else format(v, spec)
        rows.append(f"{name:<16} {f(p['rss_mb_start'], '12.1f')} {f(p['rss_mb_end'], '8.1f')} "
                    f"{f(p['rss_growth_pct'], '+9.2f')} {f(p['open_files_growth'], '+8d')} {f(p['threads_growth'], '+9d')} "
                    f"{f(p.get('cpu_pct'), '6.1f')}")
    return "\n".join(rows)


def plot(sampler: Sampler, warmup_s: float, path: Path) -> Path:
    # pyplot only when the soak's figure is drawn: it picks the process's backend (a global) and costs start-up
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for name, ss in sampler.samples.items():
        pts = [(s.t_s / 60.0, s.rss_mb) for s in ss if s.rss_mb is not None]
        if pts:
            ax.plot(*zip(*pts), label=name)
    ax.axvline(warmup_s / 60.0, color="grey", linestyle=":", label="warm-up ends")
    ax.set_ylabel("resident memory (MB)")
    ax.legend(fontsize=7, ncol=3)
    if sampler.recording_bytes:
        ax2.plot([t / 60.0 for t, _ in sampler.recording_bytes], [b / 1e6 for _, b in sampler.recording_bytes])
    ax2.set_ylabel("shot.mcap (MB)")
    ax2.set_xlabel("minutes")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(shot_arg: str, minutes: float, out: Path, *, json_path: Path | None = None,
         warmup_s: float = DEFAULT_WARMUP_S, period_s: float = SAMPLE_PERIOD_S, stream=None) -> int:
    stream = stream or sys.stdout
    shot = soak_shot(resolve_shot(shot_arg), minutes)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    shot_file = out / "soak.toml"
    shot_file.write_text(shot_to_toml(shot))
    sampler = Sampler(period_s=period_s, recording=out / "shot.mcap")

    def watch(cluster: Any, collector: Any) -> None:
        if not collector.has_round(shot.ticks - 1):   # the shot flying (not its shutdown)
            sampler.maybe({name: c.proc.pid for name, c in cluster.children.items()})

    cfg = DemoConfig(shot=shot, shot_arg=str(shot_file.resolve()), out=out, realtime=True, pictures=False,
                     progress=False, label="soak", watch=watch, keep_turns=False)
    print(f"skyrail soak: {shot.name!r} for {minutes:g} min in real time ({shot.ticks} ticks), every process "
          f"sampled every {period_s:g} s, growth judged after {warmup_s:g} s", file=stream, flush=True)
    async def run() -> dict:
        # only the figures leave the coroutine: asyncio's runner formats its main task (result and all) when it
        # restores the signal handlers, and a half-hour log takes that repr many minutes
        result = await run_distributed(cfg, stream=stream)
        rec = result.recording
        return {"turns": result.collector.trace_count,
                "missed_deadlines": int((result.metrics or {}).get("timing", {}).get("missed_deadlines", 0)),
                "messages": rec.messages if rec is not None else 0,
                "lost": (rec.dropped if rec is not None else 0) + len(result.collector.missing_traces(shot.ticks)),
                "wall_s": round(result.wall_s, 1)}

    try:
        got = asyncio.run(run())
    except ChildFailed as exc:
        print(f"skyrail soak: a process failed: {exc}", file=sys.stderr, flush=True)
        return 1
    processes = summarise(sampler.samples, warmup_s)
    report = {
        "minutes": float(minutes), "warmup_s": float(warmup_s), "processes": processes,
        "turns": got["turns"], "missed_deadlines": got["missed_deadlines"],
        "recording": {"messages": got["messages"], "lost": got["lost"],
                      "bytes": sampler.recording_bytes[-1][1] if sampler.recording_bytes else 0},
        "wall_s": got["wall_s"],
    }
    print(format_table(processes), file=stream, flush=True)
    print(f"turns {report['turns']}, missed deadlines {report['missed_deadlines']}; recording "
          f"{report['recording']['messages']} messages, {report['recording']['lost']} lost, "
          f"{report['recording']['bytes'] / 1e6:.1f} MB", file=stream)
    png = plot(sampler, warmup_s, out / "soak.png")
    (out / "soak.json").write_text(json.dumps(report, indent=2))
    if json_path is not None:
        Path(json_path).write_text(json.dumps(report, indent=2))
    print(f"soak.json: {out / 'soak.json'}\nsoak.png: {png}", file=stream, flush=True)
    return 0
