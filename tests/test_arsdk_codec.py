"""Golden-byte, round-trip and fuzz tests for the pure ARSDK3 (Bebop 2) codec."""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bebop_bridge import arsdk
from bebop_bridge.arsdk import (
    COMMANDS,
    MESSAGES,
    AlertState,
    AlertStateChanged,
    AllSettingsChanged,
    AllStatesChanged,
    AltitudeChanged,
    ArsdkDecodeError,
    ArsdkHandshakeRefused,
    ArsdkUnknownMessage,
    AttitudeChanged,
    BatteryStateChanged,
    BufferId,
    CameraOrientation,
    CameraOrientationV2,
    Delivery,
    Direction,
    Disconnection,
    DisconnectionCause,
    Event,
    FlyingState,
    FlyingStateChanged,
    Frame,
    FrameType,
    MaxAltitudeChanged,
    MaxDistanceChanged,
    MaxRotationSpeedChanged,
    MaxTiltChanged,
    MaxVerticalSpeedChanged,
    MessageSpec,
    NoFlyOverMaxDistanceChanged,
    Outgoing,
    PositionChanged,
    SpeedChanged,
    VelocityRange,
    WifiSignalChanged,
    decode_command,
    decode_datagram,
    decode_datagram_lenient,
    decode_event,
    encode_command,
    encode_datagram,
    encode_event,
    encode_frame,
    handshake_reply,
    handshake_request,
    parse_handshake_reply,
    parse_handshake_request,
    spec_for,
)
from bebop_bridge.session import SeqCounters, frame_for

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def h(text: str) -> bytes:
    return bytes.fromhex(text)


def framed(message: Outgoing, seq: int) -> bytes:
    """Encode a builder's message with an explicit seq."""
    return encode_frame(Frame(message.frame_type, message.buffer_id, seq, message.payload))


def counters_at(buffer_id: int, next_seq: int) -> SeqCounters:
    c = SeqCounters()
    for _ in range(next_seq):
        c.next(buffer_id)
    return c


# --------------------------------------------------------------------------------------
# Constants
# --------------------------------------------------------------------------------------


def test_constants() -> None:
    assert (FrameType.ACK, FrameType.DATA, FrameType.DATA_LOW_LATENCY, FrameType.DATA_WITH_ACK) == (1, 2, 3, 4)
    assert (BufferId.PING, BufferId.PONG) == (0, 1)
    assert (BufferId.C2D_NONACK, BufferId.C2D_ACK, BufferId.C2D_EMERGENCY) == (10, 11, 12)
    assert (BufferId.D2C_EVENT, BufferId.D2C_NAVDATA) == (126, 127)
    assert arsdk.ack_buffer_id(126) == 254 and arsdk.ack_buffer_id(11) == 139
    with pytest.raises(ValueError):
        arsdk.ack_buffer_id(128)
    assert FlyingState.HOVERING == 2 and FlyingState.EMERGENCY_LANDING == 8
    assert AlertState.CUT_OUT == 2 and AlertState.MAGNETO_LOW_EARTH_FIELD == 8
    assert issubclass(ArsdkDecodeError, ValueError)


# --------------------------------------------------------------------------------------
# Golden command frames (from the notes)
# --------------------------------------------------------------------------------------


def test_golden_pcmd() -> None:
    msg = arsdk.pcmd(1, 0, 20, 0, 0)
    assert (msg.buffer_id, msg.frame_type) == (10, FrameType.DATA)
    assert framed(msg, 5) == h("02 0a 05 14 00 00 00 01 00 02 00 01 00 14 00 00 00 00 00 00")
    # through a SeqCounters, at its 6th allocation
    frame = frame_for(msg, counters_at(10, 5))
    assert encode_frame(frame) == h("02 0a 05 14 00 00 00 01 00 02 00 01 00 14 00 00 00 00 00 00")


