"""BebopLink on real loopback sockets against a scripted peer.

The handshake, PCMD cadence, camera repeats, watchdog, acks, retries, pings, link loss and fuzzed datagrams.
"""

from __future__ import annotations

import json
import math
import re
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bebop_bridge import arsdk
from bebop_bridge.arsdk import (
    EVENT_TYPES,
    BufferId,
    Event,
    FlyingState,
    Frame,
    FrameType,
    decode_datagram_lenient,
    encode_datagram,
    encode_event,
    encode_frame,
)
from bebop_bridge.bebop import BebopLink
from bebop_bridge.emulator import BebopEmulator
from bebop_bridge.link import LinkError
from bebop_bridge.safety import STALE_INPUT_S
from bebop_bridge.session import Deduplicator, SeqCounters, ack_frame_for, frame_for, pong_for
from helpers import wait_until
from protocol.shot import Vehicle
from vehicle import model

VEHICLE = Vehicle()
TILT = VEHICLE.max_tilt

PCMD_IDS = (1, 0, 2)
CAMERA_VELOCITY_IDS = (1, 1, 2)


def ids_of(frame: Frame) -> tuple[int, int, int] | None:
    try:
        return arsdk.decode_command_header(frame.payload)[:3]
    except arsdk.ArsdkDecodeError:
        return None


def default_settings_events() -> list[Event]:
    return [arsdk.MaxTiltChanged(12.0, 5.0, 30.0), arsdk.MaxVerticalSpeedChanged(1.0, 0.5, 2.5),
            arsdk.MaxRotationSpeedChanged(90.0, 10.0, 200.0), arsdk.AllSettingsChanged()]


class ScriptedDrone:
    """A hand-written drone peer on loopback.

    TCP: accepts one connection, records the JSON request, answers ``reply`` (default: accepted,
    NUL-terminated; None: never answers; b"": closes). UDP: records every frame the controller
    sends; acks DATA_WITH_ACK frames, answers pings and the AllSettings/AllStates requests, unless
    ``silent``.
    """

    ACCEPT = object()

    def __init__(self, reply: object = ACCEPT, *, answer_settings: bool = True, keep_open: bool = False,
                 flying_state: FlyingState = FlyingState.LANDED, settings_events: list[Event] | None = None) -> None:
        self.tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.tcp.bind(("127.0.0.1", 0))
        self.tcp.listen(1)
        self.tcp.settimeout(0.05)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.settimeout(0.05)
        self.reply = handshake_ok(self.udp.getsockname()[1]) if reply is ScriptedDrone.ACCEPT else reply
        self.keep_open = keep_open
        self.answer_settings = answer_settings
        self.flying_state = flying_state
        self.settings_events = default_settings_events() if settings_events is None else settings_events
        self.silent = False
        self.requests: list[dict] = []
        self.received: list[tuple[float, Frame]] = []
        self.d2c: tuple[str, int] | None = None
        self.seq = SeqCounters()
        self.dedup = Deduplicator()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._serve_tcp, daemon=True),
                         threading.Thread(target=self._serve_udp, daemon=True)]
        for t in self._threads:
            t.start()

    @property
    def port(self) -> int:
        return self.tcp.getsockname()[1]

    def link(self, **kw) -> BebopLink:
        return BebopLink("127.0.0.1", self.port, vehicle=VEHICLE, dt_s=0.05, **kw)

    def frames(self, since: int = 0) -> list[tuple[float, Frame]]:
        with self._lock:
            return list(self.received[since:])

    def send(self, data: bytes) -> None:
        assert self.d2c is not None
        self.udp.sendto(data, self.d2c)

    def send_events(self, *events: Event) -> None:
        self.send(encode_datagram(frame_for(encode_event(e), self.seq) for e in events))

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        self.tcp.close()
        self.udp.close()

    def _serve_tcp(self) -> None:
        while not self._stop.is_set():
            try:
                conn, addr = self.tcp.accept()
            except TimeoutError:
                continue
            with conn:
                conn.settimeout(2.0)
                buf = b""
                while True:
                    chunk = conn.recv(4096)
                    if not chunk:
                        break
                    buf += chunk
                    try:
                        request = json.loads(buf)
                        break
                    except ValueError:
                        continue
                self.requests.append(request)
                self.d2c = (addr[0], int(request["d2c_port"]))
                if self.reply is None or self.keep_open:
                    if self.reply:
                        conn.sendall(self.reply)  # type: ignore[arg-type]
                    self._stop.wait()  # hold the connection open, silent or not, until close()
                elif self.reply:
                    conn.sendall(self.reply)  # type: ignore[arg-type]
            return

    def _serve_udp(self) -> None:
        while not self._stop.is_set():
            try:
                data, _addr = self.udp.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            frames, _ = decode_datagram_lenient(data)
            with self._lock:
                self.received += [(now, f) for f in frames]
            if self.silent or self.d2c is None:
                continue
            out: list[Frame] = []
            for f in frames:
                if f.type == FrameType.DATA_WITH_ACK:
                    out.append(ack_frame_for(f, self.seq))
                if not self.dedup.accept(f):
                    continue  # a retry whose ack was late: acked again, answered once
                if f.buffer_id == BufferId.PING:
                    out.append(pong_for(f, self.seq))
                if self.answer_settings and ids_of(f) == (0, 2, 0):
                    out += [frame_for(encode_event(e), self.seq) for e in self.settings_events]
                if self.answer_settings and ids_of(f) == (0, 4, 0):
                    states = [arsdk.FlyingStateChanged(self.flying_state), arsdk.BatteryStateChanged(80),
                              arsdk.AllStatesChanged()]
                    out += [frame_for(encode_event(e), self.seq) for e in states]
            if out:
                self.udp.sendto(encode_datagram(out), self.d2c)


