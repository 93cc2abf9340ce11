"""One end of an ARSDK3 link (controller or drone) without I/O: sequence numbers, framing, duplicate filtering, acks, ping/pong and retries.

The pieces (:class:`SeqCounters`, :class:`Deduplicator`, :class:`AckTracker`, the ack and pong
builders) are usable alone; :class:`ArsdkEndpoint` puts them together. The link's socket shell
(:mod:`bebop_bridge.bebop`) and the emulated drone (:mod:`bebop_bridge.emulator_core`, behind the
emulator's sockets) hand every received datagram to :meth:`ArsdkEndpoint.receive` and send back what
it returns; what to *do* with the data frames (events or commands) is theirs. The bytes themselves
are :mod:`bebop_bridge.arsdk`'s.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from bebop_bridge.arsdk import (
    ACK_BUFFER_OFFSET,
    ArsdkDecodeError,
    BufferId,
    Frame,
    FrameType,
    Outgoing,
    ack_buffer_id,
    decode_datagram_lenient,
)

__all__ = [
    "SeqCounters",
    "Deduplicator",
    "DEDUP_WINDOW",
    "ack_frame_for",
    "acked_seq",
    "pong_for",
    "frame_for",
    "AckTracker",
    "ACK_TIMEOUT_S",
    "MAX_RETRIES",
    "EndpointStats",
    "Received",
    "ArsdkEndpoint",
    "ping_payload",
    "ping_time",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# Sequence numbers, dedup, acks, ping/pong
# --------------------------------------------------------------------------------------


class SeqCounters:
    """Per-buffer u8 send sequence numbers: the first seq of each buffer is 0, wrapping at 256."""

    def __init__(self) -> None:
        self._last: dict[int, int] = {}

    def next(self, buffer_id: int) -> int:
        """Allocate and return the next seq for ``buffer_id``."""
        if not 0 <= buffer_id <= 0xFF:
            raise ValueError(f"buffer id must be in 0..255, got {buffer_id}")
        seq = (self._last.get(buffer_id, 0xFF) + 1) & 0xFF
        self._last[buffer_id] = seq
        return seq

    def peek(self, buffer_id: int) -> int:
        """The seq that :meth:`next` would return, without consuming it."""
        return (self._last.get(buffer_id, 0xFF) + 1) & 0xFF

    def reset(self, buffer_id: int | None = None) -> None:
        """Forget one buffer's counter (or all of them), e.g. after a reconnection."""
        if buffer_id is None:
            self._last.clear()
        else:
            self._last.pop(buffer_id, None)


DEDUP_WINDOW = 10
"""A frame up to this many seqs behind the last accepted one is a duplicate."""


class Deduplicator:
    """Receiver-side duplicate filter per buffer (arsdk-ng rule).

    A frame is accepted when ``(seq - last) mod 256`` is in ``1..245``; the last seq starts
    at 0xff so seq 0 is accepted first.  Rejected frames are duplicates (typically retries
    whose ack was lost): the caller must still ack them if they are DATA_WITH_ACK.
    """

    def __init__(self) -> None:
        self._last: dict[int, int] = {}

    def accept(self, frame: Frame) -> bool:
        """Return True (and remember the seq) if the frame is new, False for a duplicate."""
        last = self._last.get(frame.buffer_id, 0xFF)
        diff = (frame.seq - last) & 0xFF
        if 1 <= diff <= 0xFF - DEDUP_WINDOW:
            self._last[frame.buffer_id] = frame.seq
            return True
        return False

    def reset(self, buffer_id: int | None = None) -> None:
        """Forget one buffer's history (or all of it)."""
        if buffer_id is None:
            self._last.clear()
        else:
            self._last.pop(buffer_id, None)


def ack_frame_for(frame: Frame, counters: SeqCounters) -> Frame:
    """The ACK for ``frame``: type 1 on buffer id+128, payload = the acked seq (1 byte)."""
    ack_id = ack_buffer_id(frame.buffer_id)
    return Frame(FrameType.ACK, ack_id, counters.next(ack_id), bytes((frame.seq,)))


def acked_seq(ack: Frame) -> tuple[int, int]:
    """Return ``(acked buffer id, acked seq)`` of an ACK frame; raise ArsdkDecodeError if it is not one."""
    if ack.type != FrameType.ACK:
        raise ArsdkDecodeError(f"not an ACK frame (type {ack.type})")
    if ack.buffer_id < ACK_BUFFER_OFFSET:
        raise ArsdkDecodeError(f"ACK frame on non-ack buffer {ack.buffer_id}")
    if len(ack.payload) < 1:
        raise ArsdkDecodeError("ACK frame without payload")
    return ack.buffer_id - ACK_BUFFER_OFFSET, ack.payload[0]


