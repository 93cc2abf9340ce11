"""Pure codec for the Parrot ARSDK3 protocol v1 (Bebop 2): ARNetworkAL frames, commands, events and the discovery handshake.

Sequence numbers, acks, duplicate filtering, retries and ping/pong are the session's
(:mod:`bebop_bridge.session`); this module only turns values into bytes and back.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any, ClassVar, NamedTuple, TypeAlias

__all__ = [
    # errors
    "ArsdkDecodeError",
    "ArsdkHandshakeRefused",
    # constants
    "FrameType",
    "BufferId",
    "FRAME_HEADER_SIZE",
    "ACK_BUFFER_OFFSET",
    "ack_buffer_id",
    "FlyingState",
    "AlertState",
    "DisconnectionCause",
    # frames
    "Frame",
    "encode_frame",
    "encode_datagram",
    "decode_datagram",
    "decode_datagram_lenient",
    # commands
    "Outgoing",
    "Command",
    "encode_args",
    "decode_args",
    "encode_command",
    "decode_command",
    "decode_command_header",
    "pcmd_timestamp_and_seq",
    "pcmd",
    "takeoff",
    "landing",
    "emergency",
    "flat_trim",
    "all_states",
    "all_settings",
    "camera_orientation_v2",
    "camera_velocity",
    "set_max_tilt",
    "set_max_vertical_speed",
    "set_max_rotation_speed",
    "current_date",
    "current_time",
    # events
    "Event",
    "FlyingStateChanged",
    "AlertStateChanged",
    "SpeedChanged",
    "AttitudeChanged",
    "AltitudeChanged",
    "PositionChanged",
    "CameraOrientationV2",
    "CameraOrientation",
    "VelocityRange",
    "MaxTiltChanged",
    "MaxVerticalSpeedChanged",
    "MaxRotationSpeedChanged",
    "BatteryStateChanged",
    "WifiSignalChanged",
    "AllStatesChanged",
    "AllSettingsChanged",
    "Disconnection",
    "EVENT_TYPES",
    "decode_event",
    "encode_event",
    # handshake
    "HandshakeRequest",
    "HandshakeReply",
    "handshake_request",
    "parse_handshake_request",
    "handshake_reply",
    "parse_handshake_reply",
]


# --------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------


class ArsdkDecodeError(ValueError):
    """Raised for malformed, truncated or otherwise undecodable ARSDK data."""


class ArsdkHandshakeRefused(ArsdkDecodeError):
    """The drone answered the discovery handshake with a non-zero status."""

    def __init__(self, status: int, raw: Mapping[str, Any]) -> None:
        super().__init__(f"ARSDK handshake refused by the drone (status={status})")
        self.status = status
        self.raw = dict(raw)


# --------------------------------------------------------------------------------------
# Constants
# --------------------------------------------------------------------------------------


class FrameType(IntEnum):
    """ARNetworkAL frame data types (protocol v1)."""

    ACK = 1
    DATA = 2
    DATA_LOW_LATENCY = 3
    DATA_WITH_ACK = 4


class BufferId(IntEnum):
    """ARNetworkAL buffer ids of the Bebop / Bebop 2 network configuration."""

    PING = 0
    PONG = 1
    C2D_NONACK = 10
    C2D_ACK = 11
    C2D_EMERGENCY = 12
    D2C_EVENT = 126
    D2C_NAVDATA = 127


FRAME_HEADER_SIZE = 7
"""type u8 + buffer id u8 + seq u8 + size u32 LE (size includes the header)."""

ACK_BUFFER_OFFSET = 128
"""The ack buffer for buffer ``id`` is ``id + 128``."""

_FRAME_HEADER = struct.Struct("<BBBI")
_MAX_FRAME_SIZE = 0xFFFFFFFF


def ack_buffer_id(buffer_id: int) -> int:
    """The buffer id on which frames of ``buffer_id`` are acknowledged."""
    if not 0 <= buffer_id < ACK_BUFFER_OFFSET:
        raise ValueError(f"buffer id {buffer_id} has no ack buffer (must be 0..127)")
    return buffer_id + ACK_BUFFER_OFFSET


class FlyingState(IntEnum):
    """ardrone3.PilotingState.FlyingStateChanged.state."""

    LANDED = 0
    TAKINGOFF = 1
    HOVERING = 2
    FLYING = 3
    LANDING = 4
    EMERGENCY = 5
    USERTAKEOFF = 6
    MOTOR_RAMPING = 7
    EMERGENCY_LANDING = 8


class AlertState(IntEnum):
    """ardrone3.PilotingState.AlertStateChanged.state."""

    NONE = 0
    USER = 1
    CUT_OUT = 2
    CRITICAL_BATTERY = 3
    LOW_BATTERY = 4
    TOO_MUCH_ANGLE = 5
    ALMOST_EMPTY_BATTERY = 6
    MAGNETO_PERTUBATION = 7
    MAGNETO_LOW_EARTH_FIELD = 8


class DisconnectionCause(IntEnum):
    """common.NetworkEvent.Disconnection.cause."""

    OFF_BUTTON = 0
    UNKNOWN = 1
    RESET_FACTORY = 2


# --------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Frame:
    """One ARNetworkAL frame; ``payload`` excludes the 7-byte header."""

    type: int
    buffer_id: int
    seq: int
    payload: bytes = b""

    def __post_init__(self) -> None:
        for name in ("type", "buffer_id", "seq"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFF:
                raise ValueError(f"Frame.{name} must be an int in 0..255, got {value!r}")
        if not isinstance(self.payload, bytes):
            if isinstance(self.payload, (bytearray, memoryview)):
                object.__setattr__(self, "payload", bytes(self.payload))
            else:
                raise TypeError(f"Frame.payload must be bytes, got {type(self.payload).__name__}")
        if len(self.payload) > _MAX_FRAME_SIZE - FRAME_HEADER_SIZE:
            raise ValueError("Frame.payload too large for a u32 size field")

    @property
    def size(self) -> int:
        """Total encoded size, header included (the frame's ``size`` field)."""
        return FRAME_HEADER_SIZE + len(self.payload)

    @property
    def needs_ack(self) -> bool:
        """Whether the receiver must acknowledge this frame (decided by type, not buffer)."""
        return self.type == FrameType.DATA_WITH_ACK


def encode_frame(frame: Frame) -> bytes:
    """Serialise one frame: ``[type][buffer id][seq][size u32 LE][payload]``."""
    return _FRAME_HEADER.pack(frame.type, frame.buffer_id, frame.seq, frame.size) + frame.payload


def encode_datagram(frames: Iterable[Frame]) -> bytes:
    """Pack several frames back to back into one datagram."""
    return b"".join(encode_frame(f) for f in frames)


_VALID_FRAME_TYPES = frozenset(int(t) for t in FrameType)


def _decode_one(data: bytes, offset: int) -> tuple[Frame, int]:
    """Decode the frame at ``offset``; return it and the offset just after it."""
    remaining = len(data) - offset
    if remaining < FRAME_HEADER_SIZE:
        raise ArsdkDecodeError(
            f"truncated frame header at offset {offset}: {remaining} byte(s), need {FRAME_HEADER_SIZE}"
        )
    ftype, buffer_id, seq, size = _FRAME_HEADER.unpack_from(data, offset)
    if ftype not in _VALID_FRAME_TYPES:
        raise ArsdkDecodeError(f"unknown frame type {ftype} at offset {offset}")
    if size < FRAME_HEADER_SIZE:
        raise ArsdkDecodeError(f"frame size {size} smaller than the header at offset {offset}")
    if size > remaining:
        raise ArsdkDecodeError(
            f"truncated frame at offset {offset}: size field {size}, only {remaining} byte(s) left"
        )
    end = offset + size
    frame = Frame(FrameType(ftype), buffer_id, seq, bytes(data[offset + FRAME_HEADER_SIZE : end]))
    return frame, end


def decode_datagram(data: bytes) -> list[Frame]:
    """Split a datagram into its frames; raise :class:`ArsdkDecodeError` if any part is malformed."""
    data = bytes(data)
    frames: list[Frame] = []
    offset = 0
    while offset < len(data):
        frame, offset = _decode_one(data, offset)
        frames.append(frame)
    return frames


def decode_datagram_lenient(data: bytes) -> tuple[list[Frame], int]:
    """Decode the valid frames before the first malformed one; return them and the bytes dropped."""
    data = bytes(data)
    frames: list[Frame] = []
    offset = 0
    while offset < len(data):
        try:
            frame, offset = _decode_one(data, offset)
        except ArsdkDecodeError:
            return frames, len(data) - offset
        frames.append(frame)
    return frames, 0


# --------------------------------------------------------------------------------------
# Command / argument encoding
# --------------------------------------------------------------------------------------

# Argument format codes (one character per argument, XML order):
#   B u8, b i8, H u16, h i16, I u32, i i32, Q u64, q i64, f float, d double,
#   e enum (i32), s string (UTF-8 + NUL).
_FIXED_CODES: dict[str, str] = {
    "B": "B", "b": "b", "H": "H", "h": "h", "I": "I", "i": "i",
    "Q": "Q", "q": "q", "f": "f", "d": "d", "e": "i",
}  # fmt: skip
_FIXED_STRUCTS: dict[str, struct.Struct] = {k: struct.Struct("<" + v) for k, v in _FIXED_CODES.items()}
_INT_CODES = frozenset("BbHhIiQqe")
_FLOAT_CODES = frozenset("fd")

_CMD_HEADER = struct.Struct("<BBH")
CMD_HEADER_SIZE = _CMD_HEADER.size

ArgValue: TypeAlias = int | float | str


def _check_fmt(fmt: str) -> None:
    for code in fmt:
        if code != "s" and code not in _FIXED_STRUCTS:
            raise ValueError(f"unknown argument format code {code!r} in {fmt!r}")


def encode_args(fmt: str, *args: ArgValue) -> bytes:
    """Pack arguments little-endian according to ``fmt`` (see the format codes above)."""
    _check_fmt(fmt)
    if len(fmt) != len(args):
        raise ValueError(f"format {fmt!r} expects {len(fmt)} argument(s), got {len(args)}")
    out = bytearray()
    for code, value in zip(fmt, args):
        if code == "s":
            if not isinstance(value, str):
                raise TypeError(f"string argument expected, got {type(value).__name__}")
            raw = value.encode("utf-8")
            if b"\x00" in raw:
                raise ValueError("string arguments cannot contain NUL")
            out += raw + b"\x00"
            continue
        if code in _INT_CODES:
            if not isinstance(value, int):  # bool and IntEnum are ints
                raise TypeError(f"integer argument expected for {code!r}, got {value!r}")
            value = int(value)
        elif code in _FLOAT_CODES:
            if isinstance(value, (str, bool)):
                raise TypeError(f"float argument expected for {code!r}, got {value!r}")
            value = float(value)
        try:
            out += _FIXED_STRUCTS[code].pack(value)
        except (struct.error, OverflowError) as exc:
            raise ValueError(f"argument {value!r} out of range for format {code!r}") from exc
    return bytes(out)


def decode_args(fmt: str, data: bytes, offset: int = 0) -> tuple[tuple[ArgValue, ...], int]:
    """Unpack arguments from ``data[offset:]``; return them and the offset after the last one."""
    _check_fmt(fmt)
    values: list[ArgValue] = []
    for code in fmt:
        if code == "s":
            end = data.find(b"\x00", offset)
            if end < 0:
                raise ArsdkDecodeError("string argument without NUL terminator")
            try:
                values.append(data[offset:end].decode("utf-8"))
            except UnicodeDecodeError as exc:
                raise ArsdkDecodeError(f"string argument is not valid UTF-8: {exc}") from exc
            offset = end + 1
            continue
        st = _FIXED_STRUCTS[code]
        if len(data) - offset < st.size:
            raise ArsdkDecodeError(
                f"truncated argument {code!r}: need {st.size} byte(s), {max(0, len(data) - offset)} left"
            )
        values.append(st.unpack_from(data, offset)[0])
        offset += st.size
    return tuple(values), offset


def encode_command(project: int, cls: int, cmd: int, fmt: str = "", *args: ArgValue) -> bytes:
    """ARCommand payload ``[project u8][class u8][cmd u16 LE][args...]``."""
    try:
        header = _CMD_HEADER.pack(project, cls, cmd)
    except struct.error as exc:
        raise ValueError(f"command id {project}.{cls}.{cmd} out of range") from exc
    return header + encode_args(fmt, *args)


@dataclass(frozen=True, slots=True)
class Command:
    """A decoded ARCommand: ids plus the arguments (``args`` empty if no format was given)."""

    project: int
    cls: int
    cmd: int
    args: tuple[ArgValue, ...] = ()

    @property
    def ids(self) -> tuple[int, int, int]:
        return (self.project, self.cls, self.cmd)


def decode_command_header(payload: bytes) -> tuple[int, int, int, bytes]:
    """Return ``(project, class, cmd, argument bytes)``; raise ArsdkDecodeError if too short."""
    if len(payload) < CMD_HEADER_SIZE:
        raise ArsdkDecodeError(
            f"command payload too short: {len(payload)} byte(s), need {CMD_HEADER_SIZE}"
        )
    project, cls, cmd = _CMD_HEADER.unpack_from(payload, 0)
    return project, cls, cmd, bytes(payload[CMD_HEADER_SIZE:])


def decode_command(payload: bytes, fmt: str = "", *, strict: bool = False) -> Command:
    """Decode a command payload with argument format ``fmt``.

    Trailing bytes after the declared arguments are ignored (newer firmwares append
    arguments) unless ``strict`` is True.
    """
    payload = bytes(payload)
    project, cls, cmd, _ = decode_command_header(payload)
    args, end = decode_args(fmt, payload, CMD_HEADER_SIZE)
    if strict and end != len(payload):
        raise ArsdkDecodeError(f"{len(payload) - end} unexpected trailing byte(s) in command")
    return Command(project, cls, cmd, args)


class Outgoing(NamedTuple):
    """A message ready to be framed: the buffer, the frame type and the ARCommand payload."""

    buffer_id: int
    frame_type: int
    payload: bytes


def _nonack(payload: bytes) -> Outgoing:
    return Outgoing(BufferId.C2D_NONACK, FrameType.DATA, payload)


def _ack(payload: bytes) -> Outgoing:
    return Outgoing(BufferId.C2D_ACK, FrameType.DATA_WITH_ACK, payload)


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _clamp_pct(value: int) -> int:
    return max(-100, min(100, int(value)))


# project / class / command ids
_ARDRONE3 = 1
_COMMON = 0
_PILOTING = 0
_CAMERA = 1
_PILOTING_SETTINGS = 2
_SPEED_SETTINGS = 11
_SETTINGS = 2
_COMMON_CLASS = 4


def pcmd_timestamp_and_seq(timestamp_ms: int, seq: int) -> int:
    """Pack PCMD's ``timestampAndSeqNum``: low 24 bits ms timestamp, high 8 bits seq."""
    return ((seq & 0xFF) << 24) | (timestamp_ms & 0xFFFFFF)


def pcmd(flag: int, roll: int, pitch: int, yaw: int, gaz: int, timestamp_and_seq: int = 0) -> Outgoing:
    """ardrone3.Piloting.PCMD (1.0.2) on the non-ack buffer; roll/pitch/yaw/gaz clamped to -100..100 %."""
    if not 0 <= timestamp_and_seq <= 0xFFFFFFFF:
        raise ValueError("timestamp_and_seq must fit in a u32")
    payload = encode_command(
        _ARDRONE3, _PILOTING, 2, "BbbbbI",
        1 if flag else 0, _clamp_pct(roll), _clamp_pct(pitch), _clamp_pct(yaw), _clamp_pct(gaz),
        timestamp_and_seq,
    )  # fmt: skip
    return _nonack(payload)


def flat_trim() -> Outgoing:
    """ardrone3.Piloting.FlatTrim (1.0.0)."""
    return _ack(encode_command(_ARDRONE3, _PILOTING, 0))


def takeoff() -> Outgoing:
    """ardrone3.Piloting.TakeOff (1.0.1)."""
    return _ack(encode_command(_ARDRONE3, _PILOTING, 1))


def landing() -> Outgoing:
    """ardrone3.Piloting.Landing (1.0.3)."""
    return _ack(encode_command(_ARDRONE3, _PILOTING, 3))


def emergency() -> Outgoing:
    """ardrone3.Piloting.Emergency (1.0.4) on the high-priority buffer 12, DATA_WITH_ACK (retry forever)."""
    return Outgoing(BufferId.C2D_EMERGENCY, FrameType.DATA_WITH_ACK, encode_command(_ARDRONE3, _PILOTING, 4))


def all_states() -> Outgoing:
    """common.Common.AllStates (0.4.0)."""
    return _ack(encode_command(_COMMON, _COMMON_CLASS, 0))


def all_settings() -> Outgoing:
    """common.Settings.AllSettings (0.2.0)."""
    return _ack(encode_command(_COMMON, _SETTINGS, 0))


def camera_orientation_v2(tilt_deg: float, pan_deg: float = 0.0) -> Outgoing:
    """ardrone3.Camera.OrientationV2 (1.1.1), non-ack; the drone saturates the angles."""
    return _nonack(
        encode_command(_ARDRONE3, _CAMERA, 1, "ff", _finite("tilt_deg", tilt_deg), _finite("pan_deg", pan_deg))
    )


def camera_velocity(tilt_dps: float, pan_dps: float = 0.0) -> Outgoing:
    """ardrone3.Camera.Velocity (1.1.2), non-ack; tilt + = up, pan + = right."""
    return _nonack(
        encode_command(_ARDRONE3, _CAMERA, 2, "ff", _finite("tilt_dps", tilt_dps), _finite("pan_dps", pan_dps))
    )


def set_max_tilt(deg: float) -> Outgoing:
    """ardrone3.PilotingSettings.MaxTilt (1.2.1)."""
    return _ack(encode_command(_ARDRONE3, _PILOTING_SETTINGS, 1, "f", _finite("deg", deg)))


def set_max_vertical_speed(mps: float) -> Outgoing:
    """ardrone3.SpeedSettings.MaxVerticalSpeed (1.11.0)."""
    return _ack(encode_command(_ARDRONE3, _SPEED_SETTINGS, 0, "f", _finite("mps", mps)))


def set_max_rotation_speed(dps: float) -> Outgoing:
    """ardrone3.SpeedSettings.MaxRotationSpeed (1.11.1)."""
    return _ack(encode_command(_ARDRONE3, _SPEED_SETTINGS, 1, "f", _finite("dps", dps)))


def current_date(date_iso: str) -> Outgoing:
    """common.Common.CurrentDate (0.4.1), ISO-8601 date string."""
    return _ack(encode_command(_COMMON, _COMMON_CLASS, 1, "s", date_iso))


def current_time(time_iso: str) -> Outgoing:
    """common.Common.CurrentTime (0.4.2), ISO-8601 time string."""
    return _ack(encode_command(_COMMON, _COMMON_CLASS, 2, "s", time_iso))


# --------------------------------------------------------------------------------------
# Events sent by the drone
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Event:
    """Base of the typed drone events; subclasses declare their ids, arg format and buffer."""

    ID: ClassVar[tuple[int, int, int]] = (0, 0, 0)
    FMT: ClassVar[str] = ""
    ACK: ClassVar[bool] = True  # True: buffer 126 DATA_WITH_ACK; False: buffer 127 DATA

    def args(self) -> tuple[ArgValue, ...]:
        """The wire arguments in XML order."""
        return tuple(getattr(self, f.name) for f in fields(self))


@dataclass(frozen=True, slots=True)
class FlyingStateChanged(Event):
    """ardrone3.PilotingState.FlyingStateChanged (1.4.1)."""

    ID: ClassVar[tuple[int, int, int]] = (1, 4, 1)
    FMT: ClassVar[str] = "e"
    ACK: ClassVar[bool] = True
    state: FlyingState | int


@dataclass(frozen=True, slots=True)
class AlertStateChanged(Event):
    """ardrone3.PilotingState.AlertStateChanged (1.4.2)."""

    ID: ClassVar[tuple[int, int, int]] = (1, 4, 2)
    FMT: ClassVar[str] = "e"
    ACK: ClassVar[bool] = True
    state: AlertState | int


@dataclass(frozen=True, slots=True)
class PositionChanged(Event):
    """ardrone3.PilotingState.PositionChanged (1.4.4): GPS position, 500.0 = not available."""

    ID: ClassVar[tuple[int, int, int]] = (1, 4, 4)
    FMT: ClassVar[str] = "ddd"
    ACK: ClassVar[bool] = False
    latitude: float
    longitude: float
    altitude: float

    NOT_AVAILABLE: ClassVar[float] = 500.0

    @property
    def available(self) -> bool:
        return self.latitude != self.NOT_AVAILABLE and self.longitude != self.NOT_AVAILABLE


@dataclass(frozen=True, slots=True)
class SpeedChanged(Event):
    """ardrone3.PilotingState.SpeedChanged (1.4.5): NED velocity in m/s (z > 0 = down)."""

    ID: ClassVar[tuple[int, int, int]] = (1, 4, 5)
    FMT: ClassVar[str] = "fff"
    ACK: ClassVar[bool] = False
    speed_x: float
    speed_y: float
    speed_z: float


@dataclass(frozen=True, slots=True)
class AttitudeChanged(Event):
    """ardrone3.PilotingState.AttitudeChanged (1.4.6): roll, pitch, yaw in rad."""

    ID: ClassVar[tuple[int, int, int]] = (1, 4, 6)
    FMT: ClassVar[str] = "fff"
    ACK: ClassVar[bool] = False
    roll: float
    pitch: float
    yaw: float


@dataclass(frozen=True, slots=True)
class AltitudeChanged(Event):
    """ardrone3.PilotingState.AltitudeChanged (1.4.8): metres above take-off."""

    ID: ClassVar[tuple[int, int, int]] = (1, 4, 8)
    FMT: ClassVar[str] = "d"
    ACK: ClassVar[bool] = False
    altitude: float


@dataclass(frozen=True, slots=True)
class MaxTiltChanged(Event):
    """ardrone3.PilotingSettingsState.MaxTiltChanged (1.6.1), degrees."""

    ID: ClassVar[tuple[int, int, int]] = (1, 6, 1)
    FMT: ClassVar[str] = "fff"
    ACK: ClassVar[bool] = True
    current: float
    min: float
    max: float


@dataclass(frozen=True, slots=True)
class MaxVerticalSpeedChanged(Event):
    """ardrone3.SpeedSettingsState.MaxVerticalSpeedChanged (1.12.0), m/s."""

    ID: ClassVar[tuple[int, int, int]] = (1, 12, 0)
    FMT: ClassVar[str] = "fff"
    ACK: ClassVar[bool] = True
    current: float
    min: float
    max: float


@dataclass(frozen=True, slots=True)
class MaxRotationSpeedChanged(Event):
    """ardrone3.SpeedSettingsState.MaxRotationSpeedChanged (1.12.1), deg/s."""

    ID: ClassVar[tuple[int, int, int]] = (1, 12, 1)
    FMT: ClassVar[str] = "fff"
    ACK: ClassVar[bool] = True
    current: float
    min: float
    max: float


@dataclass(frozen=True, slots=True)
class CameraOrientation(Event):
    """ardrone3.CameraState.Orientation (1.25.0): tilt, pan as i8 degrees."""

    ID: ClassVar[tuple[int, int, int]] = (1, 25, 0)
    FMT: ClassVar[str] = "bb"
    ACK: ClassVar[bool] = False
    tilt: int
    pan: int


@dataclass(frozen=True, slots=True)
class CameraOrientationV2(Event):
    """ardrone3.CameraState.OrientationV2 (1.25.2): tilt, pan in degrees."""

    ID: ClassVar[tuple[int, int, int]] = (1, 25, 2)
    FMT: ClassVar[str] = "ff"
    ACK: ClassVar[bool] = False
    tilt: float
    pan: float


@dataclass(frozen=True, slots=True)
class VelocityRange(Event):
    """ardrone3.CameraState.VelocityRange (1.25.4): max tilt / pan speeds in deg/s."""

    ID: ClassVar[tuple[int, int, int]] = (1, 25, 4)
    FMT: ClassVar[str] = "ff"
    ACK: ClassVar[bool] = True
    max_tilt: float
    max_pan: float


@dataclass(frozen=True, slots=True)
class Disconnection(Event):
    """common.NetworkEvent.Disconnection (0.1.0)."""

    ID: ClassVar[tuple[int, int, int]] = (0, 1, 0)
    FMT: ClassVar[str] = "e"
    ACK: ClassVar[bool] = True
    cause: DisconnectionCause | int


@dataclass(frozen=True, slots=True)
class AllSettingsChanged(Event):
    """common.SettingsState.AllSettingsChanged (0.3.0): end of the AllSettings dump."""

    ID: ClassVar[tuple[int, int, int]] = (0, 3, 0)
    FMT: ClassVar[str] = ""
    ACK: ClassVar[bool] = True


@dataclass(frozen=True, slots=True)
class AllStatesChanged(Event):
    """common.CommonState.AllStatesChanged (0.5.0): end of the AllStates dump."""

    ID: ClassVar[tuple[int, int, int]] = (0, 5, 0)
    FMT: ClassVar[str] = ""
    ACK: ClassVar[bool] = True


@dataclass(frozen=True, slots=True)
class BatteryStateChanged(Event):
    """common.CommonState.BatteryStateChanged (0.5.1): percent 0..100."""

    ID: ClassVar[tuple[int, int, int]] = (0, 5, 1)
    FMT: ClassVar[str] = "B"
    ACK: ClassVar[bool] = False
    percent: int


@dataclass(frozen=True, slots=True)
class WifiSignalChanged(Event):
    """common.CommonState.WifiSignalChanged (0.5.7): RSSI in dBm."""

    ID: ClassVar[tuple[int, int, int]] = (0, 5, 7)
    FMT: ClassVar[str] = "h"
    ACK: ClassVar[bool] = False
    rssi: int


EVENT_TYPES: tuple[type[Event], ...] = (
    FlyingStateChanged,
    AlertStateChanged,
    PositionChanged,
    SpeedChanged,
    AttitudeChanged,
    AltitudeChanged,
    MaxTiltChanged,
    MaxVerticalSpeedChanged,
    MaxRotationSpeedChanged,
    CameraOrientation,
    CameraOrientationV2,
    VelocityRange,
    Disconnection,
    AllSettingsChanged,
    AllStatesChanged,
    BatteryStateChanged,
    WifiSignalChanged,
)

_EVENTS_BY_ID: dict[tuple[int, int, int], type[Event]] = {cls.ID: cls for cls in EVENT_TYPES}
if len(_EVENTS_BY_ID) != len(EVENT_TYPES):  # pragma: no cover - guards the table above
    raise RuntimeError("duplicate ARSDK event id")

_ENUM_FIELDS: dict[type[Event], type[IntEnum]] = {
    FlyingStateChanged: FlyingState,
    AlertStateChanged: AlertState,
    Disconnection: DisconnectionCause,
}


def _to_enum(enum_cls: type[IntEnum], value: int) -> IntEnum | int:
    try:
        return enum_cls(value)
    except ValueError:
        return value  # unknown value from a newer firmware: keep the raw int


def decode_event(payload: bytes) -> Event | None:
    """Decode a drone event payload; None for an unknown id, ArsdkDecodeError if malformed."""
    payload = bytes(payload)
    project, cls, cmd, _ = decode_command_header(payload)
    event_cls = _EVENTS_BY_ID.get((project, cls, cmd))
    if event_cls is None:
        return None
    args, _end = decode_args(event_cls.FMT, payload, CMD_HEADER_SIZE)
    enum_cls = _ENUM_FIELDS.get(event_cls)
    if enum_cls is not None:
        args = (_to_enum(enum_cls, int(args[0])),) + args[1:]
    return event_cls(*args)


def encode_event(event: Event) -> Outgoing:
    """Encode an event as the drone would send it (ACK events: 126/DATA_WITH_ACK; others: 127/DATA)."""
    event_cls = type(event)
    if _EVENTS_BY_ID.get(event_cls.ID) is not event_cls:
        raise TypeError(f"not an encodable event: {event_cls.__name__}")
    payload = encode_command(*event_cls.ID, event_cls.FMT, *(_plain(a) for a in event.args()))
    if event_cls.ACK:
        return Outgoing(BufferId.D2C_EVENT, FrameType.DATA_WITH_ACK, payload)
    return Outgoing(BufferId.D2C_NAVDATA, FrameType.DATA, payload)


def _plain(value: ArgValue) -> ArgValue:
    return int(value) if isinstance(value, IntEnum) else value


# --------------------------------------------------------------------------------------
# Discovery handshake (TCP 44444, JSON)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class HandshakeRequest:
    """The controller's connection request as parsed by the drone side."""

    d2c_port: int
    controller_name: str | None
    controller_type: str | None
    raw: dict[str, Any] = field(default_factory=dict, compare=False)


@dataclass(frozen=True, slots=True)
class HandshakeReply:
    """The drone's accepted reply: status 0 and the UDP port to send commands to."""

    status: int
    c2d_port: int
    raw: dict[str, Any] = field(default_factory=dict, compare=False)


def _check_port(name: str, port: int) -> int:
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 0xFFFF:
        raise ValueError(f"{name} must be an int in 1..65535, got {port!r}")
    return port


def handshake_request(d2c_port: int, controller_name: str = "skyrail", controller_type: str = "computer") -> bytes:
    """The JSON object the controller sends on TCP 44444 (``d2c_port`` as an int)."""
    _check_port("d2c_port", d2c_port)
    body = {"d2c_port": d2c_port, "controller_type": controller_type, "controller_name": controller_name}
    return json.dumps(body, separators=(",", ":")).encode("utf-8")


def _load_json_object(data: bytes, what: str) -> dict[str, Any]:
    text_bytes = bytes(data).rstrip(b"\x00")
    try:
        text = text_bytes.decode("utf-8")
        obj = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError / UnicodeDecodeError are ValueErrors
        raise ArsdkDecodeError(f"{what} is not valid JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ArsdkDecodeError(f"{what} must be a JSON object, got {type(obj).__name__}")
    return obj


def _json_port(value: Any, name: str, what: str) -> int:
    # node-bebop sends ports as strings: accept decimal strings too.
    if isinstance(value, str):
        digits = value.strip()
        if digits.isascii() and digits.isdigit() and len(digits) <= 5:
            value = int(digits)
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 0xFFFF:
        raise ArsdkDecodeError(f"{what}: {name} must be a port number in 1..65535, got {value!r}")
    return value


def parse_handshake_reply(data: bytes) -> HandshakeReply:
    """Parse the drone's reply (trailing NULs stripped); raise ArsdkDecodeError if refused or malformed."""
    obj = _load_json_object(data, "handshake reply")
    if "status" not in obj:
        raise ArsdkDecodeError("handshake reply has no 'status'")
    status = obj["status"]
    if isinstance(status, bool) or not isinstance(status, int):
        raise ArsdkDecodeError(f"handshake reply: 'status' must be an int, got {status!r}")
    if status != 0:
        raise ArsdkHandshakeRefused(status, obj)
    if "c2d_port" not in obj:
        raise ArsdkDecodeError("handshake reply accepted (status 0) but has no 'c2d_port'")
    c2d_port = _json_port(obj["c2d_port"], "c2d_port", "handshake reply")
    return HandshakeReply(status, c2d_port, obj)


def parse_handshake_request(data: bytes) -> HandshakeRequest:
    """Parse a controller's request (drone / emulator side); ``d2c_port`` may be an int or a decimal string."""
    obj = _load_json_object(data, "handshake request")
    if "d2c_port" not in obj:
        raise ArsdkDecodeError("handshake request has no 'd2c_port'")
    d2c_port = _json_port(obj["d2c_port"], "d2c_port", "handshake request")
    name = obj.get("controller_name")
    ctype = obj.get("controller_type")
    return HandshakeRequest(
        d2c_port,
        name if isinstance(name, str) else None,
        ctype if isinstance(ctype, str) else None,
        obj,
    )


def handshake_reply(status: int, c2d_port: int | None = None) -> bytes:
    """The drone's NUL-terminated JSON reply; a refusal (status != 0) carries only ``status``."""
    if isinstance(status, bool) or not isinstance(status, int):
        raise ValueError(f"status must be an int, got {status!r}")
    body: dict[str, Any] = {"status": status}
    if status == 0:
        if c2d_port is None:
            raise ValueError("an accepting reply (status 0) needs a c2d_port")
        body["c2d_port"] = _check_port("c2d_port", c2d_port)
    return json.dumps(body, separators=(",", ":")).encode("utf-8") + b"\x00"
