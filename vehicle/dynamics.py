"""The quadrotor-plus-gimbal dynamics of the paper's Appendix B, written once for the planner and the simulated twin.

Every function here accepts CasADi symbols as well as numbers, so the MPCC and the fake drone
integrate the very same expressions (:data:`F_RK4`). The state and input layout is
:mod:`vehicle.model`'s.
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np

from vehicle.model import (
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


def ode(x, u, mp, dist=None, frame_yaw=None):
    """Continuous-time dynamics dx/dt = f(x, u) (paper Eq. 13-14, with the identified Bebop 2 lag).

    ``dist`` (NDIST = 3, optional): a disturbance the model does not explain, in the world frame:
    horizontal accelerations ``(ax, ay)`` in m/s^2 (wind, drag the model gets wrong) and a
    climb-rate bias in m/s, as the agent's estimator finds it (offset-free MPC).
    ``frame_yaw`` (optional): the heading of the body frame the tilt and the drag act in, where it is
    not the state's own yaw (the planner's: the guess's yaw, see :mod:`agent.mpcc.problem`).
    """
    tau_r, tau_p, k_r, k_p, c_x, c_y = (mp[i] for i in range(NMP))
    yaw = x[YAW] if frame_yaw is None else frame_yaw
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


def rk4(x, u, mp, dt, dist=None, frame_yaw=None):
    """One classical Runge-Kutta step of length dt (input and disturbance held constant over the step)."""
    k1 = ode(x, u, mp, dist, frame_yaw)
    k2 = ode(x + dt / 2 * k1, u, mp, dist, frame_yaw)
    k3 = ode(x + dt / 2 * k2, u, mp, dist, frame_yaw)
    k4 = ode(x + dt * k3, u, mp, dist, frame_yaw)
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


class NumericCall:
    """A CasADi function of dense vector arguments evaluated on NumPy arrays through its buffer interface: the
    same numbers as calling it, without converting every argument to a CasADi matrix (about 5 us a call against
    about 150 us; the twin and the estimator call the model several times a tick). Its first output is returned
    as a new flat array. Each thread has its own buffers."""

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self._local = threading.local()

    def _buffers(self):
        st = getattr(self._local, "st", None)
        if st is None:
            buf, trigger = self.f.buffer()
            args = [np.zeros(self.f.nnz_in(i)) for i in range(self.f.n_in())]
            out = np.zeros(self.f.nnz_out(0))
            for i, a in enumerate(args):
                buf.set_arg(i, memoryview(a))
            buf.set_res(0, memoryview(out))
            st = self._local.st = (buf, trigger, args, out)
        return st

    def __call__(self, *values) -> np.ndarray:
        _buf, trigger, args, out = self._buffers()
        if len(values) != len(args):
            raise TypeError(f"{self.f.name()} takes {len(args)} arguments, got {len(values)}")
        for a, v in zip(args, values):
            a[:] = np.asarray(v, dtype=float).reshape(-1)
        trigger()
        return out.copy()


_STEP = NumericCall(F_RK4)
_STEP_D = NumericCall(F_RK4_D)


def step(x: np.ndarray, u: np.ndarray, mp: np.ndarray, dt_s: float, dist: np.ndarray | None = None) -> np.ndarray:
    """Advance a numeric state by dt_s seconds under input u (and a disturbance): the twin's and the estimator's integrator."""
    if dist is None:
        return _STEP(x, u, mp, dt_s)
    return _STEP_D(x, u, mp, dist, dt_s)
