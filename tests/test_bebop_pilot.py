"""``skyrail pilot`` (add_arguments/run) against an emulator, a dead port, bad URIs and the fake link."""

from __future__ import annotations

import argparse
import re
import socket

import pytest

from bebop_bridge import pilot
from bebop_bridge.arsdk import Frame
from bebop_bridge.emulator import BebopEmulator


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="skyrail pilot")
    pilot.add_arguments(parser)
    return parser.parse_args(argv)


def dead_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_steps_keep_the_command_line_order() -> None:
    args = parse(["--link", "fake://", "--status", "--takeoff", "--hover", "1.5", "--land", "--status"])
    assert args.steps == [("status", None), ("takeoff", None), ("hover", 1.5), ("land", None), ("status", None)]
    assert parse(["--link", "fake://"]).steps == []


@pytest.mark.parametrize("argv", [[], ["--link", "fake://", "--hover", "-1"], ["--link", "fake://", "--timeout", "0"]])
def test_bad_flags_are_argparse_errors(argv: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        parse(argv)
    assert exc.value.code == 2


def test_pilot_against_the_emulator(capsys: pytest.CaptureFixture[str]) -> None:
    with BebopEmulator(takeoff_height_m=0.3) as emu:
        rc = pilot.run(parse(["--link", emu.uri, "--takeoff", "--hover", "0.5", "--land", "--status"]))
        assert emu.flying_state == "landed"
        commands = emu.stats()["commands"]
    out, err = capsys.readouterr()
    assert rc == 0, err
    lines = out.splitlines()
    assert lines[0] == f"pilot: connected to {emu.uri}: landed"
    assert re.fullmatch(r"pilot: takeoff: hovering at z=0\.[23]\d m after 0\.\d s", lines[1]), lines[1]
    assert lines[2] == "pilot: hover 0.5 s: hovering at z=0.30 m"
    assert lines[3].startswith("pilot: land: landed after")
    assert lines[4].startswith("pilot: status: landed, battery 100%, link ok, position (0.00, 0.00, 0.00) m")
    assert "max tilt 12.0 deg [5..30]" in lines[4]
    assert len(lines) == 5 and err == ""
    assert commands["TakeOff"] == 1 and commands["Landing"] == 1 and commands["PCMD"] > 20


def test_pilot_dead_port_exits_1_with_a_clear_message(capsys: pytest.CaptureFixture[str]) -> None:
    port = dead_port()
    rc = pilot.run(parse(["--link", f"bebop://127.0.0.1:{port}", "--status"]))
    out, err = capsys.readouterr()
    assert rc == 1
    assert out == ""
    assert err.strip() == (f"skyrail pilot: bebop://127.0.0.1:{port}: cannot connect: nothing listens on TCP "
                           f"127.0.0.1:{port} (is the drone on, and this machine on its Wi-Fi?)")


@pytest.mark.parametrize("uri", ["nope://x", "bebop://", "fake://?noise=x", "192.168.42.1"])
def test_pilot_bad_uri_exits_2(uri: str, capsys: pytest.CaptureFixture[str]) -> None:
    rc = pilot.run(parse(["--link", uri]))
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("skyrail pilot: --link: ") and err.count("\n") == 1


def test_pilot_unconfirmed_takeoff_exits_1() -> None:
    def drop_takeoff(frame: Frame) -> bool:
        return frame.payload[:4] == b"\x01\x00\x01\x00"

    with BebopEmulator(drop=drop_takeoff) as emu:
        rc = pilot.run(parse(["--link", emu.uri, "--takeoff", "--land"]))
    assert rc == 1


def test_pilot_step_failure_in_the_air_lands(capsys: pytest.CaptureFixture[str]) -> None:
    rc = pilot.run(parse(["--link", "fake://", "--takeoff", "--takeoff", "--emergency", "--hover", "1"]))
    out, err = capsys.readouterr()
    assert rc == 1
    assert "hover: the drone is emergency, not in the air" in err or "hover: the drone is landed, not in the air" in err

    rc = pilot.run(parse(["--link", "fake://", "--takeoff", "--timeout", "0.5", "--hover", "1"]))
    assert rc == 1  # the lockstep take-off (1 m at 1 m/s) is not confirmed within 0.5 s ...
    out, err = capsys.readouterr()
    assert "takeoff not confirmed within 0.5 s (flying state: takingoff)" in err
    assert "pilot: landing after the failure" in out  # ... so the pilot lands it


def test_pilot_on_the_fake_link_defaults_to_status(capsys: pytest.CaptureFixture[str]) -> None:
    assert pilot.run(parse(["--link", "fake://"])) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[1].startswith("pilot: status: landed, battery 100%, link ok")


def test_pilot_refuses_a_shot_the_drones_geofence_would_clip_and_does_not_take_off(capsys: pytest.CaptureFixture[str]) -> None:
    """The emulated drone reports MaxAltitude 5 m; the demo shot's default flight volume reaches z = 12 m: refused, exit 2,
    before any step (no TakeOff sent). With a fence that fits, the same steps fly."""
    from bebop_bridge.geofence import Geofence
    from bebop_bridge.mapping import Setting

    low = Geofence(Setting(5.0, 0.5, 150.0), Setting(2000.0, 10.0, 2000.0), False)
    with BebopEmulator(takeoff_height_m=0.3, geofence=low) as emu:
        rc = pilot.run(parse(["--link", emu.uri, "--shot", "demo", "--drone", "cam1", "--takeoff", "--land"]))
        commands = emu.stats()["commands"]
        assert emu.flying_state == "landed"
    out, err = capsys.readouterr()
    assert rc == 2
    assert "geofence: max altitude 5.0 m" in out and "takeoff" not in out
    assert "refusing the shot" in err and "above the drone's MaxAltitude 5.00 m" in err
    assert commands.get("TakeOff", 0) == 0 and commands["AllSettings"] == 1
    with BebopEmulator(takeoff_height_m=0.3) as emu:  # the emulator's default fence fits the shot
        assert pilot.run(parse(["--link", emu.uri, "--shot", "demo", "--drone", "cam1", "--status"])) == 0
    assert pilot.run(parse(["--link", "fake://", "--shot", "demo"])) == 2  # --drone missing
    assert "go together" in capsys.readouterr().err