def test_pcmd_clamps_and_timestamp() -> None:
    msg = arsdk.pcmd(1, 250, -300, 101, -101, timestamp_and_seq=arsdk.pcmd_timestamp_and_seq(0x123456, 0x78))
    cmd = decode_command(msg.payload, "BbbbbI", strict=True)
    assert cmd.ids == (1, 0, 2)
    assert cmd.args == (1, 100, -100, 100, -100, 0x78123456)
    assert decode_command(arsdk.pcmd(0, 5, 5, 5, 5).payload, "BbbbbI").args[0] == 0
    assert decode_command(arsdk.pcmd(True, 0, 0, 0, 0).payload, "BbbbbI").args[0] == 1
    with pytest.raises(ValueError):
        arsdk.pcmd(1, 0, 0, 0, 0, timestamp_and_seq=-1)


def test_golden_takeoff() -> None:
    msg = arsdk.takeoff()
    assert (msg.buffer_id, msg.frame_type) == (11, FrameType.DATA_WITH_ACK)
    assert framed(msg, 1) == h("04 0b 01 0b 00 00 00 01 00 01 00")


def test_golden_emergency() -> None:
    msg = arsdk.emergency()
    assert (msg.buffer_id, msg.frame_type) == (12, FrameType.DATA_WITH_ACK)
    assert framed(msg, 1) == h("04 0c 01 0b 00 00 00 01 00 04 00")


def test_golden_camera_orientation_v2() -> None:
    msg = arsdk.camera_orientation_v2(-30.0, 0.0)
    assert (msg.buffer_id, msg.frame_type) == (10, FrameType.DATA)
    assert framed(msg, 6) == h("02 0a 06 13 00 00 00 01 01 01 00 00 00 f0 c1 00 00 00 00")


def test_golden_max_tilt() -> None:
    msg = arsdk.set_max_tilt(10.0)
    assert (msg.buffer_id, msg.frame_type) == (11, FrameType.DATA_WITH_ACK)
    assert framed(msg, 5) == h("04 0b 05 0f 00 00 00 01 02 01 00 00 00 20 41")


# --------------------------------------------------------------------------------------
# Hand-computed golden frames
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("message", "seq", "expected"),
    [
        # Landing 1.0.3 on the ack buffer
        (arsdk.landing(), 2, "04 0b 02 0b 00 00 00 01 00 03 00"),
        # FlatTrim 1.0.0
        (arsdk.flat_trim(), 0, "04 0b 00 0b 00 00 00 01 00 00 00"),
        # common.Common.AllStates 0.4.0
        (arsdk.all_states(), 0, "04 0b 00 0b 00 00 00 00 04 00 00"),
        # common.Settings.AllSettings 0.2.0
        (arsdk.all_settings(), 3, "04 0b 03 0b 00 00 00 00 02 00 00"),
        # Camera.Velocity 1.1.2 tilt 10.0 (0x41200000) pan -5.0 (0xc0a00000), non-ack
        (arsdk.camera_velocity(10.0, -5.0), 0, "02 0a 00 13 00 00 00 01 01 02 00 00 00 20 41 00 00 a0 c0"),
        # SpeedSettings.MaxVerticalSpeed 1.11.0, 1.5 m/s = 0x3fc00000
        (arsdk.set_max_vertical_speed(1.5), 0, "04 0b 00 0f 00 00 00 01 0b 00 00 00 00 c0 3f"),
        # SpeedSettings.MaxRotationSpeed 1.11.1, 90 deg/s = 0x42b40000
        (arsdk.set_max_rotation_speed(90.0), 7, "04 0b 07 0f 00 00 00 01 0b 01 00 00 00 b4 42"),
        # common.Common.CurrentDate 0.4.1 "2024-05-01" + NUL (22 bytes)
        (
            arsdk.current_date("2024-05-01"),
            0,
            "04 0b 00 16 00 00 00 00 04 01 00 32 30 32 34 2d 30 35 2d 30 31 00",
        ),
        # common.Common.CurrentTime 0.4.2 "T101112+0000" + NUL (24 bytes)
        (
            arsdk.current_time("T101112+0000"),
            0,
            "04 0b 00 18 00 00 00 00 04 02 00 54 31 30 31 31 31 32 2b 30 30 30 30 00",
        ),
    ],
)
def test_hand_computed_golden(message: Outgoing, seq: int, expected: str) -> None:
    assert framed(message, seq) == h(expected)