def handshake_ok(c2d_port: int) -> bytes:
    return arsdk.handshake_reply(0, c2d_port)


@pytest.fixture
def drones() -> Iterator[Callable[..., ScriptedDrone]]:
    made: list[ScriptedDrone] = []
    links: list[BebopLink] = []

    def make(*args, **kw) -> ScriptedDrone:
        d = ScriptedDrone(*args, **kw)
        made.append(d)
        orig = d.link

        def link(**lkw) -> BebopLink:
            lk = orig(**lkw)
            links.append(lk)
            return lk

        d.link = link  # type: ignore[method-assign]
        return d

    yield make
    for lk in links:
        lk.close()
    for d in made:
        d.close()


# ----------------------------------------------------------------------------- handshake


def test_handshake_accepted(drones) -> None:
    drone = drones()
    link = drone.link()
    link.connect(2.0)
    assert link.state().link_ok
    (request,) = drone.requests
    assert request["d2c_port"] == link.local_port and isinstance(request["d2c_port"], int)
    assert request["controller_type"] == "computer" and request["controller_name"] == "skyrail"
    # the first things on UDP: AllSettings and AllStates on the ack buffer
    firsts = [f for _, f in drone.frames() if f.buffer_id == BufferId.C2D_ACK][:4]
    # as Parrot's controller opens a session: CurrentDate, CurrentTime, then AllSettings, AllStates
    assert [ids_of(f) for f in firsts] == [(0, 4, 1), (0, 4, 2), (0, 2, 0), (0, 4, 0)]
    date = arsdk.decode_command(firsts[0].payload).named()["date"]
    clock = arsdk.decode_command(firsts[1].payload).named()["time"]
    assert re.fullmatch(r"\d{4}-\d{2}-\d{2}", date) and re.fullmatch(r"T\d{6}[+-]\d{4}", clock), (date, clock)
    assert all(f.type == FrameType.DATA_WITH_ACK for f in firsts)
    assert link.state().battery_percent == 80


