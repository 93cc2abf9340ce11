"""A real-time shot whose cam1 flies a Bebop 2 emulator over ARSDK3 (``bebop://``, a separate link), landed by ``skyrail set land``."""

from __future__ import annotations

import subprocess
import sys

import pytest
from test_distributed_support import System, short_shot

from agent.mpcc import model
from bebop_bridge.emulator import BebopEmulator
from helpers import wait_until


def test_set_land_lands_a_bebop_with_its_landing_command(tmp_path):
    shot = short_shot(300.0, events=False)
    cam1 = shot.drones[0]
    emulator = BebopEmulator(shot.vehicle, model.hover_state(cam1.start, cam1.yaw, cam1.gimbal_tilt)).start()
    system = None
    try:
        assert emulator.flying_state in ("hovering", "flying")
        system = System(tmp_path, shot, realtime=True, coordinator_args=["--budget", "0.04"],
                        agent_args={"cam1": ["--link", f"bebop://127.0.0.1:{emulator.port}"]})
        system.wait_rounds(20, planned={"cam1", "cam2"})
        r = subprocess.run([sys.executable, "-m", "studio.cli", "set", "land", "--drone", "cam1",
                            "--shot", str(system.shot_path), "--connect", system.endpoint],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and "applied" in r.stdout, r.stdout + r.stderr
        wait_until(lambda: system.check() or emulator.flying_state == "landed", 20.0, "the emulated drone landed")
        assert emulator.true_state[model.PZ] < 0.05
        wait_until(lambda: "cam1: landed" in system.log_text("agent-cam1"), 5.0, "cam1's agent saying it landed")
        assert system.running("agent-cam2")  # the other drone flies on
    finally:
        if system is not None:
            system.close()
        emulator.stop()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
