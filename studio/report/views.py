"""What each camera saw: views rendered from the true drone and gimbal states, a contact sheet, and the report's visual part.

Every view is ray-cast through the pinhole model of :mod:`vehicle.camera`: the camera's
axes come from ``axes_matrix`` (``camera_axes`` in floats, via ``camera_pose``), each pixel's ray is
``xc * right + yc * down + forward`` with ``(xc, yc) = ((u - cx) / fx, (v - cy) / fy)`` at the
pixel's centre, and the marks (each framed subject's centre, the framing target's crosshair)
are placed at the pixels that ``camera.project`` gives, the very function the metrics use, so
a subject sits in the picture exactly where the framing error was measured. The scene: a 1 m
checkered floor at z = 0 under a sky, actors and obstacles as shaded ellipsoids, the other
drones as spheres of their radius; a label with the drone, the time and each framed subject's
pixel error (``camera.pixel_error``).

Views are rendered at a reduced size (default 428 px wide for the Bebop 2's 856 x 480, i.e.
428 x 240) with the intrinsics scaled accordingly; marks are placed at ``floor(u * sx)``,
``floor(v * sy)``. Frame k of a shot shows sample k + 1 (the state reached at the end of tick
k) with the framing setpoints in force during tick k: the same pairing as the metrics.
"""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from agent.records import ShotLog
from studio.measure.cut import CutEntry, on_air
from studio.measure.metrics import subject_positions
from studio.recording.foxglove_scene import ACTOR_COLORS, DRONE_COLORS, OBSTACLE_COLOR
from studio.report.html_report import write_index
from vehicle.camera import axes_matrix, camera_pose, intrinsics_of, pixel_error, project
from vehicle.model import PX, PZ

__all__ = [
    "CameraRenderer",
    "CameraView",
    "Ellipsoid",
    "MARKER_COLOR",
    "TARGET_COLOR",
    "contact_sheet",
    "render_shot",
    "render_view",
    "write_visual_report",
]

MARKER_COLOR = (255, 0, 255)   # a framed subject's projected centre (nothing else in a view is this colour)
TARGET_COLOR = (255, 255, 0)   # the framing target's crosshair
DEFAULT_WIDTH_PX = 428
_CROSS_GAP, _CROSS_ARM = 4, 10
_LIGHT = np.array([0.35, 0.25, 0.9]) / np.linalg.norm([0.35, 0.25, 0.9])
_SKY_HORIZON = np.array([196.0, 210.0, 222.0])
_SKY_ZENITH = np.array([92.0, 140.0, 200.0])
_FLOOR = (np.array([104.0, 116.0, 98.0]), np.array([132.0, 143.0, 121.0]))
_FOG_M = 45.0
_CORNERS = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], dtype=float)


@dataclass
class Ellipsoid:
    """An axis-aligned ellipsoid to draw: centre and semi-axes (m), colour (RGB 0-255)."""

    center: np.ndarray
    radii: np.ndarray
    color: tuple[int, int, int]
    label: str | None = None


@dataclass
class CameraView:
    """One rendered view and the numbers behind it (pixels in the full-resolution image of the shot's camera)."""

    drone: str
    tick: int                       # frame k: tick k, showing sample k + 1
    t_s: float
    image: np.ndarray               # (H, W, 3) uint8 at the reduced size
    scale: tuple[float, float]      # (sx, sy): reduced pixel = floor(full pixel * s)
    subjects: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # framed subject -> camera.project (u, v, depth)
    targets: dict[str, tuple[float, float]] = field(default_factory=dict)          # framed subject -> desired pixel (u, v)
    errors_px: dict[str, float] = field(default_factory=dict)                      # framed subject -> camera.pixel_error

    def marker_pixel(self, subject: str) -> tuple[int, int] | None:
        """(column, row) of the subject's mark in ``image``, None when it is behind the camera or off the picture."""
        u, v, depth = self.subjects[subject]
        return _to_small(u, v, depth, self.scale, self.image.shape)

    def target_pixel(self, subject: str) -> tuple[int, int] | None:
        u, v = self.targets[subject]
        return _to_small(u, v, 1.0, self.scale, self.image.shape)


