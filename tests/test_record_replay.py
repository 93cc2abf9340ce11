"""Tests of ``skyrail record`` and ``skyrail replay`` (studio/recording/record.py, studio/recording/replay.py) with real Zenoh
sessions on loopback.

A router session in this process, clients for the publisher, the recorder and the
subscribers; the MCAP files are read back with the ``mcap`` library's reader. Every wait is
bounded.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import threading
import time
from pathlib import Path

import jsonschema
import msgspec
import pytest
import zenoh
from mcap.reader import make_reader

from agent.simulate import run_shot
from protocol import messages as m
from protocol.keys import ShotKeys
from protocol.zenoh_glue import AsyncBridge, open_bridge, open_session, zenoh_config
from studio.recording import record as rec_mod
from studio.recording import replay as replay_mod
from studio.recording.foxglove_scene import TOPIC_ACTORS, TOPIC_DRONES, TOPIC_HORIZONS, TOPIC_RAILS, TOPIC_TF, pose_topic
from studio.recording.record import Recorder, record, write_shotlog_mcap
from studio.recording.replay import read_skyrail, replay
from tests.helpers import client_args, shot_from_toml

WAIT = 5.0
SHOT_TOML = """
name = "record test"
duration = 0.5
dt = 0.05
horizon = 8

[[subjects]]
name = "alice"
radii = [0.6, 0.6, 1.0]
path = [[0.0, 0.0, 0.0, 1.0], [1.0, 0.5, 0.0, 1.0]]

[[drones]]
name = "cam1"
start = [-4.0, 0.0, 2.0]
gimbal_tilt = -0.2
rail = [[-4.0, -2.0, 2.0], [-4.0, 2.0, 2.0]]

[[drones.framing]]
subject = "alice"
distance = 4.0

[[drones]]
name = "cam2"
start = [0.0, -4.0, 2.0]
yaw = 1.5708
gimbal_tilt = -0.2
rail = [[-2.0, -4.0, 2.0], [2.0, -4.0, 2.0]]

[[drones.framing]]
subject = "alice"
distance = 4.0

[[obstacles]]
center = [3.0, 3.0, 1.0]
radii = [0.5, 0.5, 1.0]
"""
SHOT = shot_from_toml(SHOT_TOML)
K = ShotKeys.for_shot(SHOT)


def state(drone: str, tick: int) -> m.DroneStateMsg:
    return m.DroneStateMsg(drone=drone, tick=tick, t=tick * 0.05, x=[-4.0 + 0.01 * tick, 0.0, 2.0, 0.2, 0, 0, 0, 0, -0.2, 0],
                           flying_state="flying")


def plan(drone: str, tick: int) -> m.PlanMsg:
    n = 8
    states = [v for k in range(n + 1) for v in (-4.0 + 0.05 * k, 0.0, 2.0, 0, 0, 0, 0, 0, -0.2, 0)]
    return m.PlanMsg(drone=drone, tick=tick, t0=tick * 0.05, dt=0.05, n=n, states=states, inputs=[0.0] * (n * 6),
                     theta=[0.05 * k for k in range(n + 1)], radius_m=0.4)


def traffic() -> list[tuple[str, bytes]]:
    """A known mix of messages on several keys, interleaved as a shot would send them (plus one garbage payload)."""
    out: list[tuple[str, bytes]] = []
    for tick in range(6):
        out.append((K.tick, m.encode(m.TickMsg(tick=tick, t=tick * 0.05, dt=0.05))))
        out.append((K.mocap("alice"), m.encode(m.MocapMsg(name="alice", t=tick * 0.05, position=(0.05 * tick, 0.0, 1.0)))))
        out.append((K.state("cam1"), m.encode(state("cam1", tick))))
        if tick % 2 == 0:
            out.append((K.plan("cam1"), m.encode(plan("cam1", tick))))
            out.append((K.state("cam2"), m.encode(state("cam2", tick))))
        if tick == 3:
            out.append((K.stats("cam1"), b"\xc1 not msgpack"))
        out.append((K.stats("cam1"), m.encode(m.SolveStatsMsg(drone="cam1", tick=tick, solve_ms=1.0 + tick))))
    return out


def counts(items: list[tuple[str, bytes]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for key, _ in items:
        out[key] = out.get(key, 0) + 1
    return out


def read_all(path: Path) -> tuple[dict[str, int], dict[str, list[bytes]], dict[str, tuple[str, str, str, dict]], list]:
    """(message count per topic from the summary statistics, payloads per topic, channel facts per topic, messages)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        channels = {}
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            channels[ch.topic] = (ch.message_encoding, schema.name if schema else "", schema.encoding if schema else "",
                                  dict(ch.metadata))
        payloads: dict[str, list[bytes]] = {}
        msgs = []
        for schema, ch, msg in reader.iter_messages(log_time_order=True):
            payloads.setdefault(ch.topic, []).append(msg.data)
            msgs.append((ch.topic, msg, schema))
    return stats, payloads, channels, msgs