def test_builders_reject_bad_values() -> None:
    with pytest.raises(ValueError, match=r"Camera\.OrientationV2: tilt must be finite"):
        arsdk.camera_orientation_v2(float("nan"), 0.0)
    with pytest.raises(ValueError, match="current must be finite"):
        arsdk.set_max_tilt(float("inf"))
    with pytest.raises(ValueError, match="date: string arguments cannot contain NUL"):
        arsdk.current_date("2024\x0005")
    with pytest.raises(ValueError, match="timestamp_and_seq"):
        arsdk.pcmd(1, 0, 0, 0, 0, timestamp_and_seq=2**32)
    with pytest.raises(ValueError, match=r"takes 2 argument\(s\) \('tilt', 'pan'\), got 1"):
        COMMANDS["CameraVelocity"].encode(1.0)


# --------------------------------------------------------------------------------------
# The message table
# --------------------------------------------------------------------------------------

# What each (direction, XML buffer) must travel on, written out here rather than read from the codec.
EXPECTED_ROUTE = {
    (Direction.C2D, Delivery.NON_ACK): (10, FrameType.DATA),
    (Direction.C2D, Delivery.ACK): (11, FrameType.DATA_WITH_ACK),
    (Direction.C2D, Delivery.HIGH_PRIO): (12, FrameType.DATA_WITH_ACK),
    (Direction.D2C, Delivery.NON_ACK): (127, FrameType.DATA),
    (Direction.D2C, Delivery.ACK): (126, FrameType.DATA_WITH_ACK),
}
SAMPLE_BY_CODE: dict[str, Any] = {"B": 200, "b": -5, "h": -60, "I": 0x01020304, "f": 1.5, "d": -2.25, "s": "T10:11"}


def sample_args(spec: MessageSpec) -> tuple[Any, ...]:
    """Distinct valid values per argument (an enum gets its second member)."""
    return tuple(list(a.enum)[1] if a.enum is not None else SAMPLE_BY_CODE[a.code] for a in spec.args)


@pytest.mark.parametrize("spec", MESSAGES, ids=lambda m: f"{m.direction.value}-{m.name}")
def test_every_table_message_round_trips(spec: MessageSpec) -> None:
    args = sample_args(spec)
    msg = spec.encode(*args)
    assert (msg.buffer_id, msg.frame_type) == EXPECTED_ROUTE[(spec.direction, spec.delivery)]
    assert msg.payload[:4] == struct.pack("<BBH", *spec.ids)
    assert len(spec.fmt) == len(spec.arg_names) == len(args)
    if spec.direction is Direction.C2D:
        cmd = decode_command(msg.payload, strict=True)
        assert cmd.spec is spec and cmd.name == spec.name and cmd.ids == spec.ids
        assert cmd.named() == dict(zip(spec.arg_names, args))
        assert decode_event(msg.payload) is None  # a command is never mistaken for an event
    else:
        event = decode_event(msg.payload)
        assert type(event).SPEC is spec and event.args() == args
        assert encode_event(event) == msg
        with pytest.raises(ArsdkUnknownMessage):
            decode_command(msg.payload)  # nor an event for a command


def test_table_is_the_events_and_commands() -> None:
    assert [cls.SPEC for cls in arsdk.EVENT_TYPES] == [m for m in MESSAGES if m.direction is Direction.D2C]
    assert all(cls.ID == cls.SPEC.ids and cls.__name__ == cls.SPEC.name for cls in arsdk.EVENT_TYPES)
    assert set(COMMANDS) == {m.name for m in MESSAGES if m.direction is Direction.C2D}
    assert len({m.ids for m in MESSAGES}) == len(MESSAGES)
    # XML timeout="RETRY" (notes): these are resent until acked, the others only 5 times
    assert {m.name for m in MESSAGES if m.retry_forever} == {"Emergency", "AllSettings", "AllStates"}
    assert arsdk.all_states().retry_forever and not arsdk.takeoff().retry_forever
    assert spec_for((1, 0, 2), Direction.C2D) is COMMANDS["PCMD"]


