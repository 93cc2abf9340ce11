"""The cut's editor rules on pictures whose answer is known, and its figures on a flown shot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from studio.measure.cut import BETTER_BY, CLEAN_PX, Cutter, Picture, clean_shares, cut_log, on_air, score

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


def test_the_first_shot_is_one_that_framed_as_wanted_holds_no_other_drone():
    """At the start the cameras are still turning onto their actors: of two pictures neither clean, the first shot is
    the one that will hold no other drone once framed, though the other frames its actor better now; a camera that
    would have a drone in view either way, or whose framed picture is not known, comes after it."""
    c = Cutter(["a", "b"], min_hold_s=1.5)
    first = c.step(0.0, {"a": Picture("a", (150.0,), 0, drones_if_framed=1),
                         "b": Picture("b", (300.0,), 0, drones_if_framed=0)})
    assert first.camera == "b" and "no other drone in it once framed" in first.reason
    c = Cutter(["a", "b"], min_hold_s=1.5)
    assert c.step(0.0, {"a": Picture("a", (150.0,), 0, drones_if_framed=None),
                        "b": Picture("b", (300.0,), 0, drones_if_framed=0)}).camera == "b"
    c = Cutter(["a", "b"], min_hold_s=1.5)   # neither known: the best picture, as before
    assert c.step(0.0, {"a": Picture("a", (150.0,), 0), "b": Picture("b", (300.0,), 0)}).camera == "a"
    c = Cutter(["a", "b"], min_hold_s=0.0)   # only the first shot: later cuts go by the pictures on air
    c.step(0.0, {"a": pic("a", drones=1), "b": pic("b", axis=ACROSS)})
    entry = c.step(DT, {"a": Picture("a", (5.0,), 0, drones_if_framed=2), "b": pic("b", drones=1, axis=ACROSS)})
    assert entry.camera == "a"


def test_the_first_shot_is_the_picture_that_soonest_holds_no_other_drone_once_framed():
    """Of the opening pictures, the one whose framed picture is soonest free of other drones comes on air, before one
    that holds none at the plans' end but later, and before a better picture now; unknown counts as never."""
    def first(*pics):
        return Cutter([p.camera for p in pics], min_hold_s=1.5).step(0.0, {p.camera: p for p in pics})

    late = Picture("late", (100.0,), 0, drones_if_framed=0, clean_in_s=1.0)
    soon = Picture("soon", (300.0,), 1, drones_if_framed=1, clean_in_s=0.2)
    never = Picture("never", (5.0,), 1, drones_if_framed=1, clean_in_s=math.inf)
    entry = first(late, soon, never)
    assert entry.camera == "soon" and "once framed, in 0.2 s" in entry.reason
    assert first(late, never).camera == "late"
    assert first(never, Picture("unknown", (300.0,), 0, drones_if_framed=0)).camera == "unknown"   # by the plans' end


def test_a_picture_knows_how_soon_it_holds_no_other_drone_once_framed():
    """``clean_in_s`` on geometry whose answer is known: a camera half a turn from its actor needs that turn at the
    yaw rate; one already on its actor is clean at once, or when the drone in front of it has flown out as its plan
    says (the plans' end), or never within the plans if that drone stays."""
    from types import SimpleNamespace

    from protocol.shot import builtin_shot, load_shot
    from studio.measure.pictures import PictureMaker, plans_lead_s, turn_rates_of
    from vehicle import model

    shot = load_shot(builtin_shot("fig7-four-drones"))
    cam = shot.camera
    centre = SimpleNamespace(subject="kim", screen=(cam.cx / cam.width, cam.cy / cam.height), weight=1.0)
    yaw_rate, gimbal_rate = turn_rates_of(shot)
    lead = plans_lead_s(shot)
    assert lead == pytest.approx(1.0)
    actor = {"kim": [4.0, 1.0, 1.2]}
    alone = PictureMaker(cam, ["a"], {"a": 0.4}, [], DT, turn_rates=(yaw_rate, gimbal_rate), lead_s=lead)
    away = {"a": model.hover_state((0.0, 0.0, 2.0), math.pi, 0.0)}
    turn_s = max((math.pi - math.atan2(1.0, 4.0)) / yaw_rate, math.atan2(0.8, math.hypot(4.0, 1.0)) / gimbal_rate)
    got = alone.at(away, {"a": [centre]}, actor, ahead={"a": (0.0, 0.0, 2.0)}, subjects_ahead=actor)["a"]
    assert got.clean_in_s == pytest.approx(turn_s, rel=1e-3) and turn_s > lead

    pair = PictureMaker(cam, ["a", "b"], {"a": 0.4, "b": 0.4}, [], DT, turn_rates=(yaw_rate, gimbal_rate), lead_s=lead)
    ahead = {"kim": [4.0, 0.0, 2.0]}
    facing = {"a": model.hover_state((0.0, 0.0, 2.0), 0.0, 0.0), "b": model.hover_state((2.0, 0.0, 2.0), 0.0, 0.0)}
    framing = {"a": [centre], "b": []}

    def clean_in(b_end, states=facing):
        return pair.at(states, framing, ahead, ahead={"a": (0.0, 0.0, 2.0), "b": b_end},
                       subjects_ahead=ahead)["a"].clean_in_s

    assert clean_in((2.0, -8.0, 2.0)) == pytest.approx(lead)   # b flies out of the way: clean at the plans' end
    assert clean_in((2.0, 0.0, 2.0)) == math.inf                # b stays in front
    behind = dict(facing, b=model.hover_state((-3.0, 0.0, 2.0), 0.0, 0.0))
    assert clean_in((-3.0, 0.0, 2.0), behind) == pytest.approx(0.0, abs=1e-6)   # nothing in the way: at once
    plain = PictureMaker(cam, ["a", "b"], {"a": 0.4, "b": 0.4}, [], DT)            # no turn rates: not known
    assert plain.at(facing, framing, ahead)["a"].clean_in_s is None
    assert pair.at(facing, framing, ahead, framed=False)["a"].clean_in_s is None


