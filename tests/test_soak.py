"""``skyrail soak``: the looped shot, the process samples and their summary, and a short real soak of the studio."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from helpers import wait_until
from protocol.shot import builtin_shot, load_shot
from studio.run.soak import Sample, proc_sample, soak_shot, summarise


def test_the_soak_shot_walks_every_actor_forth_and_back_without_a_jump():
    shot = load_shot(builtin_shot("fig4-crossing"))
    long = soak_shot(shot, 2.0)
    assert long.duration == 120.0 and long.drones == shot.drones and long.events == shot.events
    for s, s0 in zip(long.subjects, shot.subjects, strict=True):
        span = s0.path[-1][0] - s0.path[0][0]
        times = np.array([p[0] for p in s.path])
        assert np.all(np.diff(times) > 0) and times[-1] >= 120.0
        t = np.linspace(0.0, 120.0, 4801)
        pos = np.array([s.position(x) for x in t])
        step = np.linalg.norm(np.diff(pos, axis=0), axis=1).max()
        speed = max(np.linalg.norm(np.subtract(b[1:], a[1:])) / (b[0] - a[0]) for a, b in zip(s0.path, s0.path[1:]))
        assert step <= speed * (t[1] - t[0]) + 1e-9           # never faster than it walks: no jump at a fold
        # one span on it walks back: at 2 spans it is where it started, at 1.5 where it was at 0.5
        t0 = s0.path[0][0]
        assert np.allclose(s.position(t0 + 2 * span), s0.position(t0))
        assert np.allclose(s.position(t0 + 1.5 * span), s0.position(t0 + 0.5 * span))
    for bad in (0.0, -1.0, float("nan"), 1e9):
        with pytest.raises(ValueError, match="minutes"):
            soak_shot(shot, bad)


def test_a_process_is_sampled_from_proc_and_a_gone_one_is_nothing():
    s = proc_sample(os.getpid(), 1.5)
    assert s.t_s == 1.5 and s.rss_mb > 10 and s.threads >= 1 and s.open_files >= 3
    # the CPU time is this process's own (user + system), and it grows with work done
    own = os.times()
    assert abs(s.cpu_s - (own.user + own.system)) < 0.05
    busy = subprocess.Popen([sys.executable, "-c", "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.6: pass\n"
                             "time.sleep(2)"])
    try:
        wait_until(lambda: (proc_sample(busy.pid, 0.0).cpu_s or 0.0) >= 0.6, 10, "the child spent its 0.6 s of CPU")
        spent = proc_sample(busy.pid, 0.0).cpu_s
        assert 0.6 <= spent < 1.5
    finally:
        busy.kill()
        busy.wait()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    assert proc_sample(gone.pid, 2.0) == Sample(2.0, None, None, None)


def test_growth_is_judged_from_the_first_sample_after_the_warm_up_to_the_last():
    samples = {"a": [Sample(0.0, 50.0, 10, 4, 1.0), Sample(10.0, 100.0, 12, 6, 3.0), Sample(20.0, 104.0, 12, 7, 4.0),
                     Sample(30.0, 110.0, 13, 6, 7.0)],
               "gone": [Sample(0.0, None, None, None)],
               "short": [Sample(0.0, 80.0, 5, 2), Sample(5.0, 81.0, 5, 2)]}
    out = summarise(samples, warmup_s=10.0)
    assert out["a"] == {"rss_mb_start": 100.0, "rss_mb_end": 110.0, "rss_growth_pct": 10.0, "open_files_growth": 1,
                        "threads_growth": 0, "cpu_pct": 20.0}   # 4 s of CPU in the 20 s after the warm-up
    assert out["gone"]["rss_mb_start"] is None and out["gone"]["cpu_pct"] is None
    assert out["short"]["rss_growth_pct"] == 0.0   # nothing after the warm-up: its last sample, no growth claimed
    assert out["short"]["cpu_pct"] is None         # one sample: no stretch to share a core over


@pytest.mark.slow
def test_a_short_soak_of_the_studio_reports_every_process_and_loses_nothing(tmp_path):
    out, figures = tmp_path / "soak", tmp_path / "figures.json"
    r = subprocess.run([sys.executable, "-m", "studio.cli", "soak", "fig4-crossing", "--minutes", "0.3", "--out", str(out),
                        "--every", "1", "--warmup", "8", "--json", str(figures)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    got = json.loads(figures.read_text())
    assert got == json.loads((out / "soak.json").read_text())
    assert set(got["processes"]) == {"router", "scene", "coordinator", "agent-cam1", "agent-cam2", "launcher"}
    for name, p in got["processes"].items():
        assert p["rss_mb_start"] > 10 and p["rss_mb_end"] > 10, name
        assert abs(p["rss_growth_pct"]) < 50 and p["open_files_growth"] <= 5, (name, p)
        assert 0.0 <= p["cpu_pct"] <= 100.0 * (os.cpu_count() or 1) + 5.0, (name, p)   # at most every core
    assert got["processes"]["agent-cam1"]["cpu_pct"] > 0.5   # it planned 20 times a second
    ticks = round(0.3 * 60 / 0.05)
    # every turn is flown or counted as a missed deadline (a loaded machine misses some: that is a figure the soak
    # reports, issue 23's, not a loss); a turn flown and not recorded is lost, and none is
    assert 2 * ticks - got["missed_deadlines"] <= got["turns"] <= 2 * ticks, (got["turns"], got["missed_deadlines"])
    assert got["recording"]["messages"] > 2 * ticks and got["recording"]["lost"] == 0
    assert got["recording"]["bytes"] > 0 and (out / "soak.png").stat().st_size > 0
    assert "RSS MB start" in r.stdout and "cpu %" in r.stdout and f"turns {got['turns']}," in r.stdout
    # the launcher kept no turn: the report is the recording's, every tick of it
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ticks"] == ticks and metrics["drones"] == ["cam1", "cam2"], metrics["drones"]
    assert metrics["timing"]["missed_deadlines"] == got["missed_deadlines"]
    assert metrics["safety"]["min_drone_separation_m"] > 0.5


def test_a_soak_refuses_a_duration_out_of_range():
    r = subprocess.run([sys.executable, "-m", "studio.cli", "soak", "fig4-crossing", "--minutes", "0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--minutes" in r.stderr
