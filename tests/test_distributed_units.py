"""The distributed runtime's pure pieces, without processes.

Command checks, event commands, the token relay, wire extensions, shot files for children, the monitor's view.
"""

from __future__ import annotations

import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_distributed_support import short_shot

from agent.edits import check_command
from protocol import messages as m
from protocol.keys import ShotKeys
from protocol.messages import event_commands
from protocol.runtime import EXT_VERSION, ExtKeys, HealthMsg, RoundMsg, TraceMsg, decode_ext, encode_ext
from protocol.shot import builtin_shot, builtin_shot_names, load_shot, loads_shot
from protocol.shot_toml import shot_to_toml
from studio.ops.monitor import MonitorView
from studio.ops.setcmd import SetError, parse_points

SUBJECTS = ["alice", "bob"]


def framing(**kw):
    return m.FramingCmd(drone="cam1", subject=kw.pop("subject", "alice"), request_id="r", **kw)


@pytest.mark.parametrize("cmd, verb, reason", [
    (framing(screen=(0.4, 0.6), distance=3.0, weight=2.0), "framing", None),
    (framing(weight=0.0), None, None),
    (m.RailCmd(drone="cam1", points=[(0, 0, 2), (1, 0, 2)], request_id="r"), "rail", None),
    (m.LandCmd(drone="cam1", request_id="r"), "land", None),
    (framing(subject="zed"), "framing", "unknown subject 'zed' (the shot has alice, bob)"),
    (framing(screen=(1.2, 0.5)), "framing", "outside the image"),
    (framing(screen=(-0.1, 0.5)), "framing", "outside the image"),
    (framing(screen=(math.nan, 0.5)), "framing", "not finite"),
    (framing(distance=math.inf), "framing", "distance inf"),
    (framing(distance=0.0), "framing", "distance 0.0"),
    (framing(weight=-1.0), "framing", "weight -1.0"),
    (framing(weight=math.nan), "framing", "weight nan"),
    (m.RailCmd(drone="cam1", points=[(0, 0, 2)], request_id="r"), "rail", "at least 2 points, got 1"),
    (m.RailCmd(drone="cam1", points=[(0, 0, 2), (0, math.nan, 2)], request_id="r"), "rail", "rail point 1"),
    (m.LandCmd(drone="cam2", request_id="r"), "land", "for drone 'cam2', this is 'cam1'"),
    (m.LandCmd(drone="cam1", request_id="r"), "rail", "a land command sent to the rail key"),
])
def test_check_command(cmd, verb, reason):
    got = check_command(cmd, "cam1", SUBJECTS, verb)
    if reason is None:
        assert got is None
    else:
        assert got is not None and reason in got


def test_event_commands_follow_the_simulators_order():
    shot = short_shot(2.0)
    ev = shot.events[0]
    cmds = event_commands(ev, "e0")
    assert [v for v, _ in cmds] == ["rail", "framing"]
    rail, fr = cmds[0][1], cmds[1][1]
    assert rail.points == [(-5.0, 5.0, 2.2), (5.0, 5.0, 2.2)] and fr.distance == 4.2 and fr.screen is None
    assert len({c.request_id for _, c in cmds}) == 2
    landing = msgspec.structs.replace(ev, rail=None, framing=None, land=True)
    assert [v for v, _ in event_commands(landing, "e1")] == ["land"]


@pytest.mark.parametrize("name", builtin_shot_names())
def test_a_shot_written_for_the_children_reads_back_the_same(name):
    shot = load_shot(builtin_shot(name))
    assert loads_shot(shot_to_toml(shot)) == shot


def test_a_test_shot_with_events_reads_back_the_same():
    shot = short_shot(3.0)
    assert loads_shot(shot_to_toml(shot)) == shot


def trace():
    return TraceMsg(drone="cam1", tick=3, t=0.15, incarnation="1-a", x_meas=[0.0] * 10, u=[0.0] * 6, status="ok",
                    slack_max=0.0, solve_ms=1.0, plan_ms=2.0, cost=0.5, framing=[("alice", 0.5, 0.5, 4.0, 1.0)],
                    rail_version=0, rail=[(0.0, 0.0, 2.0), (1.0, 0.0, 2.0)])