def test_unknown_ids_decode_to_a_clear_error() -> None:
    with pytest.raises(ArsdkUnknownMessage, match=r"unknown ARSDK3 command 7\.7\.7 ") as info:
        decode_command(h("07 07 07 00 01 02"))
    assert info.value.ids == (7, 7, 7) and isinstance(info.value, ArsdkDecodeError)
    with pytest.raises(ArsdkUnknownMessage, match=r"command 1\.4\.1"):  # FlyingStateChanged is an event
        decode_command(encode_event(FlyingStateChanged(FlyingState.LANDED)).payload)
    with pytest.raises(ArsdkUnknownMessage, match=r"event 1\.0\.1"):
        spec_for((1, 0, 1), Direction.D2C)
    # an explicit format still decodes any id, without a table row
    raw = decode_command(h("07 07 07 00 01"), "B")
    assert raw.args == (1,) and raw.spec is None and raw.name is None
    with pytest.raises(ValueError):
        raw.named()


def test_table_command_decoding_refuses_what_the_encoder_refuses() -> None:
    nan_tilt = encode_command(1, 1, 1, "ff", math.nan, 0.0)  # Camera.OrientationV2
    with pytest.raises(ArsdkDecodeError, match="tilt must be finite") as info:
        decode_command(nan_tilt)
    assert not isinstance(info.value, ArsdkUnknownMessage)
    with pytest.raises(ArsdkDecodeError, match="truncated"):
        decode_command(arsdk.set_max_tilt(10.0).payload[:-1])
    longer = arsdk.set_max_tilt(10.0).payload + b"\x00"
    assert decode_command(longer).named() == {"current": 10.0}
    with pytest.raises(ArsdkDecodeError, match="trailing"):
        decode_command(longer, strict=True)
    assert decode_command(arsdk.pcmd(1, -300, 20, 5, 0).payload).named() == {
        "flag": 1, "roll": -100, "pitch": 20, "yaw": 5, "gaz": 0, "timestamp_and_seq": 0}


def test_event_classes_must_match_their_row() -> None:
    with pytest.raises(TypeError, match="differ from the table"):
        @arsdk._of_table
        @dataclass(frozen=True)
        class SpeedChanged(Event):  # the row says speed_x, speed_y, speed_z
            north: float

    with pytest.raises(TypeError, match="no event"):
        @arsdk._of_table
        @dataclass(frozen=True)
        class TakeOff(Event):  # a command, not an event
            pass


# --------------------------------------------------------------------------------------
# Generic command codec
# --------------------------------------------------------------------------------------


def test_generic_command_round_trip_all_types() -> None:
    fmt = "BbHhIiQqfdes"
    args: tuple[Any, ...] = (255, -128, 65535, -32768, 2**32 - 1, -(2**31), 2**64 - 1, -(2**63), 1.5, -2.25, 7, "héllo")
    payload = encode_command(3, 4, 0x1234, fmt, *args)
    assert payload[:4] == h("03 04 34 12")
    cmd = decode_command(payload, fmt, strict=True)
    assert (cmd.project, cmd.cls, cmd.cmd) == (3, 4, 0x1234)
    assert cmd.args == args


def test_generic_command_errors() -> None:
    with pytest.raises(ValueError):
        encode_command(1, 0, 2, "B", 256)
    with pytest.raises(ValueError):
        encode_command(1, 0, 2, "bb", 1)
    with pytest.raises(ValueError):
        encode_command(1, 0, 2, "x", 1)
    with pytest.raises(ArsdkDecodeError):
        decode_command(h("01 00 02"), "")
    with pytest.raises(ArsdkDecodeError):
        decode_command(h("01 00 02 00 01"), "BI")
    with pytest.raises(ArsdkDecodeError):
        decode_command(h("00 04 01 00 41 42"), "s")  # no NUL
    with pytest.raises(ArsdkDecodeError):
        decode_command(h("00 04 01 00 ff 00"), "s")  # not UTF-8
    with pytest.raises(ArsdkDecodeError):
        decode_command(h("00 04 00 00 01"), "", strict=True)
    assert decode_command(h("00 04 00 00 01"), "").args == ()


