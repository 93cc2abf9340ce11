"""Pinhole camera geometry of a gimballed drone: one projection for the planner's costs and the report's metrics.

The camera sits at the drone's centre. Its optical axis points along heading ``yaw + pan`` and
elevation ``tilt``; image x runs right and image y down, as in the Bebop 2's calibration
(``u = fx * xc / zc + cx``, ``v = fy * yc / zc + cy``). Functions accept CasADi symbols or numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from vehicle.model import NX, PAN, PX, PZ, TILT, YAW
from vehicle.spec import CameraSpec

Intrinsics = tuple[float, float, float, float, float, float]
"""A camera's (width, height, fx, fy, cx, cy) in px (:func:`intrinsics_of`)."""


def camera_axes(heading, tilt):
    """World-frame unit vectors (right, down, forward) of a camera with the given heading and tilt."""
    ch, sh = ca.cos(heading), ca.sin(heading)
    ct, st = ca.cos(tilt), ca.sin(tilt)
    forward = ca.vertcat(ct * ch, ct * sh, st)
    right = ca.vertcat(sh, -ch, 0)
    down = ca.vertcat(st * ch, st * sh, -ct)
    return right, down, forward


def axes_matrix(heading: float, tilt: float) -> np.ndarray:
    """(3, 3) world-from-camera rotation of a camera with the given heading and tilt, columns (right, down, forward):
    :func:`camera_axes` in floats, for the places that draw and measure (no CasADi call per picture)."""
    ch, sh = math.cos(heading), math.sin(heading)
    ct, st = math.cos(tilt), math.sin(tilt)
    return np.array([[sh, st * ch, ct * ch],
                     [-ch, st * sh, ct * sh],
                     [0.0, -ct, st]])


def camera_pose(x):
    """(position, heading, tilt) of the camera of a drone in state x."""
    return x[PX:PZ + 1], x[YAW] + x[PAN], x[TILT]


def to_camera_frame(x, p_world):
    """Coordinates (xc, yc, zc) of a world point in the camera frame of a drone in state x."""
    pc, heading, tilt = camera_pose(x)
    right, down, forward = camera_axes(heading, tilt)
    r = p_world - pc
    return ca.vertcat(ca.dot(right, r), ca.dot(down, r), ca.dot(forward, r))


def desired_ray(screen, intrinsics):
    """Unit ray in the camera frame through the image point at ``screen`` (fractions of width, height)."""
    width, height, fx, fy, cx, cy = intrinsics
    u = screen[0] * width
    v = screen[1] * height
    ray = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
    return ray / np.linalg.norm(ray)


def intrinsics_of(camera: CameraSpec) -> Intrinsics:
    """(width, height, fx, fy, cx, cy) of a shot's ``[camera]`` table."""
    return (float(camera.width), float(camera.height), camera.fx, camera.fy, camera.cx, camera.cy)


def _make_projection() -> ca.Function:
    x = ca.SX.sym("x", NX)
    p = ca.SX.sym("p", 3)
    k = ca.SX.sym("k", 4)  # fx, fy, cx, cy
    c = to_camera_frame(x, p)
    u = k[0] * c[0] / c[2] + k[2]
    v = k[1] * c[1] / c[2] + k[3]
    return ca.Function("project", [x, p, k], [u, v, c[2]], ["x", "p", "k"], ["u", "v", "depth"])


PROJECT = _make_projection()


def _ratio(a: float, b: float) -> float:
    """a / b in IEEE arithmetic (as the symbolic projection's): +-inf or NaN at b = 0, never an exception."""
    if b != 0.0:
        return a / b
    return math.copysign(math.inf, a) * math.copysign(1.0, b) if a != 0.0 else math.nan


def project(x: np.ndarray, p_world: np.ndarray | Sequence[float], intrinsics: Intrinsics) -> tuple[float, float, float]:
    """Pixel (u, v) and depth (m, > 0 in front) of world point p_world seen by a drone in state x (the numbers of
    :data:`PROJECT`, the projection the planner's problem is built from, in floats)."""
    _, _, fx, fy, cx, cy = intrinsics
    heading, tilt = float(x[YAW]) + float(x[PAN]), float(x[TILT])
    ch, sh = math.cos(heading), math.sin(heading)
    ct, st = math.cos(tilt), math.sin(tilt)
    rx, ry, rz = float(p_world[0]) - float(x[PX]), float(p_world[1]) - float(x[PX + 1]), float(p_world[2]) - float(x[PZ])
    xc = sh * rx - ch * ry
    yc = st * ch * rx + st * sh * ry - ct * rz
    zc = ct * ch * rx + ct * sh * ry + st * rz
    return fx * _ratio(xc, zc) + cx, fy * _ratio(yc, zc) + cy, zc


