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

Rails, obstacles, actor radii and the camera intrinsics are not on the wire: they come from the
shot when one is given (:class:`SceneInfo`), else defaults (no rails, no obstacles, the shot
schema's default actor radii and Bebop 2 camera). Static entities (rails, obstacles) are logged
again every ``static_period_s`` so a late WebSocket client or a seek in a recording finds them.
World frame: ``world``, z up, metres, as in the shot file.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
from foxglove import Channel, Context, Schema
from foxglove.channels import FrameTransformsChannel, PoseInFrameChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from protocol import keys as keys_mod
from protocol import messages as m
from protocol.runtime import CutMsg
from protocol.shot import Camera, Subject
from vehicle.camera import camera_axes, camera_pose, intrinsics_of
from vehicle.model import PITCH, PX, PZ, ROLL, YAW
from vehicle.rail import Rail

__all__ = [
    "ACTOR_COLORS",
    "DRONE_COLORS",
    "FoxgloveSink",
    "MESSAGE_ENCODING",
    "SceneInfo",
    "SceneModel",
    "TOPIC_ACTORS",
    "TOPIC_DRONES",
    "TOPIC_HORIZONS",
    "TOPIC_OBSTACLES",
    "TOPIC_RAILS",
    "TOPIC_TF",
    "WORLD",
    "body_quaternion",
    "camera_quaternion",
    "frustum_points",
    "json_schema_of",
    "kind_of_key",
    "pose_topic",
    "quaternion_from_matrix",
    "register_kind",
]

log = logging.getLogger(__name__)

WORLD = "world"
MESSAGE_ENCODING = "msgpack"
TOPIC_DRONES = "/scene/drones"
TOPIC_HORIZONS = "/scene/horizons"
TOPIC_ACTORS = "/scene/actors"
TOPIC_RAILS = "/scene/rails"
TOPIC_OBSTACLES = "/scene/obstacles"
TOPIC_TF = "/tf"
PROGRAM_FRAME = "program"

# matplotlib's tab10, so the 3D view, the plots and the rendered views agree on each drone's colour
DRONE_COLORS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)
# actors: warm, saturated, none of them the drones' hues
ACTOR_COLORS: tuple[tuple[int, int, int], ...] = (
    (230, 150, 60), (200, 70, 110), (90, 170, 150), (170, 130, 60), (120, 90, 170),
)
OBSTACLE_COLOR = (150, 150, 150)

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


# --------------------------------------------------------------------------- geometry
def quaternion_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3x3 rotation matrix (Shepperd's method, numerically safe on every branch)."""
    r = np.asarray(r, dtype=float)
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        w, x, y, z = (r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        w, x, y, z = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        w, x, y, z = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return x / n, y / n, z / n, w / n


def body_quaternion(x: np.ndarray) -> tuple[float, float, float, float]:
    """Body orientation (x forward, y left, z up) of a drone in state x: Rz(yaw) Ry(pitch) Rx(roll).

    With the model's signs, pitch > 0 (nose down) is a positive turn about body y (left) and
    roll > 0 (bank right) a positive turn about body x.
    """
    cy, sy = math.cos(x[YAW]), math.sin(x[YAW])
    cp, sp = math.cos(x[PITCH]), math.sin(x[PITCH])
    cr, sr = math.cos(x[ROLL]), math.sin(x[ROLL])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return quaternion_from_matrix(rz @ ry @ rx)


def camera_rotation(x: np.ndarray) -> np.ndarray:
    """World-from-camera rotation (columns: right, down, forward) of a drone in state x, from ``camera.camera_axes``."""
    _, heading, tilt = camera_pose(np.asarray(x, dtype=float))
    right, down, forward = camera_axes(float(heading), float(tilt))
    return np.column_stack([np.asarray(right, dtype=float).reshape(3), np.asarray(down, dtype=float).reshape(3),
                            np.asarray(forward, dtype=float).reshape(3)])


def camera_quaternion(x: np.ndarray) -> tuple[float, float, float, float]:
    """Orientation of the camera's optical frame (x right, y down, z forward) in the world."""
    return quaternion_from_matrix(camera_rotation(x))


def frustum_points(x: np.ndarray, intrinsics: Sequence[float], depth_m: float,
                   rotation: np.ndarray | None = None) -> np.ndarray:
    """(5, 3) world points: the camera centre, then the image corners (0,0), (W,0), (W,H), (0,H) at `depth_m`.

    `rotation`: the camera's :func:`camera_rotation`, when the caller has it already.
    """
    width, height, fx, fy, cx, cy = intrinsics
    r = camera_rotation(x) if rotation is None else rotation
    p = np.asarray(x, dtype=float)[PX:PZ + 1]
    corners = [(0.0, 0.0), (width, 0.0), (width, height), (0.0, height)]
    pts = [p]
    for u, v in corners:
        ray_c = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
        pts.append(p + depth_m * (r @ ray_c))
    return np.asarray(pts)


# --------------------------------------------------------------------------- foxglove values
def _ts(t_ns: int) -> Timestamp:
    t_ns = max(int(t_ns), 0)
    return Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def _color(rgb: Sequence[int], alpha: float = 1.0) -> Color:
    return Color(r=rgb[0] / 255.0, g=rgb[1] / 255.0, b=rgb[2] / 255.0, a=float(alpha))


def _v3(p: Sequence[float]) -> Vector3:
    return Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _p3(p: Sequence[float]) -> Point3:
    return Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _q(q: Sequence[float]) -> Quaternion:
    return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


_IDENTITY = (0.0, 0.0, 0.0, 1.0)


def _pose(p: Sequence[float], q: Sequence[float] = _IDENTITY) -> Pose:
    return Pose(position=_v3(p), orientation=_q(q))


def _finite(a: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, dtype=float))))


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


