"""Shot files read into the schema's records: the TOML parsed, the checks across fields, one-line key-path errors.

The records (:class:`Shot`, :class:`Drone`, :class:`Vehicle`, ...) and their constants are
:mod:`protocol.shot_schema`'s, importable from here too, so that a shot's every name comes from this one module.
"""

from __future__ import annotations

import importlib.resources
import json
import math
import os
import pathlib
import re
import tomllib
from collections.abc import Sequence
from typing import Any

import msgspec

from protocol.keys import check_name
from protocol.shot_schema import (
    BOUNDS_MARGIN_M,
    MAX_RAIL_POINTS,
    Bounds,
    Camera,
    CutSettings,
    Drone,
    Event,
    Framing,
    FramingChange,
    Obstacle,
    Options,
    Shot,
    SolverSettings,
    Subject,
    Vehicle,
    Weights,
)

__all__ = [
    "BOUNDS_MARGIN_M",
    "MAX_RAIL_POINTS",
    "Bounds",
    "Camera",
    "CutSettings",
    "Drone",
    "Event",
    "Framing",
    "FramingChange",
    "Obstacle",
    "Options",
    "Shot",
    "ShotError",
    "SolverSettings",
    "Subject",
    "Vehicle",
    "Weights",
    "builtin_shot",
    "builtin_shot_names",
    "load_shot",
    "loads_shot",
    "rail_outside",
    "resolve_shot",
    "shot_from_dict",
    "validate",
]

