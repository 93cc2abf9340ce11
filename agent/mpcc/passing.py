"""The planner's rail heuristics: rail detours round ellipsoids, and the passing rule of two drones that meet.

Pure NumPy on planned states: the planner moves its rail reference with them before it solves.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vehicle import model
from vehicle.rail import row_norms

__all__ = ["KEEP_RIGHT_M", "PassingRule", "detour"]

KEEP_RIGHT_M = 0.1


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def detour(points: np.ndarray, tangents: np.ndarray, centres: np.ndarray, radii, clearance: float) -> np.ndarray:
    """Rail reference points moved out of an ellipsoid, sideways to the rail, so that the rail goes round it.

    A rail that runs through an obstacle or an actor asks the drone to be where it may not be:
    the contour cost then pulls into the constraint and, on a straight approach, the drone
    stops in front of it (the constraint pushes straight back). Each reference point inside the
    ellipsoid scaled by ``clearance`` is moved the short way out: along the ellipsoid's outward
    normal there (the gradient of its level set, in metres) with its part along the rail taken
    out, until it reaches that surface; a point on the axis goes to the right of the rail (seen
    along it), so the detour is decided, not balanced. Moving perpendicular to the rail in the
    ellipsoid's normalised coordinates instead, as before, sends a rail through a tall thin
    pillar over its top (a point 0.8 m above a 4.2 m pillar's middle and 0.13 m off its axis was
    moved 1.5 m up rather than 0.2 m aside; on rotorpy with 100 ms the drone, climbing at its
    limit, braked inside the pillar). For a sphere both are the same.
    ``points``, ``tangents``, ``centres``: (K, 3); ``radii``: (3,). Returns the moved points.
    """
    radii = np.asarray(radii, dtype=float)
    q = (points - centres) / radii
    inside = np.einsum("ij,ij->i", q, q) < clearance ** 2
    if not inside.any():
        return points
    t = tangents / np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-9)
    normal = (points - centres) / radii ** 2 * radii.min()     # outward, as long as q is for a sphere
    normal -= np.einsum("ij,ij->i", normal, t)[:, None] * t
    right = np.stack([t[:, 1], -t[:, 0], np.zeros(len(t))], axis=1)   # horizontal, across the rail
    right /= np.maximum(np.linalg.norm(right, axis=1, keepdims=True), 1e-9)
    n = normal + 0.05 * right                      # the tie-break only matters near the axis
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    # the step s >= 0 along n to the surface: |q + s n / radii|^2 = clearance^2
    m = n / radii
    a = np.einsum("ij,ij->i", m, m)
    b = 2 * np.einsum("ij,ij->i", q, m)
    c = np.einsum("ij,ij->i", q, q) - clearance ** 2
    step = (-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))) / (2 * a)
    moved = points + step[:, None] * n
    return np.where(inside[:, None], moved, points)


PASSED_M = 0.05
"""The other drone at least this far behind me, along where my plan goes, for a pass to be over (m)."""


def _forward(tangents: np.ndarray | None, n: int) -> np.ndarray | None:
    """The horizontal unit directions (n, 3) of rail tangents (n, 3), zero where a tangent is (nearly) vertical; None
    for None."""
    if tangents is None:
        return None
    t = np.asarray(tangents, dtype=float).reshape(n, 3) * np.array([1.0, 1.0, 0.0])
    norm = row_norms(t)
    return np.where(norm > 1e-3, t / np.maximum(norm, 1e-3), 0.0)


class PassingRule:
    """Symmetry breaking for drones that meet: both swerve the same way round, like traffic.

    Two drones flying at each other along one rail are a symmetric problem, and a receding
    horizon of one second sees no gain in a detour: left alone they stop face to face. When the
    plans of two drones are predicted to come closer than ``enter`` times their combined radius,
    each drone shifts its rail reference sideways by half the room they need, for the stages in
    which they are close, so that the pair turns round each other. Both drones must agree on
    the sense of that turn, so it is a function of the pair alone: the sign of the pair's
    relative angular momentum ``(p_i - p_j) x (v_i - v_j)``, the same number seen from either
    drone, which follows whatever already pulls them to one side; when it is near zero (a
    head-on meeting) the sense is counter-clockwise, i.e. each keeps the other on its left
    ("keep right"). Sharing the detour this way is the cooperative avoidance of the paper's
    Fig. 4 B. Once the other is behind, each keeps the side it passed on (given its rail's direction:
    :meth:`offsets`) and comes back to its rail as the other draws off. The sense is held (hysteresis)
    until the two are moving apart and clear, or the other is behind. Each drone computes the momentum
    from its own guess and the other's newest plan, so near the dead band the two could choose
    differently and swerve the same way: the drone whose name sorts first chooses, and the other takes
    the sense its plan carries (``Plan.passes``; ``leads`` of :meth:`offsets_of`).

    A drone that does not plan against me (priority coordination: it is before me) will not
    swerve, so I take all the room (``share`` 1) instead of half. Several drones meeting at
    once (a crossing) each keep right of all the others: together they turn round the crossing
    like a roundabout, and :meth:`combine` caps the sum of the pairwise offsets at about one
    pass's room, which is all a roundabout of up to four needs (a bigger sum only throws the
    drones wide).
    """

    enter = 1.3
    leave = 2.5
    near = 1.5
    far = 3.5
    deadband = 0.05   # m^2/s of relative angular momentum under which the meeting counts as head-on

    def __init__(self):
        self.sense: dict[str, float] = {}
        self._none: tuple[np.ndarray, float, np.ndarray] | None = None

    def _zeros(self, n: int) -> tuple[np.ndarray, float, np.ndarray]:
        """What :meth:`offsets` returns for a pass not engaged, n stages: zero offsets, sense and engagement."""
        if self._none is None or len(self._none[2]) != n:
            offsets, engaged = np.zeros((n, 3)), np.zeros(n)
            offsets.flags.writeable = engaged.flags.writeable = False
            self._none = (offsets, 0.0, engaged)
        return self._none

    def offsets(self, name: str, mine: np.ndarray, other: np.ndarray, radius_sum_m: float, share: float = 0.5,
                lead: float | None = None, tangents: np.ndarray | None = None) -> tuple[np.ndarray, float, np.ndarray]:
        """(rail offsets (N+1, 3), sense, how engaged the pass is per stage in [0, 1]): my planned states
        ``mine`` against the other's ``other``; ``share``: my part of the room the pass needs; ``lead``: the sense
        the other drone's plan has for this pass where the pair's sense is its to choose (None: mine).

        Each stage's offset is square to the line from me to the other, on the pass's side of it. ``tangents``
        (N+1, 3), my rail's direction at each stage: where the other is behind me along it, the line is mirrored
        forward, so the offset keeps the side it had while the other came (a drone that has passed keeps
        right and comes back to its rail as the other draws off). Without them the offset turns on with the
        line, and after a pass at close quarters it swung the drone across its rail and round the other
        (``swap`` on rotorpy with 100 ms: 1.2 m across and 0.6 m back along its rail, a 2 s stall)."""
        rel = other[:, model.PX:model.PZ + 1] - mine[:, model.PX:model.PZ + 1]
        return self._offsets(name, mine, other, rel, row_norms(rel)[:, 0], radius_sum_m, share, lead,
                             _forward(tangents, len(mine)))

    def offsets_of(self, names: Sequence[str], mine: np.ndarray, others: np.ndarray, radius_sums_m: Sequence[float],
                   shares: Sequence[float], leads: Sequence[float | None] | None = None,
                   tangents: np.ndarray | None = None) -> list[tuple[np.ndarray, float, np.ndarray]]:
        """:meth:`offsets` against several drones at once, ``others`` (M, N+1, NX) (their distances in one go, the
        same numbers), in their order. ``leads``: per other drone, the sense its newest plan has for its pass with
        me where the pair's sense is its to choose (None: mine); ``tangents``: see :meth:`offsets`."""
        rel = others[:, :, model.PX:model.PZ + 1] - mine[None, :, model.PX:model.PZ + 1]
        dist = np.sqrt(np.add.reduce(rel * rel, axis=-1))
        leads = leads if leads is not None else [None] * len(names)
        forward = _forward(tangents, len(mine))
        return [self._offsets(name, mine, others[j], rel[j], dist[j], radius_sums_m[j], shares[j], leads[j], forward)
                for j, name in enumerate(names)]

    def _offsets(self, name: str, mine: np.ndarray, other: np.ndarray, rel: np.ndarray, dist: np.ndarray,
                 radius_sum_m: float, share: float, lead: float | None = None,
                 forward: np.ndarray | None = None) -> tuple[np.ndarray, float, np.ndarray]:
        """:meth:`offsets` given the other's position relative to mine and its distance, stage by stage; ``forward``:
        my rail's horizontal unit tangent per stage (:func:`_forward`), or None."""
        pm, po = mine[:, model.PX:model.PZ + 1], other[:, model.PX:model.PZ + 1]
        R = radius_sum_m
        # passed: the other is behind me (against where my plan goes) and my plan takes me no closer to it than now. Two
        # drones whose rails end near each other stay within `leave` of each other for good: without this the pass
        # (its sideways reference and wider keep-out) held them off the last metre of their rails for ever
        ahead = pm[-1] - pm[0]   # where my plan goes (a drone at rest has no behind: it holds on)
        passed = bool(dist.argmin() == 0 and float(rel[0] @ ahead) < -PASSED_M * float(np.sqrt(ahead @ ahead)))
        conflict = bool((dist.min() < self.enter * R and dist.argmin() > 0) or (dist[0] < self.enter * R and not passed))
        separating = dist[0] > self.leave * R and dist[1] >= dist[0]
        sense = self.sense.get(name, 0.0)
        if sense and (separating or passed) and not conflict:
            sense = 0.0
        elif not sense and conflict:
            dp = pm[0, :2] - po[0, :2]
            dv = mine[0, model.VX:model.VY + 1] - other[0, model.VX:model.VY + 1]
            momentum = dp[0] * dv[1] - dp[1] * dv[0]
            sense = -1.0 if momentum < -self.deadband else 1.0
        if sense and lead:   # the pair's sense is the other's to choose, and it has: the same (each decided alone near
            sense = 1.0 if lead > 0 else -1.0   # the dead band, they could swerve the same way and meet)
        self.sense[name] = sense
        if not sense:   # nothing (shared zeros, read-only)
            return self._zeros(len(pm))
        side = rel
        if forward is not None:   # the other behind me: the side it had as it came abeam (see :meth:`offsets`)
            along = np.minimum(np.einsum("ij,ij->i", rel, forward), 0.0)
            side = rel - 2.0 * along[:, None] * forward
        right = np.stack([side[:, 1], -side[:, 0], np.zeros(len(side))], axis=1)
        right /= np.maximum(row_norms(right), 1e-6)
        weight = _smoothstep((self.far * R - dist) / ((self.far - self.near) * R))
        return (sense * weight * (share * R + KEEP_RIGHT_M))[:, None] * right, sense, weight

    @staticmethod
    def combine(offsets: list[np.ndarray], growth: float = 1.15) -> np.ndarray:
        """The pairwise offsets (each (N+1, 3)) summed, each stage's sum capped at ``growth`` times its largest one."""
        if not offsets:
            return 0.0
        total = np.sum(offsets, axis=0)
        largest = np.max([row_norms(o)[:, 0] for o in offsets], axis=0)
        norm = row_norms(total)[:, 0]
        scale = np.where(norm > growth * largest, growth * largest / np.maximum(norm, 1e-12), 1.0)
        return total * scale[:, None]
