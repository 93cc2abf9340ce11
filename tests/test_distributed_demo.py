"""``skyrail demo`` with real processes over Zenoh reproduces ``skyrail sim``; the service commands' bad input; set and monitor alone."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time

import msgspec
import pytest
from test_distributed_support import short_shot, write_shot

from agent.simulate import run_shot
from helpers import reaped
from studio.measure.metrics import compute_metrics

pytestmark = pytest.mark.slow   # real processes over Zenoh


def skyrail(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "studio.cli", *args], capture_output=True, text=True, timeout=timeout)


def assert_same(a, b, path=""):
    """Equal JSON values, floats to 1e-9."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{path}: {a} != {b}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert a is not None and b is not None and math.isclose(a, b, rel_tol=0, abs_tol=1e-9), f"{path}: {a} != {b}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def test_demo_gives_the_same_metrics_as_sim(tmp_path):
    shot = short_shot(2.0)  # two drones, two actors, a rail change and two framing changes while flying
    path = write_shot(tmp_path / "shot.toml", shot)
    out = tmp_path / "demo"
    r = skyrail("demo", str(path), "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"report: {out / 'metrics.json'}" in r.stdout and "files:" in r.stdout
    for name in ("top.png", "contact_sheet.png", "cameras.mp4", "index.html", "shot.mcap"):
        assert (out / name).stat().st_size > 0, name   # every demo run is also recorded to MCAP
    assert "agent process(es)" in r.stdout and "safety:" in r.stdout
    demo = json.loads((out / "metrics.json").read_text())
    sim = compute_metrics(shot, run_shot(shot))
    assert demo["ticks"] == shot.ticks == 40
    assert demo["timing"]["missed_deadlines"] == 0 and demo["timing"]["solver_failures"] == 0
    demo.pop("timing"), sim.pop("timing")
    assert_same(json.loads(json.dumps(sim)), demo)
    for name in ("router", "scene", "coordinator", "agent-cam1", "agent-cam2"):
        assert (out / "logs" / f"{name}.log").exists()
    assert "applied rail command" in (out / "logs" / "agent-cam1.log").read_text()
    # the live cut, as the scene published it over Zenoh and the recording kept it, is the report's cut
    assert recorded_cut(out / "shot.mcap", shot) == [(e["t"], e["camera"], e["reason"]) for e in demo["cut"]]
    # the report of the recording (skyrail report: the same log builder from the recorded turns) is the demo's
    again = tmp_path / "again"
    r = skyrail("report", str(out / "shot.mcap"), "--shot", str(path), "--out", str(again))
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"report: {again / 'metrics.json'}" in r.stdout
    recorded = json.loads((again / "metrics.json").read_text())
    assert recorded.pop("plant") == {"name": "recorded", "noise": None, "latency_ms": None}
    assert recorded.pop("timing")["missed_deadlines"] == 0
    demo.pop("plant")
    assert_same(demo, recorded)
    r = skyrail("report", str(out / "shot.mcap"), "--shot", "fig7-four-drones", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "no turn of shot" in r.stderr   # another shot's recording


def test_a_noisy_late_demo_flies_what_sim_flies_with_the_same_seed(tmp_path):
    """One world: the scene's motion capture is the sim's (agent.world: each actor 50 ms late with 2 cm of noise from
    the run's seed), every drone's link is seeded as the sim seeds it (the run's seed + its index), and the demo
    stays in lockstep: ``demo --noise 0.02 --latency-ms 50 --seed 3`` gives sim's metrics.json to 1e-9."""
    from bebop_bridge.plant import Mismatch

    shot = short_shot(2.0)
    path = write_shot(tmp_path / "shot.toml", shot)
    out = tmp_path / "demo"
    r = skyrail("demo", str(path), "--out", str(out), "--noise", "0.02", "--latency-ms", "50", "--seed", "3")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "real time" not in r.stdout   # noise and latency on fake:// links keep the lockstep
    demo = json.loads((out / "metrics.json").read_text())
    sim = compute_metrics(shot, run_shot(shot, seed=3, mismatch=Mismatch(noise=0.02, latency_ms=50)))
    assert demo["plant"] == sim["plant"] == {"name": "ideal", "noise": 0.02, "latency_ms": 50.0}
    demo.pop("timing"), sim.pop("timing")
    assert_same(json.loads(json.dumps(sim)), demo)
    other = compute_metrics(shot, run_shot(shot, seed=4, mismatch=Mismatch(noise=0.02, latency_ms=50)))
    with pytest.raises(AssertionError):   # the seed matters: another one flies another run
        assert_same(json.loads(json.dumps(other))["framing"], demo["framing"])


def recorded_cut(path, shot):
    from mcap.reader import make_reader

    from protocol.keys import ShotKeys
    from protocol.runtime import CutMsg, ExtKeys, decode_ext

    topic = ExtKeys(ShotKeys.for_shot(shot)).cut
    with open(path, "rb") as f:
        msgs = [decode_ext(m.data, CutMsg) for _, ch, m in make_reader(f).iter_messages(topics=[topic])]
    return [(round(c.t, 3), c.camera, c.reason) for c in msgs]


def demo_equals_sim(tmp_path, shot):
    """`shot` (interpreted, not compiled) flown by a lockstep demo with no missed deadline and to 1e-9 what sim flies;
    the shot, the demo's folder and its coordinator's log."""
    shot = msgspec.structs.replace(shot, solver=msgspec.structs.replace(shot.solver, compiled=False))
    path = write_shot(tmp_path / "shot.toml", shot)
    out = tmp_path / "demo"
    r = skyrail("demo", str(path), "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    demo = json.loads((out / "metrics.json").read_text())
    sim = compute_metrics(shot, run_shot(shot))
    assert demo["timing"]["missed_deadlines"] == 0
    demo.pop("timing"), sim.pop("timing")
    assert_same(json.loads(json.dumps(sim)), demo)
    return shot, out, (out / "logs" / "coordinator.log").read_text()


def test_four_drones_hand_the_token_on_themselves_and_still_fly_what_sim_flies(tmp_path):
    """Fig. 7's four drones: every hand-over but the first goes agent to agent (the coordinator
    only follows), each drone prepares its step while the others plan, and the result is the
    simulator's to 1e-9."""
    from benchmarks.solve_time import bench_shot

    shot = bench_shot(4, 20, 16)
    shot, out, coord = demo_equals_sim(tmp_path, shot)
    assert f"planned: cam1 {shot.ticks}, cam2 {shot.ticks}, cam3 {shot.ticks}, cam4 {shot.ticks}" in coord
    assert f"; {3 * shot.ticks} hand-over(s) agent to agent" in coord, coord[-600:]


def test_two_units_plan_at_the_same_time_and_fly_what_sim_flies(tmp_path):
    """Parallel turns: two units 60 m apart cannot meet or see each other within a horizon, so every tick the
    coordinator hands out one token per unit at once (each with its own chain); each drone plans against and waits
    for its own unit only, and the run is the simulator's to 1e-9 (the simulator plans them one after the other)."""
    from benchmarks.solve_time import two_units_shot

    shot = two_units_shot(2, ticks=40)
    shot, out, coord = demo_equals_sim(tmp_path, shot)
    assert f"; {shot.ticks} tick(s) planned in parallel groups" in coord, coord[-600:]
    assert f"; {2 * shot.ticks} hand-over(s) agent to agent" in coord, coord[-600:]   # one per unit and tick
    # the units overlap in time: some tick has the second unit's first turn start before the first unit's last ends
    from protocol.runtime import TraceMsg, decode_ext
    from studio.recording.replay import read_skyrail

    turns: dict[tuple[str, int], tuple[float, float]] = {}
    for _, kind, key, data in read_skyrail(out / "shot.mcap"):
        if kind == "put" and "/trace/" in key:
            tm = decode_ext(data, TraceMsg)
            turns[(tm.drone, tm.tick)] = (tm.token_at, tm.done_at)
    overlapping = sum(turns[("b-cam1", i)][0] < turns[("cam2", i)][1] for i in range(shot.ticks))
    assert overlapping >= shot.ticks // 2, overlapping


def test_demo_fails_with_the_failing_childs_name_and_log(tmp_path):
    shot = short_shot(1.0, events=False)
    path = write_shot(tmp_path / "shot.toml", shot)
    # every agent refuses a link option at start: the demo names the child and quotes its log
    r = subprocess.run([sys.executable, "-c", (
        "import sys; from pathlib import Path; from studio.run.launcher import DemoConfig, main; from protocol.shot import load_shot;"
        f"cfg = DemoConfig(shot=load_shot({str(path)!r}), shot_arg={str(path)!r}, out=Path({str(tmp_path / 'o')!r}),"
        " link='fake://?noise=-1'); sys.exit(main(cfg))")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "agent-cam" in r.stderr and "exited with code" in r.stderr and "last lines of" in r.stderr
    assert "noise" in r.stderr  # the child's own one-line complaint, quoted from its log
    assert not (tmp_path / "o" / "metrics.json").exists()


@pytest.mark.parametrize("args, needle", [
    (("agent", "--drone", "ghost", "--shot", "demo"), "unknown drone 'ghost'"),
    (("agent", "--drone", "cam1", "--shot", "demo", "--link", "carrier-pigeon://"), "unknown link scheme"),
    (("agent", "--drone", "cam1", "--shot", "no-such-shot.toml"), "no-such-shot.toml"),
    (("coordinator", "--shot", "demo", "--budget", "-1"), "--budget"),
    (("coordinator",), "--shot"),
    (("scene", "--shot", "demo", "--mode", "warp"), "--mode"),
    (("scene", "--shot", "demo", "--noise", "5"), "--noise"),
    (("scene", "--shot", "demo", "--latency-ms", "nan"), "--latency-ms"),
    (("scene", "--shot", "demo", "--seed", "-3"), "--seed"),
    (("demo", "--seed", "-1"), "--seed"),
    (("set", "rail", "--drone", "cam1", "--points", "1,2"), "--points"),
    (("set", "framing", "--drone", "cam1"), "--subject"),
    (("monitor", "--wait", "0"), "--wait"),
])
def test_service_commands_refuse_bad_input_with_one_line_and_exit_2(args, needle):
    r = skyrail(*args, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    last = r.stderr.strip().splitlines()[-1]  # argparse prints its usage first; the error is one line
    assert needle in last and last.startswith("skyrail "), r.stderr


def test_set_with_nobody_listening_exits_2_and_says_so(tmp_path):
    from studio.run.cluster import free_port

    port = free_port()
    router = subprocess.Popen([sys.executable, "-m", "studio.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "listening" in router.stdout.readline()
        r = skyrail("set", "land", "--drone", "cam1", "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "0.5", timeout=30)
        assert r.returncode == 2 and "nobody answered" in r.stderr and "cam1" in r.stderr, r.stderr
        m = skyrail("monitor", "--once", "--json", "--connect", f"tcp/127.0.0.1:{port}", "--wait", "1", timeout=30)
        assert m.returncode == 0, m.stderr
        snap = json.loads(m.stdout)
        assert snap["token_holder"] is None and snap["drones"] == {}
    finally:
        router.terminate()
        router.communicate(timeout=10)
    r = skyrail("set", "land", "--drone", "cam1", "--connect", f"tcp/127.0.0.1:{port}", timeout=30)
    assert r.returncode == 2 and "nobody answered" in r.stderr


def _processes_mentioning(text: str) -> list[int]:
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as fh:
                    if text.encode() in fh.read():
                        pids.append(int(entry))
            except OSError:
                pass
    return pids


def test_ctrl_c_stops_the_demo_and_every_child(tmp_path):
    path = write_shot(tmp_path / "shot.toml", short_shot(300.0, events=False))
    demo = subprocess.Popen([sys.executable, "-m", "studio.cli", "demo", str(path), "--out", str(tmp_path / "o"),
                             "--realtime"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with reaped(demo):
        first = demo.stdout.readline()
        endpoint = re.search(r"router on (\S+),", first)
        assert endpoint, first
        log = tmp_path / "o" / "logs" / "coordinator.log"
        end = time.monotonic() + 60
        while not (log.exists() and "coordinator: realtime" in log.read_text()):
            assert time.monotonic() < end and demo.poll() is None, demo.stderr.read() if demo.poll() is not None else ""
            time.sleep(0.1)
        assert len(_processes_mentioning(endpoint[1])) == 5  # router, scene, coordinator, two agents
        demo.send_signal(signal.SIGINT)
        _, err = demo.communicate(timeout=30)
    assert demo.returncode == 130 and "interrupted" in err, err
    assert _processes_mentioning(endpoint[1]) == []


def test_demo_with_bebop_emulators_on_rotorpy_in_wind_keeps_the_safety_figures(tmp_path):
    path = write_shot(tmp_path / "shot.toml", short_shot(2.0))
    out = tmp_path / "o"
    r = skyrail("demo", str(path), "--out", str(out), "--bebop-emulators", "--plant", "rotorpy", "--wind", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "bebop-emulator://?plant=rotorpy&wind=2 links" in r.stdout and "real time" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"]["name"] == "rotorpy" and m["plant"]["wind_mps"] == 2.0
    s = m["safety"]
    assert m["ticks"] == 40 and m["timing"]["solver_failures"] == 0
    assert s["min_subject_clearance"] >= 1.0 and s["min_drone_separation_m"] >= 0.8
    assert s["input_bound_violations"] == 0 and s["slack_max"] <= 0.05
    assert "applied rail command" in (out / "logs" / "agent-cam1.log").read_text()


def test_demo_with_bebop_emulators_at_a_bebops_timing_and_100ms_latency_stays_safe(tmp_path):
    """Emulated Bebops as late as a real one over WiFi: telemetry at 5 Hz on change, commands acting and the state
    reported 100 ms late (no time stamps: the operator states the latency). The agents plan from their model flown
    on over the delay, and the shot stays safe."""
    path = write_shot(tmp_path / "shot.toml", short_shot(4.0, events=False))
    out = tmp_path / "o"
    r = skyrail("demo", str(path), "--out", str(out), "--bebop-emulators", "--latency-ms", "100",
                "--assume-latency-ms", "100")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "bebop-emulator://?latency_ms=100 links" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"]["latency_ms"] == 100.0 and m["plant"]["assume_latency_ms"] == 100.0
    s = m["safety"]
    assert m["ticks"] == 80 and m["timing"]["solver_failures"] == 0
    assert s["min_subject_clearance"] >= 1.0 and s["min_drone_separation_m"] >= 0.8
    assert s["input_bound_violations"] == 0 and s["slack_max"] <= 0.05
    for d in m["drones"]:
        # the reports come at 5 Hz: the state planned from is up to 200 ms old at a 20 Hz tick
        assert 20.0 <= m["latency_ms"][d]["median"] <= 200.0
        assert m["framing"][d]["p90_px"] < 120.0
