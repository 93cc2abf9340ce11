"""What flies a simulated drone: the planner's own model (``ideal``) or an independent physics (``rotorpy``).

:class:`PlantSpec` is the choice and its mismatch dials (wind, gusts, the autopilot's attitude
lag); it is plain data, checked on construction, and says itself what ``metrics.json`` reports
under ``"plant"``. :func:`make_plant` builds the drone's dynamics for :class:`bebop_bridge.flight.FlightSim`;
rotorpy (and CasADi, for the ideal twin) is imported only there, so that parsing a URI or a flag
needs neither.

Measurement noise and latency are not the plant's: the link (``fake://?noise=&latency_ms=``) and
the simulator's motion capture add them, for every plant alike.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from bebop_bridge.link import LinkUriError, opt_bool, opt_float
from protocol.cliargs import finite

__all__ = [
    "MAX_LATENCY_MS", "MAX_WIND_MPS", "PLANTS", "PLANT_URI_OPTIONS", "Mismatch", "PlantSpec", "add_arguments", "from_args",
    "make_plant", "plant_from_options", "plant_version",
]

PLANTS = ("ideal", "rotorpy")
MAX_WIND_MPS = 15.0
"""The strongest mean wind a plant takes, m/s (a Bebop 2 is not flown in more than about 50 km/h)."""
MAX_LAG_SCALE = 5.0
MAX_LATENCY_MS = 1000.0
MAX_NOISE = 1.0
MAX_PRE_ROLL_S = 30.0


@dataclass(frozen=True)
class PlantSpec:
    """A plant and its mismatch: ``wind_mps`` (mean wind, blowing towards ``wind_dir_deg``, counter-clockwise
    from +x), ``gusts`` (turbulence on top of it), ``lag`` (scales the autopilot's attitude time constant)."""

    name: str = "ideal"
    wind_mps: float = 0.0
    wind_dir_deg: float = 0.0
    gusts: bool = False
    lag: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in PLANTS:
            raise ValueError(f"plant: one of {', '.join(PLANTS)}, got {self.name!r}")
        if not (isinstance(self.wind_mps, (int, float)) and math.isfinite(self.wind_mps) and 0 <= self.wind_mps <= MAX_WIND_MPS):
            raise ValueError(f"wind: a speed in m/s from 0 to {MAX_WIND_MPS:g}, got {self.wind_mps!r}")
        if not (isinstance(self.wind_dir_deg, (int, float)) and math.isfinite(self.wind_dir_deg)):
            raise ValueError(f"wind direction: degrees, got {self.wind_dir_deg!r}")
        if not (isinstance(self.lag, (int, float)) and math.isfinite(self.lag) and 0 < self.lag <= MAX_LAG_SCALE):
            raise ValueError(f"lag: a scale of the autopilot's attitude time constant in (0, {MAX_LAG_SCALE:g}], got {self.lag!r}")
        if self.name == "ideal" and (self.wind_mps > 0 or self.gusts or self.lag != 1.0):
            raise ValueError("wind, gusts and lag need an independent physics: use plant rotorpy (the ideal twin is the planner's "
                             "own model, with no wind)")

    @property
    def ideal(self) -> bool:
        return self.name == "ideal"

    def metrics(self, *, noise: float = 0.0, latency_ms: float = 0.0) -> dict:
        """What ``metrics.json`` says flew the shot (``"plant"``)."""
        out: dict = {"name": self.name}
        if not self.ideal:
            out.update(version=plant_version(self.name), wind_mps=float(self.wind_mps), wind_dir_deg=float(self.wind_dir_deg),
                       gusts=bool(self.gusts), lag=float(self.lag))
        out.update(noise=float(noise), latency_ms=float(latency_ms))
        return out


def _opt_plant(key: str, text: str) -> str:
    if text not in PLANTS:
        raise LinkUriError(f"option {key}={text!r}: one of {', '.join(PLANTS)}")
    return text


PLANT_URI_OPTIONS = {
    "plant": ("plant_name", _opt_plant),
    "wind": ("wind_mps", opt_float(minimum=0.0)),
    "wind_dir": ("wind_dir_deg", opt_float()),
    "gusts": ("gusts", opt_bool),
    "lag": ("lag", opt_float(positive=True)),
}
"""The ``?plant=rotorpy&wind=3&wind_dir=90&gusts=1&lag=1.5`` options of the simulated links (fake, emulator)."""
_PLANT_KEYS = tuple(kw for kw, _ in PLANT_URI_OPTIONS.values())


def plant_from_options(options: dict[str, Any], uri: str) -> dict[str, Any]:
    """A link's constructor options with the plant's URI options folded into one ``plant`` (LinkUriError if unusable)."""
    options = dict(options)
    given = {k: options.pop(k) for k in _PLANT_KEYS if k in options}
    if given and "plant" not in options:
        given["name"] = given.pop("plant_name", "ideal")
        try:
            options["plant"] = PlantSpec(**given)
        except ValueError as exc:
            raise LinkUriError(f"{uri!r}: {exc}") from None
    return options


def plant_version(name: str) -> str:
    """The installed version of the plant's package ("" for the ideal twin)."""
    if name == "ideal":
        return ""
    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


def make_plant(spec: PlantSpec, x0, vehicle, *, noise_std: float = 0.0, seed: int = 0, ground_z: float = 0.0):
    """The dynamics behind a FlightSim: :class:`~bebop_bridge.twin.SimulatedDrone` or :class:`~bebop_bridge.rotor.RotorpyDrone`."""
    if spec.ideal:
        from bebop_bridge.twin import SimulatedDrone  # the planner's model in CasADi: a URI or a flag does not need it

        return SimulatedDrone(x0, vehicle, noise_std=noise_std, seed=seed, ground_z=ground_z)
    from bebop_bridge.rotor import RotorpyDrone  # rotorpy and its physics: only when a shot flies on it

    return RotorpyDrone(x0, vehicle, spec=spec, noise_std=noise_std, seed=seed, ground_z=ground_z)


@dataclass(frozen=True)
class Mismatch:
    """A plant and what spoils the agents' measurements: ``noise`` (std of positions, m, and velocities, m/s,
    the drones' own and the actors') and ``latency_ms`` (their age when they arrive, and the delay of the inputs).

    ``assume_latency_ms``: the command latency the agents are told (an operator's statement where the
    link has no time stamps); None, the default: each agent measures it from its measurements' ages.

    ``pre_roll_s``: how long each simulated drone hovers at its start in these conditions before the
    shot's clock starts (:meth:`agent.step.DroneLoop.pre_roll`; 0, the default: the conditions start
    with the shot)."""

    plant: PlantSpec = PlantSpec()
    noise: float = 0.0
    latency_ms: float = 0.0
    assume_latency_ms: float | None = None
    pre_roll_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise) and 0 <= self.noise <= MAX_NOISE):
            raise ValueError(f"noise: a standard deviation from 0 to {MAX_NOISE:g}, got {self.noise!r}")
        if not (math.isfinite(self.latency_ms) and 0 <= self.latency_ms <= MAX_LATENCY_MS):
            raise ValueError(f"latency: milliseconds from 0 to {MAX_LATENCY_MS:g}, got {self.latency_ms!r}")
        a = self.assume_latency_ms
        if a is not None and not (math.isfinite(a) and 0 <= a <= MAX_LATENCY_MS):
            raise ValueError(f"assumed latency: milliseconds from 0 to {MAX_LATENCY_MS:g}, got {a!r}")
        if not (math.isfinite(self.pre_roll_s) and 0 <= self.pre_roll_s <= MAX_PRE_ROLL_S):
            raise ValueError(f"pre-roll: seconds from 0 to {MAX_PRE_ROLL_S:g}, got {self.pre_roll_s!r}")

    @property
    def assume_latency_s(self) -> float | None:
        return None if self.assume_latency_ms is None else self.assume_latency_ms / 1e3

    def metrics(self) -> dict:
        out = self.plant.metrics(noise=self.noise, latency_ms=self.latency_ms)
        if self.assume_latency_ms is not None:
            out["assume_latency_ms"] = float(self.assume_latency_ms)
        if self.pre_roll_s:
            out["pre_roll_s"] = float(self.pre_roll_s)
        return out

    def link_query(self) -> str:
        """The ``fake://`` options that fly this (empty for the ideal twin without noise or latency)."""
        parts = []
        p = self.plant
        if not p.ideal:
            parts.append(f"plant={p.name}")
            if p.wind_mps:
                parts.append(f"wind={p.wind_mps:g}")
            if p.wind_dir_deg:
                parts.append(f"wind_dir={p.wind_dir_deg:g}")
            if p.gusts:
                parts.append("gusts=1")
            if p.lag != 1.0:
                parts.append(f"lag={p.lag:g}")
        if self.noise:
            parts.append(f"noise={self.noise:g}")
        if self.latency_ms:
            parts.append(f"latency_ms={self.latency_ms:g}")
        return "&".join(parts)