# --------------------------------------------------------------------------------------
# Frames and datagrams
# --------------------------------------------------------------------------------------


def test_multi_frame_datagram() -> None:
    frames = [
        Frame(FrameType.DATA, 127, 3, encode_event(SpeedChanged(1.0, -0.5, 0.25)).payload),
        Frame(FrameType.DATA_WITH_ACK, 126, 9, encode_event(FlyingStateChanged(FlyingState.FLYING)).payload),
        Frame(FrameType.DATA, 0, 1, b""),
        Frame(FrameType.ACK, 139, 0, b"\x05"),
    ]
    data = encode_datagram(frames)
    assert len(data) == sum(f.size for f in frames)
    assert decode_datagram(data) == frames
    assert decode_datagram(b"") == []
    assert decode_datagram_lenient(data) == (frames, 0)


def test_truncated_and_malformed_datagrams() -> None:
    good = encode_frame(Frame(FrameType.DATA, 127, 1, b"\x00\x05\x01\x00\x50"))
    with pytest.raises(ArsdkDecodeError, match="truncated"):
        decode_datagram(good[:-1])
    with pytest.raises(ArsdkDecodeError, match="header"):
        decode_datagram(good + good[:3])
    with pytest.raises(ArsdkDecodeError):
        decode_datagram(h("02 7f 00 03 00 00 00"))  # size < header size
    with pytest.raises(ArsdkDecodeError):
        decode_datagram(h("00 7f 00 07 00 00 00"))  # type 0 (uninitialized)
    with pytest.raises(ArsdkDecodeError):
        decode_datagram(h("09 7f 00 07 00 00 00"))  # unknown type
    frames, dropped = decode_datagram_lenient(good + good + good[:-2])
    assert len(frames) == 2 and dropped == len(good) - 2
    assert decode_datagram_lenient(b"\xff") == ([], 1)


def test_frame_validation() -> None:
    with pytest.raises(ValueError):
        Frame(2, 256, 0, b"")
    with pytest.raises(ValueError):
        Frame(2, 10, -1, b"")
    assert Frame(2, 10, 0, bytearray(b"ab")).payload == b"ab"
    assert Frame(4, 11, 0).needs_ack and not Frame(2, 10, 0).needs_ack


frame_strategy = st.builds(
    Frame,
    st.sampled_from(list(FrameType)),
    st.integers(0, 255),
    st.integers(0, 255),
    st.binary(max_size=64),
)


@FAST
@given(st.lists(frame_strategy, max_size=6))
def test_datagram_round_trip(frames: list[Frame]) -> None:
    assert decode_datagram(encode_datagram(frames)) == frames


# --------------------------------------------------------------------------------------
# Events
# --------------------------------------------------------------------------------------

SAMPLE_EVENTS: list[Event] = [
    FlyingStateChanged(FlyingState.HOVERING),
    AlertStateChanged(AlertState.LOW_BATTERY),
    SpeedChanged(1.0, -0.5, 0.25),
    AttitudeChanged(0.125, -0.0625, 3.0),
    AltitudeChanged(12.345678),
    PositionChanged(48.8790123456, 2.3676543210, 35.5),
    CameraOrientationV2(-30.0, 12.5),
    CameraOrientation(-83, 35),
    VelocityRange(35.0, 35.0),
    MaxTiltChanged(12.0, 5.0, 30.0),
    MaxAltitudeChanged(5.0, 0.5, 150.0),
    MaxDistanceChanged(500.0, 10.0, 2000.0),
    NoFlyOverMaxDistanceChanged(1),
    MaxVerticalSpeedChanged(1.0, 0.5, 2.5),
    MaxRotationSpeedChanged(90.0, 10.0, 200.0),
    BatteryStateChanged(87),
    WifiSignalChanged(-60),
    AllStatesChanged(),
    AllSettingsChanged(),
    Disconnection(DisconnectionCause.OFF_BUTTON),
]

ACK_EVENTS = {
    FlyingStateChanged,
    AlertStateChanged,
    VelocityRange,
    MaxTiltChanged,
    MaxAltitudeChanged,
    MaxDistanceChanged,
    NoFlyOverMaxDistanceChanged,
    MaxVerticalSpeedChanged,
    MaxRotationSpeedChanged,
    AllStatesChanged,
    AllSettingsChanged,
    Disconnection,
}


