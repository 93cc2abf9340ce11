"""The secured studio's identities and the router's access-control list for one shot, derived from the shot's keys.

Every process of a secured studio holds a certificate whose common name is its *identity*:
``router``, ``coordinator``, ``scene``, ``operator``, ``observer`` and one per drone of the shot
(the drone's name). The router (``skyrail router --secure DIR --shot SHOT``) checks, by that
common name, every message a client sends it (Zenoh's ``access_control``, ingress, default deny):

============  ======================================================================================
identity      may send (besides subscribing to the shot: every identity may subscribe, watch tokens)
============  ======================================================================================
drone ``D``   put ``plan/D``, ``state/D``, ``stats/D``, ``trace/D``, ``command/D``, ``health/agent-D``
              and ``token_done/D``; serve (and reply on) ``cmd/D/*``; the token ``agents/D``; query
              ``state/D`` (its start state, from the scene)
coordinator   put ``tick``, ``token``, ``round``, ``health/coordinator``; the token ``alive/coordinator``
scene         put ``mocap/<subject>`` (the shot's subjects), ``token_done/scene`` (its "ready"),
              ``health/scene``, ``cut`` (the live cut); serve ``state/*`` and ``cut_cmd``; query
              ``cmd/*/*`` (the shot's scripted events) and ``cut_cmd``; the token ``alive/scene``
operator      query ``cmd/*/*`` (``skyrail set``) and ``cut_cmd`` (the director's take and hand-back)
observer      nothing (monitor, record, view)
============  ======================================================================================

What the router sends on to a client (egress) is allowed on the shot's keys for every identity:
what reached the router had passed its ingress check; so are the declarations of subscriptions
on ``skyrail/**`` (a publisher sends only to keys someone is known to want: without them a key
that only such tools subscribe to, as the recorder and the studio take the live cut, would never
leave its publisher). Subscribing and watching tokens is allowed
on ``skyrail/**`` (tools that name no shot subscribe to ``skyrail/**``; Zenoh checks a
liveliness subscription's key as declared, so the shot's prefix alone would refuse it), while
nothing may be sent outside ``skyrail/<shot>/**``, so nothing else can arrive. A command query
must name the shot (``skyrail set --shot SHOT``): one on ``skyrail/*/cmd/...`` is refused.
``router`` itself is not a client identity.

Each holder hands the token back on its own key (``token_done/D``, the scene's "ready" on
``token_done/scene``), so the router lets a drone's identity end only its own turn; the coordinator
drops a hand-back whose message names another holder than its key (``misaddressed_done``).
The scene's own commands (the shot's events) are
queries on ``cmd/*/*`` like the operator's, so the scene may query commands too.
"""

from __future__ import annotations

from typing import Any

from protocol.keys import ROOT, ShotKeys, check_name
from protocol.runtime import SCENE, ExtKeys, agent_process

__all__ = ["ROLES", "ALL_MESSAGES", "READ_MESSAGES", "acl_for_shot", "identities"]

ROLES = ("router", "coordinator", "scene", "operator", "observer")
"""The identities of a secured studio besides one per drone."""

ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
"""Every message kind Zenoh 1.x's access control names."""

READ_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
"""Subscribing and watching liveliness tokens: what every identity may do on its shot."""


def _drones(shot: Any) -> list[str]:
    names = [check_name(d.name, "drone name") for d in shot.drones]
    clash = sorted(set(names) & set(ROLES))
    if clash:
        raise ValueError(f"drone name(s) {', '.join(clash)} clash with the studio's identities ({', '.join(ROLES)})")
    return names


def identities(shot: Any) -> list[str]:
    """Every identity of a secured studio flying `shot`: the roles, then the drones in the shot's order."""
    return [*ROLES, *_drones(shot)]


def _rule(rule_id: str, messages: tuple[str, ...] | list[str], key_exprs: list[str], flow: str = "ingress") -> dict[str, Any]:
    return {"id": rule_id, "messages": list(messages), "flows": [flow], "permission": "allow", "key_exprs": key_exprs}


