"""Tests of ``skyrail view`` (studio/recording/view.py): a real Foxglove WebSocket server fed by real Zenoh sessions, and a real
WebSocket client.

No WebSocket client library is installed, so the client below speaks RFC 6455 with the
standard library (handshake with the ``foxglove.sdk.v1`` subprotocol, masked client frames,
unmasked server frames) and the Foxglove WebSocket protocol's JSON ops (``serverInfo``,
``advertise``, ``subscribe``) and binary message-data frames (opcode 1, subscription id u32,
log time u64, payload). Every wait is bounded.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import hashlib
import json
import os
import socket
import struct
import threading
import time

import pytest

from protocol import messages as m
from protocol.keys import ShotKeys
from protocol.zenoh_glue import open_bridge, open_session
from studio.recording import view as view_mod
from studio.recording.foxglove_scene import TOPIC_ACTORS, TOPIC_DRONES, TOPIC_RAILS, TOPIC_TF
from studio.recording.view import LiveView
from tests.helpers import client_args, shot_from_toml

WAIT = 5.0
_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
SHOT = shot_from_toml("""
name = "view test"
duration = 1.0
[[subjects]]
name = "alice"
[[drones]]
name = "cam1"
start = [-4.0, 0.0, 2.0]
rail = [[-4.0, -2.0, 2.0], [-4.0, 2.0, 2.0]]
[[drones.framing]]
subject = "alice"
""")
K = ShotKeys.for_shot(SHOT)


class FoxgloveClient:
    """A minimal Foxglove WebSocket client over a plain socket."""

    def __init__(self, port: int, subprotocol: str = "foxglove.sdk.v1") -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=WAIT)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           f"Sec-WebSocket-Protocol: {subprotocol}\r\n\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self._fill()
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        lines = head.decode().split("\r\n")
        assert lines[0].startswith("HTTP/1.1 101"), lines[0]
        headers = {k.strip().lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines[1:])}
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        assert headers["sec-websocket-accept"] == accept
        assert headers["sec-websocket-protocol"] == subprotocol
        self.channels: dict[str, dict] = {}   # topic -> advertised channel
        self.server_info: dict | None = None
        self._next_sub = 1
        self.subs: dict[int, str] = {}        # subscription id -> topic

    def _fill(self) -> None:
        chunk = self.sock.recv(65536)
        if not chunk:
            raise EOFError("the server closed the connection")
        self.buf += chunk

    def _take(self, n: int) -> bytes:
        while len(self.buf) < n:
            self._fill()
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def _frame(self) -> tuple[int, bytes]:
        b0, b1 = self._take(2)
        assert not b1 & 0x80, "server frames are not masked"
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._take(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._take(8))[0]
        payload = self._take(n)
        opcode = b0 & 0x0F
        if not b0 & 0x80:  # fragmented: collect the continuation frames
            while True:
                c0, more = self._frame_raw()
                payload += more
                if c0 & 0x80:
                    break
        return opcode, payload

    def _frame_raw(self) -> tuple[int, bytes]:
        b0, b1 = self._take(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._take(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._take(8))[0]
        return b0, self._take(n)

    def _send(self, opcode: int, data: bytes) -> None:
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def send_json(self, obj: dict) -> None:
        self._send(0x1, json.dumps(obj).encode())

    def subscribe(self, topic: str) -> int:
        sub = self._next_sub
        self._next_sub += 1
        self.subs[sub] = topic
        self.send_json({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": self.channels[topic]["id"]}]})
        return sub

    def next(self, deadline: float) -> tuple[str, object]:
        """The next event: ("json", op dict) or ("message", (topic, log_time_ns, payload))."""
        self.sock.settimeout(max(0.01, deadline - time.monotonic()))
        opcode, payload = self._frame()
        if opcode == 0x9:  # ping
            self._send(0xA, payload)
            return "ping", payload
        if opcode == 0x8:
            raise EOFError("close frame")
        if opcode == 0x1:
            op = json.loads(payload)
            if op.get("op") == "serverInfo":
                self.server_info = op
            elif op.get("op") == "advertise":
                for ch in op["channels"]:
                    self.channels[ch["topic"]] = ch
            return "json", op
        assert opcode == 0x2 and payload[0] == 0x01, (opcode, payload[:1])
        sub, log_time = struct.unpack("<IQ", payload[1:13])
        return "message", (self.subs[sub], log_time, payload[13:])

    def wait_for(self, predicate, what: str, timeout: float = WAIT):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                kind, value = self.next(deadline)
            except TimeoutError:
                break
            if predicate(kind, value):
                return value
        raise AssertionError(f"no {what} within {timeout} s (channels: {sorted(self.channels)})")

    def close(self) -> None:
        try:
            self._send(0x8, b"")
        except OSError:
            pass
        self.sock.close()


def state(tick: int) -> m.DroneStateMsg:
    return m.DroneStateMsg(drone="cam1", tick=tick, t=0.05 * tick, x=[-4.0, 0.1 * tick, 2.0, 0, 0, 0, 0, 0, -0.2, 0],
                           flying_state="flying")


@pytest.mark.asyncio
async def test_view_accepts_a_websocket_client_that_receives_scene_updates(router_ep):
    session = open_session(client_args(router_ep))
    view = LiveView(session, port=0, shot=SHOT).start()
    client = None
    try:
        assert view.url == f"ws://127.0.0.1:{view.port}" and view.port > 0
        client = await asyncio.to_thread(FoxgloveClient, view.port)
        await asyncio.to_thread(client.wait_for, lambda k, v: k == "json" and v.get("op") == "advertise"
                                and TOPIC_DRONES in client.channels, "advertise of the scene")
        assert client.server_info is not None and client.server_info["name"] == "skyrail"
        for topic in (TOPIC_DRONES, TOPIC_ACTORS, TOPIC_RAILS, TOPIC_TF):
            assert client.channels[topic]["encoding"] == "protobuf", topic
        assert client.channels[TOPIC_DRONES]["schemaName"] == "foxglove.SceneUpdate"
        for topic in (TOPIC_DRONES, TOPIC_ACTORS, TOPIC_RAILS):
            client.subscribe(topic)

        async with open_bridge(client_args(router_ep)) as bridge:
            pub_state, pub_mocap = bridge.publisher(K.state("cam1")), bridge.publisher(K.mocap("alice"))
            assert await bridge.wait_matching(pub_state, WAIT) and await bridge.wait_matching(pub_mocap, WAIT)
            seen: dict[str, bytes] = {}
            done = asyncio.Event()

            async def stream() -> None:  # a live shot: 20 Hz until the client has what it needs
                tick = 0
                while not done.is_set():
                    tick += 1
                    pub_state.put(m.encode(state(tick)))
                    pub_mocap.put(m.encode(m.MocapMsg(name="alice", t=0.05 * tick, position=(0.0, 0.0, 1.0))))
                    await asyncio.sleep(0.05)

            def scene_done(kind, value) -> bool:
                if kind == "message":
                    topic, _, payload = value
                    seen.setdefault(topic, payload)
                return all(t in seen for t in (TOPIC_DRONES, TOPIC_ACTORS, TOPIC_RAILS))

            streaming = asyncio.create_task(stream())
            try:
                await asyncio.to_thread(client.wait_for, scene_done, "scene updates for the drone, the actor and the rail")
            finally:
                done.set()
                await streaming
            assert b"drone/cam1" in seen[TOPIC_DRONES] and b"actor/alice" in seen[TOPIC_ACTORS]
            assert b"rail/cam1" in seen[TOPIC_RAILS]   # static entities are re-sent for clients that join late

            # every skyrail message is mirrored as JSON on "/" + its key, advertised when it first arrives
            mirror = "/" + K.state("cam1")
            if mirror not in client.channels:
                await asyncio.to_thread(client.wait_for, lambda k, v: mirror in client.channels, "advertise of the mirror")
            assert client.channels[mirror]["encoding"] == "json"
            client.subscribe(mirror)
            done.clear()
            streaming = asyncio.create_task(stream())
            try:
                topic, _, payload = await asyncio.to_thread(
                    client.wait_for, lambda k, v: k == "message" and v[0] == mirror, "the JSON mirror of a state")
            finally:
                done.set()
                await streaming
            doc = json.loads(payload)
            assert doc["type"] == "state" and doc["drone"] == "cam1" and doc["x"][:3] == [-4.0, 0.1 * doc["tick"], 2.0]
    finally:
        if client is not None:
            client.close()
        view.stop()
        session.close()
    assert view.received >= 3


def test_view_cli_binds_loopback_by_default_and_says_where(router_ep, capsys):
    parser = argparse.ArgumentParser()
    view_mod.add_arguments(parser)
    args = parser.parse_args(["--port", "0", "--connect", router_ep])
    assert args.host == "127.0.0.1"
    stop = threading.Event()
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(view_mod.run(args, stop=stop)), daemon=True)
    t.start()
    deadline = time.monotonic() + WAIT
    out = ""
    while "Foxglove WebSocket server on ws://127.0.0.1:" not in out and time.monotonic() < deadline:
        time.sleep(0.02)
        out += capsys.readouterr().out
    stop.set()
    t.join(WAIT)
    assert result == [0], out
    assert "Foxglove WebSocket server on ws://127.0.0.1:" in out


def test_view_cli_says_so_when_the_port_is_taken(router_ep, capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        parser = argparse.ArgumentParser()
        view_mod.add_arguments(parser)
        args = parser.parse_args(["--port", str(busy.getsockname()[1]), "--connect", router_ep])
        assert view_mod.run(args, stop=threading.Event()) == 1
    err = capsys.readouterr().err
    assert err.startswith("skyrail view: cannot serve on 127.0.0.1:") and err.count("\n") == 1


def test_scene_frusta_and_camera_frames_follow_the_pinhole_model():
    from studio.recording.frames import camera_quaternion, frustum_points
    from vehicle.camera import camera_axes, intrinsics_of, project
    from vehicle.model import hover_state

    intr = intrinsics_of(SHOT.camera)
    x = hover_state([1.0, -2.0, 2.5], 0.7, -0.3)
    x[9] = 0.2  # pan
    pts = frustum_points(x, intr, 2.0)
    assert pts[0].tolist() == [1.0, -2.0, 2.5]
    for corner, (u, v) in zip(pts[1:], [(0, 0), (intr[0], 0), (intr[0], intr[1]), (0, intr[1])]):
        pu, pv, depth = project(x, corner, intr)
        assert (pu, pv, depth) == pytest.approx((u, v, 2.0), abs=1e-9)
    # the optical frame's z axis (as a quaternion rotates it) is the camera's forward axis
    qx, qy, qz, qw = camera_quaternion(x)
    z_axis = [2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)]
    forward = [float(v) for v in camera_axes(0.7 + 0.2, -0.3)[2].full().ravel()]
    assert z_axis == pytest.approx(forward, abs=1e-12)
