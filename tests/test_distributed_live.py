"""Live operator edits and the monitor during a real-time run, with real processes.

``skyrail set`` and ``skyrail monitor --once --json``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest
from test_distributed_support import System, short_shot

pytestmark = pytest.mark.slow   # real processes over Zenoh


def skyrail(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "studio.cli", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    s = System(tmp_path_factory.mktemp("live"), short_shot(300.0, events=False), realtime=True,
               coordinator_args=["--budget", "0.04"])
    try:
        s.wait_rounds(10, planned={"cam1", "cam2"})
        yield s
    finally:
        s.close()


def test_monitor_once_json_prints_the_contract_object(live):
    r = skyrail("monitor", "--once", "--json", "--shot", str(live.shot_path), "--connect", live.endpoint)
    assert r.returncode == 0, r.stderr
    snap = json.loads(r.stdout)
    assert set(snap) >= {"token_holder", "drones"}
    assert snap["token_holder"] in ("cam1", "cam2", None)   # between two turns (most of a tick) nobody holds it
    assert set(snap["token_holders"]) <= {"cam1", "cam2"} and len(snap["token_holders"]) <= 1   # one group here
    assert snap["token_holder"] == (snap["token_holders"][0] if snap["token_holders"] else None)
    assert set(snap["drones"]) == {"cam1", "cam2"}
    for d in snap["drones"].values():
        assert set(d) >= {"alive", "tick", "solve_ms", "status", "slack_max", "framing_px"}
        assert d["alive"] is True and isinstance(d["tick"], int) and d["tick"] > 0
        assert d["status"] == "ok" and d["solve_ms"] > 0 and d["slack_max"] >= 0
        assert d["framing_px"] is not None and d["min_subject_clearance"] > 1.0


def test_a_live_rail_change_is_followed_within_a_few_ticks_without_a_solver_rebuild(live):
    w = live.watcher
    new_rail = [(-5.0, 4.5, 3.0), (5.0, 4.5, 3.0)]  # cam1's rail, one metre higher
    t_set = time.time()
    r = skyrail("set", "rail", "--drone", "cam1", "--points", " ".join(",".join(str(v) for v in p) for p in new_rail),
                "--shot", str(live.shot_path), "--connect", live.endpoint)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("\n") == 1 and "applied" in r.stdout and "cam1" in r.stdout
    first = w.wait_for("cam1 flying the new rail", lambda: [tr for t, tr in w.snapshot("traces")
                                                            if tr.drone == "cam1" and t > t_set and tr.rail == new_rail], 5)
    k0 = first[0].tick
    # within a few ticks the plan climbs towards the new rail (z 2 -> 3)
    climbing = w.wait_for("cam1's plan climbing", lambda: [p for t, p in w.snapshot("plans") if p.drone == "cam1"
                                                           and k0 <= p.tick <= k0 + 5
                                                           and p.states_array()[-1, 2] > 2.3], 5)
    assert climbing
    # no rebuild: the solves right after the change stay fast and the agent never compiled
    solves = [tr.solve_ms for _, tr in w.snapshot("traces") if tr.drone == "cam1" and k0 <= tr.tick <= k0 + 10]
    assert solves and max(solves) < 200.0
    assert "compiling" not in live.log_text("agent-cam1")

    def drone_up():  # the drone itself follows: its measured height, 30 ticks on
        zs = [tr.x_meas[2] for _, tr in w.snapshot("traces") if tr.drone == "cam1" and tr.tick > k0 + 30]
        return len(zs) >= 5 and np.mean(zs[-5:]) > 2.5

    w.wait_for("cam1's measured height above 2.5 m", drone_up, 20)


@pytest.mark.parametrize("args, reason", [
    (("framing", "--drone", "cam1", "--subject", "zed"), "unknown subject 'zed'"),
    (("framing", "--drone", "cam1", "--subject", "alice", "--screen", "1.5", "0.5"), "outside the image"),
    (("framing", "--drone", "cam2", "--subject", "bob", "--weight", "-1"), "weight -1.0"),
    (("framing", "--drone", "cam2", "--subject", "bob", "--distance", "nan"), "distance nan"),
    (("rail", "--drone", "cam2", "--points", "0,0,nan 1,1,1"), "not finite"),
    (("rail", "--drone", "cam2", "--points", "0,0,2"), "at least 2 points"),
    (("rail", "--drone", "cam2", "--points", "0,0,2 1,1,2", "--closed"), "closed rail needs at least 3"),
    (("rail", "--drone", "cam2", "--points", "0,0,2 1000,0,2"), "outside the shot's flight volume"),
    (("rail", "--drone", "cam2", "--points", "0,0,2 1,1,-5"), "outside the shot's flight volume"),
])
def test_a_refused_edit_exits_2_and_says_why(live, args, reason):
    r = skyrail("set", *args, "--shot", str(live.shot_path), "--connect", live.endpoint)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "refused" in r.stderr and reason in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert r.stdout == ""


def test_refusals_are_counted_and_an_unknown_drone_is_nobody(live):
    r = skyrail("set", "land", "--drone", "cam9", "--connect", live.endpoint, "--timeout", "0.5")
    assert r.returncode == 2 and "nobody answered" in r.stderr
    w = live.watcher
    w.wait_for("a health report of cam1", lambda: w.health.get("agent-cam1"), 3)
    before = w.health["agent-cam1"].counters["refused"]
    c = w.health["agent-cam1"].counters   # what the delays measure: the margin and its tube's end, never less
    assert 0 <= c["margin_mm"] <= c["margin_horizon_mm"] <= 300
    r = skyrail("set", "framing", "--drone", "cam1", "--subject", "nobody", "--connect", live.endpoint)  # any shot
    assert r.returncode == 2 and "unknown subject" in r.stderr
    w.wait_for("the refusal counted", lambda: w.health["agent-cam1"].counters["refused"] > before, 3)


def test_a_closed_rail_set_live_is_flown_as_a_loop(live):
    w = live.watcher
    loop = [(-8.0, 0.0, 3.0), (-8.0, 3.0, 3.0), (-11.0, 3.0, 3.0), (-11.0, 0.0, 3.0)]
    t_set = time.time()
    r = skyrail("set", "rail", "--drone", "cam2", "--closed", "--points", " ".join(",".join(str(v) for v in p) for p in loop),
                "--shot", str(live.shot_path), "--connect", live.endpoint)
    assert r.returncode == 0, r.stderr
    assert "applied by cam2: the new closed rail (4 points)" in r.stdout
    w.wait_for("cam2 flying the loop", lambda: [tr for t, tr in w.snapshot("traces")
                                                if tr.drone == "cam2" and t > t_set and tr.rail_closed], 5)


def test_every_operator_command_is_published_as_an_event_a_recorder_keeps(live, tmp_path):
    from protocol.runtime import CommandEventMsg, decode_ext
    from studio.recording.replay import read_skyrail

    ext = live.watcher.ext
    path = tmp_path / "commands.mcap"
    rec = subprocess.Popen([sys.executable, "-m", "studio.cli", "record", str(path), "--duration", "12",
                            "--shot", str(live.shot_path), "--connect", live.endpoint],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with rec:
        assert "recording" in rec.stdout.readline()
        ok = skyrail("set", "framing", "--drone", "cam1", "--subject", "alice", "--distance", "4.5",
                     "--shot", str(live.shot_path), "--connect", live.endpoint)
        bad = skyrail("set", "framing", "--drone", "cam2", "--subject", "zed",
                      "--shot", str(live.shot_path), "--connect", live.endpoint)
        assert ok.returncode == 0 and bad.returncode == 2, ok.stderr + bad.stderr
        assert rec.wait(timeout=60) == 0, rec.stderr.read()
    events = [decode_ext(data, CommandEventMsg, key) for _, kind, key, data in read_skyrail(path)
              if key in (ext.command("cam1"), ext.command("cam2"))]
    assert [(e.drone, e.verb, e.applied) for e in events] == [("cam1", "framing", True), ("cam2", "framing", False)]
    assert "unknown subject 'zed'" in events[1].reason and '"distance":4.5' in events[0].detail
