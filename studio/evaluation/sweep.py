"""``skyrail eval --sweep``: the scenario benchmark over a grid of conditions, and where safety ends.

Each condition is the run's own plant and measurements (``--plant``, ``--wind``, ``--noise``,
``--latency-ms``, ...) with the swept keys replaced: ``latency`` (ms, of measurements and
inputs), ``wind`` (m/s, needs ``--plant rotorpy``), ``noise`` (m), ``assume`` (the latency
the agents are told, ms; ``none``: measured) and ``pre_roll`` (s each drone hovers at its start
before the shot). Every case is flown once per condition (its main
variant) and scored against the director's bounds:

- **safe**: cases without a safety violation (an actor's or obstacle's ellipsoid entered, two
  drones closer than their radii);
- **framed**: cameras whose framing p90 is within the bound (``studio.evaluation.scores.BOUNDS``);
- **on contour**: cameras whose contour rms is within ``CONTOUR_SLACK_M`` of the same camera
  under the first condition (the reference: put the calm one first).

Prints the table, writes ``sweep.json`` and ``sweep.png`` (the safe, framed and on-contour
shares against the first swept key, one line per value of the others).
"""

from __future__ import annotations

import itertools
import json
import math
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

from protocol.progress import ProgressBar
from studio.evaluation.evaluate import _builds, _compile, run_case
from studio.evaluation.scenarios import shipped_names
from studio.evaluation.scores import BOUNDS

__all__ = ["SWEEP_KEYS", "CONTOUR_SLACK_M", "parse_sweep", "conditions", "summarise_condition", "main"]

SWEEP_KEYS = {"latency": "ms", "wind": "m/s", "noise": "m", "assume": "ms", "pre_roll": "s"}
CONTOUR_SLACK_M = 0.15
"""A camera is on contour while its contour rms is at most this much above the reference condition's."""
MAX_CONDITIONS = 64


def parse_sweep(items: list[str]) -> list[tuple[str, list[float | None]]]:
    """``["latency=0,50,100", "wind=0,3"]`` -> ``[("latency", [0, 50, 100]), ("wind", [0, 3])]``; ValueError on bad input."""
    axes: list[tuple[str, list[float | None]]] = []
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in SWEEP_KEYS:
            raise ValueError(f"--sweep {item!r}: KEY=V1,V2,... with KEY one of {', '.join(SWEEP_KEYS)}")
        if key in (k for k, _ in axes):
            raise ValueError(f"--sweep: {key} given twice")
        values: list[float | None] = []
        for v in text.split(","):
            v = v.strip()
            if key == "assume" and v == "none":
                values.append(None)
                continue
            try:
                x = float(v)
            except ValueError:
                raise ValueError(f"--sweep {key}: {v!r} is not a number") from None
            if not (math.isfinite(x) and x >= 0):
                raise ValueError(f"--sweep {key}: {v!r} is not a finite number >= 0")
            values.append(x)
        if not values:
            raise ValueError(f"--sweep {key}: no values")
        axes.append((key, values))
    if not axes:
        raise ValueError("--sweep: at least one KEY=V1,V2,...")
    n = math.prod(len(v) for _, v in axes)
    if n > MAX_CONDITIONS:
        raise ValueError(f"--sweep: {n} conditions; at most {MAX_CONDITIONS}")
    return axes


def conditions(base, axes) -> list[tuple[dict, object]]:
    """Every combination of the swept values as ``(label, Mismatch)``, the first key varying slowest; ValueError
    (from the Mismatch) where a value is out of range or needs another plant."""
    out = []
    for combo in itertools.product(*(values for _, values in axes)):
        label = dict(zip((k for k, _ in axes), combo))
        m = base
        for key, value in label.items():
            if key == "latency":
                m = replace(m, latency_ms=float(value))
            elif key == "noise":
                m = replace(m, noise=float(value))
            elif key == "assume":
                m = replace(m, assume_latency_ms=value)
            elif key == "pre_roll":
                m = replace(m, pre_roll_s=float(value))
            elif key == "wind":
                if value and m.plant.ideal:
                    raise ValueError("--sweep wind: wind needs an independent physics: add --plant rotorpy")
                m = replace(m, plant=replace(m.plant, wind_mps=float(value)))
        out.append((label, m))
    return out


def _label_text(label: dict) -> str:
    return " ".join(f"{k}={'none' if v is None else f'{v:g}'}" for k, v in label.items())


def _cameras(record: dict) -> dict[tuple, dict]:
    s = record["runs"]["main"]["scores"]
    return {(record["family"], record["seed"], name): c for name, c in s["cameras"].items()}


def summarise_condition(records: list[dict], reference: list[dict] | None) -> dict:
    """The safe / framed / on-contour counts of one condition (``reference``: the first condition's records)."""
    ref = {k: c for r in (reference or []) for k, c in _cameras(r).items()}
    safe = sum(1 for r in records if sum(r["runs"]["main"]["scores"]["safety"].values()) == 0)
    cams = {k: c for r in records for k, c in _cameras(r).items()}
    p90 = [c["framing_p90_px"] for c in cams.values()]
    framed = sum(1 for x in p90 if x is None or x <= BOUNDS["framing_p90_px"])
    on_contour = 0
    for k, c in cams.items():
        base = ref.get(k, {}).get("contour_rms_m")
        mine = c["contour_rms_m"]
        if mine is None or base is None or mine <= base + CONTOUR_SLACK_M:
            on_contour += 1
    finite = [x for x in p90 if x is not None]
    violations = sum(sum(r["runs"]["main"]["scores"]["safety"].values()) for r in records)
    return {"cases": len(records), "safe": safe, "cameras": len(cams), "framed": framed, "on_contour": on_contour,
            "safety_violations": violations, "framing_p90_px_max": round(max(finite), 1) if finite else None}


