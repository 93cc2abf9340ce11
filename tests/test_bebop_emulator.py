"""The emulated Bebop 2: its pure core (commands, events, rates, PCMD hold, retries), its sockets, fuzzed datagrams and the CLI process."""

from __future__ import annotations

import json
import math
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bebop_bridge import arsdk
from bebop_bridge.arsdk import (
    EVENT_TYPES,
    BufferId,
    FlyingState,
    Frame,
    FrameType,
    decode_datagram_lenient,
    decode_event,
    encode_datagram,
    encode_frame,
)
from bebop_bridge.emulator import BebopEmulator, EmulatedBebopLink, EmulatorCore
from bebop_bridge.link import open_link
from bebop_bridge.mapping import Setting
from bebop_bridge.session import SeqCounters, ack_frame_for, frame_for
from helpers import reaped, wait_until
from protocol.shot import Vehicle
from vehicle import model

VEHICLE = Vehicle()
DT = 0.01


class Controller:
    """Drives an :class:`EmulatorCore` with explicit time, as a controller would over the air."""

    def __init__(self, core: EmulatorCore, t0: float = 100.0) -> None:
        self.core = core
        self.seq = SeqCounters()
        self.t = t0
        self.out: list[Frame] = []  # everything the drone sent
        core.start_session(t0)

    def send(self, message: arsdk.Outgoing) -> Frame:
        frame = frame_for(message, self.seq)
        self.out += self.core.receive(arsdk.encode_frame(frame), self.t)
        return frame

    def run(self, seconds: float, message: arsdk.Outgoing | None = None, every_s: float = 0.025, ack: bool = True) -> None:
        """Advance time in 10 ms ticks, re-sending ``message`` every ``every_s``; ack what needs an ack."""
        end = self.t + seconds
        next_send = self.t
        while self.t < end - 1e-9:
            if message is not None and self.t >= next_send - 1e-9:
                self.send(message)
                next_send += every_s
            self.t += DT
            new = self.core.tick(self.t)
            self.out += new
            if ack:
                acks = [ack_frame_for(f, self.seq) for f in new if f.type == FrameType.DATA_WITH_ACK]
                if acks:
                    self.core.receive(encode_datagram(acks), self.t)

    def events(self, cls=None) -> list:
        evs = [decode_event(f.payload) for f in self.out if f.buffer_id in (BufferId.D2C_EVENT, BufferId.D2C_NAVDATA)]
        return [e for e in evs if cls is None or isinstance(e, cls)]


def pcmd_msg(pitch: int = 0, roll: int = 0, yaw: int = 0, gaz: int = 0) -> arsdk.Outgoing:
    return arsdk.pcmd(1 if (roll or pitch) else 0, roll, pitch, yaw, gaz)


# ----------------------------------------------------------------------------- pure core


def test_settings_and_states_dumps() -> None:
    c = Controller(EmulatorCore(VEHICLE))
    req = c.send(arsdk.all_settings())
    ack, *events = c.out
    assert (ack.type, ack.buffer_id, ack.payload) == (FrameType.ACK, 11 + 128, bytes([req.seq]))
    assert all(f.type == FrameType.DATA_WITH_ACK and f.buffer_id == BufferId.D2C_EVENT for f in events)
    decoded = [decode_event(f.payload) for f in events]
    assert decoded[0] == arsdk.MaxTiltChanged(pytest.approx(12.0, abs=0.01), 5.0, 30.0)
    assert isinstance(decoded[-1], arsdk.AllSettingsChanged)
    c.out.clear()
    c.send(arsdk.all_states())
    kinds = [type(e).__name__ for e in c.events()]
    for name in ("FlyingStateChanged", "BatteryStateChanged", "AttitudeChanged", "SpeedChanged", "AltitudeChanged",
                 "CameraOrientationV2", "VelocityRange"):
        assert name in kinds
    assert kinds[-1] == "AllStatesChanged"
    assert c.events(arsdk.FlyingStateChanged)[0].state == FlyingState.LANDED


