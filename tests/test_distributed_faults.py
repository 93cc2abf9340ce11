"""Faults with real processes and real Zenoh on loopback.

A killed or hung agent, a killed coordinator, a restarted router, garbage on every key.

Each test runs router, scene, two agents and the coordinator (real time: a tick every 50 ms of
wall time, which keeps the CPU load of the machine bounded) and watches the run through a plain
Zenoh client (:class:`test_distributed_support.Watcher`). Every wait is bounded.
"""

from __future__ import annotations

import json
import signal
import time

import msgspec
import pytest
import zenoh
from test_distributed_support import System, short_shot

from protocol import messages as m
from protocol.zenoh_glue import request, zenoh_config

pytestmark = pytest.mark.slow   # real processes over Zenoh

BUDGET = ["--budget", "0.04"]  # generous per-holder deadlines: these tests are about faults, not speed


def long_shot(**kw):
    return short_shot(300.0, events=False, **kw)  # never ends during a test


@pytest.fixture
def system(tmp_path):
    systems = []

    def make(**kw):
        kw.setdefault("realtime", True)
        kw.setdefault("coordinator_args", BUDGET)
        s = System(tmp_path, long_shot(), **kw)
        systems.append(s)
        return s

    yield make
    for s in systems:
        s.close()


def test_a_killed_agent_is_dropped_the_other_plans_around_it_and_it_rejoins(system):
    s = system()
    s.wait_rounds(10, planned={"cam1", "cam2"})
    t_kill = time.time()
    s.cluster.kill("agent-cam2")
    dropped = s.watcher.wait_for("a round with cam2 absent after the kill",
                                 lambda: [r for r in s.watcher.rounds_after(t_kill) if "cam2" in r.absent], 15)
    k_drop = dropped[0].tick
    # once dropped it stays dropped (until it restarts), and cam1 goes on planning: 10 of its turns after the drop
    after = s.watcher.wait_for("10 rounds planned by cam1 after the drop", lambda: (lambda r: r if sum(
        "cam1" in x.planned for x in r) >= 10 else None)([r for r in s.watcher.rounds_after(t_kill) if r.tick >= k_drop]), 15)
    assert all("cam2" in r.absent and "cam2" not in r.planned for r in after), [(r.tick, r.planned, r.absent, r.left)
                                                                                for r in after]
    # cam1 keeps planning around cam2's last plan: its separation is measured against that plan
    seps = [st.min_drone_separation_m for _, st in s.watcher.snapshot("stats") if st.tick > k_drop and st.drone == "cam1"
            and st.status == "ok"]
    need = sum(d.radius for d in s.shot.drones)   # the two drones' radii: the separation the safety check asks for
    assert seps and all(v is not None and v >= need for v in seps), (need, seps)
    assert "cam2 left" in s.log_text("coordinator")
    t_back = time.time()
    s.start_agent("cam2")
    s.watcher.wait_for("cam2 planning again", lambda: [r for r in s.watcher.rounds_after(t_back) if "cam2" in r.planned], 60)
    assert s.running("agent-cam1") and s.running("coordinator") and s.running("scene")


def test_a_hung_agent_is_skipped_at_its_deadline_and_gone_at_its_lease(system, tmp_path):
    lease = tmp_path / "lease.json5"
    lease.write_text('{ mode: "client", transport: { link: { tx: { lease: 1500 } } } }')
    s = system(agent_args={"cam2": ["--config", str(lease)]})
    s.wait_rounds(10, planned={"cam1", "cam2"})
    t_stop = time.time()
    s.cluster.signal("agent-cam2", signal.SIGSTOP)
    missed = s.watcher.wait_for("cam2 skipped at its deadline",
                                lambda: [r for r in s.watcher.rounds_after(t_stop) if "cam2" in r.missed], 5)
    gone = s.watcher.wait_for("cam2 gone", lambda: [r for r in s.watcher.rounds_after(t_stop) if "cam2" in r.absent], 10)
    t_gone = gone[0].wall_start - t_stop
    assert missed[0].tick < gone[0].tick
    # seen at the lease (1.5 s; Zenoh notices after 0.75-1 x lease), not at once: a lower bound a busy machine
    # cannot break (the wait above bounds it from above)
    assert t_gone > 0.5, t_gone
    between = [r for r in s.watcher.rounds_after(t_stop) if r.tick < gone[0].tick]
    assert between and all("cam1" in r.planned or "cam1" in r.missed for r in between)
    t_cont = time.time()
    s.cluster.signal("agent-cam2", signal.SIGCONT)
    s.watcher.wait_for("cam2 planning again", lambda: [r for r in s.watcher.rounds_after(t_cont) if "cam2" in r.planned], 20)