@pytest.mark.parametrize("msg", [
    RoundMsg(tick=1, t=0.05, mode="lockstep", round_ms=2.0, wall_start=1.0, planned=["cam1"], absent=["cam2"]),
    trace(),
    HealthMsg(process="agent-cam1", pid=1, dropped=2, dropped_by_key={"k": 2}, counters={"refused": 1}),
])
def test_extension_messages_round_trip(msg):
    assert decode_ext(encode_ext(msg), type(msg)) == msg


def test_extension_decoding_drops_and_counts_bad_payloads():
    stats = m.DecodeStats()
    good = encode_ext(trace())
    wrong_version = msgspec.msgpack.encode({**msgspec.msgpack.decode(good), "v": EXT_VERSION + 1})
    for bad in (b"", b"\xc1", good[:20], wrong_version, m.encode(m.TickMsg(tick=1, t=0.0, dt=0.05)), 17):
        assert decode_ext(bad, TraceMsg, key="k", stats=stats) is None
    assert stats.dropped("k") == 6
    decode_ext(wrong_version, TraceMsg, key="v", stats=stats)
    assert "unsupported schema version" in stats.last_reason("v")


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_extension_decoding_never_raises(data):
    stats = m.DecodeStats()
    for kind in (RoundMsg, TraceMsg, HealthMsg):
        decode_ext(data, kind, key="k", stats=stats)


def test_extension_keys_live_under_the_shot():
    ext = ExtKeys(ShotKeys.for_shot("two actors"))
    assert ext.round == "skyrail/two-actors/round"
    assert ext.trace("cam1") == "skyrail/two-actors/trace/cam1"
    assert ext.health("agent-cam1") == "skyrail/two-actors/health/agent-cam1"
    assert ext.coordinator_alive == "skyrail/two-actors/alive/coordinator"
    with pytest.raises(ValueError):
        ext.trace("cam/1")


@pytest.mark.parametrize("text, points", [
    ("0,0,2 1,2,3", [(0.0, 0.0, 2.0), (1.0, 2.0, 3.0)]),
    ("0,0,2;1,2,3", [(0.0, 0.0, 2.0), (1.0, 2.0, 3.0)]),
    ("0,0,nan 1,1,1", None),  # parses: the agent refuses NaN
])
def test_parse_points(text, points):
    got = parse_points(text)
    if points is not None:
        assert got == points
    else:
        assert math.isnan(got[0][2])


@pytest.mark.parametrize("text", ["", "1,2", "1,2,3,4", "a,b,c"])
def test_parse_points_refuses_malformed_points(text):
    with pytest.raises(SetError):
        parse_points(text)


def test_monitor_view_snapshot_is_the_contract_object():
    v = MonitorView()
    assert v.snapshot(0.0)["drones"] == {} and v.snapshot(0.0)["token_holder"] is None
    v.feed_live("skyrail/s/agents/cam1", True, 10.0)
    v.feed_live("skyrail/s/agents/cam2", True)
    v.feed_live("skyrail/s/agents/cam2", False)
    v.feed_live("not a key", True)
    v.feed(m.SolveStatsMsg(drone="cam1", tick=812, solve_ms=2.1, status="ok", slack_max=0.0, framing_px=11.0), 10.0)
    v.feed(m.TokenMsg(shot="s", tick=812, holder="cam1", seq=3, deadline_s=0.1), now=10.0)
    snap = v.snapshot(10.5)
    assert snap["token_holder"] == "cam1"
    contract = {"alive": True, "tick": 812, "solve_ms": 2.1, "status": "ok", "slack_max": 0.0, "framing_px": 11.0}
    assert {k: snap["drones"]["cam1"][k] for k in contract} == contract
    assert "cam2" not in snap["drones"] and snap["alive"] == ["cam1"]
    assert v.snapshot(12.0)["token_holder"] is None  # a token older than a second: nobody holds it
    assert not snap["drones"]["cam1"]["stale"] and v.snapshot(12.0)["drones"]["cam1"]["stale"]  # alive, silent 2 s
    assert "cam1       stale" in v.table(12.0) and snap["round"] is None
    assert "cam1" in v.table(10.5) and "token: cam1" in v.table(10.5)


