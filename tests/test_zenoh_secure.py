"""The secured studio with real Zenoh sessions on loopback: mutual TLS to a router enforcing the shot's ACL by certificate common name.

Each denial is shown next to the legitimate traffic it must not stop: a drone's identity
publishing another drone's plan or declaring its token is not delivered, the observer's
command query gets no reply while the operator's does, a client without a certificate (or with
one from another CA, or over plain TCP) cannot join. The certificates are made once per module.
"""

from __future__ import annotations

import argparse
import json
import os
import stat
import threading
import time
from pathlib import Path

import pytest
import zenoh

from coordinator import router
from helpers import shipped, wait_until
from protocol.acl import ROLES, acl_for_shot, identities
from protocol.keys import ROOT, ShotKeys
from protocol.runtime import ExtKeys
from protocol.zenoh_glue import SECURE_ENDPOINT, SessionError, config_from_flags, open_session, request, zenoh_config
from studio.ops.certs import make_studio
from studio.run.cluster import free_port

SHOT = shipped("demo")  # drones cam1, cam2; subjects alice, bob
K = ShotKeys.for_shot(SHOT)
EXT = ExtKeys(K)
WAIT = 5.0


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    make_studio(out, SHOT)
    make_studio(out / "other", SHOT)  # a second CA: valid certificates the studio must not trust
    return out


@pytest.fixture
def studio(certs):
    """A secured router in this process on a free port: (endpoint, client(identity) -> session)."""
    ep = f"tls/localhost:{free_port()}"
    rs = open_session(zenoh_config(mode="router", listen=[ep], secure=certs, identity="router",
                                   access_control=acl_for_shot(SHOT)))
    sessions = []

    def client(identity: str, secure: Path = certs):
        s = open_session(zenoh_config(mode="client", connect=[ep], secure=secure, identity=identity))
        sessions.append(s)
        return s

    yield ep, client
    for s in sessions:
        s.close()
    rs.close()


