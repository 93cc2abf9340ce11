"""Named layouts of flat vectors: the MPCC's parameters, written by the planner and read by the problem.

A :class:`Layout` is an ordered list of named fields, each a slice of a flat vector. The
problem (CasADi) and the planner (NumPy) index the same vector through the same names, so
neither holds an offset of its own: ``P[layout["rail.s0"]]`` reads three entries in both.
"""

from __future__ import annotations

from collections.abc import Iterable


class Layout:
    """Fields ``(name, size)`` laid end to end; ``layout[name]`` is the field's slice, ``layout.size`` the total."""

    def __init__(self, fields: Iterable[tuple[str, int]]):
        self._slices: dict[str, slice] = {}
        offset = 0
        for name, size in fields:
            if name in self._slices:
                raise ValueError(f"field {name!r} twice in a layout")
            if size < 1:
                raise ValueError(f"field {name!r} has size {size}")
            self._slices[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def __getitem__(self, name: str) -> slice:
        return self._slices[name]

    def __contains__(self, name: str) -> bool:
        return name in self._slices

    def index(self, name: str) -> int:
        """The position of a field of size 1."""
        s = self._slices[name]
        if s.stop - s.start != 1:
            raise ValueError(f"field {name!r} has {s.stop - s.start} entries")
        return s.start

    @property
    def names(self) -> list[str]:
        return list(self._slices)
