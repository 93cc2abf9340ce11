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
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from protocol.cliargs import positive
from protocol.shell import EXIT_BAD_INPUT
from protocol.zenoh_glue import (
    LivelinessToken,
    Publisher,
    ZenohConfig,
    ZenohSession,
    add_zenoh_arguments,
    blocking_publisher,
    open_session,
    undeclare_all,
)
from studio.recording.record import run_tool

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
    truncated: bool = False   # the file had no summary (its recorder was killed): what was whole was played

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def line(self) -> str:
        how = "stopped after" if self.stopped else "published"
        cut = (f" (a truncated recording: recovered {self.messages} message(s) up to where the recorder was cut off)"
               if self.truncated else "")
        return (f"{how} {self.messages} message(s) on {len(self.counts)} skyrail key(s) and "
                f"{self.liveliness_events} liveliness change(s) in {self.duration_s:.1f} s from {self.path}{cut}")


def _kind(channel: Any) -> str | None:
    meta = channel.metadata or {}
    kind = meta.get("zenoh_kind")
    if kind is None and channel.message_encoding == "msgpack" and channel.topic.startswith("skyrail/"):
        kind = "put"  # a recording without metadata: the topic is the key
    return kind


def _summary(path: str | os.PathLike) -> Any:
    """The file's summary, or None when it has none (a recorder killed before it finished the file)."""
    with open(path, "rb") as f:
        try:
            return make_reader(f).get_summary()
        except (McapError, EOFError, ValueError, struct.error):
            return None


def _streamed(path: str | os.PathLike) -> Iterator[tuple[Any, Any]]:
    """(channel, message) of a file read front to back, as far as it is whole (the records up to a cut are kept)."""
    channels: dict[int, Any] = {}
    with open(path, "rb") as f:
        records = StreamReader(f, skip_magic=False, emit_chunks=False).records
        whole = False   # past the magic and the header: an error from here on is where the file was cut
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except (McapError, EOFError, ValueError, struct.error, zstandard.ZstdError):
                if not whole:
                    raise   # not an MCAP file at all
                return   # the cut: what came before it is the recording
            whole = True
            if isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message) and record.channel_id in channels:
                yield channels[record.channel_id], record


def is_truncated(path: str | os.PathLike) -> bool:
    """Whether a recording has no summary (its recorder was killed): replay then reads it as far as it is whole."""
    return _summary(path) is None


def skyrail_channels(path: str | os.PathLike) -> dict[int, tuple[str, str]]:
    """The channels of a recording that replay publishes: channel id -> (kind ``put``/``liveliness``, Zenoh key)."""
    summary = _summary(path)
    if summary is not None:
        chans = summary.channels.values()
    else:
        chans = {ch.id: ch for ch, _ in _streamed(path)}.values()
    out: dict[int, tuple[str, str]] = {}
    for ch in chans:
        kind = _kind(ch)
        if kind in ("put", "liveliness"):
            out[ch.id] = (kind, (ch.metadata or {}).get("zenoh_key", ch.topic))
    return out


def read_skyrail(path: str | os.PathLike) -> Iterator[tuple[int, str, str, bytes]]:
    """(log_time_ns, kind, key, payload) of every skyrail message of a recording, in log-time order.

    A truncated recording (no summary) is read front to back as far as it is whole: the recorder's
    log times never go back, so its file order is its log-time order.
    """
    if _summary(path) is not None:
        with open(path, "rb") as f:
            pairs = ((ch, msg) for _s, ch, msg in make_reader(f).iter_messages(log_time_order=True))
            yield from _skyrail_only(pairs)
    else:
        yield from _skyrail_only(_streamed(path))


def _skyrail_only(pairs) -> Iterator[tuple[int, str, str, bytes]]:
    for channel, message in pairs:
        kind = _kind(channel)
        if kind in ("put", "liveliness"):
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
    summary = ReplaySummary(path, truncated=is_truncated(path))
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
        undeclare_all([*publishers.values(), *tokens.values()])   # from the end: the tokens, then the publishers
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