def test_setting_changes_are_clamped_reported_and_flown() -> None:
    core = EmulatorCore(VEHICLE)
    c = Controller(core)
    c.send(arsdk.set_max_tilt(20.0))
    c.send(arsdk.set_max_vertical_speed(9.0))
    assert c.events()[-2:] == [arsdk.MaxTiltChanged(20.0, 5.0, 30.0), arsdk.MaxVerticalSpeedChanged(2.5, 0.5, 2.5)]
    assert core.settings.max_tilt_deg == Setting(20.0, 5.0, 30.0)
    assert core.flight.twin.ubu[model.U_ROLL] == pytest.approx(math.radians(20.0))
    assert core.flight.twin.ubu[model.U_VZ] == pytest.approx(2.5)


def test_flying_states_from_commands() -> None:
    c = Controller(EmulatorCore(VEHICLE, takeoff_height_m=0.5))
    c.send(arsdk.takeoff())
    c.run(1.0)
    c.send(arsdk.landing())
    c.run(1.5)
    c.send(arsdk.takeoff())
    c.run(0.2)
    c.send(arsdk.emergency())
    c.run(0.5)
    states = [e.state.name.lower() for e in c.events(arsdk.FlyingStateChanged)]
    assert states == ["takingoff", "hovering", "landing", "landed", "takingoff", "emergency", "landed"]


def test_pcmd_signs_in_the_planner_frame() -> None:
    """PCMD percents flown by the emulator: pitch + = +x (yaw 0), roll + = -y, gaz + = up, yaw + (clockwise) = yaw decreasing."""
    air = model.hover_state((0.0, 0.0, 2.0))
    for msg, index, sign in [(pcmd_msg(pitch=50), model.PX, +1), (pcmd_msg(roll=50), model.PY, -1),
                             (pcmd_msg(gaz=50), model.PZ, +1), (pcmd_msg(yaw=50), model.YAW, -1)]:
        core = EmulatorCore(VEHICLE, air)
        c = Controller(core)
        c.run(0.6, msg)
        assert sign * (core.true_state[index] - air[index]) > 0.02, (msg, core.true_state)


def test_camera_commands() -> None:
    core = EmulatorCore(VEHICLE)
    c = Controller(core)
    c.run(0.5, arsdk.camera_velocity(10.0, 20.0))  # up, right
    x = core.true_state
    assert x[model.TILT] == pytest.approx(math.radians(5.0), abs=0.01)
    assert x[model.PAN] == pytest.approx(-math.radians(10.0), abs=0.01)  # right = negative planner pan
    c.run(1.0)  # velocity commands stopped: held for 0.3 s (like PCMD), then the camera stops
    held = core.true_state[model.TILT]
    assert held - x[model.TILT] == pytest.approx(math.radians(3.0), abs=0.01)
    c.run(0.5)
    assert core.true_state[model.TILT] == held
    c.send(arsdk.camera_orientation_v2(-90.0, 0.0))  # saturated at -83
    c.run(3.0)
    assert core.true_state[model.TILT] == pytest.approx(VEHICLE.gimbal_tilt_min, abs=1e-3)
    assert core.true_state[model.PAN] == pytest.approx(0.0, abs=1e-3)


def test_pcmd_hold_then_hover() -> None:
    core = EmulatorCore(VEHICLE, model.hover_state((0.0, 0.0, 2.0)))
    c = Controller(core)
    c.run(0.3, pcmd_msg(pitch=100))
    assert core.applied[model.U_PITCH] > 0
    c.run(0.25)  # no PCMD for 0.25 s: still holding the last one
    assert core.applied[model.U_PITCH] > 0
    c.run(0.1)
    assert np.all(core.applied == 0)  # then hover


def test_event_rates_and_pings() -> None:
    """As a Bebop 2: telemetry at most 5 Hz and only what changed (a drone at rest says it once), pings every second."""
    c = Controller(EmulatorCore(VEHICLE))
    c.run(2.0)
    counts = Counter(type(e).__name__ for e in c.events())
    assert counts["AttitudeChanged"] == counts["SpeedChanged"] == counts["CameraOrientationV2"] == 1
    pings = [f for f in c.out if f.buffer_id == BufferId.PING]
    assert len(pings) == 2 and all(len(p.payload) == 8 for p in pings)
    # flying forward, everything changes: 5 Hz
    c = Controller(EmulatorCore(VEHICLE, model.hover_state((0.0, 0.0, 2.0))))
    c.run(2.0, pcmd_msg(pitch=30))
    counts = Counter(type(e).__name__ for e in c.events())
    assert 9 <= counts["AttitudeChanged"] <= 11
    assert 9 <= counts["SpeedChanged"] <= 11
    assert counts["CameraOrientationV2"] == 1   # the gimbal did not move


