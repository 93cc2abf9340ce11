"""The real-time cut: every camera's view side by side, one video frame per tick at the shot's rate, as H.264 MP4.

Written through imageio's ffmpeg plugin (the ffmpeg binary ships with imageio-ffmpeg):
libx264, yuv420p (plays in every browser), ``-preset veryfast``. Frames are tiled in a grid of
at most four columns with a thin dark gutter; sizes are kept even, as yuv420p needs.
"""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Sequence
from typing import Any

import imageio.v2 as imageio
import numpy as np

__all__ = ["CutWriter", "tile", "video_info"]

_GUTTER_PX = 2
_MAX_COLUMNS = 4


def tile(frames: Sequence[np.ndarray], columns: int | None = None, gutter_px: int = _GUTTER_PX) -> np.ndarray:
    """One (H, W, 3) uint8 image of equally sized frames in a grid (row-major), dimensions rounded up to even."""
    if not frames:
        raise ValueError("tile: no frames")
    h, w = frames[0].shape[:2]
    n = len(frames)
    cols = min(n, columns or _MAX_COLUMNS)
    rows = math.ceil(n / cols)
    height = rows * h + (rows - 1) * gutter_px
    width = cols * w + (cols - 1) * gutter_px
    out = np.full((height + height % 2, width + width % 2, 3), 16, np.uint8)
    for k, frame in enumerate(frames):
        r, c = divmod(k, cols)
        y, x = r * (h + gutter_px), c * (w + gutter_px)
        out[y:y + h, x:x + w] = frame[:, :, :3]
    return out


class CutWriter:
    """``with CutWriter(path, fps) as cut: cut.append([view_cam1, view_cam2])`` writes one video frame per call."""

    def __init__(self, path: str | os.PathLike, fps: float, *, quality: float = 6.0, preset: str = "veryfast") -> None:
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        self.path = pathlib.Path(path)
        self.fps = float(fps)
        self.frames = 0
        self._writer = imageio.get_writer(
            self.path, format="FFMPEG", mode="I", fps=self.fps, codec="libx264", quality=quality,
            pixelformat="yuv420p", macro_block_size=2, output_params=["-preset", preset],
            ffmpeg_log_level="error",
        )

    def append(self, views: Sequence[np.ndarray]) -> None:
        self._writer.append_data(tile(views))
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> CutWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def video_info(path: str | os.PathLike) -> dict[str, Any]:
    """``{"frames", "fps", "size": (w, h), "duration_s"}`` of a video, decoding it to count frames exactly."""
    reader = imageio.get_reader(pathlib.Path(path), format="FFMPEG")
    try:
        meta = reader.get_meta_data()
        frames = reader.count_frames()
    finally:
        reader.close()
    return {"frames": int(frames), "fps": float(meta.get("fps", 0.0)), "size": tuple(meta.get("size", (0, 0))),
            "duration_s": float(meta.get("duration", 0.0))}


def video_frames(path: str | os.PathLike) -> list[np.ndarray]:
    """Every frame of a video, decoded (RGB arrays), the reader closed after."""
    reader = imageio.get_reader(pathlib.Path(path), format="FFMPEG")
    try:
        return [np.asarray(reader.get_data(i)) for i in range(reader.count_frames())]
    finally:
        reader.close()
