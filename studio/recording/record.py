"""``skyrail record FILE.mcap``: every skyrail message on Zenoh into an MCAP file, with a Foxglove 3D scene beside it.

Format (see :mod:`studio.recording.foxglove_sink` for the full table)
-------------------------------------------------------------
- One MCAP channel per Zenoh key expression, topic = the key (``skyrail/<shot>/plan/cam1``),
  message encoding ``msgpack``, the payload bytes exactly as they were on the wire; the schema
  (encoding ``jsonschema``, name ``skyrail.PlanMsg``, ...) is msgspec's JSON Schema of the
  Struct. Metadata ``zenoh_key``, ``zenoh_kind: put``. ``skyrail replay`` publishes these.
  Keys of families the protocol does not define (a service's own) are recorded the same way,
  with an "any object" schema unless ``foxglove_sink.register_kind`` names their Struct.
- A JSON copy of every decodable message on ``/`` + key (encoding ``json``, same schema), because
  Foxglove does not decode msgpack: its Raw Messages and Plot panels read these.
- Liveliness tokens (``agents/<drone>``): a channel per key (``zenoh_kind: liveliness``) with
  ``{"alive": bool}`` on each change; replay re-declares the tokens.
- Foxglove scene channels derived from the traffic: ``/scene/drones``, ``/scene/horizons``,
  ``/scene/actors``, ``/scene/rails``, ``/scene/obstacles`` (``foxglove.SceneUpdate``), ``/tf``
  (``foxglove.FrameTransforms``), ``/drones/<drone>/pose`` (``foxglove.PoseInFrame``).
- Log time: wall clock (ns since the epoch) when the sample reached this process (taken on
  Zenoh's callback thread, never going back, so log-time order is arrival order); publish
  time the same. Written with the Foxglove SDK's MCAP writer
  (zstd chunks, message indexes and summary with per-channel statistics); read it with
  ``mcap.reader.make_reader``.

Operator commands are Zenoh queries, which a subscriber does not see: they are not recorded
(the agents' ``CmdReply`` answers neither). A sample Zenoh drops on the way (its default
congestion control drops under bursts of express puts) never reaches the recorder either. Rails and obstacles are not on the wire: pass the
shot (``--shot``) to draw them.

Entry points: :func:`record` (blocking; the CLI, and the demo launcher from a worker thread),
:class:`Recorder` (the sink, fed by anything), :func:`write_shotlog_mcap` (an in-process run).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import pathlib
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from foxglove import Context, open_mcap

from protocol import messages as m
from protocol.keys import ROOT, ShotKeys
from protocol.runtime import CutMsg, ExtKeys, encode_ext
from protocol.shell import EXIT_BAD_INPUT, EXIT_FAILED, stop_on_signals
from protocol.shot import resolve_shot
from protocol.zenoh_glue import (
    BoundedInbox,
    SessionError,
    ZenohConfig,
    ZenohSession,
    add_zenoh_arguments,
    feed_queue,
    open_session,
    undeclare_all,
)
from studio.measure.cut import CutEntry
from studio.measure.live_cut import cut_message
from studio.measure.metrics import cut_of, framing_errors, subject_positions
from studio.recording.foxglove_scene import SceneInfo
from studio.recording.foxglove_sink import FoxgloveSink
from vehicle.camera import intrinsics_of

__all__ = ["RecordSummary", "Recorder", "add_arguments", "record", "run", "write_shotlog_mcap"]

log = logging.getLogger(__name__)

EVERYTHING = f"{ROOT}/**"
_POLL_S = 0.05
FLUSH_EVERY_S = 0.5
INBOX_MAX = 100_000
"""How often the current chunk is finished and written out: a killed recorder loses at most about this much."""


@dataclass
class RecordSummary:
    """What a recording holds: samples per skyrail key, liveliness changes, undecodable payloads, wall time."""

    path: pathlib.Path
    counts: dict[str, int] = field(default_factory=dict)
    liveliness_events: int = 0
    undecodable: int = 0
    duration_s: float = 0.0
    dropped: int = 0          # samples that arrived while the recorder's queue was full

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def line(self) -> str:
        return (f"{self.messages} message(s) on {len(self.counts)} skyrail key(s), {self.liveliness_events} liveliness "
                f"change(s), {self.undecodable} undecodable, {self.dropped} dropped (queue full), "
                f"in {self.duration_s:.1f} s -> {self.path}")


class Recorder:
    """An open MCAP file taking skyrail samples: raw, JSON mirror and Foxglove scene (one thread at a time)."""

    def __init__(self, path: str | os.PathLike, *, shot: Any = None, overwrite: bool = False,
                 json_mirror: bool = True) -> None:
        self.path = pathlib.Path(path)
        self.context = Context()
        self._writer = open_mcap(self.path, allow_overwrite=overwrite, context=self.context)
        self.sink = FoxgloveSink(self.context, SceneInfo.from_shot(shot), raw=True, json_mirror=json_mirror)
        self.liveliness_events = 0
        self.written = 0   # samples and liveliness changes written (an int: safe to poll from another thread)
        self._t_start = time.monotonic()
        self._last_ns = 0
        self._closed = False
        self._flushed_at = time.monotonic()
        self.flushes = 0

    def _stamp(self, t_ns: int | None) -> int:
        """Log times never go back (the wall clock may be stepped), so log-time order is arrival order."""
        self._last_ns = max(self._last_ns, time.time_ns() if t_ns is None else int(t_ns))
        return self._last_ns

    def put(self, key: str, payload: bytes, t_ns: int | None = None) -> None:
        """One PUT sample on `key` received at `t_ns` (ns since the epoch; default now)."""
        self.sink.put(key, payload, self._stamp(t_ns))
        self.written += 1

    def liveliness(self, key: str, alive: bool, t_ns: int | None = None) -> None:
        """A liveliness token on `key` appeared (`alive`) or vanished."""
        self.liveliness_events += 1
        self.sink.liveliness(key, alive, self._stamp(t_ns))
        self.written += 1

    def flush_due(self, now: float | None = None) -> bool:
        """Finish the current chunk if the last one is :data:`FLUSH_EVERY_S` old: a recorder killed then loses
        at most that much (a stream reader reads every finished chunk); whether it flushed."""
        now = time.monotonic() if now is None else now
        if self._closed or now - self._flushed_at < FLUSH_EVERY_S:
            return False
        self._writer.flush()
        self._flushed_at = now
        self.flushes += 1
        return True

    def summary(self) -> RecordSummary:
        return RecordSummary(self.path, dict(self.sink.counts), self.liveliness_events, self.sink.stats.total,
                             time.monotonic() - self._t_start)

    def close(self) -> RecordSummary:
        """Finish the file (summary, indexes); idempotent."""
        if not self._closed:
            self._closed = True
            self.sink.close()
            self._writer.close()
        return self.summary()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _is_set(stop_event: Any) -> bool:
    return stop_event is not None and bool(stop_event.is_set())


def record(session_or_args: ZenohSession | argparse.Namespace | ZenohConfig, path: str | os.PathLike,
           duration_s: float | None = None, stop_event: threading.Event | None = None, *, shot: Any = None,
           key_expr: str = EVERYTHING, overwrite: bool = False,
           on_ready: Callable[[Recorder], None] | None = None) -> RecordSummary:
    """Record every sample and liveliness change on `key_expr` into `path` until `duration_s` passes or `stop_event` is set.

    `session_or_args` is an open Zenoh session (left open), or parsed Zenoh flags / a
    ``ZenohConfig`` (a session is opened and closed here). Blocking: from asyncio, run it with
    ``await asyncio.to_thread(record, session, path, stop_event=ev)`` and ``ev.set()`` to stop
    (`stop_event` is anything with ``is_set()``). Samples are time-stamped on Zenoh's thread and
    written from this one, in arrival order. `on_ready(recorder)` is called once the
    subscriptions are declared (``recorder.written`` counts the samples written so far).
    Raises SessionError if a session cannot be opened, FileExistsError if `path` exists and
    not `overwrite`.
    """
    own = not isinstance(session_or_args, ZenohSession)
    path = pathlib.Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists (use --force to overwrite)")
    session = open_session(session_or_args) if own else session_or_args
    inbox = BoundedInbox(INBOX_MAX)   # a recorder that falls behind drops (and counts), it never stalls Zenoh
    declared: list[Any] = []
    try:
        with Recorder(path, shot=shot, overwrite=overwrite) as rec:
            declared.extend(feed_queue(session, key_expr, inbox, "record"))
            if on_ready is not None:
                on_ready(rec)
            end = None if duration_s is None else time.monotonic() + float(duration_s)
            while True:
                if _is_set(stop_event) or (end is not None and time.monotonic() >= end):
                    break
                timeout = _POLL_S if end is None else max(0.0, min(_POLL_S, end - time.monotonic()))
                try:
                    item = inbox.get(timeout=timeout)
                except queue.Empty:
                    rec.sink.tick(time.time_ns())
                    rec.flush_due()
                    continue
                _write(rec, item)
                rec.flush_due()
            undeclare_all(declared)  # stop the inflow, then write what already arrived
            while True:
                try:
                    _write(rec, inbox.get_nowait())
                except queue.Empty:
                    break
        return dataclasses.replace(rec.summary(), dropped=inbox.dropped)
    finally:
        undeclare_all(declared)
        if own:
            session.close()


def _write(rec: Recorder, item: tuple[str, str, Any, int]) -> None:
    what, key, value, t_ns = item
    try:
        if what == "put":
            rec.put(key, value, t_ns)
        else:
            rec.liveliness(key, value, t_ns)
    except Exception:  # noqa: BLE001 - one bad sample must not end a recording
        log.exception("record: could not write a sample on %s", key)


# --------------------------------------------------------------------------- an in-process run
def write_shotlog_mcap(shot: Any, shot_log: Any, path: str | os.PathLike, *, start_ns: int | None = None,
                       overwrite: bool = True, cut: Any = None) -> pathlib.Path:
    """An MCAP of an in-process run (``skyrail sim``), in the same format as a recording of the distributed run.

    Per tick i (log time ``start_ns + i * dt``): ``tick``, ``mocap/<subject>`` (true positions),
    ``state/<drone>`` (true states) and ``stats/<drone>`` (solve time, status, slack, framing
    error as in the report) as real skyrail messages on the shot's keys, so ``skyrail replay``
    of this file feeds ``monitor`` and ``view``; plus the scene, with each tick's planned
    horizon from the log; and the cut (``CutMsg`` on ``cut``, as the scene publishes it live: the shot put on
    air at tick k logged with sample k + 1, the moment it pictures; ``cut``: the shot's cut if it is known,
    :class:`studio.measure.cut.CutEntry` s or ``metrics.json``'s entries, else it is made from the log).
    `start_ns` defaults to now.
    """
    path = pathlib.Path(path)
    keys = ShotKeys.for_shot(shot)
    dt = float(shot_log.dt_s)
    t0 = time.time_ns() if start_ns is None else int(start_ns)
    subjects = subject_positions(shot, shot_log)
    intr = intrinsics_of(shot.camera)
    framing = {d.name: framing_errors(d, subjects, intr) for d in shot_log.drones}
    samples = max((len(d.states) for d in shot_log.drones), default=len(shot_log.times))
    cuts: dict[int, list[CutMsg]] = {}
    entries = cut_of(shot, shot_log)[0] if cut is None else [e if isinstance(e, CutEntry) else CutEntry(**e) for e in cut]
    for e in entries:
        msg = cut_message(e, dt)
        cuts.setdefault(msg.tick + 1, []).append(msg)
    cut_key = ExtKeys(keys).cut
    with Recorder(path, shot=shot, overwrite=overwrite) as rec:
        sink = rec.sink
        for i in range(samples):
            t_ns = t0 + round(i * dt * 1e9)
            t = shot_log.times[i] if i < len(shot_log.times) else i * dt
            sink.message(keys.tick, m.TickMsg(tick=i, t=t, dt=dt), t_ns)
            for name, path_s in subjects.items():
                if i < len(path_s):
                    p = [float(v) for v in path_s[i]]
                    sink.message(keys.mocap(name), m.MocapMsg(name=name, t=t, position=(p[0], p[1], p[2])), t_ns)
            for d in shot_log.drones:
                if i < len(d.states):
                    sink.message(keys.state(d.name), m.DroneStateMsg(drone=d.name, tick=i, t=t, x=[float(v) for v in d.states[i]],
                                                                     flying_state="flying"), t_ns)
                if i < len(d.plans) and sink.scene is not None:
                    sink.scene.horizon(d.name, d.plans[i], t_ns, radius_m=d.radius_m)
                if i < len(d.solve_ms):
                    errs = framing[d.name][i] if i < len(framing[d.name]) else []
                    sink.message(keys.stats(d.name), m.SolveStatsMsg(
                        drone=d.name, tick=i, solve_ms=float(d.solve_ms[i]),
                        status=d.status[i] if i < len(d.status) else "ok",
                        slack_max=float(d.slack_max[i]) if i < len(d.slack_max) else 0.0,
                        framing_px=float(max(errs)) if errs else None), t_ns)
            for c in cuts.get(i, ()):
                sink.put(cut_key, encode_ext(c), t_ns)
    return path


# --------------------------------------------------------------------------- the command
def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``skyrail record FILE.mcap [--duration S] [--shot SHOT] [--force]`` and the Zenoh flags."""
    parser.add_argument("file", metavar="FILE.mcap", help="the MCAP file to write")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: until ctrl-C or SIGTERM)")
    parser.add_argument("--shot", default=None, help="shot file or shipped shot name: draws its rails and obstacles, "
                                                     "actor sizes and camera frusta in the 3D scene")
    parser.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    add_zenoh_arguments(parser, identity="observer")
    return parser