def pose_topic(drone: str) -> str:
    return f"/drones/{drone}/pose"


# --------------------------------------------------------------------------- what the wire does not carry
@dataclass
class SceneInfo:
    """Static knowledge for the scene: from a shot when there is one, else defaults."""

    intrinsics: tuple[float, float, float, float, float, float] = field(default_factory=lambda: intrinsics_of(Camera()))
    subject_radii: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    drone_radii: dict[str, float] = field(default_factory=dict)
    drone_order: list[str] = field(default_factory=list)
    subject_order: list[str] = field(default_factory=list)
    rails: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    rail_events: list[tuple[float, str, list[tuple[float, float, float]]]] = field(default_factory=list)  # (at, drone, rail)
    obstacles: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = field(default_factory=list)
    default_subject_radii: tuple[float, float, float] = tuple(Subject(name="x").radii)  # type: ignore[assignment]
    default_drone_radius_m: float = 0.4

    @classmethod
    def from_shot(cls, shot: Any) -> SceneInfo:
        if shot is None:
            return cls()
        return cls(
            intrinsics=intrinsics_of(shot.camera),
            subject_radii={s.name: tuple(float(r) for r in s.radii) for s in shot.subjects},
            drone_radii={d.name: float(d.radius) for d in shot.drones},
            drone_order=[d.name for d in shot.drones],
            subject_order=[s.name for s in shot.subjects],
            rails={d.name: [tuple(map(float, p)) for p in d.rail] for d in shot.drones},
            rail_events=sorted(((float(e.at), e.drone, [tuple(map(float, p)) for p in e.rail])
                                for e in shot.events if e.rail is not None), key=lambda e: e[0]),
            obstacles=[(tuple(map(float, o.center)), tuple(map(float, o.radii))) for o in shot.obstacles],
        )