def test_latency_delays_commands_and_ages_the_reported_state() -> None:
    """``latency_ms``: a command acts that much later, and what is reported is the drone as it was that long ago."""
    late = EmulatorCore(VEHICLE, model.hover_state((0.0, 0.0, 2.0)), telemetry_hz=50, latency_ms=100)
    c = Controller(late)
    c.run(0.08, pcmd_msg(pitch=100))
    assert np.all(late.applied == 0)               # not yet
    c.run(0.05, pcmd_msg(pitch=100))
    assert late.applied[model.U_PITCH] > 0         # from 100 ms on
    c.run(0.6, pcmd_msg(pitch=100))
    speeds = c.events(arsdk.SpeedChanged)
    true_vx = late.true_state[model.VX]
    assert speeds[-1].speed_x < true_vx - 0.05     # accelerating: the report lags behind
    # the same drone without latency reports what it flies
    prompt = EmulatorCore(VEHICLE, model.hover_state((0.0, 0.0, 2.0)), telemetry_hz=50)
    c = Controller(prompt)
    c.run(0.73, pcmd_msg(pitch=100))
    assert c.events(arsdk.SpeedChanged)[-1].speed_x == pytest.approx(prompt.true_state[model.VX], abs=0.03)
    with pytest.raises(ValueError, match="latency"):
        EmulatorCore(VEHICLE, latency_ms=-1)


def test_unacked_events_are_retried_five_times() -> None:
    c = Controller(EmulatorCore(VEHICLE, takeoff_height_m=0.5))
    c.send(arsdk.takeoff())
    c.run(1.5, ack=False)
    fs = [f for f in c.out if f.buffer_id == BufferId.D2C_EVENT and isinstance(decode_event(f.payload), arsdk.FlyingStateChanged)]
    first = fs[0]
    assert sum(f == first for f in fs) == 6  # sent, then five retries with the same seq


def test_speed_is_reported_in_ned() -> None:
    core = EmulatorCore(VEHICLE, model.hover_state((0.0, 0.0, 2.0)), telemetry_hz=50)
    core.flight.twin.x[model.VX] = 1.0  # moving +x = north
    core.flight.twin.x[model.VY] = 0.5  # and +y = west
    c = Controller(core)
    c.run(0.03)
    speed = c.events(arsdk.SpeedChanged)[0]
    assert speed.speed_x > 0.9 and speed.speed_y < -0.4  # north > 0, east < 0
    assert c.events(arsdk.AltitudeChanged)[0].altitude == pytest.approx(2.0, abs=1e-6)


def test_garbage_is_counted_not_fatal() -> None:
    core = EmulatorCore(VEHICLE)
    c = Controller(core)
    for junk in (b"", b"\xff", b"\x04\x0b\x00\xff\xff\xff\xff", b"\x02\x0a\x00\x08\x00\x00\x00"):
        core.receive(junk, c.t)
    assert core.garbage_datagrams == 4
    c.send(arsdk.Outgoing(11, FrameType.DATA_WITH_ACK, b"\x01\x00\x02\x00\x01"))  # truncated PCMD args
    c.send(arsdk.Outgoing(11, FrameType.DATA_WITH_ACK, b"\x07\x07\x07\x00"))  # unknown command
    c.send(arsdk.Outgoing(11, FrameType.DATA_WITH_ACK, b"\x01\x02\x01\x00" + struct.pack("<f", math.nan)))
    assert (core.bad_commands, core.unknown_commands) == (2, 1)
    assert core.settings.max_tilt_deg.current == pytest.approx(12.0, abs=0.01)


def test_emulator_obeys_the_codecs_table() -> None:
    """Every command of the codec's table is known to the emulator (it has no ids of its own); nothing else is."""
    core = EmulatorCore(VEHICLE)
    c = Controller(core)
    values = {"B": 0, "b": -10, "I": 0, "f": 10.0, "s": "2024-05-01"}
    for spec in arsdk.COMMANDS.values():
        c.send(spec.encode(*(values[a.code] for a in spec.args)))
    assert core.commands == Counter(list(arsdk.COMMANDS))  # each name once
    assert (core.unknown_commands, core.bad_commands) == (0, 0)
    assert core.settings.max_tilt_deg.current == pytest.approx(10.0)  # MaxTilt, by the table's argument name
    assert core._cam_rates_dps == (10.0, 10.0)  # CameraVelocity (the last camera command), tilt and pan by name
    for spec in arsdk.MESSAGES:
        if spec.direction is arsdk.Direction.D2C:  # an event's id is not a command
            c.send(arsdk.Outgoing(11, FrameType.DATA_WITH_ACK, struct.pack("<BBH", *spec.ids) + bytes(24)))
    assert core.unknown_commands == len(arsdk.EVENT_TYPES) and core.commands == Counter(list(arsdk.COMMANDS))


