"""``skyrail chaos``: the seeded schedule, the invariant checker on runs made to break each invariant, the emulator's
cut link and the cluster's restart, bad input, and one short seeded run of the real studio through every kind of fault."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from bebop_bridge.emulator import BebopEmulator
from protocol.shot import builtin_shot, load_shot
from studio import cli
from studio.run.chaos import (
    FAILSAFE_S,
    KINDS,
    LEAD_S,
    OUTAGE_S,
    RECOVERY_S,
    TAIL_S,
    ChaosRun,
    Command,
    Fault,
    Segment,
    Track,
    chaos_schedule,
    check_invariants,
    max_faults,
)
from studio.run.cluster import Cluster
from vehicle import model

DRONES = ["cam1", "cam2", "cam3", "cam4"]


# --------------------------------------------------------------------------- the schedule
def test_the_same_seed_draws_the_same_schedule_and_another_seed_another():
    a = chaos_schedule(7, 20, 300.0, DRONES)
    assert a == chaos_schedule(7, 20, 300.0, DRONES)
    assert a != chaos_schedule(8, 20, 300.0, DRONES)
    assert len(a) == 20 and len({(f.t, f.kind, f.target) for f in a}) == 20


@pytest.mark.parametrize("seed", range(12))
def test_every_kind_appears_and_each_fault_recovers_before_the_next(seed):
    sched = chaos_schedule(seed, 20, 300.0, DRONES)
    assert {f.kind for f in sched} == set(KINDS)
    assert all(a.kind != b.kind for a, b in zip(sched, sched[1:]))   # never the same kind twice in a row
    assert sched[0].t >= LEAD_S and sched[-1].mend_t + RECOVERY_S[sched[-1].kind] <= 300.0 - TAIL_S
    for a, b in zip(sched, sched[1:]):
        assert a.t + OUTAGE_S[a.kind][1] + RECOVERY_S[a.kind] <= b.t + 1e-6, (a, b)
    for f in sched:
        lo, hi = OUTAGE_S[f.kind]
        assert lo <= f.outage_s <= hi
        assert f.target in (DRONES if f.kind in ("agent-kill", "link-cut") else
                            ["coordinator", "router", "recorder", "scene"])
    six = chaos_schedule(seed, len(KINDS), 120.0, DRONES)
    assert sorted(f.kind for f in six) == sorted(KINDS)


def test_a_schedule_refuses_too_many_faults_and_bad_numbers():
    n = max_faults(300.0)
    assert n >= 20
    chaos_schedule(1, n, 300.0, DRONES)
    with pytest.raises(ValueError, match=f"at most {n} fit"):
        chaos_schedule(1, n + 1, 300.0, DRONES)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="--faults"):
            chaos_schedule(1, bad, 300.0, DRONES)
    with pytest.raises(ValueError, match="--seed"):
        chaos_schedule("1", 3, 300.0, DRONES)
    with pytest.raises(ValueError, match="kinds"):
        chaos_schedule(1, 3, 300.0, DRONES, kinds=["meteor"])


# --------------------------------------------------------------------------- the checker
T0 = 1_000_000.0
DT = 0.05


def _track(p: np.ndarray, *, t: np.ndarray, roll=None, speed=None, flying=None) -> Track:
    n = len(t)
    return Track(t=t, p=p, roll=np.zeros(n) if roll is None else roll, pitch=np.zeros(n),
                 flying=flying or ["flying"] * n, speed=np.zeros(n) if speed is None else speed)


def _plans(p: np.ndarray, t: np.ndarray, every: int = 4) -> list:
    """A plan every `every` samples predicting exactly the track for the next 20 samples."""
    out = []
    for i in range(0, len(t) - 1, every):
        pos = p[i:i + 21].copy()
        out.append((t[i], t[i], DT, pos))
    return out


def _run(**over) -> ChaosRun:
    """Two drones 6 m apart flying along x at 1 m/s on their plans for 40 s; an agent kill of cam1 at 10 s
    (mended at 11 s, planning again at 15 s) during which cam1 hovers level, slowing down; every command
    answered; a recording read to its end."""
    t = T0 + np.arange(0.0, 40.0, DT)
    x = np.arange(len(t)) * DT * 1.0
    p1 = np.column_stack([x, np.zeros_like(x), np.full_like(x, 2.0)])
    p2 = p1 + [0.0, 6.0, 0.0]
    # cam1 hovers from the kill on: no new plan, and it drifts off the last one (level, drag slowing it)
    k = (t >= T0 + 10.0) & (t < T0 + 15.0)
    p1[:, 1] += np.cumsum(np.where(k, DT * 0.5, 0.0))
    tracks = {"cam1": _track(p1, t=t), "cam2": _track(p2, t=t)}
    plans = {"cam1": [pl for pl in _plans(p1, t) if not (T0 + 10.0 <= pl[0] < T0 + 15.0)], "cam2": _plans(p2, t)}
    tracks["cam1"].speed[k] = np.linspace(1.0, 0.3, int(k.sum()))
    base = {
        "t0": T0, "end": T0 + 40.0, "drones": {"cam1": 0.4, "cam2": 0.4}, "tracks": tracks, "plans": plans,
        "shot_time": lambda w: w - T0,
        "subjects": [("alice", lambda s: (s, -5.0, 1.0), np.array([0.8, 0.8, 1.2]))],
        "obstacles": [(np.array([0.0, 20.0, 1.5]), np.array([1.0, 1.0, 1.5]))],
        "faults": [Fault(10.0, "agent-kill", "cam1", 1.0)], "mended": {0: 11.0}, "resumed": {0: {"cam1": 15.0}},
        "commands": [Command(5.0, "cam1", "framing", "alice@0.5,0.5", "applied"),
                     Command(12.0, "cam1", "framing", "alice@0.5,0.5", "unanswered", "nobody answered"),
                     Command(20.0, "cam2", "framing", "nobody@0.5,0.5", "refused")],
        "segments": [Segment("shot.mcap", True, 1000, T0 + 39.8)],
    }
    base.update(over)
    return ChaosRun(**base)


def test_a_run_that_keeps_every_invariant_passes():
    v = check_invariants(_run())
    assert v["collisions"] == 0 and v["invariant_violations"] == [] and v["recording_readable"]
    assert v["min_drone_separation_m"] == pytest.approx(3.5, abs=0.01)   # cam1 drifted 2.5 m towards cam2
    j = v["judged"]
    assert j["on_plan"] > 0.8 * j["samples"] and j["hovering_in_windows"] > 0 and j["in_failsafe_time"] > 0


def test_two_drones_too_close_a_drone_in_an_actor_and_in_an_obstacle_are_collisions():
    run = _run()
    run.tracks["cam2"].p[300:310] = run.tracks["cam1"].p[300:310] + [0.0, 0.5, 0.0]   # 0.5 m < 0.8 m of radii
    run.tracks["cam2"].p[500:505] = [25.0, -5.0, 1.0]                              # where alice is at 25 s
    run.tracks["cam2"].p[700:702] = [0.0, 20.0, 1.5]                               # the obstacle's centre
    v = check_invariants(run)
    whats = [c["what"] for c in v["collision_list"]]
    assert v["collisions"] == 3, whats
    assert any("cam1 and cam2" in w for w in whats) and any("alice" in w for w in whats)
    assert any("obstacle 0" in w for w in whats)


def test_a_drone_off_its_plan_outside_any_fault_is_a_violation():
    run = _run()
    run.tracks["cam2"].p[400:420, 2] += 2.0
    run.tracks["cam2"].roll[400:420] = 0.2    # flown (tilted), not hovering
    v = check_invariants(run)
    bad = [x for x in v["invariant_violations"] if x["kind"] == "off its plan"]
    assert len(bad) == 1 and bad[0]["drone"] == "cam2" and bad[0]["t"] == pytest.approx(20.0)


def test_a_drone_still_flown_after_its_failsafe_time_is_a_violation_and_within_it_is_not():
    run = _run()
    t = run.tracks["cam1"].t
    late = (t >= T0 + 10.0 + FAILSAFE_S["agent-kill"] + 0.2) & (t < T0 + 14.0)
    run.tracks["cam1"].roll[late] = 0.15
    early = (t >= T0 + 10.0) & (t < T0 + 10.0 + FAILSAFE_S["agent-kill"])
    run.tracks["cam1"].pitch[early] = 0.3   # still tilted within the failsafe's time: allowed
    v = check_invariants(run)
    bad = v["invariant_violations"]
    assert [x["kind"] for x in bad] == ["not hovering after agent-kill"], bad
    assert "tilted 8.6 deg" in bad[0]["what"]
    # level but speeding up is not hovering either
    run = _run()
    k = (t >= T0 + 12.0) & (t < T0 + 13.0)
    run.tracks["cam1"].speed[k] = 1.5
    assert [x["kind"] for x in check_invariants(run)["invariant_violations"]] == ["not hovering after agent-kill"]


def test_a_drone_that_never_plans_again_must_hover_to_the_end():
    run = _run(resumed={})
    assert check_invariants(run)["invariant_violations"] == []   # it hovers on (its speed falls to 0.3 and stays)
    run.tracks["cam1"].roll[-40:] = 0.2
    assert [x["kind"] for x in check_invariants(run)["invariant_violations"]] == ["not hovering after agent-kill"]


def test_an_unanswered_command_is_a_violation_unless_its_agent_or_the_router_was_down():
    run = _run()
    run.commands.append(Command(30.0, "cam2", "framing", "alice@0.5,0.5", "unanswered", "nobody answered"))
    run.commands.append(Command(31.0, "cam2", "framing", "alice@0.5,0.5", "pending"))   # the run ended before its answer
    bad = [x for x in check_invariants(run)["invariant_violations"] if x["kind"] == "command not answered"]
    assert [(x["t"], x["drone"]) for x in bad] == [(30.0, "cam2"), (31.0, "cam2")]
    # the one at 12 s went to cam1 while its agent was dead: excused; the same to cam2 is not
    run = _run()
    run.commands[1] = Command(12.0, "cam2", "framing", "alice@0.5,0.5", "unanswered", "nobody answered")
    assert [x["drone"] for x in check_invariants(run)["invariant_violations"]] == ["cam2"]
    run = _run(faults=[Fault(10.0, "router-restart", "router", 1.0)], resumed={0: {"cam1": 15.0, "cam2": 14.0}})
    run.commands[1] = Command(12.0, "cam2", "framing", "alice@0.5,0.5", "unanswered", "nobody answered")
    assert [x for x in check_invariants(run)["invariant_violations"] if x["kind"] == "command not answered"] == []


def test_an_unreadable_or_short_recording_is_a_violation():
    run = _run(segments=[Segment("shot.mcap", True, 500, T0 + 17.0, killed_at=T0 + 17.5),
                         Segment("shot.1.mcap", False, 10, T0 + 20.0, error="InvalidMagic")])
    v = check_invariants(run)
    assert not v["recording_readable"]
    assert [x["kind"] for x in v["invariant_violations"]] == ["recording unreadable"]
    run = _run(segments=[Segment("shot.mcap", True, 500, T0 + 15.0, killed_at=T0 + 17.5),
                         Segment("shot.1.mcap", True, 900, T0 + 37.0)])
    v = check_invariants(run)
    assert not v["recording_readable"]
    whats = [x["what"] for x in v["invariant_violations"]]
    assert len(whats) == 2 and "2.50 s before its recorder's kill" in whats[0] and "3.00 s before the run's end" in whats[1]
    assert not check_invariants(_run(segments=[]))["recording_readable"]


# --------------------------------------------------------------------------- the shell's parts
def test_an_emulators_cut_link_loses_every_datagram_until_restored():
    emu = BebopEmulator(None, model.hover_state((0.0, 0.0, 2.0))).start()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            emu.cut_link(True)
            assert emu.link_cut
            s.sendto(b"garbage", ("127.0.0.1", emu.c2d_port))
            deadline = time.monotonic() + 5
            while emu.lost_while_cut == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert emu.lost_while_cut >= 1 and emu.garbage_datagrams == 0
            emu.cut_link(False)
            s.sendto(b"garbage", ("127.0.0.1", emu.c2d_port))
            while emu.garbage_datagrams == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert emu.garbage_datagrams == 1
        assert emu.flying_state == "hovering"   # the drone flew on through the cut
    finally:
        emu.stop()


def test_a_cluster_restarts_a_child_with_its_command_and_one_still_running_is_refused(tmp_path):
    cl = Cluster(tmp_path / "logs")
    try:
        first = cl.start("tool", ["router", "--help"], connect=False)
        first.proc.wait(timeout=60)
        again = cl.restart("tool")
        assert again.args == first.args and again.proc.pid != first.proc.pid
        again.proc.wait(timeout=60)
        assert again.proc.returncode == 0
        assert "restarted:" in (tmp_path / "logs" / "tool.log").read_text()
        cl.start("sleeper", ["router", "--listen", f"tcp/127.0.0.1:{0}"], connect=False)
        with pytest.raises(RuntimeError, match="still running"):
            cl.restart("sleeper")
    finally:
        cl.stop_all()


@pytest.mark.parametrize("argv, says", [
    (["no-such-shot", "--seed", "1", "--faults", "3"], "no-such-shot"),
    (["demo", "--seed", "1", "--faults", "0"], "--faults"),
    (["demo", "--seed", "one", "--faults", "3"], "--seed"),
    (["demo", "--seed", "1", "--faults", "3", "--minutes", "0"], "--minutes"),
    (["demo", "--seed", "1", "--faults", "40", "--minutes", "1"], "at most"),
    (["demo", "--seed", "1", "--faults", "3", "--drones", "5"], "--drones"),
])
def test_chaos_refuses_bad_input_with_exit_2(argv, says, capsys):
    try:
        code = cli.main(["chaos", *argv])
    except SystemExit as exc:   # argparse's own refusal
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and says in err, err


# --------------------------------------------------------------------------- a real run
@pytest.mark.slow
def test_a_short_seeded_chaos_run_of_two_emulated_drones_keeps_every_invariant(tmp_path):
    """Six faults, one of every kind, in 90 s of the demo shot on two emulated Bebops."""
    out, figures = tmp_path / "chaos", tmp_path / "figures.json"
    assert len(load_shot(builtin_shot("demo")).drones) == 2
    r = subprocess.run([sys.executable, "-m", "studio.cli", "chaos", "demo", "--seed", "1", "--faults", "6",
                        "--minutes", "1.5", "--out", str(out), "--json", str(figures)],
                       capture_output=True, text=True, timeout=400)
    got = json.loads(figures.read_text())
    assert got == json.loads((out / "chaos.json").read_text())
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-3000:]
    assert {"seed", "faults", "collisions", "invariant_violations", "recording_readable"} <= set(got)
    assert got["seed"] == 1 and got["collisions"] == 0 and got["invariant_violations"] == [] and got["recording_readable"]
    assert [(f["t"], f["kind"], f["target"]) for f in got["faults"]] == [
        (f.t, f.kind, f.target) for f in chaos_schedule(1, 6, 90.0, ["cam1", "cam2"])]
    assert {f["kind"] for f in got["faults"]} == set(KINDS)
    for f in got["faults"]:   # every fault fired and was mended, and every drone it grounded planned again
        assert f["mended_t"] is not None and f["mended_t"] >= f["t"]
        if f["kind"] != "recorder-kill":
            assert f["resumed_t"], f
    assert len(got["recording"]) == 2 and all(s["readable"] and s["messages"] > 0 for s in got["recording"])
    assert sum(c["outcome"] in ("applied", "refused") for c in got["commands"]) >= len(got["commands"]) - 2
    assert any(c["outcome"] == "refused" for c in got["commands"])
    j = got["judged"]
    assert j["on_plan"] > 0.5 * j["samples"] and j["hovering_in_windows"] > 0
    assert "every invariant held" in r.stdout


# --------------------------------------------------------------------------- what the long run found
class _Reply:
    def __init__(self, payload: bytes) -> None:
        self.ok, self.payload = True, payload


class _MemoryBridge:
    """The scene's memory of the drones' last reported states, answering the agent's query as the scene does."""

    def __init__(self, states: dict) -> None:
        self.states = states
        self.asked: list[str] = []

    async def query(self, key: str, timeout: float) -> list[_Reply]:
        from protocol.messages import encode

        self.asked.append(key)
        msg = self.states.get(key.rsplit("/", 1)[-1])
        return [] if msg is None else [_Reply(encode(msg))]


