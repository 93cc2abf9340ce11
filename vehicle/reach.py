"""Which drones can affect each other within a horizon: the interaction graph that lets independent drones plan at once.

The paper's sequential consensus orders every drone of a tick after every other, so a round costs
the sum of every turn. Only drones that can meet within the horizon, or come into each other's
picture, need that order: a camera 50 m from another plans the same plan whether or not it waits
for it. Each tick the coordinator (and the in-process simulator, from the same positions) splits
the drones into groups, the connected components of this graph:

- an edge where two drones can come within their collision radii, plus the largest tracking
  margin each may add (``margin_m``), over the horizon: each flies at most ``speed_mps`` for
  ``horizon_s`` from where it was last measured (reachable balls);
- an edge where two drones are within ``visibility_m`` of each other (the mutual-visibility term
  acts on a drone in the picture; beyond that distance it is a few pixels), when the shot keeps
  cameras out of each other's pictures.

Inside a group the shot's order is kept (sequential consensus, or priority); groups plan at the
same time and a drone never plans against a drone outside its group. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Grouper", "Reach", "groups"]

SPEED_ALLOWANCE = 1.5
"""A drone's speed is taken as this many times its limit (wind, and the limit lifted to brake at it)."""
VISIBILITY_M = 30.0
"""How far away another drone still counts for the picture (a Bebop 2 is about 15 px tall there in a 1280 px frame)."""


@dataclass(frozen=True)
class Reach:
    """How far a drone's horizon reaches: `speed_mps` (its limit, times :data:`SPEED_ALLOWANCE`), for `horizon_s`
    (the horizon and a tick of measurement age); `margin_m` the largest tracking margin a drone adds to its radius;
    `visibility_m` the picture's reach (0: the shot does not keep cameras out of pictures)."""

    speed_mps: float
    horizon_s: float
    margin_m: float
    visibility_m: float = VISIBILITY_M

    @classmethod
    def of(cls, *, max_speed: float, horizon: int, dt: float, margin_m: float, mutual_visibility: bool) -> Reach:
        return cls(speed_mps=SPEED_ALLOWANCE * float(max_speed), horizon_s=(int(horizon) + 2) * float(dt),
                   margin_m=float(margin_m), visibility_m=VISIBILITY_M if mutual_visibility else 0.0)

    @classmethod
    def for_shot(cls, shot, *, margin_m: float) -> Reach:
        """A shot's reach (read by attribute: its vehicle's speed limit, horizon, dt and mutual visibility)."""
        return cls.of(max_speed=shot.vehicle.max_speed, horizon=shot.horizon, dt=shot.dt, margin_m=margin_m,
                      mutual_visibility=shot.options.mutual_visibility)

    def interact(self, d: float, r_i: float, r_j: float) -> bool:
        """Whether two drones `d` metres apart (radii `r_i`, `r_j`) can affect each other within the horizon."""
        if not math.isfinite(d):
            return True   # a position not known: assume the worst
        collide = r_i + r_j + 2.0 * self.margin_m + 2.0 * self.speed_mps * self.horizon_s
        return d <= max(collide, self.visibility_m)


def groups(order: Sequence[str], positions: Mapping[str, Sequence[float]], radii: Mapping[str, float],
           reach: Reach) -> tuple[tuple[str, ...], ...]:
    """The drones of `order` in groups that plan independently of each other: the connected components of the
    interaction graph, each in the shot's order, ordered by their first drone. A drone without a position is
    in the group of every other (the worst case)."""
    names = list(order)
    parent = {n: n for n in names}

    def root(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n

    for a, i in enumerate(names):
        for j in names[a + 1:]:
            pi, pj = positions.get(i), positions.get(j)
            d = math.inf if pi is None or pj is None else math.dist(pi, pj)
            if reach.interact(d, float(radii[i]), float(radii[j])):
                ri, rj = root(i), root(j)
                if ri != rj:
                    parent[rj] = ri
    by_root: dict[str, list[str]] = {}
    for n in names:
        by_root.setdefault(root(n), []).append(n)
    return tuple(tuple(g) for g in by_root.values())


class Grouper:
    """A shot's drones grouped tick by tick from where each measured itself in its last turn: the coordinator's
    record of it and the in-process simulator's, one piece of code, so both make the same groups.

    `margin_m`: the largest tracking margin a drone may add to its radius. The positions start unknown (every
    drone in one group); :meth:`at_start` puts each drone at its rail's start (a shot's first tick).
    """

    def __init__(self, shot: Any, *, margin_m: float) -> None:
        self.order = [d.name for d in shot.drones]
        self.starts = {d.name: (float(d.start[0]), float(d.start[1]), float(d.start[2])) for d in shot.drones}
        self.radii = {d.name: float(d.radius) for d in shot.drones}
        self.reach = Reach.for_shot(shot, margin_m=margin_m)
        self.positions: dict[str, tuple[float, float, float]] = {}

    def at_start(self) -> None:
        """Every drone where the shot starts it."""
        self.positions = dict(self.starts)

    def measured(self, name: str, p: Sequence[float]) -> None:
        """Where `name` measured itself in its turn (a drone not of the shot is ignored)."""
        if name in self.radii:
            self.positions[name] = (float(p[0]), float(p[1]), float(p[2]))

    def groups(self) -> tuple[tuple[str, ...], ...]:
        """This tick's groups (:func:`groups`)."""
        return groups(self.order, self.positions, self.radii, self.reach)