def test_when_the_coordinator_dies_every_agent_hovers_and_a_new_one_resumes(system):
    s = system()
    s.wait_rounds(10, planned={"cam1", "cam2"})
    hovers_before = {n: s.log_text(f"agent-{n}").count(": hovering") for n in ("cam1", "cam2")}
    t_kill = time.time()
    s.cluster.kill("coordinator")
    last_tick = max(r.tick for _, r in s.watcher.snapshot("rounds"))
    # the hover itself (logged when commanded), then its heartbeat (stats are sent with DROP congestion, but
    # repeated every 0.2 s while hovering); how soon after the death is a figure, not a check of the behaviour
    s.watcher.wait_for("both agents commanding hover", lambda: all(
        s.log_text(f"agent-{n}").count(": hovering") > k for n, k in hovers_before.items()), 5)
    s.watcher.wait_for("both agents reporting hover", lambda: {st.drone for t, st in s.watcher.snapshot("stats")
                                                               if t > t_kill and st.status == "hover"} == {"cam1", "cam2"}, 5)
    t_new = time.time()
    s.start_coordinator()
    resumed = s.watcher.wait_for("planning resumed", lambda: [r for r in s.watcher.rounds_after(t_new)
                                                              if {"cam1", "cam2"} <= set(r.planned)], 30)
    assert resumed[0].tick > last_tick  # it resumes the shot where the agents are, not at tick 0
    assert "planning again" in s.log_text("agent-cam1")


def test_with_the_coordinator_gone_for_good_every_agent_hovers_then_lands_after_land_after(system):
    s = system(agent_args={n: ["--link", "fake://?realtime=1", "--land-after", "1.5"] for n in ("cam1", "cam2")})
    s.wait_rounds(10, planned={"cam1", "cam2"})
    t_kill = time.time()
    s.cluster.kill("coordinator")

    def landed() -> set[str]:
        return {st.drone for t, st in s.watcher.snapshot("states") if t > t_kill and st.flying_state == "landed"}

    s.watcher.wait_for("both drones landed", lambda: landed() == {"cam1", "cam2"}, 20)
    for n in ("cam1", "cam2"):
        log = s.log_text(f"agent-{n}")
        assert ": hovering" in log and "no token or tick for 1.5 s: landing" in log and f"{n}: landed" in log
    hovered = [t for t, st in s.watcher.snapshot("stats") if st.drone == "cam1" and st.status == "hover" and t > t_kill]
    assert hovered and min(hovered) - t_kill < 1.5   # it hovered first, and only landed later
    assert {st.drone for t, st in s.watcher.snapshot("stats") if t > t_kill and st.status == "landing"} == {"cam1", "cam2"}


def test_with_motion_capture_stale_the_agents_hover_instead_of_planning_and_resume_when_it_returns(system):
    s = system()
    s.wait_rounds(10, planned={"cam1", "cam2"})
    t_kill = time.time()
    s.cluster.kill("scene")

    def statuses(since: float) -> dict[str, set[str]]:
        out: dict[str, set[str]] = {}
        for t, st in s.watcher.snapshot("stats"):
            if t > since:
                out.setdefault(st.drone, set()).add(st.status)
        return out

    s.watcher.wait_for("both agents reporting mocap-stale",
                       lambda: all("mocap-stale" in statuses(t_kill).get(n, ()) for n in ("cam1", "cam2")), 20)
    assert "no motion capture for 1 s: not planning" in s.log_text("agent-cam1")
    time.sleep(1.0)   # twenty ticks held back: said once, and not taken for the coordinator coming back
    text = s.log_text("agent-cam1")
    assert text.count("no motion capture for 1 s: not planning") == 1 and "the coordinator is back" not in text
    t_back = time.time()
    s.cluster.start("scene", ["scene", "--shot", str(s.shot_path)])
    s.watcher.wait_for("planning again with fresh motion capture",
                       lambda: all("ok" in statuses(t_back).get(n, ()) for n in ("cam1", "cam2")), 30)


