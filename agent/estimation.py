"""State estimation for one agent: the subjects it films and its own drone (Kalman filters written out).

- :class:`SubjectFilter`: a constant-velocity Kalman filter on a subject's ``[p(3), v(3)]`` from
  position measurements (paper Sec. 3.1); its estimate is extrapolated linearly over the horizon
  to give the planner the subject's predicted positions.
- :class:`DroneEstimator`: the drone's model state (``vehicle.model`` layout) and a slowly
  varying disturbance from its time-stamped measured state and the inputs it was sent, flown
  forward through the planner's own model (offset-free estimation and delay compensation).

Both tolerate missed updates (call :meth:`predict` alone) and ignore non-finite measurements,
counting them in ``.rejected``.
"""

from __future__ import annotations

import math

import numpy as np

from agent.delay import InputHistory, propagate
from bebop_bridge.mapping import unwrap_near
from vehicle.model import NDIST, NMP, NX, PX, PY, PZ, ROLL, VX, VY, YAW

__all__ = ["SubjectFilter", "DroneEstimator"]

# initial standard deviation of an unobserved velocity (m/s)
_SIGMA_V0 = 2.0


def _check_dt(dt_s: float) -> float:
    dt_s = float(dt_s)
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be a positive number, got {dt_s!r}")
    return dt_s


_STEP_TIMES: dict[tuple[int, float], np.ndarray] = {}
"""The times k * dt of a prediction's stages, by (stages, dt)."""


