"""The one translation of skyrail traffic into Foxglove data, shared by ``record``, ``view`` and the sim's MCAP.

What a :class:`FoxgloveSink` writes on its Foxglove ``Context`` (an MCAP writer, a WebSocket
server, or both, are the context's sinks):

==============================  ==========================  ===========================================
topic                           encoding (schema)           what
==============================  ==========================  ===========================================
``skyrail/<shot>/...``          ``msgpack`` (jsonschema)    every skyrail payload, byte for byte, on a
                                                            channel named by its Zenoh key (``raw``)
``/skyrail/<shot>/...``         ``json`` (jsonschema)       the same message as JSON, for Foxglove's Raw
                                                            Messages and Plot panels (``json_mirror``)
``/scene/drones``               ``foxglove.SceneUpdate``    each drone: sphere of its radius, camera
                                                            frustum, name
``/scene/horizons``             ``foxglove.SceneUpdate``    each drone's newest planned horizon
``/scene/actors``               ``foxglove.SceneUpdate``    actors as their collision ellipsoids
``/scene/rails``                ``foxglove.SceneUpdate``    rails (smoothed as the planner flies them)
``/scene/obstacles``            ``foxglove.SceneUpdate``    static obstacles as ellipsoids
``/tf``                         ``foxglove.FrameTransforms``  ``world`` -> ``<drone>`` (body) and
                                                            ``world`` -> ``<drone>/camera`` (optical:
                                                            x right, y down, z forward)
``/drones/<drone>/pose``        ``foxglove.PoseInFrame``    the drone's body pose in ``world``
``/tf`` (on each ``cut``)       ``foxglove.FrameTransforms``  ``<drone>/camera`` -> ``program``: the
                                                            camera the live cut has on air
==============================  ==========================  ===========================================

Raw channels carry metadata ``{"zenoh_key": key, "zenoh_kind": "put"}``; their schema is the
JSON Schema that msgspec generates for the message Struct (named ``skyrail.<Struct>``), which
describes the decoded msgpack map. Foxglove does not decode msgpack, hence the JSON mirror.
Keys of families outside the protocol (a service's own, e.g. ``.../trace/<drone>``) are
recorded byte for byte all the same, with an "any object" schema named after their ``type``
tag unless :func:`register_kind` names their Struct, and mirrored as untyped JSON.
Liveliness tokens (``agents/<drone>``) are channels named by their key with metadata
``zenoh_kind: "liveliness"`` and JSON messages ``{"alive": true|false}``.

The scene (``/scene/*``, ``/tf``, ``/drones/<drone>/pose``) is :mod:`studio.recording.foxglove_scene`'s, fed the
decoded messages; what it knows that the wire does not carry (rails, obstacles, radii, the camera) is its
:class:`~studio.recording.foxglove_scene.SceneInfo`.
"""

from __future__ import annotations

import json
import logging
from typing import Any

import msgspec
from foxglove import Channel, Context, Schema

from protocol import keys as keys_mod
from protocol import messages as m
from protocol.runtime import CutMsg
from studio.recording.foxglove_scene import SceneInfo, SceneModel

__all__ = ["FoxgloveSink", "MESSAGE_ENCODING", "json_schema_of", "kind_of_key", "register_kind"]

log = logging.getLogger(__name__)

MESSAGE_ENCODING = "msgpack"

_FAMILY_KIND: dict[str, Any] = {
    "plan": m.PlanMsg, "state": m.DroneStateMsg, "stats": m.SolveStatsMsg, "mocap": m.MocapMsg,
    "token": m.TokenMsg, "token_done": m.TokenDoneMsg, "tick": m.TickMsg,
}
_VERB_KIND: dict[str, Any] = {"framing": m.FramingCmd, "rail": m.RailCmd, "land": m.LandCmd}
_PROTOCOL_KINDS = frozenset([*_FAMILY_KIND.values(), *_VERB_KIND.values(), m.CmdReply])
_EXTRA_KIND: dict[str, Any] = {"cut": CutMsg}   # the studio's own families the scene shows (register_kind adds more)
_EXTRA_DECODERS: dict[Any, msgspec.msgpack.Decoder] = {}
_ANY_QUIET = msgspec.msgpack.Decoder(m.AnyMessage)
_GENERIC_SCHEMA = json.dumps({"type": "object", "additionalProperties": True}).encode()
_JSON = msgspec.json.Encoder()


