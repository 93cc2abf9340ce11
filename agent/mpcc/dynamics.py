"""The quadrotor-plus-gimbal dynamics of the paper's Appendix B, written once for the planner and the simulated twin.

Every function here accepts CasADi symbols as well as numbers, so the MPCC and the fake drone
integrate the very same expressions (:data:`F_RK4`). The state and input layout is
:mod:`agent.mpcc.model`'s.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from agent.mpcc.model import (
    GRAVITY,
    NDIST,
    NMP,
    NU,
    NX,
    PITCH,
    ROLL,
    U_PAN_RATE,
    U_PITCH,
    U_ROLL,
    U_TILT_RATE,
    U_VZ,
    U_YAW_RATE,
    VX,
    VY,
    YAW,
)


def ode(x, u, mp, dist=None):
    """Continuous-time dynamics dx/dt = f(x, u) (paper Eq. 13-14, with the identified Bebop 2 lag).

    ``dist`` (NDIST = 3, optional): a disturbance the model does not explain, in the world frame:
    horizontal accelerations ``(ax, ay)`` in m/s^2 (wind, drag the model gets wrong) and a
    climb-rate bias in m/s, as the agent's estimator finds it (offset-free MPC).
    """
    tau_r, tau_p, k_r, k_p, c_x, c_y = (mp[i] for i in range(NMP))
    yaw = x[YAW]
    cy, sy = ca.cos(yaw), ca.sin(yaw)
    vx, vy = x[VX], x[VY]
    # horizontal velocity in the yaw-only body frame
    vbx = cy * vx + sy * vy
    vby = -sy * vx + cy * vy
    abx = GRAVITY * ca.tan(x[PITCH]) - c_x * vbx
    aby = -GRAVITY * ca.tan(x[ROLL]) - c_y * vby
    ax = cy * abx - sy * aby
    ay = sy * abx + cy * aby
    vz = u[U_VZ]
    if dist is not None:
        ax, ay, vz = ax + dist[0], ay + dist[1], vz + dist[2]
    return ca.vertcat(
        vx,
        vy,
        vz,
        ax,
        ay,
        (k_r * u[U_ROLL] - x[ROLL]) / tau_r,
        (k_p * u[U_PITCH] - x[PITCH]) / tau_p,
        u[U_YAW_RATE],
        u[U_TILT_RATE],
        u[U_PAN_RATE],
    )


def rk4(x, u, mp, dt, dist=None):
    """One classical Runge-Kutta step of length dt (input and disturbance held constant over the step)."""
    k1 = ode(x, u, mp, dist)
    k2 = ode(x + dt / 2 * k1, u, mp, dist)
    k3 = ode(x + dt / 2 * k2, u, mp, dist)
    k4 = ode(x + dt * k3, u, mp, dist)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _make_step_function() -> ca.Function:
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    mp = ca.SX.sym("mp", NMP)
    dt = ca.SX.sym("dt")
    return ca.Function("F_rk4", [x, u, mp, dt], [rk4(x, u, mp, dt)], ["x", "u", "mp", "dt"], ["x_next"])


def _make_disturbed_step_function() -> ca.Function:
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    mp = ca.SX.sym("mp", NMP)
    d = ca.SX.sym("d", NDIST)
    dt = ca.SX.sym("dt")
    return ca.Function("F_rk4_d", [x, u, mp, d, dt], [rk4(x, u, mp, dt, d)], ["x", "u", "mp", "d", "dt"], ["x_next"])


F_RK4 = _make_step_function()
F_RK4_D = _make_disturbed_step_function()


def step(x: np.ndarray, u: np.ndarray, mp: np.ndarray, dt_s: float, dist: np.ndarray | None = None) -> np.ndarray:
    """Advance a numeric state by dt_s seconds under input u (and a disturbance): the twin's and the estimator's integrator."""
    if dist is None:
        return np.asarray(F_RK4(x, u, mp, dt_s)).reshape(NX)
    return np.asarray(F_RK4_D(x, u, mp, dist, dt_s)).reshape(NX)
