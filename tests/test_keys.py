"""Tests of the key expressions (protocol/keys.py), checked against Zenoh's own key-expression rules."""

from __future__ import annotations

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import keys
from protocol.keys import KeyInfo, ShotKeys, check_name, name_of, parse, slug
from protocol.shot import builtin_shot, load_shot


@pytest.mark.parametrize("name, expected", [
    ("two actors, two cameras", "two-actors-two-cameras"),
    ("Demo", "demo"),
    ("  Fig. 7: four drones  ", "fig-7-four-drones"),
    ("Nägeli --- Été", "nageli-ete"),
    ("a/b*c$d?e#f", "a-b-c-d-e-f"),
    ("!!!", "unnamed"),
    ("", "unnamed"),
    ("x" * 100, "x" * 64),
])
def test_slug(name, expected):
    assert slug(name) == expected


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=120))
def test_slug_is_always_a_valid_key_chunk(name):
    s = slug(name)
    assert ShotKeys(s).shot == s
    zenoh.KeyExpr(ShotKeys(s).plan("cam1"))
    assert slug(s) == s  # idempotent


@pytest.mark.parametrize("bad, why", [
    ("", "empty"), ("a/b", "'/'"), ("cam*", "'\\*'"), ("$x", "'\\$'"), ("a?", "'\\?'"), ("a#", "'#'"),
    ("a b", "whitespace"), ("a\tb", "whitespace"), ("a\nb", "whitespace"), ("a\u00a0b", "whitespace"),
    ("a\x00b", "control"), ("@cam", "'@'"),
])
def test_check_name_rejects_with_a_clear_message(bad, why):
    with pytest.raises(ValueError, match=why) as info:
        check_name(bad, "drone name")
    assert str(info.value).startswith("drone name")
    assert "\n" not in str(info.value)


def test_check_name_rejects_non_strings():
    with pytest.raises(ValueError, match="must be a string"):
        check_name(3, "drone name")


@pytest.mark.parametrize("good", ["cam1", "CAM-2", "drone_3", "kamera.ä", "a@b", "x" * 200])
def test_check_name_accepts(good):
    assert check_name(good) == good


def test_keys_of_a_shot():
    k = ShotKeys.for_shot("two actors, two cameras")
    p = "skyrail/two-actors-two-cameras"
    assert k.prefix == p
    assert k.agent("cam1") == f"{p}/agents/cam1"
    assert k.plan("cam1") == f"{p}/plan/cam1"
    assert k.state("cam1") == f"{p}/state/cam1"
    assert k.stats("cam1") == f"{p}/stats/cam1"
    assert k.mocap("alice") == f"{p}/mocap/alice"
    assert k.token == f"{p}/token"
    assert k.token_done("cam1") == f"{p}/token_done/cam1" and k.all_token_done == f"{p}/token_done/*"
    assert k.token_traffic == f"{p}/token$*/**"
    assert k.tick == f"{p}/tick"
    assert k.cmd("cam1", "rail") == f"{p}/cmd/cam1/rail"
    assert k.cmds("cam1") == f"{p}/cmd/cam1/*"
    assert (k.all_agents, k.all_plans, k.all_states, k.all_stats, k.all_mocap, k.all_cmds) == (
        f"{p}/agents/*", f"{p}/plan/*", f"{p}/state/*", f"{p}/stats/*", f"{p}/mocap/*", f"{p}/cmd/*/*")
    assert k.everything == f"{p}/**"


def test_keys_for_a_loaded_shot():
    shot = load_shot(builtin_shot("demo"))
    assert ShotKeys.for_shot(shot).shot == slug(shot.name)


def test_wildcards_match_their_concrete_keys():
    k = ShotKeys.for_shot("demo")
    pairs = [(k.all_agents, k.agent("cam1")), (k.all_plans, k.plan("cam1")), (k.all_states, k.state("c")),
             (k.all_stats, k.stats("c")), (k.all_mocap, k.mocap("alice")), (k.all_cmds, k.cmd("c", "land")),
             (k.cmds("c"), k.cmd("c", "framing")), (k.everything, k.token), (ShotKeys.any().all_plans, k.plan("c"))]
    for wild, concrete in pairs:
        assert zenoh.KeyExpr(wild).includes(zenoh.KeyExpr(concrete)), (wild, concrete)
    assert not zenoh.KeyExpr(k.all_plans).intersects(zenoh.KeyExpr(k.state("c")))
    assert not zenoh.KeyExpr(k.cmds("c")).intersects(zenoh.KeyExpr(k.cmd("d", "rail")))
    assert not zenoh.KeyExpr(ShotKeys.for_shot("other").everything).intersects(zenoh.KeyExpr(k.token))


def test_names_are_validated_when_building():
    k = ShotKeys.for_shot("demo")
    with pytest.raises(ValueError, match="drone name 'a b'"):
        k.plan("a b")
    with pytest.raises(ValueError, match="subject name"):
        k.mocap("*")
    with pytest.raises(ValueError, match="not one of framing, rail, land"):
        k.cmd("cam1", "takeoff")
    with pytest.raises(ValueError, match="not a slug"):
        ShotKeys("Two Actors")


def test_parse():
    k = ShotKeys.for_shot("demo")
    assert parse(k.plan("cam1")) == KeyInfo("demo", "plan", "cam1")
    assert parse(zenoh.KeyExpr(k.agent("cam2"))) == KeyInfo("demo", "agents", "cam2")
    assert parse(k.token_done("cam1")) == KeyInfo("demo", "token_done", "cam1")
    assert parse(k.cmd("cam1", "land")) == KeyInfo("demo", "cmd", "cam1", "land")
    assert name_of(k.plan("cam1"), "plan") == "cam1"
    assert name_of(k.mocap("alice"), "mocap") == "alice"
    with pytest.raises(ValueError, match="not a state/<name> key"):
        name_of(k.plan("cam1"), "state")


@pytest.mark.parametrize("bad", [
    "other/demo/plan/cam1", "skyrail", "skyrail/demo", "skyrail/demo/plan", "skyrail/demo/plan/a/b",
    "skyrail/demo/token/x", "skyrail/demo/cmd/cam1", "skyrail/demo/cmd/cam1/fly", "skyrail/demo/bogus/x",
    "skyrail/Demo/plan/cam1", "skyrail/demo/plan/*",
])
def test_parse_rejects(bad):
    with pytest.raises(ValueError):
        parse(bad)


names = st.text(min_size=1, max_size=30).filter(lambda s: _valid(s))


def _valid(s: str) -> bool:
    try:
        check_name(s)
    except ValueError:
        return False
    return True


@settings(max_examples=300, deadline=None)
@given(names, st.sampled_from(keys.COMMAND_VERBS))
def test_every_accepted_name_makes_a_zenoh_key_that_parses_back(name, verb):
    k = ShotKeys.for_shot("demo")
    for family, key, wild in [("plan", k.plan(name), k.all_plans), ("state", k.state(name), k.all_states),
                              ("stats", k.stats(name), k.all_stats), ("agents", k.agent(name), k.all_agents),
                              ("mocap", k.mocap(name), k.all_mocap)]:
        ke = zenoh.KeyExpr(key)  # raises if Zenoh disagrees with check_name
        assert str(ke) == key
        assert zenoh.KeyExpr(wild).includes(ke)
        assert parse(key) == KeyInfo("demo", family, name)
    assert parse(zenoh.KeyExpr(k.cmd(name, verb))) == KeyInfo("demo", "cmd", name, verb)
