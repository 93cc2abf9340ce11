"""The simulated twin of a drone: integrates the planner's own dynamics model from the inputs it receives.

This is the fake drone behind ``fake://`` links and the in-process simulator. It knows nothing
of the planner: it takes inputs, clips them to the vehicle's limits as the real drone does,
integrates :data:`vehicle.dynamics.F_RK4`, stops at the ground, and reports its state
(optionally with measurement noise).
"""

from __future__ import annotations

import numpy as np

from bebop_bridge.safety import sanitize_inputs
from vehicle import dynamics, model
from vehicle.spec import VehicleSpec


class SimulatedDrone:
    """A drone in simulation: true state, inputs clipped to the vehicle limits, ground at z = ground_z."""

    def __init__(self, x0, vehicle: VehicleSpec, *, noise_std: float = 0.0, seed: int = 0, ground_z: float = 0.0):
        self.x = np.array(x0, dtype=float).reshape(model.NX)
        self.vehicle = vehicle
        self.mp = model.model_params(vehicle)
        self.lbu, self.ubu = model.input_bounds(vehicle)
        self.noise_std = float(noise_std)
        self.ground_z = float(ground_z)
        self._rng = np.random.default_rng(seed)
        self.t = 0.0

    @property
    def state(self) -> np.ndarray:
        """The true state (a copy)."""
        return self.x.copy()

    def apply(self, u, dt_s: float) -> np.ndarray:
        """Fly input u for dt_s seconds; non-finite inputs are treated as hover. Returns the new true state."""
        u = np.clip(sanitize_inputs(u), self.lbu, self.ubu)
        x = dynamics.step(self.x, u, self.mp, dt_s)
        if x[model.PZ] < self.ground_z:  # on the ground: no sinking, no sliding
            x[model.PZ] = self.ground_z
            x[model.VX:model.VY + 1] = 0.0
        self.x = x
        self.t += dt_s
        return self.state

    def rest(self, u, dt_s: float) -> np.ndarray:
        """On the ground with the motors idle: the model flies the input as given (gimbal rates only, from the flight state machine)."""
        return self.apply(u, dt_s)

    def touch_down(self, ground_z: float) -> None:
        x = self.x
        x[model.PZ] = ground_z
        x[model.VX] = x[model.VY] = 0.0
        x[model.ROLL] = x[model.PITCH] = 0.0

    def fall(self, dt_s: float, fall_speed: float) -> None:
        """Motors cut: the body drops at ``fall_speed`` and drifts with its horizontal velocity."""
        x = self.x
        x[model.PZ] -= fall_speed * dt_s
        x[model.PX] += x[model.VX] * dt_s
        x[model.PY] += x[model.VY] * dt_s
        self.t += dt_s

    def clamp_gimbal(self) -> None:
        """Gimbal angles saturate at the vehicle's limits, as the drone's do."""
        v, x = self.vehicle, self.x
        x[model.TILT] = min(max(x[model.TILT], v.gimbal_tilt_min), v.gimbal_tilt_max)
        x[model.PAN] = min(max(x[model.PAN], -v.gimbal_pan_max), v.gimbal_pan_max)

    def measure(self) -> np.ndarray:
        """What the drone reports: its state, with Gaussian noise on positions and velocities if configured."""
        z = self.x.copy()
        if self.noise_std > 0:
            z[: model.VY + 1] += self._rng.normal(0.0, self.noise_std, model.VY + 1)
        return z
