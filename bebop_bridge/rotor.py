"""An independent flight physics: rotorpy's multirotor (rigid body, rotor dynamics, drag, wind) with a Bebop-2-like autopilot.

The planner's inputs ``[vz, roll_cmd, pitch_cmd, yaw_rate, tilt_rate, pan_rate]`` go through a
small inner loop, as a Bebop 2's firmware takes them from PCMD:

- roll and pitch: clipped to the firmware's tilt limit (``vehicle.max_tilt``, the MaxTilt setting),
  shaped by a first-order reference filter (:data:`ATTITUDE_TAU_S`, times the plant's ``lag``),
  and tracked by rotorpy's own attitude controller (``cmd_ctatt``: collective thrust and attitude);
- vertical speed: a proportional-integral loop on the climb rate (:data:`VZ_GAIN`, :data:`VZ_INTEGRAL_GAIN`)
  sets the collective thrust, divided by the tilt's cosine so that a bank does not sink the drone;
- yaw: the yaw rate integrated into the attitude's heading;
- gimbal: the camera's tilt and pan follow their rate commands through a first-order lag
  (:data:`GIMBAL_TAU_S`), rate- and angle-limited.

rotorpy's model is not the planner's: its attitude is second order (rotor lag plus the attitude
loop), its drag is rotor drag plus quadratic parasitic drag, and wind enters through the airspeed.
The controller runs at 1/:data:`SUBSTEP_S`, rotorpy integrates each sub-step (:data:`INTEGRATOR`).

Bebop 2 parameters (:data:`BEBOP2`) are from public sources, cited where they are set: mass and
geometry from Parrot's specification (500 g), inertia, rotor thrust and moment constants, rotor
lag, rotor drag and the rotors' positions from BebopS (G. Silano, P. Oppido and L. Iannelli's Gazebo
model of the Parrot Bebop 2, github.com/gsilano/BebopS, urdf/bebop_base.urdf.xacro and
resource/bebop.yaml). The hull's parasitic drag is an estimate, said so where it is set.
"""

from __future__ import annotations

import math

import numpy as np

from bebop_bridge.safety import sanitize_inputs
from vehicle import model
from vehicle.spec import VehicleSpec

__all__ = ["BEBOP2", "ATTITUDE_TAU_S", "VZ_GAIN", "VZ_INTEGRAL_GAIN", "GIMBAL_TAU_S", "SUBSTEP_S", "Autopilot", "Gusts", "RotorpyDrone",
           "euler_to_quat", "quat_to_euler"]

_K_THRUST = 8.54858e-06     # N/(rad/s)^2, BebopS motor_constant
_ROTOR_X_FRONT, _ROTOR_X_BACK, _ROTOR_Y = 0.08440513, -0.06853580, 0.09784210   # m, BebopS rotor origins

BEBOP2: dict = {
    # inertial: 500 g (Parrot's specification of the Bebop 2); inertia from BebopS
    "mass": 0.500, "Ixx": 0.00389, "Iyy": 0.00389, "Izz": 0.0078, "Ixy": 0.0, "Ixz": 0.0, "Iyz": 0.0,
    # geometry (body frame x forward, y left, z up): the rotors' hubs, BebopS; the spin directions alternate
    "num_rotors": 4,
    "rotor_pos": {
        "r1": np.array([_ROTOR_X_FRONT, -_ROTOR_Y, 0.0]),
        "r2": np.array([_ROTOR_X_FRONT, _ROTOR_Y, 0.0]),
        "r3": np.array([_ROTOR_X_BACK, _ROTOR_Y, 0.0]),
        "r4": np.array([_ROTOR_X_BACK, -_ROTOR_Y, 0.0]),
    },
    "rotor_directions": np.array([1, -1, 1, -1]),
    "rI": np.zeros(3),
    # parasitic (quadratic) drag of the hull, N/(m/s)^2: an estimate for a 0.03 m^2 frontal area (not measured)
    "c_Dx": 0.01, "c_Dy": 0.01, "c_Dz": 0.02,
    # rotors: thrust and yaw-moment constants (BebopS moment_constant 0.016 m times the thrust constant), rotor drag
    # (BebopS rotor_drag_coefficient) as rotorpy's H-force coefficient, the same for the induced inflow
    "k_eta": _K_THRUST, "k_m": 0.016 * _K_THRUST, "k_d": 8.06428e-05, "k_z": 8.06428e-05, "k_h": 0.0, "k_flap": 0.0,
    # motors: BebopS time constant and top speed
    "tau_m": 0.0125, "rotor_speed_min": 0.0, "rotor_speed_max": 1475.0, "motor_noise_std": 0.0,
    # the attitude loop (rotorpy's cmd_ctatt PD, per unit inertia): about 20 rad/s, damping 0.9
    "kp_att": 400.0, "kd_att": 36.0,
}

