"""State estimation inside the simulated flight controller (pure, no clock).

* :class:`LocalPositionEstimator`: fuses the NUC's external position (VISION_POSITION_ESTIMATE /
  ODOMETRY, already converted to the world frame) with the IMU, as EKF2 does with external
  vision: IMU-driven prediction, constant-gain position (and optional velocity) correction.
  The estimate is *valid* only while external measurements keep arriving.
* :class:`LandDetector`: PX4-like landed / in-air decision from the commanded thrust, the
  vertical speed (when known), the body rates and the specific force.

Frames: world (x fwd, y left, z up), body FLU; SI units; time as integer nanoseconds.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from sim.airframe import G_W, GRAVITY_MPS2, quat_to_rotmat


@dataclass(frozen=True)
class EstimatorParams:
    """Tuning of :class:`LocalPositionEstimator`."""

    timeout_s: float = 0.5
    """Local position turns invalid this long after the last external measurement [s]."""
    bandwidth_radps: float = 5.0
    """Bandwidth of the position correction [rad/s]."""
    damping: float = 0.8
    """Damping ratio of the position correction."""
    vel_gain_radps: float = 10.0
    """Rate at which a measured velocity pulls the estimate [1/s]."""
    reset_distance_m: float = 1.0
    """A position innovation larger than this resets the estimate onto the measurement [m]."""


class LocalPositionEstimator:
    """Position/velocity estimate in the world frame from external position + IMU."""

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.p = params or EstimatorParams()
        self.pos_w = np.zeros(3)
        self.vel_w = np.zeros(3)
        self._t_pred_ns: int | None = None
        self._t_meas_ns: int | None = None
        self._t_vel_meas_ns: int | None = None
        self._initialised = False
        self.reset_counter = 0

    def valid(self, t_ns: int) -> bool:
        """True while the last external position is at most ``timeout_s`` old."""
        if not self._initialised or self._t_meas_ns is None:
            return False
        return (t_ns - self._t_meas_ns) <= self.p.timeout_s * 1e9

    def predict(self, t_ns: int, q_wb: np.ndarray, specific_force_b: np.ndarray) -> None:
        """Propagate with the IMU: attitude (x, y, z, w) and specific force [m/s^2, FLU]."""
        if self._t_pred_ns is None or not self._initialised:
            self._t_pred_ns = t_ns
            return
        dt = (t_ns - self._t_pred_ns) * 1e-9
        self._t_pred_ns = t_ns
        if dt <= 0.0 or dt > 0.1:
            return
        acc_w = quat_to_rotmat(q_wb) @ np.asarray(specific_force_b, dtype=float) + G_W
        self.pos_w = self.pos_w + self.vel_w * dt + 0.5 * acc_w * dt * dt
        self.vel_w = self.vel_w + acc_w * dt

    def update_position(
        self, t_ns: int, pos_w: np.ndarray, vel_w: np.ndarray | None = None
    ) -> None:
        """Fuse an external position [m, world] and optionally a velocity [m/s, world]."""
        pos = np.asarray(pos_w, dtype=float)
        if not np.all(np.isfinite(pos)):
            return
        vel = None if vel_w is None else np.asarray(vel_w, dtype=float)
        if vel is not None and not np.all(np.isfinite(vel)):
            vel = None
        fresh = not self.valid(t_ns)
        if fresh or np.linalg.norm(pos - self.pos_w) > self.p.reset_distance_m:
            self.pos_w = pos.copy()
            self.vel_w = vel.copy() if vel is not None else np.zeros(3)
            self._initialised = True
            self._t_pred_ns = t_ns
            self.reset_counter += 1
        else:
            dt = (t_ns - (self._t_meas_ns or t_ns)) * 1e-9
            dt = min(max(dt, 1e-3), 0.2)
            w, z = self.p.bandwidth_radps, self.p.damping
            k1 = min(2.0 * z * w * dt, 1.0)
            k2 = w * w * dt
            e = pos - self.pos_w
            self.pos_w = self.pos_w + k1 * e
            self.vel_w = self.vel_w + k2 * e
            if vel is not None:
                kv = min(self.p.vel_gain_radps * dt, 1.0)
                self.vel_w = self.vel_w + kv * (vel - self.vel_w)
        self._t_meas_ns = t_ns
        if vel is not None:
            self._t_vel_meas_ns = t_ns

    def set_truth(self, t_ns: int, pos_w: np.ndarray, vel_w: np.ndarray) -> None:
        """Overwrite with the simulator's truth (SITL fallback, when configured)."""
        self.pos_w = np.asarray(pos_w, dtype=float).copy()
        self.vel_w = np.asarray(vel_w, dtype=float).copy()
        self._initialised = True
        self._t_meas_ns = t_ns
        self._t_pred_ns = t_ns


