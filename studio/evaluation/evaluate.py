"""``skyrail eval``: the scenario benchmark -- seeded families of shots flown in-process, scored, tabled.

For every (family, seed) the generator (:mod:`studio.evaluation.scenarios`) draws a case; each of the
family's variants (the shot as drawn, with the visibility term off as the reference for the
cameras-in-view score, and with ``coordination = "priority"`` for the families about meetings)
is written as a shot TOML, flown by the in-process simulator and scored on true states
(:mod:`studio.evaluation.scores`). Cases run in parallel processes. The output folder gets
``cases/<family>/<seed>/`` (each variant's ``.toml``, ``metrics.json``, and for the main
variant ``contact_sheet.png`` and ``top.png``), ``eval.json`` and ``index.html`` (the tables,
and the contact sheets of the worst cases).

A case is judged against the director's bounds (:data:`studio.evaluation.scores.BOUNDS`), in the
director's order: safety (no violation in any variant), framing (every camera's p90 and the
median camera's rms after settling), the move (every camera on a rail with a speed makes at
least 0.9 of the progress it allows, no stall), other cameras out of view (where the off-run
has one in view at least 30 % of the time: at most 5 % with the term on), and passing (for
meetings: the move holds in consensus and in priority, and consensus is no less cooperative:
its worst contour deviation no larger, measured with the visibility term off in both, so that
the deviation is the avoidance's alone).
"""

from __future__ import annotations

import collections
import copy
import html
import json
import math
import multiprocessing
import os
import re
import sys
import time
import tomllib
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import msgspec
import numpy as np
from PIL import Image

from agent.codegen import SolverCache
from agent.codegen import build as build_solver
from agent.mpcc.planner import PlannerConfig
from agent.mpcc.solver import RtiSolver
from agent.simulate import run_shot
from protocol.progress import ProgressBar
from protocol.shot import loads_shot
from protocol.shot_toml import dumps
from studio.evaluation.scenarios import FAMILIES, MAIN, generate, shipped_names, variants_of
from studio.evaluation.scores import BOUNDS, score_run
from studio.measure.metrics import compute_metrics, write_metrics
from studio.report.html_report import _CSS, _table
from studio.report.plots import write_top_view
from studio.report.views import _sheet_ticks, contact_sheet, render_shot

__all__ = ["judge", "main", "parse_seeds", "run_case", "summarise"]

CONTOUR_TOLERANCE_M = 0.02   # consensus' worst contour deviation may exceed priority's by this (numerical noise)


# --------------------------------------------------------------------------- arguments
def parse_seeds(text: str) -> list[int]:
    """``"0-39"``, ``"1-79/2"`` (every second: the odd seeds), ``"3,5,8"`` or a mix: the seeds, in order, no repeats."""
    out: list[int] = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        step = 1
        if "/" in item:
            item, s = item.split("/", 1)
            step = int(s)
            if step < 1:
                raise ValueError(f"a seed step must be at least 1, got {s!r}")
        if "-" in item:
            a, b = item.split("-", 1)
            lo, hi = int(a), int(b)
            if lo > hi or lo < 0:
                raise ValueError(f"a seed range runs from low to high, from 0: got {item!r}")
            values = range(lo, hi + 1, step)
        else:
            values = [int(item)]
            if values[0] < 0:
                raise ValueError(f"seeds are >= 0, got {item!r}")
        for v in values:
            if v not in out:
                out.append(v)
    if not out:
        raise ValueError("no seeds")
    if len(out) > 10000:
        raise ValueError(f"{len(out)} seeds: at most 10000")
    return out