# ----------------------------------------------------------------------------- fuzz


def _frames() -> st.SearchStrategy[Frame]:
    command_ids = [(1, 0, 0), (1, 0, 1), (1, 0, 2), (1, 0, 3), (1, 0, 4), (1, 1, 1), (1, 1, 2), (1, 2, 1),
                   (1, 11, 0), (1, 11, 1), (0, 2, 0), (0, 4, 0), (0, 4, 1)]
    command_payload = st.builds(lambda ids, tail: struct.pack("<BBH", *ids) + tail, st.sampled_from(command_ids),
                                st.binary(max_size=16))
    event_payload = st.builds(lambda cls, tail: struct.pack("<BBH", *cls.ID) + tail, st.sampled_from(EVENT_TYPES),
                              st.binary(max_size=16))
    payload = st.one_of(st.binary(max_size=24), command_payload, event_payload)
    return st.builds(Frame, st.sampled_from([1, 2, 3, 4]), st.integers(0, 255), st.integers(0, 255), payload)


DATAGRAMS = st.one_of(
    st.binary(max_size=64),
    st.builds(lambda fs, tail: encode_datagram(fs) + tail, st.lists(_frames(), min_size=1, max_size=4),
              st.one_of(st.just(b""), st.binary(max_size=9))),
)


def expected_acks(datagrams: list[bytes]) -> Counter:
    want: Counter = Counter()
    for d in datagrams:
        for f in decode_datagram_lenient(d)[0]:
            if f.type == FrameType.DATA_WITH_ACK and f.buffer_id < 128:
                want[(f.buffer_id + 128, f.seq)] += 1
    return want


@given(st.lists(DATAGRAMS, min_size=1, max_size=6))
@settings(max_examples=150, deadline=None)
def test_fuzzed_datagrams_into_the_core(datagrams: list[bytes]) -> None:
    core = EmulatorCore(VEHICLE, model.hover_state((0.0, 0.0, 1.0)))
    core.start_session(0.0)
    out: list[Frame] = []
    t = 0.0
    for d in datagrams:
        out += core.receive(d, t)
        t += 0.02
        core.tick(t)
    acks = Counter((f.buffer_id, f.payload[0]) for f in out if f.type == FrameType.ACK)
    assert acks == expected_acks(datagrams)
    assert all(len(f.payload) == 1 for f in out if f.type == FrameType.ACK)
    assert np.all(np.isfinite(core.true_state))


@pytest.fixture(scope="module")
def wire() -> Iterator[tuple[BebopEmulator, socket.socket]]:
    """A running emulator and a bare controller socket that did the handshake (and never acks)."""
    emu = BebopEmulator(VEHICLE, model.hover_state((0.0, 0.0, 1.0))).start()
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(0.02)
    with socket.create_connection(("127.0.0.1", emu.port), timeout=2.0) as tcp:
        tcp.sendall(arsdk.handshake_request(udp.getsockname()[1]))
        reply = arsdk.parse_handshake_reply(tcp.recv(4096))
    assert reply.c2d_port == emu.c2d_port
    yield emu, udp
    udp.close()
    emu.stop()


_sentinel = iter(range(10**9))


@given(st.lists(DATAGRAMS, min_size=1, max_size=4))
@settings(max_examples=40, deadline=None)
def test_fuzzed_datagrams_into_the_running_emulator(wire, datagrams: list[bytes]) -> None:
    emu, udp = wire
    seq = next(_sentinel) & 0xFF
    sentinel = encode_frame(Frame(FrameType.DATA_WITH_ACK, 99, seq, b"\x09\x09\x09\x00"))
    want = expected_acks([*datagrams, sentinel])
    for d in [*datagrams, sentinel]:
        udp.sendto(d, ("127.0.0.1", emu.c2d_port))
    acks: Counter = Counter()
    deadline = time.monotonic() + 3.0
    while acks[(227, seq)] < want[(227, seq)] and time.monotonic() < deadline:
        try:
            data = udp.recv(65535)
        except TimeoutError:
            continue
        for f in decode_datagram_lenient(data)[0]:
            if f.type == FrameType.ACK:
                acks[(f.buffer_id, f.payload[0])] += 1
    assert acks == want
    assert np.all(np.isfinite(emu.true_state))


