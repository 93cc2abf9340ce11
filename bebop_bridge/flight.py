"""A simulated Bebop 2's flying-state machine (take-off, hover/fly, landing, emergency) around the simulated twin, without I/O or clock.

Both the fake link and the ARSDK3 emulator fly this, so the two behave alike. Timing follows a
real Bebop loosely: take-off climbs at the vertical speed limit to ``takeoff_height_m`` above the
ground, landing descends at ``descent_mps``, an emergency cuts the motors and the drone falls.
"""

from __future__ import annotations

import math

import numpy as np

from bebop_bridge.arsdk import FlyingState
from bebop_bridge.plant import PlantSpec, make_plant
from bebop_bridge.safety import sanitize_inputs
from vehicle import model

__all__ = ["FlightSim", "AIRBORNE", "GROUND_EPS_M"]

AIRBORNE = frozenset({FlyingState.HOVERING, FlyingState.FLYING})
GROUND_EPS_M = 0.02
_FLYING_INPUT_EPS = 1e-3
_FLYING_SPEED_MPS = 0.1
TAKEOFF_TOLERANCE_M = 0.03
"""A take-off on a physical plant ends this close below its height."""


class FlightSim:
    """The twin plus a flying state; piloting inputs move it only while hovering or flying.

    A start state above the ground (``x0[PZ] > ground_z + GROUND_EPS_M``) starts hovering,
    otherwise landed. Gimbal angles saturate at the vehicle's limits, as the drone's do.
    """

    def __init__(
        self,
        x0,
        vehicle,
        *,
        noise_std: float = 0.0,
        seed: int = 0,
        ground_z: float = 0.0,
        takeoff_height_m: float = 1.0,
        descent_mps: float | None = None,
        plant: PlantSpec | None = None,
    ) -> None:
        if not takeoff_height_m > 0:
            raise ValueError("takeoff_height_m must be positive")
        self.vehicle = vehicle
        self.plant = plant if plant is not None else PlantSpec()
        self.twin = make_plant(self.plant, x0, vehicle, noise_std=noise_std, seed=seed, ground_z=ground_z)
        self.ground_z = float(ground_z)
        self.takeoff_height_m = float(takeoff_height_m)
        self.descent_mps = float(descent_mps) if descent_mps is not None else 0.5 * float(vehicle.max_vz)
        self.flying_state = FlyingState.HOVERING if self.twin.x[model.PZ] > ground_z + GROUND_EPS_M else FlyingState.LANDED
        self.vz = 0.0  # last vertical speed, m/s (the model has no vz state)
        self.t = 0.0
        self._target_z = self.twin.x[model.PZ]
        self._fall_v = 0.0
        # the ideal twin climbs to the take-off height exactly; a physical plant's climb-rate loop settles near it
        self._arrive_m = 1e-6 if self.plant.ideal else TAKEOFF_TOLERANCE_M

    # ------------------------------------------------------------------ commands
    def takeoff(self) -> bool:
        """Start a take-off if landed; returns whether the command was accepted."""
        if self.flying_state != FlyingState.LANDED:
            return False
        self.flying_state = FlyingState.TAKINGOFF
        self._target_z = self.twin.x[model.PZ] + self.takeoff_height_m
        return True

    def land(self) -> bool:
        """Start landing if in the air (a take-off in progress is cancelled)."""
        if self.flying_state not in (FlyingState.TAKINGOFF, FlyingState.HOVERING, FlyingState.FLYING):
            return False
        self.flying_state = FlyingState.LANDING
        return True

    def emergency(self) -> bool:
        """Cut the motors if they run; returns whether anything changed."""
        if self.flying_state in (FlyingState.LANDED, FlyingState.EMERGENCY):
            return False
        self.flying_state = FlyingState.EMERGENCY
        self._fall_v = 0.0
        return True

    @property
    def airborne(self) -> bool:
        return self.flying_state in AIRBORNE

    @property
    def state(self) -> np.ndarray:
        """The true state (a copy)."""
        return self.twin.state

    def measure(self) -> np.ndarray:
        return self.twin.measure()

    # ------------------------------------------------------------------ dynamics
    def step(self, u, dt_s: float) -> np.ndarray:
        """Fly ``dt_s`` seconds; ``u`` is used as given while airborne, only its gimbal rates otherwise."""
        u = sanitize_inputs(u)
        z0 = float(self.twin.x[model.PZ])
        fs = self.flying_state
        gimbal_only = np.zeros(model.NU)
        gimbal_only[model.U_TILT_RATE:] = u[model.U_TILT_RATE:]
        if fs in AIRBORNE:
            self.twin.apply(u, dt_s)
            moving = bool(np.any(np.abs(u[:model.U_TILT_RATE]) > _FLYING_INPUT_EPS)) or (
                math.hypot(self.twin.x[model.VX], self.twin.x[model.VY]) > _FLYING_SPEED_MPS
            )
            self.flying_state = FlyingState.FLYING if moving else FlyingState.HOVERING
        elif fs == FlyingState.TAKINGOFF:
            uc = gimbal_only.copy()
            uc[model.U_VZ] = min(self.vehicle.max_vz, (self._target_z - z0) / dt_s)
            self.twin.apply(uc, dt_s)
            if self.twin.x[model.PZ] >= self._target_z - self._arrive_m:
                self.flying_state = FlyingState.HOVERING
        elif fs == FlyingState.LANDING:
            uc = gimbal_only.copy()
            uc[model.U_VZ] = -self.descent_mps
            self.twin.apply(uc, dt_s)
            if self.twin.x[model.PZ] <= self.ground_z + 1e-6:
                self._touch_down()
        elif fs == FlyingState.EMERGENCY:
            self._fall_v += model.GRAVITY * dt_s
            self.twin.fall(dt_s, self._fall_v)
            if self.twin.x[model.PZ] <= self.ground_z:
                self._touch_down()
        else:  # landed (or a state this simulation never enters): motors idle, gimbal free
            self.twin.rest(gimbal_only, dt_s)
        self.twin.clamp_gimbal()
        self.vz = (float(self.twin.x[model.PZ]) - z0) / dt_s if dt_s > 0 else 0.0
        self.t += dt_s
        return self.twin.state

    def _touch_down(self) -> None:
        self.twin.touch_down(self.ground_z)
        self._fall_v = 0.0
        self.flying_state = FlyingState.LANDED
