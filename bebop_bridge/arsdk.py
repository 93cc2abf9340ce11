"""Pure codec for the Parrot ARSDK3 protocol v1 (Bebop 2): ARNetworkAL frames, commands, events and the discovery handshake.

Every command and event is one row of :data:`MESSAGES` (name, ids, arguments, buffer, retry);
the command builders, :func:`decode_command`, the event classes and the emulator all read it.
Sequence numbers, acks, duplicate filtering, retries and ping/pong are the session's
(:mod:`bebop_bridge.session`); this module only turns values into bytes and back.

One idea, one protocol's codec, in one file (about 1100 lines): its layers follow the ARSDK3 specification in order
(frames, arguments, the table, the commands and events built from it, the handshake) and are read as one
namespace (``arsdk.pcmd``, ``arsdk.decode_event``) by the link, the session and the emulator alike.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from enum import Enum, IntEnum
from functools import partial
from types import MappingProxyType
from typing import Any, ClassVar, NamedTuple, TypeAlias, TypeVar

__all__ = [
    # errors
    "ArsdkDecodeError",
    "ArsdkHandshakeRefused",
    "ArsdkUnknownMessage",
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
    # arguments
    "ArgValue",
    "encode_args",
    "decode_args",
    "encode_command",
    "decode_command_header",
    # the message table
    "Direction",
    "Delivery",
    "Outgoing",
    "Arg",
    "MessageSpec",
    "MESSAGES",
    "COMMANDS",
    "spec_for",
    # commands
    "Command",
    "decode_command",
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
    "MaxAltitudeChanged",
    "MaxDistanceChanged",
    "MaxTiltChanged",
    "NoFlyOverMaxDistanceChanged",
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


class ArsdkUnknownMessage(ArsdkDecodeError):
    """A well-formed message whose id is not in the table for its direction (a command the drone does not know)."""

    def __init__(self, ids: tuple[int, int, int], direction: str) -> None:
        kind = "command" if direction == "c2d" else "event"
        super().__init__(f"unknown ARSDK3 {kind} {ids[0]}.{ids[1]}.{ids[2]} (project.class.command): not in the table")
        self.ids = ids
        self.direction = direction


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
# Argument encoding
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


def decode_command_header(payload: bytes) -> tuple[int, int, int, bytes]:
    """Return ``(project, class, cmd, argument bytes)``; raise ArsdkDecodeError if too short."""
    if len(payload) < CMD_HEADER_SIZE:
        raise ArsdkDecodeError(
            f"command payload too short: {len(payload)} byte(s), need {CMD_HEADER_SIZE}"
        )
    project, cls, cmd = _CMD_HEADER.unpack_from(payload, 0)
    return project, cls, cmd, bytes(payload[CMD_HEADER_SIZE:])


def _to_enum(enum_cls: type[IntEnum], value: int) -> IntEnum | int:
    try:
        return enum_cls(value)
    except ValueError:
        return value  # unknown value from a newer firmware: keep the raw int


# --------------------------------------------------------------------------------------
# The message table: every command and event this codec knows, and how it travels
# --------------------------------------------------------------------------------------


class Direction(Enum):
    """Who sends a message: commands go controller -> drone, events drone -> controller."""

    C2D = "c2d"
    D2C = "d2c"


class Delivery(Enum):
    """The arsdk-xml ``buffer`` attribute (no attribute means ACK)."""

    NON_ACK = "NON_ACK"
    ACK = "ACK"
    HIGH_PRIO = "HIGH_PRIO"


_ROUTES: dict[tuple[Direction, Delivery], tuple[BufferId, FrameType]] = {
    (Direction.C2D, Delivery.NON_ACK): (BufferId.C2D_NONACK, FrameType.DATA),
    (Direction.C2D, Delivery.ACK): (BufferId.C2D_ACK, FrameType.DATA_WITH_ACK),
    (Direction.C2D, Delivery.HIGH_PRIO): (BufferId.C2D_EMERGENCY, FrameType.DATA_WITH_ACK),
    (Direction.D2C, Delivery.NON_ACK): (BufferId.D2C_NAVDATA, FrameType.DATA),
    (Direction.D2C, Delivery.ACK): (BufferId.D2C_EVENT, FrameType.DATA_WITH_ACK),
}
"""The buffer and frame type of each (direction, delivery) in the Bebop's network configuration."""