# --------------------------------------------------------------------------- schemas
_SCHEMAS: dict[Any, bytes] = {}


def json_schema_of(kind: Any) -> bytes:
    """A self-contained JSON Schema (top level ``"type": "object"``, internal ``$defs``) of a message Struct."""
    data = _SCHEMAS.get(kind)
    if data is None:
        full = msgspec.json.schema(kind)
        defs = full.get("$defs", {})
        top = dict(defs.get(kind.__name__, full))
        top["$defs"] = defs
        data = _SCHEMAS[kind] = json.dumps(top, sort_keys=True).encode()
    return data


def kind_of_key(key: str) -> Any | None:
    """The message class a skyrail key carries (``.../plan/cam1`` -> PlanMsg), None when the key does not say.

    Families other than the protocol's (e.g. a service's own ``.../trace/<drone>``) are known
    once :func:`register_kind` names their Struct.
    """
    try:
        info = keys_mod.parse(key)
    except ValueError:
        parts = str(key).split("/")
        return _EXTRA_KIND.get(parts[2]) if len(parts) >= 3 and parts[0] == keys_mod.ROOT else None
    if info.family == "cmd":
        return _VERB_KIND.get(info.verb or "")
    return _FAMILY_KIND.get(info.family)


def register_kind(family: str, kind: type[msgspec.Struct] | None) -> None:
    """Name the msgspec Struct carried on ``skyrail/<shot>/<family>[/...]`` keys outside the protocol's families.

    Recordings then give those channels the Struct's JSON Schema and type their JSON mirror;
    without it they are still recorded byte for byte and mirrored as untyped JSON. ``None``
    forgets the family again. Register before the recorder or viewer starts.
    """
    if family in _FAMILY_KIND or family in ("agents", "cmd"):
        raise ValueError(f"{family!r} is a protocol family; its messages are known already")
    old = _EXTRA_KIND.pop(family, None)
    _EXTRA_DECODERS.pop(old, None)
    if kind is not None:
        _EXTRA_KIND[family] = kind


def _decode_extra(payload: bytes, kind: Any) -> Any | None:
    decoder = _EXTRA_DECODERS.get(kind)
    if decoder is None:
        decoder = _EXTRA_DECODERS[kind] = msgspec.msgpack.Decoder(kind)
    try:
        return decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None



def _tag_of(payload: bytes) -> str | None:
    """The ``type`` tag of a msgpack map, if it has one (for naming untyped channels)."""
    try:
        obj = msgspec.msgpack.decode(payload)
    except msgspec.DecodeError:
        return None
    tag = obj.get("type") if isinstance(obj, dict) else None
    return tag if isinstance(tag, str) and tag else None


def _schema(kind: Any | None, tag: str | None = None) -> Schema:
    """The channel schema: the Struct's JSON Schema, or for an unknown kind "an object" named after its tag."""
    if kind is not None:
        return Schema(name=f"skyrail.{kind.__name__}", encoding="jsonschema", data=json_schema_of(kind))
    return Schema(name=f"skyrail.{tag or 'untyped'}", encoding="jsonschema", data=_GENERIC_SCHEMA)