# --------------------------------------------------------------------------- the scene
class SceneModel:
    """The newest scene known from skyrail messages, logged as Foxglove scene entities on a Context.

    Feed it decoded messages (:meth:`on_message`) or plain numbers (:meth:`drone_state`,
    :meth:`horizon`, :meth:`actor`); every call logs the entities it changed, stamped `t_ns`
    (ns since the epoch; the log time of the sinks too).
    """

    def __init__(self, context: Context, info: SceneInfo | None = None, *, frustum_depth_m: float = 1.5,
                 static_period_s: float = 1.0) -> None:
        self.context = context
        self.info = info if info is not None else SceneInfo()
        self.frustum_depth_m = frustum_depth_m
        self.static_period_ns = int(static_period_s * 1e9)
        self.rails: dict[str, list[tuple[float, float, float]]] = dict(self.info.rails)
        self._next_rail_event = 0
        self._drone_index = {name: i for i, name in enumerate(self.info.drone_order)}
        self._subject_index = {name: i for i, name in enumerate(self.info.subject_order)}
        self._radius: dict[str, float] = dict(self.info.drone_radii)
        self._last_static_ns: int | None = None
        self._smoothed: dict[tuple, np.ndarray] = {}
        self.channels = {topic: SceneUpdateChannel(topic, context=context)
                         for topic in (TOPIC_DRONES, TOPIC_HORIZONS, TOPIC_ACTORS, TOPIC_RAILS, TOPIC_OBSTACLES)}
        self.tf = FrameTransformsChannel(TOPIC_TF, context=context)
        self.poses: dict[str, PoseInFrameChannel] = {}
        self.updates = 0
        # smooth every rail now (and import scipy now), not on the first message of a burst
        for points in [*self.rails.values(), *(rail for _, _, rail in self.info.rail_events)]:
            self._smooth_rail(points)

    # -- bookkeeping
    def drone_color(self, name: str) -> tuple[int, int, int]:
        i = self._drone_index.setdefault(name, len(self._drone_index))
        return DRONE_COLORS[i % len(DRONE_COLORS)]

    def actor_color(self, name: str) -> tuple[int, int, int]:
        i = self._subject_index.setdefault(name, len(self._subject_index))
        return ACTOR_COLORS[i % len(ACTOR_COLORS)]

    def _log(self, topic: str, entities: list[SceneEntity], t_ns: int) -> None:
        self.channels[topic].log(SceneUpdate(entities=entities), log_time=int(t_ns))
        self.updates += 1

    # -- static entities
    def shot_time(self, t_s: float, t_ns: int) -> None:
        """The shot clock reached `t_s`: apply the shot's rail events that are due (re-logging the rails)."""
        changed = False
        events = self.info.rail_events
        while self._next_rail_event < len(events) and events[self._next_rail_event][0] <= t_s + 1e-9:
            _, drone, rail = events[self._next_rail_event]
            self.rails[drone] = rail
            self._next_rail_event += 1
            changed = True
        if changed:
            self.log_static(t_ns)

    def maybe_static(self, t_ns: int) -> None:
        """Log the static entities if they never were, or not for ``static_period_s``."""
        if self._last_static_ns is None or t_ns - self._last_static_ns >= self.static_period_ns:
            self.log_static(t_ns)

    def log_static(self, t_ns: int) -> None:
        """Rails and obstacles, now."""
        self._last_static_ns = int(t_ns)
        ts = _ts(t_ns)
        rails = []
        for name, points in self.rails.items():
            pts = self._smooth_rail(points)
            if pts is None:
                continue
            rails.append(SceneEntity(
                timestamp=ts, frame_id=WORLD, id=f"rail/{name}",
                lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)), thickness=0.03,
                                     points=[_p3(p) for p in pts], color=_color(self.drone_color(name), 0.6))],
                texts=[TextPrimitive(pose=_pose(pts[0] + np.array([0, 0, 0.2])), billboard=True, font_size=12,
                                     scale_invariant=True, color=_color(self.drone_color(name)),
                                     text=f"{name} rail")],
            ))
        self._log(TOPIC_RAILS, rails, t_ns)
        obstacles = []
        for k, (center, radii) in enumerate(self.info.obstacles):
            obstacles.append(SceneEntity(
                timestamp=ts, frame_id=WORLD, id=f"obstacle/{k}",
                spheres=[SpherePrimitive(pose=_pose(center), size=_v3([2 * r for r in radii]),
                                         color=_color(OBSTACLE_COLOR, 0.5))],
            ))
        self._log(TOPIC_OBSTACLES, obstacles, t_ns)

    def _smooth_rail(self, points: Sequence[Sequence[float]]) -> np.ndarray | None:
        key = tuple(tuple(p) for p in points)
        pts = self._smoothed.get(key)
        if pts is None:
            try:
                pts = Rail(points).sample(100)
            except ValueError:
                return None
            self._smoothed[key] = pts
        return pts

    # -- dynamic entities
    def drone_state(self, name: str, x: Sequence[float], t_ns: int) -> None:
        """A drone's state (model order, NX = 10): its sphere, frustum and label, its transforms and pose."""
        x = np.asarray(x, dtype=float)
        if x.shape != (10,) or not _finite(x):
            return
        ts = _ts(t_ns)
        color = self.drone_color(name)
        p = x[PX:PZ + 1]
        r = self._radius.get(name, self.info.default_drone_radius_m)
        qb = body_quaternion(x)
        rot = camera_rotation(x)
        fr = frustum_points(x, self.info.intrinsics, self.frustum_depth_m, rot)
        apex, c = fr[0], fr[1:]
        segments = [apex, c[0], apex, c[1], apex, c[2], apex, c[3], c[0], c[1], c[1], c[2], c[2], c[3], c[3], c[0]]
        entity = SceneEntity(
            timestamp=ts, frame_id=WORLD, id=f"drone/{name}",
            spheres=[SpherePrimitive(pose=_pose(p, qb), size=_v3([2 * r] * 3), color=_color(color, 0.45))],
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_pose((0, 0, 0)), thickness=0.02,
                                 points=[_p3(q) for q in segments], color=_color(color))],
            texts=[TextPrimitive(pose=_pose(p + np.array([0.0, 0.0, r + 0.25])), billboard=True, font_size=14,
                                 scale_invariant=True, color=_color(color), text=name)],
        )
        self._log(TOPIC_DRONES, [entity], t_ns)
        self.tf.log(FrameTransforms(transforms=[
            FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id=name, translation=_v3(p), rotation=_q(qb)),
            FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id=f"{name}/camera", translation=_v3(p),
                           rotation=_q(quaternion_from_matrix(rot))),
        ]), log_time=int(t_ns))
        ch = self.poses.get(name)
        if ch is None:
            ch = self.poses[name] = PoseInFrameChannel(pose_topic(name), context=self.context)
        ch.log(PoseInFrame(timestamp=ts, frame_id=WORLD, pose=_pose(p, qb)), log_time=int(t_ns))

    def horizon(self, name: str, positions: Any, t_ns: int, radius_m: float | None = None) -> None:
        """A drone's planned horizon: positions (N+1, 3), as a line strip with a dot per stage."""
        pts = np.asarray(positions, dtype=float).reshape(-1, 3)
        if radius_m is not None and math.isfinite(radius_m) and radius_m > 0:
            self._radius[name] = float(radius_m)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) < 2:
            return
        color = self.drone_color(name)
        entity = SceneEntity(
            timestamp=_ts(t_ns), frame_id=WORLD, id=f"horizon/{name}",
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)), thickness=0.04,
                                 points=[_p3(q) for q in pts], color=_color(color, 0.9))],
            spheres=[SpherePrimitive(pose=_pose(q), size=_v3([0.06] * 3), color=_color(color, 0.9)) for q in pts[::4]],
        )
        self._log(TOPIC_HORIZONS, [entity], t_ns)

    def actor(self, name: str, position: Sequence[float], t_ns: int) -> None:
        """An actor (or any motion-captured body) as its collision ellipsoid, with its name."""
        p = np.asarray(position, dtype=float).reshape(3)
        if not _finite(p):
            return
        radii = self.info.subject_radii.get(name, self.info.default_subject_radii)
        color = self.actor_color(name)
        entity = SceneEntity(
            timestamp=_ts(t_ns), frame_id=WORLD, id=f"actor/{name}",
            spheres=[SpherePrimitive(pose=_pose(p), size=_v3([2 * r for r in radii]), color=_color(color, 0.7))],
            texts=[TextPrimitive(pose=_pose(p + np.array([0.0, 0.0, radii[2] + 0.25])), billboard=True, font_size=14,
                                 scale_invariant=True, color=_color(color), text=name)],
        )
        self._log(TOPIC_ACTORS, [entity], t_ns)

    def on_message(self, msg: Any, t_ns: int) -> None:
        """Update the scene from one decoded skyrail message (other message types change nothing)."""
        match msg:
            case m.DroneStateMsg():
                self.shot_time(msg.t, t_ns)
                self.drone_state(msg.drone, msg.x, t_ns)
            case m.PlanMsg():
                try:
                    states = msg.states_array()
                except ValueError:
                    return
                self.horizon(msg.drone, states[:, PX:PZ + 1], t_ns, radius_m=msg.radius_m)
            case m.MocapMsg():
                self.actor(msg.name, msg.position, t_ns)
            case m.TickMsg():
                self.shot_time(msg.t, t_ns)
            case CutMsg():
                self.program(msg.camera, t_ns)
            case _:
                pass
        self.maybe_static(t_ns)

    def program(self, camera: str, t_ns: int) -> None:
        """The live cut put `camera` on air: the frame ``program`` is its camera's from now on (a 3D panel whose
        display frame is ``program`` looks through the camera on air)."""
        self.tf.log(FrameTransforms(transforms=[
            FrameTransform(timestamp=_ts(t_ns), parent_frame_id=f"{camera}/camera", child_frame_id=PROGRAM_FRAME,
                           translation=_v3((0.0, 0.0, 0.0)), rotation=_q((0.0, 0.0, 0.0, 1.0)))]), log_time=int(t_ns))

    def close(self) -> None:
        for ch in [*self.channels.values(), self.tf, *self.poses.values()]:
            ch.close()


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
