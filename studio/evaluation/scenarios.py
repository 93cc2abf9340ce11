"""Seeded families of shots for ``skyrail eval``: the common moves a director asks for, drawn at random.

A case is a shot in its file form (the dict a shot TOML decodes to, see :func:`protocol.shot_toml.dumps`) and
what the scoring needs to know about it (which drone stands in whose way, which drones meet), drawn by its
family's draw (:mod:`studio.evaluation.families`) from a generator seeded by the family, the seed and the draw's
number. Every draw is checked (:func:`studio.evaluation.fairness.check`): each framing goal attainable (the
distance reachable from the rail, the targets inside the image), nothing starting inside an actor, an obstacle or
another drone; a draw that fails is dropped with its reason and drawn again, and the case says how many were
dropped and why. Each family is flown in its variants (the ``[options]`` they override).

Families (``FAMILIES``): ``cross`` side cameras on actors who cross; ``occlusion`` a camera in
another's line of sight; ``swap`` two cameras trading places on one rail beside a host;
``crossing`` 2-4 drones meeting at one crossing at once; ``orbit`` an orbit (closed circle, arc,
or a rail that almost closes) round an actor while a dolly films from outside; ``obstacles``
pillars standing on rails; ``walk`` a walk-and-talk with a dolly abreast and a rising crane;
``mixed`` 3-5 drones of every kind; and ``shipped``, the shipped shots themselves. Pure: no I/O.
"""

from __future__ import annotations

import tomllib
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from protocol.shot import builtin_shot, builtin_shot_names
from studio.evaluation.fairness import check
from studio.evaluation.families import (
    draw_cross,
    draw_crossing,
    draw_mixed,
    draw_obstacles,
    draw_occlusion,
    draw_orbit,
    draw_swap,
    draw_walk,
)
from studio.evaluation.shot_parts import rail_samples

__all__ = ["FAMILIES", "Case", "Dropped", "Family", "Variant", "check", "generate"]

MAX_DRAWS = 60


class Dropped(Exception):
    """A draw that cannot make a fair case; the message says why."""


@dataclass(frozen=True)
class Variant:
    """One way to fly a case: its name and the ``[options]`` it overrides."""

    name: str
    options: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Family:
    name: str
    summary: str
    draw: Callable[[np.random.Generator], tuple[dict, dict]]
    variants: tuple[Variant, ...]


@dataclass
class Case:
    """A generated shot (file form) and what the scores need to know of it."""

    family: str
    seed: int
    shot: dict
    meta: dict
    dropped: list[str]

    def variant(self, v: Variant) -> dict:
        """The shot flown as variant v (its options overridden)."""
        shot = dict(self.shot)
        options = dict(shot.get("options", {}))
        options.update(v.options)
        shot["options"] = options
        if v.name != "main":
            shot["name"] = f"{self.shot['name']} ({v.name})"
        return shot


MAIN = Variant("main")
VIS_OFF = Variant("visibility-off", {"mutual_visibility": False})
PRIORITY = Variant("priority", {"coordination": "priority"})
# avoidance alone (no view clearing), consensus against priority: how the meeting's detour is shared
PRIORITY_VIS_OFF = Variant("priority-visibility-off", {"coordination": "priority", "mutual_visibility": False})

FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("cross", "side cameras on two actors who cross (and a crane past a pillar)", draw_cross, (MAIN, VIS_OFF)),
    Family("occlusion", "a camera standing in another's line of sight to a standing actor", draw_occlusion, (MAIN, VIS_OFF)),
    Family("swap", "two cameras trading places head-on on one rail beside a host", draw_swap,
           (MAIN, VIS_OFF, PRIORITY, PRIORITY_VIS_OFF)),
    Family("crossing", "2-4 drones meeting at one crossing at once", draw_crossing, (MAIN, VIS_OFF, PRIORITY, PRIORITY_VIS_OFF)),
    Family("orbit", "an orbit (circle, arc, near-closed) round an actor, a dolly filming from outside", draw_orbit,
           (MAIN, VIS_OFF)),
    Family("obstacles", "pillars standing on the rails of moving cameras", draw_obstacles, (MAIN, VIS_OFF)),
    Family("walk", "walk-and-talk: two actors, a dolly abreast, a crane rising behind", draw_walk, (MAIN, VIS_OFF)),
    Family("mixed", "3-5 drones of every kind round two walking actors", draw_mixed, (MAIN, VIS_OFF)),
)}


def shipped_names() -> list[str]:
    """The shipped shots, in order: the ``shipped`` family's cases (its seed i is the i-th)."""
    return builtin_shot_names()


def meetings_of(shot: dict) -> list[list[str]]:
    """Pairs of drones whose rails come within 1.5 m of each other: where they may meet."""
    samples = {d["name"]: rail_samples(d, 150) for d in shot["drones"]}
    names = list(samples)
    out = []
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            gap = np.min(np.linalg.norm(samples[names[a]][:, None, :] - samples[names[b]][None, :, :], axis=2))
            if gap < 1.5:
                out.append([names[a], names[b]])
    return out


def _shipped(seed: int) -> Case:
    names = shipped_names()
    if not 0 <= seed < len(names):
        raise Dropped(f"shipped: no shot number {seed} (there are {len(names)})")
    shot = tomllib.loads(builtin_shot(names[seed]).read_text(encoding="utf-8"))
    meta = {"shipped": names[seed], "meetings": meetings_of(shot)}
    return Case("shipped", seed, shot, meta, [])


def variants_of(case: Case) -> tuple[Variant, ...]:
    """The variants a case is flown in: its family's (the shipped shots: priority too where drones meet)."""
    if case.family == "shipped":
        return (MAIN, VIS_OFF, PRIORITY, PRIORITY_VIS_OFF) if case.meta.get("meetings") else (MAIN, VIS_OFF)
    return FAMILIES[case.family].variants


def _rng(family: str, seed: int, draw: int) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(family.encode()), int(seed), int(draw)])


def generate(family: str, seed: int) -> Case:
    """The case of `family` for `seed`: the first draw that passes :func:`check` (each failed draw's reason kept).

    The ``shipped`` family is the shipped shots themselves, seed i the i-th of :func:`shipped_names`.
    """
    if family == "shipped":
        return _shipped(seed)
    fam = FAMILIES[family]
    dropped: list[str] = []
    for draw in range(MAX_DRAWS):
        try:
            shot, meta = fam.draw(_rng(family, seed, draw))
        except Dropped as exc:
            dropped.append(str(exc))
            continue
        shot["name"] = f"{family} seed {seed}"
        shot = {k: v for k, v in shot.items() if not (isinstance(v, list) and not v and k == "obstacles")}
        why = check(shot)
        if why:
            dropped.append("; ".join(why))
            continue
        return Case(family, seed, shot, meta, dropped)
    raise Dropped(f"{family} seed {seed}: no fair draw in {MAX_DRAWS} ({dropped[-1] if dropped else ''})")