@pytest.mark.parametrize(
    "reply",
    [
        pytest.param(lambda port: handshake_ok(port) + b"\x00" * 16, id="nul-padded"),
        pytest.param(lambda port: json.dumps({"status": 0, "c2d_port": port}).encode(), id="no-nul-closed"),
        pytest.param(lambda port: json.dumps({"status": 0, "c2d_port": str(port), "qos_mode": 0}).encode() + b"\x00",
                     id="string-port"),
    ],
)
def test_handshake_reply_variants(drones, reply) -> None:
    drone = drones()
    drone.reply = reply(drone.udp.getsockname()[1])
    link = drone.link()
    link.connect(2.0)
    assert link.state().link_ok


def test_handshake_reply_without_nul_on_an_open_socket(drones) -> None:
    drone = drones(keep_open=True)
    drone.reply = json.dumps({"status": 0, "c2d_port": drone.udp.getsockname()[1]}).encode()
    link = drone.link()
    t0 = time.monotonic()
    link.connect(30.0)
    # the complete JSON object ends the reply: connect returns on it, not at its timeout (the socket stays open)
    assert time.monotonic() - t0 < 15.0


@pytest.mark.parametrize(
    ("reply", "message"),
    [
        (b'{"status":1}\x00', r"refused the connection \(handshake status 1"),
        (b'{"status":-3}', r"handshake status -3"),
        (b"hello\x00", "bad handshake reply: handshake reply is not valid JSON"),
        (b'{"status":0}\x00', "bad handshake reply: .*no 'c2d_port'"),
        (b"", "closed the connection without a handshake reply"),
        (None, r"sent no handshake reply within 0\.3 s"),
    ],
)
def test_handshake_failures_are_clear(drones, reply, message: str) -> None:
    drone = drones(reply)
    link = drone.link()
    with pytest.raises(LinkError, match=message):
        link.connect(0.3)
    assert not link.state().link_ok
    assert link.local_port is None  # the UDP socket is closed again


def test_no_settings_from_the_drone(drones) -> None:
    drone = drones(answer_settings=False)
    with pytest.raises(LinkError, match=r"did not send its settings and states within 0\.3 s \(no events at all\)"):
        drone.link().connect(0.3)


def test_missing_setting_is_an_error(drones) -> None:
    drone = drones(settings_events=[arsdk.MaxVerticalSpeedChanged(1.0, 0.5, 2.5),
                                    arsdk.MaxRotationSpeedChanged(90.0, 10.0, 200.0), arsdk.AllSettingsChanged()])
    with pytest.raises(LinkError, match="did not report MaxTiltChanged"):
        drone.link().connect(1.0)


def test_nothing_listening() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = BebopLink("127.0.0.1", port, vehicle=VEHICLE, dt_s=0.05)
    with pytest.raises(LinkError, match=f"cannot connect: nothing listens on TCP 127.0.0.1:{port}"):
        link.connect(1.0)
    link.close()


# ----------------------------------------------------------------------------- PCMD, camera, watchdog


def pcmds(frames: list[tuple[float, Frame]]) -> list[tuple[float, Frame, tuple]]:
    out = []
    for t, f in frames:
        if ids_of(f) == PCMD_IDS:
            out.append((t, f, arsdk.decode_command(f.payload, "BbbbbI").args))
    return out


def pcmds_after(drone: ScriptedDrone, mark: int, n: int, what: str) -> list[tuple[float, Frame, tuple]]:
    """Wait for `n` PCMDs after frame `mark` (the tx loop's own ticks: a clock that runs only as fast as the link)."""
    return wait_until(lambda: (lambda got: got if len(got) >= n else None)(pcmds(drone.frames(mark))), 5.0,
                      f"{n} PCMDs {what}")


def test_pcmd_repeated_even_unchanged(drones) -> None:
    """PCMD goes out on the link's own loop with no input at all (its 25 ms period is a figure, not checked here)."""
    drone = drones()
    link = drone.link()
    link.connect(2.0)
    mark = len(drone.frames())
    got = pcmds_after(drone, mark, 20, "with no input given")
    assert all(f.type == FrameType.DATA and f.buffer_id == BufferId.C2D_NONACK for _, f, _ in got)
    seqs = [f.seq for _, f, _ in got]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))  # no gaps: the non-ack buffer's own counter
    assert {args[:5] for _, _, args in got} == {(0, 0, 0, 0, 0)}  # hover, repeated
    # timestampAndSeqNum: its own 8-bit seq one up each time, its 24-bit ms stamp never going back
    stamps = [(args[5] >> 24, args[5] & 0xFFFFFF) for _, _, args in got]
    assert all((b[0] - a[0]) % 256 == 1 and b[1] >= a[1] for a, b in zip(stamps, stamps[1:]))