HOVER_ROTOR_SPEED = math.sqrt(BEBOP2["mass"] * model.GRAVITY / (BEBOP2["num_rotors"] * _K_THRUST))
ATTITUDE_TAU_S = 0.20
"""The firmware's shaping of a commanded roll or pitch (first order). A real Bebop 2 answers a tilt command
in about 0.23 s (the planner's identified model); 0.20 s plus the attitude loop's own lag is near that,
not equal to it: the planner is not told the plant's model."""
VZ_GAIN = 4.0
"""1/s: the climb-rate loop's gain (collective thrust from the climb-rate error)."""
VZ_INTEGRAL_GAIN = 2.0
"""1/s^2: its integral gain (the climb rate holds against drag and a mass the loop does not know)."""
VZ_INTEGRAL_MAX = 3.0
"""m/s^2: the most the integral adds or takes away."""
THRUST_RANGE_G = (0.3, 2.0)
"""The collective thrust's range, in multiples of the weight."""
GIMBAL_TAU_S = 0.05
"""The camera gimbal's rate response (a Bebop 2's camera is digitally stabilised: fast)."""
SUBSTEP_S = 0.01
"""The autopilot's and rotorpy's step (100 Hz, rotorpy's own default rate)."""
INTEGRATOR = "RK23"
"""scipy's integrator for each sub-step, error-controlled, started on the whole sub-step: about 4 evaluations
of rotorpy's dynamics a sub-step instead of 8 with its default (RK45 and a step-size search), the same
trajectories to well under a millimetre over a shot's seconds."""