class Outgoing(NamedTuple):
    """A message ready to be framed: the buffer, the frame type and the ARCommand payload.

    ``retry_forever`` is the XML ``timeout="RETRY"``: resend until acked, not only 5 times.
    """

    buffer_id: int
    frame_type: int
    payload: bytes
    retry_forever: bool = False


class Arg(NamedTuple):
    """One argument of a message: its name, its format code and, for an ``e``, its IntEnum."""

    name: str
    code: str
    enum: type[IntEnum] | None = None


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """One row of the table: a command or event, its ids, its arguments in XML order and its delivery.

    ``name`` is unique per direction: the emulator counts commands by it, and an event's class
    bears it. ``xml`` is the message's full name in arsdk-xml (project.class.message).
    """

    name: str
    xml: str
    ids: tuple[int, int, int]
    args: tuple[Arg, ...]
    direction: Direction
    delivery: Delivery = Delivery.ACK
    retry_forever: bool = False

    @property
    def fmt(self) -> str:
        """The argument format string (one code per argument)."""
        return "".join(a.code for a in self.args)

    @property
    def arg_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.args)

    def _check_finite(self, name: str, value: ArgValue) -> None:
        # A command with a NaN or infinite float is refused both ways: never sent, never obeyed.
        if self.direction is Direction.C2D and isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{self.xml}: {name} must be finite, got {value!r}")

    def encode(self, *args: ArgValue) -> Outgoing:
        """This message with ``args`` (XML order), on its buffer; ValueError/TypeError naming the bad argument."""
        if len(args) != len(self.args):
            raise ValueError(f"{self.xml} takes {len(self.args)} argument(s) {self.arg_names}, got {len(args)}")
        payload = bytearray(_CMD_HEADER.pack(*self.ids))
        for arg, value in zip(self.args, args):
            try:
                payload += encode_args(arg.code, value)
            except (ValueError, TypeError) as exc:
                raise type(exc)(f"{self.xml}: {arg.name}: {exc}") from None
            if arg.code in _FLOAT_CODES:
                self._check_finite(arg.name, float(value))
        buffer_id, frame_type = _ROUTES[(self.direction, self.delivery)]
        return Outgoing(buffer_id, frame_type, bytes(payload), self.retry_forever)

    def decode_args(self, payload: bytes, *, strict: bool = False) -> tuple[ArgValue, ...]:
        """The arguments of ``payload`` (header included), enums as IntEnums where the value is known.

        Trailing bytes (arguments added by newer firmwares) are ignored unless ``strict``;
        ArsdkDecodeError if truncated, or for a command float that is not finite.
        """
        values, end = decode_args(self.fmt, payload, CMD_HEADER_SIZE)
        if strict and end != len(payload):
            raise ArsdkDecodeError(f"{self.xml}: {len(payload) - end} unexpected trailing byte(s)")
        out: list[ArgValue] = []
        for arg, value in zip(self.args, values):
            try:
                self._check_finite(arg.name, value)
            except ValueError as exc:
                raise ArsdkDecodeError(str(exc)) from None
            out.append(_to_enum(arg.enum, int(value)) if arg.enum is not None else value)
        return tuple(out)


def _message(direction: Direction, name: str, xml: str, ids: tuple[int, int, int], signature: str = "",
             delivery: Delivery = Delivery.ACK, *, retry: bool = False,
             enums: Mapping[str, type[IntEnum]] | None = None) -> MessageSpec:
    """A table row; ``signature`` is ``"name:code ..."`` in XML order, e.g. ``"tilt:f pan:f"``."""
    enums = enums or {}
    args = tuple(Arg(n, c, enums.get(n)) for n, c in (part.split(":") for part in signature.split()))
    if not set(enums) <= {a.name for a in args}:
        raise ValueError(f"{xml}: enums for unknown arguments {sorted(set(enums) - {a.name for a in args})}")
    for arg in args:
        _check_fmt(arg.code)
        if len(arg.code) != 1 or (arg.code == "e") != (arg.enum is not None):
            raise ValueError(f"{xml}: argument {arg.name!r}: one code per argument, and an enum exactly for 'e'")
    return MessageSpec(name, xml, ids, args, direction, delivery, retry)


_c2d = partial(_message, Direction.C2D)
_d2c = partial(_message, Direction.D2C)


_NON_ACK, _HIGH_PRIO = Delivery.NON_ACK, Delivery.HIGH_PRIO

