"""``skyrail replay FILE.mcap [--speed X]``: a recording published back on Zenoh with its original timing.

Only the skyrail channels are published: those with metadata ``zenoh_kind: put`` (the raw
msgpack channels that ``skyrail record`` and ``write_shotlog_mcap`` write), each on its
``zenoh_key``, payload byte for byte, in log-time order, message k at ``(t_k - t_0) / speed``
after the start. Liveliness channels (``zenoh_kind: liveliness``) re-declare and undeclare the
agents' tokens at their times, so ``monitor`` sees the drones come alive. The JSON mirrors and
the Foxglove scene channels are not published (``view`` rebuilds the scene from the skyrail
messages). Publishers are express and blocking: a lockstep shot's bursts are replayed whole,
where Zenoh's default congestion control (drop) could lose samples. Before the first message,
replay waits (at most ``wait_s``) until every key it will publish has a subscriber known to its
session, so the first samples are not lost.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import pathlib
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from protocol.cliargs import positive
from protocol.shell import EXIT_BAD_INPUT
from protocol.zenoh_glue import LivelinessToken, Publisher, ZenohConfig, ZenohSession, add_zenoh_arguments, blocking_publisher, open_session
from studio.record import run_tool

__all__ = ["ReplaySummary", "add_arguments", "read_skyrail", "replay", "run", "skyrail_channels"]

log = logging.getLogger(__name__)

_SLEEP_MAX_S = 0.05


@dataclass
class ReplaySummary:
    path: pathlib.Path
    counts: dict[str, int] = field(default_factory=dict)
    liveliness_events: int = 0
    duration_s: float = 0.0
    stopped: bool = False

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def line(self) -> str:
        how = "stopped after" if self.stopped else "published"
        return (f"{how} {self.messages} message(s) on {len(self.counts)} skyrail key(s) and "
                f"{self.liveliness_events} liveliness change(s) in {self.duration_s:.1f} s from {self.path}")


def _kind(channel: Any) -> str | None:
    meta = channel.metadata or {}
    kind = meta.get("zenoh_kind")
    if kind is None and channel.message_encoding == "msgpack" and channel.topic.startswith("skyrail/"):
        kind = "put"  # a recording without metadata: the topic is the key
    return kind


def skyrail_channels(path: str | os.PathLike) -> dict[int, tuple[str, str]]:
    """The channels of a recording that replay publishes: channel id -> (kind ``put``/``liveliness``, Zenoh key)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out: dict[int, tuple[str, str]] = {}
    if summary is None:
        return out
    for cid, ch in summary.channels.items():
        kind = _kind(ch)
        if kind in ("put", "liveliness"):
            out[cid] = (kind, (ch.metadata or {}).get("zenoh_key", ch.topic))
    return out


def read_skyrail(path: str | os.PathLike) -> Iterator[tuple[int, str, str, bytes]]:
    """(log_time_ns, kind, key, payload) of every skyrail message of a recording, in log-time order."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            kind = _kind(channel)
            if kind not in ("put", "liveliness"):
                continue
            yield message.log_time, kind, (channel.metadata or {}).get("zenoh_key", channel.topic), message.data


def replay(session_or_args: ZenohSession | argparse.Namespace | ZenohConfig, path: str | os.PathLike,
           speed: float = 1.0, stop_event: threading.Event | None = None, *, wait_s: float = 1.0,
           on_start: Callable[[], None] | None = None) -> ReplaySummary:
    """Publish the skyrail messages of `path` on Zenoh with their recorded timing divided by `speed` (blocking).

    `session_or_args`: an open session (left open) or Zenoh flags / config (opened and closed
    here). Stops early when `stop_event` (anything with ``is_set()``) is set. Raises ValueError
    for a bad `speed`, OSError / ``mcap`` errors for an unreadable file.
    """
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be a positive number, got {speed!r}")
    path = pathlib.Path(path)
    channels = skyrail_channels(path)
    own = not isinstance(session_or_args, ZenohSession)
    session = open_session(session_or_args) if own else session_or_args
    publishers: dict[str, Publisher] = {}
    tokens: dict[str, LivelinessToken] = {}
    summary = ReplaySummary(path)
    try:
        for kind, key in channels.values():
            if kind == "put" and key not in publishers:
                publishers[key] = blocking_publisher(session, key)
        end_wait = time.monotonic() + wait_s
        while publishers and time.monotonic() < end_wait and not _stopped(stop_event):
            if all(p.matching_status.matching for p in publishers.values()):
                break
            time.sleep(0.005)
        if on_start is not None:
            on_start()
        t_start = time.perf_counter()
        first_ns: int | None = None
        for log_ns, kind, key, data in read_skyrail(path):
            if first_ns is None:
                first_ns = log_ns
            due = t_start + (log_ns - first_ns) / 1e9 / speed
            while (left := due - time.perf_counter()) > 0:
                if _stopped(stop_event):
                    break
                time.sleep(min(left, _SLEEP_MAX_S))
            if _stopped(stop_event):
                summary.stopped = True
                break
            if kind == "put":
                pub = publishers.get(key)
                if pub is None:
                    pub = publishers[key] = blocking_publisher(session, key)
                pub.put(data)
                summary.counts[key] = summary.counts.get(key, 0) + 1
            else:
                _liveliness(session, tokens, key, data)
                summary.liveliness_events += 1
        summary.duration_s = time.perf_counter() - t_start
        return summary
    finally:
        for obj in [*tokens.values(), *publishers.values()]:
            try:
                obj.undeclare()
            except Exception as exc:  # noqa: BLE001
                log.debug("undeclare %r: %s", obj, exc)
        if own:
            session.close()


def _stopped(stop_event: Any) -> bool:
    return stop_event is not None and bool(stop_event.is_set())


def _liveliness(session: ZenohSession, tokens: dict[str, Any], key: str, data: bytes) -> None:
    try:
        alive = bool(json.loads(data).get("alive"))
    except (ValueError, AttributeError):
        log.warning("replay: a liveliness record on %s is not {\"alive\": bool}; skipped", key)
        return
    if alive and key not in tokens:
        tokens[key] = session.liveliness().declare_token(key)
    elif not alive and key in tokens:
        tokens.pop(key).undeclare()


# --------------------------------------------------------------------------- the command
def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``skyrail replay FILE.mcap [--speed X]`` and the Zenoh flags."""
    parser.add_argument("file", metavar="FILE.mcap", help="a recording of skyrail record (or of skyrail sim)")
    parser.add_argument("--speed", type=positive, default=1.0, metavar="X",
                        help="play X times as fast as recorded (default 1.0; 0.5 is half speed)")
    add_zenoh_arguments(parser)
    return parser


def run(args: argparse.Namespace, *, stop: threading.Event | None = None) -> int:
    """The CLI: 0 when the file was replayed (or stopped by ctrl-C), 2 on bad input, 1 when Zenoh cannot be reached."""
    path = pathlib.Path(args.file)
    try:
        channels = skyrail_channels(path)
    except (OSError, McapError, ValueError, EOFError) as exc:
        print(f"skyrail replay: {path}: cannot read it as MCAP: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not channels:
        print(f"skyrail replay: {path}: no skyrail channels in this file", file=sys.stderr)
        return EXIT_BAD_INPUT

    def body(session: ZenohSession, stop: threading.Event) -> int:
        summary = replay(session, path, args.speed, stop, on_start=lambda: print(
            f"skyrail replay: publishing {len(channels)} channel(s) of {path} at {args.speed:g}x", flush=True))
        print(f"skyrail replay: {summary.line()}", flush=True)
        return 0

    return run_tool("replay", args, stop, body)
