"""State estimation inside the simulated flight controller (pure, no clock).

* :class:`LocalPositionEstimator`: fuses position aiding (the NUC's VISION_POSITION_ESTIMATE /
  ODOMETRY, a GNSS fix converted to the local frame) with the IMU, as EKF2 does:
  IMU-driven prediction, constant-gain position (and optional velocity) correction.
  The estimate is *valid* only while the primary aiding source keeps arriving. After that it
  *dead-reckons* on the IMU alone for ``deadreckon_s`` (EKF2_NOAID_TOUT): not valid (no
  LOCAL_POSITION_NED, no position offboard), but the commander's failsafes may still hold and
  land on it (:meth:`LocalPositionEstimator.dead_reckoning`), as PX4's do.

  Several sources, one frame (EKF2's GNSS + external vision): the first source that arrives
  while the estimate is invalid becomes *primary* and defines the local frame (its bias is
  0). Every other source is *secondary*: it is not fused, but its offset to the estimate
  (``measurement - estimate``, its frame's bias) is tracked with a low-pass of time constant
  ``bias_tau_s``. When the primary falls silent for ``switch_after_s`` a secondary with a
  tracked bias takes over and is fused as ``measurement - bias``: the local position stays
  continuous (no reset, ``reset_counter`` unchanged; ``switch_counter`` counts the switches;
  the bias is re-anchored on the measurement that takes over, so no lag becomes a step).
  A secondary of higher priority (GNSS over vision, as EKF2 makes GNSS the reference and fuses
  vision relative to it) takes over the same way once its bias has been tracked for
  ``settle_s``. That is the portal transition: GNSS primary outside, the NUC's vision takes
  over inside, the local frame and the origin unchanged.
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
    deadreckon_s: float = 5.0
    """[EKF2_NOAID_TOUT] how long after the last external measurement the IMU-only estimate
    may still be flown by the failsafes (hold, land) [s]; the IMU drift over it (an attitude
    error of 0.5 deg leaks 0.09 m/s^2: 1 m in 5 s) is what bounds it."""
    bandwidth_radps: float = 5.0
    """Bandwidth of the position correction [rad/s]."""
    damping: float = 0.8
    """Damping ratio of the position correction."""
    vel_gain_radps: float = 10.0
    """Rate at which a measured velocity pulls the estimate [1/s]."""
    reset_distance_m: float = 1.0
    """A position innovation larger than this resets the estimate onto the measurement [m]."""
    gnss_bandwidth_radps: float = 1.0
    """Bandwidth of the correction by a GNSS fix [rad/s]: lower than vision's, since a fix
    is centimetres noisier than the NUC's estimate (EKF2 weighs them by their variances)."""
    gnss_vel_gain_radps: float = 2.0
    """Rate at which a GNSS velocity pulls the estimate [1/s]."""
    switch_after_s: float = 0.3
    """Silence of the primary source after which a secondary takes over [s] (< timeout_s)."""
    bias_tau_s: float = 0.5
    """Time constant of a secondary source's bias (frame offset) tracking [s]: short, so the
    bias follows the estimate's slow GNSS wander (a lagging bias would be a step at the
    hand-over), long enough to average the source's noise."""
    settle_s: float = 2.0
    """How long a higher-priority secondary is tracked before it takes over [s]."""


class AidSource(enum.IntEnum):
    """Position aiding sources of :class:`LocalPositionEstimator`."""

    VISION = 0
    """The NUC's estimate (VISION_POSITION_ESTIMATE / ODOMETRY)."""
    GNSS = 1
    """A GNSS fix in the local frame (about the EKF origin). Higher value: higher priority."""


