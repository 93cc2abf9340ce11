"""The planner on scenes nobody tuned it on: one drawn case per family of ``skyrail eval``, judged as the benchmark
judges it (safety, framing, the move, other cameras out of view, passing), on the simulated true states.

Tuning looks at even seeds; these are even seeds too (the README reports odd ones), one per family, and each
assertion is a bound the case could miss.
"""

from __future__ import annotations

import pytest

from studio.evaluation.evaluate import judge, run_case
from studio.evaluation.scores import BOUNDS

CASES = [
    # family, seed, the variants it needs, what is judged
    ("cross", 0, ("main",), ("safety", "framing", "move")),
    ("occlusion", 0, ("main", "visibility-off"), ("safety", "framing", "visibility")),
    ("swap", 2, ("main", "visibility-off", "priority", "priority-visibility-off"), ("safety", "framing", "move",
                                                                                    "passing")),
    ("crossing", 2, ("main", "visibility-off", "priority", "priority-visibility-off"), ("safety", "framing", "move",
                                                                                        "passing")),
    ("orbit", 0, ("main",), ("safety", "framing", "move")),
    ("obstacles", 0, ("main",), ("safety", "framing", "move")),
    ("walk", 0, ("main",), ("safety", "framing", "move")),
    ("mixed", 2, ("main",), ("safety", "framing", "move")),
]


@pytest.mark.slow
@pytest.mark.parametrize("family, seed, variants, judged", CASES, ids=[c[0] for c in CASES])
def test_a_drawn_case_of_each_family_meets_the_directors_bounds(family, seed, variants, judged):
    record = run_case(family, seed, None, compiled=False, pictures=False, only=variants)
    verdict = judge(record)
    main = record["runs"]["main"]["scores"]
    detail = {c: (x["framing_p90_px"], x["move"], x["contour_max_m"]) for c, x in main["cameras"].items()}
    for criterion in judged:
        assert verdict[criterion] is True, (criterion, verdict, detail)
    assert all(c["framing_p90_px"] <= BOUNDS["framing_p90_px"] for c in main["cameras"].values())
    if "visibility" in judged:   # the drone in the way cleared the picture, the camera whose picture it is did not look away
        off = record["runs"]["visibility-off"]["scores"]
        assert off["in_view"] >= 0.3 and main["in_view"] <= 0.05
        assert main["cameras"][record["meta"]["picture_of"]]["framing_p90_px"] <= 5.0


@pytest.mark.slow
def test_an_orbit_crossing_a_dollys_line_of_sight_flies_on_with_the_visibility_term_on():
    # the orbit passes between the dolly and the actor: it must not stop there to stay out of the picture
    for seed in range(8):
        record = run_case("orbit", seed, None, compiled=False, pictures=False, only=("main", "visibility-off"))
        off = record["runs"]["visibility-off"]["scores"]
        if off["cameras"]["dolly"]["sees_other"] > 0.05:      # a case where the orbiter does cross the dolly's picture
            break
    else:
        pytest.fail("no drawn orbit crosses the dolly's picture")
    on = record["runs"]["main"]["scores"]["cameras"]["orbit"]["move"]
    free = record["runs"]["visibility-off"]["scores"]["cameras"]["orbit"]["move"]
    assert on["ratio"] >= 0.9 and on["stall_s"] <= 2.0
    assert on["arc_m"] >= 0.95 * free["arc_m"]


@pytest.mark.slow
def test_the_input_rate_cost_makes_the_cut_smoother():
    from studio.evaluation.evaluate import parse_override

    def jerk(overrides):
        record = run_case("mixed", 2, None, compiled=False, pictures=False, only=("main",), overrides=overrides)
        cams = record["runs"]["main"]["scores"]["cameras"].values()
        return sorted(c["smoothness"]["camera_jerk_rms"] for c in cams)[len(cams) // 2]

    smooth = jerk(())
    rough = jerk([parse_override("weights.input_rate=[0, 0, 0, 0, 0, 0]")])
    assert smooth < 0.5 * rough, (smooth, rough)