def test_inputs_reach_pcmd_and_go_stale_after_0_2_s(drones) -> None:
    drone = drones(flying_state=FlyingState.HOVERING)
    link = drone.link()
    link.connect(2.0)
    u = np.zeros(model.NU)
    u[model.U_PITCH] = TILT / 2
    u[model.U_YAW_RATE] = math.radians(45)  # CCW
    mark = len(drone.frames())
    t0 = time.monotonic()
    link.send_inputs(u)  # once, then nothing
    commanded, hover = (1, 0, 50, -50, 0), (0, 0, 0, 0, 0)

    def went_stale():
        got = [(t, a[:5]) for t, _, a in pcmds(drone.frames(mark))]
        fresh = [i for i, (_, a) in enumerate(got) if a == commanded]
        if fresh and any(a == hover for _, a in got[fresh[-1] + 1:]) and link.state().inputs_stale:
            return got
        return None

    got = wait_until(went_stale, 5.0, "the input in a PCMD, then hover PCMDs")
    # hover before the input took effect, then the input, then hover for good: no other value, no input again
    values = [a for _, a in got]
    first = values.index(commanded)
    last = len(values) - 1 - values[::-1].index(commanded)
    assert set(values[:first]) <= {hover} and set(values[first:last + 1]) == {commanded}
    assert values[last + 1:] and set(values[last + 1:]) == {hover}
    # stale only after the watchdog's 0.2 s (a lower bound: a slow machine only makes it later)
    assert got[last + 1][0] - t0 >= STALE_INPUT_S


def test_piloting_inputs_are_not_sent_while_landed(drones) -> None:
    drone = drones(flying_state=FlyingState.LANDED)
    link = drone.link()
    link.connect(2.0)
    u = np.zeros(model.NU)
    u[model.U_VZ] = 1.0
    mark = len(drone.frames())
    for _ in range(6):
        link.send_inputs(u)
        time.sleep(0.025)  # the planner's pace: fresh inputs the whole time
    # PCMDs sent while the input was fresh (the tx loop's next ticks after the last one) are still hover
    after = len(drone.frames())
    link.send_inputs(u)
    pcmds_after(drone, after, 3, "after the last input")
    assert {a[:5] for _, _, a in pcmds(drone.frames(mark))} == {(0, 0, 0, 0, 0)}


def test_camera_velocity_while_moving_then_ten_zeros(drones) -> None:
    drone = drones()
    link = drone.link()
    link.connect(2.0)
    u = np.zeros(model.NU)
    u[model.U_TILT_RATE] = math.radians(10)
    u[model.U_PAN_RATE] = math.radians(5)  # left
    mark = len(drone.frames())

    def cams() -> list[tuple[int, tuple]]:  # (index in the frames since mark, camera velocity)
        return [(i, arsdk.decode_command(f.payload, "ff").args) for i, (_, f) in enumerate(drone.frames(mark))
                if ids_of(f) == CAMERA_VELOCITY_IDS]

    def moving_seen(n: int) -> bool:
        link.send_inputs(u)  # the planner's pace: a fresh input every poll
        return sum(c != (0.0, 0.0) for _, c in cams()) >= n

    wait_until(lambda: moving_seen(4), 5.0, "4 camera velocity commands while moving", poll_s=0.025)
    link.hover()
    zeros = wait_until(lambda: (lambda z: z if len(z) >= 10 else None)([i for i, c in cams() if c == (0.0, 0.0)]), 5.0,
                       "ten zero camera velocities after hover")
    # then silence: the tx loop (which sends the camera commands with the PCMDs) went on for 10 more PCMDs
    pcmds_after(drone, mark + zeros[9] + 1, 10, "after the tenth zero")
    got = [c for _, c in cams()]
    moving = [c for c in got if c != (0.0, 0.0)]
    assert all(c == pytest.approx((10.0, -5.0)) for c in moving)
    assert got[len(moving):] == [(0.0, 0.0)] * 10  # then exactly ten zeros, then silence