def parse_override(text: str) -> tuple[list[str], object]:
    """``TABLE.KEY=VALUE`` (VALUE in TOML, e.g. ``weights.visibility=0`` or ``weights.input_rate=[0,0,0,0,0,0]``):
    a shot-file setting applied to every case, for ablations and tuning."""
    if "=" not in text:
        raise ValueError(f"expected TABLE.KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    path = [p.strip() for p in key.strip().split(".") if p.strip()]
    if not path:
        raise ValueError(f"expected TABLE.KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{key}: the value is not TOML ({exc})") from None
    return path, parsed


def apply_overrides(shot: dict, overrides) -> dict:
    """The shot (file form) with each override's table key set."""
    shot = copy.deepcopy(shot)
    for path, value in overrides or ():
        table = shot
        for part in path[:-1]:
            table = table.setdefault(part, {})
            if not isinstance(table, dict):
                raise ValueError(f"{'.'.join(path)}: {part} is not a table")
        table[path[-1]] = copy.deepcopy(value)
    return shot


def parse_families(text: str) -> list[str]:
    if text.strip() == "all":
        return list(FAMILIES)
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [n for n in names if n not in FAMILIES and n != "shipped"]
    if unknown or not names:
        raise ValueError(f"unknown famil{'ies' if len(unknown) > 1 else 'y'} {', '.join(unknown) or '(none)'} "
                         f"(known: {', '.join(FAMILIES)}, shipped (the shipped shots), or all)")
    return list(dict.fromkeys(names))


# --------------------------------------------------------------------------- one case
def _load(shot_dict: dict, source: str, compiled: bool):
    text = dumps(shot_dict)
    shot = loads_shot(text, source)
    if not compiled:
        shot = msgspec.structs.replace(shot, solver=msgspec.structs.replace(shot.solver, compiled=False))
    return shot, text


def _pictures(shot, log, folder: Path) -> list[str]:
    n_ticks = min(len(d.states) - 1 for d in log.drones)
    ticks = _sheet_ticks(n_ticks, 6)
    rows: dict[str, list] = {d.name: [] for d in log.drones}
    for _, views in render_shot(shot, log, ticks=ticks, width_px=300):
        for v in views:
            rows[v.drone].append(v.image)
    Image.fromarray(contact_sheet([rows[d.name] for d in log.drones])).save(folder / "contact_sheet.png")
    write_top_view(shot, log, folder / "top.png")
    return ["contact_sheet.png", "top.png"]


def run_case(family: str, seed: int, out_dir: str | None, *, compiled: bool = True, pictures: bool = True,
             overrides=(), only: tuple[str, ...] | None = None, mismatch=None) -> dict:
    """Fly every variant of (family, seed) (or `only` those named), write its files under ``out_dir`` (if given),
    return the case's record with its verdict. ``mismatch`` (:class:`bebop_bridge.plant.Mismatch`): what flies
    the drones and what spoils their measurements (default the ideal twin, exact measurements)."""
    case = generate(family, seed)
    folder = Path(out_dir) / "cases" / family / f"{seed:03d}" if out_dir else None
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    record: dict = {"family": family, "seed": seed, "meta": case.meta, "dropped": case.dropped, "runs": {}}
    for v in variants_of(case):
        if only is not None and v.name not in only:
            continue
        t0 = time.perf_counter()
        shot, text = _load(apply_overrides(case.variant(v), overrides), f"{family}/{seed:03d}/{v.name}.toml", compiled)
        log = run_shot(shot, mismatch=mismatch, seed=1000 * seed)
        run = {"scores": score_run(shot, log), "wall_s": round(time.perf_counter() - t0, 2)}
        if folder is not None:
            (folder / f"{v.name}.toml").write_text(text, encoding="utf-8")
            write_metrics(folder / f"{v.name}.metrics.json", compute_metrics(shot, log))
            run["files"] = [f"{v.name}.toml", f"{v.name}.metrics.json"]
            if pictures and v.name == "main":
                run["files"] += _pictures(shot, log, folder)
        record["runs"][v.name] = run
    record["verdict"] = judge(record)
    return record


# --------------------------------------------------------------------------- judging
def _meeting_move(scores: dict, names: list[str]) -> tuple[bool, float | None]:
    """(every meeting drone moved as asked, the pair's worst contour deviation)."""
    ok, worst = True, None
    for n in names:
        c = scores["cameras"].get(n)
        if c is None:
            continue
        m = c["move"]
        if m["ratio"] is not None and (m["ratio"] < BOUNDS["progress_ratio"] or (m["stall_any_s"] or 0) > 2.0):
            ok = False
        if c["contour_max_m"] is not None:
            worst = c["contour_max_m"] if worst is None else max(worst, c["contour_max_m"])
    return ok, worst


def judge(record: dict) -> dict:
    """The case against the director's bounds: one verdict per criterion (True, False, or None where it does not apply)."""
    runs = record["runs"]
    main = runs["main"]["scores"]
    v: dict = {}
    v["safety"] = all(sum(r["scores"]["safety"].values()) == 0 for r in runs.values())
    cams = main["cameras"].values()
    p90_ok = all(c["framing_p90_px"] is None or c["framing_p90_px"] <= BOUNDS["framing_p90_px"] for c in cams)
    rms = main["framing_median_rms_px"]
    v["framing"] = p90_ok and (rms is None or rms <= BOUNDS["framing_median_rms_px"])
    moves = [c["move"] for c in cams if c["move"]["ratio"] is not None]
    v["move"] = all(m["ratio"] >= BOUNDS["progress_ratio"] and (m["stall_s"] or 0) <= 2.0 for m in moves) if moves else None
    # other cameras out of view, where the off-run has one in view long enough and most of that can be cleared (the
    # one in the way could have been out of the picture within its rail's freedom): the drones in view that could
    # have been cleared, at most 5 % of the camera-ticks
    off = runs.get("visibility-off")
    if off is not None and off["scores"]["in_view"] >= BOUNDS["visibility_off_min"] and \
            off["scores"]["in_view_clearable"] >= 0.5 * off["scores"]["in_view"]:
        v["visibility"] = main["in_view_clearable"] <= BOUNDS["visibility_on"]
    else:
        v["visibility"] = None
    meetings = record["meta"].get("meetings") or []
    if "priority" in runs and "priority-visibility-off" in runs and "visibility-off" in runs and meetings:
        names = [n for group in meetings for n in group]
        ok_c, _ = _meeting_move(main, names)
        ok_p, _ = _meeting_move(runs["priority"]["scores"], names)
        _, worst_c = _meeting_move(runs["visibility-off"]["scores"], names)
        _, worst_p = _meeting_move(runs["priority-visibility-off"]["scores"], names)
        cooperative = worst_c is None or worst_p is None or worst_c <= worst_p + CONTOUR_TOLERANCE_M
        v["passing"] = ok_c and ok_p and cooperative
        v["passing_detail"] = {"consensus_moved": ok_c, "priority_moved": ok_p, "consensus_contour_max_m": worst_c,
                               "priority_contour_max_m": worst_p}
    else:
        v["passing"] = None
    return v


CRITERIA = ("safety", "framing", "move", "visibility", "passing")


def _badness(record: dict) -> float:
    """Orders cases worst first for the page: a violated criterion weighs more the earlier it is in the order."""
    v = record["verdict"]
    bad = sum((len(CRITERIA) - i) * 1000 for i, c in enumerate(CRITERIA) if v.get(c) is False)
    return bad + (record["runs"]["main"]["scores"]["framing_worst_p90_px"] or 0.0)


def _median(values):
    vals = [x for x in values if x is not None and math.isfinite(x)]
    return round(float(np.median(vals)), 3) if vals else None


def _max(values):
    vals = [x for x in values if x is not None and math.isfinite(x)]
    return round(float(np.max(vals)), 3) if vals else None


def _min(values):
    vals = [x for x in values if x is not None and math.isfinite(x)]
    return round(float(np.min(vals)), 3) if vals else None


def summarise(records: list[dict]) -> dict:
    """Figures of a set of cases (a family, or all): pass counts per criterion and the distributions behind them."""
    mains = [r["runs"]["main"]["scores"] for r in records]
    cams = [c for s in mains for c in s["cameras"].values()]
    moves = [c["move"] for c in cams if c["move"]["ratio"] is not None]
    offs = [r["runs"]["visibility-off"]["scores"]["in_view"] for r in records if "visibility-off" in r["runs"]]
    out: dict = {"cases": len(records), "dropped_draws": sum(len(r["dropped"]) for r in records)}
    for c in CRITERIA:
        applicable = [r["verdict"][c] for r in records if r["verdict"].get(c) is not None]
        out[c] = {"passed": sum(1 for x in applicable if x), "of": len(applicable)}
    out["safety_violations"] = sum(sum(run["scores"]["safety"].values()) for r in records for run in r["runs"].values())
    out["framing_p90_px"] = {"median": _median(c["framing_p90_px"] for c in cams), "max": _max(c["framing_p90_px"] for c in cams)}
    out["framing_median_rms_px"] = {"median": _median(s["framing_median_rms_px"] for s in mains),
                                    "max": _max(s["framing_median_rms_px"] for s in mains)}
    out["progress_ratio"] = {"median": _median(m["ratio"] for m in moves), "min": _min(m["ratio"] for m in moves)}
    out["stalls"] = sum(1 for m in moves if (m["stall_s"] or 0) > 2.0)
    out["in_view"] = {"on": _median(s["in_view"] for s in mains), "off": _median(offs),
                      "on_max": _max(s["in_view"] for s in mains),
                      "on_clearable": _median(s["in_view_clearable"] for s in mains),
                      "off_clearable": _median(r["runs"]["visibility-off"]["scores"]["in_view_clearable"]
                                               for r in records if "visibility-off" in r["runs"])}
    out["contour_rms_m"] = _median(c["contour_rms_m"] for c in cams)
    out["camera_jerk_rms"] = _median(c["smoothness"]["camera_jerk_rms"] for c in cams)
    out["image_speed_rms_px_s"] = _median(c["smoothness"]["image_speed_rms_px_s"] for c in cams)
    solve_med = [s["solve_ms"]["median"] for s in mains]
    solve_p99 = [s["solve_ms"]["p99"] for s in mains]
    out["solve_ms"] = {"median": _median(solve_med), "p99": _max(solve_p99)}
    cuts = [s for s in mains if s.get("cut_clean_share") is not None]
    out["cut"] = {"at_least_best_single": sum(1 for s in cuts if s["cut_clean_share"] >= s["best_single_camera_clean_share"]
                                              - 1e-9), "of": len(cuts),
                  "clean_share": _median(s["cut_clean_share"] for s in cuts),
                  "best_single_clean_share": _median(s["best_single_camera_clean_share"] for s in cuts)}
    out["failures"] = sum(s["failures"] for s in mains)
    out["qp_not_converged"] = sum(s["qp_not_converged"] for s in mains)
    return out


# --------------------------------------------------------------------------- printing
def _f(x, digits=1, unit=""):
    return "-" if x is None else f"{x:.{digits}f}{unit}"


def _pass(d):
    return "-" if not d["of"] else f"{d['passed']}/{d['of']}"


TABLE_HEADER = ("family", "cases", "safety", "framing", "move", "in view", "passing",
                "p90 px med/max", "rms px", "progress min", "in view on/off %", "clearable on/off %", "jerk",
                "img px/s", "solve ms med/p99", "cut clean")


def _cut(c: dict | None) -> str:
    """The cases whose cut had a clean picture on air at least as long as their best single camera, of all."""
    return "-" if not c or not c.get("of") else f"{c['at_least_best_single']}/{c['of']}"


def table_rows(summary: dict) -> list[list[str]]:
    rows = []
    for name, s in list(summary["families"].items()) + [("overall", summary["overall"])]:
        rows.append([name, str(s["cases"]), _pass(s["safety"]), _pass(s["framing"]), _pass(s["move"]),
                     _pass(s["visibility"]), _pass(s["passing"]),
                     f"{_f(s['framing_p90_px']['median'])}/{_f(s['framing_p90_px']['max'])}",
                     _f(s["framing_median_rms_px"]["median"]), _f(s["progress_ratio"]["min"], 2),
                     f"{_f(None if s['in_view']['on'] is None else 100 * s['in_view']['on'])}/"
                     f"{_f(None if s['in_view']['off'] is None else 100 * s['in_view']['off'])}",
                     f"{_f(None if s['in_view']['on_clearable'] is None else 100 * s['in_view']['on_clearable'])}/"
                     f"{_f(None if s['in_view']['off_clearable'] is None else 100 * s['in_view']['off_clearable'])}",
                     _f(s["camera_jerk_rms"], 2), _f(s["image_speed_rms_px_s"]),
                     f"{_f(s['solve_ms']['median'], 2)}/{_f(s['solve_ms']['p99'], 2)}",
                     _cut(s.get("cut"))])
    return rows


def dropped_line(records: list[dict]) -> str:
    """One line on the draws the generator dropped as unfair, and the commonest reasons."""
    reasons = collections.Counter()
    for r in records:
        for why in r["dropped"]:
            for part in why.split("; "):
                # the reason without the drone's name and its figures
                text = re.sub(r" to \S+ is", " to its subject is", part.split(": ", 1)[-1])
                reasons[re.sub(r"[-0-9.]+( %| m)?", "#", text)] += 1
    total = sum(len(r["dropped"]) for r in records)
    if not total:
        return "generator: no draw dropped"
    top = "; ".join(f"{n}x {why}" for why, n in reasons.most_common(3))
    return f"generator: {total} unfair draw(s) dropped and drawn again ({top})"


def format_table(summary: dict) -> str:
    rows = [list(TABLE_HEADER)] + table_rows(summary)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# --------------------------------------------------------------------------- the page
def write_index(out: Path, summary: dict, records: list[dict], worst: int = 8) -> Path:
    parts = [f"<h1>skyrail eval</h1><p class='sub'>{summary['cases']} case(s), seeds {html.escape(summary['seeds_text'])},"
             f" plant {html.escape(summary['plant'])}; bounds: {html.escape(json.dumps(BOUNDS))}</p>",
             "<h2>Families</h2>", _table(list(TABLE_HEADER), [[html.escape(c) for c in r] for r in table_rows(summary)])]
    parts.append("<h2>Worst cases</h2>")
    for r in sorted(records, key=_badness, reverse=True)[:worst]:
        folder = f"cases/{r['family']}/{r['seed']:03d}"
        failed = [c for c in CRITERIA if r["verdict"].get(c) is False]
        s = r["runs"]["main"]["scores"]
        parts.append(f"<h3>{html.escape(r['family'])} seed {r['seed']}: "
                     f"{html.escape(', '.join(failed) or 'all bounds met')}</h3>"
                     f"<p>worst framing p90 {_f(s['framing_worst_p90_px'])} px, in view {_f(100 * s['in_view'])} %; "
                     f"<a href='{folder}/main.toml'>shot</a>, <a href='{folder}/main.metrics.json'>metrics</a></p>")
        files = r["runs"]["main"].get("files", [])
        grid = "".join(f"<figure><img src='{folder}/{f}' alt='{f}'></figure>" for f in ("contact_sheet.png", "top.png")
                       if f in files)
        parts.append(f"<div class='grid'>{grid}</div>")
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>skyrail eval</title><style>{_CSS}</style></head>"
            f"<body>{''.join(parts)}</body></html>")
    path = out / "index.html"
    path.write_text(page, encoding="utf-8")
    return path