# Facts from Parrot's arsdk-xml (ardrone3.xml, common.xml). Percents are -100..100; angles in degrees
# unless the event says radians; speeds NED (z > 0 = down).
MESSAGES: tuple[MessageSpec, ...] = (
    # commands, controller -> drone
    _c2d("FlatTrim", "ardrone3.Piloting.FlatTrim", (1, 0, 0)),
    _c2d("TakeOff", "ardrone3.Piloting.TakeOff", (1, 0, 1)),
    _c2d("PCMD", "ardrone3.Piloting.PCMD", (1, 0, 2),
         "flag:B roll:b pitch:b yaw:b gaz:b timestamp_and_seq:I", _NON_ACK),
    _c2d("Landing", "ardrone3.Piloting.Landing", (1, 0, 3)),
    _c2d("Emergency", "ardrone3.Piloting.Emergency", (1, 0, 4), "", _HIGH_PRIO, retry=True),
    _c2d("CameraOrientation", "ardrone3.Camera.Orientation", (1, 1, 0), "tilt:b pan:b", _NON_ACK),
    _c2d("CameraOrientationV2", "ardrone3.Camera.OrientationV2", (1, 1, 1), "tilt:f pan:f", _NON_ACK),
    _c2d("CameraVelocity", "ardrone3.Camera.Velocity", (1, 1, 2), "tilt:f pan:f", _NON_ACK),
    _c2d("MaxTilt", "ardrone3.PilotingSettings.MaxTilt", (1, 2, 1), "current:f"),
    _c2d("MaxVerticalSpeed", "ardrone3.SpeedSettings.MaxVerticalSpeed", (1, 11, 0), "current:f"),
    _c2d("MaxRotationSpeed", "ardrone3.SpeedSettings.MaxRotationSpeed", (1, 11, 1), "current:f"),
    _c2d("AllSettings", "common.Settings.AllSettings", (0, 2, 0), retry=True),
    _c2d("AllStates", "common.Common.AllStates", (0, 4, 0), retry=True),
    _c2d("CurrentDate", "common.Common.CurrentDate", (0, 4, 1), "date:s"),
    _c2d("CurrentTime", "common.Common.CurrentTime", (0, 4, 2), "time:s"),
    # events, drone -> controller
    _d2c("FlyingStateChanged", "ardrone3.PilotingState.FlyingStateChanged", (1, 4, 1), "state:e",
         enums={"state": FlyingState}),
    _d2c("AlertStateChanged", "ardrone3.PilotingState.AlertStateChanged", (1, 4, 2), "state:e",
         enums={"state": AlertState}),
    _d2c("PositionChanged", "ardrone3.PilotingState.PositionChanged", (1, 4, 4),
         "latitude:d longitude:d altitude:d", _NON_ACK),
    _d2c("SpeedChanged", "ardrone3.PilotingState.SpeedChanged", (1, 4, 5), "speed_x:f speed_y:f speed_z:f", _NON_ACK),
    _d2c("AttitudeChanged", "ardrone3.PilotingState.AttitudeChanged", (1, 4, 6), "roll:f pitch:f yaw:f", _NON_ACK),
    _d2c("AltitudeChanged", "ardrone3.PilotingState.AltitudeChanged", (1, 4, 8), "altitude:d", _NON_ACK),
    _d2c("MaxAltitudeChanged", "ardrone3.PilotingSettingsState.MaxAltitudeChanged", (1, 6, 0), "current:f min:f max:f"),
    _d2c("MaxTiltChanged", "ardrone3.PilotingSettingsState.MaxTiltChanged", (1, 6, 1), "current:f min:f max:f"),
    _d2c("MaxDistanceChanged", "ardrone3.PilotingSettingsState.MaxDistanceChanged", (1, 6, 3), "current:f min:f max:f"),
    _d2c("NoFlyOverMaxDistanceChanged", "ardrone3.PilotingSettingsState.NoFlyOverMaxDistanceChanged", (1, 6, 4),
         "should_not_fly_over:B"),
    _d2c("MaxVerticalSpeedChanged", "ardrone3.SpeedSettingsState.MaxVerticalSpeedChanged", (1, 12, 0),
         "current:f min:f max:f"),
    _d2c("MaxRotationSpeedChanged", "ardrone3.SpeedSettingsState.MaxRotationSpeedChanged", (1, 12, 1),
         "current:f min:f max:f"),
    _d2c("CameraOrientation", "ardrone3.CameraState.Orientation", (1, 25, 0), "tilt:b pan:b", _NON_ACK),
    _d2c("CameraOrientationV2", "ardrone3.CameraState.OrientationV2", (1, 25, 2), "tilt:f pan:f", _NON_ACK),
    _d2c("VelocityRange", "ardrone3.CameraState.VelocityRange", (1, 25, 4), "max_tilt:f max_pan:f"),
    _d2c("Disconnection", "common.NetworkEvent.Disconnection", (0, 1, 0), "cause:e",
         enums={"cause": DisconnectionCause}),
    _d2c("AllSettingsChanged", "common.SettingsState.AllSettingsChanged", (0, 3, 0)),
    _d2c("AllStatesChanged", "common.CommonState.AllStatesChanged", (0, 5, 0)),
    _d2c("BatteryStateChanged", "common.CommonState.BatteryStateChanged", (0, 5, 1), "percent:B", _NON_ACK),
    _d2c("WifiSignalChanged", "common.CommonState.WifiSignalChanged", (0, 5, 7), "rssi:h", _NON_ACK),
)