# ----------------------------------------------------------------------------- acks, pings, link loss


def test_every_data_with_ack_frame_is_acked_by_type(drones) -> None:
    drone = drones()
    link = drone.link()
    link.connect(2.0)
    mark = len(drone.frames())
    battery = encode_event(arsdk.BatteryStateChanged(50)).payload
    flying = encode_event(arsdk.FlyingStateChanged(FlyingState.HOVERING)).payload
    drone.send(encode_datagram([
        Frame(FrameType.DATA_WITH_ACK, 126, 42, flying),
        Frame(FrameType.DATA, 127, 200, battery),  # no ack
        Frame(FrameType.DATA_WITH_ACK, 127, 7, battery),  # odd buffer, but type 4: acked on 255
        Frame(FrameType.DATA_WITH_ACK, 126, 42, flying),  # a retry: acked again, not applied twice
        Frame(FrameType.DATA_WITH_ACK, 200, 1, flying),  # buffer >= 128 has no ack buffer: dropped
    ]))
    # a later frame's ack: the link handles datagrams in order, so every ack of the ones above is out before it
    drone.send(encode_frame(Frame(FrameType.DATA_WITH_ACK, SENTINEL_BUFFER, 0, b"\xff\xff\xff\xff")))
    wait_until(lambda: any(f.type == FrameType.ACK and f.buffer_id == SENTINEL_BUFFER + 128 for _, f in drone.frames(mark)),
               5.0, "the ack of a frame sent after them")

    def acks() -> list[Frame]:  # (the acks of the connection's own events have seqs 0..6 on 254)
        return [f for _, f in drone.frames(mark) if f.type == FrameType.ACK and (f.buffer_id == 255 or f.payload == b"\x2a")]

    acks = acks()
    assert [(f.buffer_id, f.payload) for f in acks] == [(254, b"\x2a"), (255, b"\x07"), (254, b"\x2a")]
    assert encode_frame(acks[0])[:3] == b"\x01\xfe" + bytes([acks[0].seq]) and encode_frame(acks[0])[3:] == bytes.fromhex("08000000 2a")
    s = link.state()
    assert s.flying_state == "hovering" and s.battery_percent == 50
    assert link.stats["duplicates"] == 1 and link.stats["bad_buffer"] == 1


def test_pings_are_answered_and_sent(drones) -> None:
    drone = drones()
    link = drone.link(ping_period_s=0.2)
    link.connect(2.0)
    mark = len(drone.frames())
    payload = struct.pack("<II", 1234, 5678)
    drone.send(encode_frame(Frame(FrameType.DATA, BufferId.PING, 9, payload)))
    wait_until(lambda: any(f.buffer_id == BufferId.PONG for _, f in drone.frames(mark)), 5.0, "the pong")
    (pong,) = [f for _, f in drone.frames(mark) if f.buffer_id == BufferId.PONG]
    assert pong.type == FrameType.DATA and pong.payload == payload
    # sooner than the default period (1 s) would allow
    wait_until(lambda: any(f.buffer_id == BufferId.PING for _, f in drone.frames(mark)), 1.0, "a ping of the link's")
    wait_until(lambda: link.stats["rtt_s"] is not None, 1.0, "a round-trip time from the pong")


def test_link_loss_is_detected_reported_and_recovered(drones) -> None:
    drone = drones(flying_state=FlyingState.HOVERING)
    lost: list[str] = []
    link = drone.link(link_timeout_s=0.3, ping_period_s=0.05, on_link_lost=lost.append)
    link.connect(2.0)
    # pongs keep it alive: pings answered over more than the 0.3 s timeout, the link still up
    mark = len(drone.frames())
    wait_until(lambda: sum(f.buffer_id == BufferId.PING for _, f in drone.frames(mark)) >= 8, 5.0, "8 pings answered")
    assert link.state().link_ok and not lost
    drone.silent = True
    # within 3 s: the 0.3 s given, not the default 5 s
    wait_until(lambda: not link.state().link_ok, 3.0, "the link lost after the drone went silent")
    assert len(lost) == 1 and "nothing received from the drone" in lost[0]
    with pytest.raises(LinkError, match="link lost"):
        link.land(1.0)
    drone.silent = False
    wait_until(lambda: link.state().link_ok, 3.0, "the link restored")
    assert len(lost) == 1


