"""``skyrail pilot``: the operator's pre-flight tool for one drone; steps run in command-line order, each confirmed by the drone.

Exit status: 0 when every step was confirmed, 2 for bad input (a bad ``--link`` URI, a bad
shot, or a shot the drone's own limits would clip), 1 when the link fails or the drone does not
confirm a step in time. A step that fails while the drone is in the air is followed by a landing.

``--shot SHOT --drone NAME``: before any step, the shot's flight volume is checked against the
drone's MaxAltitude and (with NoFlyOverMaxDistance on) MaxDistance, seen from home = the drone's
start horizontally on the studio floor (z = 0): a shot the firmware would clip is refused and
nothing is sent to the drone (no takeoff).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from typing import Any

from bebop_bridge.geofence import refusal
from bebop_bridge.link import AIRBORNE_STATES, DroneLink, LinkError, LinkState, LinkUriError, open_link
from protocol.shot import ShotError, Vehicle, resolve_shot
from vehicle import model

__all__ = ["add_arguments", "run", "describe"]

_PROG = "skyrail pilot"
_HOVER_TICK_S = 0.05


class _Step(argparse.Action):
    """Appends ``(name, value)`` to ``namespace.steps``, keeping the command line's order."""

    def __init__(self, option_strings: Sequence[str], dest: str, nargs: Any = 0, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=nargs, **kwargs)
        self.takes_value = nargs != 0

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        steps = list(getattr(namespace, "steps", None) or [])
        steps.append((self.dest, values if self.takes_value else None))
        namespace.steps = steps


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"seconds must be >= 0, got {text!r}")
    return v