_BY_IDS: dict[tuple[int, int, int], MessageSpec] = {m.ids: m for m in MESSAGES}
_BY_NAME: dict[tuple[Direction, str], MessageSpec] = {(m.direction, m.name): m for m in MESSAGES}
if len(_BY_IDS) != len(MESSAGES) or len(_BY_NAME) != len(MESSAGES):  # pragma: no cover - guards the table
    raise RuntimeError("duplicate ARSDK message id, or name within a direction")

COMMANDS: Mapping[str, MessageSpec] = MappingProxyType(
    {m.name: m for m in MESSAGES if m.direction is Direction.C2D}
)
"""The commands of the table by name (``COMMANDS["TakeOff"].encode()``)."""


def spec_for(ids: tuple[int, int, int], direction: Direction) -> MessageSpec:
    """The table row of ``ids`` sent in ``direction``; :class:`ArsdkUnknownMessage` if there is none."""
    spec = _BY_IDS.get(ids)
    if spec is None or spec.direction is not direction:
        raise ArsdkUnknownMessage(ids, direction.value)
    return spec


# --------------------------------------------------------------------------------------
# Commands sent by the controller
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Command:
    """A decoded ARCommand: ids, arguments, and the table row when it was decoded from the table."""

    project: int
    cls: int
    cmd: int
    args: tuple[ArgValue, ...] = ()
    spec: MessageSpec | None = field(default=None, compare=False)

    @property
    def ids(self) -> tuple[int, int, int]:
        return (self.project, self.cls, self.cmd)

    @property
    def name(self) -> str | None:
        """The table's name of the command (``"PCMD"``), or None if decoded with an explicit format."""
        return self.spec.name if self.spec is not None else None

    def named(self) -> dict[str, ArgValue]:
        """The arguments by their table names; ValueError if decoded with an explicit format."""
        if self.spec is None:
            raise ValueError(f"command {self.project}.{self.cls}.{self.cmd} was not decoded from the table")
        return dict(zip(self.spec.arg_names, self.args))


def decode_command(payload: bytes, fmt: str | None = None, *, strict: bool = False) -> Command:
    """Decode a command payload: from the table (``fmt`` None) or with the argument format ``fmt``.

    From the table, an id that is not a known command raises :class:`ArsdkUnknownMessage`, and
    a float that is not finite ArsdkDecodeError. Trailing bytes after the declared arguments are
    ignored (newer firmwares append arguments) unless ``strict`` is True.
    """
    payload = bytes(payload)
    project, cls, cmd, _ = decode_command_header(payload)
    if fmt is None:
        spec = spec_for((project, cls, cmd), Direction.C2D)
        return Command(project, cls, cmd, spec.decode_args(payload, strict=strict), spec)
    args, end = decode_args(fmt, payload, CMD_HEADER_SIZE)
    if strict and end != len(payload):
        raise ArsdkDecodeError(f"{len(payload) - end} unexpected trailing byte(s) in command")
    return Command(project, cls, cmd, args)


def _clamp_pct(value: int) -> int:
    return max(-100, min(100, int(value)))


