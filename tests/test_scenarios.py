"""The scenario generator of ``skyrail eval``: every family draws fair, loadable, reproducible shots."""

from __future__ import annotations

import copy

import msgspec
import numpy as np
import pytest

from protocol.shot import builtin_shot, builtin_shot_names, load_shot, loads_shot
from protocol.shot_toml import dumps, shot_to_dict
from studio.evaluation.scenarios import FAMILIES, Dropped, check, generate, meetings_of, variants_of


@pytest.mark.parametrize("family", list(FAMILIES))
def test_every_family_draws_fair_loadable_and_reproducible_shots(family):
    seen = set()
    for seed in range(4):
        case = generate(family, seed)
        assert check(case.shot) == []                          # every goal attainable, nothing starts inside
        shot = loads_shot(dumps(case.shot), f"{family}/{seed}")  # the written TOML is a valid shot file
        assert len(shot.drones) >= 1 and shot.subjects
        for v in variants_of(case):
            loads_shot(dumps(case.variant(v)))
        assert generate(family, seed).shot == case.shot        # the seed decides everything
        assert all(isinstance(why, str) and why for why in case.dropped)
        seen.add(dumps(case.shot))
    assert len(seen) == 4                                       # and seeds differ


def test_the_families_draw_what_their_scene_is_about():
    swap = generate("swap", 0)
    a, b = swap.shot["drones"]
    assert np.allclose(a["rail"][0], b["rail"][-1]) and np.allclose(a["rail"][-1], b["rail"][0])   # one line, both ways
    assert swap.meta["meetings"] == [["east", "west"]]
    for seed in range(6):
        n = len(generate("crossing", seed).shot["drones"])
        assert 2 <= n <= 4
        mixed = generate("mixed", seed).shot
        assert 3 <= len(mixed["drones"]) <= 5
    kinds = {generate("orbit", s).meta["rail_kind"] for s in range(24)}
    assert {"closed", "arc", "near-closed"} <= kinds
    closed = next(generate("orbit", s) for s in range(24) if generate("orbit", s).meta["rail_kind"] == "closed")
    orbiter = next(d for d in closed.shot["drones"] if d["name"] == "orbit")
    assert orbiter["closed"] is True and orbiter["speed"] > 0
    occ = generate("occlusion", 0)
    assert occ.meta["in_the_way"] == "near" and occ.meta["picture_of"] == "far"
    faces_away = sum(1 for s in range(10) for d in generate("cross", s).shot["drones"]
                     if _facing_away(d, generate("cross", s).shot))
    assert faces_away >= 1                                      # start headings facing away are drawn too


def _facing_away(drone, shot):
    subj = next(s for s in shot["subjects"] if s["name"] == drone["framing"][0]["subject"])
    to = np.array(subj["path"][0][1:3]) - np.array(drone["start"][:2])
    heading = np.array([np.cos(drone["yaw"]), np.sin(drone["yaw"])])
    return float(heading @ to) < 0


BASE = {
    "name": "check", "duration": 10.0,
    "subjects": [{"name": "a", "radii": [0.5, 0.5, 1.0], "path": [[0.0, 0.0, 0.0, 1.0]]}],
    "drones": [{"name": "cam", "start": [0.0, -4.0, 2.0], "rail": [[-3.0, -4.0, 2.0], [3.0, -4.0, 2.0]],
                "framing": [{"subject": "a", "screen": [0.5, 0.5], "distance": 4.2}]}],
}


def _with(drone=None, framing=None):
    shot = copy.deepcopy(BASE)
    shot["drones"][0].update(drone or {})
    shot["drones"][0]["framing"][0].update(framing or {})
    return shot


def test_the_checker_says_why_a_draw_is_unfair():
    assert check(BASE) == []
    assert any("out of the rail's reach" in w for w in check(_with(framing={"distance": 12.0})))
    assert any("screen target" in w for w in check(_with(framing={"screen": [0.97, 0.5]})))
    assert any("inside actor" in w for w in check(_with(drone={"start": [0.0, -0.3, 1.0],
                                                              "rail": [[-3.0, -0.3, 1.0], [3.0, -0.3, 1.0]]})))
    assert any("off its rail" in w for w in check(_with(drone={"start": [0.0, -6.0, 2.0]})))
    assert any("safety margin" in w for w in check(_with(framing={"distance": 0.9})))
    two = _with()
    two["subjects"].append({"name": "b", "radii": [0.5, 0.5, 1.0], "path": [[0.0, 2.0, 0.0, 1.0]]})
    two["drones"][0]["framing"] = [{"subject": "a", "screen": [0.3, 0.5], "distance": 4.2},
                                   {"subject": "b", "screen": [0.7, 0.5], "distance": 4.2}]
    assert any("two-shot" in w for w in check(two))       # a and b are in line: no heading puts them 40 % apart


def test_unknown_shipped_numbers_are_dropped_with_a_reason():
    with pytest.raises(Dropped, match="no shot number"):
        generate("shipped", 99)
    case = generate("shipped", builtin_shot_names().index("fig4-crossing"))
    assert case.meta["meetings"] == [["cam1", "cam2"]]
    assert generate("shipped", builtin_shot_names().index("fig6-mutual-visibility")).meta["meetings"] == []


@pytest.mark.parametrize("name", builtin_shot_names())
def test_a_shot_written_as_toml_reads_back_the_same(name):
    shot = load_shot(builtin_shot(name))
    again = loads_shot(dumps(shot_to_dict(shot)))
    assert msgspec.to_builtins(again) == msgspec.to_builtins(shot)


def test_meetings_are_pairs_whose_rails_come_close():
    shot = {"drones": [{"name": "a", "rail": [[0, 0, 2], [5, 0, 2]]}, {"name": "b", "rail": [[2, -3, 2], [2, 3, 2]]},
                       {"name": "c", "rail": [[0, 9, 2], [5, 9, 2]]}]}
    assert meetings_of(shot) == [["a", "b"]]
