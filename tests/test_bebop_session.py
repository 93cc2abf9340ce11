"""The pure ARSDK3 session pieces: sequence counters, duplicate filter, acks, pongs and retry bookkeeping."""

from __future__ import annotations

import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bebop_bridge import arsdk
from bebop_bridge.arsdk import Frame, FrameType, decode_datagram, encode_frame
from bebop_bridge.session import (
    AckTracker,
    ArsdkEndpoint,
    Deduplicator,
    SeqCounters,
    ack_frame_for,
    acked_seq,
    frame_for,
    pong_for,
)

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# --------------------------------------------------------------------------------------
# Golden acks and pongs (from the notes)
# --------------------------------------------------------------------------------------


def test_golden_ack_for_event_126_seq_42() -> None:
    event_frame = Frame(FrameType.DATA_WITH_ACK, 126, 42, b"\x01\x04\x01\x00\x02\x00\x00\x00")
    ack = ack_frame_for(event_frame, SeqCounters())
    assert encode_frame(ack) == h("01 fe 00 08 00 00 00 2a")
    assert acked_seq(ack) == (126, 42)



def test_golden_pong() -> None:
    # ping payload: timespec 1 s, 500_000_000 ns (0x1dcd6500)
    ping_bytes = h("02 00 07 0f 00 00 00 01 00 00 00 00 65 cd 1d")
    (ping,) = decode_datagram(ping_bytes)
    assert (ping.buffer_id, ping.seq, ping.payload) == (0, 7, struct.pack("<II", 1, 500_000_000))
    counters = SeqCounters()
    pong = pong_for(ping, counters)
    assert encode_frame(pong) == h("02 01 00 0f 00 00 00 01 00 00 00 00 65 cd 1d")
    assert encode_frame(pong_for(ping, counters)) == h("02 01 01 0f 00 00 00 01 00 00 00 00 65 cd 1d")



# --------------------------------------------------------------------------------------
# Sequence numbers and dedup
# --------------------------------------------------------------------------------------


def test_seq_counters_start_at_zero_and_wrap() -> None:
    c = SeqCounters()
    assert c.peek(11) == 0
    seqs = [c.next(11) for _ in range(258)]
    assert seqs[:3] == [0, 1, 2] and seqs[255] == 255 and seqs[256:] == [0, 1]
    assert c.next(10) == 0  # independent per buffer
    assert c.next(139) == 0
    c.reset(11)
    assert c.next(11) == 0


def test_ack_frames_use_their_own_counter() -> None:
    c = SeqCounters()
    f = Frame(FrameType.DATA_WITH_ACK, 126, 200, b"")
    acks = [ack_frame_for(f, c) for _ in range(3)]
    assert [a.seq for a in acks] == [0, 1, 2]
    assert all(a.type == FrameType.ACK and a.buffer_id == 254 and a.payload == b"\xc8" for a in acks)
    assert c.next(126) == 0  # acking did not touch the data buffer's counter
    with pytest.raises(ValueError):
        ack_frame_for(Frame(FrameType.ACK, 254, 0, b"\x00"), c)


def _f(buffer_id: int, seq: int) -> Frame:
    return Frame(FrameType.DATA_WITH_ACK, buffer_id, seq, b"")


def test_dedup_rule() -> None:
    d = Deduplicator()
    assert d.accept(_f(126, 0))  # initial last 0xff -> seq 0 accepted
    assert not d.accept(_f(126, 0))  # retry of the same frame
    assert d.accept(_f(126, 1))
    assert d.accept(_f(126, 5))  # gaps are fine
    assert not d.accept(_f(126, 4))  # old
    assert not d.accept(_f(126, 251))  # 10 behind (mod 256)
    assert d.accept(_f(126, 250))  # 11 behind counts as new (diff 245)
    assert d.accept(_f(127, 17))  # per buffer: 127 untouched (diff from 0xff = 18)


def test_dedup_wraps_around() -> None:
    d = Deduplicator()
    accepted = [d.accept(_f(127, s & 0xFF)) for s in range(600)]
    assert all(accepted)
    assert not d.accept(_f(127, (599 - 3) & 0xFF))


@FAST
@given(st.integers(0, 255), st.integers(0, 255))
def test_dedup_matches_mod_rule(last: int, seq: int) -> None:
    d = Deduplicator()
    d._last[126] = last  # white-box: put the receiver in an arbitrary state
    assert d.accept(_f(126, seq)) == (1 <= (seq - last) % 256 <= 245)