def test_a_picture_knows_the_drones_it_will_hold_once_framed():
    """A camera looking away from its actor, with another drone 2 m beyond the actor: its picture holds no drone now
    and one once turned to put the actor where the shot wants it; the turned camera frames the actor on its mark."""
    from types import SimpleNamespace

    from protocol.shot import builtin_shot, load_shot
    from studio.measure.pictures import PictureMaker
    from vehicle import model
    from vehicle.camera import pixel_error

    shot = load_shot(builtin_shot("fig7-four-drones"))
    maker = PictureMaker(shot.camera, ["a", "b"], {"a": 0.4, "b": 0.4}, [], DT)
    actor = [4.0, 1.0, 1.2]
    sp = SimpleNamespace(subject="kim", screen=(0.6, 0.55), weight=1.0)
    states = {"a": model.hover_state((0.0, 0.0, 2.0), math.pi, 0.0), "b": model.hover_state((6.0, 1.5, 1.0), 0.0, 0.0)}
    pics = maker.at(states, {"a": [sp], "b": []}, {"kim": actor})
    assert pics["a"].drones_in_view == 0 and pics["a"].drones_if_framed == 1
    assert pics["b"].drones_if_framed is None                      # it frames nobody
    framed = maker._framed(states["a"], [sp], {"kim": actor})
    assert pixel_error(framed, actor, sp.screen, maker.intr) < 1.0
    away = {"a": states["a"], "b": model.hover_state((-6.0, 0.0, 2.0), 0.0, 0.0)}   # now behind it: out of the picture
    assert maker.at(away, {"a": [sp], "b": []}, {"kim": actor})["a"].drones_if_framed == 0


def test_a_picture_knows_the_drones_its_plan_says_it_will_hold():
    """With where the plans end (``ahead``) and where the actors will be then (``subjects_ahead``), the opening picture
    is the camera turned from its plan's end onto its actor's coming place, every other drone where its own plan
    ends: a drone now beyond the actor that plans to get out of the way is not counted, one that plans to stay is,
    an actor walking away from it takes the picture off it; a camera without a plan falls back to turning now."""
    from types import SimpleNamespace

    from protocol.shot import builtin_shot, load_shot
    from studio.measure.pictures import PictureMaker, subjects_ahead
    from vehicle import model

    shot = load_shot(builtin_shot("fig7-four-drones"))
    maker = PictureMaker(shot.camera, ["a", "b"], {"a": 0.4, "b": 0.4}, [], DT)
    actor = {"kim": [4.0, 1.0, 1.2]}
    sp = SimpleNamespace(subject="kim", screen=(0.6, 0.55), weight=1.0)
    states = {"a": model.hover_state((0.0, 0.0, 2.0), math.pi, 0.0), "b": model.hover_state((6.0, 1.5, 1.0), 0.0, 0.0)}
    framing = {"a": [sp], "b": []}

    def opening(ahead, later=actor):
        return maker.at(states, framing, actor, ahead=ahead, subjects_ahead=later)["a"].drones_if_framed

    assert opening(None) == 1                                                  # turned now: b beyond the actor
    assert opening({"a": (0.5, 0.0, 2.0), "b": (6.0, -8.0, 1.0)}) == 0        # b plans to get out of the way
    assert opening({"a": (0.5, 0.0, 2.0), "b": (6.0, 1.5, 1.0)}) == 1         # b plans to stay
    assert opening({"a": (0.5, 0.0, 2.0)}) == 1                                # b has no plan: where it is
    walking = subjects_ahead(actor, {"kim": (0.0, -5.0, 0.0)}, 1.0)           # the actor walks 5 m off the line
    assert walking["kim"].tolist() == [4.0, -4.0, 1.2]
    assert opening({"a": (0.5, 0.0, 2.0), "b": (6.0, 1.5, 1.0)}, walking) == 0
    assert opening({"b": (6.0, -8.0, 1.0)}) == 1                               # a has no plan: turned now
    assert maker.at(states, framing, actor, framed=False, ahead={"a": (0.5, 0.0, 2.0)},
                    subjects_ahead=actor)["a"].drones_if_framed is None