def pong_for(ping_frame: Frame, counters: SeqCounters) -> Frame:
    """The PONG answering a PING: the ping's payload echoed unchanged on buffer 1 (type DATA)."""
    return Frame(FrameType.DATA, BufferId.PONG, counters.next(BufferId.PONG), ping_frame.payload)


def frame_for(message: Outgoing, counters: SeqCounters) -> Frame:
    """Wrap a built message in a frame with the buffer's next seq."""
    return Frame(message.frame_type, message.buffer_id, counters.next(message.buffer_id), message.payload)


ACK_TIMEOUT_S = 0.150
MAX_RETRIES = 5
_TIME_EPS_S = 1e-9  # tolerate float rounding in caller-supplied timestamps


@dataclass(slots=True)
class _Pending:
    frame: Frame
    last_sent_s: float
    retries: int
    forever: bool


class AckTracker:
    """Retry bookkeeping for DATA_WITH_ACK frames sent by us (no clock: time is passed in).

    ``send`` registers a frame just sent; ``on_ack`` clears it; ``due(now)`` returns the frames
    to resend now (same seq) and counts the retry; after ``max_retries`` resends without ack a
    frame moves to ``given_up()``.  Frames on the emergency buffer (12) retry forever.
    """

    def __init__(
        self,
        timeout_s: float = ACK_TIMEOUT_S,
        max_retries: int = MAX_RETRIES,
        forever_buffers: Iterable[int] = (BufferId.C2D_EMERGENCY,),
    ) -> None:
        if timeout_s <= 0:
            raise ValueError("timeout_s must be positive")
        if max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        self.timeout_s = timeout_s
        self.max_retries = max_retries
        self.forever_buffers = frozenset(int(b) for b in forever_buffers)
        self._pending: dict[tuple[int, int], _Pending] = {}
        self._given_up: list[Frame] = []

    def send(self, frame: Frame, now_s: float, retry_forever: bool | None = None) -> bool:
        """Register ``frame`` as sent at ``now_s``; returns False (not tracked) unless it is DATA_WITH_ACK.

        ``retry_forever`` overrides the per-buffer policy (e.g. for XML ``timeout="RETRY"`` commands).
        """
        if frame.type != FrameType.DATA_WITH_ACK:
            return False
        forever = frame.buffer_id in self.forever_buffers if retry_forever is None else retry_forever
        self._pending[(frame.buffer_id, frame.seq)] = _Pending(frame, now_s, 0, forever)
        return True

    def on_ack(self, ack_frame: Frame) -> Frame | None:
        """Clear the frame acknowledged by ``ack_frame``; return it, or None if nothing matched."""
        try:
            key = acked_seq(ack_frame)
        except ArsdkDecodeError:
            return None
        pending = self._pending.pop(key, None)
        return pending.frame if pending is not None else None

    def due(self, now_s: float) -> list[Frame]:
        """Frames whose ack timed out and must be resent now (same seq), in send order."""
        resend: list[Frame] = []
        for key, p in list(self._pending.items()):
            if now_s - p.last_sent_s < self.timeout_s - _TIME_EPS_S:
                continue
            if not p.forever and p.retries >= self.max_retries:
                del self._pending[key]
                self._given_up.append(p.frame)
                continue
            p.retries += 1
            p.last_sent_s = now_s
            resend.append(p.frame)
        return resend

    def given_up(self) -> list[Frame]:
        """Drain and return the frames that exhausted their retries."""
        out, self._given_up = self._given_up, []
        return out

    def next_deadline(self) -> float | None:
        """Earliest time at which :meth:`due` may have work, or None if nothing is pending."""
        if not self._pending:
            return None
        return min(p.last_sent_s for p in self._pending.values()) + self.timeout_s

    def pending(self) -> list[Frame]:
        """Frames still waiting for an ack."""
        return [p.frame for p in self._pending.values()]

    def retries_of(self, frame: Frame) -> int | None:
        """How many times ``frame`` has been resent, or None if it is not pending."""
        p = self._pending.get((frame.buffer_id, frame.seq))
        return p.retries if p is not None else None

    def __len__(self) -> int:
        return len(self._pending)

    def clear(self) -> None:
        """Drop everything (e.g. on disconnection)."""
        self._pending.clear()
        self._given_up.clear()



# --------------------------------------------------------------------------------------
# The endpoint: all of the above for one side of the link
# --------------------------------------------------------------------------------------

_TIMESPEC = struct.Struct("<II")


def ping_payload(now_s: float) -> bytes:
    """A PING payload: the send time as a timespec (u32 seconds, u32 nanoseconds, little-endian)."""
    now_s = max(0.0, now_s)
    sec = int(now_s)
    return _TIMESPEC.pack(sec & 0xFFFFFFFF, min(999_999_999, int((now_s - sec) * 1e9)))


def ping_time(payload: bytes) -> float | None:
    """The time in a PONG's echoed timespec, or None if it is not one of ours."""
    if len(payload) != _TIMESPEC.size:
        return None
    sec, nsec = _TIMESPEC.unpack(payload)
    return sec + nsec * 1e-9


