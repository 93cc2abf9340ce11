"""Run a shot and write its report: ``metrics.json`` (the contract) and the pictures; or write the report of a
recorded run (``skyrail report FILE.mcap --shot SHOT``)."""

from __future__ import annotations

import sys
from pathlib import Path

from agent.records import RunRecords, ShotLog
from agent.simulate import run_shot
from protocol.keys import ShotKeys
from protocol.messages import PlanMsg, decode
from protocol.progress import ProgressBar, compile_notice
from protocol.runtime import ExtKeys, RoundMsg, TraceMsg, decode_ext
from protocol.shell import EXIT_BAD_INPUT
from protocol.shot import resolve_shot
from studio.measure.metrics import compute_metrics, write_metrics
from studio.recording.record import write_shotlog_mcap
from studio.recording.replay import read_skyrail
from studio.report.plots import write_pictures
from studio.report.views import write_visual_report


def summary_lines(metrics: dict) -> list[str]:
    """A short human summary of a metrics dict: safety first, then per-drone framing and rails."""
    s = metrics["safety"]

    def f(v, unit=""):
        return "n/a" if v is None else f"{v:.2f}{unit}"

    lines = [
        f"safety: subject clearance {f(s['min_subject_clearance'])} (>= 1 is outside), obstacle clearance "
        f"{f(s['min_obstacle_clearance'])}, drone separation {f(s['min_drone_separation_m'], ' m')}, "
        f"max slack {f(s['slack_max'])}, input-bound violations {s['input_bound_violations']} "
        f"(proposed by the solver and refused: {s.get('solver_out_of_bounds', 0)})",
    ]
    for name in metrics["drones"]:
        fr = metrics["framing"].get(name, {})
        ra = metrics["rails"].get(name, {})
        lines.append(f"{name}: framing rms {f(fr.get('rms_px'), ' px')} p90 {f(fr.get('p90_px'), ' px')}; "
                     f"rail contour rms {f(ra.get('contour_rms_m'), ' m')} max {f(ra.get('contour_max_m'), ' m')}, "
                     f"progress {f(ra.get('progress'))}")
    v = metrics["visibility"]["other_drone_in_view_fraction"]
    t = metrics["timing"]
    lines.append(f"other drone in view: {f(None if v is None else 100 * v, ' %')} of camera-ticks; "
                 f"solve median {t['solve_ms']['median']:.2f} ms, p99 {t['solve_ms']['p99']:.2f} ms; "
                 f"solver failures {t['solver_failures']}, missed deadlines {t['missed_deadlines']}")
    if metrics.get("cut"):
        c, b = metrics.get("cut_clean_share"), metrics.get("best_single_camera_clean_share")
        lines.append(f"cut: {len(metrics['cut'])} shot(s) on air, a clean picture on air "
                     f"{f(None if c is None else 100 * c, ' %')} of the shot (the best single camera "
                     f"{f(None if b is None else 100 * b, ' %')})")
    return lines


def write_report(shot, log, out: Path, *, stream=None, slack_total: float | None = None,
                 mcap_from_log: bool = False) -> dict:
    """Write ``metrics.json``, the pictures, the camera views, the real-time cut and ``index.html``; print the summary.

    Shared by ``skyrail sim`` (the in-process run; ``mcap_from_log`` also writes ``shot.mcap``
    from its log) and ``skyrail demo`` (the distributed run, which records ``shot.mcap`` live).
    Returns the metrics.
    """
    stream = stream or sys.stdout
    metrics = compute_metrics(shot, log, slack_total=slack_total)
    out.mkdir(parents=True, exist_ok=True)
    path = write_metrics(out / "metrics.json", metrics)
    pictures = write_pictures(shot, log, out)
    if mcap_from_log:
        pictures.append(write_shotlog_mcap(shot, log, out / "shot.mcap", cut=metrics.get("cut")))
    pictures += write_visual_report(shot, log, metrics, out, progress=ProgressBar("camera views", log.ticks))
    print(f"shot {shot.name!r}: {len(shot.drones)} drone(s), {log.ticks} ticks of {shot.dt * 1e3:.0f} ms", file=stream)
    for line in summary_lines(metrics):
        print("  " + line, file=stream)
    print(f"report: {path}", file=stream)
    print("files: " + ", ".join(str(p) for p in pictures), file=stream)
    return metrics


def run_and_report(shot, out: Path, *, mode: str, stream=None, mismatch=None, seed: int = 0,
                   sequential: bool = False) -> dict:
    """Fly ``shot`` in the in-process simulator and write the report into ``out``; returns the metrics.

    ``mismatch`` (:class:`bebop_bridge.plant.Mismatch`): the plant and the measurements' noise and latency;
    ``sequential``: every drone plans against every other (no groups)."""
    bar = ProgressBar(f"{mode} {shot.name!r}", shot.ticks)
    log = run_shot(shot, progress=bar, on_compile=compile_notice(), mismatch=mismatch, seed=seed,
                   sequential=sequential)
    return write_report(shot, log, out, stream=stream, mcap_from_log=True)


# --------------------------------------------------------------------------- a recording's report
RECORDED_PLANT = {"name": "recorded", "noise": None, "latency_ms": None}
"""``metrics.json``'s ``plant`` for a report made from a recording (it does not say what flew the drones)."""


def log_of_recording(shot, path) -> ShotLog:
    """The report's log of a recording (``skyrail record``, a demo's ``shot.mcap``) of `shot`: every drone's turn
    records (``trace/<drone>``), plans and the coordinator's rounds read back and built by the same builder as the
    sim's and the demo's (:func:`agent.records.shot_log`). Raises ValueError if it holds no turn of the shot."""
    keys = ShotKeys.for_shot(shot)
    ext = ExtKeys(keys)
    names = [d.name for d in shot.drones]
    trace_keys = {ext.trace(n): n for n in names}
    plan_keys = {keys.plan(n): n for n in names}
    got = RunRecords()
    for _t, kind, key, data in read_skyrail(path):
        if kind != "put":
            continue
        if key in trace_keys:
            msg = decode_ext(data, TraceMsg, key=key)
            if msg is not None and msg.drone == trace_keys[key]:
                got.add(msg)
        elif key in plan_keys:
            msg = decode(data, PlanMsg, key=key)
            if msg is not None and msg.drone == plan_keys[key]:
                got.add(msg)
        elif key == ext.round:
            msg = decode_ext(data, RoundMsg, key=key)
            if msg is not None:
                got.add(msg)
    if not got.traces:
        raise ValueError(f"{path}: no turn of shot {shot.name!r} recorded (is it a recording of this shot?)")
    ticks = 1 + max([*got.rounds, *(t for _n, t in got.traces)])
    return got.shot_log(shot, ticks, plant=RECORDED_PLANT)


def add_arguments(parser) -> None:
    """``skyrail report FILE.mcap --shot SHOT [--out DIR]``."""
    parser.add_argument("file", metavar="FILE.mcap", help="a recording (skyrail record, or a demo's shot.mcap)")
    parser.add_argument("--shot", required=True, help="the shot it recorded: shot file or shipped shot name")
    parser.add_argument("--out", default="skyrail-out", help="report folder (default ./skyrail-out)")


def run(args) -> int:
    """The report of a recorded run, as ``sim`` and ``demo`` write theirs (``shot.mcap`` is not rewritten)."""
    shot = resolve_shot(args.shot)
    path = Path(args.file)
    if not path.is_file():
        print(f"skyrail report: no such recording: {path}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        log = log_of_recording(shot, path)
    except (ValueError, OSError) as exc:
        print(f"skyrail report: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    write_report(shot, log, Path(args.out))
    return 0