def _to_small(u: float, v: float, depth: float, scale: tuple[float, float], shape: tuple[int, ...]) -> tuple[int, int] | None:
    if not (depth > 1e-6 and math.isfinite(u) and math.isfinite(v)):
        return None
    j, i = math.floor(u * scale[0]), math.floor(v * scale[1])
    if 0 <= j < shape[1] and 0 <= i < shape[0]:
        return j, i
    return None


def _even(n: float) -> int:
    return max(2, int(round(n / 2.0)) * 2)


class CameraRenderer:
    """Ray-casts views of one camera model at a reduced size (numpy for the scene, PIL for the marks)."""

    def __init__(self, intrinsics: Sequence[float], width_px: int = DEFAULT_WIDTH_PX) -> None:
        self.intrinsics = tuple(float(v) for v in intrinsics)
        width, height, fx, fy, cx, cy = self.intrinsics
        self.width = _even(width_px)
        self.height = _even(height * self.width / width)
        self.sx, self.sy = self.width / width, self.height / height
        # camera-frame ray of each pixel centre, in the full-resolution pinhole model
        self._xc = (((np.arange(self.width) + 0.5) / self.sx - cx) / fx).astype(np.float64)
        self._yc = (((np.arange(self.height) + 0.5) / self.sy - cy) / fy).astype(np.float64)
        self.font = ImageFont.load_default(11)

    # -- geometry
    @staticmethod
    def axes(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position, right, down, forward) of the camera of a drone in state x, ``camera.axes_matrix``."""
        p, heading, tilt = camera_pose(np.asarray(x, dtype=float))
        r = axes_matrix(float(heading), float(tilt))
        return np.asarray(p, dtype=float).reshape(3), r[:, 0].copy(), r[:, 1].copy(), r[:, 2].copy()

    def project_many(self, x: np.ndarray, points: np.ndarray, axes: tuple[np.ndarray, ...] | None = None) -> np.ndarray:
        """(n, 3) full-resolution (u, v, depth) of world points (n, 3): ``camera.project``, vectorised for the renderer."""
        _, _, fx, fy, cx, cy = self.intrinsics
        p, right, down, forward = axes if axes is not None else self.axes(x)
        r = np.asarray(points, dtype=float).reshape(-1, 3) - p
        xc, yc, zc = r @ right, r @ down, r @ forward   # as camera.to_camera_frame
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.stack([fx * xc / zc + cx, fy * yc / zc + cy, zc], axis=1)

    # -- the picture
    def render(self, x: np.ndarray, bodies: Sequence[Ellipsoid]) -> tuple[np.ndarray, np.ndarray]:
        """(image (H, W, 3) uint8, depth along the optical axis (H, W)) of the scene seen by a drone in state x."""
        axes = self.axes(x)
        p, right, down, forward = axes
        f32 = np.float32
        xc, yc = self._xc.astype(f32)[None, :], self._yc.astype(f32)[:, None]
        # world direction of each pixel's ray, scaled so that its optical-axis component (zc) is 1
        d = [yc * f32(down[k]) + (xc * f32(right[k]) + f32(forward[k])) for k in range(3)]
        sky_mix = np.clip(d[2] * f32(2.5), 0.0, 1.0)
        # colour planes (3 x (H, W)): per-channel 2-D arithmetic is several times faster than (H, W, 3) broadcasting
        img = [f32(_SKY_HORIZON[c]) + sky_mix * f32(_SKY_ZENITH[c] - _SKY_HORIZON[c]) for c in range(3)]
        depth = np.full((self.height, self.width), np.inf, dtype=f32)
        ground = d[2] < -1e-7
        rows = np.flatnonzero(ground.any(axis=1))
        if p[2] > 0 and rows.size:
            r0, r1 = int(rows[0]), int(rows[-1]) + 1   # the floor lies in these rows only
            g = ground[r0:r1]
            dz = np.where(g, d[2][r0:r1], f32(-1.0))
            t = f32(-p[2]) / dz                           # depth of the floor along each ray
            gx = f32(p[0]) + t * d[0][r0:r1]
            gy = f32(p[1]) + t * d[1][r0:r1]
            checker = ((np.floor(gx) + np.floor(gy)).astype(np.int32) & 1).astype(f32)
            fog = np.exp(np.maximum(t, f32(0.0)) * f32(-1.0 / _FOG_M))
            fog_checker = fog * checker
            for c in range(3):
                floor = f32(_SKY_HORIZON[c]) + fog * f32(_FLOOR[0][c] - _SKY_HORIZON[c]) \
                    + fog_checker * f32(_FLOOR[1][c] - _FLOOR[0][c])
                np.copyto(img[c][r0:r1], floor, where=g)
            np.copyto(depth[r0:r1], t, where=g)
        for body in bodies:
            self._ellipsoid(img, depth, d, body, x, axes)
        return np.stack([np.clip(c, 0.0, 255.0).astype(np.uint8) for c in img], axis=-1), depth

    def _ellipsoid(self, img: list[np.ndarray], depth: np.ndarray, d: list[np.ndarray], body: Ellipsoid,
                   x: np.ndarray, axes: tuple[np.ndarray, ...]) -> None:
        """Ray-cast one ellipsoid into img/depth (within the bounding box of its projected bounding box)."""
        p = axes[0]
        c, a = np.asarray(body.center, dtype=float), np.asarray(body.radii, dtype=float)
        if not (np.all(np.isfinite(c)) and np.all(a > 0)):
            return
        q = (p - c) / a
        cq = float(q @ q) - 1.0
        if cq <= 0:  # the camera is inside it
            return
        uvz = self.project_many(x, c + a * _CORNERS, axes)
        if np.all(uvz[:, 2] <= 0):
            return
        if np.all(uvz[:, 2] > 0.05):
            j0 = max(int(math.floor(np.min(uvz[:, 0]) * self.sx)) - 1, 0)
            j1 = min(int(math.ceil(np.max(uvz[:, 0]) * self.sx)) + 2, self.width)
            i0 = max(int(math.floor(np.min(uvz[:, 1]) * self.sy)) - 1, 0)
            i1 = min(int(math.ceil(np.max(uvz[:, 1]) * self.sy)) + 2, self.height)
        else:
            i0, i1, j0, j1 = 0, self.height, 0, self.width
        if i0 >= i1 or j0 >= j1:
            return
        f32 = np.float32
        dx, dy, dz = (dk[i0:i1, j0:j1] * f32(1.0 / ak) for dk, ak in zip(d, a))
        qa = dx * dx + dy * dy + dz * dz
        qb = f32(2.0) * (f32(q[0]) * dx + f32(q[1]) * dy + f32(q[2]) * dz)
        disc = qb * qb - f32(4.0 * cq) * qa
        hit = disc >= 0
        if not np.any(hit):
            return
        t = (-qb - np.sqrt(np.where(hit, disc, f32(0.0)))) / (f32(2.0) * qa)
        zb = depth[i0:i1, j0:j1]
        hit &= (t > 0.02) & (t < zb)
        if not np.any(hit):
            return
        # outward normal at the hit, in the ellipsoid's scaled frame: (q + t d) / a
        nx, ny, nz = ((f32(q[k]) + t * dk) * f32(1.0 / a[k]) for k, dk in enumerate((dx, dy, dz)))
        nn = np.sqrt(nx * nx + ny * ny + nz * nz) + f32(1e-12)
        lam = np.clip((nx * f32(_LIGHT[0]) + ny * f32(_LIGHT[1]) + nz * f32(_LIGHT[2])) / nn, 0.0, 1.0)
        shade = f32(0.38) + f32(0.62) * lam
        for plane, value in zip(img, body.color):
            np.copyto(plane[i0:i1, j0:j1], shade * f32(value), where=hit)
        np.copyto(zb, t, where=hit)

    def to_small(self, u: float, v: float, depth: float = 1.0) -> tuple[int, int] | None:
        return _to_small(u, v, depth, (self.sx, self.sy), (self.height, self.width))

    def draw_marks(self, image: Image.Image, view: CameraView,
                   labels: Sequence[tuple[str, np.ndarray, tuple[int, int, int]]], x: np.ndarray) -> None:
        """The label box, other drones' names, crosshairs at the targets and (on top) the subjects' centres."""
        draw = ImageDraw.Draw(image)
        lines = [f"{view.drone}  t {view.t_s:6.2f} s"]
        lines += [f"{name}: {err:6.1f} px" for name, err in view.errors_px.items()]
        text = "\n".join(lines)
        box = draw.multiline_textbbox((5, 4), text, font=self.font, spacing=2)
        draw.rectangle([box[0] - 3, box[1] - 2, box[2] + 3, box[3] + 2], fill=(24, 24, 28))
        draw.multiline_text((5, 4), text, fill=(240, 240, 240), font=self.font, spacing=2)
        for text, center, color in labels:
            u, v, depth = self.project_many(x, np.asarray(center, dtype=float)[None, :])[0]
            px = self.to_small(u, v, depth)
            if px is not None:
                draw.text((px[0] + 6, px[1] - 14), text, fill=color, font=self.font)
        for u, v in view.targets.values():   # crosshairs, with a gap so that the subject's dot stays visible
            px = self.to_small(u, v)
            if px is None:
                continue
            j, i = px
            for sgn in (-1, 1):
                draw.line([(j + sgn * _CROSS_GAP, i), (j + sgn * _CROSS_ARM, i)], fill=TARGET_COLOR, width=1)
                draw.line([(j, i + sgn * _CROSS_GAP), (j, i + sgn * _CROSS_ARM)], fill=TARGET_COLOR, width=1)
        for u, v, depth in view.subjects.values():   # last: nothing covers where the subject is
            px = self.to_small(u, v, depth)
            if px is not None:
                j, i = px
                draw.ellipse([j - 2, i - 2, j + 2, i + 2], fill=MARKER_COLOR)


def _framed(setpoints: Sequence[Any]) -> list[Any]:
    return [sp for sp in setpoints if sp.weight > 0]


def render_view(renderer: CameraRenderer, drone: str, tick: int, t_s: float, x: np.ndarray, bodies: Sequence[Ellipsoid],
                framed: Sequence[tuple[str, np.ndarray, tuple[float, float]]],
                labelled: Sequence[Ellipsoid] = ()) -> CameraView:
    """One camera's view: the drone in state x sees `bodies`; `framed` are (subject, its position, desired screen fractions).

    The report's frames and the director's live views are both drawn here. `labelled`: bodies
    whose label is written beside them (the other drones).
    """
    intr = renderer.intrinsics
    width, height = intr[0], intr[1]
    view = CameraView(drone, tick, float(t_s), np.zeros((0, 0, 3), np.uint8), (renderer.sx, renderer.sy))
    for subject, ps, screen in framed:
        view.subjects[subject] = project(x, ps, intr)
        view.targets[subject] = (screen[0] * width, screen[1] * height)
        view.errors_px[subject] = pixel_error(x, ps, screen, intr)
    ok = bool(np.all(np.isfinite(x)))
    img = renderer.render(x, bodies)[0] if ok else np.zeros((renderer.height, renderer.width, 3), np.uint8)
    pil = Image.fromarray(img)
    labels = [(b.label, b.center, b.color) for b in labelled if b.label] if ok else []
    renderer.draw_marks(pil, view, labels, x)
    view.image = np.asarray(pil)
    return view


def render_shot(shot: Any, log: ShotLog, *, width_px: int = DEFAULT_WIDTH_PX,
                ticks: Sequence[int] | None = None) -> Iterator[tuple[int, list[CameraView]]]:
    """(k, one CameraView per drone) for every tick k (or the given ones), in drone order.

    Frame k shows sample k + 1 of every drone and actor, framed with the setpoints of tick k.
    """
    intr = intrinsics_of(shot.camera)
    renderer = CameraRenderer(intr, width_px)
    subjects = subject_positions(shot, log)
    names = [s.name for s in shot.subjects] + [n for n in subjects if n not in {s.name for s in shot.subjects}]
    radii = {s.name: np.asarray(s.radii, dtype=float) for s in shot.subjects}
    actor_color = {n: ACTOR_COLORS[k % len(ACTOR_COLORS)] for k, n in enumerate(names)}
    drone_color = {d.name: DRONE_COLORS[k % len(DRONE_COLORS)] for k, d in enumerate(log.drones)}
    obstacles = [Ellipsoid(np.asarray(o.center, dtype=float), np.asarray(o.radii, dtype=float), OBSTACLE_COLOR)
                 for o in shot.obstacles]
    n_ticks = min([len(d.framing) for d in log.drones] + [len(d.states) - 1 for d in log.drones]) if log.drones else 0
    for k in (range(n_ticks) if ticks is None else ticks):
        i = k + 1
        t = log.times[i] if i < len(log.times) else i * log.dt_s
        actors = []
        for n in names:
            path = subjects.get(n)
            if path is not None and i < len(path):
                actors.append(Ellipsoid(np.asarray(path[i], dtype=float), radii.get(n, np.array([0.8, 0.8, 1.2])),
                                        actor_color[n], n))
        views = []
        for d in log.drones:
            x = np.asarray(d.states[i], dtype=float)
            others = [Ellipsoid(np.asarray(e.states[i], dtype=float)[PX:PZ + 1], np.full(3, e.radius_m),
                                drone_color[e.name], e.name) for e in log.drones if e is not d and i < len(e.states)]
            framed = []
            for sp in _framed(d.framing[k]):
                path = subjects.get(sp.subject)
                if path is not None and i < len(path):
                    framed.append((sp.subject, np.asarray(path[i], dtype=float), tuple(sp.screen)))
            views.append(render_view(renderer, d.name, k, float(t), x, actors + others + obstacles, framed,
                                     labelled=others))
        yield k, views


def contact_sheet(rows: Sequence[Sequence[np.ndarray]], gap_px: int = 4) -> np.ndarray:
    """One image from rows of equally sized frames (one row per camera), on a dark background."""
    h, w = rows[0][0].shape[:2]
    n_cols = max(len(r) for r in rows)
    sheet = np.full((len(rows) * h + (len(rows) + 1) * gap_px, n_cols * w + (n_cols + 1) * gap_px, 3), 20, np.uint8)
    for r, frames in enumerate(rows):
        for c, frame in enumerate(frames):
            y, x = gap_px + r * (h + gap_px), gap_px + c * (w + gap_px)
            sheet[y:y + h, x:x + w] = frame
    return sheet


def _sheet_ticks(n_ticks: int, columns: int) -> list[int]:
    if n_ticks <= 0:
        return []
    if n_ticks <= columns:
        return list(range(n_ticks))
    return sorted({int(round(v)) for v in np.linspace(0, n_ticks - 1, columns)})


def program_sheet_ticks(air: Sequence[str | None], columns: int = 6) -> list[int]:
    """The ticks of a program's contact sheet: the first of each shot on air (at most ``2 * columns``), filled up
    to ``columns`` with evenly spaced ones."""
    n = len(air)
    cuts = [k for k in range(n) if k == 0 or air[k] != air[k - 1]][:2 * columns]
    ticks = set(cuts)
    for k in _sheet_ticks(n, columns):
        if len(ticks) >= max(columns, len(cuts)):
            break
        ticks.add(k)
    return sorted(ticks)


def write_visual_report(shot: Any, log: ShotLog, metrics: dict[str, Any] | None, out_dir: str | os.PathLike, *,
                        width_px: int = DEFAULT_WIDTH_PX, sheet_columns: int = 6,
                        progress: Callable[[int, int], None] | None = None) -> list[pathlib.Path]:
    """The report's camera views: ``contact_sheet.png``, ``program_sheet.png`` (the program at each cut and at
    evenly spaced moments, rows of `sheet_columns`), ``cameras.mp4`` (every camera side by side), ``program.mp4``
    (the cut: the camera on air at each moment, from metrics' ``"cut"``) and ``index.html``.

    One pass over the shot renders every camera once per tick; the videos get one frame per
    tick at ``1 / dt`` frames per second, the contact sheet a row per camera of `sheet_columns`
    evenly spaced ticks. ``index.html`` ties in metrics.json's figures (`metrics`, or the file in
    `out_dir`) and the pictures already in `out_dir`. Returns the paths written, in that order.
    """
    from studio.report.video import CutWriter  # imageio and its ffmpeg: start-up time, only when videos are written

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = [d.name for d in log.drones]
    n_ticks = min([len(d.framing) for d in log.drones] + [len(d.states) - 1 for d in log.drones]) if log.drones else 0
    chosen = set(_sheet_ticks(n_ticks, sheet_columns))
    sheet_rows: dict[str, list[np.ndarray]] = {n: [] for n in names}
    written: list[pathlib.Path] = []
    video_path, program_path = out / "cameras.mp4", out / "program.mp4"
    cut = [CutEntry(float(e["t"]), str(e["camera"]), str(e.get("reason", ""))) for e in (metrics or {}).get("cut") or []]
    air = on_air(cut, n_ticks, float(log.dt_s)) if cut else [None] * n_ticks
    shown_at = [a if a in names else (names[0] if names else None) for a in air]
    program_ticks = set(program_sheet_ticks(shown_at, sheet_columns))
    program_frames: list[np.ndarray] = []
    if n_ticks > 0:
        with CutWriter(video_path, fps=1.0 / float(log.dt_s)) as split, \
                CutWriter(program_path, fps=1.0 / float(log.dt_s)) as program:
            for k, views in render_shot(shot, log, width_px=width_px):
                frames = [v.image for v in views]
                split.append(frames)
                shown = shown_at[k]
                program.append([frames[names.index(shown)]])
                if k in program_ticks:
                    program_frames.append(frames[names.index(shown)])
                if k in chosen:
                    for v in views:
                        sheet_rows[v.drone].append(v.image)
                if progress is not None:
                    progress(k + 1, n_ticks)
        sheet_path = out / "contact_sheet.png"
        Image.fromarray(contact_sheet([sheet_rows[n] for n in names])).save(sheet_path, optimize=False)
        program_sheet_path = out / "program_sheet.png"
        rows = [program_frames[i:i + sheet_columns] for i in range(0, len(program_frames), sheet_columns)]
        if len(rows) > 1 and len(rows[-1]) < sheet_columns:   # a short last row, padded dark
            rows[-1] = rows[-1] + [np.full_like(rows[-1][0], 24)] * (sheet_columns - len(rows[-1]))
        Image.fromarray(contact_sheet(rows)).save(program_sheet_path, optimize=False)
        written += [sheet_path, program_sheet_path, video_path, program_path]
    written.append(write_index(out, metrics, shot_name=getattr(shot, "name", log.shot_name)))
    return written
