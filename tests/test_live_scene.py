"""The one live scene (studio/live/scene.py): messages in, state out, the time passed in; and its three views (the
director's table, the monitor's snapshot, the Foxglove scene) agreeing on it, the monitor end to end over Zenoh."""

from __future__ import annotations

import argparse
import io
import json
import math
import struct
import threading
import time

import foxglove
from mcap.reader import make_reader

from protocol import messages as m
from protocol.keys import ShotKeys
from protocol.runtime import CutMsg, CutStatus, ExtKeys, HealthMsg, RoundMsg, TraceMsg, encode_ext
from protocol.zenoh_glue import open_session, zenoh_config
from studio.director.live_scene import status_markdown
from studio.live.scene import DRONE_FRESH_S, Change, LiveScene
from studio.live.token_watch import TOKEN_FRESH_S
from studio.ops import monitor
from studio.recording.foxglove_scene import TOPIC_RAILS, SceneInfo, SceneModel
from tests.helpers import shot_from_toml
from vehicle.model import hover_state
from vehicle.rail import Rail

SHOT = shot_from_toml("""
name = "live scene"
dt = 0.05
horizon = 8

[[subjects]]
name = "alice"
radii = [0.6, 0.6, 1.0]

[[subjects]]
name = "bob"

[[drones]]
name = "cam1"
start = [-4.0, 0.0, 2.0]
radius = 0.5
rail = [[-4.0, -2.0, 2.0], [-4.0, 2.0, 2.0]]
[[drones.framing]]
subject = "alice"

[[drones]]
name = "cam2"
start = [0.0, -4.0, 2.0]
rail = [[-2.0, -4.0, 2.0], [2.0, -4.0, 2.0]]
[[drones.framing]]
subject = "bob"

[[events]]
at = 1.0
drone = "cam1"
rail = [[-4.0, -2.0, 3.0], [-4.0, 2.0, 3.0]]

[[events]]
at = 1.0
drone = "cam2"
rail = [[-2.0, -4.0, 3.0], [2.0, -4.0, 3.0]]
""")
X = [float(v) for v in hover_state((1.0, 2.0, 3.0))]
OWN = [(-4.0, -2.0, 2.0), (7.125, 0.0, 2.0), (-4.0, 2.0, 2.0)]   # an agent's own rail, a loop


def state(drone: str, tick: int, x=X) -> m.DroneStateMsg:
    return m.DroneStateMsg(drone=drone, tick=tick, t=tick * 0.05, x=list(x), flying_state="flying")


def stats(drone: str, tick: int, solve_ms: float = 2.0) -> m.SolveStatsMsg:
    return m.SolveStatsMsg(drone=drone, tick=tick, solve_ms=solve_ms, framing_px=9.0)


def trace(drone: str, tick: int, rail, version: int = 1, closed: bool = False) -> TraceMsg:
    return TraceMsg(drone=drone, tick=tick, t=tick * 0.05, x_meas=X, u=[0.0] * 6, status="ok", slack_max=0.0,
                    solve_ms=1.0, plan_ms=1.0, cost=0.0, framing=[("alice", 0.3, 0.6, 3.9, 1.0)], rail_version=version,
                    rail=[tuple(p) for p in rail], rail_closed=closed)


def test_a_relayed_chain_moves_the_token_along_its_drones_and_a_silent_holder_is_nobodys():
    live = LiveScene(SHOT)
    tok = m.TokenMsg(shot="s", tick=7, t=0.35, holder="cam1", seq=10, deadline_s=0.05, chain=["cam2", "cam3"])
    assert live.on_message(tok, 5.0) == [Change("token")]
    assert live.holder(5.0) == "cam1" and live.tick == 7
    assert live.on_message(m.TokenDoneMsg(holder="cam1", tick=7, seq=10), 5.01) == [Change("token")]
    assert live.holders(5.02) == ("cam2",)                      # relayed: no new token from the coordinator
    assert live.on_message(m.TokenDoneMsg(holder="cam1", tick=6, seq=3), 5.02) == []   # an old tick's: nothing
    assert live.on_message(m.TokenDoneMsg(holder="cam3", tick=7, seq=12), 5.03) == []  # not the holder's
    live.on_message(m.TokenDoneMsg(holder="cam2", tick=7, seq=11), 5.04)
    assert live.holder(5.05) == "cam3"
    assert live.holder(5.04 + TOKEN_FRESH_S + 0.01) is None    # cam3 holds it but is not heard of: nobody's
    live.on_message(m.TokenDoneMsg(holder="cam3", tick=7, seq=12), 5.06)
    assert live.holder(5.07) is None                            # the chain's end: back with the coordinator
    assert set(live.drones) == {"cam1", "cam2"}                 # the token names drones; it does not make them


