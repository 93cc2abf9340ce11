"""``index.html``: one page tying a report folder together (metrics table, plots, contact sheet, the real-time cut).

Plain, self-contained HTML (inline CSS, no scripts, relative links), so the folder can be
opened from disk, zipped or served as it is. It links only files that exist in the folder.
"""

from __future__ import annotations

import html
import json
import os
import pathlib
from typing import Any

__all__ = ["PICTURES", "write_index"]

PICTURES = (
    ("top.png", "Top view: flown trajectories, rails, actors and obstacles"),
    ("side.png", "Side view"),
    ("framing.png", "Framing error over time"),
    ("solve_times.png", "Solve times"),
    ("contact_sheet.png", "Contact sheet: each camera at evenly spaced moments (crosshair: framing target; "
                          "magenta dot: where the subject is)"),
)

_CSS = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; margin: 2rem auto; max-width: 1400px;
       padding: 0 1rem; color: #222; background: #fafafa; }
h1 { font-size: 1.5rem; margin-bottom: .2rem; } h2 { font-size: 1.15rem; margin-top: 2rem; }
.sub { color: #666; margin-top: 0; }
table { border-collapse: collapse; margin: .5rem 0 1rem; background: #fff; }
th, td { border: 1px solid #ddd; padding: .3rem .7rem; text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f0f0f0; } td:first-child, th:first-child { text-align: left; }
figure { margin: 1rem 0; } figcaption { color: #555; font-size: .9rem; }
img, video { max-width: 100%; border: 1px solid #ccc; background: #fff; }
.grid { display: grid; grid-template-columns: repeat(auto-fit, minmax(420px, 1fr)); gap: 1rem; }
"""


def _fmt(value: Any, unit: str = "", digits: int = 2) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value}{unit}"
    if isinstance(value, float):
        return f"{value:.{digits}f}{unit}"
    return html.escape(str(value))


def _table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _metrics_html(mx: dict[str, Any]) -> str:
    parts = []
    s = mx.get("safety", {})
    parts.append("<h2>Safety</h2>" + _table(["measure", "value"], [
        ["min subject clearance (&ge; 1 is outside)", _fmt(s.get("min_subject_clearance"))],
        ["min obstacle clearance", _fmt(s.get("min_obstacle_clearance"))],
        ["min drone separation", _fmt(s.get("min_drone_separation_m"), " m")],
        ["max collision slack", _fmt(s.get("slack_max"), digits=3)],
        ["input-bound violations", _fmt(s.get("input_bound_violations"))],
        ["first inputs the solver proposed beyond the limits (refused: a fallback flew)",
         _fmt(s.get("solver_out_of_bounds"))],
    ]))
    rows = []
    for name in mx.get("drones", []):
        fr = mx.get("framing", {}).get(name, {})
        ra = mx.get("rails", {}).get(name, {})
        rows.append([html.escape(name), _fmt(fr.get("rms_px"), " px"), _fmt(fr.get("p90_px"), " px"),
                     _fmt(ra.get("contour_rms_m"), " m", 3), _fmt(ra.get("contour_max_m"), " m", 3),
                     _fmt(ra.get("progress"))])
    parts.append("<h2>Cameras</h2>" + _table(
        ["drone", "framing rms", "framing p90", "rail contour rms", "rail contour max", "rail progress"], rows))
    vis = mx.get("visibility", {}).get("other_drone_in_view_fraction")
    t = mx.get("timing", {})
    timing_rows = []
    for key, label in (("solve_ms", "solve"), ("round_ms", "round")):
        v = t.get(key, {})
        timing_rows.append([label] + [_fmt(v.get(q), " ms") for q in ("median", "p90", "p99", "max")])
    parts.append("<h2>Timing and visibility</h2>" + _table(["", "median", "p90", "p99", "max"], timing_rows)
                 + _table(["measure", "value"], [
                     ["other drone in view", _fmt(None if vis is None else 100 * vis, " % of camera-ticks")],
                     ["missed deadlines", _fmt(t.get("missed_deadlines"))],
                     ["solver failures", _fmt(t.get("solver_failures"))],
                 ]))
    return "\n".join(parts)


def _cut_html(mx: dict[str, Any]) -> str:
    """The cut list: each shot on air, from when, and why; with the clean-picture shares."""
    rows = "".join(f"<tr><td>{_fmt(e.get('t'), ' s', 2)}</td><td>{html.escape(str(e.get('camera')))}</td>"
                   f"<td>{html.escape(str(e.get('reason', '')))}</td></tr>" for e in mx.get("cut") or [])
    share = mx.get("cut_clean_share")
    best = mx.get("best_single_camera_clean_share")
    sub = (f"<p class='sub'>a clean picture on air {_fmt(100 * share if share is not None else None, ' %', 0)} "
           f"of the shot; the best single camera's {_fmt(100 * best if best is not None else None, ' %', 0)}</p>")
    return f"<h2>The cut</h2>{sub}<table><tr><th>from</th><th>camera</th><th>why</th></tr>{rows}</table>"


def write_index(out_dir: str | os.PathLike, metrics: dict[str, Any] | None = None, *,
                shot_name: str | None = None) -> pathlib.Path:
    """Write ``out_dir/index.html`` from `metrics` (or ``out_dir/metrics.json``) and the pictures present; returns its path."""
    out = pathlib.Path(out_dir)
    if metrics is None and (out / "metrics.json").is_file():
        metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    mx = metrics or {}
    name = shot_name or mx.get("shot") or "skyrail shot"
    sub = []
    if mx:
        sub.append(f"{len(mx.get('drones', []))} drone(s): {', '.join(mx.get('drones', []))}; "
                   f"{mx.get('ticks', '?')} ticks of {_fmt((mx.get('dt') or 0) * 1e3, ' ms', 0)}")
    body = [f"<h1>{html.escape(str(name))}</h1>", f"<p class='sub'>{html.escape(' '.join(sub))}</p>"]
    if (out / "program.mp4").is_file():
        body.append("<h2>Program (the cut)</h2><figure><video src='program.mp4' controls loop muted playsinline "
                    "preload='metadata'></video><figcaption>The camera on air at each moment, as the cut chose it"
                    "</figcaption></figure>")
    if (out / "program_sheet.png").is_file():
        body.append("<figure><a href='program_sheet.png'><img src='program_sheet.png' alt='the program at each cut'>"
                    "</a><figcaption>The program at each cut and at evenly spaced moments (each picture's corner: "
                    "the camera on air and the time)</figcaption></figure>")
    if mx.get("cut"):
        body.append(_cut_html(mx))
    if (out / "cameras.mp4").is_file():
        body.append("<h2>Every camera</h2><figure><video src='cameras.mp4' controls loop muted playsinline "
                    "preload='metadata'></video><figcaption>Every camera side by side, one frame per tick at the "
                    "shot's rate, rendered from the true drone and gimbal states</figcaption></figure>")
    if mx:
        body.append(_metrics_html(mx))
    figures = [(f, cap) for f, cap in PICTURES if (out / f).is_file()]
    sheet = [fc for fc in figures if fc[0] == "contact_sheet.png"]
    plots = [fc for fc in figures if fc[0] != "contact_sheet.png"]
    for f, cap in sheet:
        body.append(f"<h2>Camera views</h2><figure><a href='{f}'><img src='{f}' alt='{html.escape(cap)}'></a>"
                    f"<figcaption>{html.escape(cap)}</figcaption></figure>")
    if plots:
        body.append("<h2>Plots</h2><div class='grid'>" + "".join(
            f"<figure><a href='{f}'><img src='{f}' alt='{html.escape(cap)}'></a><figcaption>{html.escape(cap)}"
            f"</figcaption></figure>" for f, cap in plots) + "</div>")
    links = [f"<a href='{f}'>{f}</a>" for f in ("metrics.json", "shot.mcap") if (out / f).is_file()]
    if links:
        body.append("<h2>Files</h2><p>" + " &middot; ".join(links)
                    + (" (open the MCAP in Foxglove for the 3D scene)" if (out / "shot.mcap").is_file() else "") + "</p>")
    page = ("<!doctype html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'><title>{html.escape(str(name))} "
            f"&middot; skyrail report</title><style>{_CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
    path = out / "index.html"
    path.write_text(page, encoding="utf-8")
    return path
