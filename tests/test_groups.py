"""Parallel turns, their pure parts: the interaction graph (vehicle/reach.py), one ring per group (coordinator/groups.py)
and the agents' relay with several chains in one tick (agent/relay.py). No Zenoh, time passed in."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import protocol.messages as m
from agent.relay import TokenRelay, Turn
from coordinator.groups import GroupRing
from coordinator.ring import SendToken, TickComplete
from vehicle.reach import Reach, groups

REACH = Reach(speed_mps=3.0, horizon_s=1.1, margin_m=0.3, visibility_m=0.0)   # collision reach 0.8 + 0.6 + 6.6 = 8 m
RADII = {n: 0.4 for n in "abcdef"}


def test_drones_that_can_meet_within_the_horizon_are_one_group_in_the_shots_order():
    pos = {"a": (0, 0, 2), "b": (7.9, 0, 2), "c": (40, 0, 2), "d": (48, 0, 2), "e": (100, 0, 2)}
    assert groups("abcde", pos, RADII, REACH) == (("a", "b"), ("c", "d"), ("e",))
    # a chain of neighbours joins the far ends: a meets b, b meets c
    pos = {"a": (0, 0, 2), "b": (7, 0, 2), "c": (14, 0, 2)}
    assert groups("cab", pos, RADII, REACH) == (("c", "a", "b"),)
    assert groups("ab", {"a": (0, 0, 2), "b": (8.1, 0, 2)}, RADII, REACH) == (("a",), ("b",))
    # larger radii reach further
    assert groups("ab", {"a": (0, 0, 2), "b": (8.1, 0, 2)}, {"a": 0.5, "b": 0.5}, REACH) == (("a", "b"),)


def test_the_picture_reaches_further_than_a_collision_and_an_unknown_place_joins_everyone():
    seen = Reach(speed_mps=3.0, horizon_s=1.1, margin_m=0.3)   # the shot keeps cameras out of pictures
    pos = {"a": (0, 0, 2), "b": (25, 0, 2), "c": (70, 0, 2)}
    assert groups("abc", pos, RADII, seen) == (("a", "b"), ("c",))
    assert groups("abc", pos, RADII, REACH) == (("a",), ("b",), ("c",))
    assert groups("abc", {"a": (0, 0, 2), "c": (70, 0, 2)}, RADII, REACH) == (("a", "b", "c"),)
    assert groups("ab", {"a": (0, 0, 2), "b": (math.nan, 0, 2)}, RADII, REACH) == (("a", "b"),)


def test_a_shots_reach_comes_from_its_vehicle_horizon_and_options():
    from helpers import shipped

    shot = shipped("fig7-four-drones")
    r = Reach.for_shot(shot, margin_m=m.PLAN_MARGIN_MAX_M)
    assert r.speed_mps == pytest.approx(1.5 * shot.vehicle.max_speed)
    assert r.horizon_s == pytest.approx((shot.horizon + 2) * shot.dt)
    assert r.visibility_m == (30.0 if shot.options.mutual_visibility else 0.0)
    order = [d.name for d in shot.drones]
    assert groups(order, {d.name: d.start for d in shot.drones}, {d.name: d.radius for d in shot.drones}, r) \
        == (tuple(order),)   # the shipped shots' drones all meet


# --------------------------------------------------------------------------- the group ring
def test_each_group_gets_its_token_at_once_and_the_tick_ends_with_the_last_group():
    ring = GroupRing("abcd", 0.1, members="abcd", seq_start=100)
    out = ring.start_tick(0, 10.0, [("a", "c"), ("b", "d")])
    assert [(a.holder, a.chain, a.group, a.relayed) for a in out] == [("a", ("c",), ("a", "c"), False),
                                                                      ("b", ("d",), ("b", "d"), False)]
    assert len({a.seq for a in out}) == 2 and ring.holders == ("a", "b") and ring.deadline == pytest.approx(10.1)
    relay = ring.on_done("a", 0, out[0].seq, 10.01)
    assert [(a.holder, a.relayed, a.seq) for a in relay] == [("c", True, out[0].seq + 1)]
    assert ring.on_done("b", 0, out[1].seq, 10.02)[0].holder == "d"
    assert ring.on_done("c", 0, relay[0].seq, 10.03) == []          # the other group still plans
    assert ring.busy and ring.holders == ("d",)
    end = ring.on_done("d", 0, out[1].seq + 1, 10.04)
    assert len(end) == 1 and isinstance(end[0], TickComplete)
    assert end[0].record.planned == ("a", "b", "c", "d") and end[0].record.round_s == pytest.approx(0.04)
    assert ring.relayed == 2 and ring.ticks_completed == 1 and not ring.busy
    # the next tick as one group: the paper's order over every drone
    out = ring.start_tick(1, 11.0)
    assert [(a.holder, a.chain) for a in out] == [("a", ("b", "c", "d"))] and out[0].seq > relay[0].seq


def test_a_group_whose_holder_misses_its_deadline_is_skipped_alone():
    ring = GroupRing("abcd", 0.1, members="abcd")
    out = ring.start_tick(0, 0.0, [("a", "b"), ("c", "d")])
    ring.on_done("c", 0, out[1].seq, 0.05)
    assert ring.on_timeout(0.09) == []
    got = ring.on_timeout(0.11)           # a missed: b gets an explicit token with a fresh chain; d still plans
    assert [(a.holder, a.relayed, a.group) for a in got] == [("b", False, ("a", "b"))]
    assert ring.missed_deadlines == 1 and set(ring.holders) == {"b", "d"}
    assert ring.on_done("a", 0, out[0].seq, 0.12) == [] and ring.counters()["stale_dones"] == 1
    ring.on_leave("d", 0.13)
    end = ring.on_done("b", 0, got[0].seq, 0.14)
    rec = end[-1].record
    assert (rec.planned, rec.missed, rec.left) == (("b", "c"), ("a",), ("d",))


def test_groups_that_are_not_a_partition_of_the_order_are_refused():
    ring = GroupRing("abc", 0.1, members="abc")
    for bad in ([("a",), ("b",)], [("a", "b"), ("b", "c")], [("b", "a"), ("c",)], [("a", "b", "c"), ()]):
        with pytest.raises(ValueError):
            ring.start_tick(0, 0.0, bad)
    assert not ring.busy


ORDER = ("a", "b", "c", "d", "e")


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(0, 2), min_size=5, max_size=5), st.sets(st.sampled_from(ORDER)),
       st.lists(st.sampled_from(("done", "fail", "wait")), max_size=30))
def test_every_live_member_plans_at_most_once_after_every_earlier_member_of_its_group(labels, away, script):
    """Whatever the grouping, absences and timeouts: every member live at the tick's start holds a token at most once,
    after every earlier member of its group has planned or been skipped, tokens name their group, and the record
    has every name once."""
    groups_ = [tuple(n for n, g in zip(ORDER, labels) if g == k) for k in range(3)]
    groups_ = [g for g in groups_ if g]
    live = [n for n in ORDER if n not in away]
    ring = GroupRing(ORDER, 0.1, members=live)
    now = 0.0
    pending = ring.start_tick(0, now, groups_)
    held: list[str] = []
    holding: dict[str, SendToken] = {}
    record = None
    steps = iter(script)
    for _ in range(100):
        for a in pending:
            if isinstance(a, SendToken):
                assert a.holder in live and a.holder not in held, "a member held the token twice in a tick"
                g = next(g for g in groups_ if a.holder in g)
                assert a.group == g and set(a.chain) <= set(g)
                assert all(n in held or n not in live for n in g[:g.index(a.holder)]), "planned before its predecessor"
                held.append(a.holder)
                holding[a.holder] = a
            elif isinstance(a, TickComplete):
                record = a.record
        pending = []
        if record is not None:
            break
        step = next(steps, "done")
        if step == "wait":
            now += 0.11
            pending = ring.on_timeout(now)
            holding = {h: holding[h] for h in ring.holders if h in holding}
        else:
            h = ring.holders[0]
            now += 0.01
            pending = ring.on_done(h, 0, holding[h].seq, now, ok=step == "done")
    assert record is not None and not ring.busy
    names = record.planned + record.failed + record.missed + record.left + record.absent
    assert sorted(names) == sorted(ORDER) and set(record.absent) == set(away)


# --------------------------------------------------------------------------- the agents' relay
def test_two_chains_in_one_tick_each_hand_on_within_their_group():
    """The coordinator sends a token per group; a token of one group does not void the other group's pending
    hand-overs (a token sent again within a group still replaces that group's chain)."""
    shot, order = "s", ["a", "b", "c", "d"]
    relays = {n: TokenRelay(shot, order, n) for n in order}
    traffic = [m.TokenMsg(shot=shot, tick=0, holder="a", seq=10, deadline_s=0.1, chain=["c"], group=["a", "c"]),
               m.TokenMsg(shot=shot, tick=0, holder="b", seq=12, deadline_s=0.1, chain=["d"], group=["b", "d"])]
    turns = []
    while traffic:
        msg = traffic.pop(0)
        for name, r in relays.items():
            d = r.on_traffic(msg)
            if isinstance(d, Turn):
                turns.append((name, d.token.seq, tuple(r.group_of(d.token))))
                traffic.append(m.TokenDoneMsg(holder=name, tick=0, seq=d.token.seq))
    assert sorted(turns) == [("a", 10, ("a", "c")), ("b", 12, ("b", "d")), ("c", 11, ("a", "c")),
                             ("d", 13, ("b", "d"))]
    # a token without a group is every drone's (an older coordinator): the whole order
    r = TokenRelay(shot, order, "a")
    tok = r.on_traffic(m.TokenMsg(shot=shot, tick=1, holder="a", seq=20, deadline_s=0.1, chain=["b", "c", "d"]))
    assert r.group_of(tok.token) == tuple(order)


# --------------------------------------------------------------------------- who holds the token, for the watchers
def test_the_watchers_follow_every_groups_token_along_its_chain():
    """The monitor and the director's studio share one model of the token (studio/live/token_watch.py, in the live scene): it follows the
    hand-backs along each chain (the director used to show the first holder until the next token), a token per
    group with parallel turns, a token sent again within a group replacing that group's chain."""
    from studio.director.live_scene import status_markdown
    from studio.live.scene import LiveScene
    from studio.live.token_watch import TokenWatch
    from studio.ops.monitor import MonitorView

    w = TokenWatch(fresh_s=1.0)
    w.feed(m.TokenMsg(shot="s", tick=3, holder="a", seq=1, deadline_s=0.1, chain=["c"], group=["a", "c"]), 0.0)
    w.feed(m.TokenMsg(shot="s", tick=3, holder="b", seq=3, deadline_s=0.1, chain=["d"], group=["b", "d"]), 0.0)
    assert w.holders(0.1) == ("a", "b")
    assert w.feed(m.TokenDoneMsg(holder="a", tick=3, seq=1), 0.2) and w.holders(0.3) == ("c", "b")
    assert not w.feed(m.TokenDoneMsg(holder="a", tick=2, seq=1), 0.3)        # an old tick's: nothing
    w.feed(m.TokenDoneMsg(holder="c", tick=3, seq=2), 0.4)
    assert w.holders(0.5) == ("b",) and w.holders(1.2) == ()                 # b not heard of for a second
    w.feed(m.TokenMsg(shot="s", tick=3, holder="d", seq=4, deadline_s=0.1, group=["b", "d"]), 1.3)   # b skipped
    assert w.holders(1.4) == ("d",)
    w.feed(m.TokenMsg(shot="s", tick=4, holder="a", seq=9, deadline_s=0.1, chain=["b", "c", "d"]), 2.0)
    assert w.holders(2.0) == ("a",)
    for msg in (m.TokenDoneMsg(holder="a", tick=4, seq=9), m.TokenDoneMsg(holder="b", tick=4, seq=10)):
        w.feed(msg, 2.1)
    assert w.holder(2.1) == "c"
    live, view = LiveScene(), MonitorView()
    traffic = [m.TokenMsg(shot="s", tick=5, holder="cam1", seq=1, deadline_s=0.1, chain=["cam2"]),
               m.TokenDoneMsg(holder="cam1", tick=5, seq=1)]
    for msg in traffic:
        live.on_message(msg, 1.0)
        view.feed(msg, 1.0)
    assert live.holder(1.0) == view.token_holder(1.0) == "cam2"
    assert "**token:** cam2" in status_markdown(live, 1.0) and view.snapshot(1.0)["token_holders"] == ["cam2"]


def test_a_drone_plans_against_its_own_group_only():
    """``select_neighbours(..., group=...)``: the one place a drone's neighbours are cut to its group (the agent's turn
    and the simulator both call it); in priority a later drone in distress outside the group is not planned against."""
    import numpy as np

    from agent.core import select_neighbours
    from agent.mpcc.planner import Plan

    def plan(name, slack_near=0.0):
        return Plan(name, 0.0, np.zeros((3, 10)), np.zeros((2, 6)), np.zeros(3), 0.4, slack_near=slack_near)

    newest = {"a": plan("a"), "c": plan("c"), "d": plan("d", slack_near=0.5)}
    order = ["a", "b", "c", "d"]
    assert set(select_neighbours("consensus", order, "b", newest)) == {"a", "c", "d"}
    assert set(select_neighbours("consensus", order, "b", newest, group=("a", "b"))) == {"a"}
    assert set(select_neighbours("priority", order, "b", newest)) == {"a", "d"}   # d in distress
    assert set(select_neighbours("priority", order, "b", newest, group=("b", "c"))) == set()


def test_the_grouper_starts_unknown_then_at_the_rails_starts_and_follows_what_each_drone_measured():
    """vehicle.reach.Grouper: the coordinator and the simulator make their groups with it."""
    from benchmarks.solve_time import two_units_shot
    from vehicle.reach import Grouper

    shot = two_units_shot(2, ticks=10)
    g = Grouper(shot, margin_m=m.PLAN_MARGIN_MAX_M)
    names = tuple(d.name for d in shot.drones)
    assert g.groups() == (names,)                       # nowhere known yet (a resumed shot): one group
    g.at_start()
    assert g.groups() == (names[:2], names[2:])
    g.measured("stranger", (0.0, 0.0, 0.0))             # not a drone of the shot: ignored
    g.measured(names[2], (1.0, 0.0, 2.0))               # a b-unit drone flown over to the first unit
    assert g.groups() == (names[:3], names[3:])
