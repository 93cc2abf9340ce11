"""A scenario benchmark flown on another plant, held against the same cases flown on the ideal twin.

Every run (case, variant) in both ``eval.json`` files is compared camera by camera, on the bounds
the robustness claim is judged by:

- safety: no violation at all on the other plant (actors, obstacles, separation);
- framing: each camera's p90 pixel error within ``max(1.5 x, +20 px)`` of its ideal-plant run;
- contour: each camera's contour rms within ``+0.3 m`` of its ideal-plant run.

Pure: :func:`compare` takes the two loaded files; the CLI (``skyrail eval --compare BASE OTHER``,
or ``--baseline BASE`` on a run) prints :func:`format_comparison`.
"""

from __future__ import annotations

import math

__all__ = ["FRAMING_RATIO", "FRAMING_PLUS_PX", "CONTOUR_PLUS_M", "compare", "format_comparison"]

FRAMING_RATIO = 1.5
FRAMING_PLUS_PX = 20.0
CONTOUR_PLUS_M = 0.3


def _framing_ok(base: float | None, other: float | None) -> bool | None:
    if base is None or other is None:
        return None
    return other <= max(FRAMING_RATIO * base, base + FRAMING_PLUS_PX)


def _contour_ok(base: float | None, other: float | None) -> bool | None:
    if base is None or other is None:
        return None
    return other <= base + CONTOUR_PLUS_M


def compare(base: dict, other: dict) -> dict:
    """Per family and overall: runs safe, cameras framed and on contour (passed/of), the worst excesses, and the
    failing runs; only runs present in both files count (and how many were not is said)."""
    def index(doc):
        return {(r["family"], r["seed"], v): run["scores"] for r in doc["records"] for v, run in r["runs"].items()}

    a, b = index(base), index(other)
    common = sorted(set(a) & set(b), key=lambda k: (k[0], k[1], k[2]))
    families: dict[str, dict] = {}
    failures: list[dict] = []
    for key in common:
        fam = families.setdefault(key[0], {"runs": 0, "safe": 0, "framing": [0, 0], "contour": [0, 0],
                                           "framing_p90_delta_px": [], "contour_rms_delta_m": []})
        sa, sb = a[key], b[key]
        fam["runs"] += 1
        violations = sum(sb["safety"].values())
        fam["safe"] += violations == 0
        if violations:
            failures.append({"case": list(key), "what": "safety", "detail": sb["safety"]})
        for cam, cb in sb["cameras"].items():
            ca = sa["cameras"].get(cam)
            if ca is None:
                continue
            for what, ok, delta_key, da, db in (
                    ("framing", _framing_ok(ca["framing_p90_px"], cb["framing_p90_px"]), "framing_p90_delta_px",
                     ca["framing_p90_px"], cb["framing_p90_px"]),
                    ("contour", _contour_ok(ca["contour_rms_m"], cb["contour_rms_m"]), "contour_rms_delta_m",
                     ca["contour_rms_m"], cb["contour_rms_m"])):
                if ok is None:
                    continue
                fam[what][1] += 1
                fam[what][0] += bool(ok)
                fam[delta_key].append(db - da)
                if not ok:
                    failures.append({"case": list(key), "camera": cam, "what": what, "ideal": da, "plant": db})
    out: dict = {"plant": other.get("mismatch", {"name": other.get("plant")}), "compared_runs": len(common),
                 "only_in_one": len(set(a) ^ set(b)), "families": {}, "failures": failures,
                 "bounds": {"framing_ratio": FRAMING_RATIO, "framing_plus_px": FRAMING_PLUS_PX,
                            "contour_plus_m": CONTOUR_PLUS_M}}
    total = {"runs": 0, "safe": 0, "framing": [0, 0], "contour": [0, 0], "framing_p90_delta_px": [], "contour_rms_delta_m": []}
    for name, fam in families.items():
        for k in ("runs", "safe"):
            total[k] += fam[k]
        for k in ("framing", "contour"):
            total[k] = [total[k][0] + fam[k][0], total[k][1] + fam[k][1]]
        for k in ("framing_p90_delta_px", "contour_rms_delta_m"):
            total[k] += fam[k]
        out["families"][name] = _summary(fam)
    out["overall"] = _summary(total)
    return out


def _summary(fam: dict) -> dict:
    def worst(xs):
        vals = [x for x in xs if x is not None and math.isfinite(x)]
        return round(max(vals), 3) if vals else None

    def median(xs):
        vals = sorted(x for x in xs if x is not None and math.isfinite(x))
        return round(vals[len(vals) // 2], 3) if vals else None

    return {"safety": {"passed": fam["safe"], "of": fam["runs"]},
            "framing": {"passed": fam["framing"][0], "of": fam["framing"][1]},
            "contour": {"passed": fam["contour"][0], "of": fam["contour"][1]},
            "framing_p90_delta_px": {"median": median(fam["framing_p90_delta_px"]), "max": worst(fam["framing_p90_delta_px"])},
            "contour_rms_delta_m": {"median": median(fam["contour_rms_delta_m"]), "max": worst(fam["contour_rms_delta_m"])}}


def format_comparison(result: dict) -> str:
    """The comparison as a text table (what the CLI prints)."""
    p = result["plant"]
    desc = ", ".join(f"{k} {v}" for k, v in p.items() if k not in ("name", "version") and v not in (0, 0.0, False, "", None))
    lines = [f"against the ideal twin: {p.get('name')}" + (f" ({desc})" if desc else "")
             + f"; {result['compared_runs']} run(s) compared"
             + (f", {result['only_in_one']} in one file only" if result["only_in_one"] else ""),
             f"  bounds: 0 safety violations; framing p90 <= max({FRAMING_RATIO:g}x, +{FRAMING_PLUS_PX:g} px); "
             f"contour rms <= +{CONTOUR_PLUS_M:g} m",
             f"  {'family':<10} {'safe runs':>10} {'framed cams':>12} {'on contour':>11} {'p90 +px med/max':>16} "
             f"{'contour +m med/max':>19}"]

    def row(name, s):
        f = s["framing_p90_delta_px"]
        c = s["contour_rms_delta_m"]
        return (f"  {name:<10} {s['safety']['passed']:>4}/{s['safety']['of']:<5} {s['framing']['passed']:>5}/{s['framing']['of']:<6} "
                f"{s['contour']['passed']:>4}/{s['contour']['of']:<6} {_n(f['median']):>7}/{_n(f['max']):<8} "
                f"{_n(c['median'], 2):>8}/{_n(c['max'], 2):<8}")

    for name, s in result["families"].items():
        lines.append(row(name, s))
    lines.append(row("all", result["overall"]))
    for f in result["failures"][:12]:
        fam, seed, variant = f["case"]
        if f["what"] == "safety":
            lines.append(f"  failed: {fam} seed {seed} {variant}: safety {f['detail']}")
        else:
            lines.append(f"  failed: {fam} seed {seed} {variant} {f['camera']}: {f['what']} {f['ideal']} -> {f['plant']}")
    if len(result["failures"]) > 12:
        lines.append(f"  ... and {len(result['failures']) - 12} more (compare.json)")
    return "\n".join(lines)


def _n(x, digits: int = 1) -> str:
    return "-" if x is None else f"{x:+.{digits}f}"