def test_the_flown_log_keeps_each_plans_last_state(four_cameras):
    """Every turn's record carries its plan's last state (``TraceMsg.plan_end``), the log keeps it, and it is the
    end of the planned positions."""
    shot, log = four_cameras
    for d in log.drones:
        assert len(d.plan_end) == len(d.plans) == shot.ticks
        for end, plan in zip(d.plan_end, d.plans):
            assert end is not None and end.shape == (10,)
            assert np.allclose(end[:3], plan[-1])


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


# --------------------------------------------------------------------------- the live cut
@pytest.fixture(scope="module")
def four_cameras():
    """fig7's four cameras flown 4 s on the ideal twin: a cut of more than one shot."""
    import msgspec

    from agent.simulate import run_shot
    from protocol.shot import builtin_shot, load_shot

    shot = load_shot(builtin_shot("fig7-four-drones"))
    shot = msgspec.structs.replace(shot, duration=4.0)
    return shot, run_shot(shot)


def feed(lc, shot, log, ticks, *, start=0, order=None, skip=(), late_mocap=False):
    """The traces and motion capture of a flown log, as the scene hears them (``order``: the drones' order within
    a tick; ``skip``: (drone, tick) turns that never come)."""
    out = []
    names = order or [d.name for d in log.drones]
    by_name = {d.name: d for d in log.drones}

    def mocap(k):
        for s in shot.subjects:
            out.extend(lc.mocap(s.name, k * shot.dt, log.subjects[s.name][k], s.velocity(k * shot.dt)))

    for k in range(start, ticks):
        if not late_mocap:
            mocap(k)
        for n in names:
            d = by_name[n]
            if (n, k) in skip:
                continue
            fr = [(sp.subject, sp.screen[0], sp.screen[1], sp.distance_m, sp.weight) for sp in d.framing[k]]
            out.extend(lc.trace(n, k, d.states[k + 1], fr, d.plan_end[k]))
        if late_mocap:
            mocap(k)
    return out


def test_the_live_cut_is_the_reports_cut_of_the_same_flight(four_cameras):
    from studio.measure.live_cut import LiveCut
    from studio.measure.metrics import cut_of

    shot, log = four_cameras
    report, _, _ = cut_of(shot, log)
    assert len(report) >= 2   # a cut to speak of
    for kwargs in ({}, {"order": ["cam4", "cam2", "cam1", "cam3"]}, {"late_mocap": True}):
        lc = LiveCut(shot)
        live = feed(lc, shot, log, shot.ticks, **kwargs)
        assert [e.as_dict() for e in live] == [e.as_dict() for e in report], kwargs
        assert lc.pictures == shot.ticks and lc.next_tick == shot.ticks   # the last moment too, with no tick after it


