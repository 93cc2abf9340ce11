"""The quadrotor-plus-gimbal model's layout: state and input vectors, their bounds, the model parameters.

Frames and signs (the planner's world is z-up, yaw counter-clockwise from +x):

- state ``x`` (NX = 10): ``[px, py, pz, vx, vy, roll, pitch, yaw, tilt, pan]``; positions in m,
  world-frame horizontal velocities in m/s, angles in rad.
  ``roll`` > 0 banks right (accelerates towards body -y), ``pitch`` > 0 tilts the nose down
  (accelerates forward, body +x); ``tilt`` > 0 points the camera up; ``pan`` > 0 turns it left
  (counter-clockwise, like yaw). The camera's heading is ``yaw + pan``.
- input ``u`` (NU = 6): ``[vz, roll_cmd, pitch_cmd, yaw_rate, tilt_rate, pan_rate]``
  (m/s, rad, rad, rad/s, rad/s, rad/s), the Bebop 2's piloting inputs.
- model parameters ``mp`` (NMP = 6): ``[tau_roll, tau_pitch, gain_roll, gain_pitch, drag_x, drag_y]``
  (first-order attitude response ``d roll/dt = (gain*roll_cmd - roll)/tau`` identified for a
  Bebop 2, and body-frame linear drag in 1/s).

CasADi-free, so that a link, a message or a report can be handled without the solver: the
dynamics themselves (paper Appendix B) are in :mod:`vehicle.dynamics`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from vehicle.spec import VehicleSpec

NX = 10
NU = 6
NMP = 6
NDIST = 3
"""The disturbance the estimator finds and the planner carries: world-frame ``(ax, ay)`` m/s^2 and a climb-rate bias m/s."""
GRAVITY = 9.81

# state indices
PX, PY, PZ, VX, VY, ROLL, PITCH, YAW, TILT, PAN = range(NX)
# input indices
U_VZ, U_ROLL, U_PITCH, U_YAW_RATE, U_TILT_RATE, U_PAN_RATE = range(NU)

STATE_NAMES = ("px", "py", "pz", "vx", "vy", "roll", "pitch", "yaw", "tilt", "pan")
INPUT_NAMES = ("vz", "roll_cmd", "pitch_cmd", "yaw_rate", "tilt_rate", "pan_rate")


def model_params(vehicle: VehicleSpec) -> np.ndarray:
    """The model-parameter vector ``mp`` from a shot's ``[vehicle]`` table."""
    return np.array(
        [vehicle.tau_roll, vehicle.tau_pitch, vehicle.gain_roll, vehicle.gain_pitch, vehicle.drag_x, vehicle.drag_y],
        dtype=float,
    )


def input_bounds(vehicle: VehicleSpec) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds on ``u`` from the vehicle limits."""
    ub = np.array(
        [vehicle.max_vz, vehicle.max_tilt, vehicle.max_tilt, vehicle.max_yaw_rate, vehicle.max_gimbal_rate, vehicle.max_gimbal_rate]
    )
    return -ub, ub


def state_bounds(vehicle: VehicleSpec) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds on ``x`` (position and yaw free but for the height band)."""
    inf = np.inf
    roll_max = vehicle.gain_roll * vehicle.max_tilt * 1.05
    pitch_max = vehicle.gain_pitch * vehicle.max_tilt * 1.05
    lb = np.array([-inf, -inf, vehicle.z_min, -vehicle.max_speed, -vehicle.max_speed, -roll_max, -pitch_max, -inf,
                   vehicle.gimbal_tilt_min, -vehicle.gimbal_pan_max])
    ub = np.array([inf, inf, vehicle.z_max, vehicle.max_speed, vehicle.max_speed, roll_max, pitch_max, inf,
                   vehicle.gimbal_tilt_max, vehicle.gimbal_pan_max])
    return lb, ub


def hover_state(position: ArrayLike, yaw: float = 0.0, tilt: float = 0.0) -> np.ndarray:
    """A drone at rest at ``position`` with the given yaw and camera tilt."""
    x = np.zeros(NX)
    x[PX:PZ + 1] = position
    x[YAW] = yaw
    x[TILT] = tilt
    return x