def test_a_drone_alive_but_not_heard_of_goes_stale_and_one_heard_again_is_fresh():
    live = LiveScene(SHOT)
    assert live.on_liveliness("skyrail/live-scene/agents/cam1", True, 10.0) == Change("alive", "cam1")
    assert live.on_liveliness("skyrail/live-scene/alive/scene", True, 10.0) is None    # not an agent
    assert live.on_liveliness("not a key", True, 10.0) is None
    assert not live.stale("cam1", 10.0 + DRONE_FRESH_S)              # its token appearing counts as heard
    assert live.stale("cam1", 10.0 + DRONE_FRESH_S + 0.01)
    live.on_message(state("cam1", 40), 11.5)
    assert not live.stale("cam1", 12.0) and live.stale("cam1", 12.6)
    live.on_message(stats("cam1", 41), 12.4)                        # any of its messages
    assert not live.stale("cam1", 12.6)
    live.on_alive("cam1", False, 20.0)
    assert not live.stale("cam1", 30.0) and not live.drones["cam1"].alive   # gone is not stale
    assert not live.stale("cam2", 30.0) and not live.stale("nobody", 30.0)


def test_a_drones_newest_state_tick_plan_stats_and_radius():
    live = LiveScene(SHOT)
    d = live.drones["cam1"]
    assert d.radius_m == 0.5 and live.drones["cam2"].radius_m == 0.4 and d.status is None and d.tick == -1
    assert live.on_message(state("cam1", 4), 1.0) == [Change("state", "cam1")]
    assert d.x[2] == 3.0 and d.tick == 4 and d.flying_state == "flying"
    assert live.on_message(state("cam1", 5, [math.nan] * 10), 1.1) == []   # no usable state: it stays where it was
    assert d.x[2] == 3.0 and d.t_s == 0.2 and d.tick == 5 and d.state.tick == 5
    live.on_message(stats("cam1", 3, 2.5), 1.2)                      # a late one does not take the tick back
    assert d.tick == 5 and d.status == "ok" and d.solve_ms == 2.5 and d.framing_px == 9.0
    states = [[0.0] * 10 for _ in range(9)]
    for k, row in enumerate(states):
        row[0] = float(k)
    plan = m.PlanMsg(drone="cam1", tick=6, t0=0.3, dt=0.05, n=8, states=[v for r in states for v in r],
                     inputs=[0.0] * 48, theta=[0.0] * 9, radius_m=0.7)
    assert live.on_message(plan, 1.3) == [Change("plan", "cam1")]
    assert d.horizon.shape == (9, 3) and d.horizon[8, 0] == 8.0 and d.radius_m == 0.7 and d.tick == 6
    assert live.on_message(state("cam9", 1), 1.4) == [Change("state", "cam9")]   # a drone not in the shot
    assert live.drone_place("cam9") == 2 and live.drone_place("cam1") == 0 and live.drones["cam9"].radius_m == 0.4