def test_monitor_view_follows_the_token_along_its_chain():
    v = MonitorView()
    v.feed(m.TokenMsg(shot="s", tick=5, holder="cam1", seq=3, deadline_s=0.1, chain=["cam2", "cam3"]), now=1.0)
    v.feed(m.TokenDoneMsg(holder="cam1", tick=5, seq=3), now=1.01)
    assert v.token_holder(1.02) == "cam2"
    v.feed(m.TokenDoneMsg(holder="cam1", tick=4, seq=1), now=1.02)  # stale: ignored
    assert v.token_holder(1.02) == "cam2"
    v.feed(m.TokenDoneMsg(holder="cam2", tick=5, seq=4), now=1.03)
    v.feed(m.TokenDoneMsg(holder="cam3", tick=5, seq=5), now=1.04)
    assert v.token_holder(1.05) is None  # back with the coordinator


# --------------------------------------------------------------------------- the agent's reading of the token traffic
SHOT = "fig7"
ORDER = ["cam1", "cam2", "cam3", "cam4"]


@pytest.fixture
def cam3():
    from agent.relay import TokenRelay

    return TokenRelay(SHOT, ORDER, "cam3")


def _turn(decision):
    from agent.relay import Turn

    return decision.token if isinstance(decision, Turn) else None


def test_the_agent_takes_the_token_from_its_predecessors_done(cam3):
    from agent.relay import Prepare

    r = cam3
    tok = m.TokenMsg(shot=SHOT, tick=7, t=0.35, holder="cam1", seq=100, deadline_s=0.01, chain=["cam2", "cam3", "cam4"])
    assert r.on_traffic(tok) == Prepare(7, 0.35, False)                      # its turn comes later this tick
    assert r.on_traffic(m.TokenDoneMsg(holder="cam1", tick=7, seq=100)) is None  # cam2's
    assert r.on_traffic(m.TokenDoneMsg(holder="cam2", tick=7, seq=99)) is None   # not the seq the chain gives
    mine = _turn(r.on_traffic(m.TokenDoneMsg(holder="cam2", tick=7, seq=101)))
    assert (mine.holder, mine.tick, mine.t, mine.seq, mine.deadline_s, mine.chain) == ("cam3", 7, 0.35, 102, 0.01, ["cam4"])
    # the drones before it in this tick planned: their plans are waited for
    assert r.handed["cam1"] == 7 and r.handed["cam2"] == 7 and "cam4" not in r.handed
    # the coordinator's explicit token for the same turn (sent when it skipped someone) is not a second turn
    again = m.TokenMsg(shot=SHOT, tick=7, t=0.35, holder="cam3", seq=102, deadline_s=0.01, chain=["cam4"])
    assert r.on_traffic(again) is None and r.duplicates == 1
    # a token of another shot is nobody's
    assert r.on_traffic(m.TokenMsg(shot="other", tick=9, holder="cam3", seq=1, deadline_s=0.01)) is None


def test_a_done_that_overtook_its_token_still_hands_it_on(cam3):
    r = cam3
    assert r.on_traffic(m.TokenDoneMsg(holder="cam2", tick=8, seq=105)) is None
    tok = m.TokenMsg(shot=SHOT, tick=8, t=0.4, holder="cam1", seq=104, deadline_s=0.01, chain=["cam2", "cam3"])
    got = _turn(r.on_traffic(tok))
    assert got is not None and got.holder == "cam3" and got.seq == 106 and got.chain == []