def pcmd_timestamp_and_seq(timestamp_ms: int, seq: int) -> int:
    """Pack PCMD's ``timestampAndSeqNum``: low 24 bits ms timestamp, high 8 bits seq."""
    return ((seq & 0xFF) << 24) | (timestamp_ms & 0xFFFFFF)


# The builders below are the typed entry points the bridge uses; ids, formats and buffers are the table's.


def pcmd(flag: int, roll: int, pitch: int, yaw: int, gaz: int, timestamp_and_seq: int = 0) -> Outgoing:
    """PCMD (non-ack, every 25 ms); roll/pitch/yaw/gaz are clamped to -100..100 %."""
    pct = (_clamp_pct(v) for v in (roll, pitch, yaw, gaz))
    return COMMANDS["PCMD"].encode(1 if flag else 0, *pct, timestamp_and_seq)


def flat_trim() -> Outgoing:
    return COMMANDS["FlatTrim"].encode()


def takeoff() -> Outgoing:
    return COMMANDS["TakeOff"].encode()


def landing() -> Outgoing:
    return COMMANDS["Landing"].encode()


def emergency() -> Outgoing:
    """Emergency (cuts the motors) on the high-priority buffer 12, retried until acked."""
    return COMMANDS["Emergency"].encode()


def all_states() -> Outgoing:
    """AllStates: the drone sends every state, then AllStatesChanged."""
    return COMMANDS["AllStates"].encode()


def all_settings() -> Outgoing:
    """AllSettings: the drone sends every setting, then AllSettingsChanged."""
    return COMMANDS["AllSettings"].encode()


def camera_orientation_v2(tilt_deg: float, pan_deg: float = 0.0) -> Outgoing:
    """Camera.OrientationV2 (non-ack); the drone saturates the angles."""
    return COMMANDS["CameraOrientationV2"].encode(tilt_deg, pan_deg)


def camera_velocity(tilt_dps: float, pan_dps: float = 0.0) -> Outgoing:
    """Camera.Velocity (non-ack); tilt + = up, pan + = right."""
    return COMMANDS["CameraVelocity"].encode(tilt_dps, pan_dps)


def set_max_tilt(deg: float) -> Outgoing:
    return COMMANDS["MaxTilt"].encode(deg)


def set_max_vertical_speed(mps: float) -> Outgoing:
    return COMMANDS["MaxVerticalSpeed"].encode(mps)


def set_max_rotation_speed(dps: float) -> Outgoing:
    return COMMANDS["MaxRotationSpeed"].encode(dps)


def current_date(date_iso: str) -> Outgoing:
    """CurrentDate, an ISO-8601 date string."""
    return COMMANDS["CurrentDate"].encode(date_iso)


def current_time(time_iso: str) -> Outgoing:
    """CurrentTime, an ISO-8601 time string."""
    return COMMANDS["CurrentTime"].encode(time_iso)


# --------------------------------------------------------------------------------------
# Events sent by the drone: one typed class per event row of the table
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Event:
    """Base of the typed drone events; each subclass is bound to the table row of its name."""

    SPEC: ClassVar[MessageSpec]
    ID: ClassVar[tuple[int, int, int]]

    def args(self) -> tuple[ArgValue, ...]:
        """The wire arguments in XML order."""
        return tuple(getattr(self, f.name) for f in fields(self))


_EVENT_CLASSES: dict[str, type[Event]] = {}
_E = TypeVar("_E", bound=Event)


def _of_table(cls: type[_E]) -> type[_E]:
    """Bind an event class to the event row of its name; its fields must be the row's argument names."""
    spec = _BY_NAME.get((Direction.D2C, cls.__name__))
    if spec is None:
        raise TypeError(f"no event {cls.__name__!r} in the ARSDK table")
    names = tuple(f.name for f in fields(cls))
    if names != spec.arg_names:
        raise TypeError(f"{cls.__name__} fields {names} differ from the table's arguments {spec.arg_names}")
    cls.SPEC, cls.ID = spec, spec.ids
    _EVENT_CLASSES[spec.name] = cls
    return cls


@_of_table
@dataclass(frozen=True, slots=True)
class FlyingStateChanged(Event):
    """The flying state (an unknown value from a newer firmware stays an int)."""

    state: FlyingState | int


@_of_table
@dataclass(frozen=True, slots=True)
class AlertStateChanged(Event):
    """The alert state (an unknown value stays an int)."""

    state: AlertState | int