class RecorderThread:
    """``record()`` in a thread, with its Recorder once it is ready."""

    def __init__(self, ep: str, path: Path, shot=None) -> None:
        self.ready = threading.Event()
        self.stop = threading.Event()
        self.recorder: Recorder | None = None
        self.summary = None
        self.session = open_session(client_args(ep))

        def on_ready(r: Recorder) -> None:
            self.recorder = r
            self.ready.set()

        def target() -> None:
            self.summary = record(self.session, path, stop_event=self.stop, shot=shot, on_ready=on_ready)

        self.thread = threading.Thread(target=target, daemon=True)
        self.thread.start()
        assert self.ready.wait(WAIT), "the recorder did not get ready"

    async def wait_written(self, n: int) -> None:
        end = time.monotonic() + WAIT
        while self.recorder.written < n:
            assert time.monotonic() < end, f"the recorder wrote {self.recorder.written} of {n} samples"
            await asyncio.sleep(0.01)

    def finish(self):
        self.stop.set()
        self.thread.join(WAIT)
        assert not self.thread.is_alive()
        self.session.close()
        return self.summary


async def publish(bridge: AsyncBridge, items: list[tuple[str, bytes]], gap_s: float = 0.0) -> None:
    pubs = {key: bridge.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            for key in dict.fromkeys(k for k, _ in items)}
    for pub in pubs.values():
        assert await bridge.wait_matching(pub, WAIT)
    for key, data in items:
        pubs[key].put(data)
        if gap_s:
            await asyncio.sleep(gap_s)


# --------------------------------------------------------------------------- record
@pytest.mark.asyncio
async def test_a_recording_holds_every_channel_with_the_counts_that_were_published(router_ep, tmp_path):
    path = tmp_path / "shot.mcap"
    items = traffic()
    rt = RecorderThread(router_ep, path, shot=SHOT)
    try:
        async with open_bridge(client_args(router_ep)) as bridge:
            token = bridge.declare_token(K.agent("cam1"))
            await publish(bridge, items)
            await rt.wait_written(len(items) + 1)
            token.undeclare()
            await rt.wait_written(len(items) + 2)
    finally:
        summary = rt.finish()
    assert summary.counts == counts(items)
    assert summary.liveliness_events == 2 and summary.undecodable == 1

    stats, payloads, channels, _ = read_all(path)
    # every skyrail key: its own msgpack channel, the published count, the bytes as they were on the wire
    for key, n in counts(items).items():
        assert stats[key] == n, key
        assert payloads[key] == [d for k, d in items if k == key]
        encoding, schema_name, schema_encoding, meta = channels[key]
        assert (encoding, schema_encoding) == ("msgpack", "jsonschema")
        assert meta == {"zenoh_key": key, "zenoh_kind": "put"}
    assert channels[K.plan("cam1")][1] == "skyrail.PlanMsg" and channels[K.tick][1] == "skyrail.TickMsg"
    # the JSON mirrors: one per decodable message (the garbage one is recorded raw, not mirrored)
    for key, n in counts(items).items():
        assert stats["/" + key] == n - (1 if key == K.stats("cam1") else 0)
    # the liveliness token came and went
    assert [json.loads(p) for p in payloads[K.agent("cam1")]] == [{"alive": True}, {"alive": False}]
    assert channels[K.agent("cam1")][3]["zenoh_kind"] == "liveliness"
    # the Foxglove scene, derived from the traffic and the shot
    assert stats[TOPIC_DRONES] == 6 + 3 and stats[TOPIC_TF] == 6 + 3
    assert stats[TOPIC_HORIZONS] == 3 and stats[TOPIC_ACTORS] == 6
    assert stats[pose_topic("cam1")] == 6 and stats[pose_topic("cam2")] == 3
    assert stats[TOPIC_RAILS] >= 1 and b"rail/cam2" in payloads[TOPIC_RAILS][0]
    for topic, schema in ((TOPIC_DRONES, "foxglove.SceneUpdate"), (TOPIC_TF, "foxglove.FrameTransforms"),
                          (pose_topic("cam1"), "foxglove.PoseInFrame")):
        assert channels[topic][:3] == ("protobuf", schema, "protobuf")
    assert b"drone/cam1" in payloads[TOPIC_DRONES][0]