@dataclass(slots=True)
class EndpointStats:
    """Counters of what arrived (for logs, tests and the operator)."""

    datagrams: int = 0
    frames: int = 0
    garbage_datagrams: int = 0  # datagrams with an undecodable part (the valid frames before it are kept)
    garbage_bytes: int = 0
    duplicates: int = 0
    dropped: int = 0  # frames removed by the fault-injection hook
    bad_buffer: int = 0  # data frames on a buffer id >= 128 (an ack buffer: cannot be acked): dropped
    bad_acks: int = 0  # ACK frames that match nothing we sent, or malformed
    acks_sent: int = 0
    acks_received: int = 0
    pings_answered: int = 0
    pongs_received: int = 0


@dataclass(slots=True)
class Received:
    """What one datagram produced."""

    data: list[Frame] = field(default_factory=list)  # new data frames (not ping/pong), in order
    replies: list[Frame] = field(default_factory=list)  # acks and pongs to send back now
    acked: list[Frame] = field(default_factory=list)  # our frames this datagram acknowledged
    pongs: list[Frame] = field(default_factory=list)


class ArsdkEndpoint:
    """Sequencing and reliability of one side of the link; time is passed in.

    Every DATA_WITH_ACK frame is acked (by frame type, whatever its buffer), duplicates
    included; duplicates are then dropped. Pings are answered with pongs. Frames we send with
    DATA_WITH_ACK are tracked by an :class:`AckTracker` (150 ms, 5 retries; forever on buffer 12
    and for the table's RETRY commands).
    ``drop`` (tests) removes chosen incoming frames before anything else sees them.
    """

    def __init__(
        self,
        *,
        ack_timeout_s: float = ACK_TIMEOUT_S,
        max_retries: int = MAX_RETRIES,
        drop: Callable[[Frame], bool] | None = None,
    ) -> None:
        self.seq = SeqCounters()
        self.dedup = Deduplicator()
        self.acks = AckTracker(ack_timeout_s, max_retries)
        self.stats = EndpointStats()
        self.drop = drop

    def reset(self) -> None:
        """Forget sequence numbers, duplicates and pending acks (a new session)."""
        self.seq.reset()
        self.dedup.reset()
        self.acks.clear()

    def receive(self, data: bytes) -> Received:
        """Process one datagram; never raises for bad input (it is counted instead)."""
        out = Received()
        st = self.stats
        st.datagrams += 1
        frames, garbage = decode_datagram_lenient(data)
        if garbage or not frames:
            st.garbage_datagrams += 1
            st.garbage_bytes += garbage if garbage else len(data)
        for f in frames:
            st.frames += 1
            if self.drop is not None and self.drop(f):
                st.dropped += 1
                continue
            if f.type == FrameType.ACK:
                acked = self.acks.on_ack(f) if f.buffer_id >= ACK_BUFFER_OFFSET and f.payload else None
                if acked is None:
                    st.bad_acks += 1
                else:
                    st.acks_received += 1
                    out.acked.append(acked)
                continue
            if f.buffer_id >= ACK_BUFFER_OFFSET:
                # data on an ack buffer id: no valid sender does this, and it cannot be acked
                st.bad_buffer += 1
                continue
            if f.type == FrameType.DATA_WITH_ACK:
                out.replies.append(ack_frame_for(f, self.seq))
                st.acks_sent += 1
            if not self.dedup.accept(f):
                st.duplicates += 1
                continue
            if f.buffer_id == BufferId.PING:
                out.replies.append(pong_for(f, self.seq))
                st.pings_answered += 1
            elif f.buffer_id == BufferId.PONG:
                out.pongs.append(f)
                st.pongs_received += 1
            else:
                out.data.append(f)
        return out

    def outgoing(self, message: Outgoing, now_s: float, *, retry_forever: bool | None = None) -> Frame:
        """Frame ``message`` with its buffer's next seq, tracking it for retries if it needs an ack.

        The message retries forever if the table says so (XML ``timeout="RETRY"``) or its buffer
        does (12); ``retry_forever`` overrides both.
        """
        frame = frame_for(message, self.seq)
        if retry_forever is None and message.retry_forever:
            retry_forever = True
        self.acks.send(frame, now_s, retry_forever=retry_forever)
        return frame

    def ping(self, now_s: float) -> Frame:
        """A PING frame carrying ``now_s``."""
        return Frame(FrameType.DATA, BufferId.PING, self.seq.next(BufferId.PING), ping_payload(now_s))

    def due(self, now_s: float) -> list[Frame]:
        """Our unacknowledged frames to resend now (same seq)."""
        return self.acks.due(now_s)

    def given_up(self) -> list[Frame]:
        """Our frames that exhausted their retries (drained)."""
        return self.acks.given_up()