def format_sweep(rows: list[dict], keys: list[str]) -> str:
    header = [*keys, "safe", "framed", "on contour", "worst p90 px"]
    lines = [header]
    for row in rows:
        s = row["summary"]
        lines.append([*("none" if row["label"][k] is None else f"{row['label'][k]:g}" for k in keys),
                      f"{s['safe']}/{s['cases']}", f"{s['framed']}/{s['cameras']}", f"{s['on_contour']}/{s['cameras']}",
                      "-" if s["framing_p90_px_max"] is None else f"{s['framing_p90_px_max']:.0f}"])
    widths = [max(len(r[i]) for r in lines) for i in range(len(header))]
    text = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in lines]
    text.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(text)


def plot_sweep(rows: list[dict], keys: list[str], path: Path) -> Path:
    """Safe, framed and on-contour shares against the first key, one line per combination of the others."""
    # pyplot only when the sweep's figure is drawn: it picks the process's backend (a global) and costs start-up
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first, rest = keys[0], keys[1:]
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row["label"][k] for k in rest), []).append(row)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
    for ax, (what, of, title) in zip(axes, (("safe", "cases", "safe runs"), ("framed", "cameras", "framed cameras"),
                                            ("on_contour", "cameras", "cameras on contour"))):
        for group, items in groups.items():
            xs = [it["label"][first] if it["label"][first] is not None else 0.0 for it in items]
            ys = [100.0 * it["summary"][what] / max(1, it["summary"][of]) for it in items]
            name = ", ".join(f"{k} {('none' if v is None else f'{v:g}')} {SWEEP_KEYS[k]}" for k, v in zip(rest, group))
            ax.plot(xs, ys, marker="o", label=name or None)
        ax.set_title(title)
        ax.set_xlabel(f"{first} ({SWEEP_KEYS[first]})")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("% of the condition's runs / cameras")
    if rest:
        axes[-1].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _one(task):
    index, family, seed, mismatch, compiled, overrides = task
    return index, run_case(family, seed, None, compiled=compiled, pictures=False, only=("main",), overrides=overrides,
                           mismatch=mismatch)


def main(*, families: list[str], seeds: list[int], jobs: int, out: Path, base, axes, compiled: bool = True,
         overrides=(), stream=None) -> dict:
    """Fly every case under every condition; print the table; write sweep.json and sweep.png into ``out``."""
    stream = stream or sys.stdout
    conds = conditions(base, axes)
    keys = [k for k, _ in axes]
    out.mkdir(parents=True, exist_ok=True)
    cases = [(fam, seed) for fam in families for seed in (range(len(shipped_names())) if fam == "shipped" else seeds)]
    tasks = [(i, fam, seed, m, compiled, tuple(overrides)) for i, (_, m) in enumerate(conds) for fam, seed in cases]
    print(f"skyrail eval --sweep: {len(conds)} condition(s) x {len(cases)} case(s) = {len(tasks)} run(s), "
          f"{jobs} process(es); output in {out}", file=stream, flush=True)
    if compiled:
        _compile(_builds(families, seeds, overrides), sys.stderr, jobs)
    bar = ProgressBar("sweep", len(tasks), unit="runs")
    results: dict[int, list[dict]] = {i: [] for i in range(len(conds))}
    t0 = time.perf_counter()
    done = 0
    if jobs <= 1:
        for task in tasks:
            i, rec = _one(task)
            results[i].append(rec)
            done += 1
            bar(done, len(tasks))
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            for fut in as_completed([pool.submit(_one, t) for t in tasks]):
                i, rec = fut.result()
                results[i].append(rec)
                done += 1
                bar(done, len(tasks))
    rows = []
    for i, (label, m) in enumerate(conds):
        recs = sorted(results[i], key=lambda r: (r["family"], r["seed"]))
        rows.append({"label": label, "mismatch": m.metrics(),
                     "summary": summarise_condition(recs, sorted(results[0], key=lambda r: (r["family"], r["seed"]))),
                     "records": [{"family": r["family"], "seed": r["seed"], "verdict": r["verdict"],
                                  "scores": r["runs"]["main"]["scores"]} for r in recs]})
    print(format_sweep(rows, keys), file=stream)
    doc = {"version": 1, "keys": keys, "families": families, "seeds": seeds, "bounds": BOUNDS,
           "contour_slack_m": CONTOUR_SLACK_M, "wall_s": round(time.perf_counter() - t0, 1), "conditions": rows}
    (out / "sweep.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    png = plot_sweep(rows, keys, out / "sweep.png")
    print(f"sweep.json: {out / 'sweep.json'}\nsweep.png: {png}", file=stream)
    return doc