def _positive_seconds(text: str) -> float:
    v = _seconds(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"seconds must be > 0, got {text!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``skyrail pilot``."""
    parser.set_defaults(steps=[])
    parser.add_argument("--link", required=True, metavar="URI", help="fake://, bebop://HOST[:PORT] or bebop-emulator://")
    parser.add_argument("--takeoff", dest="takeoff", action=_Step, help="take off and wait until hovering")
    parser.add_argument("--hover", dest="hover", action=_Step, nargs=None, type=_seconds, metavar="SECONDS",
                        help="hold position for SECONDS (the drone must be in the air)")
    parser.add_argument("--land", dest="land", action=_Step, help="land and wait until landed")
    parser.add_argument("--emergency", dest="emergency", action=_Step, help="cut the motors now")
    parser.add_argument("--status", dest="status", action=_Step, help="print the drone's state and settings")
    parser.add_argument("--timeout", type=_positive_seconds, default=10.0, metavar="SECONDS",
                        help="how long each step waits for the drone's confirmation (default 10)")
    parser.add_argument("--connect-timeout", type=_positive_seconds, default=5.0, metavar="SECONDS",
                        help="how long to wait for the connection and the drone's settings (default 5)")
    parser.add_argument("--shot", default=None, help="refuse to fly if this shot's flight volume leaves the drone's "
                                                     "MaxAltitude/MaxDistance (with --drone)")
    parser.add_argument("--drone", default=None, help="with --shot: which of its drones this is (its start is home)")


def _shot_check(args: argparse.Namespace) -> tuple[Any, tuple[float, float, float]] | None:
    """The shot's flight volume and the drone's home for ``--shot``/``--drone``, or None; ValueError for bad flags."""
    shot_arg, drone = getattr(args, "shot", None), getattr(args, "drone", None)
    if shot_arg is None and drone is None:
        return None
    if shot_arg is None or drone is None:
        raise ValueError("--shot and --drone go together")
    try:
        shot = resolve_shot(shot_arg)
        start = shot.drone(drone).start
    except ShotError as exc:
        raise ValueError(str(exc)) from None
    except KeyError:
        raise ValueError(f"--drone: the shot has no drone {drone!r}") from None
    return shot.flight_volume(), (float(start[0]), float(start[1]), 0.0)


def describe(s: LinkState) -> str:
    """One line: flying state, battery, link, position, yaw, camera and the piloting settings."""
    battery = f"{s.battery_percent}%" if s.battery_percent is not None else "unknown"
    p = s.x[model.PX:model.PZ + 1]
    parts = [
        s.flying_state,
        f"battery {battery}",
        f"link {'ok' if s.link_ok else 'LOST'}",
        f"position ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m",
        f"yaw {math.degrees(s.x[model.YAW]):.1f} deg",
        f"camera tilt {math.degrees(s.x[model.TILT]):.1f} pan {math.degrees(s.x[model.PAN]):.1f} deg",
    ]
    if s.alert != "none":
        parts.append(f"alert {s.alert}")
    units = {"max_tilt_deg": ("max tilt", "deg"), "max_vertical_speed_mps": ("max vertical speed", "m/s"),
             "max_rotation_speed_dps": ("max rotation speed", "deg/s")}
    for key, (label, unit) in units.items():
        if key in s.settings:
            cur, lo, hi = s.settings[key]
            parts.append(f"{label} {cur:.1f} {unit} [{lo:g}..{hi:g}]")
    return ", ".join(parts)


def _say(text: str) -> None:
    print(f"pilot: {text}", flush=True)


def _fail(text: str) -> int:
    print(f"{_PROG}: {text}", file=sys.stderr, flush=True)
    return 1


def _hover(link: DroneLink, seconds: float) -> None:
    s = link.state()
    if not s.airborne:
        raise LinkError(f"hover: the drone is {s.flying_state}, not in the air (take off first)")
    t_end = s.t + seconds
    while True:
        link.hover()
        s = link.state()
        if not s.link_ok:
            raise LinkError("hover: link lost")
        if not s.airborne:
            raise LinkError(f"hover: the drone left the air (flying state: {s.flying_state})")
        left = t_end - s.t
        if left <= 1e-9:
            return
        link.wait(min(_HOVER_TICK_S, left))


def _land_after_failure(link: DroneLink, timeout_s: float) -> None:
    s = link.state()
    if not s.link_ok or s.flying_state not in AIRBORNE_STATES | {"takingoff"}:
        return
    _say("landing after the failure")
    try:
        link.land(timeout_s)
        _say("landed")
    except LinkError as exc:
        print(f"{_PROG}: {exc}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Run the steps of ``skyrail pilot`` (see the module docstring for the exit status)."""
    steps = list(getattr(args, "steps", None) or []) or [("status", None)]
    try:
        check = _shot_check(args)
    except ValueError as exc:
        print(f"{_PROG}: {exc}", file=sys.stderr, flush=True)
        return 2
    try:
        link = open_link(args.link, Vehicle(), dt_s=0.05)
    except LinkUriError as exc:
        print(f"{_PROG}: --link: {exc}", file=sys.stderr, flush=True)
        return 2
    try:
        try:
            link.connect(args.connect_timeout)
        except LinkError as exc:
            return _fail(str(exc))
        _say(f"connected to {args.link}: {link.state().flying_state}")
        fence = getattr(link, "geofence", None)
        got = fence() if callable(fence) else None
        if check is not None and got is not None:
            f = got[0]
            _say(f"geofence: max altitude {f.max_altitude_m.current:.1f} m, max distance {f.max_distance_m.current:.1f} m "
                 f"({'enforced' if f.distance_enforced else 'not enforced'})")
        if check is not None and got is not None:
            why = refusal(got[0], check[0], check[1], args.link)
            if why is not None:
                print(f"{_PROG}: {why}", file=sys.stderr, flush=True)
                return 2
        for name, value in steps:
            t0 = link.state().t
            try:
                if name == "takeoff":
                    link.takeoff(args.timeout)
                    s = link.state()
                    _say(f"takeoff: {s.flying_state} at z={s.position[2]:.2f} m after {s.t - t0:.1f} s")
                elif name == "hover":
                    _hover(link, value)
                    s = link.state()
                    _say(f"hover {value:g} s: {s.flying_state} at z={s.position[2]:.2f} m")
                elif name == "land":
                    link.land(args.timeout)
                    _say(f"land: landed after {link.state().t - t0:.1f} s")
                elif name == "emergency":
                    link.emergency(args.timeout)
                    _say(f"emergency: motors cut ({link.state().flying_state})")
                elif name == "status":
                    s = link.state()
                    _say(f"status: {describe(s)}")
                    if not s.link_ok:
                        raise LinkError("status: link lost")
                else:  # pragma: no cover - add_arguments defines every step
                    raise AssertionError(name)
            except LinkError as exc:
                code = _fail(str(exc))
                _land_after_failure(link, args.timeout)
                return code
        return 0
    except KeyboardInterrupt:
        print(f"{_PROG}: interrupted", file=sys.stderr, flush=True)
        _land_after_failure(link, args.timeout)
        return 130
    finally:
        link.close()
