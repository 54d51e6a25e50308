"""Fly4Future T650-class quadrotor dynamics: motor lag, aerodynamic wrench and a rigid-body
integrator. The parameters, the geometry and the thrust model are the domain's
(:mod:`domain.vehicle`, re-exported here); gravity is :data:`domain.constants.GRAVITY_MPS2`.

Pure and bus-free. Numbers come from the public MRS Gazebo model of the T650 (see the field notes).

Frames and conventions
----------------------
* World ``w``: x forward along the tunnel, y left, z up (right-handed, gravity along -z).
* Body ``b``: FLU (x forward, y left, z up). Rotor thrust acts along +z_b.
* Quaternions are ``(x, y, z, w)``, normalised; ``q_wb`` rotates body vectors into world.
* Motor speeds in rpm, thrusts in N, torques in N m, time in s.

Motor commands
--------------
A motor command is a normalised ESC input ``u`` in [0, 1] that maps *linearly to speed*:
``rpm_cmd = rpm_min + u * (rpm_max - rpm_min)`` (0 = armed idle, 1 = full speed). ``NaN`` means
the motor is stopped (the PX4 control-allocation convention for disarmed outputs); the rotor then
spins down with the "down" time constant. Thrust is ``k_thrust * rpm**2``, so the flight controller
has to invert that curve (:func:`motor_cmd_for_thrust`).

Two ways to use it
------------------
* Stand-alone: :func:`step` integrates motors (exact first-order lag) and the rigid body (RK4),
  with gravity and the gyroscopic term ``omega x J omega``.
* Inside PyBullet (damping 0): call :func:`motor_step` for the rotor speeds, then
  :func:`aero_wrench` for the force and torque the rotors and drag apply, and hand them to
  ``applyExternalForce`` / ``applyExternalTorque`` (world-frame variants are provided because
  PyBullet's ``LINK_FRAME`` torque on a base is unreliable). PyBullet adds gravity and the
  rigid-body dynamics itself; :func:`aero_wrench` contains neither.

All damping is explicit drag (rotor drag, linear + quadratic body drag, rotational drag).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from domain.constants import GRAVITY_MPS2
from domain.vehicle import (
    AirframeParams,
    hover_motor_cmd,
    hover_rpm,
    hover_thrust_norm,
    hover_thrust_per_motor,
    motor_cmd_for_thrust,
    rpm_command,
)
from messages import rotation as _rot

__all__ = [
    "GRAVITY_MPS2",
    "G_W",
    "RPM_TO_RADPS",
    "AirframeErrors",
    "AirframeParams",
    "State",
    "Wrench",
    "aero_wrench",
    "hover_motor_cmd",
    "hover_rpm",
    "hover_state",
    "hover_thrust_norm",
    "hover_thrust_per_motor",
    "motor_cmd_for_thrust",
    "motor_step",
    "quat_conj",
    "quat_from_euler",
    "quat_mul",
    "quat_normalize",
    "quat_to_euler",
    "quat_to_rotmat",
    "rotmat_to_quat",
    "rpm_command",
    "step",
]

G_W = np.array([0.0, 0.0, -GRAVITY_MPS2])
"""Gravity vector in the world frame (z up) [m/s^2]."""

RPM_TO_RADPS = 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class AirframeErrors:
    """How the airframe that flies differs from the model the flight software has of it (on by
    default; ``enabled = False``, ``--ideal``: the model flies).

    * ``mass_scale``: true mass over the model's, 1.04 (+4 %: a payload or a battery heavier
      than the model, a camera cage; the inertia is kept);
    * ``thrust_scale``: true rotor thrust coefficient over the model's, 0.97 (-3 %: a sagging
      battery spins the rotors slower for the same command, propeller wear).

    Together the vehicle makes 7 % less acceleration per unit of command than the MPC's model
    says, and needs a hover command 7 % higher: without integral action that is a height
    offset."""

    enabled: bool = True
    mass_scale: float = 1.04
    thrust_scale: float = 0.97

    def __post_init__(self) -> None:
        if not (0.5 <= self.mass_scale <= 2.0 and 0.5 <= self.thrust_scale <= 2.0):
            raise ValueError("mass_scale and thrust_scale must be within [0.5, 2]")

    def apply(self, params: AirframeParams) -> AirframeParams:
        """The airframe that flies, from the model ``params``."""
        if not self.enabled:
            return params
        return replace(params, mass_kg=params.mass_kg * self.mass_scale,
                       k_thrust=params.k_thrust * self.thrust_scale)


# --------------------------------------------------------------------------------------------
# Quaternion helpers, (x, y, z, w) order
# --------------------------------------------------------------------------------------------


# one implementation for the stack: messages.rotation (re-exported here under these names)
quat_normalize = _rot.quat_normalize
quat_mul = _rot.quat_mul
quat_conj = _rot.quat_conj
quat_to_rotmat = _rot.quat_to_matrix
rotmat_to_quat = _rot.matrix_to_quat
quat_from_euler = _rot.quat_from_euler
quat_to_euler = _rot.quat_to_euler


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross is slow for single vectors)."""
    return np.array(
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    )