def test_sample_events_cover_every_event_type() -> None:
    assert {type(e) for e in SAMPLE_EVENTS} == set(arsdk.EVENT_TYPES)


@pytest.mark.parametrize("event", SAMPLE_EVENTS, ids=lambda e: type(e).__name__)
def test_event_round_trip_and_buffer(event: Event) -> None:
    msg = encode_event(event)
    if type(event) in ACK_EVENTS:
        assert (msg.buffer_id, msg.frame_type) == (126, FrameType.DATA_WITH_ACK)
    else:
        assert (msg.buffer_id, msg.frame_type) == (127, FrameType.DATA)
    assert decode_event(msg.payload) == event
    # through a full frame / datagram as the emulator would send it
    (frame,) = decode_datagram(framed(msg, 77))
    assert decode_event(frame.payload) == event
    # any truncation of the arguments is an error (never a wrong event)
    for cut in range(4, len(msg.payload)):
        with pytest.raises(ArsdkDecodeError):
            decode_event(msg.payload[:cut])


@pytest.mark.parametrize(
    ("payload", "expected"),
    [
        ("01 04 01 00 02 00 00 00", FlyingStateChanged(FlyingState.HOVERING)),
        ("01 04 01 00 05 00 00 00", FlyingStateChanged(FlyingState.EMERGENCY)),
        ("01 04 02 00 02 00 00 00", AlertStateChanged(AlertState.CUT_OUT)),
        ("00 05 01 00 57", BatteryStateChanged(87)),
        ("00 05 07 00 c4 ff", WifiSignalChanged(-60)),
        ("01 04 08 00 00 00 00 00 00 00 f8 3f", AltitudeChanged(1.5)),
        ("01 04 05 00 00 00 80 3f 00 00 00 bf 00 00 80 3e", SpeedChanged(1.0, -0.5, 0.25)),
        ("01 06 01 00 00 00 40 41 00 00 a0 40 00 00 f0 41", MaxTiltChanged(12.0, 5.0, 30.0)),
        # ardrone3.PilotingSettingsState (class 6): MaxAltitudeChanged 0, MaxDistanceChanged 3, NoFlyOverMaxDistanceChanged 4
        ("01 06 00 00 00 00 a0 40 00 00 00 3f 00 00 16 43", MaxAltitudeChanged(5.0, 0.5, 150.0)),
        ("01 06 03 00 00 00 fa 43 00 00 20 41 00 00 fa 44", MaxDistanceChanged(500.0, 10.0, 2000.0)),
        ("01 06 04 00 01", NoFlyOverMaxDistanceChanged(1)),
        ("01 19 00 00 ad 23", CameraOrientation(-83, 35)),
        ("00 05 00 00", AllStatesChanged()),
        ("00 03 00 00", AllSettingsChanged()),
        ("00 01 00 00 00 00 00 00", Disconnection(DisconnectionCause.OFF_BUTTON)),
    ],
)
def test_golden_event_payloads(payload: str, expected: Event) -> None:
    assert decode_event(h(payload)) == expected
    assert encode_event(expected).payload == h(payload)


def test_event_decode_details() -> None:
    ev = decode_event(h("01 04 01 00 02 00 00 00"))
    assert isinstance(ev, FlyingStateChanged) and ev.state is FlyingState.HOVERING
    # unknown enum value from a newer firmware: kept as a raw int
    ev = decode_event(h("01 04 01 00 63 00 00 00"))
    assert isinstance(ev, FlyingStateChanged) and ev.state == 99
    # trailing bytes (arguments added by newer firmwares) are ignored
    assert decode_event(h("00 05 01 00 57 01 02")) == BatteryStateChanged(87)
    # unknown ids -> None
    assert decode_event(h("01 04 00 00")) is None  # FlatTrimChanged: not modelled
    assert decode_event(h("ff ff ff ff 01 02 03")) is None
    # a payload shorter than the command header is malformed
    with pytest.raises(ArsdkDecodeError):
        decode_event(h("01 04 01"))
    assert not PositionChanged(500.0, 500.0, 500.0).available


