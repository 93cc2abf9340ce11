"""The director studio's pure logic: gizmo moves into rails, clicks on a camera picture into framing goals, the live scene, and shot drafts.

No server, no Zenoh, no clock here (:mod:`studio.director.app` is the shell around it). Frames:
the world is the shot file's (z up, metres); a camera's picture hangs in the scene as a
panel: the pinhole image plane of the drone's camera at ``depth_m`` in front of it, local axes
x right, y down, z forward (the optical frame; a viser image node's local frame has x right and
y down too), so a point of the panel at fractions (a, b) of its width and height is exactly the
pixel (a W, b H) of the camera: the ``screen`` of a framing goal.

A draft is the dict form of a shot file (what ``tomllib`` gives); :func:`draft_shot` checks it
with the shot loader and :func:`draft_toml` writes the TOML that ``skyrail sim`` reads.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.messages import FramingCmd, LandCmd, RailCmd
from protocol.shot import Shot, ShotError, shot_from_dict
from protocol.shot_toml import dumps, shot_to_dict
from studio.token_watch import TokenWatch
from vehicle.camera import camera_axes, camera_pose
from vehicle.model import PX, PZ

__all__ = [
    "DirectorError", "DroneLive", "LiveScene", "Panel", "actor_position", "add_drone", "add_obstacle", "add_subject",
    "camera_panel", "draft_from_shot", "draft_shot", "draft_toml", "framing_command", "insert_point", "land_command",
    "look_through", "move_point", "new_draft", "panel_hit", "rail_command", "remove_drone", "remove_point", "set_goal",
    "start_state",
]

Vec3 = tuple[float, float, float]


class DirectorError(ValueError):
    """An edit the page cannot make (one line, shown in the page)."""


def _vec3(p: Sequence[float] | np.ndarray) -> Vec3:
    v = [float(c) for c in p]
    if len(v) != 3 or not all(math.isfinite(c) for c in v):
        raise DirectorError(f"a point is three finite numbers, got {p!r}")
    return (v[0], v[1], v[2])


# --------------------------------------------------------------------------- rails
def move_point(points: Sequence[Sequence[float]], index: int, position: Sequence[float] | np.ndarray) -> list[Vec3]:
    """The rail with point `index` moved to `position` (a gizmo released there)."""
    pts = [_vec3(p) for p in points]
    if not 0 <= index < len(pts):
        raise DirectorError(f"the rail has no point {index} (it has {len(pts)})")
    pts[index] = _vec3(position)
    return pts


def insert_point(points: Sequence[Sequence[float]], index: int) -> list[Vec3]:
    """The rail with a point added after point `index`: half-way to the next one, or one segment on past the last."""
    pts = [_vec3(p) for p in points]
    if not 0 <= index < len(pts):
        raise DirectorError(f"the rail has no point {index} (it has {len(pts)})")
    a = np.asarray(pts[index])
    if index + 1 < len(pts):
        new = (a + np.asarray(pts[index + 1])) / 2.0
    elif len(pts) >= 2:
        new = a + (a - np.asarray(pts[index - 1]))
    else:
        new = a + np.array([1.0, 0.0, 0.0])
    pts.insert(index + 1, _vec3(new))
    return pts


def remove_point(points: Sequence[Sequence[float]], index: int, closed: bool = False) -> list[Vec3]:
    """The rail without point `index`; a rail keeps at least 2 points (3 when closed)."""
    pts = [_vec3(p) for p in points]
    least = 3 if closed else 2
    if len(pts) <= least:
        raise DirectorError(f"a {'closed ' if closed else ''}rail keeps at least {least} points")
    if not 0 <= index < len(pts):
        raise DirectorError(f"the rail has no point {index} (it has {len(pts)})")
    del pts[index]
    return pts


def rail_command(drone: str, points: Sequence[Sequence[float]], request_id: str, closed: bool = False) -> RailCmd:
    """The ``set rail`` of the edited rail (the agent checks it: flight volume, point count)."""
    return RailCmd(drone=drone, points=[_vec3(p) for p in points], request_id=request_id, closed=bool(closed))


def framing_command(drone: str, subject: str, request_id: str, *, screen: Sequence[float] | None = None,
                    distance: float | None = None, weight: float | None = None) -> FramingCmd:
    """The ``set framing`` of one goal; only the given fields change."""
    return FramingCmd(drone=drone, subject=subject, request_id=request_id,
                      screen=None if screen is None else (float(screen[0]), float(screen[1])),
                      distance=None if distance is None else float(distance),
                      weight=None if weight is None else float(weight))


def land_command(drone: str, request_id: str) -> LandCmd:
    return LandCmd(drone=drone, request_id=request_id, now=True)


# --------------------------------------------------------------------------- the camera's picture in the scene
@dataclass(frozen=True)
class Panel:
    """A camera's picture as a rectangle in the world: centre, orientation (w, x, y, z; local x right, y down, z forward), size."""

    position: Vec3
    wxyz: tuple[float, float, float, float]
    width_m: float
    height_m: float


