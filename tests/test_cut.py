"""The cut's editor rules on pictures whose answer is known, and its figures on a flown shot."""

from __future__ import annotations

import math

import pytest

from studio.cut import BETTER_BY, CLEAN_PX, Cutter, Picture, clean_shares, cut_log, on_air, score

DT = 0.05
AHEAD = (1.0, 0.0, 0.0)
ACROSS = (0.0, 1.0, 0.0)                                                  # 90 degrees from AHEAD
NEAR = (math.cos(math.radians(10)), math.sin(math.radians(10)), 0.0)     # 10 degrees from AHEAD


def pic(camera, px=5.0, drones=0, axis=AHEAD, speed=0.0):
    return Picture(camera, (px,), drones, 0, speed, axis)


def test_a_clean_picture_scores_above_any_other_and_its_framing_ranks_it():
    assert pic("a").clean and not pic("a", drones=1).clean and not pic("a", px=CLEAN_PX + 1).clean
    assert not Picture("a", (), 0).clean   # a camera framing nobody is not a clean picture of the shot
    assert score(pic("a", px=39.0)) > score(pic("b", px=0.0, drones=1))
    assert score(pic("a", px=2.0)) > score(pic("b", px=30.0)) > score(pic("c", px=80.0))
    assert score(pic("a")) > score(pic("a", speed=3000.0))          # motion blur costs
    assert score(Picture("a", (math.inf,), 0)) < score(pic("b", px=150.0))


def test_the_first_shot_is_the_best_picture_and_a_shot_is_held_its_minimum():
    c = Cutter(["a", "b"], min_hold_s=1.5)
    first = c.step(0.0, {"a": pic("a", drones=1), "b": pic("b")})
    assert first.camera == "b" and first.t == 0.0 and "best" in first.reason
    for k in range(1, 40):   # now a is clean and b has a drone in view: b stays on air until 1.5 s
        t = k * DT
        entry = c.step(t, {"a": pic("a", axis=ACROSS), "b": pic("b", drones=1)})
        if entry is not None:
            break
    assert entry.camera == "a" and entry.t == pytest.approx(1.5)
    assert "another drone in b's picture" in entry.reason and "a's is clean" in entry.reason


def test_it_cuts_only_to_a_clearly_better_picture_and_not_along_the_same_line():
    c = Cutter(["a", "b"], min_hold_s=0.0)
    c.step(0.0, {"a": pic("a", px=20.0), "b": pic("b", px=30.0, axis=ACROSS)})
    assert c.on_air == "a"
    # b a little better: no cut (the better_by margin)
    assert c.step(DT, {"a": pic("a", px=20.0), "b": pic("b", px=18.0, axis=ACROSS)}) is None
    assert score(pic("b", px=0.0)) - score(pic("a", px=20.0)) < BETTER_BY   # both clean: framing alone
    # b clean, a not, but b looks along nearly the same line: the rescue is still taken
    rescue = c.step(2 * DT, {"a": pic("a", px=20.0, drones=1), "b": pic("b", px=5.0, axis=NEAR)})
    assert rescue is not None and rescue.camera == "b"
    # b clearly better than a, both clean: no jump cut along nearly the same line...
    c2 = Cutter(["a", "b"], min_hold_s=0.0)
    c2.step(0.0, {"a": pic("a", px=38.0), "b": pic("b", px=39.0, axis=NEAR)})
    assert c2.on_air == "a"
    assert c2.step(DT, {"a": Picture("a", (38.0,), 0, 0, 1500.0, AHEAD), "b": pic("b", px=1.0, axis=NEAR)}) is None
    # ...but across it, yes
    cut = c2.step(2 * DT, {"a": Picture("a", (38.0,), 0, 0, 1500.0, AHEAD), "b": pic("b", px=1.0, axis=ACROSS)})
    assert cut is not None and cut.camera == "b" and "clearly better" in cut.reason


def test_the_director_takes_a_camera_and_hands_back():
    c = Cutter(["a", "b"], min_hold_s=1.5)
    c.step(0.0, {"a": pic("a"), "b": pic("b", drones=1)})
    c.take("b")
    taken = c.step(DT, {"a": pic("a"), "b": pic("b", drones=1)})
    assert taken.camera == "b" and taken.reason == "the director took it"
    for k in range(2, 100):   # it stays there, however bad, while taken
        assert c.step(k * DT, {"a": pic("a"), "b": pic("b", drones=1)}) is None
    c.release()
    back = c.step(100 * DT, {"a": pic("a", axis=ACROSS), "b": pic("b", drones=1)})
    assert back is not None and back.camera == "a"
    with pytest.raises(KeyError, match="unknown camera"):
        c.take("z")
    with pytest.raises(ValueError):
        Cutter([])


def test_clean_shares_count_the_picture_on_air_and_the_best_single_camera():
    # a is clean for the first half, b for the second: a cut can have a clean picture all along, each camera half
    pictures = [{"a": pic("a", drones=0 if k < 50 else 1), "b": pic("b", drones=1 if k < 50 else 0, axis=ACROSS)}
                for k in range(100)]
    cut = cut_log(pictures, DT, ["a", "b"], min_hold_s=1.5)
    assert [e.camera for e in cut] == ["a", "b"] and cut[1].t == pytest.approx(50 * DT)
    share, best = clean_shares(cut, pictures, DT, ["a", "b"])
    assert share == 1.0 and best == 0.5
    assert on_air(cut, 100, DT)[49:51] == ["a", "b"]
    held = cut_log(pictures, DT, ["a", "b"], min_hold_s=10.0)   # a hold longer than the shot: never cuts
    assert [e.camera for e in held] == ["a"] and clean_shares(held, pictures, DT, ["a", "b"]) == (0.5, 0.5)


def test_a_shot_sets_the_minimum_hold_and_a_wrong_one_is_refused():
    from protocol.shot import ShotError, builtin_shot, loads_shot

    base = builtin_shot("demo").read_text(encoding="utf-8")
    assert loads_shot(base).cut.min_hold_s == 1.5
    assert loads_shot(base + "\n[cut]\nmin_hold_s = 3.0\n").cut.min_hold_s == 3.0
    with pytest.raises(ShotError, match="min_hold_s"):
        loads_shot(base + "\n[cut]\nmin_hold_s = -1.0\n")