class _Aid:
    """Book-keeping of one aiding source."""

    def __init__(self) -> None:
        self.last_ns: int | None = None
        self.tracked_since_ns: int | None = None
        self.bias_w: np.ndarray | None = None
        """``measurement - estimate`` [m, world]: the source frame's offset (None: unknown)."""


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
        """Estimate resets (jumps onto a measurement), as in ODOMETRY.reset_counter."""
        self.switch_counter = 0
        """Continuous hand-overs from one aiding source to another."""
        self.primary: AidSource | None = None
        """The source that defines the local frame now (None before the first one)."""
        self._aids = {s: _Aid() for s in AidSource}

    def valid(self, t_ns: int) -> bool:
        """True while the last fused position is at most ``timeout_s`` old."""
        if not self._initialised or self._t_meas_ns is None:
            return False
        return (t_ns - self._t_meas_ns) <= self.p.timeout_s * 1e9

    def dead_reckoning(self, t_ns: int) -> bool:
        """True while the estimate coasts on the IMU alone: no longer :meth:`valid`, but the
        last external measurement is at most ``deadreckon_s`` old."""
        if not self._initialised or self._t_meas_ns is None or self.valid(t_ns):
            return False
        return (t_ns - self._t_meas_ns) <= self.p.deadreckon_s * 1e9

    def usable(self, t_ns: int) -> bool:
        """:meth:`valid` or :meth:`dead_reckoning`: what a failsafe may hold and land on."""
        return self.valid(t_ns) or self.dead_reckoning(t_ns)

    def aided_age_s(self, t_ns: int) -> float:
        """Seconds since the last fused external measurement (inf: none yet)."""
        if not self._initialised or self._t_meas_ns is None:
            return math.inf
        return (t_ns - self._t_meas_ns) * 1e-9

    def bias(self, source: AidSource) -> np.ndarray | None:
        """The tracked offset of ``source`` (measurement - estimate) [m, world], or None."""
        b = self._aids[source].bias_w
        return None if b is None else b.copy()

    def source_fresh(self, source: AidSource, t_ns: int, within_s: float | None = None) -> bool:
        """Whether ``source`` reported within ``within_s`` (default ``timeout_s``)."""
        last = self._aids[source].last_ns
        lim = self.p.timeout_s if within_s is None else within_s
        return last is not None and (t_ns - last) <= lim * 1e9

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
        self,
        t_ns: int,
        pos_w: np.ndarray,
        vel_w: np.ndarray | None = None,
        source: AidSource = AidSource.VISION,
    ) -> None:
        """Fuse a position [m, world] and optionally a velocity [m/s, world] from ``source``
        (see the module doc for primary/secondary sources)."""
        pos = np.asarray(pos_w, dtype=float)
        if not np.all(np.isfinite(pos)):
            return
        vel = None if vel_w is None else np.asarray(vel_w, dtype=float)
        if vel is not None and not np.all(np.isfinite(vel)):
            vel = None
        aid = self._aids[source]
        if not self.valid(t_ns):
            # (re)start the estimate on this source: it defines the local frame from now on,
            # seen through the offset it had when last tracked (0 for a first start)
            if aid.bias_w is None or self.primary is None:
                aid.bias_w = np.zeros(3)
            self.primary = source
        elif source != self.primary:
            prim = self._aids[self.primary] if self.primary is not None else None
            silent = prim is None or prim.last_ns is None or (
                t_ns - prim.last_ns > self.p.switch_after_s * 1e9)
            tracked = aid.bias_w is not None and self.source_fresh(source, t_ns)
            settled = tracked and aid.tracked_since_ns is not None and (
                t_ns - aid.tracked_since_ns >= self.p.settle_s * 1e9)
            preferred = self.primary is not None and source > self.primary
            if not ((silent and tracked) or (preferred and settled)):
                self._track_bias(aid, t_ns, pos)
                return
            if silent and tracked:
                # The primary is gone and the estimate has coasted on the IMU since: anchor
                # the bias on this very measurement (its noise is millimetres, the tracked
                # bias lags the coasting by up to ~bias_tau_s).
                aid.bias_w = pos - self.pos_w
            self.primary = source  # hand-over: fused through its bias, no reset
            self.switch_counter += 1
        pos = pos - aid.bias_w
        aid.last_ns = t_ns
        self._fuse(t_ns, pos, vel, source)

    def _track_bias(self, aid: _Aid, t_ns: int, pos: np.ndarray) -> None:
        b = pos - self.pos_w
        stale = aid.last_ns is None or (t_ns - aid.last_ns) > self.p.timeout_s * 1e9
        if aid.bias_w is None or stale:
            aid.bias_w = b
            aid.tracked_since_ns = t_ns
        else:
            k = min(max((t_ns - aid.last_ns) * 1e-9, 0.0) / self.p.bias_tau_s, 1.0)
            aid.bias_w = aid.bias_w + k * (b - aid.bias_w)
        aid.last_ns = t_ns

    def _fuse(
        self, t_ns: int, pos: np.ndarray, vel: np.ndarray | None, source: AidSource
    ) -> None:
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
            gnss = source == AidSource.GNSS
            w = self.p.gnss_bandwidth_radps if gnss else self.p.bandwidth_radps
            z = self.p.damping
            k1 = min(2.0 * z * w * dt, 1.0)
            k2 = w * w * dt
            e = pos - self.pos_w
            self.pos_w = self.pos_w + k1 * e
            self.vel_w = self.vel_w + k2 * e
            if vel is not None:
                kv = self.p.gnss_vel_gain_radps if gnss else self.p.vel_gain_radps
                kv = min(kv * dt, 1.0)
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