@_of_table
@dataclass(frozen=True, slots=True)
class PositionChanged(Event):
    """GPS position, 500.0 = not available."""

    latitude: float
    longitude: float
    altitude: float

    NOT_AVAILABLE: ClassVar[float] = 500.0

    @property
    def available(self) -> bool:
        return self.latitude != self.NOT_AVAILABLE and self.longitude != self.NOT_AVAILABLE


@_of_table
@dataclass(frozen=True, slots=True)
class SpeedChanged(Event):
    """NED velocity in m/s (z > 0 = down)."""

    speed_x: float
    speed_y: float
    speed_z: float


@_of_table
@dataclass(frozen=True, slots=True)
class AttitudeChanged(Event):
    """Roll, pitch, yaw in rad."""

    roll: float
    pitch: float
    yaw: float


@_of_table
@dataclass(frozen=True, slots=True)
class AltitudeChanged(Event):
    """Metres above take-off."""

    altitude: float


@_of_table
@dataclass(frozen=True, slots=True)
class MaxAltitudeChanged(Event):
    """The altitude the firmware keeps the drone under, m above its take-off point (it clips the controller's climb)."""

    current: float
    min: float
    max: float


@_of_table
@dataclass(frozen=True, slots=True)
class MaxDistanceChanged(Event):
    """The horizontal distance from home the firmware keeps the drone within, m (only with NoFlyOverMaxDistance)."""

    current: float
    min: float
    max: float


@_of_table
@dataclass(frozen=True, slots=True)
class NoFlyOverMaxDistanceChanged(Event):
    """1 if the drone will not fly beyond MaxDistance (the geofence is active), 0 otherwise."""

    should_not_fly_over: int


@_of_table
@dataclass(frozen=True, slots=True)
class MaxTiltChanged(Event):
    """Degrees."""

    current: float
    min: float
    max: float


@_of_table
@dataclass(frozen=True, slots=True)
class MaxVerticalSpeedChanged(Event):
    """m/s."""

    current: float
    min: float
    max: float


@_of_table
@dataclass(frozen=True, slots=True)
class MaxRotationSpeedChanged(Event):
    """deg/s."""

    current: float
    min: float
    max: float


@_of_table
@dataclass(frozen=True, slots=True)
class CameraOrientation(Event):
    """Tilt, pan as i8 degrees."""

    tilt: int
    pan: int


@_of_table
@dataclass(frozen=True, slots=True)
class CameraOrientationV2(Event):
    """Tilt, pan in degrees."""

    tilt: float
    pan: float


@_of_table
@dataclass(frozen=True, slots=True)
class VelocityRange(Event):
    """Max tilt / pan speeds in deg/s."""

    max_tilt: float
    max_pan: float


@_of_table
@dataclass(frozen=True, slots=True)
class Disconnection(Event):
    """The drone is about to close the link, and why."""

    cause: DisconnectionCause | int


@_of_table
@dataclass(frozen=True, slots=True)
class AllSettingsChanged(Event):
    """End of the AllSettings dump."""


@_of_table
@dataclass(frozen=True, slots=True)
class AllStatesChanged(Event):
    """End of the AllStates dump."""


@_of_table
@dataclass(frozen=True, slots=True)
class BatteryStateChanged(Event):
    """Percent 0..100."""

    percent: int


@_of_table
@dataclass(frozen=True, slots=True)
class WifiSignalChanged(Event):
    """RSSI in dBm."""

    rssi: int


EVENT_TYPES: tuple[type[Event], ...] = tuple(
    _EVENT_CLASSES[m.name] for m in MESSAGES if m.direction is Direction.D2C and m.name in _EVENT_CLASSES
)
if len(EVENT_TYPES) != sum(m.direction is Direction.D2C for m in MESSAGES):  # pragma: no cover - guards the table
    raise RuntimeError("an event row of the ARSDK table has no class")


def decode_event(payload: bytes) -> Event | None:
    """Decode a drone event payload; None for an id that is not an event of the table, ArsdkDecodeError if malformed."""
    payload = bytes(payload)
    project, cls, cmd, _ = decode_command_header(payload)
    try:
        spec = spec_for((project, cls, cmd), Direction.D2C)
    except ArsdkUnknownMessage:
        return None
    return _EVENT_CLASSES[spec.name](*spec.decode_args(payload))


