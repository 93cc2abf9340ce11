"""The live scene as the director's page writes it: the program line and the table of every drone, from the one model
of the live scene (:class:`studio.live.scene.LiveScene`). Pure: no server, no Zenoh."""

from __future__ import annotations

from studio.live.scene import LiveScene

__all__ = ["program_markdown", "status_markdown"]


def program_markdown(live: LiveScene) -> str:
    """The program line: the camera on air, since when, why, and whether the director took it."""
    if not live.cut:
        return "**on air:** - (no cut yet: the scene cuts once the drones fly)"
    c = live.cut[-1]
    if live.taken is not None and live.taken != c.camera:
        who = f"the director took {live.taken}: on air from the next moment"
    else:
        who = "taken by the director" if live.taken is not None else "automatic cut"
    return f"**on air:** {c.camera} since {c.t:.2f} s ({who}): {c.reason}; {len(live.cut)} shot(s) so far"


def status_markdown(live: LiveScene, now: float) -> str:
    """A table of every drone at `now`: alive (or stale), tick, status, solve time, framing error, and who holds the
    token."""
    holders = live.holders(now)
    lines = [f"**token:** {', '.join(holders) or '-'}", "",
             "| drone | alive | tick | status | solve ms | framing px |", "|---|---|---|---|---|---|"]
    for d in live.drones.values():
        holder = " (token)" if d.name in holders else ""
        alive = ("stale" if live.stale(d.name, now) else "yes") if d.alive else "no"
        solve = "-" if d.solve_ms is None else f"{d.solve_ms:.1f}"
        px = "-" if d.framing_px is None else f"{d.framing_px:.0f}"
        lines.append(f"| {d.name}{holder} | {alive} | {d.tick} | {d.status or '-'} | {solve} | {px} |")
    return "\n".join(lines)