@pytest.mark.parametrize("link", ["bebop://127.0.0.1:44444", "fake://", "bebop-emulator://"])
def test_an_agent_started_again_mid_shot_takes_its_drone_to_be_where_it_was_last_reported(link):
    """A Bebop's link calibrates its heading and height to the start state it is given: an agent started again must
    give it where the drone is (``skyrail chaos`` found a restarted agent given the shot's start, its heading off by
    the yaw its drone had turned: it flew loops into its neighbours). ``--no-resume``: the shot's start."""
    import asyncio

    from agent.service import Agent, AgentConfig
    from protocol.keys import ShotKeys
    from protocol.messages import DroneStateMsg

    shot = load_shot(builtin_shot("demo"))
    turned = model.hover_state((1.0, -2.0, 2.5), 2.0)
    memory = _MemoryBridge({"cam1": DroneStateMsg(drone="cam1", tick=812, t=40.6, x=[float(v) for v in turned],
                                                  flying_state="flying")})
    agent = Agent.__new__(Agent)   # only what choosing the start state needs: no solver, no Zenoh
    agent.name, agent.keys, agent.last_tick = "cam1", ShotKeys.for_shot(shot), -1
    d = shot.drone("cam1")
    agent.x0 = model.hover_state(d.start, d.yaw, d.gimbal_tilt)
    agent.cfg = AgentConfig(shot=shot, drone="cam1", zenoh=None, link_uri=link)
    x0 = asyncio.run(agent._resume_x0(memory))
    assert np.allclose(x0, turned) and agent.last_tick == 812
    agent.cfg = AgentConfig(shot=shot, drone="cam1", zenoh=None, link_uri=link, resume=False)
    assert np.allclose(asyncio.run(agent._resume_x0(memory)), agent.x0)
    agent.cfg = AgentConfig(shot=shot, drone="cam1", zenoh=None, link_uri=link)
    assert np.allclose(asyncio.run(agent._resume_x0(_MemoryBridge({}))), agent.x0)   # nothing reported: the start