def acl_for_shot(shot: Any, revoked: tuple[str, ...] | list[str] = ()) -> dict[str, Any]:
    """Zenoh's ``access_control`` config (a JSON-able dict) for the router of a secured studio flying `shot`.

    Default deny; one subject per identity (matched by certificate common name) and a policy
    naming the rules it is allowed (see the module docstring). `revoked` identities are left out:
    their certificates still pass TLS (Zenoh has no revocation list) but every message they send
    is denied, and nothing is sent to them. Raises ValueError if a drone's name is one of
    :data:`ROLES` or a revoked name is no identity of the shot.
    """
    keys = ShotKeys.for_shot(shot)
    ext = ExtKeys(keys)
    drones = _drones(shot)
    unknown = sorted(set(revoked) - set(identities(shot)))
    if unknown:
        raise ValueError(f"revoked identity {', '.join(unknown)} is not one of {', '.join(identities(shot))}")
    acl = _acl(keys, ext, shot, drones)
    if revoked:
        gone = {f"id-{name}" for name in revoked}
        acl["subjects"] = [s for s in acl["subjects"] if s["id"] not in gone]
        for p in acl["policies"]:
            p["subjects"] = [s for s in p["subjects"] if s not in gone]
        acl["policies"] = [p for p in acl["policies"] if p["subjects"]]
    return acl


def _acl(keys: ShotKeys, ext: ExtKeys, shot: Any, drones: list[str]) -> dict[str, Any]:
    subjects = [{"id": f"id-{name}", "cert_common_names": [name]} for name in ROLES[1:] + tuple(drones)]
    rules = [
        _rule("read", READ_MESSAGES, [f"{ROOT}/**"]),  # every shot: only this shot's keys can carry anything
        _rule("receive", ALL_MESSAGES, [keys.everything], flow="egress"),
        # a tool's subscription to ``skyrail/**`` announced to the publishers: without it a key that only such tools
        # subscribe to (the live cut, which the recorder and the studio take) is never sent to the router at all
        _rule("announce", READ_MESSAGES, [f"{ROOT}/**"], flow="egress"),
        _rule("coordinator-put", ("put",), [keys.tick, keys.token, ext.round, ext.health("coordinator")]),
        _rule("coordinator-token", ("liveliness_token",), [ext.coordinator_alive]),
        _rule("scene-put", ("put",), [*(keys.mocap(s.name) for s in shot.subjects), keys.token_done(SCENE), ext.health("scene"),
                                      ext.cut]),
        _rule("scene-serve", ("declare_queryable", "reply"), [keys.all_states, ext.cut_cmd]),
        _rule("scene-token", ("liveliness_token",), [ext.scene_alive]),
        _rule("command", ("query",), [keys.all_cmds, ext.cut_cmd]),
    ]
    everyone = [f"id-{name}" for name in ROLES[1:] + tuple(drones)]
    policies = [
        {"id": "everyone", "rules": ["read", "receive", "announce"], "subjects": everyone},
        {"id": "coordinator", "rules": ["coordinator-put", "coordinator-token"], "subjects": ["id-coordinator"]},
        {"id": "scene", "rules": ["scene-put", "scene-serve", "scene-token", "command"], "subjects": ["id-scene"]},
        {"id": "operator", "rules": ["command"], "subjects": ["id-operator"]},
    ]
    for d in drones:
        rules += [
            _rule(f"{d}-put", ("put",), [keys.plan(d), keys.state(d), keys.stats(d), ext.trace(d), ext.command(d),
                                         ext.health(agent_process(d)), keys.token_done(d)]),
            _rule(f"{d}-serve", ("declare_queryable", "reply"), [keys.cmds(d)]),
            _rule(f"{d}-token", ("liveliness_token",), [keys.agent(d)]),
            _rule(f"{d}-query", ("query",), [keys.state(d)]),
        ]
        policies.append({"id": d, "rules": [f"{d}-put", f"{d}-serve", f"{d}-token", f"{d}-query"], "subjects": [f"id-{d}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