def test_disconnection_event_loses_the_link(drones) -> None:
    drone = drones()
    lost: list[str] = []
    link = drone.link(on_link_lost=lost.append)
    link.connect(2.0)
    drone.send_events(arsdk.Disconnection(arsdk.DisconnectionCause.OFF_BUTTON))
    wait_until(lambda: lost, 5.0, "the link lost on the disconnection event")
    assert "disconnection" in lost[0]
    assert not link.state().link_ok


# ----------------------------------------------------------------------------- retries (a peer that drops frames)


def dropping(name_ids: tuple[int, int, int], count: int | None) -> Callable[[Frame], bool]:
    """Drop the first ``count`` (None: every) incoming frame carrying command ``name_ids``."""
    dropped = [0]

    def drop(frame: Frame) -> bool:
        if ids_of(frame) == name_ids and (count is None or dropped[0] < count):
            dropped[0] += 1
            return True
        return False

    return drop


def arrivals_of(emu: BebopEmulator, ids: tuple[int, int, int]) -> list[tuple[float, Frame]]:
    return [(t, f) for t, f in emu.arrivals() if f.type != FrameType.ACK and ids_of(f) == ids]


def test_ack_retry_delivers_a_dropped_takeoff() -> None:
    with BebopEmulator(VEHICLE, takeoff_height_m=0.2, drop=dropping((1, 0, 1), 2)) as emu:
        with BebopLink("127.0.0.1", emu.port, vehicle=VEHICLE, dt_s=0.05) as link:
            link.takeoff(3.0)
            sent = arrivals_of(emu, (1, 0, 1))
    assert len(sent) == 3  # two lost, the third one acked
    assert len({f.seq for _, f in sent}) == 1  # retries keep the seq
    gaps = [b[0] - a[0] for a, b in zip(sent, sent[1:])]
    assert all(g > 0.14 for g in gaps), gaps  # 150 ms apart; a slow machine only spaces them more


def test_ack_give_up_after_five_retries() -> None:
    with BebopEmulator(VEHICLE, drop=dropping((1, 0, 1), None)) as emu:
        with BebopLink("127.0.0.1", emu.port, vehicle=VEHICLE, dt_s=0.05) as link:
            t0 = time.monotonic()
            with pytest.raises(LinkError, match=r"takeoff: the drone did not acknowledge the command \(5 retries, 150 ms apart\)"):
                link.takeoff(5.0)
            assert time.monotonic() - t0 > 0.7  # five gaps of 150 ms (a lower bound)
            # no seventh send: the tx loop (which sends the retries) went on for twice a retry's gap in PCMDs
            (t_last, _) = arrivals_of(emu, (1, 0, 1))[-1]
            wait_until(lambda: sum(t > t_last for t, _ in arrivals_of(emu, PCMD_IDS)) >= 12, 5.0,
                       "12 PCMDs after the last retry")
            sent = arrivals_of(emu, (1, 0, 1))
            assert emu.flying_state == "landed"
    assert len(sent) == 6  # the first send and five retries
    assert len({f.seq for _, f in sent}) == 1


def test_emergency_is_retried_until_delivered() -> None:
    with BebopEmulator(VEHICLE, takeoff_height_m=0.2, drop=dropping((1, 0, 4), 7)) as emu:
        with BebopLink("127.0.0.1", emu.port, vehicle=VEHICLE, dt_s=0.05) as link:
            link.takeoff(3.0)
            link.emergency(3.0)
            sent = arrivals_of(emu, (1, 0, 4))
    assert len(sent) == 8  # more than five retries
    assert {(f.buffer_id, f.type, f.seq) for _, f in sent} == {(12, FrameType.DATA_WITH_ACK, sent[0][1].seq)}