# --------------------------------------------------------------------------- error
class ShotError(ValueError):
    """A shot file that cannot be used; ``str()`` is one line: ``source: key: problem``."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        super().__init__(f"{source}: {key}: {problem}" if key else f"{source}: {problem}")

    def __reduce__(self):  # picklable across processes despite the custom __init__
        return (type(self), (self.source, self.key, self.problem))


# --------------------------------------------------------------------------- errors from msgspec
_AT = re.compile(r"^(?P<msg>.*?) - at (?P<dictkey>`key` in )?`\$(?P<path>[^`]*)`$", re.S)
_FIELD = re.compile(r"^Object (?P<what>contains unknown|missing required) field `(?P<field>.*)`$", re.S)
_TOKEN = re.compile(r"\.([^.\[\]]+)|\[(\d+)\]")
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _join(path: str, field: str) -> str:
    field = field if _BARE.match(field) else json.dumps(field)
    return f"{path}.{field}" if path else field


def _lookup(data: Any, path: str) -> tuple[bool, Any]:
    """The raw value at a msgspec path like ``.drones[0].start[1]``, if it can be found."""
    for name, index in _TOKEN.findall(path):
        try:
            data = data[name] if name else data[int(index)]
        except (KeyError, IndexError, TypeError, ValueError):
            return False, None
    return True, data


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int) and len(str(abs(value))) > 20:
        return f"an integer of {len(str(abs(value)))} digits"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value) if len(value) <= 40 else json.dumps(value[:37] + "...")
    if isinstance(value, (list, tuple)):
        return f"{len(value)} items" if len(value) != 1 else "1 item"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


def _from_validation_error(exc: msgspec.ValidationError, data: Any, source: str) -> ShotError:
    text = str(exc)
    m = _AT.match(text)
    msg, path = (m["msg"], m["path"]) if m else (text, "")
    key = path.lstrip(".")
    f = _FIELD.match(msg)
    if m and m["dictkey"]:
        return ShotError(source, key, "keys must be strings")
    if f:
        problem = "unknown key" if f["what"] == "contains unknown" else "missing required key"
        return ShotError(source, _join(key, f["field"]), problem)
    problem = msg.replace("`", "")
    problem = problem[:1].lower() + problem[1:]
    found, value = _lookup(data, path)
    if found and isinstance(value, float) and not math.isfinite(value):
        problem = f"must be a finite number, got {_describe(value)}"
    elif found and ", got " not in problem and not problem.startswith("invalid enum value"):
        problem += f", got {_describe(value)}"
    return ShotError(source, key, problem)


# --------------------------------------------------------------------------- cross-field checks
def _finite(obj: Any, key: str, source: str) -> None:
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ShotError(source, key, f"must be a finite number, got {_describe(obj)}")
    elif isinstance(obj, msgspec.Struct):
        for name in obj.__struct_fields__:
            _finite(getattr(obj, name), _join(key, name), source)
    elif isinstance(obj, (list, tuple)):
        for i, item in enumerate(obj):
            _finite(item, f"{key}[{i}]", source)


def _names(names: list[str]) -> str:
    return ", ".join(names) if names else "none"


def _check_rail(rail: list[tuple[float, float, float]], key: str, source: str, closed: bool = False) -> None:
    length = sum(math.dist(a, b) for a, b in zip(rail, rail[1:]))
    if not length > 1e-6:
        raise ShotError(source, key, f"rail has zero length (all {len(rail)} points coincide)")
    if closed:
        distinct = [p for i, p in enumerate(rail) if all(math.dist(p, q) > 1e-9 for q in rail[:i])]
        if len(distinct) < 3:
            raise ShotError(source, key, f"a closed rail needs at least 3 distinct points, got {len(distinct)}")


def _check_framing(framing: list, subjects: list[str], key: str, source: str) -> None:
    seen: set[str] = set()
    for j, f in enumerate(framing):
        k = f"{key}[{j}].subject"
        if f.subject not in subjects:
            raise ShotError(source, k, f"unknown subject {f.subject!r} (known: {_names(subjects)})")
        if f.subject in seen:
            raise ShotError(source, k, f"subject {f.subject!r} is framed twice by the same drone")
        seen.add(f.subject)


def _check_key_name(name: str, key: str, source: str) -> None:
    """Drone and subject names become Zenoh key chunks (``skyrail/<shot>/plan/<drone>``)."""
    try:
        check_name(name, "name")
    except ValueError as exc:
        raise ShotError(source, key, str(exc)) from None


def validate(shot: Shot, source: str = "<string>") -> Shot:
    """Cross-field checks msgspec cannot express; raises ShotError with the key path, returns `shot`."""
    _finite(shot, "", source)

    ticks = shot.duration / shot.dt
    if shot.dt > shot.duration or not math.isfinite(ticks):
        raise ShotError(source, "dt", f"must be at most duration ({shot.duration!r} s), got {shot.dt!r}")

    v = shot.vehicle
    if not v.gimbal_tilt_min < v.gimbal_tilt_max:
        raise ShotError(
            source, "vehicle.gimbal_tilt_min",
            f"must be less than gimbal_tilt_max ({v.gimbal_tilt_max!r}), got {v.gimbal_tilt_min!r}",
        )
    if not v.z_min < v.z_max:
        raise ShotError(source, "vehicle.z_min", f"must be less than z_max ({v.z_max!r}), got {v.z_min!r}")

    if shot.bounds is not None:
        lo, hi = shot.bounds.min, shot.bounds.max
        for k, axis in enumerate("xyz"):
            if not lo[k] < hi[k]:
                raise ShotError(source, f"bounds.min[{k}]", f"must be less than bounds.max[{k}] ({hi[k]!r}) ({axis}), "
                                                           f"got {lo[k]!r}")

    subjects: list[str] = []
    for i, s in enumerate(shot.subjects):
        _check_key_name(s.name, f"subjects[{i}].name", source)
        if s.name in subjects:
            raise ShotError(source, f"subjects[{i}].name", f"duplicate subject name {s.name!r}")
        subjects.append(s.name)
        for j in range(1, len(s.path)):
            if not s.path[j][0] > s.path[j - 1][0]:
                raise ShotError(
                    source, f"subjects[{i}].path[{j}][0]",
                    f"waypoint times must be strictly increasing, got {s.path[j][0]!r} after {s.path[j - 1][0]!r}",
                )

    drones: list[str] = []
    for i, d in enumerate(shot.drones):
        _check_key_name(d.name, f"drones[{i}].name", source)
        if d.name in drones:
            raise ShotError(source, f"drones[{i}].name", f"duplicate drone name {d.name!r}")
        drones.append(d.name)
        _check_rail(d.rail, f"drones[{i}].rail", source, d.closed)
        _check_framing(d.framing, subjects, f"drones[{i}].framing", source)
        if not v.gimbal_tilt_min <= d.gimbal_tilt <= v.gimbal_tilt_max:
            raise ShotError(
                source, f"drones[{i}].gimbal_tilt",
                f"must be within the vehicle's gimbal range [{v.gimbal_tilt_min!r}, {v.gimbal_tilt_max!r}],"
                f" got {d.gimbal_tilt!r}",
            )

    for i, e in enumerate(shot.events):
        if e.drone not in drones:
            raise ShotError(source, f"events[{i}].drone", f"unknown drone {e.drone!r} (known: {_names(drones)})")
        if e.at > shot.duration:
            raise ShotError(
                source, f"events[{i}].at", f"must be at most duration ({shot.duration!r} s), got {e.at!r}"
            )
        if e.rail is None and e.framing is None and not e.land:
            raise ShotError(source, f"events[{i}]", "event changes nothing: give rail, framing or land = true")
        if e.closed and e.rail is None:
            raise ShotError(source, f"events[{i}].closed", "closed = true needs the event's rail")
        if e.rail is not None:
            _check_rail(e.rail, f"events[{i}].rail", source, e.closed)
        if e.framing is not None:
            _check_framing(e.framing, subjects, f"events[{i}].framing", source)
    lo, hi = shot.flight_volume()
    rails = [(f"drones[{i}].rail", d.rail) for i, d in enumerate(shot.drones)]
    rails += [(f"events[{i}].rail", e.rail) for i, e in enumerate(shot.events) if e.rail is not None]
    for key, rail in rails:
        why = rail_outside(rail, lo, hi)
        if why is not None:
            raise ShotError(source, key, why)
    return shot


# --------------------------------------------------------------------------- loading
def shot_from_dict(data: Any, source: str = "<string>") -> Shot:
    """Convert decoded TOML (a dict) into a validated Shot; every problem is a ShotError."""
    try:
        shot = msgspec.convert(data, Shot)
    except msgspec.ValidationError as exc:
        raise _from_validation_error(exc, data, source) from None
    return validate(shot, source)


def loads_shot(text: str, source: str = "<string>") -> Shot:
    """Parse and validate a shot from TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ShotError(source, "", str(exc)) from None
    return shot_from_dict(data, source)