class VerticalFilter:
    """Barometric height + IMU complementary filter: height and vertical speed that stay
    available without the NUC (PX4's baro height), for descending and land detection."""

    def __init__(self, bandwidth_radps: float = 3.0, damping: float = 1.0) -> None:
        self.w = bandwidth_radps
        self.zeta = damping
        self.z = 0.0
        self.vz = 0.0
        self.valid = False
        self._t_ns: int | None = None

    def update(self, t_ns: int, acc_z_w: float, baro_alt_m: float | None) -> None:
        """Propagate with the world-z acceleration [m/s^2] and correct with the baro [m]."""
        if baro_alt_m is None or not math.isfinite(baro_alt_m):
            return
        if not self.valid or self._t_ns is None:
            self.z, self.vz, self.valid, self._t_ns = float(baro_alt_m), 0.0, True, t_ns
            return
        dt = (t_ns - self._t_ns) * 1e-9
        self._t_ns = t_ns
        if dt <= 0.0 or dt > 0.1:
            return
        e = float(baro_alt_m) - self.z
        self.z += (self.vz + 2.0 * self.zeta * self.w * e) * dt + 0.5 * acc_z_w * dt * dt
        self.vz += (acc_z_w + self.w * self.w * e) * dt


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE values."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class LandDetectorParams:
    """Thresholds of :class:`LandDetector` (thrust ratios are of the hover thrust)."""

    takeoff_thrust_ratio: float = 0.95
    """Commanded thrust above this fraction of hover -> in air."""
    landed_thrust_ratio: float = 0.75
    """Commanded thrust must be below this fraction of hover to be landed."""
    max_vz_mps: float = 0.3
    """Vertical speed must be below this to be landed (when known) [m/s]."""
    max_rate_radps: float = 0.5
    """Body-rate norm must be below this to be landed [rad/s]."""
    min_specific_force_g: float = 0.8
    """The accelerometer must feel (nearly) 1 g: a vehicle falling with low thrust does not."""
    trigger_s: float = 0.4
    """How long the landed conditions must hold [s]."""


class LandDetector:
    """ON_GROUND / IN_AIR with hysteresis (the TAKEOFF / LANDING states are set by the modes)."""

    def __init__(self, params: LandDetectorParams | None = None) -> None:
        self.p = params or LandDetectorParams()
        self.state = LandedState.ON_GROUND
        self._since_ns: int | None = None
        self.has_flown = False

    def update(
        self,
        t_ns: int,
        armed: bool,
        thrust_norm: float,
        hover_thrust_norm: float,
        omega_b: np.ndarray,
        specific_force_b: np.ndarray,
        vz_mps: float | None = None,
    ) -> LandedState:
        """Advance the detector; ``thrust_norm`` is the last commanded collective thrust."""
        p = self.p
        if not armed:
            self.state = LandedState.ON_GROUND
            self._since_ns = None
            return self.state
        if self.state == LandedState.ON_GROUND:
            if thrust_norm > p.takeoff_thrust_ratio * hover_thrust_norm:
                self.state = LandedState.IN_AIR
                self.has_flown = True
                self._since_ns = None
            return self.state
        f = float(np.linalg.norm(specific_force_b))
        landed_now = (
            thrust_norm < p.landed_thrust_ratio * hover_thrust_norm
            and float(np.linalg.norm(omega_b)) < p.max_rate_radps
            and f > p.min_specific_force_g * GRAVITY_MPS2
            and (vz_mps is None or abs(vz_mps) < p.max_vz_mps)
        )
        if not landed_now:
            self._since_ns = None
        elif self._since_ns is None:
            self._since_ns = t_ns
        elif t_ns - self._since_ns >= p.trigger_s * 1e9:
            self.state = LandedState.ON_GROUND
            self._since_ns = None
        return self.state

    @property
    def landed(self) -> bool:
        """True when ON_GROUND."""
        return self.state == LandedState.ON_GROUND
