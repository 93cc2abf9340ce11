"""The 3D scene of skyrail traffic in Foxglove, written by :class:`studio.recording.foxglove_sink.FoxgloveSink`
(the table of everything it writes is there): each drone as a sphere of its radius with its camera frustum and name
(``/scene/drones``), its newest planned horizon (``/scene/horizons``), the actors as their collision ellipsoids
(``/scene/actors``), the rails as the planner flies them (``/scene/rails``), the static obstacles
(``/scene/obstacles``), the transforms ``world`` -> ``<drone>`` (body) and ``world`` -> ``<drone>/camera`` (optical:
x right, y down, z forward) and, on each ``cut``, ``<drone>/camera`` -> ``program`` (``/tf``), and each drone's body
pose (``/drones/<drone>/pose``). The colours are the studio's: the plots, the rendered views and the director
draw with them too.

What it draws is a view over the one model of the live scene (:class:`studio.live.scene.LiveScene`, its rules:
the rail in force, a drone's radius, the camera on air, the colours' order), which the messages feed. Obstacles and
the camera intrinsics are not on the wire, nor the rails, actor radii and drone radii before the agents say them:
they come from the shot when one is given (:class:`SceneInfo`), else defaults (no rails, no obstacles, the shot
schema's default radii and Bebop 2 camera). Static entities (rails, obstacles) are logged again every
``static_period_s`` so a late WebSocket client or a seek in a recording finds them. World frame: ``world``, z up,
metres, as in the shot file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from foxglove import Context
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

from protocol.shot import Camera
from studio.live.scene import Change, LiveScene
from studio.recording.frames import body_quaternion, camera_rotation, frustum_points, quaternion_from_matrix
from vehicle.camera import intrinsics_of
from vehicle.model import PX, PZ
from vehicle.rail import Rail

__all__ = [
    "ACTOR_COLORS",
    "DRONE_COLORS",
    "OBSTACLE_COLOR",
    "SceneInfo",
    "SceneModel",
    "TOPIC_ACTORS",
    "TOPIC_DRONES",
    "TOPIC_HORIZONS",
    "TOPIC_OBSTACLES",
    "TOPIC_RAILS",
    "TOPIC_TF",
    "WORLD",
    "pose_topic",
]

WORLD = "world"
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



def pose_topic(drone: str) -> str:
    return f"/drones/{drone}/pose"


# --------------------------------------------------------------------------- what the wire does not carry
@dataclass
class SceneInfo:
    """Static knowledge for the scene: the camera, the obstacles and the shot the live scene is seeded from (its
    rails, events, radii and orders), from a shot when there is one, else defaults."""

    intrinsics: tuple[float, float, float, float, float, float] = field(default_factory=lambda: intrinsics_of(Camera()))
    obstacles: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = field(default_factory=list)
    shot: Any = None

    @classmethod
    def from_shot(cls, shot: Any) -> SceneInfo:
        if shot is None:
            return cls()
        return cls(
            intrinsics=intrinsics_of(shot.camera),
            obstacles=[(tuple(map(float, o.center)), tuple(map(float, o.radii))) for o in shot.obstacles],
            shot=shot,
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
        self.live = LiveScene(self.info.shot)
        self._last_static_ns: int | None = None
        self._smoothed: dict[tuple, np.ndarray] = {}
        self.channels = {topic: SceneUpdateChannel(topic, context=context)
                         for topic in (TOPIC_DRONES, TOPIC_HORIZONS, TOPIC_ACTORS, TOPIC_RAILS, TOPIC_OBSTACLES)}
        self.tf = FrameTransformsChannel(TOPIC_TF, context=context)
        self.poses: dict[str, PoseInFrameChannel] = {}
        self.updates = 0
        # smooth every rail now (and import scipy now), not on the first message of a burst
        for points, closed in [*((d.rail, d.closed) for d in self.live.drones.values()),
                               *((rail, closed) for _, _, rail, closed in self.live.rail_events)]:
            self._smooth_rail(points, closed)

    # -- bookkeeping
    def drone_color(self, name: str) -> tuple[int, int, int]:
        return DRONE_COLORS[self.live.drone_place(name) % len(DRONE_COLORS)]

    def actor_color(self, name: str) -> tuple[int, int, int]:
        return ACTOR_COLORS[self.live.actor_place(name) % len(ACTOR_COLORS)]

    def _log(self, topic: str, entities: list[SceneEntity], t_ns: int) -> None:
        self.channels[topic].log(SceneUpdate(entities=entities), log_time=int(t_ns))
        self.updates += 1

    # -- static entities
    def maybe_static(self, t_ns: int) -> None:
        """Log the static entities if they never were, or not for ``static_period_s``."""
        if self._last_static_ns is None or t_ns - self._last_static_ns >= self.static_period_ns:
            self.log_static(t_ns)

    def log_static(self, t_ns: int) -> None:
        """Rails (in force) and obstacles, now."""
        self._last_static_ns = int(t_ns)
        ts = _ts(t_ns)
        rails = []
        for name, d in list(self.live.drones.items()):
            pts = self._smooth_rail(d.rail, d.closed)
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

    def _smooth_rail(self, points: Sequence[Sequence[float]], closed: bool = False) -> np.ndarray | None:
        key = (tuple(tuple(p) for p in points), bool(closed))
        pts = self._smoothed.get(key)
        if pts is None:
            try:
                pts = Rail(points, closed=closed).sample(100)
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
        r = self.live.drone(name).radius_m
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
            self.live.drone(name).radius_m = float(radius_m)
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
        radii = self.live.radii_of(name)
        color = self.actor_color(name)
        entity = SceneEntity(
            timestamp=_ts(t_ns), frame_id=WORLD, id=f"actor/{name}",
            spheres=[SpherePrimitive(pose=_pose(p), size=_v3([2 * r for r in radii]), color=_color(color, 0.7))],
            texts=[TextPrimitive(pose=_pose(p + np.array([0.0, 0.0, radii[2] + 0.25])), billboard=True, font_size=14,
                                 scale_invariant=True, color=_color(color), text=name)],
        )
        self._log(TOPIC_ACTORS, [entity], t_ns)

    def on_message(self, msg: Any, t_ns: int) -> None:
        """Update the scene from one decoded skyrail message (`t_ns` the live scene's time too; what it does not
        draw changes nothing here)."""
        changes = self.live.on_message(msg, t_ns / 1e9)
        for change in changes:
            self._draw(change, t_ns)
        if any(c.kind == "rail" for c in changes):
            self.log_static(t_ns)      # once for every rail the message changed
        self.maybe_static(t_ns)

    def _draw(self, change: Change, t_ns: int) -> None:
        kind, name = change
        if kind == "state":
            x = self.live.drones[name].x
            if x is not None:
                self.drone_state(name, x, t_ns)
        elif kind == "plan":
            horizon = self.live.drones[name].horizon
            if horizon is not None:
                self.horizon(name, horizon, t_ns)
        elif kind == "actor":
            self.actor(name, self.live.actors[name], t_ns)
        elif kind == "cut" and self.live.on_air is not None:
            self.program(self.live.on_air, t_ns)

    def program(self, camera: str, t_ns: int) -> None:
        """The live cut put `camera` on air: the frame ``program`` is its camera's from now on (a 3D panel whose
        display frame is ``program`` looks through the camera on air)."""
        self.tf.log(FrameTransforms(transforms=[
            FrameTransform(timestamp=_ts(t_ns), parent_frame_id=f"{camera}/camera", child_frame_id=PROGRAM_FRAME,
                           translation=_v3((0.0, 0.0, 0.0)), rotation=_q((0.0, 0.0, 0.0, 1.0)))]), log_time=int(t_ns))

    def close(self) -> None:
        for ch in [*self.channels.values(), self.tf, *self.poses.values()]:
            ch.close()