# --------------------------------------------------------------------------------------------
# State
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class State:
    """Rigid-body + rotor state of the airframe.

    ``acc_w`` is the linear acceleration of the last step (derived, for IMU simulation).
    """

    pos_w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Position of the centre of mass, world frame [m]."""
    vel_w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Velocity, world frame [m/s]."""
    q_wb: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    """Attitude (x, y, z, w), body FLU -> world."""
    omega_b: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Angular velocity in the body frame (FLU) [rad/s]."""
    rpm: np.ndarray = field(default_factory=lambda: np.zeros(4))
    """Rotor speeds [rpm], PX4 quad-X order."""
    acc_w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Linear acceleration, world frame [m/s^2] (gravity included, i.e. 0 at rest)."""

    def copy(self) -> State:
        """Deep copy (the arrays are mutable)."""
        return State(
            self.pos_w.copy(),
            self.vel_w.copy(),
            self.q_wb.copy(),
            self.omega_b.copy(),
            self.rpm.copy(),
            self.acc_w.copy(),
        )

    def specific_force_b(self) -> np.ndarray:
        """What an ideal accelerometer at the CoM reads, body FLU [m/s^2] (+g on z at rest)."""
        r = quat_to_rotmat(self.q_wb)
        return r.T @ (self.acc_w - G_W)


@dataclass(frozen=True)
class Wrench:
    """Aerodynamic force and torque on the airframe (no gravity, no inertial terms).

    ``force_b``/``torque_b`` in body FLU; ``force_w``/``torque_w`` the same vectors in world.
    Forces act at the centre of mass.
    """

    force_b: np.ndarray
    torque_b: np.ndarray
    force_w: np.ndarray
    torque_w: np.ndarray


# --------------------------------------------------------------------------------------------
# Motors
# --------------------------------------------------------------------------------------------


def motor_step(
    params: AirframeParams, rpm: np.ndarray, motor_cmds: np.ndarray, dt: float
) -> np.ndarray:
    """Advance the rotor speeds [rpm] by ``dt`` [s]: exact first-order lag to the commanded
    speed, with ``tau_up_s`` when speeding up and ``tau_down_s`` when slowing down."""
    target = rpm_command(params, motor_cmds)
    tau = np.where(target >= rpm, params.tau_up_s, params.tau_down_s)
    alpha = 1.0 - np.exp(-dt / tau)
    return rpm + alpha * (target - rpm)


def hover_state(params: AirframeParams, pos_w: np.ndarray | None = None, yaw: float = 0.0) -> State:
    """Level, motionless state with the rotors at hover speed, at ``pos_w`` [m]."""
    p = np.zeros(3) if pos_w is None else np.asarray(pos_w, dtype=float).copy()
    return State(
        pos_w=p,
        q_wb=quat_from_euler(0.0, 0.0, yaw),
        rpm=np.full(4, hover_rpm(params)),
    )


# --------------------------------------------------------------------------------------------
# Aerodynamics and dynamics
# --------------------------------------------------------------------------------------------