# --------------------------------------------------------------------------- the command
def _builds(families: list[str], seeds: list[int], overrides=()) -> list[tuple]:
    """The compiled solvers the cases need, as (problem shape, cache folder): each case's shot as it will be flown
    (its overrides applied: a horizon or a cache folder set with ``--set`` is the one built for)."""
    builds = set()
    for fam in families:
        for seed in (range(len(shipped_names())) if fam == "shipped" else seeds):
            case = generate(fam, seed)
            shot, _ = _load(apply_overrides(case.variant(MAIN), overrides), f"{fam}/{seed:03d}", True)
            if shot.solver.compiled:
                builds.add((PlannerConfig.from_shot(shot, shot.drones[0].name).shape, shot.solver.cache_dir or ""))
    return sorted(builds, key=lambda b: (b[0].horizon, b[0].subjects, b[0].obstacles, b[0].neighbours, b[1]))


def _compile_one(build: tuple) -> float:
    shape, cache_dir = build
    return build_solver(shape, cache_dir or None)


def _compile(builds, stream, jobs: int = 1) -> None:
    """Build (or find in the cache) every compiled solver the cases need, `jobs` at a time, before the cases run."""
    missing = [b for b in builds if not SolverCache(b[1] or None).has(b[0], RtiSolver.kind, "qp_model")]
    if not missing:
        return
    print(f"compiling the MPCC solver for {len(missing)} problem shape(s), {jobs} at a time (first run only, "
          f"10-30 s each)...", file=stream, flush=True)
    t0 = time.perf_counter()
    if jobs <= 1:
        for b in missing:
            _compile_one(b)
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            list(pool.map(_compile_one, missing))
    folders = sorted({str(SolverCache(b[1] or None).cache_dir) for b in missing})
    print(f"compiled in {time.perf_counter() - t0:.0f} s; cached in {', '.join(folders)}", file=stream, flush=True)