def pixel_error(x: np.ndarray, p_world: np.ndarray | Sequence[float], screen: Sequence[float], intrinsics: Intrinsics) -> float:
    """Pixel distance between where p_world appears and where it should (screen fractions).

    Behind the camera it is the image diagonal, and it never exceeds the diagonal (a subject
    almost beside the camera projects to huge pixel values that would swamp an average).
    """
    width, height = intrinsics[0], intrinsics[1]
    diagonal = float(np.hypot(width, height))
    u, v, depth = project(x, p_world, intrinsics)
    if not depth > 1e-6:
        return diagonal
    return min(diagonal, float(np.hypot(u - screen[0] * width, v - screen[1] * height)))


def sphere_in_frustum(x: np.ndarray, center: ArrayLike, radius_m: float, intrinsics: Intrinsics) -> bool:
    """Whether a sphere reaches into the image frustum in front of the camera of a drone in state x."""
    width, height, fx, fy, cx, cy = intrinsics
    c = np.asarray(to_camera_frame(x, np.asarray(center, dtype=float))).reshape(3)
    # the four side planes of the frustum, normals pointing inwards (camera frame)
    normals = [
        np.array([fx, 0.0, cx]),            # left plane: xc*fx + cx*zc >= 0  (u >= 0)
        np.array([-fx, 0.0, width - cx]),   # right plane: u <= width
        np.array([0.0, fy, cy]),            # top plane: v >= 0
        np.array([0.0, -fy, height - cy]),  # bottom plane: v <= height
    ]
    if c[2] + radius_m <= 0.0:
        return False
    for n in normals:
        if float(n @ c) / float(np.linalg.norm(n)) < -radius_m:
            return False
    return True


def half_fov_tans(intrinsics: Intrinsics) -> tuple[float, float]:
    """Tangents of the half fields of view (horizontal, vertical), on the wider side of the principal point."""
    width, height, fx, fy, cx, cy = intrinsics
    return max(cx, width - cx) / fx, max(cy, height - cy) / fy


def in_pyramid(cam_pos: ArrayLike, heading: float, tilt: float, centers: ArrayLike, radius_m: float, tan_x: float, tan_y: float,
               margin: float = 0.0, margin_m: float = 0.0) -> np.ndarray:
    """Which spheres reach into a camera's image pyramid (NumPy; cam_pos or centers may be arrays of points).

    The pyramid of half-angle tangents ``tan_x``, ``tan_y`` (see :func:`half_fov_tans`), widened by
    the fraction ``margin`` and ``margin_m`` metres, as the planner's visibility term sees it.
    """
    right, down, forward = axes_matrix(heading, tilt).T
    r = np.atleast_2d(np.asarray(centers, dtype=float) - np.asarray(cam_pos, dtype=float))
    xc, yc, zc = r @ right, r @ down, r @ forward
    hx = (1 + margin) * tan_x * zc + radius_m * np.sqrt(1 + tan_x * tan_x) + margin_m
    hy = (1 + margin) * tan_y * zc + radius_m * np.sqrt(1 + tan_y * tan_y) + margin_m
    return (np.abs(xc) < hx) & (np.abs(yc) < hy) & (zc > -radius_m)


def all_in_pyramid(cam_pos: np.ndarray, heading: float, tilt: float, centers: np.ndarray, radius_m: float, tan_x: float,
                   tan_y: float) -> bool:
    """``in_pyramid(...).all()`` (no margins; float arrays), each test over all the spheres in turn and the next only
    while every sphere passed it: the same numbers per sphere (the margins' zeros left out change no comparison), a
    fraction of the work where one is out of the picture."""
    r = centers - cam_pos
    if r.ndim == 1:
        r = r[None]
    ch, sh, ct, st = math.cos(heading), math.sin(heading), math.cos(tilt), math.sin(tilt)
    zc = r @ np.array([ct * ch, ct * sh, st])
    if not (zc > -radius_m).all():
        return False
    hx = tan_x * zc + radius_m * math.sqrt(1 + tan_x * tan_x)
    if not (np.abs(r @ np.array([sh, -ch, 0.0])) < hx).all():
        return False
    hy = tan_y * zc + radius_m * math.sqrt(1 + tan_y * tan_y)
    return bool((np.abs(r @ np.array([st * ch, st * sh, -ct])) < hy).all())