def collect(session, key: str) -> list[tuple[str, bytes]]:
    got: list[tuple[str, bytes]] = []
    session.declare_subscriber(key, lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    return got


# --------------------------------------------------------------------------- the pure parts
def test_acl_names_every_identity_and_denies_by_default():
    acl = acl_for_shot(SHOT)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert identities(SHOT) == [*ROLES, "cam1", "cam2"]
    names = {n for s in acl["subjects"] for n in s["cert_common_names"]}
    assert names == {"coordinator", "scene", "operator", "observer", "cam1", "cam2"}  # the router is no client
    rules = {r["id"]: r for r in acl["rules"]}
    for p in acl["policies"]:
        assert set(p["rules"]) <= set(rules)
    # every key is the shot's, built by protocol.keys / ExtKeys
    assert all(k.startswith(K.prefix + "/") for r in acl["rules"] if r["id"] not in ("read", "announce")
               for k in r["key_exprs"])
    assert rules["read"]["key_exprs"] == ["skyrail/**"] and rules["read"]["flows"] == ["ingress"]
    # beyond the shot's keys a client is only told of subscriptions, never sent data
    assert rules["announce"]["key_exprs"] == ["skyrail/**"] and rules["announce"]["flows"] == ["egress"]
    assert set(rules["announce"]["messages"]) == {"declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"}
    assert rules["cam1-put"]["key_exprs"] == [K.plan("cam1"), K.state("cam1"), K.stats("cam1"), EXT.trace("cam1"),
                                              EXT.command("cam1"), EXT.health("agent-cam1"), K.token_done("cam1")]
    assert rules["command"]["key_exprs"] == [K.all_cmds, EXT.cut_cmd]
    allowed = {p["id"]: p["rules"] for p in acl["policies"]}
    assert "command" in allowed["operator"] and not any("command" in v for k, v in allowed.items() if k.startswith("cam"))
    assert "observer" not in allowed  # only what everyone has: subscribing and receiving
    assert json.loads(json.dumps(acl)) == acl


def test_acl_refuses_a_drone_named_like_a_role():
    import msgspec

    bad = msgspec.structs.replace(SHOT, drones=[msgspec.structs.replace(SHOT.drones[0], name="operator"), SHOT.drones[1]])
    with pytest.raises(ValueError, match="operator"):
        acl_for_shot(bad)


def test_certs_files_and_modes(certs):
    from cryptography import x509

    for name in identities(SHOT):
        assert stat.S_IMODE(os.stat(certs / f"{name}.key").st_mode) == 0o600
        cert = x509.load_pem_x509_certificate((certs / f"{name}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == name
    san = x509.load_pem_x509_certificate((certs / "router.pem").read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]


def test_secure_flags_are_checked(certs, tmp_path):
    with pytest.raises(ValueError, match="--identity NAME is required"):
        zenoh_config(secure=certs)
    with pytest.raises(ValueError, match="no nobody.pem"):
        zenoh_config(secure=certs, identity="nobody")
    with pytest.raises(ValueError, match="must be tls/"):
        zenoh_config(connect=["tcp/127.0.0.1:7447"], secure=certs, identity="cam1")
    with pytest.raises(ValueError, match="only with --secure"):
        zenoh_config(identity="cam1")
    with pytest.raises(ValueError, match="past the router's access control"):
        zenoh_config(mode="peer", secure=certs, identity="cam1")
    with pytest.raises(ValueError, match="no such directory"):
        zenoh_config(secure=tmp_path / "missing", identity="cam1")
    args = argparse.Namespace(mode=None, connect=None, listen=None, config=None, secure=str(certs), identity=None,
                              default_identity="observer")
    cfg = config_from_flags(args)
    assert json.loads(cfg.get_json("connect/endpoints")) == [SECURE_ENDPOINT]
    assert json.loads(cfg.get_json("transport/link/tls/connect_certificate")).endswith("observer.pem")
    assert json.loads(cfg.get_json("transport/link/protocols")) == ["tls"]


# --------------------------------------------------------------------------- real sessions
def test_a_drone_publishes_only_its_own_plan_and_token(studio):
    _, client = studio
    obs = client("observer")
    plans = collect(obs, K.all_plans)
    alive: list[tuple[str, bool]] = []
    obs.liveliness().declare_subscriber(K.all_agents, lambda s: alive.append((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
                                        history=True)
    cam1, cam2 = client("cam1"), client("cam2")
    time.sleep(0.2)
    cam2.put(K.plan("cam1"), b"forged by cam2")        # denied: another drone's plan
    cam2.put(K.token, b"forged token")                 # denied: only the coordinator
    forged = cam2.liveliness().declare_token(K.agent("cam1"))   # denied: another drone's token
    cam1.put(K.plan("cam1"), b"cam1's own")                     # allowed
    # the positive controls: allowed messages from the forger itself, on the same path after the forged ones (a
    # session's messages arrive in order: a forged one let through would be here before its control)
    cam2.put(K.plan("cam2"), b"cam2's own")
    own = cam2.liveliness().declare_token(K.agent("cam2"))
    wait_until(lambda: len(plans) >= 2 and alive, WAIT, "the legitimate plans and token")
    assert sorted(plans) == [(K.plan("cam1"), b"cam1's own"), (K.plan("cam2"), b"cam2's own")]
    assert alive == [(K.agent("cam2"), True)]
    del forged, own


def test_a_drone_hands_back_only_its_own_turn(studio):
    """Each holder's hand-back has its own key: a drone's identity cannot end another drone's turn, nor say the
    scene is ready (the router drops both); its own hand-back goes through, after the forged ones."""
    _, client = studio
    obs = client("observer")
    done = collect(obs, K.all_token_done)
    cam2 = client("cam2")
    time.sleep(0.2)
    cam2.put(K.token_done("cam1"), b"cam1 is done, says cam2")   # denied: another drone's turn
    cam2.put(K.token_done("scene"), b"the scene is ready, says cam2")   # denied: the scene's
    cam2.put(K.token_done("cam2"), b"cam2 is done")   # the positive control, on the same path after the forged ones
    wait_until(lambda: done, WAIT, "cam2's own hand-back")
    assert done == [(K.token_done("cam2"), b"cam2 is done")]


def test_only_the_coordinator_ticks_and_only_the_scene_sends_motion_capture(studio):
    _, client = studio
    cam1 = client("cam1")
    got = collect(cam1, K.everything)
    coord, scene, operator = client("coordinator"), client("scene"), client("operator")
    time.sleep(0.2)
    for who in (scene, operator):
        who.put(K.tick, b"forged tick")
    operator.put(K.mocap("alice"), b"forged fix")
    coord.put(K.mocap("alice"), b"forged fix")
    coord.put(K.tick, b"tick")            # the coordinator's positive control, after its forged fix
    scene.put(K.mocap("alice"), b"fix")   # the scene's, after its forged tick
    wait_until(lambda: len(got) >= 2, WAIT, "the tick and the fix")
    time.sleep(0.3)   # the operator may put nothing at all (it only queries commands): for it a wait is all there is
    assert sorted(got) == sorted([(K.tick, b"tick"), (K.mocap("alice"), b"fix")])


def test_only_the_scene_cuts_and_a_tool_on_every_key_hears_the_cut(studio):
    """The live cut is wanted only by tools that subscribe to ``skyrail/**`` (the recorder, the studio): the router
    announces such subscriptions to the publishers, or a declared publisher would never send the cut at all. A drone
    cannot forge a cut; the scene's own goes through, after it on the same path."""
    _, client = studio
    obs = client("observer")
    got = collect(obs, f"{ROOT}/**")
    cam1, scene = client("cam1"), client("scene")
    forged = cam1.declare_publisher(EXT.cut)
    cut = scene.declare_publisher(EXT.cut)
    time.sleep(0.3)
    forged.put(b"forged cut")
    cam1.put(K.plan("cam1"), b"cam1's control")
    cut.put(b"the cut")
    wait_until(lambda: len(got) >= 2, WAIT, "the cut and cam1's control")
    assert sorted(got) == sorted([(EXT.cut, b"the cut"), (K.plan("cam1"), b"cam1's control")])


def test_the_observer_cannot_command_a_drone_and_the_operator_can(studio):
    _, client = studio
    cam1 = client("cam1")
    served: list[str] = []

    def on_query(q):
        served.append(str(q.key_expr))
        q.reply(str(q.key_expr), b"applied")

    cam1.declare_queryable(K.cmds("cam1"), on_query)
    impostor = client("cam2")
    impostor.declare_queryable(K.cmds("cam1"), lambda q: q.reply(str(q.key_expr), b"impostor"))  # denied: not its commands
    time.sleep(0.2)
    observer, operator, cam2 = client("observer"), client("operator"), client("cam2")
    assert request(observer, K.cmd("cam1", "land"), b"land", timeout=1.0) == []
    assert request(cam2, K.cmd("cam1", "land"), b"land", timeout=1.0) == []  # a drone does not command another
    assert served == []  # the denied queries never reached the drone
    replies = request(operator, K.cmd("cam1", "land"), b"land", timeout=2.0)
    assert [(r.key, r.payload, r.ok) for r in replies] == [(K.cmd("cam1", "land"), b"applied", True)]


def test_a_client_without_the_studios_certificate_cannot_join(studio, certs):
    ep, client = studio
    port = ep.rsplit(":", 1)[1]
    client("observer")  # the router is up and takes a good client
    with pytest.raises(SessionError):  # TLS, trusting the CA, but presenting no certificate
        open_session(_no_client_cert(ep, certs))
    with pytest.raises(SessionError):  # a certificate from another CA
        client("cam1", secure=certs / "other")
    with pytest.raises(SessionError):  # plain TCP to the TLS port
        open_session(zenoh_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))


def _no_client_cert(ep: str, certs: Path):
    cfg = zenoh_config(mode="client", connect=[ep])
    cfg.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(certs / "ca.pem")}))
    return cfg


def test_a_revoked_identity_and_a_stranger_of_the_same_ca_get_nothing(certs):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    from studio.ops.certs import _key_pem, issue

    ca_key = serialization.load_pem_private_key((certs / "ca.key").read_bytes(), password=None)
    ca_cert = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    key, cert = issue(ca_key, ca_cert, "stranger", ["stranger"])
    (certs / "stranger.key").write_bytes(_key_pem(key))
    (certs / "stranger.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    ep = f"tls/localhost:{free_port()}"
    rs = open_session(zenoh_config(mode="router", listen=[ep], secure=certs, identity="router",
                                   access_control=acl_for_shot(SHOT, revoked=["cam2"])))
    sessions = [open_session(zenoh_config(mode="client", connect=[ep], secure=certs, identity=n))
                for n in ("observer", "stranger", "cam1", "cam2", "stranger")]
    try:
        obs, stranger, cam1, cam2, stranger2 = sessions
        seen, peeked = collect(obs, K.everything), collect(stranger, K.everything)
        time.sleep(0.2)
        cam2.put(K.plan("cam2"), b"revoked")
        stranger2.put(K.plan("cam1"), b"stranger")
        cam1.put(K.plan("cam1"), b"own")
        wait_until(lambda: seen, WAIT, "cam1's plan")
        time.sleep(0.3)
        assert seen == [(K.plan("cam1"), b"own")] and peeked == []
    finally:
        for s in sessions:
            s.close()
        rs.close()
    with pytest.raises(ValueError, match="not one of"):
        acl_for_shot(SHOT, revoked=["cam9"])


def test_router_command_enforces_the_shots_acl(certs, capsys):
    ep = f"tls/127.0.0.1:{free_port()}"
    args = argparse.Namespace(connect=None, listen=[ep], config=None, secure=str(certs), identity=None,
                              default_identity="router", shot="demo", revoke=[])
    stop = threading.Event()
    t = threading.Thread(target=lambda: router.run(args, stop=stop))
    t.start()
    try:
        wait_until(lambda: "listening" in capsys.readouterr().out or None, WAIT, "the router's start line")
        cfg = zenoh_config(mode="client", connect=[ep], secure=certs, identity="cam1")
        cam1 = open_session(cfg)
        obs = open_session(zenoh_config(mode="client", connect=[ep], secure=certs, identity="observer"))
        got = collect(obs, K.all_plans)
        time.sleep(0.2)
        cam1.put(K.plan("cam2"), b"forged")
        cam1.put(K.plan("cam1"), b"own")   # the positive control: after the forged plan, from the same session
        wait_until(lambda: got, WAIT, "cam1's own plan through a router on 127.0.0.1")
        assert got == [(K.plan("cam1"), b"own")]
        cam1.close()
        obs.close()
    finally:
        stop.set()
        t.join(10)
    bad = argparse.Namespace(connect=None, listen=[ep], config=None, secure=str(certs), identity=None,
                             default_identity="router", shot=None, revoke=[])
    assert router.run(bad) == 2
    assert "--shot SHOT is required" in capsys.readouterr().err


def test_set_monitor_and_record_work_over_the_secured_studio(studio, certs, tmp_path, capsys):
    from protocol.messages import CmdReply, encode
    from studio.cli import build_parser
    from studio.recording.record import record

    ep, client = studio
    cam1 = client("cam1")
    cam1.declare_queryable(K.cmds("cam1"), lambda q: q.reply(str(q.key_expr), encode(
        CmdReply(request_id="r", drone="cam1", applied=True))))
    token = cam1.liveliness().declare_token(K.agent("cam1"))
    flags = ["--connect", ep, "--secure", str(certs)]

    def skyrail(*argv: str) -> int:
        args = build_parser().parse_args(list(argv))
        return int(args.func(args) or 0)

    assert skyrail("set", "land", "--drone", "cam1", "--shot", "demo", *flags) == 0  # the operator's identity by default
    assert "applied by cam1" in capsys.readouterr().out
    assert skyrail("set", "land", "--drone", "cam1", "--shot", "demo", "--timeout", "0.5", *flags, "--identity", "observer") == 2
    assert "nobody answered" in capsys.readouterr().err
    assert skyrail("set", "land", "--drone", "cam1", *flags) == 2
    assert "--shot SHOT is required" in capsys.readouterr().err

    assert skyrail("monitor", "--once", "--json", "--wait", "0.5", "--shot", "demo", *flags) == 0  # as the observer
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["alive"] == ["cam1"]

    stop = threading.Event()
    cfg = zenoh_config(mode="client", connect=[ep], secure=certs, identity="observer")
    out: list = []
    ready = threading.Event()
    recorders: list = []
    t = threading.Thread(target=lambda: out.append(record(cfg, tmp_path / "r.mcap", stop_event=stop,
                                                          on_ready=lambda r: (recorders.append(r), ready.set()))))
    t.start()
    assert ready.wait(WAIT)
    rec = recorders[0]

    def plans_written() -> int:    # samples written that are not the liveliness of cam1's token
        return rec.written - rec.liveliness_events

    # the recorder's subscriptions are declared, but the router may take a moment to route to them: cam1's own plan
    # until one is written, then the forged one, then cam1's own again (the positive control on the same path)
    deadline = time.monotonic() + WAIT
    while plans_written() < 1 and time.monotonic() < deadline:
        cam1.put(K.plan("cam1"), b"own")
        time.sleep(0.1)
    time.sleep(0.3)                 # the last of them may still be on its way
    before = plans_written()
    assert before >= 1
    client("cam2").put(K.plan("cam1"), b"forged")
    cam1.put(K.plan("cam1"), b"own, after the forged one")
    wait_until(lambda: plans_written() >= before + 1, WAIT, "cam1's own plan after the forged one")
    time.sleep(0.3)                 # room for the forged one to arrive, were it let through
    stop.set()
    t.join(WAIT)
    summary = out[0]
    assert summary.counts.get(K.plan("cam1")) == before + 1 and summary.liveliness_events == 1
    del token


@pytest.mark.slow
def test_demo_secure_flies_a_short_shot_with_every_process_on_its_own_identity(tmp_path):
    import subprocess
    import sys

    from test_distributed_support import short_shot, write_shot

    shot = short_shot(1.0)  # 20 ticks; the scene's rail and framing commands at 0.5 s go through the ACL too
    path = write_shot(tmp_path / "shot.toml", shot)
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "studio.cli", "demo", str(path), "--out", str(out), "--secure"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "mutual TLS and the shot's access control" in r.stdout and "router on tls/localhost:" in r.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ticks"] == 20 and metrics["timing"]["missed_deadlines"] == 0
    assert (out / "shot.mcap").stat().st_size > 0
    assert stat.S_IMODE(os.stat(out / "certs" / "cam1.key").st_mode) == 0o600
    logs = out / "logs"
    assert "access control for shot" in (logs / "router.log").read_text()
    for name in ("scene", "coordinator", "agent-cam1", "agent-cam2"):  # each on its command's own identity
        assert f"--secure {(out / 'certs').resolve()}" in (logs / f"{name}.log").read_text().splitlines()[0], name
    assert "applied rail command" in (logs / "agent-cam1.log").read_text()


def test_skyrail_certs_command(tmp_path, capsys):
    import subprocess
    import sys

    from studio.cli import build_parser

    out = tmp_path / "c"
    r = subprocess.run([sys.executable, "-m", "studio.cli", "certs", str(out), "--shot", "demo", "--host", "studio.lan"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "7 identities" in r.stdout and sorted(p.name for p in out.glob("*.pem")) == sorted(
        f"{n}.pem" for n in ["ca", *identities(SHOT)])
    before = (out / "cam1.pem").read_bytes(), (out / "cam2.pem").read_bytes(), (out / "ca.pem").read_bytes()

    def certs(*argv: str) -> int:
        args = build_parser().parse_args(["certs", str(out), "--shot", "demo", *argv])
        return args.func(args)

    assert certs() == 2 and "--force" in capsys.readouterr().err  # never replaces a studio's files silently
    assert certs("--identity", "cam1") == 0 and "reissued 1 identity" in capsys.readouterr().out
    after = (out / "cam1.pem").read_bytes(), (out / "cam2.pem").read_bytes(), (out / "ca.pem").read_bytes()
    assert after[0] != before[0] and after[1:] == before[1:]  # rotation of one key, same CA
    assert certs("--identity", "cam9") == 2 and "not an identity" in capsys.readouterr().err
