"""Holding a drone still at a point before the shot starts (no I/O): the input a position hold sends.

On a set the drones take off and hover at their starts before the director calls action; the
wind pushes them all the while, so their estimators (:class:`agent.estimation.DroneEstimator`)
have found the push by the time the shot's clock starts, and the first plan leans into it
instead of being blown downwind while the estimate converges. :func:`hold_input` is that
hover: a proportional-derivative hold on the (delay-compensated) estimate, leaning into the
estimated disturbance through the planner's own trim (:func:`agent.mpcc.problem.hover_trim`'s
closed form), the heading held, the gimbal still, everything inside the vehicle's limits. The
simulator flies it before the shot when asked (``skyrail sim|eval --pre-roll S``:
:meth:`agent.step.DroneLoop.pre_roll`).

With the drone at rest on its point and no disturbance the input is exactly zero: on the
planner's own twin a hold changes nothing.
"""

from __future__ import annotations

import math

import numpy as np

from vehicle import model
from vehicle.spec import VehicleSpec

__all__ = ["HOLD_GAINS", "PRE_ROLL_S", "hold_input"]

PRE_ROLL_S = 5.0
"""A pre-roll long enough for a steady wind (s): a wind that starts with it blows the drone
0.5 m downwind while the estimator finds the push (90 % within 1.5 s); at a Bebop's 12 degree tilt limit, 5 m/s
takes 10 degrees to hold against, and the 2 left bring it back within about 12 cm by the shot's start."""

HOLD_GAINS = (2.5, 3.0, 1.0, 1.5)
"""(position 1/s^2, velocity 1/s, height 1/s, heading 1/s): a hold damped against the attitude lag."""


def hold_input(x, dist, goal, yaw_goal: float, mp, vehicle: VehicleSpec, gains=HOLD_GAINS) -> np.ndarray:
    """The input (NU,) that brings the state ``x`` (NX,) to rest at ``goal`` (3,) heading ``yaw_goal``.

    ``dist`` (NDIST,): the estimated disturbance (world-frame push m/s^2, climb-rate bias m/s);
    ``mp``: the model parameters; ``vehicle``: the shot's ``[vehicle]`` table (its limits)."""
    x = np.asarray(x, dtype=float).reshape(model.NX)
    d = np.asarray(dist, dtype=float).reshape(model.NDIST)
    g = np.asarray(goal, dtype=float).reshape(3)
    kp, kd, kz, kyaw = gains
    a = kp * (g[:2] - x[[model.PX, model.PY]]) - kd * x[[model.VX, model.VY]]
    a_max = model.GRAVITY * math.tan(0.8 * float(vehicle.max_tilt) * min(mp[2], mp[3]))
    n = float(np.hypot(a[0], a[1]))
    if n > a_max:
        a = a * (a_max / n)
    need = d[:2] - a   # the push a lean must cancel, less the acceleration wanted
    yaw = float(x[model.YAW])
    cy, sy = math.cos(yaw), math.sin(yaw)
    bx, by = cy * need[0] + sy * need[1], -sy * need[0] + cy * need[1]
    u = np.zeros(model.NU)
    u[model.U_ROLL] = math.atan(by / model.GRAVITY) / mp[2]
    u[model.U_PITCH] = math.atan(-bx / model.GRAVITY) / mp[3]
    tilt = float(np.hypot(u[model.U_ROLL], u[model.U_PITCH]))
    if tilt > vehicle.max_tilt:
        u[[model.U_ROLL, model.U_PITCH]] *= vehicle.max_tilt / tilt
    u[model.U_VZ] = float(np.clip(kz * (g[2] - x[model.PZ]) - d[2], -vehicle.max_vz, vehicle.max_vz))
    dyaw = math.remainder(float(yaw_goal) - yaw, math.tau)
    u[model.U_YAW_RATE] = float(np.clip(kyaw * dyaw, -vehicle.max_yaw_rate, vehicle.max_yaw_rate))
    return u