class SubjectFilter:
    """Constant-velocity Kalman filter on a subject's position and velocity, with white-noise acceleration.

    The three axes share one model, one measurement noise and one start, so they share one
    covariance: the filter keeps the state as ``x`` (2, 3) (positions over velocities, a column
    per axis) and one 2x2 ``P`` (position, velocity) of every axis, and runs the textbook
    predict and update (Joseph form) on it: the six-state filter's numbers (a test holds it
    against one) at a fraction of its cost.
    """

    def __init__(self, dt_s: float, position, sigma_meas_m: float = 0.02, sigma_accel: float = 1.0):
        p0 = np.asarray(position, dtype=float).reshape(3)
        if not np.all(np.isfinite(p0)):
            raise ValueError("initial subject position is not finite")
        self.sigma_accel = float(sigma_accel)
        self.r = float(sigma_meas_m) ** 2
        self.x = np.stack([p0, np.zeros(3)])
        self.P = np.diag([self.r, _SIGMA_V0 ** 2])
        self._set_dt(dt_s)
        self.rejected = 0
        self.updates = 0

    def _set_dt(self, dt_s: float) -> None:
        self.dt_s = h = _check_dt(dt_s)
        q = self.sigma_accel ** 2
        self.F = np.array([[1.0, h], [0.0, 1.0]])
        self.Q = q * np.array([[0.25 * h ** 4, 0.5 * h ** 3], [0.5 * h ** 3, h * h]])

    def predict(self, dt_s: float | None = None) -> None:
        """Advance the estimate by one period (dt_s, default the filter's own period)."""
        if dt_s is not None and abs(float(dt_s) - self.dt_s) > 1e-9 * max(1.0, self.dt_s):   # not rounding
            self._set_dt(dt_s)
        F = self.F
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + self.Q

    def update(self, z_position) -> bool:
        """Fuse a position measurement; None is a missed update, non-finite is rejected. True if fused."""
        if z_position is None:
            return False
        z = np.asarray(z_position, dtype=float).reshape(-1)
        if z.shape != (3,) or not np.all(np.isfinite(z)):
            self.rejected += 1
            return False
        P = self.P
        K = P[:, 0] / (P[0, 0] + self.r)            # the gain of every axis (H = [1, 0])
        self.x = self.x + K[:, None] * (z - self.x[0])[None, :]
        A = np.array([[1.0 - K[0], 0.0], [-K[1], 1.0]])   # I - K H
        self.P = A @ P @ A.T + self.r * np.outer(K, K)
        self.updates += 1
        return True

    @property
    def position(self) -> np.ndarray:
        return self.x[0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[1].copy()

    def predict_positions(self, n_steps: int, dt_s: float | None = None) -> np.ndarray:
        """(n_steps+1, 3) positions p + k*dt*v, k = 0..n_steps, from the current estimate (filter unchanged)."""
        dt = self.dt_s if dt_s is None else _check_dt(dt_s)
        key = (int(n_steps), dt)
        steps = _STEP_TIMES.get(key)
        if steps is None:   # k * dt, k = 0..n_steps, as a column (the same for every filter and tick)
            steps = np.arange(int(n_steps) + 1, dtype=float)[:, None] * dt
            steps.flags.writeable = False
            if len(_STEP_TIMES) < 16:
                _STEP_TIMES[key] = steps
        return self.x[0][None, :] + steps * self.x[1][None, :]


class DroneEstimator:
    """The drone's model state and a slowly varying disturbance, from time-stamped measurements and the inputs sent.

    Offset-free: between two measurements the estimate is flown forward through the planner's
    own model (:func:`agent.delay.propagate`) with the inputs in effect (``inputs``, an
    :class:`~agent.delay.InputHistory` the agent fills as it sends them) and the estimated
    disturbance ``d = (ax, ay, vz_bias)``; the measured position and horizontal velocity then
    correct position, velocity and disturbance by a Kalman gain, axis by axis (``[p, v, d]``
    horizontally, one covariance for x and y alike, ``[pz, vz_bias]`` vertically; the covariance on the
    linearised double integrator). The attitude and gimbal angles are taken as measured. A measurement no newer
    than the estimate (a link that reports the same state again, or out of order) is skipped.

    :meth:`state_at` is the delay compensation: the estimate flown on to any later time.
    Each fused measurement's innovation (measured minus predicted position) is ``last_innovation_m``.
    """

    def __init__(self, dt_s: float, x0, mp, *, sigma_pos: float = 0.02, sigma_vel: float = 0.05,
                 sigma_accel: float = 0.5, sigma_dist: float = 0.5, sigma_climb: float = 0.2,
                 sigma_climb_bias: float = 0.05, max_dist=(4.0, 4.0, 0.5)) -> None:
        self.dt_s = _check_dt(dt_s)
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (NX,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be a finite state of length {NX}")
        self.mp = np.asarray(mp, dtype=float).reshape(NMP)
        self.x = x0.copy()
        self.d = np.zeros(NDIST)
        self.t: float | None = None   # the time the estimate describes (None: no measurement yet)
        self.inputs = InputHistory()
        self.R_xy = np.diag([sigma_pos ** 2, sigma_vel ** 2])
        self.R_z = sigma_pos ** 2
        self.sigma_accel, self.sigma_dist = float(sigma_accel), float(sigma_dist)
        self.sigma_climb, self.sigma_climb_bias = float(sigma_climb), float(sigma_climb_bias)
        self.max_dist = np.asarray(max_dist, dtype=float).reshape(NDIST)
        self.P_xy = np.diag([sigma_pos ** 2, sigma_vel ** 2, 1.0])   # of x and of y alike: [p, v, d]
        self.P_z = np.diag([sigma_pos ** 2, 0.1 ** 2])
        self.last_innovation_m = 0.0
        self.rejected = 0
        self.updates = 0
        self.skipped = 0

    def update(self, x_meas, t_meas: float) -> bool:
        """Fuse a measured state (NX,) of time ``t_meas``; None is a missed update, non-finite is rejected. True if fused."""
        if x_meas is None:
            return False
        z = np.asarray(x_meas, dtype=float).reshape(-1)
        if z.shape != (NX,) or not np.all(np.isfinite(z)) or not math.isfinite(t_meas):
            self.rejected += 1
            return False
        if self.t is None:
            self.x, self.t = z.copy(), float(t_meas)
            self.updates += 1
            return True
        h = float(t_meas) - self.t
        if h <= 1e-9:
            self.skipped += 1
            return False
        xp = propagate(self.x, self.t, float(t_meas), self.inputs, self.mp, self.d)
        self.last_innovation_m = float(np.linalg.norm(z[PX:PZ + 1] - xp[PX:PZ + 1]))
        F = np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
        qa, qd = self.sigma_accel ** 2, self.sigma_dist ** 2
        Q = np.array([[h ** 3 / 3 * qa, h * h / 2 * qa, 0.0], [h * h / 2 * qa, h * qa, 0.0], [0.0, 0.0, h * qd]])
        H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        x = xp.copy()
        # x and y share their model, noise and start, hence their covariance and gain: one for both
        P = F @ self.P_xy @ F.T + Q
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + self.R_xy)
        r = np.array([[z[PX] - xp[PX], z[VX] - xp[VX]], [z[PY] - xp[PY], z[VY] - xp[VY]]])
        dx = r @ K.T   # (axis, [p, v, d])
        x[[PX, PY]] += dx[:, 0]
        x[[VX, VY]] += dx[:, 1]
        self.d[:2] += dx[:, 2]
        self.P_xy = (np.eye(3) - K @ H) @ P
        Fz = np.array([[1.0, h], [0.0, 1.0]])
        Pz = Fz @ self.P_z @ Fz.T + np.diag([h * self.sigma_climb ** 2, h * self.sigma_climb_bias ** 2])
        Hz = np.array([[1.0, 0.0]])
        Kz = Pz @ Hz.T / float((Hz @ Pz @ Hz.T)[0, 0] + self.R_z)
        dz = Kz[:, 0] * (z[PZ] - xp[PZ])
        x[PZ] += dz[0]
        self.d[2] += dz[1]
        self.P_z = (np.eye(2) - Kz @ Hz) @ Pz
        self.d = np.clip(self.d, -self.max_dist, self.max_dist)
        x[ROLL:] = z[ROLL:]
        x[YAW] = unwrap_near(z[YAW], xp[YAW])   # onto the estimate's turn
        self.x, self.t = x, float(t_meas)
        self.updates += 1
        return True

    def state_at(self, t: float) -> np.ndarray:
        """The estimate flown on to time ``t`` through the inputs in effect (the estimate itself if ``t`` is not later)."""
        if self.t is None:
            return self.x.copy()
        return propagate(self.x, self.t, float(t), self.inputs, self.mp, self.d)

    @property
    def disturbance_sd(self) -> float:
        """The standard deviation of the horizontal disturbance estimate (m/s^2, either axis): 1 at the start,
        falling as measurements find the push, settling where the process noise holds it (about 0.5 at 20 Hz)."""
        return math.sqrt(max(0.0, float(self.P_xy[2, 2])))

    @property
    def state(self) -> np.ndarray:
        """The estimated state (NX,) at :attr:`t`, in the model's layout."""
        return self.x.copy()
