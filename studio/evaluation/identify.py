"""``skyrail identify``: fly excitation manoeuvres on a plant and fit the planner model's parameters by least squares.

The planner's model (paper Appendix B, :mod:`vehicle.dynamics`) has six parameters a shot's
``[vehicle]`` table sets: the first-order attitude response ``d roll/dt = (gain * roll_cmd - roll) / tau``
(and pitch), and body-frame linear drag ``a = g tan(pitch) - drag_x * v`` (and roll, y). This
command flies a seeded pseudo-random sequence of tilt steps (with yaw turns and climbs, so that
the body and world frames differ) through a ``fake://`` link on the chosen plant, records what
the link measures, and fits:

- each tilt axis as the sampled first-order system ``angle[k+1] = a angle[k] + b cmd[k]``
  (``tau = -dt / ln a``, ``gain = b / (1 - a)``);
- each drag coefficient from the body-frame acceleration the tilt does not explain.

It prints the fit (each parameter, the default, the fitted value, the fit's R^2) and writes a
``[vehicle]`` table. The fitting functions are pure and tested on the ideal twin, whose
parameters they must find again.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from bebop_bridge import plant
from bebop_bridge.fake import FakeLink
from bebop_bridge.plant import from_args
from protocol.shell import EXIT_BAD_INPUT, EXIT_FAILED
from protocol.shot import Vehicle
from vehicle import model

__all__ = ["Fit", "excitation", "fit_first_order", "fit_drag", "identify", "add_arguments", "run"]

DT_S = 0.05
TILT_AMPLITUDE = 0.12       # rad: steps well inside a Bebop 2's tilt limit
HOLD_S = (0.3, 1.2)         # each step held this long (uniform)


@dataclass(frozen=True)
class Fit:
    """One fitted parameter: its value and how well the model explains the data (R^2 of the regression)."""

    name: str
    value: float
    r2: float


def excitation(seconds: float, *, dt: float = DT_S, seed: int = 0) -> np.ndarray:
    """Inputs (ticks x NU): independent pseudo-random tilt steps, slow yaw turns and climbs, back to level."""
    rng = np.random.default_rng(seed)
    n = round(seconds / dt)
    u = np.zeros((n, model.NU))
    for channel, amplitude in ((model.U_ROLL, TILT_AMPLITUDE), (model.U_PITCH, TILT_AMPLITUDE),
                               (model.U_YAW_RATE, 0.4), (model.U_VZ, 0.3)):
        k = 0
        while k < n:
            hold = max(1, round(rng.uniform(*HOLD_S) / dt))
            value = rng.uniform(-amplitude, amplitude)
            u[k:k + hold, channel] = value          # each step and then its opposite: the drone comes back
            u[k + hold:k + 2 * hold, channel] = -value
            k += 2 * hold
    return u


def _r2(y: np.ndarray, residual: np.ndarray) -> float:
    ss = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - float(np.sum(residual ** 2)) / ss if ss > 0 else 0.0


def _simulate_first_order(a: float, b: float, cmd: np.ndarray, y0: float) -> np.ndarray:
    out = np.empty(len(cmd) + 1)
    out[0] = y0
    for k, c in enumerate(cmd):
        out[k + 1] = a * out[k] + b * c
    return out


def fit_first_order(cmd: np.ndarray, angle: np.ndarray, dt: float) -> tuple[float, float, float]:
    """``(tau, gain, r2)`` of ``angle[k+1] = a angle[k] + b cmd[k]`` (cmd[k] held over step k).

    Fitted on the simulation error (the model run from the first sample on the commands alone, as the
    planner runs it over its horizon), started from the one-step least-squares solution; R^2 of that
    simulation against the measured angle."""
    cmd, angle = np.asarray(cmd, float), np.asarray(angle, float)
    if len(angle) != len(cmd) + 1 or len(cmd) < 10:
        raise ValueError("fit_first_order: angle has one sample more than cmd, and at least 10 steps")
    A = np.column_stack([angle[:-1], cmd])
    (a0, b0), *_ = np.linalg.lstsq(A, angle[1:], rcond=None)
    if not 0 < a0 < 1:
        raise ValueError(f"the attitude response is not a stable first-order lag (a = {a0:.3f})")
    sol = least_squares(lambda p: _simulate_first_order(p[0], p[1], cmd, angle[0]) - angle, x0=[a0, b0],
                        bounds=([1e-6, -np.inf], [1 - 1e-9, np.inf]))
    a, b = (float(v) for v in sol.x)
    tau = -dt / math.log(a)
    gain = b / (1 - a)
    return float(tau), float(gain), _r2(angle, sol.fun)


def fit_drag(states: np.ndarray, dt: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((drag_x, r2_x), (drag_y, r2_y))`` from measured states (ticks+1 x NX): the body-frame acceleration
    that ``g tan(pitch)`` (``-g tan(roll)``) does not explain, regressed on the body-frame velocity."""
    x = np.asarray(states, float)
    mid = 0.5 * (x[1:] + x[:-1])
    acc = np.diff(x[:, [model.VX, model.VY]], axis=0) / dt
    cy, sy = np.cos(mid[:, model.YAW]), np.sin(mid[:, model.YAW])
    abx = cy * acc[:, 0] + sy * acc[:, 1]
    aby = -sy * acc[:, 0] + cy * acc[:, 1]
    vbx = cy * mid[:, model.VX] + sy * mid[:, model.VY]
    vby = -sy * mid[:, model.VX] + cy * mid[:, model.VY]
    out = []
    for a_body, v_body, tilt in ((abx, vbx, model.GRAVITY * np.tan(mid[:, model.PITCH])),
                                 (aby, vby, -model.GRAVITY * np.tan(mid[:, model.ROLL]))):
        y = a_body - tilt
        c = -float(v_body @ y) / float(v_body @ v_body)
        out.append((c, _r2(a_body, a_body - (tilt - c * v_body))))
    return out[0], out[1]