# ----------------------------------------------------------------------------- fuzz


def _frame_strategy() -> st.SearchStrategy[Frame]:
    event_payload = st.builds(lambda cls, tail: struct.pack("<BBH", *cls.ID) + tail,
                              st.sampled_from(EVENT_TYPES), st.binary(max_size=30))
    payload = st.one_of(st.binary(max_size=24), event_payload)
    return st.builds(Frame, st.sampled_from([1, 2, 3, 4]), st.integers(0, 255), st.integers(0, 255), payload)


FRAMES = _frame_strategy()
DATAGRAMS = st.one_of(
    st.binary(min_size=0, max_size=64),
    st.builds(lambda fs, tail: encode_datagram(fs) + tail, st.lists(FRAMES, min_size=1, max_size=4),
              st.one_of(st.just(b""), st.binary(max_size=9))),
)
SENTINEL_BUFFER = 99


def expected_acks(datagrams: list[bytes]) -> Counter:
    """What a correct receiver acks: every DATA_WITH_ACK frame on a buffer < 128, before the first malformed byte."""
    want: Counter = Counter()
    for d in datagrams:
        frames, _ = decode_datagram_lenient(d)
        for f in frames:
            if f.type == FrameType.DATA_WITH_ACK and f.buffer_id < 128:
                want[(f.buffer_id + 128, f.seq)] += 1
    return want


def fuzz_and_collect(send: Callable[[bytes], None], frames_since: Callable[[int], list[tuple[float, Frame]]],
                     count: Callable[[], int], datagrams: list[bytes], sentinel_seq: int) -> tuple[Counter, Counter]:
    """Send the datagrams then a sentinel DATA_WITH_ACK frame; once its ack is back, return (acks seen, acks expected)."""
    mark = count()
    sentinel = encode_frame(Frame(FrameType.DATA_WITH_ACK, SENTINEL_BUFFER, sentinel_seq, b"\xff\xff\xff\xff"))
    want = expected_acks([*datagrams, sentinel])
    for d in datagrams:
        send(d)
    send(sentinel)
    key = (SENTINEL_BUFFER + 128, sentinel_seq)

    def acks() -> Counter:
        return Counter((f.buffer_id, f.payload[0] if f.payload else None)
                       for _, f in frames_since(mark) if f.type == FrameType.ACK)

    wait_until(lambda: acks()[key] >= want[key], 3.0, "the sentinel's ack")
    return acks(), want


@pytest.fixture(scope="module")
def fuzz_link() -> Iterator[tuple[ScriptedDrone, BebopLink]]:
    drone = ScriptedDrone(flying_state=FlyingState.HOVERING)
    link = BebopLink("127.0.0.1", drone.port, vehicle=VEHICLE, dt_s=0.05)
    link.connect(2.0)
    # let the connection go quiet (nothing of ours unacked, the last acks delivered) before fuzzing: the
    # sentinel's ack comes after every earlier ack of the link's
    wait_until(lambda: len(link._endpoint.acks) == 0, 3.0, "the link's commands acked")
    fuzz_and_collect(drone.send, drone.frames, lambda: len(drone.frames()), [], next(_sentinel) & 0xFF)
    yield drone, link
    link.close()
    drone.close()


_sentinel = iter(range(10**9))


@given(st.lists(DATAGRAMS, min_size=1, max_size=4))
@settings(max_examples=60, deadline=None)
def test_fuzzed_datagrams_into_bebop_link(fuzz_link, datagrams: list[bytes]) -> None:
    drone, link = fuzz_link
    seen, want = fuzz_and_collect(drone.send, drone.frames, lambda: len(drone.frames()), datagrams, next(_sentinel) & 0xFF)
    assert seen == want  # acks only for type-4 frames, each with its own seq, none missing
    assert all(t.is_alive() for t in link._threads)
    s = link.state()
    assert s.x.shape == (model.NX,)
