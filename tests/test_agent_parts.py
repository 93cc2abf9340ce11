"""The agent's pure parts, tested directly: the failsafe policy (agent/failsafe.py) and the causal inbox (agent/inbox.py).

The policy has no clock (time passed in) and no I/O; the inbox is filled and read on real threads, as Zenoh's
callback threads and a turn do in the agent service.
"""

from __future__ import annotations

import math
import threading
import time

import msgspec
import pytest

from agent.failsafe import MOCAP_STALE_S, FailsafePolicy, HeldBack, Hover, Land
from agent.inbox import Inbox
from helpers import shipped
from protocol.messages import MocapMsg, PlanMsg
from vehicle import model

W, L = 0.2, 10.0   # watchdog and land-after, s


def flying(**kw) -> FailsafePolicy:
    p = FailsafePolicy(watchdog_s=W, land_after_s=L, **kw)
    p.heard(100.0)
    p.planned()
    return p


# --------------------------------------------------------------------------- the failsafe policy
def test_nothing_happens_before_the_first_turn_however_quiet():
    p = FailsafePolicy(watchdog_s=W, land_after_s=L, land_below_pct=20.0)
    assert p.watchdog(1e6, battery_percent=1.0) is None
    assert p.coordinator(False, 5.0) is None
    assert p.hover("anything") is None


def test_quiet_for_the_watchdog_hovers_then_lands_after_land_after():
    p = flying()
    assert p.watchdog(100.0 + W * 0.9) is None
    assert p.watchdog(100.0 + W * 1.1) == Hover(f"no token or tick for {W:.2f} s")
    assert p.watchdog(100.0 + W * 1.2) == Hover(f"no token or tick for {W:.2f} s")   # the link did not take it
    p.hovered()
    assert p.watchdog(100.0 + W * 1.3) is None          # hovering: nothing more until land-after
    assert p.watchdog(100.0 + L * 0.99) is None
    assert p.watchdog(100.0 + L * 1.01) == Land(f"no token or tick for {L:g} s")
    assert p.status == "landing" and p.landing_commanded
    assert p.watchdog(100.0 + L * 2) is None            # landed once


def test_the_token_back_in_time_plans_again_and_resets_the_clock():
    p = flying()
    p.hovered()
    p.heard(105.0)
    p.planned()
    assert not p.hovering
    assert p.watchdog(105.0 + W * 0.5) is None
    assert p.watchdog(105.0 + L * 1.01) == Hover(f"no token or tick for {W:.2f} s")   # hover first, never land at once


def test_a_low_battery_lands_once_and_only_while_flying():
    p = FailsafePolicy(watchdog_s=W, land_after_s=L, land_below_pct=20.0)
    assert p.watchdog(0.0, battery_percent=5.0) is None
    p.heard(0.0)
    p.planned()
    assert p.watchdog(0.01, battery_percent=20.0) is None
    assert p.watchdog(0.01, battery_percent=None) is None
    assert p.watchdog(0.01, battery_percent=19.5) == Land("battery 19.5 % below the floor of 20 %")
    assert p.watchdog(0.02, battery_percent=3.0) is None
    assert flying().watchdog(100.01, battery_percent=1.0) is None   # no floor set


def test_the_coordinator_vanishing_hovers_now_or_after_the_turn():
    p = flying()
    assert p.coordinator(True, 101.0) is None and p.coordinator_seen
    assert p.after_turn() is None
    assert p.coordinator(False, 101.5) == Hover("the coordinator's liveliness token vanished")
    # the hover could not be commanded (a turn held the lock): the turn's end asks for it
    assert p.after_turn() == Hover("the coordinator is gone")
    p.hovered()
    assert p.after_turn() is None