# ----------------------------------------------------------------------------- sockets


def test_handshake_variants_and_garbage_on_the_wire() -> None:
    with BebopEmulator(VEHICLE) as emu:
        # node-bebop style: d2c_port as a string, the request NUL-terminated
        with socket.create_connection(("127.0.0.1", emu.port), timeout=2.0) as tcp:
            tcp.sendall(json.dumps({"d2c_port": "43210", "controller_type": "node"}).encode() + b"\x00")
            raw = tcp.recv(4096)
        assert raw.endswith(b"\x00")
        assert arsdk.parse_handshake_reply(raw).c2d_port == emu.c2d_port
        assert emu.controller == ("127.0.0.1", 43210)
        with socket.create_connection(("127.0.0.1", emu.port), timeout=2.0) as tcp:
            tcp.sendall(b'{"controller_type": "no port"}')
            tcp.shutdown(socket.SHUT_WR)
            with pytest.raises(arsdk.ArsdkHandshakeRefused):
                arsdk.parse_handshake_reply(tcp.recv(4096))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
            for data in (b"", b"\x00" * 3, bytes(range(200, 250)), b"\x04\x0b\x00\x07\x00\x00\x00"):
                junk.sendto(data, ("127.0.0.1", emu.c2d_port))
        # the last datagram is a well-formed empty frame on buffer 11, seq 0: until it is handled, a session started
        # now could see the link's first command there (seq 0) as its duplicate, so wait for it, not only the count
        wait_until(lambda: emu.garbage_datagrams >= 3 and any(
            f.buffer_id == 11 and f.seq == 0 and f.payload == b"" for _, f in emu.arrivals()), 5.0,
            "the emulator handling all four datagrams (3 counted as garbage)")
        with open_link(emu.uri, VEHICLE, dt_s=0.05) as link:  # still serving
            assert link.state().flying_state == "landed"


def test_refusing_emulator() -> None:
    with BebopEmulator(VEHICLE, refuse_status=2) as emu:
        link = open_link(emu.uri, VEHICLE, dt_s=0.05)
        with pytest.raises(Exception, match="refused the connection"):
            link.connect(1.0)


@pytest.mark.parametrize("north_yaw", [0.0, 1.0])
def test_round_trip_forward_pitch_moves_the_emulator_plus_x(north_yaw: float) -> None:
    """Through BebopLink, PCMD and the inverse mapping: a forward pitch command moves the emulated drone +x (yaw 0).

    With ``north_yaw`` = 1 the emulated compass is not aligned with the planner's x axis: the
    link calibrates its heading from ``x0`` and still reads the motion as +x.
    """
    x0 = model.hover_state((0.0, 0.0, 0.0))
    with BebopEmulator(VEHICLE, x0, takeoff_height_m=0.2, north_yaw_rad=north_yaw) as emu:
        with open_link(emu.uri, VEHICLE, dt_s=0.05, x0=x0) as link:
            link.takeoff(3.0)
            x_start = emu.true_state
            u = np.zeros(model.NU)
            u[model.U_PITCH] = 0.5 * VEHICLE.max_tilt

            def moved_forward() -> bool:
                link.send_inputs(u)  # the planner's pace: a fresh input every poll
                return emu.true_state[model.PX] - x_start[model.PX] > 0.03 and link.state().x[model.VX] > 0.1

            wait_until(moved_forward, 5.0, "the emulated drone moving +x, and the telemetry saying so", poll_s=0.05)
            assert emu.call(lambda core: core.pcmd) == (1, 0, 50, 0, 0)
            x_end = emu.true_state
            assert abs(x_end[model.PY] - x_start[model.PY]) < 0.01
            s = link.state()
            assert abs(s.x[model.VY]) < 0.02  # and the telemetry says so (its +x speed: waited for above)
            assert s.x[model.YAW] == pytest.approx(0.0, abs=1e-3)


