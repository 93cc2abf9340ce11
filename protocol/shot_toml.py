"""Writing a shot as a TOML file that :func:`protocol.shot.loads_shot` reads back unchanged.

``dumps(data)`` turns the decoded form of a shot (the dict ``tomllib`` gives for a shot file:
scalars, lists of numbers, tables and arrays of tables) into TOML text. It writes the subset of
TOML the shot format uses and refuses what it cannot write faithfully (non-finite floats,
non-string keys, mixed arrays of tables and values), so a written shot always loads.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import msgspec

__all__ = ["dumps", "shot_to_dict", "shot_to_toml"]

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: Any) -> str:
    if not isinstance(k, str):
        raise TypeError(f"TOML keys are strings, got {k!r}")
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"a shot holds finite numbers only, got {v!r}")
        text = repr(float(v))
        return text if ("." in text or "e" in text) else text + ".0"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    if hasattr(v, "item"):  # a numpy scalar
        return _value(v.item())
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _emit(lines: list[str], table: dict, path: list[str]) -> None:
    scalars = [(k, v) for k, v in table.items() if not isinstance(v, dict) and not _is_table_array(v)]
    for k, v in scalars:
        lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in table.items():
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{'.'.join(_key(p) for p in path + [k])}]")
            _emit(lines, v, path + [k])
        elif _is_table_array(v):
            for item in v:
                lines.append("")
                lines.append(f"[[{'.'.join(_key(p) for p in path + [k])}]]")
                _emit(lines, item, path + [k])


def dumps(data: dict) -> str:
    """TOML text for a dict of the shot file's shape (see the module docstring)."""
    if not isinstance(data, dict):
        raise TypeError("a shot is a table")
    lines: list[str] = []
    _emit(lines, data, [])
    return "\n".join(lines).lstrip("\n") + "\n"


def shot_to_dict(shot) -> dict:
    """The dict form of a :class:`protocol.shot.Shot` (every field, defaults included), for :func:`dumps`."""
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if x is not None}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    return clean(msgspec.to_builtins(shot))


def shot_to_toml(shot) -> str:
    """A :class:`protocol.shot.Shot` as TOML text that :func:`protocol.shot.loads_shot` reads back to the same shot."""
    return dumps(shot_to_dict(shot))