def add_arguments(parser: argparse.ArgumentParser, *, measurements: bool = True, pre_roll: bool = False) -> None:
    """``--plant``, ``--wind``, ``--wind-dir``, ``--gusts``, ``--lag`` (and ``--noise``, ``--latency-ms``; and
    ``--pre-roll``, for the in-process simulator)."""
    g = parser.add_argument_group("plant (what flies the simulated drones)")
    g.add_argument("--plant", choices=PLANTS, default="ideal",
                   help="ideal: the planner's own model (default); rotorpy: an independent multirotor physics with a "
                        "Bebop-like autopilot")
    g.add_argument("--wind", type=finite, default=0.0, metavar="MPS", help=f"mean wind, m/s (0-{MAX_WIND_MPS:g}; rotorpy)")
    g.add_argument("--wind-dir", type=finite, default=0.0, metavar="DEG",
                   help="the direction the wind blows towards, degrees counter-clockwise from +x (default 0)")
    g.add_argument("--gusts", action="store_true", help="turbulence on top of the mean wind (rotorpy)")
    g.add_argument("--lag", type=finite, default=1.0, metavar="SCALE",
                   help="scale the autopilot's attitude time constant: an attitude-lag mismatch (rotorpy; default 1)")
    if measurements:
        g.add_argument("--noise", type=finite, default=0.0, metavar="SIGMA",
                       help="std of the noise on measured positions (m) and velocities (m/s), own and actors' (default 0)")
        g.add_argument("--latency-ms", type=finite, default=0.0, metavar="MS",
                       help="age of every measurement when the agent gets it, and delay of its inputs (default 0)")
        g.add_argument("--assume-latency-ms", type=finite, default=None, metavar="MS",
                       help="tell the agents the command latency instead of letting them measure it from the "
                            "measurements' ages (default: measured)")
    if pre_roll:
        g.add_argument("--pre-roll", type=finite, default=0.0, metavar="S",
                       help=f"each drone hovers at its start this long in these conditions before the shot's clock "
                            f"starts, its estimator finding the wind (0-{MAX_PRE_ROLL_S:g} s; default 0)")


def from_args(args: argparse.Namespace) -> Mismatch:
    """The :class:`Mismatch` the flags of :func:`add_arguments` ask for; ValueError saying which flag is wrong."""
    plant = PlantSpec(args.plant, wind_mps=args.wind, wind_dir_deg=args.wind_dir, gusts=bool(args.gusts), lag=args.lag)
    return Mismatch(plant, noise=getattr(args, "noise", 0.0), latency_ms=getattr(args, "latency_ms", 0.0),
                    assume_latency_ms=getattr(args, "assume_latency_ms", None), pre_roll_s=getattr(args, "pre_roll", 0.0))
