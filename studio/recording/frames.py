"""A drone's frames for the 3D scene, from its state in the model's order: its body's and its camera's orientation
as quaternions (x, y, z, w, as Foxglove takes them), the world-from-camera rotation and the camera's frustum. Pure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from vehicle.camera import axes_matrix, camera_pose
from vehicle.model import PITCH, PX, PZ, ROLL, YAW

__all__ = ["body_quaternion", "camera_quaternion", "camera_rotation", "frustum_points", "quaternion_from_matrix"]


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
    """World-from-camera rotation (columns: right, down, forward) of a drone in state x, ``camera.axes_matrix``."""
    _, heading, tilt = camera_pose(np.asarray(x, dtype=float))
    return axes_matrix(float(heading), float(tilt))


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
