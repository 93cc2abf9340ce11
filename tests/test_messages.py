"""Tests of the wire messages (protocol/messages.py): round trips, the Plan conversion, and drops that never raise."""

from __future__ import annotations

import logging
import math
from types import SimpleNamespace

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import messages as m
from protocol.messages import (
    CmdReply,
    DecodeStats,
    DroneStateMsg,
    FramingCmd,
    LandCmd,
    MocapMsg,
    PlanMsg,
    RailCmd,
    SolveStatsMsg,
    TickMsg,
    TokenDoneMsg,
    TokenMsg,
    decode,
    encode,
)

N = 20


def make_plan_msg(n: int = N, drone: str = "cam1", tick: int = 7) -> PlanMsg:
    rng = np.random.default_rng(n)
    return PlanMsg(
        drone=drone, tick=tick, t0=0.35, dt=0.05, n=n,
        states=rng.normal(size=(n + 1) * 10).tolist(), inputs=rng.normal(size=n * 6).tolist(),
        theta=np.linspace(0, 3, n + 1).tolist(), radius_m=0.4, status="ok", slack_max=0.01, solve_ms=2.5,
    )


SAMPLES = [
    make_plan_msg(),
    DroneStateMsg(drone="cam1", tick=3, t=0.15, x=[float(i) for i in range(10)], flying_state="hovering",
                  battery=87.0, link_ok=True),
    SolveStatsMsg(drone="cam2", tick=3, solve_ms=1.9, status="ok", slack_max=0.0, framing_px=11.5,
                  min_subject_clearance=1.3, min_obstacle_clearance=None, min_drone_separation_m=2.1, failures=0),
    MocapMsg(name="alice", t=1.0, position=(1.0, 2.0, 1.0), velocity=(0.5, 0.0, 0.0)),
    MocapMsg(name="bob", t=1.0, position=(1.0, 2.0, 1.0)),
    TokenMsg(shot="demo", tick=4, t=0.2, holder="cam1", seq=9, deadline_s=0.02),
    TokenDoneMsg(holder="cam1", tick=4, seq=9, ok=False),
    TickMsg(tick=4, t=0.2, dt=0.05, mode="realtime"),
    FramingCmd(drone="cam1", subject="alice", screen=(0.3, 0.5), distance=3.0, request_id="r1"),
    FramingCmd(drone="cam1", subject="alice", request_id="r2"),
    RailCmd(drone="cam2", points=[(0.0, 0.0, 2.0), (1.0, 0.0, 2.0)], request_id="r3"),
    LandCmd(drone="cam2", request_id="r4"),
    CmdReply(request_id="r4", drone="cam2", applied=False, reason="unknown subject 'carol'"),
]


@pytest.fixture
def stats() -> DecodeStats:
    return DecodeStats()


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("msg", SAMPLES, ids=lambda s: type(s).__name__)
def test_round_trip_by_type_and_as_any(msg, stats):
    data = encode(msg)
    assert isinstance(data, bytes)
    assert decode(data, type(msg), "k", stats) == msg
    assert decode(data, m.AnyMessage, "k", stats) == msg
    assert stats.total == 0
    assert msg.v == m.SCHEMA_VERSION


def test_every_message_is_tagged_and_versioned():
    kinds = [PlanMsg, DroneStateMsg, SolveStatsMsg, MocapMsg, TokenMsg, TokenDoneMsg, TickMsg,
             FramingCmd, RailCmd, LandCmd, CmdReply]
    tags = set()
    for kind in kinds:
        info = msgspec.inspect.type_info(kind)
        assert info.tag_field == "type"
        assert info.tag not in tags
        tags.add(info.tag)
        assert "v" in kind.__struct_fields__
    wire = msgspec.msgpack.decode(encode(LandCmd(drone="a", request_id="r")))
    assert wire == {"type": "cmd.land", "v": 1, "drone": "a", "request_id": "r", "now": False}
    # a land command as a sender before `now` wrote it still decodes (a shot event's landing)
    old = msgspec.msgpack.encode({"type": "cmd.land", "v": 1, "drone": "a", "request_id": "r"})
    assert decode(old, m.Command) == LandCmd(drone="a", request_id="r", now=False)


def test_commands_decode_as_one_family(stats):
    for msg in SAMPLES:
        got = decode(encode(msg), m.Command, "cmd", stats)
        assert (got == msg) if isinstance(msg, (FramingCmd, RailCmd, LandCmd)) else got is None