def test_the_live_cut_waits_for_every_drone_and_holds_one_that_did_not_plan(four_cameras):
    from studio.measure.live_cut import LiveCut

    shot, log = four_cameras
    lc = LiveCut(shot)
    feed(lc, shot, log, 3, skip={("cam3", 2)})
    assert lc.next_tick == 2                       # tick 2 waits for cam3's turn
    d3 = next(d for d in log.drones if d.name == "cam3")
    fr = [(sp.subject, sp.screen[0], sp.screen[1], sp.distance_m, sp.weight) for sp in d3.framing[3]]
    for s in shot.subjects:                        # the actors of sample 3, the moment tick 2 pictures
        lc.mocap(s.name, 3 * shot.dt, log.subjects[s.name][3])
    assert lc.next_tick == 2
    lc.trace("cam3", 3, d3.states[4], fr)          # cam3's next turn: tick 2 is cut with cam3 held
    assert lc.next_tick == 3 and lc.pictures == 3
    assert lc.trace("cam3", 1, d3.states[2], fr) == []   # a turn older than the cut is dropped
    assert lc.trace("nobody", 5, d3.states[2], fr) == [] and lc.mocap("ghost", 0.5, (0, 0, 0)) == []


def test_the_director_takes_a_camera_in_the_live_cut_and_hands_back(four_cameras):
    from studio.measure.cut import cut_log
    from studio.measure.live_cut import LiveCut
    from studio.measure.metrics import pictures_of

    shot, log = four_cameras
    lc = LiveCut(shot)
    first = feed(lc, shot, log, 10)
    assert len(first) == 1 and lc.taken is None and lc.next_tick == 9
    other = next(c for c in lc.cameras if c != lc.on_air)
    lc.take(other)
    taken = feed(lc, shot, log, 30, start=10)
    assert [(e.t, e.camera, e.reason) for e in taken] == [(pytest.approx(9 * shot.dt), other, "the director took it")]
    lc.release()   # handed back: the automatic cut goes on from there, under its rules
    rest = feed(lc, shot, log, shot.ticks, start=30)
    assert lc.taken is None and all(e.reason != "the director took it" for e in rest)
    auto = cut_log(pictures_of(shot, log), shot.dt, lc.cameras, min_hold_s=shot.cut.min_hold_s)
    assert [e.camera for e in first] == [auto[0].camera]
    with pytest.raises(KeyError):
        lc.take("nobody")


def test_the_scene_answers_the_directors_cut_commands_and_refuses_bad_ones():
    from protocol.runtime import CutCmd, CutStatus, decode_ext, encode_ext
    from protocol.shot import builtin_shot, load_shot
    from protocol.zenoh_glue import ZenohConfig
    from studio.run.scene import Scene, SceneConfig

    scene = Scene(SceneConfig(load_shot(builtin_shot("demo")), ZenohConfig()))
    st = scene.cut_command(CutCmd(action="take", camera="cam2"))
    assert st.applied and st.taken == "cam2" and scene.cut.taken == "cam2"
    for bad, why in ((CutCmd(action="take", camera="cam9"), "no camera 'cam9'"), (CutCmd(action="jump"), "unknown action"),
                     (None, "not a cut command")):
        st = scene.cut_command(bad)
        assert not st.applied and why in st.reason and st.taken == "cam2"   # refused: nothing changed
    st = scene.cut_command(CutCmd(action="release"))
    assert st.applied and st.taken is None and scene.counters["cut_commands"] == 2
    # the answer goes back on the wire, and garbage on the wire is a refusal, not a crash
    assert decode_ext(encode_ext(st), CutStatus) == st
    assert decode_ext(b"\x93garbage", CutCmd) is None


def test_the_studio_shows_the_cut_it_hears_and_what_the_director_took():
    from protocol.runtime import CutMsg, CutStatus
    from protocol.shot import builtin_shot, load_shot
    from studio.director.live_scene import program_markdown
    from studio.live.scene import Change, LiveScene

    live = LiveScene(load_shot(builtin_shot("demo")))
    assert live.on_air is None and "no cut yet" in program_markdown(live)
    assert live.on_message(CutMsg(t=0.0, tick=0, camera="cam1", reason="the best picture (clean)")) == [Change("cut")]
    assert live.on_air == "cam1" and "cam1 since 0.00 s (automatic cut)" in program_markdown(live)
    live.on_message(CutStatus(applied=True, taken="cam2", on_air="cam1", cut=list(live.cut)))
    assert "the director took cam2: on air from the next moment" in program_markdown(live)
    live.on_message(CutMsg(t=1.0, tick=20, camera="cam2", reason="the director took it", taken=True))
    assert live.on_air == "cam2" and "(taken by the director)" in program_markdown(live)
    assert live.on_message(CutMsg(t=0.5, tick=10, camera="cam1", reason="late")) == []   # an old one arriving late
    assert live.on_air == "cam2" and len(live.cut) == 2
    live.on_message(CutStatus(applied=True, taken=None, on_air="cam2", cut=list(live.cut)))
    assert "(automatic cut)" in program_markdown(live)