float32 = st.floats(width=32, allow_nan=False)
float64 = st.floats(allow_nan=False)

event_strategy = st.one_of(
    st.builds(FlyingStateChanged, st.sampled_from(list(FlyingState))),
    st.builds(AlertStateChanged, st.sampled_from(list(AlertState))),
    st.builds(SpeedChanged, float32, float32, float32),
    st.builds(AttitudeChanged, float32, float32, float32),
    st.builds(AltitudeChanged, float64),
    st.builds(PositionChanged, float64, float64, float64),
    st.builds(CameraOrientationV2, float32, float32),
    st.builds(CameraOrientation, st.integers(-128, 127), st.integers(-128, 127)),
    st.builds(VelocityRange, float32, float32),
    st.builds(MaxTiltChanged, float32, float32, float32),
    st.builds(MaxAltitudeChanged, float32, float32, float32),
    st.builds(MaxDistanceChanged, float32, float32, float32),
    st.builds(NoFlyOverMaxDistanceChanged, st.integers(0, 255)),
    st.builds(MaxVerticalSpeedChanged, float32, float32, float32),
    st.builds(MaxRotationSpeedChanged, float32, float32, float32),
    st.builds(BatteryStateChanged, st.integers(0, 255)),
    st.builds(WifiSignalChanged, st.integers(-32768, 32767)),
    st.builds(Disconnection, st.sampled_from(list(DisconnectionCause))),
    st.just(AllStatesChanged()),
    st.just(AllSettingsChanged()),
)


@FAST
@given(event_strategy)
def test_event_round_trip_property(event: Event) -> None:
    assert decode_event(encode_event(event).payload) == event


def test_encode_event_rejects_out_of_range() -> None:
    with pytest.raises(ValueError):
        encode_event(BatteryStateChanged(300))
    with pytest.raises(ValueError):
        encode_event(CameraOrientation(-200, 0))


# --------------------------------------------------------------------------------------
# Discovery handshake
# --------------------------------------------------------------------------------------


def test_handshake_request() -> None:
    raw = handshake_request(43210)
    obj = json.loads(raw)
    # qos_mode first and an int, as libARDiscovery's ARDISCOVERY_DEVICE_Wifi_SendJsonCallback adds it
    assert obj == {"qos_mode": 1, "d2c_port": 43210, "controller_type": "computer", "controller_name": "skyrail"}
    assert list(obj)[0] == "qos_mode"
    assert isinstance(obj["d2c_port"], int)
    req = parse_handshake_request(raw)
    assert (req.d2c_port, req.controller_name, req.controller_type, req.qos_mode) == (43210, "skyrail", "computer", 1)
    # node-bebop style: port as a string, plus NUL padding, no qos_mode
    req = parse_handshake_request(b'{"d2c_port":"43210","controller_type":"computer"}\x00')
    assert req.d2c_port == 43210 and req.controller_name is None and req.qos_mode is None
    assert parse_handshake_request(b'{"d2c_port":1,"qos_mode":"1"}').qos_mode is None  # a string is not the int
    with pytest.raises(ValueError):
        handshake_request(43210, qos_mode=True)
    with pytest.raises(ValueError):
        handshake_request(0)
    with pytest.raises(ArsdkDecodeError):
        parse_handshake_request(b'{"controller_type":"computer"}')
    with pytest.raises(ArsdkDecodeError):
        parse_handshake_request(b'{"d2c_port":"\xc2\xb2"}')  # superscript two is not a port


def test_handshake_reply_carries_the_drones_qos_mode() -> None:
    assert json.loads(handshake_reply(0, 54321, qos_mode=1).rstrip(b"\x00")) == {"status": 0, "c2d_port": 54321, "qos_mode": 1}
    assert parse_handshake_reply(handshake_reply(0, 54321, qos_mode=1)).qos_mode == 1
    assert parse_handshake_reply(handshake_reply(0, 54321)).qos_mode == 0  # absent: no QoS