def test_plan_msg_size_and_speed_of_shape():
    msg = make_plan_msg()
    data = encode(msg)
    # 351 float64 values at 9 bytes each (21x10 states, 20x6 inputs, 21 theta) plus names: ~3.3 KB
    assert len(data) < 3500
    assert msg.states_array().shape == (N + 1, 10)
    assert msg.inputs_array().shape == (N, 6)


def test_plan_msg_rejects_inconsistent_shapes():
    with pytest.raises(ValueError, match="states has 5 values"):
        PlanMsg(drone="a", tick=0, t0=0, dt=0.05, n=2, states=[0.0] * 5, inputs=[0.0] * 12, theta=[0.0] * 3, radius_m=0.4)
    with pytest.raises(ValueError, match="positive"):
        PlanMsg(drone="a", tick=0, t0=0, dt=0.05, n=0, states=[], inputs=[], theta=[0.0], radius_m=0.4)


def test_plan_conversion_from_and_to_planner_plan():
    from agent.core import plan_from_msg
    from agent.mpcc.planner import Plan

    rng = np.random.default_rng(1)
    plan = Plan(drone="cam1", t0=1.25, states=rng.normal(size=(N + 1, 10)), inputs=rng.normal(size=(N, 6)),
                theta=np.linspace(0.0, 2.0, N + 1), radius_m=0.4, status="slack", slack_max=0.2, solve_ms=3.0,
                margin_m=0.07, slack_near=0.15)
    msg = PlanMsg.from_plan(plan, tick=25, dt=0.05)
    assert msg.margin_m == 0.07 and msg.slack_near == 0.15
    assert (msg.n, msg.nx, msg.nu, msg.tick, msg.dt) == (N, 10, 6, 25, 0.05)
    back = plan_from_msg(decode(encode(msg), PlanMsg, "k", DecodeStats()))
    assert isinstance(back, Plan)
    np.testing.assert_array_equal(back.states, plan.states)  # float64 on the wire: bit-exact
    np.testing.assert_array_equal(back.inputs, plan.inputs)
    np.testing.assert_array_equal(back.theta, plan.theta)
    assert (back.drone, back.t0, back.radius_m, back.status, back.slack_max, back.solve_ms, back.margin_m,
            back.slack_near) == (plan.drone, plan.t0, plan.radius_m, plan.status, plan.slack_max, plan.solve_ms,
                                 plan.margin_m, plan.slack_near)


def test_a_plans_tracking_margin_is_checked_and_bounded():
    """A neighbour's margin widens the gap kept to it: an insane one is refused by the check, and one that got
    through anyway is read as at most the bound (never negative, never NaN)."""
    from agent.core import plan_from_msg
    from agent.delay import MAX_MARGIN_M
    from agent.edits import check_plan
    from agent.mpcc.planner import Plan

    plan = Plan(drone="cam1", t0=0.0, states=np.zeros((N + 1, 10)), inputs=np.zeros((N, 6)), theta=np.zeros(N + 1),
                radius_m=0.4, status="ok", slack_max=0.0, solve_ms=1.0)
    shot = SimpleNamespace(drones=[SimpleNamespace(name="cam1", radius=0.4)], horizon=N)
    old = decode(encode(PlanMsg.from_plan(plan, tick=0, dt=0.05)), PlanMsg, "k", DecodeStats())
    assert old.margin_m == 0.0 and check_plan(old, shot, 10, 6) is None   # a plan from an agent that does not measure one
    for bad, read in ((-0.1, 0.0), (5.0, MAX_MARGIN_M), (float("nan"), MAX_MARGIN_M)):
        msg = msgspec.structs.replace(old, margin_m=bad)
        assert "tracking margin" in (check_plan(msg, shot, 10, 6) or "")
        assert plan_from_msg(msg).margin_m == read
    # its near collision slack (what the drones before it in a priority order read as distress) likewise
    assert old.slack_near == 0.0
    for bad, read in ((-0.1, 0.0), (5.0, 1.0), (float("nan"), 1.0)):
        msg = msgspec.structs.replace(old, slack_near=bad)
        assert "near collision slack" in (check_plan(msg, shot, 10, 6) or "")
        assert plan_from_msg(msg).slack_near == read


def test_numpy_values_encode():
    msg = DroneStateMsg(drone="cam1", tick=np.int64(3), t=np.float64(0.1), x=np.arange(10.0))
    got = decode(encode(msg), DroneStateMsg, "k", DecodeStats())
    assert got.x == [float(i) for i in range(10)] and got.tick == 3


def test_nan_is_carried_not_rejected():
    """Commands are validated by the agent, so a NaN rail must decode for it to refuse with a reason."""
    msg = RailCmd(drone="cam1", points=[(math.nan, 0.0, 1.0)], request_id="r")
    got = decode(encode(msg), m.Command, "k", DecodeStats())
    assert isinstance(got, RailCmd) and math.isnan(got.points[0][0]) and len(got.points) == 1