def test_bebop_emulator_uri_owns_its_emulator() -> None:
    x0 = model.hover_state((3.0, -1.0, 2.0), yaw=1.0)
    link = open_link("bebop-emulator://?telemetry_hz=20", VEHICLE, dt_s=0.05, x0=x0)
    assert isinstance(link, EmulatedBebopLink)
    with link:
        s = link.state()
        assert s.airborne
        assert s.position == pytest.approx([3.0, -1.0, 2.0], abs=1e-3)
        assert s.x[model.YAW] == pytest.approx(1.0, abs=1e-3)
        assert link.true_state() == pytest.approx(x0, abs=1e-3)
    assert link.emulator._threads == []


# ----------------------------------------------------------------------------- the CLI process

EMULATOR_MAIN = (
    "import argparse, sys\n"
    "from bebop_bridge import emulator\n"
    "p = argparse.ArgumentParser(prog='skyrail bebop-emulator')\n"
    "emulator.add_arguments(p)\n"
    "sys.exit(emulator.run(p.parse_args(sys.argv[1:])))\n"
)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_emulator_process_serves_until_signalled(sig: signal.Signals) -> None:
    proc = subprocess.Popen([sys.executable, "-c", EMULATOR_MAIN, "--port", "0", "--start", "1,2,0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with reaped(proc):
        assert proc.stdout is not None
        line = proc.stdout.readline()
        m = re.search(r"listening on 127\.0\.0\.1 TCP (\d+) \(discovery\), UDP (\d+)", line)
        assert m, line
        with open_link(f"bebop://127.0.0.1:{m.group(1)}", VEHICLE, dt_s=0.05, x0=model.hover_state((1, 2, 0))) as link:
            assert link.state().flying_state == "landed"
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "stopped" in out


def test_emulator_process_port_in_use() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        res = subprocess.run([sys.executable, "-c", EMULATOR_MAIN, "--port", str(port)],
                             capture_output=True, text=True, timeout=30)
    assert res.returncode == 1
    assert f"cannot listen on 127.0.0.1 (TCP {port}" in res.stderr


@pytest.mark.slow
def test_the_link_opens_its_session_as_parrots_controller_does_and_stamps_its_pcmds() -> None:
    """CurrentDate and CurrentTime before AllSettings; PCMD's timestampAndSeqNum counting up (checked by the emulator)."""
    x0 = model.hover_state((0.0, 0.0, 1.0))
    with BebopEmulator(VEHICLE, x0) as emu:
        with open_link(emu.uri, VEHICLE, dt_s=0.05, x0=x0) as link:
            assert emu.call(lambda core: core.dated_before_settings) is True
            assert emu.call(lambda core: (core.commands["CurrentDate"], core.commands["CurrentTime"])) == (1, 1)
            start = emu.call(lambda core: core.commands["PCMD"])
            wait_until(lambda: emu.call(lambda core: core.commands["PCMD"]) >= start + 300, 30.0,
                       "300 more PCMDs (the 8-bit seq wraps past 255)")
            seq, ms = emu.call(lambda core: core._pcmd_stamp)
            assert emu.call(lambda core: core.pcmd_out_of_order) == 0
            assert ms > 0 and link.pcmd_sent > 256


def test_the_handshake_carries_qos_mode_as_libardiscovery_sends_it_and_the_link_marks_its_datagrams() -> None:
    """The link sends "qos_mode": 1 (an int, libARDiscovery's default request); the emulator checks it and grants it,
    and the link then marks its UDP socket class selector CS6 (TOS 0xc0), as libARDiscovery does. A request
    without it (node-bebop's) is still served, and counted."""
    with BebopEmulator(VEHICLE) as emu:
        with open_link(emu.uri, VEHICLE, dt_s=0.05) as link:
            st = emu.stats()
            assert (st["qos_mode"], st["handshakes_without_qos"]) == (1, 0)
            assert link.qos_mode == 1
            assert link._udp.getsockopt(socket.IPPROTO_IP, socket.IP_TOS) == arsdk.CS6_TOS
        with socket.create_connection(("127.0.0.1", emu.port), timeout=2.0) as tcp:
            tcp.sendall(json.dumps({"d2c_port": 43210, "controller_type": "node"}).encode() + b"\x00")
            reply = arsdk.parse_handshake_reply(tcp.recv(4096))
        assert reply.qos_mode == 0
        assert emu.stats()["handshakes_without_qos"] == 1 and emu.stats()["qos_mode"] is None


def test_the_drones_geofence_is_read_and_a_shot_beyond_it_refused() -> None:
    """MaxAltitude, MaxDistance and NoFlyOverMaxDistance from the settings dump; the shot's flight volume against them."""
    from types import SimpleNamespace

    from agent.service import Agent
    from bebop_bridge.geofence import Geofence, geofence_violations
    from helpers import shipped

    shot = shipped("demo")
    volume = shot.flight_volume()
    x0 = model.hover_state((0.0, 0.0, 0.0))
    with open_link("bebop-emulator://?max_altitude=8&max_distance=15", VEHICLE, dt_s=0.05, x0=x0) as link:
        fence, home = link.geofence()
        assert fence == Geofence(Setting(8.0, 0.5, 150.0), Setting(15.0, 10.0, 2000.0), True)
        assert home == pytest.approx((0.0, 0.0, 0.0))
        why = geofence_violations(fence, volume, home)
        assert len(why) == 2 and "MaxAltitude 8.00 m" in why[0] and "MaxDistance 15.00 m" in why[1]
        # what the agent does right after connecting (before it plans or serves a token): refuse, saying why
        agent = SimpleNamespace(link=link, volume=volume, cfg=SimpleNamespace(link_uri="bebop-emulator://"))
        refused = Agent._outside_geofence(agent)
        assert refused is not None and refused.startswith("bebop-emulator://: refusing the shot:")
    with open_link("bebop-emulator://", VEHICLE, dt_s=0.05, x0=x0) as link:  # the default fence: the shot fits
        agent = SimpleNamespace(link=link, volume=volume, cfg=SimpleNamespace(link_uri="bebop-emulator://"))
        assert Agent._outside_geofence(agent) is None
    inside = Geofence(Setting(20.0, 0.5, 150.0), Setting(15.0, 10.0, 2000.0), False)  # distance not enforced
    assert geofence_violations(inside, volume, (0.0, 0.0, 0.0)) == []
    assert geofence_violations(inside, volume, (0.0, 0.0, -9.0)) != []  # home 9 m below: the top is 21 m above it


@pytest.mark.slow
def test_without_motion_capture_the_link_dead_reckons_at_5hz_and_reports_its_drift() -> None:
    """No position fix: the Bebop link integrates the speeds a Bebop 2 sends (5 Hz, on change) while the drone weaves
    and turns for 6 s. Its position, flown on over the report's age, stays within a few centimetres of the true one
    (the emulator's speeds are white-noisy, 5 cm/s here; a real drone's optical flow has a bias this cannot show)."""
    noise = 0.05
    x0 = model.hover_state((0.0, 0.0, 2.0))
    with open_link(f"bebop-emulator://?noise={noise}&seed=3", VEHICLE, dt_s=0.05, x0=x0) as link:
        t0 = time.monotonic()
        drift, ages = [], []
        while (t := time.monotonic() - t0) < 6.0:
            u = np.zeros(model.NU)
            u[model.U_PITCH] = 0.6 * VEHICLE.max_tilt * math.sin(1.3 * t)
            u[model.U_ROLL] = 0.5 * VEHICLE.max_tilt * math.cos(0.9 * t)
            u[model.U_YAW_RATE] = 0.3
            link.send_inputs(u)
            s = link.state()
            p = s.x[model.PX:model.PY + 1] + s.x[model.VX:model.VY + 1] * s.age_s
            drift.append(float(np.linalg.norm(p - link.true_state()[model.PX:model.PY + 1])))
            ages.append(s.age_s)
            time.sleep(0.05)
        moved = float(np.linalg.norm(link.true_state()[model.PX:model.PY + 1] - x0[model.PX:model.PY + 1]))
    print(f"dead reckoning at 5 Hz, speed noise {noise} m/s: drift after 6 s {drift[-1]:.3f} m (max {max(drift):.3f}), "
          f"the drone {moved:.1f} m from its start; state age median {1e3 * float(np.median(ages)):.0f} ms")
    assert moved > 0.5                      # it flew
    assert 0.02 < float(np.median(ages)) < 0.2   # reports at 5 Hz: a state up to 200 ms old
    assert max(drift) < 0.15
