"""Terminal feedback for long steps: a progress bar with ticks per second, and solver-compile notices."""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


class ProgressBar:
    """``[#######.....]  120/400 ticks  85 ticks/s`` on a terminal; a line every quarter otherwise."""

    def __init__(self, label: str, total: int, stream: TextIO | None = None, width: int = 30, unit: str = "ticks"):
        self.label = label
        self.unit = unit
        self.total = max(1, int(total))
        self.stream = stream or sys.stderr
        self.width = width
        self._t_first: float | None = None   # timing starts at the first tick (not at the solver build)
        self._first = 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_quarter = -1
        self._last_draw = 0.0

    def __call__(self, done: int, total: int | None = None) -> None:
        total = self.total if total is None else max(1, total)
        now = time.perf_counter()
        if self._t_first is None:
            self._t_first, self._first = now, done
        elapsed = now - self._t_first
        rate = (done - self._first) / elapsed if elapsed > 0 else 0.0
        if self.tty:
            if done < total and now - self._last_draw < 0.1:
                return
            self._last_draw = now
            filled = int(self.width * done / total)
            bar = "#" * filled + "." * (self.width - filled)
            rate_text = f"{rate:5.0f} {self.unit}/s" if rate >= 1 or rate == 0 else f"{60 * rate:5.1f} {self.unit}/min"
            self.stream.write(f"\r{self.label} [{bar}] {done}/{total} {self.unit}  {rate_text}")
            if done >= total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            quarter = int(4 * done / total)
            if quarter != self._last_quarter and (quarter > 0):
                self._last_quarter = quarter
                rate_text = f"{rate:.0f} {self.unit}/s" if rate >= 1 or rate == 0 else f"{60 * rate:.1f} {self.unit}/min"
                self.stream.write(f"{self.label}: {done}/{total} {self.unit} ({rate_text})\n")
                self.stream.flush()


class _CompileNotice:
    """Says that a first solver build compiles, and then how long it took and where it went."""

    def __init__(self, stream):
        self.stream = stream

    def __call__(self, shape: Any) -> None:
        self.stream.write(
            f"compiling the MPCC solver for horizon {shape.horizon}, {shape.subjects} subject(s), "
            f"{shape.obstacles} obstacle(s), {shape.neighbours} other drone(s) (first run only, 10-30 s)...\n"
        )
        self.stream.flush()

    def done(self, shape: Any, seconds: float, folder: Any) -> None:
        self.stream.write(f"compiled in {seconds:.1f} s; cached in {folder}\n")
        self.stream.flush()


def compile_notice(stream: TextIO | None = None) -> _CompileNotice:
    """A callback for the solver: says that a first build compiles, and how long it took."""
    return _CompileNotice(stream or sys.stderr)