def test_a_lost_link_or_stale_mocap_holds_the_turn_back_and_says_so_once():
    p = flying()
    fresh = {"a1": 4.9, "a2": 5.0}
    assert p.held_back(link_ok=True, t=5.0, newest_mocap=fresh) is None
    assert p.held_back(link_ok=False, t=5.0, newest_mocap=fresh) == HeldBack("link-lost", True, None)
    assert p.held_back(link_ok=False, t=5.05, newest_mocap=fresh) == HeldBack("link-lost", False, None)
    p.planning()
    assert p.status is None
    stale = {"a1": 5.0 - MOCAP_STALE_S - 0.01, "a2": 5.0}
    assert p.held_back(link_ok=True, t=5.0, newest_mocap=stale) == HeldBack("mocap-stale", True,
                                                                           Hover("motion capture stale"))
    assert p.status == "mocap-stale"
    assert p.held_back(link_ok=True, t=5.05, newest_mocap=stale).new is False
    # no capture yet at the start of a shot is not stale (nothing to go stale), only after MOCAP_STALE_S
    assert p.held_back(link_ok=True, t=0.5, newest_mocap={"a1": -math.inf}) is None
    assert p.held_back(link_ok=True, t=1.5, newest_mocap={"a1": -math.inf}).why == "mocap-stale"
    assert p.held_back(link_ok=True, t=5.0, newest_mocap={}) is None   # a shot without subjects


def test_a_landing_status_outlives_a_held_back_turn_and_planning():
    p = flying()
    assert p.land("low battery") == Land("low battery")
    got = p.held_back(link_ok=False, t=3.0, newest_mocap={})
    assert got == HeldBack("link-lost", False, None) and p.status == "landing"
    p.planning()
    assert p.status == "landing"
    assert p.land("again") is None


def test_an_operator_or_planner_landing_is_sent_once_and_blocks_a_failsafe_one():
    p = flying()
    assert p.take_landing() is True
    assert p.take_landing() is False
    assert p.land("quiet") is None and p.status is None   # not a failsafe landing: the monitor says no "landing"


# --------------------------------------------------------------------------- the causal inbox
@pytest.fixture(scope="module")
def shot():
    return shipped("fig7-four-drones")


def plan_msg(shot, drone: str, tick: int, **kw) -> PlanMsg:
    n = shot.horizon
    d = shot.drone(drone)
    x = model.hover_state(d.start, d.yaw, d.gimbal_tilt)
    fields = dict(drone=drone, tick=tick, t0=tick * shot.dt, dt=shot.dt, n=n,
                  states=[float(v) for v in x] * (n + 1), inputs=[0.0] * (n * model.NU),
                  theta=[0.0] * (n + 1), radius_m=d.radius)
    fields.update(kw)
    return PlanMsg(**fields)


def later(delay_s: float, fn, *args) -> threading.Thread:
    th = threading.Thread(target=lambda: (time.sleep(delay_s), fn(*args)), daemon=True)
    th.start()
    return th


def test_a_turn_waits_for_the_plan_of_a_drone_that_held_the_token_this_tick(shot):
    box = Inbox(shot, "cam2")
    key = "skyrail/x/plan/cam1"
    box.on_plan(key, plan_msg(shot, "cam1", 6))
    th = later(0.15, box.on_plan, key, plan_msg(shot, "cam1", 7))   # its plan of tick 7 comes late
    t0 = time.monotonic()
    box.gather(0.35, {"cam1": 7}, wait_s=5.0, mocap=False)
    waited = time.monotonic() - t0
    th.join()
    plans, used = box.plans()
    assert used == {"cam1": 7} and waited >= 0.14 and box.counters.plans_late == 0
    assert plans["cam1"].states.shape == (shot.horizon + 1, model.NX)
    assert plans["cam1"] is box.plans()[0]["cam1"]   # converted once