def resolve_shot_arg(arg: str | None) -> Any:
    """The shot named by a `--shot` flag (a file or a shipped shot), or None; raises ShotError for a bad one."""
    if arg is None:
        return None
    return resolve_shot(arg)


def run_tool(name: str, args: argparse.Namespace, stop: threading.Event | None,
             body: Callable[[ZenohSession | None, threading.Event], int], *, offline: bool = False,
             hint: str | None = None) -> int:
    """The shell shared by ``record``, ``replay`` and ``view``: SIGINT/SIGTERM set `stop`, the Zenoh
    session is opened from the common flags (one line and exit 2 for a bad config, 1 when Zenoh
    cannot be reached; `hint`, what to do then, on the same line), ``body(session, stop)`` gives the
    exit code, and the session is closed. ``offline``: no session (``body`` gets None)."""
    stop = stop if stop is not None else threading.Event()
    with stop_on_signals(stop):
        if offline:
            return body(None, stop)
        try:
            session = open_session(args)
        except (SessionError, ValueError) as exc:
            told = f"; {hint}" if hint and isinstance(exc, SessionError) else ""
            print(f"skyrail {name}: {exc}{told}", file=sys.stderr)
            return EXIT_BAD_INPUT if isinstance(exc, ValueError) else EXIT_FAILED
        try:
            return body(session, stop)
        finally:
            session.close()