def _axes(x: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """(camera centre (3,), world-from-optical rotation (3, 3), columns right, down, forward) of a drone in state x."""
    xa = np.asarray(x, dtype=float)
    p, heading, tilt = camera_pose(xa)
    axes = [np.asarray(a, dtype=float).reshape(3) for a in camera_axes(float(heading), float(tilt))]
    return np.asarray(p, dtype=float).reshape(3), np.column_stack(axes)


def _wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    tr = float(np.trace(r))
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    n = math.sqrt(sum(c * c for c in q))
    return (float(q[0] / n), float(q[1] / n), float(q[2] / n), float(q[3] / n))


def _rotation(wxyz: Sequence[float]) -> np.ndarray:
    w, x, y, z = (float(c) for c in wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def camera_panel(x: Sequence[float], intrinsics: Sequence[float], depth_m: float) -> Panel:
    """The image plane of the camera of a drone in state x, `depth_m` in front of it, as big as the picture is there."""
    width, height, fx, fy, cx, cy = (float(v) for v in intrinsics)
    p, r = _axes(x)
    # the picture's centre pixel (W/2, H/2) lies off the optical axis when (cx, cy) is not the image centre
    ray = np.array([(width / 2 - cx) / fx, (height / 2 - cy) / fy, 1.0])
    centre = p + depth_m * (r @ ray)
    return Panel(_vec3(centre), _wxyz(r), depth_m * width / fx, depth_m * height / fy)


def panel_hit(panel: Panel, ray_origin: Sequence[float], ray_direction: Sequence[float]) -> tuple[float, float] | None:
    """Where a click's ray meets the panel, as fractions (of width, of height) of the picture; None when it misses."""
    r = _rotation(panel.wxyz)
    o = r.T @ (np.asarray(ray_origin, dtype=float) - np.asarray(panel.position, dtype=float))
    d = r.T @ np.asarray(ray_direction, dtype=float)
    if abs(d[2]) < 1e-12:
        return None
    t = -o[2] / d[2]
    if t <= 0:
        return None
    hit = o + t * d
    a, b = hit[0] / panel.width_m + 0.5, hit[1] / panel.height_m + 0.5
    eps = 1e-9   # a click on the very edge, give or take rounding
    if not (-eps <= a <= 1.0 + eps and -eps <= b <= 1.0 + eps):
        return None
    return min(max(float(a), 0.0), 1.0), min(max(float(b), 0.0), 1.0)


def look_through(x: Sequence[float], intrinsics: Sequence[float], depth_m: float, margin: float = 1.25
                 ) -> tuple[Vec3, Vec3, Vec3, float]:
    """(position, look-at point, up, vertical fov in rad) of a viewer on the drone's camera, its panel filling 1/margin of the height."""
    width, height, fx, fy, cx, cy = (float(v) for v in intrinsics)
    panel = camera_panel(x, intrinsics, depth_m)
    p, r = _axes(x)
    fov = 2.0 * math.atan(margin * height / (2.0 * fy))
    return _vec3(p), panel.position, _vec3(-r[:, 1]), fov


# --------------------------------------------------------------------------- the live scene
@dataclass
class DroneLive:
    """The newest of one drone as its messages tell it."""

    name: str
    x: np.ndarray | None = None
    tick: int = -1
    t_s: float = 0.0
    horizon: np.ndarray | None = None       # (N+1, 3) planned positions
    rail: list[Vec3] = field(default_factory=list)
    closed: bool = False
    rail_version: int = 0
    framing: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)  # subject -> (sx, sy, distance, weight)
    status: str = "-"
    solve_ms: float | None = None
    framing_px: float | None = None
    flying_state: str = "-"
    alive: bool = False


class LiveScene:
    """Every drone, actor and the token holder, from decoded messages (``on_message``) and liveliness (``on_alive``).

    Seeded from the shot when there is one (rails, framing goals, names); each ``on_message``
    returns the name of the drone it changed, "actors" or "token", or None.
    """

    def __init__(self, shot: Shot | None = None) -> None:
        self.drones: dict[str, DroneLive] = {}
        self.actors: dict[str, np.ndarray] = {}
        self.token = TokenWatch(fresh_s=None)   # followed along each chain (a token per group with parallel turns)
        self.tick = -1
        self.cut: list[Any] = []          # the live cut's CutMsgs, in time order
        self.taken: str | None = None     # the camera the director took (None: the cut is automatic)
        if shot is not None:
            for d in shot.drones:
                self.drones[d.name] = DroneLive(d.name, rail=[_vec3(p) for p in d.rail], closed=bool(d.closed),
                                                framing={f.subject: (*f.screen, f.distance, f.weight) for f in d.framing})

    def drone(self, name: str) -> DroneLive:
        d = self.drones.get(name)
        if d is None:
            d = self.drones[name] = DroneLive(name)
        return d

    def on_alive(self, drone: str, alive: bool) -> str:
        self.drone(drone).alive = bool(alive)
        return drone

    def on_message(self, msg: Any) -> str | None:
        from protocol import messages as m
        from protocol.runtime import CutMsg, CutStatus, TraceMsg

        match msg:
            case CutMsg():
                if not self.cut or msg.t >= self.cut[-1].t:
                    self.cut.append(msg)
                    self.taken = msg.camera if msg.taken else None
                return "cut"
            case CutStatus():     # the scene's answer to a take, a hand-back or a question (a page opened mid-shot)
                if len(msg.cut) >= len(self.cut):
                    self.cut = list(msg.cut)
                self.taken = msg.taken
                return "cut"
            case m.DroneStateMsg():
                x = np.asarray(msg.x, dtype=float)
                if x.shape != (10,) or not np.all(np.isfinite(x)):
                    return None
                d = self.drone(msg.drone)
                d.x, d.tick, d.t_s, d.flying_state = x, msg.tick, float(msg.t), msg.flying_state
                return d.name
            case m.PlanMsg():
                try:
                    states = msg.states_array()
                except ValueError:
                    return None
                d = self.drone(msg.drone)
                d.horizon = states[:, PX:PZ + 1]
                return d.name
            case m.SolveStatsMsg():
                d = self.drone(msg.drone)
                d.status, d.solve_ms, d.framing_px = msg.status, float(msg.solve_ms), msg.framing_px
                d.tick = max(d.tick, int(msg.tick))
                return d.name
            case m.MocapMsg():
                self.actors[msg.name] = np.asarray(msg.position, dtype=float)
                return "actors"
            case m.TokenMsg():
                self.token.feed(msg)
                self.tick = max(self.tick, int(msg.tick))
                return "token"
            case m.TokenDoneMsg():
                return "token" if self.token.feed(msg) else None
            case TraceMsg():
                d = self.drone(msg.drone)
                changed = d.rail_version != msg.rail_version or [_vec3(p) for p in msg.rail] != d.rail
                d.rail, d.closed, d.rail_version = [_vec3(p) for p in msg.rail], bool(msg.rail_closed), msg.rail_version
                framing = {f[0]: (float(f[1]), float(f[2]), float(f[3]), float(f[4])) for f in msg.framing}
                changed = changed or framing != d.framing
                d.framing = framing
                return d.name if changed else None
        return None

    @property
    def token_holder(self) -> str | None:
        """Who holds the token (the first, with parallel turns; None: nobody)."""
        return self.token.holder()

    @property
    def on_air(self) -> str | None:
        """The camera the live cut has on air (None: no cut heard yet)."""
        return self.cut[-1].camera if self.cut else None

    def program_markdown(self) -> str:
        """The program line: the camera on air, since when, why, and whether the director took it."""
        if not self.cut:
            return "**on air:** - (no cut yet: the scene cuts once the drones fly)"
        c = self.cut[-1]
        if self.taken is not None and self.taken != c.camera:
            who = f"the director took {self.taken}: on air from the next moment"
        else:
            who = "taken by the director" if self.taken is not None else "automatic cut"
        return f"**on air:** {c.camera} since {c.t:.2f} s ({who}): {c.reason}; {len(self.cut)} shot(s) so far"

    def status_markdown(self) -> str:
        """A table of every drone: alive, tick, status, solve time, framing error, and who holds the token."""
        holders = self.token.holders()
        lines = [f"**token:** {', '.join(holders) or '-'}", "",
                 "| drone | alive | tick | status | solve ms | framing px |", "|---|---|---|---|---|---|"]
        for d in self.drones.values():
            holder = " (token)" if d.name in holders else ""
            solve = "-" if d.solve_ms is None else f"{d.solve_ms:.1f}"
            px = "-" if d.framing_px is None else f"{d.framing_px:.0f}"
            lines.append(f"| {d.name}{holder} | {'yes' if d.alive else 'no'} | {d.tick} | {d.status} | {solve} | {px} |")
        return "\n".join(lines)


# --------------------------------------------------------------------------- shot drafts
def new_draft(name: str = "a new shot", duration_s: float = 10.0) -> dict[str, Any]:
    """An empty draft: no drones yet (a shot needs one before it is saved)."""
    return {"name": name, "duration": float(duration_s), "subjects": [], "drones": [], "obstacles": []}


def draft_from_shot(shot: Shot) -> dict[str, Any]:
    """The draft of an opened shot (every field, defaults included)."""
    data = shot_to_dict(shot)
    for k in ("subjects", "drones", "obstacles", "events"):
        data.setdefault(k, [])
    return data


def _unique(existing: Sequence[str], stem: str) -> str:
    k = 1
    while f"{stem}{k}" in existing:
        k += 1
    return f"{stem}{k}"


def add_subject(draft: dict[str, Any]) -> str:
    """A new actor walking 3 m along +x over the shot, beside the others; returns its name."""
    names = [s["name"] for s in draft["subjects"]]
    name = _unique(names, "actor")
    y = 1.5 * len(names)
    t_end = float(draft.get("duration", 10.0))
    draft["subjects"].append({"name": name, "radii": [0.6, 0.6, 1.0],
                              "path": [[0.0, -1.5, y, 1.0], [t_end, 1.5, y, 1.0]]})
    return name


def add_drone(draft: dict[str, Any]) -> str:
    """A new camera framing the first actor (one is added if there is none), on a 4 m rail 5 m from it; returns its name."""
    if not draft["subjects"]:
        add_subject(draft)
    subject = draft["subjects"][0]
    sx, sy = float(subject["path"][0][1]), float(subject["path"][0][2])
    names = [d["name"] for d in draft["drones"]]
    name = _unique(names, "cam")
    angle = -math.pi / 2 + len(names) * math.pi / 3   # the first looks from -y, the next 60 degrees round
    cx, cy = sx + 5.0 * math.cos(angle), sy + 5.0 * math.sin(angle)
    tx, ty = -math.sin(angle), math.cos(angle)          # the rail runs across the line of sight
    start = [round(cx, 3), round(cy, 3), 2.0]
    rail = [[round(cx - 2 * tx, 3), round(cy - 2 * ty, 3), 2.0], [round(cx + 2 * tx, 3), round(cy + 2 * ty, 3), 2.0]]
    yaw = round(math.atan2(sy - cy, sx - cx), 4)
    draft["drones"].append({"name": name, "start": start, "yaw": yaw, "gimbal_tilt": -0.2, "rail": rail,
                            "framing": [{"subject": subject["name"], "screen": [0.5, 0.5], "distance": 5.0}]})
    return name


def add_obstacle(draft: dict[str, Any], center: Sequence[float] = (0.0, 4.0, 1.0)) -> int:
    """A static obstacle (a 1 m ellipsoid) at `center`; returns its index."""
    draft["obstacles"].append({"center": list(_vec3(center)), "radii": [0.5, 0.5, 1.0]})
    return len(draft["obstacles"]) - 1


def _draft_drone(draft: dict[str, Any], name: str) -> dict[str, Any]:
    for d in draft.get("drones", []):
        if d["name"] == name:
            return d
    raise DirectorError(f"the draft has no drone {name!r}")


def remove_drone(draft: dict[str, Any], name: str) -> None:
    """The draft without drone `name`."""
    _draft_drone(draft, name)
    draft["drones"] = [d for d in draft["drones"] if d["name"] != name]


def set_goal(draft: dict[str, Any], drone: str, subject: str, *, screen: Sequence[float] | None = None,
             distance: float | None = None, weight: float | None = None) -> dict[str, Any]:
    """Change (or add) `drone`'s framing goal of `subject`: only the given fields; returns the goal."""
    d = _draft_drone(draft, drone)
    if subject not in [s["name"] for s in draft.get("subjects", [])]:
        raise DirectorError(f"the draft has no actor {subject!r}")
    goal = next((f for f in d.setdefault("framing", []) if f["subject"] == subject), None)
    if goal is None:
        goal = {"subject": subject, "screen": [0.5, 0.5], "distance": 4.0}
        d["framing"].append(goal)
    if screen is not None:
        goal["screen"] = [float(screen[0]), float(screen[1])]
    if distance is not None:
        goal["distance"] = float(distance)
    if weight is not None:
        goal["weight"] = float(weight)
    return goal


def start_state(drone: dict[str, Any]) -> np.ndarray:
    """The state a draft drone starts the shot in (hovering at its start, its yaw and gimbal tilt): what its camera sees first."""
    from vehicle.model import hover_state

    return hover_state(_vec3(drone["start"]), float(drone.get("yaw", 0.0)), float(drone.get("gimbal_tilt", 0.0)))


def actor_position(subject: dict[str, Any], t_s: float) -> np.ndarray:
    """Where a draft actor is at shot time `t_s` (its path, linear between waypoints, held at the ends)."""
    path = np.asarray(subject["path"], dtype=float).reshape(-1, 4)
    return np.array([np.interp(t_s, path[:, 0], path[:, k]) for k in (1, 2, 3)])


def draft_shot(draft: dict[str, Any]) -> Shot:
    """The draft as a checked Shot; DirectorError with the shot loader's line (key and what is wrong)."""
    if not draft.get("drones"):
        raise DirectorError("a shot needs at least one drone: add one")
    data = {k: v for k, v in draft.items() if not (isinstance(v, list) and not v and k != "drones")}
    try:
        return shot_from_dict(data, source="the draft")
    except ShotError as exc:
        raise DirectorError(str(exc)) from None


def draft_toml(draft: dict[str, Any]) -> str:
    """The draft as shot-file TOML, checked first (what is written always loads)."""
    shot = draft_shot(draft)
    data = {k: v for k, v in draft.items() if not (isinstance(v, list) and not v)}
    text = dumps(data)
    from protocol.shot import loads_shot

    if loads_shot(text, source="the written draft") != shot:
        raise DirectorError("the draft does not survive being written as TOML")  # a bug, not the user's
    return text
