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

__all__ = ["Reach", "groups"]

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
