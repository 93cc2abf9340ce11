"""``skyrail set framing|rail|land``: the operator's live edits (paper Algorithm 1), as queries to a drone's agent.

Each edit is one Zenoh query on ``skyrail/<shot>/cmd/<drone>/<verb>`` carrying a
``FramingCmd``, ``RailCmd`` or ``LandCmd``; the agent validates it, applies it between two
planning turns and answers a ``CmdReply``. Without ``--shot`` the query goes to every shot
(``skyrail/*/...``), which reaches the one agent of that drone name on the router.

Output: one line. Applied: on stdout, exit 0. Refused (the agent's reason) or nobody answered:
on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import uuid
from typing import Any, NamedTuple

from protocol.keys import ShotKeys, check_name
from protocol.messages import CmdReply, FramingCmd, LandCmd, RailCmd, decode, encode
from protocol.runtime import CutCmd, CutStatus, ExtKeys, decode_ext, encode_ext
from protocol.shot import ShotError, resolve_shot
from protocol.zenoh_glue import SessionError, add_zenoh_arguments, open_session, request

__all__ = ["Outcome", "add_arguments", "build_command", "parse_points", "run", "send_command", "shot_keys"]

EXIT_REFUSED = 2
TIMEOUT_S = 2.0
LAND_TIMEOUT_S = 30.0
"""``set land`` is answered once the drone confirmed its landing (a Bebop descends at about 0.5 m/s)."""


class SetError(ValueError):
    """A bad flag of ``skyrail set`` (one line, exit 2)."""


def parse_points(text: str) -> list[tuple[float, float, float]]:
    """``"x,y,z x,y,z ..."`` -> points; SetError naming the bad point. NaN parses (the agent refuses it)."""
    points = []
    for k, chunk in enumerate(text.replace(";", " ").split()):
        parts = chunk.split(",")
        try:
            values = tuple(float(v) for v in parts)
        except ValueError:
            raise SetError(f"--points: point {k} {chunk!r} is not three numbers x,y,z") from None
        if len(values) != 3:
            raise SetError(f"--points: point {k} {chunk!r} has {len(values)} numbers, expected x,y,z")
        points.append(values)
    if not points:
        raise SetError("--points: expected points like \"x,y,z x,y,z\"")
    return points


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="verb", required=True, metavar="framing|rail|land")

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--drone", required=True, help="the drone whose agent applies the edit")
        p.add_argument("--shot", default=None, help="shot file, shipped shot name or shot name (default: any shot)")
        p.add_argument("--timeout", type=float, default=None, metavar="S",
                       help="how long to wait for the agent's answer (default 2 s; land: 30 s, it answers once landed)")
        add_zenoh_arguments(p, identity="operator")

    f = sub.add_parser("framing", help="change a framing goal: where a subject sits on screen, how far away")
    f.add_argument("--subject", required=True)
    f.add_argument("--screen", type=float, nargs=2, metavar=("X", "Y"), default=None,
                   help="desired image position, fractions of width and height")
    f.add_argument("--distance", type=float, default=None, metavar="M", help="desired distance, m")
    f.add_argument("--weight", type=float, default=None, metavar="W", help="weight of this goal (0 switches it off)")
    common(f)
    r = sub.add_parser("rail", help="replace the drone's rail")
    r.add_argument("--points", required=True, help='"x,y,z x,y,z ..." in m (at least 2; 3 for a closed rail)')
    r.add_argument("--closed", action="store_true", help="the rail is a loop (an orbit), flown lap after lap")
    common(r)
    land = sub.add_parser("land", help="land the drone")
    common(land)


def build_command(args: argparse.Namespace, request_id: str):
    if args.verb == "framing":
        return FramingCmd(drone=args.drone, subject=args.subject, screen=None if args.screen is None else tuple(args.screen),
                          distance=args.distance, weight=args.weight, request_id=request_id)
    if args.verb == "rail":
        return RailCmd(drone=args.drone, points=parse_points(args.points), request_id=request_id,
                       closed=bool(getattr(args, "closed", False)))
    return LandCmd(drone=args.drone, request_id=request_id, now=True)


def shot_keys(arg: str | None) -> ShotKeys:
    """The keys of the shot a ``--shot`` flag names (a file, a shipped shot or a shot's name), or of any shot."""
    if arg is None:
        return ShotKeys.any()
    try:
        return ShotKeys.for_shot(resolve_shot(arg))
    except ShotError:
        return ShotKeys.for_shot(arg)  # a shot's name rather than its file


def run(args: argparse.Namespace, out=None, err=None) -> int:
    """Send the edit and print one line; 0 if applied, 2 if refused, nobody answered or a flag is bad."""
    out = out or sys.stdout
    err = err or sys.stderr
    prog = f"skyrail set {args.verb}"
    try:
        check_name(args.drone, "--drone")
        if args.timeout is None:
            args.timeout = LAND_TIMEOUT_S if args.verb == "land" else TIMEOUT_S
        if not (math.isfinite(args.timeout) and args.timeout > 0):
            raise SetError(f"--timeout: must be a positive number of seconds, got {args.timeout}")
        if getattr(args, "secure", None) is not None and args.shot is None:
            raise SetError("--secure: --shot SHOT is required (the studio's access control names the shot's command keys)")
        cmd = build_command(args, f"set-{uuid.uuid4().hex[:12]}")
        keys = shot_keys(args.shot)
        session = open_session(args)
    except (SetError, ValueError) as exc:
        print(f"{prog}: {exc}", file=err)
        return EXIT_REFUSED
    except SessionError as exc:
        print(f"{prog}: nobody answered: {exc}", file=err)
        return EXIT_REFUSED
    try:
        outcome = send_command(session, keys, cmd, args.verb, timeout=args.timeout)
    finally:
        session.close()
    if not outcome.applied:
        print(f"{prog}: {outcome.line}", file=err)
        return EXIT_REFUSED
    print(f"{prog}: {outcome.line}", file=out)
    return 0


class Outcome(NamedTuple):
    """What became of one operator command: applied or not, and the one line that says so (the agent's reason if refused)."""

    applied: bool
    line: str


def send_command(session, keys: ShotKeys, cmd, verb: str, *, timeout: float) -> Outcome:
    """Send one FramingCmd, RailCmd or LandCmd to its drone's agent as a query and wait for its ``CmdReply``.

    The one path of every operator edit (``skyrail set`` and ``skyrail director``): refused when
    any answering agent refused (its reasons), "nobody answered" when no agent replied in `timeout` s.
    """
    drone = cmd.drone
    key = keys.cmd(drone, verb)
    replies = request(session, key, encode(cmd), timeout=timeout)
    answers = [a for a in (decode(r.payload, CmdReply, key=str(r.key)) for r in replies if r.ok) if a is not None]
    errors = [r.payload.decode(errors="replace") for r in replies if not r.ok]
    if not answers:
        why = f" (error replies: {'; '.join(errors)})" if errors else ""
        return Outcome(False, f"nobody answered: no agent of drone {drone!r} replied within {timeout:g} s on {key}"
                              f"{why}; is it running and connected to the same router?")
    refused = [a for a in answers if not a.applied]
    if refused:
        return Outcome(False, f"refused by {drone}: {'; '.join(a.reason for a in refused)}")
    what = {"framing": f"the framing of {getattr(cmd, 'subject', '')}", "land": "landed (the drone confirmed it)",
            "rail": f"the new {'closed ' if getattr(cmd, 'closed', False) else ''}rail "
                    f"({len(getattr(cmd, 'points', []))} points)"}[verb]
    return Outcome(True, f"applied by {drone}: {what}")


def send_cut(session, keys: ShotKeys, action: str, camera: str = "", *, timeout: float) -> tuple[bool, str, Any]:
    """The director's word to the live cut (``take`` a camera, ``release`` to the automatic cut, ``status``), a
    query on ``cut_cmd`` answered by the scene: (applied, one line, the ``CutStatus`` or None)."""
    key = ExtKeys(keys).cut_cmd
    replies = request(session, key, encode_ext(CutCmd(action=action, camera=camera)), timeout=timeout)
    answers = [a for a in (decode_ext(r.payload, CutStatus, key=str(r.key)) for r in replies if r.ok) if a is not None]
    if not answers:
        return False, f"nobody answered on {key} within {timeout:g} s: is the scene running (it makes the live cut)?", None
    st = answers[0]
    if not st.applied:
        return False, f"the cut refused: {st.reason}", st
    what = {"take": f"{camera} taken: it stays on air until handed back", "release": "handed back to the automatic cut",
            "status": f"on air: {st.on_air or '-'}"}.get(action, action)
    return True, what, st