def run_server_tool(name: str, args: argparse.Namespace, stop: threading.Event | None,
                    serve: Callable[[ZenohSession | None, threading.Event, Callable[[Any], None]], None],
                    ready_line: Callable[[Any], str], *, offline: bool = False, hint: str | None = None) -> int:
    """:func:`run_tool` for a tool that serves until stopped (``view``, ``director``): ``serve(session, stop, on_ready)``
    blocks; `ready_line(server)` is printed once it listens; one line and exit 1 if it cannot (a RuntimeError)."""

    def body(session: ZenohSession | None, stop: threading.Event) -> int:
        try:
            serve(session, stop, lambda server: print(f"skyrail {name}: {ready_line(server)}", flush=True))
        except RuntimeError as exc:
            print(f"skyrail {name}: {exc}", file=sys.stderr)
            return EXIT_FAILED
        print(f"skyrail {name}: stopped", flush=True)
        return 0

    return run_tool(name, args, stop, body, offline=offline, hint=hint)


def run(args: argparse.Namespace, *, stop: threading.Event | None = None) -> int:
    """The CLI: 0 when the recording ended cleanly, 2 on bad input, 1 when Zenoh cannot be reached."""
    if args.duration is not None and not args.duration > 0:
        print(f"skyrail record: --duration: must be a positive number of seconds, got {args.duration}", file=sys.stderr)
        return EXIT_BAD_INPUT
    path = pathlib.Path(args.file)
    if path.exists() and not args.force:
        print(f"skyrail record: {path}: already exists (use --force to overwrite)", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not path.parent.is_dir():
        print(f"skyrail record: {path}: folder {path.parent} does not exist", file=sys.stderr)
        return EXIT_BAD_INPUT
    shot = resolve_shot_arg(args.shot)

    def body(session: ZenohSession, stop: threading.Event) -> int:
        until = f"for {args.duration:g} s" if args.duration else "until ctrl-C"
        summary = record(session, path, args.duration, stop, shot=shot, overwrite=args.force,
                         on_ready=lambda _rec: print(f"skyrail record: recording {EVERYTHING} to {path} {until}", flush=True))
        print(f"skyrail record: {summary.line()}", flush=True)
        return 0

    return run_tool("record", args, stop, body)