def test_the_rail_in_force_is_the_shots_with_its_events_until_the_agents_trace_says_its_own():
    live = LiveScene(SHOT)
    assert live.drones["cam1"].rail[0] == (-4.0, -2.0, 2.0)
    assert live.on_message(m.TickMsg(tick=19, t=0.95, dt=0.05), 0.0) == [Change("tick")]
    assert live.drones["cam1"].rail[0][2] == 2.0
    own = [(-4.0, -2.0, 2.5), (0.0, 0.0, 2.5), (-4.0, 2.0, 2.5)]
    assert live.on_message(trace("cam1", 19, own, version=1, closed=True), 0.0) == [Change("rail", "cam1")]
    assert live.on_message(trace("cam1", 19, own, version=1, closed=True), 0.0) == []   # nothing new
    # the shot clock reaches the events: cam2 (no trace yet) takes its event's rail, cam1 keeps its agent's own
    assert live.on_message(state("cam2", 20), 0.0) == [Change("state", "cam2"), Change("rail", "cam2")]
    assert live.drones["cam2"].rail[0] == (-2.0, -4.0, 3.0) and live.drones["cam1"].rail == own
    assert live.drones["cam1"].closed and live.drones["cam1"].framing == {"alice": (0.3, 0.6, 3.9, 1.0)}
    assert live.on_message(m.TickMsg(tick=10, t=0.5, dt=0.05), 0.0) == [Change("tick")]   # no event twice
    assert live.tick == 19


def test_actors_rounds_the_cut_and_health():
    live = LiveScene(SHOT)
    assert live.on_message(m.MocapMsg(name="bob", t=0.1, position=(1.0, 2.0, 1.0)), 0.0) == [Change("actor", "bob")]
    live.on_message(m.MocapMsg(name="zed", t=0.1, position=(0.0, 0.0, 1.0)), 0.0)
    live.on_message(m.MocapMsg(name="alice", t=0.1, position=(0.0, 1.0, 1.0)), 0.0)
    # colours by place: the shot's order (alice, bob) whatever came first, then as first heard
    assert [live.actor_place(n) for n in ("alice", "bob", "zed")] == [0, 1, 2]
    assert live.radii_of("alice") == (0.6, 0.6, 1.0) and live.radii_of("bob") == live.radii_of("zed") == (0.8, 0.8, 1.2)
    rnd = RoundMsg(tick=8, t=0.4, mode="lockstep", round_ms=4.5, wall_start=0.0, planned=["cam1", "cam2"])
    assert live.on_message(rnd, 0.0) == [Change("round")]
    assert live.on_message(RoundMsg(tick=7, t=0.35, mode="lockstep", round_ms=1.0, wall_start=0.0, planned=[]), 0.0) == []
    assert live.round.tick == 8
    assert live.on_message(CutMsg(t=0.5, tick=10, camera="cam1", reason="clean"), 0.0) == [Change("cut")]
    assert live.on_message(CutMsg(t=0.25, tick=5, camera="cam2", reason="late"), 0.0) == []
    live.on_message(CutStatus(applied=True, taken="cam2", on_air="cam1", cut=list(live.cut)), 0.0)
    assert live.on_air == "cam1" and live.taken == "cam2"
    live.on_message(HealthMsg(process="scene", pid=1, dropped=3), 0.0)
    assert live.health["scene"].dropped == 3
    assert live.on_message(m.CmdReply(request_id="r", drone="cam1", applied=True), 0.0) == []