# --------------------------------------------------------------------------------------
# AckTracker
# --------------------------------------------------------------------------------------


def test_ack_tracker_retry_timing_and_ack() -> None:
    t = AckTracker()
    f = frame_for(arsdk.takeoff(), SeqCounters())
    assert t.send(f, 10.0)
    assert t.due(10.149) == []
    assert t.due(10.150) == [f]  # first retry, same frame (same seq)
    assert t.retries_of(f) == 1
    assert t.due(10.200) == []  # timer restarted at the resend
    assert t.due(10.300) == [f]
    ack = Frame(FrameType.ACK, 139, 0, bytes((f.seq,)))
    assert t.on_ack(ack) == f
    assert len(t) == 0 and t.due(20.0) == [] and t.given_up() == []
    assert t.on_ack(ack) is None  # late duplicate ack


def test_ack_tracker_gives_up_after_five_retries() -> None:
    t = AckTracker()
    f = Frame(FrameType.DATA_WITH_ACK, 11, 3, arsdk.landing().payload)
    t.send(f, 0.0)
    resent = []
    now = 0.0
    for _ in range(10):
        now += 0.15
        resent += t.due(now)
    assert resent == [f] * 5
    assert t.given_up() == [f]
    assert t.given_up() == []  # drained
    assert len(t) == 0


def test_ack_tracker_emergency_retries_forever() -> None:
    t = AckTracker()
    e = frame_for(arsdk.emergency(), SeqCounters())
    other = Frame(FrameType.DATA_WITH_ACK, 11, 0, arsdk.takeoff().payload)
    t.send(e, 0.0)
    t.send(other, 0.0)
    count = 0
    for i in range(1, 101):
        count += t.due(i * 0.15).count(e)
    assert count == 100
    assert t.given_up() == [other]
    assert t.on_ack(Frame(FrameType.ACK, 140, 0, bytes((e.seq,)))) == e
    assert len(t) == 0


def test_ack_tracker_ignores_non_ack_frames_and_keys_by_buffer() -> None:
    t = AckTracker()
    assert not t.send(frame_for(arsdk.pcmd(0, 0, 0, 0, 0), SeqCounters()), 0.0)
    a = Frame(FrameType.DATA_WITH_ACK, 11, 0, b"a")
    b = Frame(FrameType.DATA_WITH_ACK, 12, 0, b"b")
    t.send(a, 0.0)
    t.send(b, 0.05)
    assert t.next_deadline() == pytest.approx(0.15)
    assert t.on_ack(Frame(FrameType.ACK, 140, 5, b"\x00")) == b
    assert t.pending() == [a]
    assert t.on_ack(Frame(FrameType.DATA, 139, 0, b"\x00")) is None  # not an ACK
    assert t.retries_of(a) == 0
    assert t.send(Frame(FrameType.DATA_WITH_ACK, 11, 1, b""), 0.0, retry_forever=True)




# --------------------------------------------------------------------------------------
# ArsdkEndpoint
# --------------------------------------------------------------------------------------


def resends(endpoint: ArsdkEndpoint, frame: Frame, periods: int) -> int:
    return sum(endpoint.due(i * 0.15).count(frame) for i in range(1, periods + 1))


def test_endpoint_retries_as_the_table_says() -> None:
    ep = ArsdkEndpoint()
    settings_req = ep.outgoing(arsdk.all_settings(), 0.0)  # XML timeout="RETRY"
    takeoff = ep.outgoing(arsdk.takeoff(), 0.0)  # 5 retries
    forced = ep.outgoing(arsdk.all_states(), 0.0, retry_forever=False)  # the caller overrides the table
    assert settings_req.seq == 0 and takeoff.seq == 1 and forced.seq == 2  # one counter for buffer 11
    assert resends(ep, settings_req, 30) == 30
    assert ep.given_up() == [takeoff, forced]


def test_endpoint_acks_duplicates_once_delivered() -> None:
    ep = ArsdkEndpoint()
    event = Frame(FrameType.DATA_WITH_ACK, 126, 0, arsdk.encode_event(arsdk.AllStatesChanged()).payload)
    first = ep.receive(encode_frame(event))
    again = ep.receive(encode_frame(event))  # a retry whose ack was lost
    assert first.data == [event] and again.data == []
    assert [acked_seq(r) for r in first.replies + again.replies] == [(126, 0), (126, 0)]
    assert (ep.stats.duplicates, ep.stats.acks_sent) == (1, 2)