def test_a_plan_that_does_not_come_is_waited_for_once_then_planned_around(shot):
    box = Inbox(shot, "cam2")
    box.on_plan("skyrail/x/plan/cam1", plan_msg(shot, "cam1", 6))
    box.gather(0.35, {"cam1": 7}, wait_s=0.05, mocap=False)
    assert box.counters.plans_late == 1 and box.lagging == {"cam1": 7}
    t0 = time.monotonic()
    box.gather(0.35, {"cam1": 7}, wait_s=5.0, mocap=False)   # the same tick: not waited for again
    assert time.monotonic() - t0 < 1.0 and box.counters.plans_late == 1
    assert box.plans()[1] == {"cam1": 6}


def test_plans_of_no_drone_on_a_wrong_key_or_insane_are_counted_and_ignored(shot):
    box = Inbox(shot, "cam2")
    box.on_plan("skyrail/x/plan/cam2", plan_msg(shot, "cam2", 1))          # its own: not kept, not counted
    box.on_plan("skyrail/x/plan/cam3", plan_msg(shot, "cam1", 1))          # cam1's plan on cam3's key
    stranger = msgspec.structs.replace(plan_msg(shot, "cam1", 1), drone="cam9")
    box.on_plan("skyrail/x/plan/cam9", stranger)
    box.on_plan("skyrail/x/plan/cam1", plan_msg(shot, "cam1", 1, radius_m=9.0))   # a forged radius
    box.on_plan("skyrail/x/plan/cam1", plan_msg(shot, "cam1", 1, t0=math.nan))
    assert box.counters.foreign_plans == 2 and box.counters.insane_plans == 2
    assert box.plans() == ({}, {})


def test_this_ticks_mocap_is_waited_for_once_the_scene_publishes_it(shot):
    box = Inbox(shot, "cam1")
    subjects = [s.name for s in shot.subjects]
    assert box.gather(0.0, {}, wait_s=0.05, plans=False) == {}   # the scene publishes none yet: not waited for
    assert box.counters.mocap_missing == 1 and not box.mocap_active
    threads = [later(0.1, box.on_mocap, MocapMsg(name=s, t=0.05, position=(1.0, 2.0, 1.7))) for s in subjects]
    got = box.gather(0.05, {}, wait_s=5.0, plans=False, scene=True)   # the token says the scene published
    for th in threads:
        th.join()
    assert sorted(got) == sorted(subjects) and box.mocap_active and box.counters.mocap_missing == 1
    assert box.newest_mocap_times() == {s: 0.05 for s in subjects}
    # the scene published last tick: this tick's capture is waited for (bounded) even without the token's word
    t0 = time.monotonic()
    assert box.gather(0.10, {}, wait_s=0.1, plans=False) == {}
    assert time.monotonic() - t0 >= 0.09 and box.counters.mocap_missing == 2


def test_a_fix_of_the_drone_itself_is_a_position_fix_taken_once(shot):
    box = Inbox(shot, "cam1")
    box.on_mocap(MocapMsg(name="cam1", t=0.1, position=(0.5, 0.5, 2.0)))
    box.on_mocap(MocapMsg(name="stranger", t=0.1, position=(0.0, 0.0, 0.0)))   # no subject of the shot: dropped
    assert box.take_position_fix() == (0.5, 0.5, 2.0)
    assert box.take_position_fix() is None
    assert all(t == -math.inf for t in box.newest_mocap_times().values())


def test_a_late_capture_is_its_ticks_by_at_and_its_age_by_its_stamp(shot):
    """A simulated capture 100 ms late (agent.world): stamped when taken, published for the tick (``at``)."""
    box = Inbox(shot, "cam1")
    for s in shot.subjects:
        box.on_mocap(MocapMsg(name=s.name, t=0.9, at=1.0, position=(1.0, 2.0, 1.7)))
    got = box.gather(1.0, {}, wait_s=0.05, plans=False, scene=True)
    assert sorted(got) == sorted(s.name for s in shot.subjects) and box.counters.mocap_missing == 0
    assert all(m.tick_t == 1.0 and m.t == 0.9 for m in got.values())
    assert box.newest_mocap_times() == {s.name: 0.9 for s in shot.subjects}   # staleness from the stamp