def main(*, families: list[str], seeds: list[int], jobs: int, out: Path, seeds_text: str = "",
         plant: str = "ideal", stream=None, progress: Callable[[int, int], None] | None = None,
         compiled: bool = True, overrides=(), mismatch=None) -> dict:
    """Run the benchmark; print the table; write eval.json and index.html into `out`. Returns the summary."""
    stream = stream or sys.stdout
    out.mkdir(parents=True, exist_ok=True)
    # the shipped shots are one case each, whatever the seeds
    tasks = [(fam, seed) for fam in families for seed in (range(len(shipped_names())) if fam == "shipped" else seeds)]
    runs_total = sum(len(variants_of(generate(f, s))) for f, s in tasks)
    print(f"skyrail eval: {len(families)} famil{'y' if len(families) == 1 else 'ies'} x {len(seeds)} seed(s) = "
          f"{len(tasks)} case(s), {runs_total} run(s), {jobs} process(es); output in {out}", file=stream, flush=True)
    if compiled:
        _compile(_builds(families, seeds, overrides), sys.stderr, jobs)
    bar = progress or ProgressBar("eval", len(tasks), unit="cases")
    records: list[dict] = []
    t0 = time.perf_counter()
    if jobs <= 1:
        for fam, seed in tasks:
            records.append(run_case(fam, seed, str(out), compiled=compiled, overrides=overrides, mismatch=mismatch))
            bar(len(records), len(tasks))
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(run_case, fam, seed, str(out), compiled=compiled, overrides=overrides, mismatch=mismatch)
                       for fam, seed in tasks]
            for fut in as_completed(futures):
                records.append(fut.result())
                bar(len(records), len(tasks))
    records.sort(key=lambda r: (families.index(r["family"]), r["seed"]))
    summary = {
        "version": 1, "plant": mismatch.plant.name if mismatch is not None else plant,
        "mismatch": mismatch.metrics() if mismatch is not None else {"name": plant},
        "seeds": seeds, "seeds_text": seeds_text or ",".join(map(str, seeds)),
        "families": {f: summarise([r for r in records if r["family"] == f]) for f in families},
        "overall": summarise(records), "cases": len(records), "bounds": BOUNDS,
        "wall_s": round(time.perf_counter() - t0, 1), "jobs": jobs,
        "overrides": {".".join(p): v for p, v in overrides or ()}, "compiled": compiled,
    }
    print(format_table(summary), file=stream)
    print(dropped_line(records), file=stream)
    (out / "eval.json").write_text(json.dumps({**summary, "records": records}, indent=1, allow_nan=False) + "\n",
                                   encoding="utf-8")
    page = write_index(out, summary, records)
    print(f"eval.json: {out / 'eval.json'}\nindex.html: {page}", file=stream)
    return summary


def default_jobs() -> int:
    return max(1, min(os.cpu_count() or 1, 8))