def test_the_three_views_show_one_scene(tmp_path):
    """The director's table, the monitor's snapshot and the Foxglove scene, fed one stream, agree on it: the token's
    holder through a relay, who is stale, a drone's tick; the Foxglove rail the agent's own (closed, drawn closed)."""
    stream = [
        (state("cam1", 30), 1.0), (stats("cam1", 30), 1.0), (state("cam2", 30), 1.0), (stats("cam2", 30), 1.0),
        (m.TokenMsg(shot="s", tick=31, t=1.55, holder="cam1", seq=5, deadline_s=0.05, chain=["cam2"]), 1.5),
        (m.TokenDoneMsg(holder="cam1", tick=31, seq=5), 1.6), (state("cam1", 31), 2.0),
        (trace("cam1", 31, OWN, closed=True), 2.0),
    ]
    director = LiveScene(SHOT)
    view = monitor.MonitorView()
    for msg, now in stream:
        director.on_message(msg, now)
        view.feed(msg, now)
    for name in ("cam1", "cam2"):
        director.on_alive(name, True, 0.5)
        view.feed_live(f"skyrail/live-scene/agents/{name}", True, 0.5)
    now = 2.05
    table, snap = status_markdown(director, now), view.snapshot(now)
    assert snap["token_holder"] == director.holder(now) == "cam2" and "| cam2 (token) | stale | 30 |" in table
    assert snap["drones"]["cam2"]["stale"] and not snap["drones"]["cam1"]["stale"] and "| cam1 | yes | 31 |" in table
    assert snap["drones"]["cam1"]["tick"] == 31 and snap["drones"]["cam2"]["tick"] == 30
    assert "cam2       stale" in view.table(now)

    path = tmp_path / "scene.mcap"
    context = foxglove.Context()
    writer = foxglove.open_mcap(path, context=context)
    scene = SceneModel(context, SceneInfo.from_shot(SHOT))
    for msg, now in stream:
        scene.on_message(msg, round(now * 1e9))
    assert scene.live.drones["cam1"].closed and scene.live.holder(2.05) == "cam2"
    scene.close()
    writer.close()
    with open(path, "rb") as f:
        rails = [msg.data for _, ch, msg in make_reader(f).iter_messages(log_time_order=True) if ch.topic == TOPIC_RAILS]
    loop, open_ = Rail(OWN, closed=True).sample(100), Rail(OWN).sample(100)
    # the shot's events (at 1 s) logged the rails once; the agent's trace changed cam1's: logged again at once
    assert [struct.pack("<d", loop[60][0]) in r for r in rails] == [False] * (len(rails) - 1) + [True]
    assert struct.pack("<d", open_[60][0]) not in rails[-1]  # the loop drawn as the planner flies it


def test_the_monitor_over_zenoh_shows_the_relayed_holder_a_stale_drone_and_the_round(router_ep):
    """``skyrail monitor --once --json`` against real Zenoh sessions on loopback: two agents' liveliness tokens, cam1
    publishing states and stats, the coordinator's token to cam1 relayed to cam2 by cam1's done, cam2 silent."""
    keys = ShotKeys.for_shot(SHOT)
    ext = ExtKeys(keys)
    session = open_session(zenoh_config(connect=[router_ep]))
    stop = threading.Event()

    def publish() -> None:
        tick = 0
        while not stop.is_set():
            tick += 1
            session.put(keys.state("cam1"), m.encode(state("cam1", tick)))
            session.put(keys.stats("cam1"), m.encode(stats("cam1", tick)))
            session.put(keys.token, m.encode(m.TokenMsg(shot=SHOT.name, tick=tick, holder="cam1", seq=2 * tick,
                                                        deadline_s=0.05, chain=["cam2"])))
            session.put(keys.token_done("cam1"), m.encode(m.TokenDoneMsg(holder="cam1", tick=tick, seq=2 * tick)))
            session.put(ext.round, encode_ext(RoundMsg(tick=tick - 1, t=0.0, mode="lockstep", round_ms=3.0,
                                                       wall_start=0.0, planned=["cam1", "cam2"])))
            time.sleep(0.05)

    tokens = [session.liveliness().declare_token(keys.agent(name)) for name in ("cam1", "cam2")]
    worker = threading.Thread(target=publish, daemon=True)
    worker.start()
    try:
        out = io.StringIO()
        parser = argparse.ArgumentParser()
        monitor.add_arguments(parser)
        args = parser.parse_args(["--once", "--json", "--wait", "1.6", "--shot", SHOT.name, "--connect", router_ep])
        assert monitor.run(args, out) == 0
        snap = json.loads(out.getvalue())
    finally:
        stop.set()
        worker.join(5)
        for t in tokens:
            t.undeclare()
        session.close()
    assert snap["token_holder"] == "cam2" and snap["token_holders"] == ["cam2"]    # relayed, not cam1
    assert snap["alive"] == ["cam1", "cam2"] and set(snap["drones"]) == {"cam1", "cam2"}
    cam1, cam2 = snap["drones"]["cam1"], snap["drones"]["cam2"]
    assert cam1["alive"] and not cam1["stale"] and cam1["tick"] > 5 and cam1["status"] == "ok"
    assert cam2["alive"] and cam2["stale"] and cam2["tick"] is None and cam2["status"] is None
    assert snap["round"]["tick"] >= 5 and snap["round"]["round_ms"] == 3.0