def identify(mismatch, *, seconds: float = 60.0, seed: int = 0, vehicle=None) -> tuple[list[Fit], dict]:
    """Fly the excitation on the mismatch's plant (through a lockstep ``fake://`` link) and fit; returns the fits
    and the flight's record (``inputs``, ``measured`` states)."""
    vehicle = vehicle or Vehicle()
    u = excitation(seconds, seed=seed)
    link = FakeLink(vehicle, dt_s=DT_S, x0=model.hover_state((0.0, 0.0, 6.0)), plant=mismatch.plant,
                    noise_std=mismatch.noise, latency_s=mismatch.latency_ms / 1e3, seed=seed)
    link.connect()
    measured = [link.state().x]
    try:
        for uk in u:
            link.send_inputs(uk)
            link.advance(DT_S)
            measured.append(link.state().x)
    finally:
        link.close()
    xs = np.array(measured)
    applied = np.clip(u, *model.input_bounds(vehicle))
    tau_r, gain_r, r2_r = fit_first_order(applied[:, model.U_ROLL], xs[:, model.ROLL], DT_S)
    tau_p, gain_p, r2_p = fit_first_order(applied[:, model.U_PITCH], xs[:, model.PITCH], DT_S)
    (drag_x, r2_x), (drag_y, r2_y) = fit_drag(xs, DT_S)
    fits = [Fit("tau_roll", tau_r, r2_r), Fit("tau_pitch", tau_p, r2_p), Fit("gain_roll", gain_r, r2_r),
            Fit("gain_pitch", gain_p, r2_p), Fit("drag_x", drag_x, r2_x), Fit("drag_y", drag_y, r2_y)]
    return fits, {"inputs": applied, "measured": xs}


def vehicle_table(fits: list[Fit], *, comment: str = "") -> str:
    """The fitted values as a shot's ``[vehicle]`` table (TOML)."""
    lines = [f"# {comment}"] if comment else []
    lines.append("[vehicle]")
    lines += [f"{f.name} = {f.value:.4f}" for f in fits]
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the excitation flight, s (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the excitation, the noise and the gusts (default 0)")
    parser.add_argument("--out", default=None, metavar="FILE.toml", help="also write the [vehicle] table to this file")
    plant.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    try:
        mismatch = from_args(args)
        if not (math.isfinite(args.seconds) and 10 <= args.seconds <= 3600):
            raise ValueError(f"--seconds: from 10 to 3600, got {args.seconds:g}")
    except ValueError as exc:
        print(f"skyrail identify: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        fits, _ = identify(mismatch, seconds=args.seconds, seed=args.seed)
    except ValueError as exc:
        print(f"skyrail identify: the fit failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    default = Vehicle()
    desc = ", ".join(f"{k} {v}" for k, v in mismatch.metrics().items() if k != "name" and v not in (0.0, False, ""))
    print(f"skyrail identify: {args.seconds:g} s of excitation on {mismatch.plant.name}" + (f" ({desc})" if desc else ""))
    print(f"  {'parameter':<11} {'default':>8} {'fitted':>8} {'change':>7} {'fit R2':>7}")
    for f in fits:
        d = getattr(default, f.name)
        print(f"  {f.name:<11} {d:8.4f} {f.value:8.4f} {100 * (f.value - d) / d:+6.0f}% {f.r2:7.3f}")
    table = vehicle_table(fits, comment=f"skyrail identify on {mismatch.plant.name}, {args.seconds:g} s, seed {args.seed}")
    if args.out:
        Path(args.out).write_text(table, encoding="utf-8")
        print(f"[vehicle] table: {args.out}")
    else:
        print(table, end="")
    return 0