def _aero_b(
    params: AirframeParams,
    r_wb: np.ndarray,
    vel_w: np.ndarray,
    omega_b: np.ndarray,
    rpm: np.ndarray,
    wind_w: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Aerodynamic force and torque in body FLU [N, N m]."""
    thrusts = params.k_thrust * rpm * rpm
    v_rel_b = r_wb.T @ (vel_w - wind_w)
    # Rotor drag: opposes the in-plane air-relative velocity, grows with rotor speed.
    omega_sum = float(np.sum(rpm)) * RPM_TO_RADPS
    f_rotor = -params.k_rotor_drag * omega_sum * np.array([v_rel_b[0], v_rel_b[1], 0.0])
    # Body drag, linear + quadratic per axis.
    c_lin = np.asarray(params.drag_lin)
    c_quad = np.asarray(params.drag_quad)
    f_body = -c_lin * v_rel_b - c_quad * np.abs(v_rel_b) * v_rel_b
    force_b = f_rotor + f_body
    force_b[2] += float(np.sum(thrusts))

    p = params.rotor_positions_b()
    s = np.asarray(params.spin_dirs, dtype=float)
    torque_b = np.array(
        [
            float(np.dot(p[:, 1], thrusts)),
            -float(np.dot(p[:, 0], thrusts)),
            -params.k_yaw * float(np.dot(s, thrusts)),
        ]
    )
    torque_b -= np.asarray(params.drag_ang) * omega_b
    return force_b, torque_b


def aero_wrench(params: AirframeParams, state: State, wind_w: np.ndarray | None = None) -> Wrench:
    """Force and torque of rotors and drag on the airframe at ``state`` (rotor speeds as in
    ``state.rpm``) with world-frame wind ``wind_w`` [m/s]. No gravity, no gyroscopic term.

    For PyBullet: ``applyExternalForce(body, -1, force_w, pos_w, WORLD_FRAME)`` and
    ``applyExternalTorque(body, -1, torque_w, WORLD_FRAME)`` each physics step.
    """
    wind = np.zeros(3) if wind_w is None else np.asarray(wind_w, dtype=float)
    r = quat_to_rotmat(state.q_wb)
    f_b, t_b = _aero_b(params, r, state.vel_w, state.omega_b, state.rpm, wind)
    return Wrench(force_b=f_b, torque_b=t_b, force_w=r @ f_b, torque_w=r @ t_b)


def _derivative(
    params: AirframeParams,
    inertia: np.ndarray,
    vel_w: np.ndarray,
    q_wb: np.ndarray,
    omega_b: np.ndarray,
    rpm: np.ndarray,
    wind_w: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Time derivatives (d pos, d vel, d q, d omega) of the rigid body."""
    q = quat_normalize(q_wb)
    r = quat_to_rotmat(q)
    f_b, t_b = _aero_b(params, r, vel_w, omega_b, rpm, wind_w)
    acc_w = (r @ f_b) / params.mass_kg + G_W
    omega_dot = (t_b - _cross(omega_b, inertia * omega_b)) / inertia
    q_dot = 0.5 * quat_mul(q, np.array([omega_b[0], omega_b[1], omega_b[2], 0.0]))
    return vel_w, acc_w, q_dot, omega_dot


def step(
    params: AirframeParams,
    state: State,
    motor_cmds: np.ndarray,
    dt: float,
    wind_w: np.ndarray | None = None,
) -> State:
    """Advance ``state`` by ``dt`` [s] under normalised ``motor_cmds`` (4,) and wind [m/s, world].

    Rotor speeds follow their first-order lag exactly; the new speeds are then held over the step
    (zero-order hold) while the rigid body is integrated with classic RK4. The quaternion is
    renormalised. Returns a new state; ``state`` is not modified. No ground: see the SITL for
    contact.
    """
    wind = np.zeros(3) if wind_w is None else np.asarray(wind_w, dtype=float)
    inertia = params.inertia
    rpm = motor_step(params, state.rpm, motor_cmds, dt)

    p0, v0, q0, w0 = state.pos_w, state.vel_w, state.q_wb, state.omega_b
    k1 = _derivative(params, inertia, v0, q0, w0, rpm, wind)
    h = 0.5 * dt
    k2 = _derivative(params, inertia, v0 + h * k1[1], q0 + h * k1[2], w0 + h * k1[3], rpm, wind)
    k3 = _derivative(params, inertia, v0 + h * k2[1], q0 + h * k2[2], w0 + h * k2[3], rpm, wind)
    k4 = _derivative(params, inertia, v0 + dt * k3[1], q0 + dt * k3[2], w0 + dt * k3[3], rpm, wind)
    c = dt / 6.0
    pos = p0 + c * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    vel = v0 + c * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    q = quat_normalize(q0 + c * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]))
    omega = w0 + c * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
    acc = (vel - v0) / dt
    return State(pos_w=pos, vel_w=vel, q_wb=q, omega_b=omega, rpm=rpm, acc_w=acc)