class FoxgloveSink:
    """Everything a skyrail session carries, onto one Foxglove Context: raw channels, JSON mirrors and the scene.

    Not thread-safe: call it from one thread (the recorder's and the viewer's drain loops do).
    """

    def __init__(self, context: Context, info: SceneInfo | None = None, *, raw: bool = True,
                 json_mirror: bool = True, scene: bool = True) -> None:
        self.context = context
        self.raw = raw
        self.json_mirror = json_mirror
        self.scene = SceneModel(context, info) if scene else None
        self.stats = m.DecodeStats()
        self._raw: dict[str, Channel] = {}
        self._json: dict[str, Channel] = {}
        self._live: dict[str, Channel] = {}
        self._kinds: dict[str, Any] = {}
        self.counts: dict[str, int] = {}   # skyrail key -> samples seen

    def _kind(self, key: str, payload: bytes) -> Any | None:
        if key in self._kinds:
            return self._kinds[key]
        kind = kind_of_key(key)
        if kind is None:  # a key of no known family: name the channel after its first payload, if it is ours
            try:
                kind = type(_ANY_QUIET.decode(payload))
            except (msgspec.DecodeError, msgspec.ValidationError):
                kind = None
        self._kinds[key] = kind
        return kind

    def _raw_channel(self, key: str, kind: Any | None, payload: bytes) -> Channel:
        ch = self._raw.get(key)
        if ch is None:
            ch = self._raw[key] = Channel(key, schema=_schema(kind, _tag_of(payload) if kind is None else None),
                                          message_encoding=MESSAGE_ENCODING, context=self.context,
                                          metadata={"zenoh_key": key, "zenoh_kind": "put"})
        return ch

    def _json_channel(self, key: str, kind: Any | None, tag: str | None = None) -> Channel:
        ch = self._json.get(key)
        if ch is None:
            ch = self._json[key] = Channel("/" + key, schema=_schema(kind, tag), message_encoding="json",
                                           context=self.context, metadata={"zenoh_key": key, "zenoh_kind": "json-mirror"})
        return ch

    def put(self, key: str, payload: bytes, t_ns: int) -> Any | None:
        """One PUT sample on `key`, received at `t_ns`: logged raw, mirrored as JSON, and shown.

        Returns the decoded message, or None when the payload is not a message of the key's
        kind (counted in ``stats`` and logged once per key; still recorded raw) or the key's
        kind is unknown (then mirrored as untyped JSON if it is msgpack at all, quietly).
        """
        payload = bytes(payload)
        self.counts[key] = self.counts.get(key, 0) + 1
        kind = self._kind(key, payload)
        if self.raw:
            self._raw_channel(key, kind, payload).log(payload, log_time=int(t_ns))
        if kind is None:
            if self.json_mirror:
                try:
                    obj = msgspec.msgpack.decode(payload)
                except msgspec.DecodeError:
                    return None
                if isinstance(obj, dict):
                    self._json_channel(key, None, _tag_of(payload)).log(_JSON.encode(obj), log_time=int(t_ns))
            return None
        if kind in _PROTOCOL_KINDS:
            msg = m.decode(payload, kind, key=key, stats=self.stats)
        else:
            msg = _decode_extra(payload, kind)
            if msg is None and self.stats.record(key, f"not a valid {kind.__name__}"):
                log.warning("dropped a payload on %s that is not a valid %s (further drops are only counted)",
                            key, kind.__name__)
        if msg is None:
            return None
        if self.json_mirror:
            self._json_channel(key, type(msg)).log(_JSON.encode(msg), log_time=int(t_ns))
        if self.scene is not None:
            self.scene.on_message(msg, t_ns)
        return msg

    def message(self, key: str, msg: Any, t_ns: int) -> None:
        """A message built in this process (e.g. from a ShotLog): encoded once, then as :meth:`put`."""
        self.put(key, m.encode(msg), t_ns)

    def liveliness(self, key: str, alive: bool, t_ns: int) -> None:
        """A liveliness token appeared or vanished on `key`."""
        ch = self._live.get(key)
        if ch is None:
            ch = self._live[key] = Channel(key, schema={"title": "skyrail.Liveliness", "type": "object",
                                                        "properties": {"alive": {"type": "boolean"}}},
                                           message_encoding="json", context=self.context,
                                           metadata={"zenoh_key": key, "zenoh_kind": "liveliness"})
        ch.log(json.dumps({"alive": bool(alive)}).encode(), log_time=int(t_ns))

    def tick(self, t_ns: int) -> None:
        """Time passes without traffic: re-log the static entities when due."""
        if self.scene is not None:
            self.scene.maybe_static(t_ns)

    def close(self) -> None:
        """Close every channel (a WebSocket server unadvertises them)."""
        if self.scene is not None:
            self.scene.close()
        for ch in [*self._raw.values(), *self._json.values(), *self._live.values()]:
            ch.close()

    def topics(self) -> list[str]:
        """Every skyrail-derived topic so far (raw, JSON mirror, liveliness)."""
        return list(self._raw) + [c.topic() for c in self._json.values()] + list(self._live)