def euler_to_quat(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """The scalar-last quaternion ``[x, y, z, w]`` of R = Rz(yaw) Ry(pitch) Rx(roll) (z up, body x forward, y left)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return np.array([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ])


def quat_to_euler(q) -> tuple[float, float, float]:
    """``(yaw, pitch, roll)`` of a scalar-last quaternion (the inverse of :func:`euler_to_quat`)."""
    x, y, z, w = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return yaw, pitch, roll


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Autopilot:
    """The Bebop-like inner loop: planner inputs to rotorpy's collective thrust and attitude (pure, no rotorpy).

    Angles follow the planner's signs: roll > 0 banks right, pitch > 0 noses down, yaw counter-clockwise,
    which are rotorpy's (body x forward, y left, z up) Z-Y-X Euler angles.
    """

    def __init__(self, vehicle: VehicleSpec, *, yaw: float = 0.0, roll: float = 0.0, pitch: float = 0.0, lag: float = 1.0,
                 mass: float = BEBOP2["mass"]) -> None:
        self.max_tilt = float(vehicle.max_tilt)
        self.max_vz = float(vehicle.max_vz)
        self.max_yaw_rate = float(vehicle.max_yaw_rate)
        self.tau = ATTITUDE_TAU_S * float(lag)
        self.mass = float(mass)
        self.roll_ref, self.pitch_ref, self.yaw_ref = float(roll), float(pitch), float(yaw)
        self.vz_integral = 0.0

    def command(self, u, *, roll: float, pitch: float, vz: float, h: float) -> tuple[float, np.ndarray]:
        """One control step of ``h`` seconds: the collective thrust (N) and the attitude quaternion to hold."""
        lim = self.max_tilt
        roll_c = min(max(float(u[model.U_ROLL]), -lim), lim)
        pitch_c = min(max(float(u[model.U_PITCH]), -lim), lim)
        a = 1.0 - math.exp(-h / self.tau)
        self.roll_ref += a * (roll_c - self.roll_ref)
        self.pitch_ref += a * (pitch_c - self.pitch_ref)
        self.yaw_ref += min(max(float(u[model.U_YAW_RATE]), -self.max_yaw_rate), self.max_yaw_rate) * h
        vz_c = min(max(float(u[model.U_VZ]), -self.max_vz), self.max_vz)
        lo, hi = THRUST_RANGE_G
        err = vz_c - vz
        self.vz_integral = min(max(self.vz_integral + VZ_INTEGRAL_GAIN * err * h, -VZ_INTEGRAL_MAX), VZ_INTEGRAL_MAX)
        acc = min(max(model.GRAVITY + VZ_GAIN * err + self.vz_integral, lo * model.GRAVITY), hi * model.GRAVITY)
        tilt_cos = max(math.cos(roll) * math.cos(pitch), 0.5)
        thrust = self.mass * acc / tilt_cos
        return thrust, euler_to_quat(self.yaw_ref, self.pitch_ref, self.roll_ref)


class Gusts:
    """Turbulence on a mean wind: a seeded Ornstein-Uhlenbeck process per axis (rotorpy's wind interface,
    ``update(t, position)``). rotorpy's own Dryden model needs PyTorch, which skyrail does not install."""

    CORRELATION_S = 2.0

    def __init__(self, mean, *, gusts: bool, seed: int = 0) -> None:
        self.mean = np.asarray(mean, dtype=float).reshape(3)
        speed = float(np.linalg.norm(self.mean[:2]))
        self.sigma = np.array([1.0, 1.0, 0.5]) * max(0.5, 0.3 * speed) if gusts else np.zeros(3)
        self._rng = np.random.default_rng(seed)
        self._g = np.zeros(3)
        self._t: float | None = None

    def update(self, t: float, position) -> np.ndarray:
        if self._t is not None and t > self._t and np.any(self.sigma > 0):
            dt = t - self._t
            phi = math.exp(-dt / self.CORRELATION_S)
            self._g = phi * self._g + self.sigma * math.sqrt(1 - phi * phi) * self._rng.standard_normal(3)
        self._t = t
        return self.mean + self._g


class RotorpyDrone:
    """A drone flown by rotorpy: the same interface as :class:`bebop_bridge.twin.SimulatedDrone`.

    ``x`` is the planner's state as measured on the rigid body (the yaw kept continuous);
    ``apply`` flies an input, ``rest`` idles on the ground, ``touch_down``/``fall`` serve the flying-state
    machine, ``measure`` adds the configured noise to positions and velocities.
    """

    def __init__(self, x0, vehicle: VehicleSpec, *, spec, noise_std: float = 0.0, seed: int = 0, ground_z: float = 0.0):
        from rotorpy.vehicles.multirotor import Multirotor  # imported here: a URI or a flag does not need it

        x0 = np.array(x0, dtype=float).reshape(model.NX)
        self.spec = spec
        self.vehicle = vehicle
        self.lbu, self.ubu = model.input_bounds(vehicle)
        self.ground_z = float(ground_z)
        self.noise_std = float(noise_std)
        self._rng = np.random.default_rng(seed)
        self._mr = Multirotor(BEBOP2, control_abstraction="cmd_ctatt", aero=True, enable_ground=False,
                              integrator_kwargs={"method": INTEGRATOR})
        yaw, roll, pitch = float(x0[model.YAW]), float(x0[model.ROLL]), float(x0[model.PITCH])
        self._s = {
            "x": x0[model.PX:model.PZ + 1].copy(),
            "v": np.array([x0[model.VX], x0[model.VY], 0.0]),
            "q": euler_to_quat(yaw, pitch, roll),
            "w": np.zeros(3),
            "wind": np.zeros(3),
            "rotor_speeds": np.full(4, HOVER_ROTOR_SPEED),
        }
        d = math.radians(spec.wind_dir_deg)
        self.wind = Gusts([spec.wind_mps * math.cos(d), spec.wind_mps * math.sin(d), 0.0], gusts=spec.gusts, seed=seed + 7919)
        self.autopilot = Autopilot(vehicle, yaw=yaw, roll=roll, pitch=pitch, lag=spec.lag)
        self._yaw = yaw
        self._gimbal = np.array([x0[model.TILT], x0[model.PAN]])
        self._gimbal_rate = np.zeros(2)
        self.t = 0.0
        self._x = self._planner_state()

    # ------------------------------------------------------------------ state
    def _planner_state(self) -> np.ndarray:
        s = self._s
        yaw_q, pitch, roll = quat_to_euler(s["q"])
        self._yaw += _wrap(yaw_q - self._yaw)
        x = np.empty(model.NX)
        x[model.PX:model.PZ + 1] = s["x"]
        x[model.VX], x[model.VY] = s["v"][0], s["v"][1]
        x[model.ROLL], x[model.PITCH], x[model.YAW] = roll, pitch, self._yaw
        x[model.TILT], x[model.PAN] = self._gimbal
        return x

    @property
    def x(self) -> np.ndarray:
        """The planner's state of the rigid body (read it; change it through the methods)."""
        return self._x

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    # ------------------------------------------------------------------ flight
    def apply(self, u, dt_s: float) -> np.ndarray:
        """Fly input u for dt_s seconds through the autopilot and rotorpy; non-finite inputs hover."""
        u = np.clip(sanitize_inputs(u), self.lbu, self.ubu)
        n = max(1, math.ceil(dt_s / SUBSTEP_S - 1e-9))
        h = dt_s / n
        # the whole sub-step as the integrator's first step: no step-size search (it still refines if it must)
        self._mr.integrator_kwargs = {"method": INTEGRATOR, "first_step": h}
        for _ in range(n):
            s = self._s
            s["wind"] = np.asarray(self.wind.update(self.t, s["x"]), dtype=float)
            _, pitch, roll = quat_to_euler(s["q"])
            thrust, q_des = self.autopilot.command(u, roll=roll, pitch=pitch, vz=float(s["v"][2]), h=h)
            self._s = self._mr.step(s, {"cmd_thrust": thrust, "cmd_q": q_des}, h)
            self._gimbal_step(u, h)
            self.t += h
            if self._s["x"][2] < self.ground_z:  # hit the ground: stop there, level
                self._rest_on_ground()
        self._x = self._planner_state()
        return self.state

    def _gimbal_step(self, u, h: float) -> None:
        rate_max = float(self.vehicle.max_gimbal_rate)
        target = np.clip([u[model.U_TILT_RATE], u[model.U_PAN_RATE]], -rate_max, rate_max)
        self._gimbal_rate += (1.0 - math.exp(-h / GIMBAL_TAU_S)) * (target - self._gimbal_rate)
        self._gimbal += self._gimbal_rate * h
        self._clamp_gimbal()

    def _clamp_gimbal(self) -> None:
        v = self.vehicle
        tilt = min(max(self._gimbal[0], v.gimbal_tilt_min), v.gimbal_tilt_max)
        pan = min(max(self._gimbal[1], -v.gimbal_pan_max), v.gimbal_pan_max)
        if tilt != self._gimbal[0]:
            self._gimbal_rate[0] = 0.0
        if pan != self._gimbal[1]:
            self._gimbal_rate[1] = 0.0
        self._gimbal[:] = (tilt, pan)

    def _rest_on_ground(self) -> None:
        s = self._s
        s["x"][2] = self.ground_z
        s["v"][:] = 0.0
        s["w"][:] = 0.0
        yaw, _, _ = quat_to_euler(s["q"])
        s["q"] = euler_to_quat(yaw, 0.0, 0.0)
        s["rotor_speeds"][:] = HOVER_ROTOR_SPEED
        self.autopilot.roll_ref = self.autopilot.pitch_ref = self.autopilot.vz_integral = 0.0
        self.autopilot.yaw_ref = yaw

    def rest(self, u, dt_s: float) -> np.ndarray:
        """On the ground with the motors idle: only the gimbal moves."""
        u = sanitize_inputs(u)
        n = max(1, math.ceil(dt_s / SUBSTEP_S - 1e-9))
        for _ in range(n):
            self._gimbal_step(u, dt_s / n)
        self.t += dt_s
        self._x = self._planner_state()
        return self.state

    def touch_down(self, ground_z: float) -> None:
        self.ground_z = float(ground_z)
        self._rest_on_ground()
        self._x = self._planner_state()

    def fall(self, dt_s: float, fall_speed: float) -> None:
        """Motors cut: the body drops at ``fall_speed`` and drifts with its horizontal velocity."""
        s = self._s
        s["x"][0] += s["v"][0] * dt_s
        s["x"][1] += s["v"][1] * dt_s
        s["x"][2] -= fall_speed * dt_s
        self.t += dt_s
        self._x = self._planner_state()

    def clamp_gimbal(self) -> None:
        self._clamp_gimbal()
        self._x = self._planner_state()

    def measure(self) -> np.ndarray:
        z = self._x.copy()
        if self.noise_std > 0:
            z[: model.VY + 1] += self._rng.normal(0.0, self.noise_std, model.VY + 1)
        return z