def encode_event(event: Event) -> Outgoing:
    """Encode an event as the drone would send it (ACK events: 126/DATA_WITH_ACK; others: 127/DATA)."""
    event_cls = type(event)
    spec: MessageSpec | None = getattr(event_cls, "SPEC", None)
    if spec is None or _EVENT_CLASSES.get(spec.name) is not event_cls:
        raise TypeError(f"not an encodable event: {event_cls.__name__}")
    return spec.encode(*event.args())


# --------------------------------------------------------------------------------------
# Discovery handshake (TCP 44444, JSON)
# --------------------------------------------------------------------------------------


QOS_MODE = 1
"""``qos_mode`` as libARDiscovery's controller sends it in the handshake request (an int; its
``requested_qos_level`` is 1, "request QoS by default", ``ARDISCOVERY_DEVICE_Wifi.c``); the drone
answers with its own ``qos_mode``, and with 1 the controller marks its UDP sockets IP class
selector CS6 (``ARNETWORKAL_Manager_SetSendClassSelector``/``SetRecvClassSelector``)."""
CS6_TOS = 0xC0
"""The IP TOS byte of class selector CS6 (DSCP 48 << 2)."""


@dataclass(frozen=True, slots=True)
class HandshakeRequest:
    """The controller's connection request as parsed by the drone side (``qos_mode`` None when absent or not an int)."""

    d2c_port: int
    controller_name: str | None
    controller_type: str | None
    raw: dict[str, Any] = field(default_factory=dict, compare=False)
    qos_mode: int | None = None


@dataclass(frozen=True, slots=True)
class HandshakeReply:
    """The drone's accepted reply: status 0, the UDP port to send commands to, and its ``qos_mode`` (0 when absent)."""

    status: int
    c2d_port: int
    raw: dict[str, Any] = field(default_factory=dict, compare=False)
    qos_mode: int = 0


def _check_port(name: str, port: int) -> int:
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 0xFFFF:
        raise ValueError(f"{name} must be an int in 1..65535, got {port!r}")
    return port


def handshake_request(d2c_port: int, controller_name: str = "skyrail", controller_type: str = "computer",
                      qos_mode: int = QOS_MODE) -> bytes:
    """The JSON object the controller sends on TCP 44444 (``d2c_port`` and ``qos_mode`` as ints, as libARDiscovery does)."""
    _check_port("d2c_port", d2c_port)
    if isinstance(qos_mode, bool) or not isinstance(qos_mode, int):
        raise ValueError(f"qos_mode must be an int, got {qos_mode!r}")
    body = {"qos_mode": qos_mode, "d2c_port": d2c_port, "controller_type": controller_type,
            "controller_name": controller_name}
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
    qos = obj.get("qos_mode", 0)
    return HandshakeReply(status, c2d_port, obj, qos if isinstance(qos, int) and not isinstance(qos, bool) else 0)


def parse_handshake_request(data: bytes) -> HandshakeRequest:
    """Parse a controller's request (drone / emulator side); ``d2c_port`` may be an int or a decimal string."""
    obj = _load_json_object(data, "handshake request")
    if "d2c_port" not in obj:
        raise ArsdkDecodeError("handshake request has no 'd2c_port'")
    d2c_port = _json_port(obj["d2c_port"], "d2c_port", "handshake request")
    name = obj.get("controller_name")
    ctype = obj.get("controller_type")
    qos = obj.get("qos_mode")
    return HandshakeRequest(
        d2c_port,
        name if isinstance(name, str) else None,
        ctype if isinstance(ctype, str) else None,
        obj,
        qos if isinstance(qos, int) and not isinstance(qos, bool) else None,
    )


def handshake_reply(status: int, c2d_port: int | None = None, qos_mode: int | None = None) -> bytes:
    """The drone's NUL-terminated JSON reply; a refusal (status != 0) carries only ``status``; an accepting one
    carries ``qos_mode`` when given (the drone's answer to the controller's request)."""
    if isinstance(status, bool) or not isinstance(status, int):
        raise ValueError(f"status must be an int, got {status!r}")
    body: dict[str, Any] = {"status": status}
    if status == 0:
        if c2d_port is None:
            raise ValueError("an accepting reply (status 0) needs a c2d_port")
        body["c2d_port"] = _check_port("c2d_port", c2d_port)
        if qos_mode is not None:
            body["qos_mode"] = int(qos_mode)
    return json.dumps(body, separators=(",", ":")).encode("utf-8") + b"\x00"