def test_a_drone_below_its_battery_floor_lands(system):
    s = system(agent_args={"cam1": ["--link", "fake://?realtime=1&battery=30", "--land-below", "40"],
                           "cam2": ["--link", "fake://?realtime=1&battery=90", "--land-below", "40"]})
    s.wait_rounds(5, planned={"cam1", "cam2"})
    s.watcher.wait_for("cam1 landed", lambda: any(st.drone == "cam1" and st.flying_state == "landed"
                                                  for _, st in s.watcher.snapshot("states")), 20)
    assert "battery 30 % below the floor of 40 %: landing" in s.log_text("agent-cam1")
    assert not any(st.drone == "cam2" and st.flying_state == "landed" for _, st in s.watcher.snapshot("states"))


def test_a_restarted_router_and_the_system_resumes_within_seconds(system):
    s = system()
    s.wait_rounds(10, planned={"cam1", "cam2"})
    s.cluster.kill("router")
    # the outage is real once the clients saw it: the watcher's view of the agents' tokens went with the router
    s.watcher.wait_for("the agents' tokens gone with the router", lambda: not any(
        s.watcher.alive.get(n) for n in ("cam1", "cam2")), 10)
    t_restart = time.time()
    s.cluster.start_router()
    # the 20 s bound is the check of "within seconds": the clients reconnect on their own
    s.watcher.wait_for("planning after the restart", lambda: [r for r in s.watcher.rounds_after(t_restart)
                                                             if {"cam1", "cam2"} <= set(r.planned)], 20)
    for name in ("coordinator", "scene", "agent-cam1", "agent-cam2"):
        assert s.running(name), s.log_text(name)[-2000:]