def test_a_member_skipped_in_the_chain_cannot_hand_this_drone_a_second_turn(cam3):
    r = cam3
    r.on_traffic(m.TokenMsg(shot=SHOT, tick=20, t=1.0, holder="cam1", seq=200, deadline_s=0.01,
                            chain=["cam2", "cam3", "cam4"]))
    # cam2's liveliness lapsed: after cam1's done the coordinator sends cam3 its token itself
    assert r.on_traffic(m.TokenDoneMsg(holder="cam1", tick=20, seq=200)) is None
    mine = _turn(r.on_traffic(m.TokenMsg(shot=SHOT, tick=20, t=1.0, holder="cam3", seq=201, deadline_s=0.01,
                                         chain=["cam4"])))
    assert mine is not None and mine.seq == 201
    # cam2 was still running and hands on the token it was handed: not a second turn for cam3
    assert r.on_traffic(m.TokenDoneMsg(holder="cam2", tick=20, seq=201)) is None


def test_a_token_is_served_only_once_ready_and_a_stale_one_never(cam3):
    r = cam3
    tok = m.TokenMsg(shot=SHOT, tick=3, t=0.15, holder="cam3", seq=5, deadline_s=0.01)
    assert r.on_traffic(tok, ready=False) is None and r.clock_tick == 3   # noted, not served
    assert _turn(r.on_traffic(m.TokenMsg(shot=SHOT, tick=4, t=0.2, holder="cam3", seq=6, deadline_s=0.01))) is not None
    # a hand-over of tick 5 that comes only after the coordinator moved on to tick 6 is over
    r.on_traffic(m.TokenMsg(shot=SHOT, tick=5, t=0.25, holder="cam2", seq=7, deadline_s=0.01, chain=["cam3"]))
    r.on_traffic(m.TokenMsg(shot=SHOT, tick=6, t=0.3, holder="cam1", seq=9, deadline_s=0.01))
    assert r.on_traffic(m.TokenDoneMsg(holder="cam2", tick=5, seq=7)) is None and r.stale == 1


def test_a_coordinator_restarted_at_an_earlier_tick_is_followed(cam3):
    r = cam3
    r.clock_tick = 50
    tok = m.TokenMsg(shot=SHOT, tick=30, t=1.5, holder="cam3", seq=9, deadline_s=0.01)
    assert _turn(r.on_traffic(tok)) is tok and r.clock_tick == 30  # its token says where the shot is now


@given(st.integers(2, 5).flatmap(lambda n: st.tuples(st.permutations([f"d{i}" for i in range(n)]),
                                                       st.lists(st.integers(0, 3), min_size=1, max_size=4),
                                                       st.booleans())))
def test_every_member_of_a_chain_plans_once_per_tick_in_chain_order(case):
    """The ring's hand-over, drone to drone: whatever the chain, each drone plans once per tick, in the chain's order,
    with the seq the chain gives it, and an explicit token the coordinator sends again for a turn is not a second one."""
    from agent.relay import TokenRelay, Turn

    chain, resends, early_done = case
    relays = {name: TokenRelay(SHOT, sorted(chain), name) for name in chain}
    for tick in range(3):
        seq0 = 10 * tick
        traffic = [m.TokenMsg(shot=SHOT, tick=tick, t=0.05 * tick, holder=chain[0], seq=seq0, deadline_s=0.01,
                              chain=list(chain[1:]))]
        if early_done and len(chain) > 2:
            # in a peer mesh the first holder's done may reach the third drone before the token did
            traffic.insert(0, m.TokenDoneMsg(holder=chain[0], tick=tick, seq=seq0))
        turns: list[tuple[str, int]] = []
        for _ in range(40 * len(chain)):   # bounded: a relay that takes a turn twice would loop forever
            if not traffic:
                break
            msg = traffic.pop(0)
            for name, r in relays.items():
                d = r.on_traffic(msg)
                if isinstance(d, Turn):
                    turns.append((name, d.token.seq))
                    traffic.append(m.TokenDoneMsg(holder=name, tick=tick, seq=d.token.seq))
                    for k in resends:  # the coordinator re-sends someone's token of this tick
                        if k < len(chain) and chain[k] == name:
                            traffic.append(m.TokenMsg(shot=SHOT, tick=tick, t=0.05 * tick, holder=name,
                                                      seq=seq0 + k, deadline_s=0.01, chain=list(chain[k + 1:])))
        assert not traffic, f"the hand-over never settled: {turns[:12]}"
        assert turns == [(name, seq0 + k) for k, name in enumerate(chain)]
