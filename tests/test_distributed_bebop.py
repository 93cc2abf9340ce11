"""A real-time shot whose cam1 flies a Bebop 2 emulator over ARSDK3 (``bebop://``, a separate link): landed by
``skyrail set land`` with and without a coordinator, left hovering or landed when its agent is stopped."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
from test_distributed_support import System, short_shot

from bebop_bridge.emulator import BebopEmulator
from helpers import wait_until
from vehicle import model

pytestmark = pytest.mark.slow   # real processes over Zenoh


@contextlib.contextmanager
def emulated_cam1(tmp_path, agent_extra: tuple[str, ...] = (), **system_kw) -> Iterator[tuple[System, BebopEmulator]]:
    """The processes of a long real-time shot whose cam1 flies an emulated Bebop (started hovering at its start)."""
    shot = short_shot(300.0, events=False)
    cam1 = shot.drones[0]
    emulator = BebopEmulator(shot.vehicle, model.hover_state(cam1.start, cam1.yaw, cam1.gimbal_tilt)).start()
    system = None
    try:
        assert emulator.flying_state in ("hovering", "flying")
        system = System(tmp_path, shot, realtime=True,
                        agent_args={"cam1": ["--link", f"bebop://127.0.0.1:{emulator.port}", *agent_extra]}, **system_kw)
        yield system, emulator
    finally:
        if system is not None:
            system.close()
        emulator.stop()


def _set_land(system: System) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studio.cli", "set", "land", "--drone", "cam1",
                           "--shot", str(system.shot_path), "--connect", system.endpoint],
                          capture_output=True, text=True, timeout=60)


def test_set_land_lands_a_bebop_with_its_landing_command(tmp_path):
    with emulated_cam1(tmp_path, coordinator_args=["--budget", "0.04"]) as (system, emulator):
        system.wait_rounds(20, planned={"cam1", "cam2"})
        r = _set_land(system)
        assert r.returncode == 0 and "applied" in r.stdout, r.stdout + r.stderr
        wait_until(lambda: system.check() or emulator.flying_state == "landed", 20.0, "the emulated drone landed")
        assert emulator.true_state[model.PZ] < 0.05
        wait_until(lambda: "cam1: landed" in system.log_text("agent-cam1"), 5.0, "cam1's agent saying it landed")
        assert system.running("agent-cam2")  # the other drone flies on


def test_set_land_lands_a_bebop_at_once_with_no_coordinator_and_answers_once_it_landed(tmp_path):
    """No coordinator, so no planning turn ever runs: the landing goes through the link by itself."""
    with emulated_cam1(tmp_path, start_coordinator=False) as (system, emulator):
        r = _set_land(system)
        assert r.returncode == 0 and "landed (the drone confirmed it)" in r.stdout, r.stdout + r.stderr
        assert emulator.flying_state == "landed"           # confirmed before the answer, not after
        assert emulator.true_state[model.PZ] < 0.05
        assert emulator.core.commands["Landing"] >= 1


def test_a_lost_link_is_reported_and_the_drone_left_to_its_own_failsafe_while_the_other_flies_on(tmp_path):
    with emulated_cam1(tmp_path, coordinator_args=["--budget", "0.04"]) as (system, emulator):
        system.wait_rounds(10, planned={"cam1", "cam2"})
        t_lost = time.time()
        emulator.stop()   # the drone is gone: no pings answered, no telemetry
        system.watcher.wait_for("cam1 reporting link-lost", lambda: any(
            st.drone == "cam1" and st.status == "link-lost" for t, st in system.watcher.snapshot("stats")
            if t > t_lost), 30)
        assert "the link to the drone is lost: not planning" in system.log_text("agent-cam1")
        t_seen = time.time()
        system.watcher.wait_for("cam2 planning on", lambda: len(
            [r for r in system.watcher.rounds_after(t_seen) if "cam2" in r.planned]) >= 5, 30)
        assert not any("cam1" in r.planned for r in system.watcher.rounds_after(t_seen))
        assert system.running("agent-cam1")


@pytest.mark.parametrize("land_on_exit", [False, True], ids=["hovers", "--land-on-exit lands"])
def test_an_agent_stopped_with_sigterm_leaves_its_bebop_hovering_or_lands_it(tmp_path, land_on_exit):
    extra = ("--land-on-exit",) if land_on_exit else ()
    with emulated_cam1(tmp_path, extra, start_coordinator=False) as (system, emulator):
        proc = system.cluster.children["agent-cam1"].proc
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=40) == 0, system.log_text("agent-cam1")[-2000:]
        if land_on_exit:
            assert emulator.flying_state == "landed" and emulator.core.commands["Landing"] >= 1
        else:
            assert emulator.flying_state in ("hovering", "flying") and emulator.core.commands["Landing"] == 0
            z0 = emulator.true_state[model.PZ]
            wait_until(lambda: emulator.flying_state == "hovering", 5.0, "the emulated drone hovering")
            assert abs(emulator.true_state[model.PZ] - z0) < 0.2   # it holds its height, it does not come down


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