def _bad_payloads(valid: bytes, tag: str) -> list[bytes]:
    wrong_version = msgspec.msgpack.encode({**msgspec.msgpack.decode(valid), "v": 99})
    return [b"\x00\xffnot msgpack at all", valid[: len(valid) // 2], wrong_version,
            msgspec.msgpack.encode({"type": tag, "v": 1, "nonsense": True})]


def test_a_forged_plan_with_a_huge_radius_is_ignored_and_does_not_make_its_neighbour_land(system):
    s = system()
    s.wait_rounds(5, planned={"cam1", "cam2"})
    k = s.watcher.keys
    shot = s.shot
    n, x1 = shot.horizon, list(s.watcher.snapshot("states")[-1][1].x)
    forged = m.PlanMsg(drone="cam2", tick=10**6, t0=0.0, dt=shot.dt, n=n, states=x1 * (n + 1), inputs=[0.0] * (6 * n),
                       theta=[0.0] * (n + 1), radius_m=50.0)
    t_forged = time.time()
    session = zenoh.open(zenoh_config(mode="client", connect=[s.endpoint]))
    try:
        for _ in range(40):   # 2 s of a plan in cam2's name, 50 m wide, where cam1 is
            session.put(k.plan("cam2"), m.encode(forged))
            time.sleep(0.05)
    finally:
        session.close()
    s.watcher.wait_for("cam1 counting the forged plans", lambda: s.watcher.health.get("agent-cam1") is not None
                       and s.watcher.health["agent-cam1"].counters.get("insane_plans", 0) > 0, 10)
    assert "radius 50.0 m, the shot gives cam2 0.4 m" in s.log_text("agent-cam1")
    t_after = time.time()
    s.watcher.wait_for("both planning on", lambda: len([r for r in s.watcher.rounds_after(t_after)
                                                        if {"cam1", "cam2"} <= set(r.planned)]) >= 5, 10)
    assert not any(st.status in ("landing", "fallback-hover") for t, st in s.watcher.snapshot("stats")
                   if t > t_forged and st.drone == "cam1")
    assert "landing" not in s.log_text("agent-cam1")


def test_garbage_truncated_and_wrong_version_payloads_on_every_key_are_counted_and_survived(system):
    from protocol.runtime import HealthMsg, RoundMsg, TraceMsg, encode_ext

    s = system()
    s.cluster.start("monitor", ["monitor", "--json", "--period", "0.3", "--shot", str(s.shot_path)])
    s.wait_rounds(5, planned={"cam1", "cam2"})
    k, ext = s.watcher.keys, s.watcher.ext
    plan = m.PlanMsg(drone="cam1", tick=1, t0=0.05, dt=0.05, n=2, states=[0.0] * 30, inputs=[0.0] * 12, theta=[0.0] * 3,
                     radius_m=0.4)
    valid = {
        k.tick: m.encode(m.TickMsg(tick=1, t=0.05, dt=0.05)),
        k.token: m.encode(m.TokenMsg(shot=k.shot, tick=1, holder="cam1", seq=1, deadline_s=0.1)),
        k.token_done("cam1"): m.encode(m.TokenDoneMsg(holder="cam1", tick=1, seq=1)),
        k.plan("cam1"): m.encode(plan), k.plan("cam2"): m.encode(msgspec.structs.replace(plan, drone="cam2")),
        k.state("cam1"): m.encode(m.DroneStateMsg(drone="cam1", tick=1, t=0.0, x=[0.0] * 10)),
        k.stats("cam1"): m.encode(m.SolveStatsMsg(drone="cam1", tick=1, solve_ms=1.0)),
        k.mocap("alice"): m.encode(m.MocapMsg(name="alice", t=0.0, position=(0.0, 0.0, 0.0))),
        k.mocap("bob"): m.encode(m.MocapMsg(name="bob", t=0.0, position=(0.0, 0.0, 0.0))),
        ext.round: encode_ext(RoundMsg(tick=1, t=0.05, mode="realtime", round_ms=1.0, wall_start=0.0, planned=[])),
        ext.trace("cam1"): encode_ext(TraceMsg(drone="cam1", tick=1, t=0.0, incarnation="x", x_meas=[], u=[], status="ok",
                                               slack_max=0.0, solve_ms=0.0, plan_ms=0.0, cost=0.0, framing=[],
                                               rail_version=0, rail=[])),
        ext.health("intruder"): encode_ext(HealthMsg(process="intruder", pid=1, dropped=0)),
    }
    session = zenoh.open(zenoh_config(mode="client", connect=[s.endpoint]))
    try:
        for key, data in valid.items():
            tag = msgspec.msgpack.decode(data)["type"]
            for bad in _bad_payloads(data, tag):
                session.put(key, bad)
        session.put(k.agent("cam1"), b"a put on a liveliness key")
        replies = []
        for verb in ("rail", "framing", "land"):
            for bad in _bad_payloads(m.encode(m.LandCmd(drone="cam1", request_id="r")), "cmd.land"):
                replies += request(session, k.cmd("cam1", verb), bad, timeout=2.0)
    finally:
        session.close()
    answers = [m.decode(r.payload, m.CmdReply) for r in replies if r.ok]
    assert len(answers) == 12 and not any(a.applied for a in answers)

    def counted():
        h = dict(s.watcher.health)
        need = ("agent-cam1", "agent-cam2", "coordinator", "scene")
        if all(n in h and h[n].dropped > 0 for n in need) and h["agent-cam1"].counters.get("refused", 0) >= 12:
            return h
        return None

    health = s.watcher.wait_for("every process counting the drops", counted, 10)
    assert health["agent-cam1"].dropped >= 4 * 4  # tick, token, plan/cam2, mocap x2: 4 bad payloads each
    assert any("mocap" in key for key in health["agent-cam2"].dropped_by_key)
    assert any("token_done" in key for key in health["coordinator"].dropped_by_key)
    t_after = time.time()
    s.watcher.wait_for("planning on after the garbage",
                       lambda: len([r for r in s.watcher.rounds_after(t_after) if {"cam1", "cam2"} <= set(r.planned)]) >= 5, 10)
    for name in ("coordinator", "scene", "agent-cam1", "agent-cam2", "monitor", "router"):
        assert s.running(name), f"{name} died:\n" + s.log_text(name)[-2000:]

    def monitor_saw_the_drops():
        lines = [ln for ln in s.log_text("monitor").splitlines() if ln.startswith("{") and ln.endswith("}")]
        last = json.loads(lines[-1]) if lines else None
        return last if last and last["dropped_here"] > 0 else None

    last = s.watcher.wait_for("the monitor counting the drops it received", monitor_saw_the_drops, 5)
    assert last["drones"]["cam1"]["alive"]
