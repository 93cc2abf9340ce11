"""Tests of the Zenoh set-up and the asyncio bridge (protocol/zenoh_glue.py) and of ``skyrail router``, with real sessions on loopback.

No mocks: routers and clients are real Zenoh sessions, in this process or in subprocesses
(``python -m coordinator.router``, ``python -c ...``). Ports are picked free per test and
every wait is bounded.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import selectors
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from coordinator import router
from helpers import await_until
from protocol import messages as m
from protocol.keys import ShotKeys, name_of
from protocol.zenoh_glue import (
    DEFAULT_ENDPOINT,
    AsyncBridge,
    LivelinessEvent,
    Received,
    SessionError,
    add_zenoh_arguments,
    describe,
    open_bridge,
    open_session,
    request,
    zenoh_config,
)
from studio.run.cluster import free_port

REPO = Path(__file__).resolve().parents[1]
K = ShotKeys.for_shot("glue test")
WAIT = 5.0  # s: the bound on any single wait for something that should take milliseconds


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def get(cfg: zenoh.Config, key: str):
    return json.loads(cfg.get_json(key))


def plan_msg(tick: int = 1, drone: str = "cam1") -> m.PlanMsg:
    n = 20
    return m.PlanMsg(drone=drone, tick=tick, t0=tick * 0.05, dt=0.05, n=n, states=[0.5] * ((n + 1) * 10),
                     inputs=[0.1] * (n * 6), theta=[0.0] * (n + 1), radius_m=0.4)


# --------------------------------------------------------------------------- subprocess helpers
class Child:
    """A subprocess whose stdout lines can be awaited with a bound; always reaped."""

    def __init__(self, args: list[str]) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0)
        self._buf = b""

    def wait_line(self, prefix: str, timeout: float = WAIT) -> str:
        end = time.monotonic() + timeout
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while True:
                while b"\n" in self._buf:
                    line, self._buf = self._buf.split(b"\n", 1)
                    if line.decode().startswith(prefix):
                        return line.decode()
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None and not sel.select(0):
                    raise AssertionError(f"no line {prefix!r} from {self.proc.args[1:3]} "
                                         f"(rc={self.proc.poll()}, stderr={self.stderr()!r})")
                if sel.select(left):
                    chunk = os.read(self.proc.stdout.fileno(), 4096)
                    if not chunk:
                        continue
                    self._buf += chunk

    def stderr(self) -> str:
        if self.proc.poll() is None:
            return "(running)"
        return self.proc.stderr.read().decode(errors="replace")[-2000:]

    def stop(self, sig: int = signal.SIGTERM, timeout: float = WAIT) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        finally:
            self.close()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(WAIT)
        for f in (self.proc.stdout, self.proc.stderr):
            f.close()


@pytest.fixture
def children() -> Iterator[list[Child]]:
    made: list[Child] = []
    yield made
    for c in made:
        c.close()


def spawn(children: list[Child], args: list[str]) -> Child:
    c = Child(args)
    children.append(c)
    return c


# --------------------------------------------------------------------------- config
def test_default_is_a_client_of_the_local_router():
    cfg = zenoh_config()
    assert get(cfg, "mode") == "client"
    assert get(cfg, "connect/endpoints") == [DEFAULT_ENDPOINT] == ["tcp/127.0.0.1:7447"]
    assert get(cfg, "scouting/multicast/enabled") is False
    assert get(cfg, "scouting/delay") == 0
    assert describe(cfg) == "client, connect tcp/127.0.0.1:7447"


def test_router_and_peer_defaults():
    r = zenoh_config(mode="router")
    assert get(r, "listen/endpoints") == [DEFAULT_ENDPOINT] and get(r, "connect/endpoints") == []
    p = zenoh_config(mode="peer")
    assert get(p, "connect/endpoints") == [DEFAULT_ENDPOINT]
    assert get(p, "listen/endpoints") == ["tcp/127.0.0.1:0"]


def test_flags_replace_the_defaults_and_lease_is_set():
    cfg = zenoh_config(mode="peer", connect=["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"],
                       listen=["tcp/127.0.0.1:7450"], lease_ms=2000, connect_timeout_ms=-1)
    assert get(cfg, "connect/endpoints") == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7450"]
    assert get(cfg, "transport/link/tx/lease") == 2000
    assert get(cfg, "connect/timeout_ms") == -1


def test_config_file_is_the_base_and_flags_override_it(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:9001"] },'
                 ' scouting: { multicast: { enabled: true } } }  // a comment\n')
    cfg = zenoh_config(config_file=f)
    assert get(cfg, "mode") == "peer"
    assert get(cfg, "connect/endpoints") == ["tcp/127.0.0.1:9001"]  # the file's, not the default
    assert get(cfg, "scouting/multicast/enabled") is False           # always off
    cfg = zenoh_config(mode="client", connect=["tcp/127.0.0.1:9002"], config_file=str(f))
    assert (get(cfg, "mode"), get(cfg, "connect/endpoints")) == ("client", ["tcp/127.0.0.1:9002"])


@pytest.mark.parametrize("content, match", [
    (None, "no such file"),
    ("{ mode: ", "expected"),
    ('{ mode: "peer", bogus_key: 1 }', "unknown field `bogus_key`"),
    ('{ mode: "satellite" }', "unknown variant"),
])
def test_bad_config_files_give_one_clear_line(tmp_path, content, match):
    f = tmp_path / "bad.json5"
    if content is not None:
        f.write_text(content)
    with pytest.raises(ValueError, match=match) as info:
        zenoh_config(config_file=f)
    text = str(info.value)
    assert text.startswith(f"zenoh config {f}: ") and "\n" not in text and ".rs:" not in text


def test_config_directory_is_refused(tmp_path):
    with pytest.raises(ValueError, match="not a file"):
        zenoh_config(config_file=tmp_path)


@pytest.mark.parametrize("kwargs, match", [
    (dict(connect=["bogus"]), "--connect bogus: Endpoints must be of the form"),
    (dict(mode="router", listen=["udp"]), "--listen udp"),
    (dict(mode="client", listen=["tcp/127.0.0.1:7000"]), "a client does not listen"),
    (dict(mode="satellite"), "--mode"),
    (dict(connect="tcp/127.0.0.1:7447"), "a list of endpoints"),
    (dict(lease_ms=0), "lease_ms"),
])
def test_bad_flags_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match) as info:
        zenoh_config(**kwargs)
    assert "\n" not in str(info.value)


def test_common_flags():
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    a = p.parse_args(["--mode", "peer", "--connect", "tcp/a:1", "--connect", "tcp/b:2", "--listen", "tcp/c:3",
                      "--config", "z.json5"])
    assert (a.mode, a.connect, a.listen, a.config) == ("peer", ["tcp/a:1", "tcp/b:2"], ["tcp/c:3"], "z.json5")
    a = p.parse_args([])
    assert (a.mode, a.connect, a.listen, a.config) == (None, None, None, None)
    with pytest.raises(SystemExit):
        p.parse_args(["--mode", "satellite"])
    r = argparse.ArgumentParser()
    router.add_arguments(r)
    assert not hasattr(r.parse_args([]), "mode")


def test_a_client_with_no_router_fails_at_once_with_one_line():
    ns = argparse.Namespace(mode=None, connect=[endpoint()], listen=None, config=None)
    t = time.monotonic()
    with pytest.raises(SessionError, match="cannot open a Zenoh session .*Unable to connect") as info:
        open_session(ns)
    assert time.monotonic() - t < 2.0 and "\n" not in str(info.value)
    assert isinstance(info.value, ConnectionError)


# --------------------------------------------------------------------------- pub/sub through a router
@pytest.mark.asyncio
async def test_plan_between_two_clients_through_an_in_process_router(router_ep):
    ns = argparse.Namespace(mode=None, connect=[router_ep], listen=None, config=None)
    async with open_bridge(ns) as a, open_bridge(ns) as b:
        plans = b.subscribe(K.all_plans, m.PlanMsg)
        raw = b.subscribe(K.all_plans)
        pub = a.publisher(K.plan("cam1"))
        assert await a.wait_matching(pub, WAIT)
        msg = plan_msg(3)
        pub.put(m.encode(msg))
        got = await asyncio.wait_for(plans.get(), WAIT)
        assert got == Received(K.plan("cam1"), msg)
        assert name_of(got.key, "plan") == "cam1"
        key, data = await asyncio.wait_for(raw.get(), WAIT)
        assert key == K.plan("cam1") and m.decode(data, m.PlanMsg) == msg


@pytest.mark.asyncio
async def test_bad_payloads_on_a_key_are_dropped_and_counted_and_good_ones_still_arrive(router_ep):
    stats = m.DecodeStats()
    good = m.encode(plan_msg(5))
    wire = m.msgspec.msgpack.decode(good)
    bad = [b"\x00garbage\xff", good[:100], m.msgspec.msgpack.encode(dict(wire, v=99)), m.encode(m.TickMsg(tick=1, t=0, dt=0.05)), b""]
    a = open_session(zenoh_config(connect=[router_ep]))
    b = open_session(zenoh_config(connect=[router_ep]))
    try:
        with AsyncBridge(b, stats=stats) as bridge:
            q = bridge.subscribe(K.all_plans, m.PlanMsg)
            key = K.plan("cam2")
            pub = a.declare_publisher(key)
            assert await bridge.wait_matching(pub, WAIT)
            for data in bad:
                pub.put(data)
            pub.put(good)
            got = await asyncio.wait_for(q.get(), WAIT)
            assert got.payload == plan_msg(5)
            assert stats.dropped(key) == len(bad)
            assert stats.last_reason(key) == "Input data was truncated"  # the last bad one, b""
            assert q.empty()
    finally:
        a.close()
        b.close()


@pytest.mark.asyncio
async def test_a_bounded_queue_keeps_the_newest(router_ep):
    a = open_session(zenoh_config(connect=[router_ep]))
    b = open_session(zenoh_config(connect=[router_ep]))
    try:
        with AsyncBridge(b) as bridge:
            q = bridge.subscribe(K.all_plans, m.PlanMsg, maxsize=2)
            pub = a.declare_publisher(K.plan("cam1"))
            assert await bridge.wait_matching(pub, WAIT)
            for i in range(10):
                pub.put(m.encode(plan_msg(i)))
            await await_until(lambda: bridge.overflows >= 8, WAIT, "8 overflows of a queue of 2")
            assert bridge.overflows == 8
            assert [(await q.get()).payload.tick for _ in range(2)] == [8, 9]
    finally:
        a.close()
        b.close()


@pytest.mark.asyncio
async def test_plan_across_processes_through_a_router_subprocess(children):
    ep = endpoint()
    r = spawn(children, ["-m", "coordinator.router", "--listen", ep])
    assert r.wait_line("skyrail router:") == f"skyrail router: listening on {ep}"
    publisher = textwrap.dedent(f"""
        import time
        from protocol import messages as m
        from protocol.zenoh_glue import open_session, zenoh_config
        s = open_session(zenoh_config(connect=[{ep!r}]))
        msg = m.PlanMsg(drone="cam9", tick=42, t0=2.1, dt=0.05, n=2, states=[1.5] * 30, inputs=[0.25] * 12,
                        theta=[0.0, 0.1, 0.2], radius_m=0.4)
        print("ready", flush=True)
        for _ in range(250):
            s.put({K.plan('cam9')!r}, b"\\x93garbage")
            s.put({K.plan('cam9')!r}, m.encode(msg))
            time.sleep(0.02)
        s.close()
    """)
    stats = m.DecodeStats()
    async with open_bridge(zenoh_config(connect=[ep])) as bridge:
        bridge.stats = stats
        q = bridge.subscribe(K.all_plans, m.PlanMsg)
        p = spawn(children, ["-c", publisher])
        p.wait_line("ready")
        got = await asyncio.wait_for(q.get(), WAIT)
        assert got.key == K.plan("cam9") and got.payload.tick == 42 and got.payload.states_array().shape == (3, 10)
        assert got.payload.states == [1.5] * 30
        await await_until(lambda: stats.dropped(K.plan("cam9")), WAIT, "a garbage payload counted as dropped")
        assert p.stop(signal.SIGTERM) in (0, -signal.SIGTERM)
    assert r.stop(signal.SIGTERM) == 0
    assert r.proc.returncode == 0


# --------------------------------------------------------------------------- liveliness
@pytest.mark.asyncio
async def test_liveliness_put_then_delete_when_the_holder_is_killed(router_ep, children):
    holder = textwrap.dedent(f"""
        import time
        from protocol.zenoh_glue import open_session, zenoh_config
        s = open_session(zenoh_config(connect=[{router_ep!r}]))
        token = s.liveliness().declare_token({K.agent('cam1')!r})
        print("ready", flush=True)
        time.sleep(30)
    """)
    early = spawn(children, ["-c", holder.replace("cam1", "cam0")])
    early.wait_line("ready")
    s = open_session(zenoh_config(connect=[router_ep]))
    try:
        with AsyncBridge(s) as bridge:
            events = bridge.liveliness(K.all_agents)  # history: cam0's token is already there
            assert await asyncio.wait_for(events.get(), WAIT) == LivelinessEvent(K.agent("cam0"), True)
            c = spawn(children, ["-c", holder])
            c.wait_line("ready")
            assert await asyncio.wait_for(events.get(), WAIT) == LivelinessEvent(K.agent("cam1"), True)
            t = time.monotonic()
            c.proc.send_signal(signal.SIGKILL)
            assert await asyncio.wait_for(events.get(), WAIT) == LivelinessEvent(K.agent("cam1"), False)
            # the socket closes: seen at once, not at the lease (10 s here: a DELETE would come after 7.5-10 s)
            assert time.monotonic() - t < WAIT
            assert c.stop() == -signal.SIGKILL
            early.stop(signal.SIGKILL)
            assert await asyncio.wait_for(events.get(), WAIT) == LivelinessEvent(K.agent("cam0"), False)
    finally:
        s.close()


@pytest.mark.asyncio
async def test_close_undeclares_tokens_and_subscriptions(router_ep):
    a = open_session(zenoh_config(connect=[router_ep]))
    b = open_session(zenoh_config(connect=[router_ep]))
    try:
        with AsyncBridge(b) as watcher:
            events = watcher.liveliness(K.all_agents)
            agent = AsyncBridge(a)
            agent.declare_token(K.agent("cam3"))
            plans = agent.subscribe(K.all_plans)
            pub = b.declare_publisher(K.plan("cam1"))
            assert await watcher.wait_matching(pub, WAIT)  # the agent's subscription is the only match
            assert await asyncio.wait_for(events.get(), WAIT) == LivelinessEvent(K.agent("cam3"), True)
            agent.close()
            assert agent.closed
            assert await asyncio.wait_for(events.get(), WAIT) == LivelinessEvent(K.agent("cam3"), False)
            # the subscription's undeclaration reaches the publisher: it matches nobody any more
            await await_until(lambda: not pub.matching_status.matching, WAIT, "the publisher to match no subscriber")
            pub.put(m.encode(plan_msg()))
            assert plans.empty()
            with pytest.raises(RuntimeError, match="closed"):
                agent.subscribe(K.all_plans)
            agent.close()  # twice is fine
    finally:
        a.close()
        b.close()


# --------------------------------------------------------------------------- queries
async def command_handler(req):
    """What an agent does: decode the command, answer with a CmdReply."""
    cmd = m.decode(req.payload, m.Command, req.key)
    if cmd is None:
        return m.encode(m.CmdReply(request_id="", drone="cam1", applied=False, reason="undecodable command"))
    if isinstance(cmd, m.RailCmd) and len(cmd.points) < 2:
        return m.encode(m.CmdReply(request_id=cmd.request_id, drone=cmd.drone, applied=False,
                                   reason=f"a rail needs at least 2 points, got {len(cmd.points)}"))
    if isinstance(cmd, m.LandCmd) and cmd.request_id == "boom":
        raise RuntimeError("the bridge is on fire")
    await asyncio.sleep(0)  # handlers are real coroutines
    return m.encode(m.CmdReply(request_id=cmd.request_id, drone=cmd.drone, applied=True))


@pytest.mark.asyncio
async def test_command_query_round_trip_with_concrete_reply_keys(router_ep):
    a = open_session(zenoh_config(connect=[router_ep]))
    b = open_session(zenoh_config(connect=[router_ep]))
    try:
        with AsyncBridge(a) as agent, AsyncBridge(b) as operator:
            agent.queryable(K.cmds("cam1"), command_handler)
            assert await operator.wait_matching(b.declare_querier(K.cmds("cam1")), WAIT)
            rail = m.RailCmd(drone="cam1", points=[(0.0, 0.0, 2.0), (1.0, 1.0, 2.0)], request_id="r1")
            replies = await operator.query(K.cmd("cam1", "rail"), m.encode(rail), timeout=WAIT)
            assert len(replies) == 1 and replies[0].ok and replies[0].key == K.cmd("cam1", "rail")
            assert m.decode(replies[0].payload, m.CmdReply) == m.CmdReply(request_id="r1", drone="cam1", applied=True)

            short = m.RailCmd(drone="cam1", points=[(0.0, 0.0, 2.0)], request_id="r2")
            (reply,) = await operator.query(K.cmd("cam1", "rail"), m.encode(short), timeout=WAIT)
            refused = m.decode(reply.payload, m.CmdReply)
            assert not refused.applied and "at least 2 points" in refused.reason

            (reply,) = await operator.query(K.cmd("cam1", "land"), b"garbage", timeout=WAIT)
            assert reply.ok and "undecodable" in m.decode(reply.payload, m.CmdReply).reason

            (reply,) = await operator.query(K.cmd("cam1", "land"), m.encode(m.LandCmd(drone="cam1", request_id="boom")),
                                            timeout=WAIT)
            assert not reply.ok and reply.key is None and b"the bridge is on fire" in reply.payload

            # a blocking script (skyrail set) asks from its own thread
            land = m.LandCmd(drone="cam1", request_id="r3")
            (reply,) = await asyncio.to_thread(request, b, K.cmd("cam1", "land"), m.encode(land), timeout=WAIT)
            assert reply.key == K.cmd("cam1", "land") and m.decode(reply.payload, m.CmdReply).applied

            # no agent for that drone: no reply, at once
            t = time.monotonic()
            assert await operator.query(K.cmd("cam7", "land"), m.encode(land), timeout=WAIT) == []
            assert time.monotonic() - t < 1.0
    finally:
        a.close()
        b.close()


@pytest.mark.asyncio
async def test_a_wildcard_query_gets_the_queryables_concrete_key(router_ep):
    a = open_session(zenoh_config(connect=[router_ep]))
    b = open_session(zenoh_config(connect=[router_ep]))
    try:
        with AsyncBridge(a) as agent, AsyncBridge(b) as operator:
            async def status(req):
                return req.parameters.encode()
            agent.queryable(K.stats("cam1"), status)  # a concrete queryable
            agent.queryable(K.stats("cam2"), status)
            assert await operator.wait_matching(b.declare_querier(K.stats("cam2")), WAIT)
            assert await operator.wait_matching(b.declare_querier(K.stats("cam1")), WAIT)
            replies = await operator.query(f"{K.all_stats}?verbose=1", timeout=WAIT)
            assert sorted((r.key, r.payload, r.ok) for r in replies) == [
                (K.stats("cam1"), b"verbose=1", True), (K.stats("cam2"), b"verbose=1", True)]
    finally:
        a.close()
        b.close()


# --------------------------------------------------------------------------- skyrail router
def test_router_run_in_process_serves_until_stopped(capsys):
    ep = endpoint()
    stop = threading.Event()
    result: list[int] = []
    args = argparse.Namespace(connect=None, listen=[ep], config=None)
    th = threading.Thread(target=lambda: result.append(router.run(args, stop=stop)))
    th.start()
    try:
        end, out = time.monotonic() + WAIT, ""
        while f"skyrail router: listening on {ep}\n" not in out and time.monotonic() < end:
            time.sleep(0.01)
            out += capsys.readouterr().out
        assert out == f"skyrail router: listening on {ep}\n"
        s = open_session(zenoh_config(connect=[ep]))  # a client can reach it
        s.close()
    finally:
        stop.set()
        th.join(WAIT)
    assert result == [0]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_router_subprocess_exits_0_on_signal(children, sig):
    ep = endpoint()
    r = spawn(children, ["-m", "coordinator.router", "--listen", ep])
    assert r.wait_line("skyrail router:") == f"skyrail router: listening on {ep}"
    assert r.stop(sig) == 0


def test_router_bad_input_exits_2_and_busy_port_exits_1(children, tmp_path, capsys):
    args = argparse.Namespace(connect=None, listen=None, config=str(tmp_path / "missing.json5"))
    assert router.run(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("skyrail router: zenoh config ") and err.count("\n") == 1
    assert router.run(argparse.Namespace(connect=None, listen=["nonsense"], config=None)) == 2
    ep = endpoint()
    r = spawn(children, ["-m", "coordinator.router", "--listen", ep])
    r.wait_line("skyrail router:")
    assert router.run(argparse.Namespace(connect=None, listen=[ep], config=None)) == 1
    assert "Address already in use" in capsys.readouterr().err
    assert r.stop(timeout=3 * WAIT) == 0   # its session's close is bounded (router.CLOSE_S), then it exits anyway


def test_open_session_takes_overrides_with_flags_only(router_ep):
    ns = argparse.Namespace(mode=None, connect=[router_ep], listen=None, config=None)
    s = open_session(ns, lease_ms=2000)
    s.close()
    with pytest.raises(TypeError, match="overrides"):
        open_session(zenoh_config(connect=[router_ep]), lease_ms=2000)
    with pytest.raises(ValueError, match="lease_ms"):
        open_session(ns, lease_ms=-5)


def test_a_router_whose_session_will_not_close_stops_all_the_same(monkeypatch):
    """A router asked to stop waits at most router.CLOSE_S on its Zenoh session's close (one took over 5 s once, in
    a full run): the close is given its time, and a close that returns in time is reported as closed."""
    monkeypatch.setattr(router, "CLOSE_S", 0.2)
    release = threading.Event()

    class Stuck:
        def close(self) -> None:
            release.wait(10)

    class Prompt:
        closed = False

        def close(self) -> None:
            Prompt.closed = True

    t0 = time.monotonic()
    assert router._close(Stuck()) is False
    assert time.monotonic() - t0 < 5
    release.set()
    assert router._close(Prompt()) is True and Prompt.closed