@pytest.mark.asyncio
async def test_json_mirrors_match_their_schemas_and_the_raw_messages(router_ep, tmp_path):
    path = tmp_path / "mirror.mcap"
    items = [(k, d) for k, d in traffic() if not d.startswith(b"\xc1")]
    rt = RecorderThread(router_ep, path)
    try:
        async with open_bridge(client_args(router_ep)) as bridge:
            await publish(bridge, items)
            await rt.wait_written(len(items))
    finally:
        rt.finish()
    _, payloads, _, msgs = read_all(path)
    for topic, msg, schema in msgs:
        if not topic.startswith("/skyrail/"):
            continue
        doc = json.loads(msg.data)
        jsonschema.validate(doc, json.loads(schema.data))
        raw = m.decode(payloads[topic[1:]][0], m.AnyMessage)
        assert doc["type"] == raw.__struct_config__.tag
    for key in counts(items):
        assert [m.decode(d, m.AnyMessage) for d in payloads[key]] == \
            [msgspec.json.decode(j, type=m.AnyMessage) for j in payloads["/" + key]]


def test_record_cli_writes_a_file_and_refuses_to_overwrite_it(router_ep, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    rec_mod.add_arguments(parser)
    path = tmp_path / "cli.mcap"
    args = parser.parse_args([str(path), "--duration", "0.2", "--connect", router_ep])
    assert rec_mod.run(args) == 0
    out = capsys.readouterr().out
    assert f"recording skyrail/** to {path}" in out and str(path) in out.splitlines()[-1]
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None
    assert rec_mod.run(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert rec_mod.run(parser.parse_args([str(tmp_path / "nowhere" / "x.mcap"), "--connect", router_ep])) == 2
    assert rec_mod.run(parser.parse_args([str(tmp_path / "y.mcap"), "--duration", "-1"])) == 2


# --------------------------------------------------------------------------- replay
@pytest.mark.asyncio
async def test_a_replay_reproduces_what_a_subscriber_saw(router_ep, tmp_path):
    path = tmp_path / "live.mcap"
    items = [(k, d) for k, d in traffic() if not d.startswith(b"\xc1")]
    rt = RecorderThread(router_ep, path)
    try:
        async with open_bridge(client_args(router_ep)) as bridge:
            live = bridge.subscribe(K.everything)
            token = bridge.declare_token(K.agent("cam2"))
            await publish(bridge, items, gap_s=0.01)
            seen_live = [await asyncio.wait_for(live.get(), WAIT) for _ in items]
            await rt.wait_written(len(items) + 1)
            token.undeclare()
            await rt.wait_written(len(items) + 2)
    finally:
        rt.finish()
    recorded = [(t, key, data) for t, kind, key, data in read_skyrail(path) if kind == "put"]
    assert sorted((k, d) for _, k, d in recorded) == sorted(seen_live)

    async with open_bridge(client_args(router_ep)) as bridge:
        got = bridge.subscribe(K.everything)
        alive = bridge.liveliness(K.all_agents, history=False)
        session = bridge.session
        summary = await asyncio.to_thread(replay, session, path, 1.0)
        seen = []
        while len(seen) < len(items):
            key, data = await asyncio.wait_for(got.get(), WAIT)
            seen.append((key, data, time.perf_counter()))
        events = [await asyncio.wait_for(alive.get(), WAIT) for _ in range(2)]
    assert summary.counts == counts(items) and summary.liveliness_events == 2
    # same keys, same bytes, same order as recorded; per key as the live subscriber saw them
    assert [(k, d) for k, d, _ in seen] == [(k, d) for _, k, d in recorded]
    for key in counts(items):
        assert [d for k, d, _ in seen if k == key] == [d for k, d in seen_live if k == key]
    assert [(e.key, e.alive) for e in events] == [(K.agent("cam2"), True), (K.agent("cam2"), False)]
    # with the recorded timing: the last message not before its recorded offset (how exact is the speed test's)
    span_recorded = (recorded[-1][0] - recorded[0][0]) / 1e9
    assert summary.duration_s >= span_recorded - 1e-6


@pytest.mark.asyncio
async def test_replay_keeps_the_recorded_timing_scaled_by_speed(router_ep, tmp_path):
    """Recorded 100 ms apart, replayed at speed 4: no message before its scaled offset (25 ms apart, a bound a busy
    machine cannot break), in the recorded order, and the whole faster than at speed 2 would be (the factor is
    applied, not ignored or halved). How evenly the gaps come out is a figure, not checked here."""
    path = tmp_path / "timed.mcap"
    t0 = time.time_ns()
    gap_s, speed = 0.1, 4.0
    made = [lambda i: (K.state("cam1"), state("cam1", i)), lambda i: (K.tick, m.TickMsg(tick=i, t=i * 0.05, dt=0.05)),
            lambda i: (K.mocap("alice"), m.MocapMsg(name="alice", t=i * 0.05, position=(0.0, 0.0, 1.0)))]
    sent = [made[i % 3](i) for i in range(12)]
    with Recorder(path) as r:
        for i, (key, msg) in enumerate(sent):
            r.put(key, m.encode(msg), t0 + round(i * gap_s * 1e9))
    async with open_bridge(client_args(router_ep)) as bridge:
        got = bridge.subscribe(K.everything)
        arrivals = []
        started: list[float] = []

        async def collect() -> None:
            for _ in range(12):
                key, data = await asyncio.wait_for(got.get(), WAIT)
                arrivals.append((time.perf_counter(), key, data))

        task = asyncio.create_task(collect())
        summary = await asyncio.to_thread(replay, bridge.session, path, speed,
                                          on_start=lambda: started.append(time.perf_counter()))
        await asyncio.wait_for(task, WAIT)
    assert summary.messages == 12
    assert [(k, d) for _, k, d in arrivals] == [(k, m.encode(msg)) for k, msg in sent]
    early = [(i, round(t - started[0], 3)) for i, (t, _, _) in enumerate(arrivals) if t - started[0] < i * gap_s / speed]
    assert not early, f"arrived before their scaled offset (index, s after the start): {early}"
    assert 11 * gap_s / speed <= summary.duration_s < 11 * gap_s / (speed / 2)


def test_replay_cli_refuses_what_is_not_a_recording(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    replay_mod.add_arguments(parser)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    assert replay_mod.run(parser.parse_args([str(bad)])) == 2
    assert "cannot read it as MCAP" in capsys.readouterr().err
    assert replay_mod.run(parser.parse_args([str(tmp_path / "missing.mcap")])) == 2
    with pytest.raises(SystemExit):
        parser.parse_args([str(bad), "--speed", "0"])
    with pytest.raises(ValueError, match="speed"):
        replay(zenoh_config(), bad, speed=-1.0)


# --------------------------------------------------------------------------- an in-process run
def test_a_sim_run_becomes_an_mcap_in_the_recording_format(tmp_path):
    log = run_shot(SHOT)
    path = write_shotlog_mcap(SHOT, log, tmp_path / "sim.mcap", start_ns=1_700_000_000_000_000_000)
    stats, payloads, channels, msgs = read_all(path)
    ticks = log.ticks
    assert stats[K.tick] == ticks + 1 and stats[K.mocap("alice")] == ticks + 1
    for d in log.drones:
        assert stats[K.state(d.name)] == ticks + 1 and stats[K.stats(d.name)] == ticks
        got = [m.decode(p, m.DroneStateMsg) for p in payloads[K.state(d.name)]]
        assert [g.x for g in got] == [list(map(float, x)) for x in d.states]
        assert channels[K.state(d.name)][:3] == ("msgpack", "skyrail.DroneStateMsg", "jsonschema")
    assert stats[TOPIC_HORIZONS] == ticks * len(log.drones)
    assert stats[TOPIC_DRONES] == (ticks + 1) * len(log.drones)
    first = min(msg.log_time for _, msg, _ in msgs)
    last = max(msg.log_time for _, msg, _ in msgs)
    assert first == 1_700_000_000_000_000_000 and last - first == pytest.approx(ticks * SHOT.dt * 1e9)
    # the cut, as the scene publishes it live, and the frame "program" on the camera on air
    from protocol.runtime import CutMsg, ExtKeys, decode_ext
    from studio.measure.metrics import cut_of

    cut_key = ExtKeys(K).cut
    recorded = [decode_ext(p, CutMsg) for p in payloads[cut_key]]
    assert [(c.t, c.camera, c.reason) for c in recorded] == [(e.t, e.camera, e.reason) for e in cut_of(SHOT, log)[0]]
    assert channels[cut_key][:3] == ("msgpack", "skyrail.CutMsg", "jsonschema")
    assert stats["/tf"] == (ticks + 1) * len(log.drones) + len(recorded)   # a drone's frames each state, one per cut
    program = [msg.data for topic, msg, _ in msgs if topic == "/tf" and b"program" in msg.data]
    assert len(program) == len(recorded) and all(f"{c.camera}/camera".encode() in p for p, c in zip(program, recorded))


class RoundLike(msgspec.Struct, tag="round", tag_field="type", kw_only=True):
    """A service's own message on a family the protocol does not know."""

    v: int = 1
    tick: int
    round_ms: float


def test_keys_of_other_families_are_recorded_raw_and_mirrored_untyped_or_typed_once_registered(tmp_path):
    from studio.recording.foxglove_sink import register_kind

    key = f"{K.prefix}/round"
    payloads = [msgspec.msgpack.encode(RoundLike(tick=i, round_ms=1.5 * i)) for i in range(3)]
    for name, registered in (("plain.mcap", False), ("typed.mcap", True)):
        register_kind("round", RoundLike if registered else None)
        try:
            with Recorder(tmp_path / name) as r:
                for i, p in enumerate(payloads):
                    r.put(key, p, 1_000 + i)
                r.put(f"{K.prefix}/round", b"\xc1", 2_000)   # not even msgpack: recorded, not mirrored
                summary = r.summary()
        finally:
            register_kind("round", None)
        stats, got, channels, _ = read_all(tmp_path / name)
        assert got[key] == [*payloads, b"\xc1"] and stats["/" + key] == 3
        assert [json.loads(j)["round_ms"] for j in got["/" + key]] == [0.0, 1.5, 3.0]
        if registered:
            assert channels[key][1:3] == ("skyrail.RoundLike", "jsonschema") and summary.undecodable == 1
        else:
            assert channels[key][1] == channels["/" + key][1] == "skyrail.round" and summary.undecodable == 0


# --------------------------------------------------------------------------- a recorder killed mid-shot
@pytest.mark.slow
def test_a_sigkilled_recorder_loses_at_most_two_seconds_and_replay_plays_what_it_recovered(router_ep, tmp_path):
    import signal
    import subprocess
    import sys

    from helpers import wait_until

    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "studio.cli", "record", str(path), "--connect", router_ep],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with proc:
        try:
            assert "recording" in proc.stdout.readline()
            session = open_session(client_args(router_ep))
            key = ShotKeys.for_shot("crash").state("cam1")
            pub = session.declare_publisher(key)
            sent: list[float] = []
            try:
                wait_until(lambda: pub.matching_status.matching, WAIT, "the recorder subscribed")
                for i in range(60):   # 3 s at 20 Hz
                    state = m.DroneStateMsg(drone="cam1", tick=i, t=0.05 * i, x=[0.0] * 10)
                    pub.put(m.encode(state))
                    sent.append(time.monotonic())
                    time.sleep(0.05)
                t_kill = time.monotonic()
                proc.send_signal(signal.SIGKILL)
                proc.wait(timeout=10)
            finally:
                pub.undeclare()
                session.close()
        finally:
            proc.kill()
    assert replay_mod.is_truncated(path)   # no summary: the file was never finished
    got = [msgspec.msgpack.decode(data, type=m.DroneStateMsg) for _, kind, k, data in read_skyrail(path)
           if kind == "put" and k == key]
    must = sum(1 for t in sent if t < t_kill - 2.0)
    assert len(got) >= must > 0, (len(got), must)
    assert [s.tick for s in got] == list(range(len(got)))   # in order, from the start, nothing lost before the cut
    r = subprocess.run([sys.executable, "-m", "studio.cli", "replay", str(path), "--speed", "20", "--connect",
                        router_ep], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert f"a truncated recording: recovered {len(got)} message(s)" in r.stdout, r.stdout