def test_handshake_reply_parse_with_nul_padding() -> None:
    sample = (
        b'{"status":0,"c2d_port":54321,"arstream_fragment_size":65000,'
        b'"arstream_fragment_maximum_number":4,"arstream_max_ack_interval":-1,'
        b'"c2d_update_port":51,"c2d_user_port":61}'
    )
    for padding in (b"", b"\x00", b"\x00\x00\x00\x00"):
        reply = parse_handshake_reply(sample + padding)
        assert (reply.status, reply.c2d_port) == (0, 54321)
        assert reply.raw["arstream_fragment_size"] == 65000
    built = handshake_reply(0, 54321)
    assert built.endswith(b"\x00") and built.count(b"\x00") == 1
    assert parse_handshake_reply(built).c2d_port == 54321


def test_handshake_refusal_and_errors() -> None:
    refused = handshake_reply(1)
    assert json.loads(refused.rstrip(b"\x00")) == {"status": 1}
    with pytest.raises(ArsdkHandshakeRefused, match="refused.*status=1") as info:
        parse_handshake_reply(refused)
    assert info.value.status == 1
    assert isinstance(info.value, ArsdkDecodeError)
    for bad in (b"", b"\x00", b"not json", b"[1,2]", b'{"c2d_port":54321}', b'{"status":"0","c2d_port":1}',
                b'{"status":0}', b'{"status":0,"c2d_port":70000}', b'{"status":true,"c2d_port":1}', b"\xff\xfe"):
        with pytest.raises(ArsdkDecodeError):
            parse_handshake_reply(bad)
    with pytest.raises(ValueError):
        handshake_reply(0)


# --------------------------------------------------------------------------------------
# Fuzz: arbitrary bytes only ever raise ArsdkDecodeError
# --------------------------------------------------------------------------------------

KNOWN_HEADERS = [struct.pack("<BBH", *cls.ID) for cls in arsdk.EVENT_TYPES]


@FAST
@given(st.binary(max_size=200))
def test_fuzz_decode_datagram(data: bytes) -> None:
    try:
        frames = decode_datagram(data)
    except ArsdkDecodeError:
        frames = None
    lenient, dropped = decode_datagram_lenient(data)
    assert 0 <= dropped <= len(data)
    if frames is not None:
        assert lenient == frames and dropped == 0
    else:
        assert dropped > 0


@FAST
@given(st.lists(st.tuples(st.sampled_from([1, 2, 3, 4]), st.binary(max_size=20)), max_size=4), st.binary(max_size=12))
def test_fuzz_decode_datagram_structured(parts: list[tuple[int, bytes]], tail: bytes) -> None:
    data = b"".join(encode_frame(Frame(t, 127, 0, p)) for t, p in parts) + tail
    try:
        decode_datagram(data)
    except ArsdkDecodeError:
        pass
    frames, _ = decode_datagram_lenient(data)
    assert len(frames) >= len(parts)


@FAST
@given(st.one_of(st.binary(max_size=40), st.tuples(st.sampled_from(KNOWN_HEADERS), st.binary(max_size=30)).map(
    lambda t: t[0] + t[1])))
def test_fuzz_decode_event(data: bytes) -> None:
    try:
        event = decode_event(data)
    except ArsdkDecodeError:
        return
    assert event is None or isinstance(event, Event)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
    max_leaves=8,
)


@FAST
@given(st.one_of(
    st.binary(max_size=80),
    st.dictionaries(st.sampled_from(["status", "c2d_port", "x"]), json_values, max_size=3).map(
        lambda d: json.dumps(d).encode() + b"\x00"),
))
def test_fuzz_parse_handshake_reply(data: bytes) -> None:
    try:
        reply = parse_handshake_reply(data)
    except ArsdkDecodeError:
        return
    assert reply.status == 0 and 1 <= reply.c2d_port <= 65535


def test_handshake_deep_nesting_is_a_decode_error() -> None:
    with pytest.raises(ArsdkDecodeError):
        parse_handshake_reply(b"[" * 100_000)
    with pytest.raises(ArsdkDecodeError):
        parse_handshake_reply(b'{"status":0,"c2d_port":' + b"9" * 5000 + b"}")
