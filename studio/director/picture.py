"""A camera's picture hung in the director's scene, and a click on it as a framing goal's ``screen``. Pure.

Frames: the world is the shot file's (z up, metres); a camera's picture hangs in the scene as a
panel: the pinhole image plane of the drone's camera at ``depth_m`` in front of it, local axes
x right, y down, z forward (the optical frame; a viser image node's local frame has x right and
y down too), so a point of the panel at fractions (a, b) of its width and height is exactly the
pixel (a W, b H) of the camera: the ``screen`` of a framing goal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from studio.director.edits import Vec3, vec3
from vehicle.camera import axes_matrix, camera_pose

__all__ = ["PANEL_DEPTH_M", "VIEW_WIDTH_PX", "Panel", "camera_panel", "look_through", "on_panel", "panel_hit", "screen_on_panel"]

PANEL_DEPTH_M = 1.5   # how far in front of each camera its picture hangs in the studio
VIEW_WIDTH_PX = 320   # the width the studio renders a camera's picture at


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
    return np.asarray(p, dtype=float).reshape(3), axes_matrix(float(heading), float(tilt))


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
    return Panel(vec3(centre), _wxyz(r), depth_m * width / fx, depth_m * height / fy)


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
    return vec3(p), panel.position, vec3(-r[:, 1]), fov



def on_panel(panel: Panel, screen: Sequence[float]) -> Vec3:
    """Where a framing goal's `screen` (fractions of width, height) lies on the panel, in the panel's local frame (its
    marker, hung as a child of the picture, a little in front of it towards the camera)."""
    a, b = float(screen[0]), float(screen[1])
    return ((a - 0.5) * panel.width_m, (b - 0.5) * panel.height_m, -0.01)


def screen_on_panel(panel: Panel, local: Sequence[float]) -> tuple[float, float]:
    """The `screen` of a point of the panel given in its local frame (a marker let go there), kept inside the picture."""
    a = float(local[0]) / panel.width_m + 0.5
    b = float(local[1]) / panel.height_m + 0.5
    return min(max(a, 0.0), 1.0), min(max(b, 0.0), 1.0)