def load_shot(path: str | os.PathLike) -> Shot:
    """Read, parse and validate a shot file."""
    source = os.fspath(path)
    if isinstance(source, bytes):
        source = os.fsdecode(source)
    try:
        raw = pathlib.Path(source).read_bytes()
    except OSError as exc:
        raise ShotError(source, "", f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ShotError(source, "", f"cannot read: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    return loads_shot(text, source)


def builtin_shot_names() -> list[str]:
    """Names of the shot files shipped in the `shots` package, sorted."""
    root = importlib.resources.files("shots")
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml") and p.is_file())


def builtin_shot(name: str = "demo") -> pathlib.Path:
    """Path of the shipped shot `name` (e.g. "demo", "fig4-crossing")."""
    names = builtin_shot_names()
    if name not in names:
        raise ShotError("<builtin>", "", f"no built-in shot {name!r} (available: {_names(names)})")
    return pathlib.Path(str(importlib.resources.files("shots") / f"{name}.toml"))


def resolve_shot(arg: str | None) -> Shot:
    """A shot from a file, or from the name of a shipped shot (``demo``, ``fig4-crossing``, ...).

    A shipped name wins also when a folder of that name is here; ``None`` is the demo.
    """
    if arg is None:
        return load_shot(builtin_shot("demo"))
    if not os.path.isfile(arg) and not arg.endswith(".toml") and arg in builtin_shot_names():
        return load_shot(builtin_shot(arg))
    return load_shot(arg)


def rail_outside(points: Sequence[Sequence[float]], lo: Sequence[float], hi: Sequence[float]) -> str | None:
    """Why a rail may not be flown in the flight volume ``[lo, hi]`` (too many points, a point outside), or None."""
    if len(points) > MAX_RAIL_POINTS:
        return f"a rail has at most {MAX_RAIL_POINTS} points, got {len(points)}"
    for k, p in enumerate(points):
        if not all(lo[i] <= float(p[i]) <= hi[i] for i in range(3)):
            box = f"[{lo[0]:g}, {hi[0]:g}] x [{lo[1]:g}, {hi[1]:g}] x [{lo[2]:g}, {hi[2]:g}]"
            return f"rail point {k} {[float(v) for v in p]} is outside the shot's flight volume {box} m"
    return None
