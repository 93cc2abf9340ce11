"""The report's pictures: top and side views of the flight, framing error over time, solve-time histogram.

Drawn with matplotlib's object-oriented API on the Agg canvas (no pyplot, no windows, no global
figure state), from the true states of a :class:`~agent.records.ShotLog`.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse

from agent.records import ShotLog
from studio.measure.metrics import framing_errors, subject_positions
from vehicle.camera import intrinsics_of
from vehicle.model import PX, PZ
from vehicle.rail import Rail

__all__ = ["write_pictures", "write_top_view"]

_DPI = 110


def _new_figure(size=(7.0, 5.0)) -> Figure:
    fig = Figure(figsize=size, dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: pathlib.Path) -> pathlib.Path:
    fig.savefig(path, dpi=_DPI)
    fig.clear()
    return path


def _legend(ax) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, fontsize="small", loc="best")


def _view(shot, log: ShotLog, out: pathlib.Path, axes: tuple[int, int], title: str) -> pathlib.Path:
    """One projection of the scene; axes = (0, 1) for x-y, (0, 2) for x-z."""
    a, b = axes
    names = "xyz"
    fig = _new_figure()
    ax = fig.add_subplot(1, 1, 1)
    colors = [f"C{k % 10}" for k in range(len(log.drones))]

    for d, color in zip(log.drones, colors):
        pts = np.asarray([np.asarray(x, dtype=float)[PX:PZ + 1] for x in d.states]).reshape(-1, 3)
        for k, rail_pts in enumerate(d.rails):
            try:
                smooth = Rail(rail_pts, closed=d.rail_closed(k)).sample(200)
            except ValueError:
                continue
            ax.plot(smooth[:, a], smooth[:, b], "--", color=color, linewidth=1.0, alpha=0.7,
                    label=f"{d.name} rail" if k == 0 else None)
        if len(pts):
            ax.plot(pts[:, a], pts[:, b], "-", color=color, linewidth=1.6, label=f"{d.name} flown")
            ax.plot(pts[0, a], pts[0, b], "o", color=color, markersize=6, markeredgecolor="k",
                    label=f"{d.name} start")

    subjects = subject_positions(shot, log)
    radii = {s.name: np.asarray(s.radii, dtype=float) for s in (getattr(shot, "subjects", []) or [])}
    for k, (name, path) in enumerate(subjects.items()):
        if not path:
            continue
        pts = np.asarray(path, dtype=float).reshape(-1, 3)
        ax.plot(pts[:, a], pts[:, b], ":", color="0.3", linewidth=1.2, label=f"subject {name} path" if k == 0 else None)
        r = radii.get(name)
        if r is not None:
            ax.add_patch(Ellipse((pts[-1, a], pts[-1, b]), 2 * r[a], 2 * r[b], facecolor="tab:orange", alpha=0.35,
                                 edgecolor="tab:orange", label="subject (final)" if k == 0 else None))
        ax.annotate(name, (pts[-1, a], pts[-1, b]), fontsize="small", ha="center", va="center")

    for k, ob in enumerate(getattr(shot, "obstacles", []) or []):
        c, r = np.asarray(ob.center, dtype=float), np.asarray(ob.radii, dtype=float)
        ax.add_patch(Ellipse((c[a], c[b]), 2 * r[a], 2 * r[b], facecolor="0.5", alpha=0.4, edgecolor="k",
                             label="obstacle" if k == 0 else None))

    ax.set_xlabel(f"{names[a]} [m]")
    ax.set_ylabel(f"{names[b]} [m]")
    ax.set_title(f"{log.shot_name}: {title}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.grid(True, alpha=0.3)
    _legend(ax)
    fig.tight_layout()
    return _save(fig, out)


def _framing(shot, log: ShotLog, out: pathlib.Path) -> pathlib.Path:
    fig = _new_figure()
    ax = fig.add_subplot(1, 1, 1)
    intr = intrinsics_of(shot.camera)
    subjects = subject_positions(shot, log)
    for k, d in enumerate(log.drones):
        per_tick = framing_errors(d, subjects, intr)
        t, e = [], []
        for i, errs in enumerate(per_tick, start=1):
            if errs:
                t.append(log.times[i] if i < len(log.times) else i * log.dt_s)
                e.append(float(np.mean(errs)))
        if t:
            ax.plot(t, e, color=f"C{k % 10}", linewidth=1.3, label=d.name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("framing error [px] (mean over framed subjects)")
    ax.set_title(f"{log.shot_name}: framing error")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    _legend(ax)
    fig.tight_layout()
    return _save(fig, out)


def _solve_times(log: ShotLog, out: pathlib.Path) -> pathlib.Path:
    fig = _new_figure()
    ax = fig.add_subplot(1, 1, 1)
    data = {d.name: np.asarray([s for s in d.solve_ms if np.isfinite(s)], dtype=float) for d in log.drones}
    everything = np.concatenate([v for v in data.values()]) if data else np.zeros(0)
    if everything.size:
        lo, hi = float(everything.min()), float(everything.max())
        if hi - lo < 1e-9:
            lo, hi = lo - 0.5, hi + 0.5
        bins = np.linspace(lo, hi, 31)
        for k, (name, v) in enumerate(data.items()):
            if v.size:
                ax.hist(v, bins=bins, histtype="step", linewidth=1.5, color=f"C{k % 10}", label=name)
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no solves recorded", transform=ax.transAxes, ha="center", va="center")
    ax.set_xlabel("solve time [ms]")
    ax.set_ylabel("ticks")
    ax.set_title(f"{log.shot_name}: MPCC solve times")
    ax.grid(True, alpha=0.3)
    _legend(ax)
    fig.tight_layout()
    return _save(fig, out)


def write_top_view(shot, log: ShotLog, path: str | os.PathLike) -> pathlib.Path:
    """Only the top view (x-y), to ``path``."""
    return _view(shot, log, pathlib.Path(path), (0, 1), "top view (x-y)")


def write_pictures(shot, log: ShotLog, out_dir: str | os.PathLike) -> list[pathlib.Path]:
    """Write top.png, side.png, framing.png and solve_times.png into out_dir; returns their paths."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [
        _view(shot, log, out / "top.png", (0, 1), "top view (x-y)"),
        _view(shot, log, out / "side.png", (0, 2), "side view (x-z)"),
        _framing(shot, log, out / "framing.png"),
        _solve_times(log, out / "solve_times.png"),
    ]