def test_added_fields_from_a_newer_writer_are_ignored(stats):
    wire = msgspec.msgpack.decode(encode(SAMPLES[5]))
    wire["priority"] = 3  # a field added later, with a default, same major version
    assert decode(msgspec.msgpack.encode(wire), TokenMsg, "k", stats) == SAMPLES[5]


# --------------------------------------------------------------------------- drops
def _bad_payloads() -> dict[str, bytes]:
    good = encode(make_plan_msg())
    wire = msgspec.msgpack.decode(good)
    v2 = dict(wire, v=2)
    v2_changed = dict(wire, v=2, states="now a string")
    bad_shape = dict(wire, states=[0.0])
    return {
        "garbage": b"\xc1\xff garbage \x00",
        "empty": b"",
        "truncated": good[: len(good) // 2],
        "text": b"hello",
        "wrong type": encode(LandCmd(drone="cam1", request_id="r")),
        "wrong field type": msgspec.msgpack.encode(dict(wire, tick="seven")),
        "version 2": msgspec.msgpack.encode(v2),
        "version 2 changed": msgspec.msgpack.encode(v2_changed),
        "version 0": msgspec.msgpack.encode(dict(wire, v=0)),
        "bad shape": msgspec.msgpack.encode(bad_shape),
        "not a map": msgspec.msgpack.encode([1, 2, 3]),
    }


@pytest.mark.parametrize("name", list(_bad_payloads()))
def test_bad_payloads_are_dropped_and_counted(name, stats):
    data = _bad_payloads()[name]
    assert decode(data, PlanMsg, "skyrail/x/plan/cam1", stats) is None
    assert stats.dropped("skyrail/x/plan/cam1") == 1
    assert stats.total == 1
    if name.startswith("version"):
        assert "unsupported schema version" in stats.last_reason("skyrail/x/plan/cam1")


def test_drops_are_logged_once_per_key(stats, caplog):
    caplog.set_level(logging.WARNING, logger="protocol.messages")
    for _ in range(5):
        assert decode(b"junk", PlanMsg, "key/a", stats) is None
        assert decode(b"junk", PlanMsg, "key/b", stats) is None
    assert stats.by_key() == {"key/a": 5, "key/b": 5}
    lines = [r.getMessage() for r in caplog.records if r.name == "protocol.messages"]
    assert len(lines) == 2
    assert "key/a" in lines[0] and "key/b" in lines[1]
    stats.reset()
    assert stats.total == 0


def test_none_and_non_bytes_are_dropped(stats):
    assert decode(None, LandCmd, "k", stats) is None
    assert decode(12345, LandCmd, "k", stats) is None
    assert decode(memoryview(encode(SAMPLES[-2])), LandCmd, "k", stats) == SAMPLES[-2]
    assert decode(bytearray(encode(SAMPLES[-2])), LandCmd, "k", stats) == SAMPLES[-2]
    assert stats.dropped("k") == 2


def test_module_stats_used_by_default():
    before = m.STATS.dropped("test/default-stats")
    assert decode(b"\x00", TickMsg, "test/default-stats") is None
    assert m.STATS.dropped("test/default-stats") == before + 1


def test_unknown_kind_is_a_programming_error():
    with pytest.raises(KeyError, match="no decoder"):
        decode(b"", dict, "k")


def test_key_table_is_bounded():
    stats = DecodeStats(max_keys=3)
    for i in range(10):
        stats.record(f"k{i}", "bad")
    assert len(stats.by_key()) == 4 and stats.dropped(DecodeStats.OTHER) == 7 and stats.total == 10


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_raise(data):
    stats = DecodeStats()
    for kind in (PlanMsg, TokenMsg, m.Command, m.AnyMessage):
        out = decode(data, kind, "fuzz", stats)
        assert out is None or isinstance(out, msgspec.Struct)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_mutated_messages_never_raise(data):
    msg = data.draw(st.sampled_from(SAMPLES))
    raw = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    stats = DecodeStats()
    out = decode(bytes(raw[:cut]), m.AnyMessage, "fuzz", stats)
    assert (out is None) == (stats.total == 1)


def test_from_plan_rejects_flat_arrays():
    from agent.mpcc.planner import Plan

    plan = Plan(drone="cam1", t0=0.0, states=np.zeros(30), inputs=np.zeros((2, 6)), theta=np.zeros(3), radius_m=0.4)
    with pytest.raises(ValueError, match="2-D"):
        PlanMsg.from_plan(plan, tick=0, dt=0.05)
