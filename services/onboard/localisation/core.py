"""Pure core of the UWB/IMU localisation EKF (no bus, no clock reads, no logging).

One entry point, :meth:`LocalisationCore.step`, takes one event -- :class:`ImuEvent`,
:class:`AttitudeEvent`, :class:`RangesEvent` (a UWB cycle), :class:`RangeEvent` (one range),
:class:`AxisOffsetEvent` (a LiDAR section fix), :class:`InitialiseEvent` (a given pose) or
:class:`MultilaterationEvent` (initialise from one UWB cycle) -- in time order and returns a
:class:`LocalisationOutput`: a :class:`LocalisationStatus` (not initialised, initialised,
updated, rejected, dropped), the estimate after the event and the range verdicts.

State design (9 states, ``x = [p_w (3), v_w (3), b_a (3)]``)
-----------------------------------------------------------
* ``p_w`` tag-carrier (body origin = IMU) position [m] and ``v_w`` velocity [m/s] in the world
  frame (x along the tunnel, y left, z up); ``b_a`` the accelerometer bias [m/s²] in the body
  frame (FLU).
* **Attitude is an input**, not a state: the flight controller's AHRS attitude (PX4
  ``ATTITUDE_QUATERNION``, ``q_wb`` x, y, z, w) is given with each IMU sample
  (:class:`ImuEvent`) or on its own (:class:`AttitudeEvent`). The FCU fuses gyro,
  accelerometer and magnetometer at kHz rates and its roll/pitch are good to a fraction of a
  degree; re-estimating attitude from UWB ranges would add three nonlinear states with poor
  observability (yaw in a straight tunnel) for no gain. Residual attitude error leaks gravity
  into the horizontal acceleration (``g * 0.2 deg = 0.034 m/s²``); it is covered by the
  accelerometer process noise and a slow tilt error is absorbed by ``b_a`` (a body-frame bias).
  Gyro bias is not estimated (the gyro is not integrated here; ``omega_b_radps`` in the output
  is the raw rate).
* Prediction per IMU sample, exact for the sample held over ``dt`` (zero-order hold)::

      a_w = R_wb (f_b - b_a) + g_w,  g_w = (0, 0, -g)   (g: domain.constants.GRAVITY_MPS2)
      p += v dt + a_w dt²/2,  v += a_w dt,  b_a += random walk

  which is linear in ``x`` given ``R_wb``: ``x' = F x + B u`` with ``u = R_wb f_b + g_w``, so
  filterpy's :meth:`ExtendedKalmanFilter.predict` is used as-is (``F``, ``B``, ``Q`` set per
  step). ``Q`` is the continuous white-acceleration model (``q dt³/3, q dt²/2, q dt`` blocks)
  plus the bias random walk, so it is right for any ``dt`` (gaps included).
* Correction per UWB range, one range at a time (sequential scalar updates): ``h(x) =
  |p + R_wb l_b - a|`` with the tag lever arm ``l_b`` [m, body], Jacobian ``[u^T, 0, 0]`` with
  ``u`` the unit vector from the anchor to the tag. Before filterpy's ``update`` (which has no
  gating) the normalised innovation squared ``y² / S`` is tested against the chi-square 99 %
  bound (1 dof: 6.635); rejected ranges are counted, never fused.
* NLOS handling: optional RSSI check (a range whose RSSI is ``rssi_nlos_margin_db`` below the
  log-distance LOS prediction at the predicted distance is NLOS: rejected or fused with an
  inflated sigma), and an optional tighter one-sided gate for positive innovations (NLOS
  biases are positive).
* Optional pseudo-measurement of the lateral / vertical offset ``(y, z)`` of the body from the
  tunnel axis (e.g. from LiDAR wall distances), linear ``h = [L^T (p - A), U^T (p - A)]`` with
  the local axis point ``A`` and section unit vectors ``L`` (left) and ``U`` (up), gated with
  the 2-dof chi-square 99 % bound (9.210); ``axis_reset_after`` consecutive rejections open the
  covariance along the section and fuse the offset (the axis is a trusted absolute reference).

Health rules (evaluated at the filter time, see :meth:`LocalisationCore.health`)
--------------------------------------------------------------------------------
* ``LOST`` if not initialised, or no accepted absolute fix (range or axis offset) for
  ``lost_after_s``, or the largest position standard deviation exceeds ``lost_pos_std_m``.
* otherwise ``DEGRADED`` if no accepted fix for ``degraded_after_s``, or the position std
  exceeds ``degraded_pos_std_m``;
* otherwise ``HEALTHY``. Recovery is automatic once fixes are accepted again and the covariance
  shrinks. While DEGRADED/LOST, if ``reinit_after_rejected_sets`` consecutive range sets with
  ``min_init_ranges`` or more ranges have every range gated out (the estimate has drifted outside
  its own covariance), the filter re-initialises from multilateration.

Input guards: an IMU sample that is not finite or not plausible (``|a| >= imu_max_accel_mps2``,
16 g by default; ``|omega| >= imu_max_gyro_radps``, 35 rad/s) or that comes with a non-finite
attitude is rejected (``stats.imu_implausible``, status REJECTED) and never reaches the filter; a
range that is not finite, not in ``(0, uwb_max_range_m)`` or has a non-finite anchor is rejected
(``stats.ranges_implausible``, verdict reason ``"implausible"``). Should the state or covariance
still become non-finite, the filter resets (status RESET, ``stats.nonfinite_resets``) to its last
finite state with the position covariance opened to ``reset_pos_std_m`` (the velocity's to
``init_vel_std_mps``), so its health says LOST until fixes bring it back.

Timing: IMU stamps give ``dt``; a sample older than or equal to the filter time is dropped
(``stats.imu_out_of_order``); a gap over ``max_imu_gap_s`` is propagated with the previous
sample held (counted in ``stats.imu_gaps``) -- ``Q`` grows with ``dt`` so the covariance says so.
An outage over ``imu_outage_s`` (the FCU link down: the IMU comes over it) is propagated at
constant velocity with white acceleration of ``imu_outage_accel_std_mps2`` horizontally and
``imu_outage_accel_std_z_mps2`` vertically (the vehicle braked, held or descended on its own
meanwhile: the held sample says nothing about it), so the covariance opens enough for the ranges
that follow to pull the estimate back (``stats.imu_outages``); the vertical one stays smaller,
as anchors at one or two heights leave a mirror height that an opened height would jump to.
Sequential scalar updates linearised metres off converge badly (the first range collapses the
covariance along its line, the rest are then gated), so the first range set after an outage
re-initialises the position by multilateration around the coasted estimate, its covariance the
prior (velocity, its covariance and the accelerometer bias kept).
A range set stamped ahead of the filter time propagates the filter to its stamp first; one older
than ``max_range_age_s`` is dropped as stale.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import ArrayLike, NDArray

from domain.constants import GRAVITY_MPS2
from messages.common import EstimateHealth
from messages.rotation import quat_to_matrix
from messages.sensors import ImuSample, UwbRange, UwbRangeSet
from messages.state import StateEstimate
from services.onboard.localisation.multilateration import multilaterate

__all__ = [
    "CHI2_1DOF_99",
    "CHI2_2DOF_99",
    "GRAVITY_W_MPS2",
    "N_STATES",
    "AttitudeEvent",
    "AxisOffsetEvent",
    "ImuEvent",
    "InitialiseEvent",
    "LocalisationCore",
    "LocalisationEvent",
    "LocalisationOutput",
    "LocalisationParams",
    "LocalisationState",
    "LocalisationStats",
    "LocalisationStatus",
    "MultilaterationEvent",
    "RangeEvent",
    "RangeVerdict",
    "RangesEvent",
    "axis_offset_h",
    "axis_offset_jacobian",
    "quat_to_rot",
    "range_h",
    "range_jacobian",
]

CHI2_1DOF_99 = 6.634896601021214
"""Chi-square 99 % quantile, 1 degree of freedom."""
CHI2_2DOF_99 = 9.210340371976182
"""Chi-square 99 % quantile, 2 degrees of freedom."""
GRAVITY_W_MPS2 = np.array([0.0, 0.0, -GRAVITY_MPS2])
"""Gravity in the world frame (z up) [m/s²]."""
N_STATES = 9
_P, _V, _B = slice(0, 3), slice(3, 6), slice(6, 9)


quat_to_rot = quat_to_matrix
"""Rotation matrix ``R_wb (3, 3)`` of a quaternion ``(x, y, z, w)`` (normalised)."""


# ------------------------------------------------------------------------------ models


def range_h(x: NDArray[np.float64], anchor_w_m: NDArray[np.float64],
            lever_w_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Predicted range ``(1, 1)`` [m]: ``|p + lever_w - anchor|`` (``lever_w = R_wb l_b``)."""
    d = x[_P, 0] + lever_w_m - anchor_w_m
    return np.array([[math.sqrt(float(d @ d))]])


def range_jacobian(x: NDArray[np.float64], anchor_w_m: NDArray[np.float64],
                   lever_w_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """``dh/dx (1, 9)`` of :func:`range_h`: the unit vector anchor -> tag in the position
    columns (attitude is an input, so the lever arm adds no state derivative)."""
    d = x[_P, 0] + lever_w_m - anchor_w_m
    n = max(math.sqrt(float(d @ d)), 1e-9)
    h = np.zeros((1, N_STATES))
    h[0, _P] = d / n
    return h


def axis_offset_h(x: NDArray[np.float64], axis_point_w_m: NDArray[np.float64],
                  basis_w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Predicted offset ``(2, 1)`` [m] of the body from the tunnel axis along the section's left
    and up unit vectors (``basis_w (2, 3)``, rows ``L``, ``U``)."""
    return (basis_w @ (x[_P, 0] - axis_point_w_m)).reshape(2, 1)


def axis_offset_jacobian(x: NDArray[np.float64], axis_point_w_m: NDArray[np.float64],
                         basis_w: NDArray[np.float64]) -> NDArray[np.float64]:
    """``dh/dx (2, 9)`` of :func:`axis_offset_h`."""
    h = np.zeros((2, N_STATES))
    h[:, _P] = basis_w
    return h


# ------------------------------------------------------------------------------ config / output


@dataclass(frozen=True)
class LocalisationParams:
    """EKF parameters.

    Process noise: ``accel_noise_density`` [m/s²/sqrt(Hz)] on the horizontal world axes (IMU
    white noise plus the gravity leak of the FCU attitude error plus unmodelled vibration),
    ``accel_noise_density_z`` on the vertical one (default: the same; the tilt leak into z is
    second order, so it can be much smaller), ``accel_bias_random_walk`` [m/s³/sqrt(Hz)].

    UWB: ``range_std_m`` [m] (LOS ranging noise), ``gate_chi2`` (NIS bound per range, default
    99 % / 1 dof), ``positive_gate_sigma`` (optional tighter bound on ``y / sqrt(S)`` for
    positive innovations; ``None``: off), ``tag_lever_arm_b_m`` [m, body], RSSI NLOS check
    (``rssi_1m_dbm``, ``rssi_path_loss_exponent``: the site's LOS path-loss model; ``None``
    disables the check), ``rssi_nlos_margin_db`` [dB], ``rssi_nlos_policy`` ``"reject"`` or
    ``"inflate"`` (then ``nlos_range_std_m`` [m]), ``max_range_age_s`` [s].

    Axis offset: ``axis_gate_chi2`` (2 dof, 99 %); after ``axis_reset_after`` consecutive gated
    offsets the position covariance is opened along the section by the innovation and the
    offset is fused (recovers from a flip to the mirror height of coplanar anchors).

    Initialisation: ``min_init_ranges``, ``init_prior_std_m`` (per axis, of the multilateration
    prior around the guess), ``init_vel_std_mps``, ``init_bias_std_mps2``,
    ``init_pos_std_floor_m`` (lower bound on the initial position std).

    Health: ``degraded_after_s``, ``lost_after_s`` [s] without an accepted fix;
    ``degraded_pos_std_m``, ``lost_pos_std_m`` [m] on the largest position std;
    ``reinit_after_rejected_sets``.

    Timing: ``max_imu_gap_s`` [s]; ``imu_outage_s`` [s], ``imu_outage_accel_std_mps2`` and
    ``imu_outage_accel_std_z_mps2`` [m/s²/sqrt(Hz)] (see the module docstring).

    Guards: ``imu_max_accel_mps2`` [m/s²] (16 g), ``imu_max_gyro_radps`` [rad/s],
    ``uwb_max_range_m`` [m], ``reset_pos_std_m`` [m] (position std after a non-finite reset;
    above ``lost_pos_std_m`` so the health says LOST).
    """

    accel_noise_density: float = 0.05
    accel_noise_density_z: float | None = None
    accel_bias_random_walk: float = 5.0e-3
    range_std_m: float = 0.10
    gate_chi2: float = CHI2_1DOF_99
    positive_gate_sigma: float | None = None
    tag_lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rssi_1m_dbm: float | None = None
    rssi_path_loss_exponent: float = 2.0
    rssi_nlos_margin_db: float = 3.0
    rssi_nlos_policy: str = "reject"
    nlos_range_std_m: float = 0.5
    max_range_age_s: float = 0.2
    axis_gate_chi2: float = CHI2_2DOF_99
    axis_reset_after: int = 5
    min_init_ranges: int = 4
    init_prior_std_m: tuple[float, float, float] = (100.0, 100.0, 1.0)
    init_vel_std_mps: float = 3.0
    init_bias_std_mps2: float = 0.1
    init_pos_std_floor_m: float = 0.2
    degraded_after_s: float = 1.0
    lost_after_s: float = 5.0
    degraded_pos_std_m: float = 0.5
    lost_pos_std_m: float = 2.0
    reinit_after_rejected_sets: int = 20
    max_imu_gap_s: float = 0.05
    imu_outage_s: float = 0.25
    imu_outage_accel_std_mps2: float = 2.0
    imu_outage_accel_std_z_mps2: float = 0.5
    imu_max_accel_mps2: float = 16.0 * GRAVITY_MPS2
    imu_max_gyro_radps: float = 35.0
    uwb_max_range_m: float = 300.0
    reset_pos_std_m: float = 3.0

    def __post_init__(self) -> None:
        if min(self.imu_max_accel_mps2, self.imu_max_gyro_radps, self.uwb_max_range_m,
               self.reset_pos_std_m) <= 0:
            raise ValueError("imu_max_accel_mps2, imu_max_gyro_radps, uwb_max_range_m and "
                             "reset_pos_std_m must be > 0")
        if self.range_std_m <= 0 or self.accel_noise_density <= 0:
            raise ValueError("range_std_m and accel_noise_density must be > 0")
        if self.gate_chi2 <= 0 or self.axis_gate_chi2 <= 0:
            raise ValueError("gates must be > 0")
        if self.rssi_nlos_policy not in ("reject", "inflate"):
            raise ValueError("rssi_nlos_policy must be 'reject' or 'inflate'")
        if not 0 < self.degraded_after_s <= self.lost_after_s:
            raise ValueError("need 0 < degraded_after_s <= lost_after_s")
        if not 0 < self.degraded_pos_std_m <= self.lost_pos_std_m:
            raise ValueError("need 0 < degraded_pos_std_m <= lost_pos_std_m")
        if self.min_init_ranges < 3:
            raise ValueError("min_init_ranges must be >= 3")


@dataclass
class LocalisationStats:
    """Counters since construction."""

    imu_samples: int = 0
    imu_out_of_order: int = 0
    imu_gaps: int = 0
    imu_outages: int = 0
    range_sets: int = 0
    range_sets_stale: int = 0
    ranges_accepted: int = 0
    ranges_gated: int = 0
    ranges_nlos_rssi: int = 0
    axis_accepted: int = 0
    axis_gated: int = 0
    axis_resets: int = 0
    initialisations: int = 0
    imu_implausible: int = 0
    ranges_implausible: int = 0
    nonfinite_resets: int = 0


@dataclass(frozen=True)
class RangeVerdict:
    """What happened to one range: ``accepted``, its innovation [m], NIS ``y²/S`` and
    ``reason`` (``"ok"``, ``"gate"``, ``"positive_gate"``, ``"nlos_rssi"``, ``"init"``,
    ``"implausible"``)."""

    anchor_id: str
    accepted: bool
    innovation_m: float
    nis: float
    reason: str


@dataclass(frozen=True)
class LocalisationState:
    """One estimate: stamp ``t_ns``, ``pos_w_m``, ``vel_w_mps``, ``accel_bias_b_mps2`` (3,),
    ``q_wb`` (x, y, z, w) (the FCU's, passed through), ``omega_b_radps`` (raw gyro),
    ``pos_cov_w_m2`` / ``vel_cov_w_m2ps2`` (3, 3), ``health``."""

    t_ns: int
    pos_w_m: NDArray[np.float64]
    vel_w_mps: NDArray[np.float64]
    accel_bias_b_mps2: NDArray[np.float64]
    q_wb: tuple[float, float, float, float]
    omega_b_radps: tuple[float, float, float]
    pos_cov_w_m2: NDArray[np.float64]
    vel_cov_w_m2ps2: NDArray[np.float64]
    health: EstimateHealth

    def to_message(self, frame_id: str = "world") -> StateEstimate:
        """As a :class:`messages.state.StateEstimate` (row-major covariances)."""
        def v3(a: NDArray[np.float64]) -> tuple[float, float, float]:
            return (float(a[0]), float(a[1]), float(a[2]))

        def m3(a: NDArray[np.float64]) -> tuple[float, ...]:
            return tuple(float(e) for e in np.asarray(a).reshape(9))

        return StateEstimate(
            t_ns=self.t_ns,
            frame_id=frame_id,
            pos_w_m=v3(self.pos_w_m),
            vel_w_mps=v3(self.vel_w_mps),
            q_wb=self.q_wb,
            omega_b_radps=self.omega_b_radps,
            pos_cov_w_m2=m3(self.pos_cov_w_m2),  # type: ignore[arg-type]
            vel_cov_w_m2ps2=m3(self.vel_cov_w_m2ps2),  # type: ignore[arg-type]
            health=self.health,
        )


# ------------------------------------------------------------------------------ events


@dataclass(frozen=True)
class ImuEvent:
    """One IMU sample; ``q_wb`` (x, y, z, w): the FCU attitude at it (None: the last one)."""

    imu: ImuSample
    q_wb: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class AttitudeEvent:
    """The FCU's attitude estimate ``q_wb`` (x, y, z, w), used until the next one."""

    q_wb: tuple[float, float, float, float]


@dataclass(frozen=True)
class RangesEvent:
    """One UWB ranging cycle (sequential gated scalar updates). Before initialisation it
    initialises by multilateration around ``init_guess_w_m`` [m] (default: the mean anchor)."""

    ranges: UwbRangeSet
    init_guess_w_m: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class RangeEvent:
    """One range, gated and fused at the current filter time."""

    range: UwbRange


@dataclass(frozen=True)
class AxisOffsetEvent:
    """An observed offset ``offset_yz_m`` (y, z) [m] of the body from the tunnel axis at
    ``t_ns`` (e.g. LiDAR wall distances) with covariance ``cov_yz_m2`` (2, 2) [m²];
    ``axis_point_w_m`` the axis point at the body's station and ``left_w`` / ``up_w`` the
    section's unit vectors there [world]. 2-dof chi-square gate."""

    t_ns: int
    offset_yz_m: tuple[float, float]
    cov_yz_m2: NDArray[np.float64]
    axis_point_w_m: NDArray[np.float64]
    left_w: NDArray[np.float64]
    up_w: NDArray[np.float64]


@dataclass(frozen=True)
class InitialiseEvent:
    """Start (or restart) at ``t_ns`` from a given position [m] (and covariance [m²], default
    ``init_pos_std_floor_m²``), velocity [m/s] (std default ``init_vel_std_mps``) and
    accelerometer bias [m/s²]."""

    t_ns: int
    pos_w_m: ArrayLike
    pos_cov_w_m2: ArrayLike | None = None
    vel_w_mps: ArrayLike = (0.0, 0.0, 0.0)
    vel_std_mps: float | None = None
    accel_bias_b_mps2: ArrayLike = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class MultilaterationEvent:
    """Initialise from one ranging cycle by robust multilateration around ``guess_w_m`` [m]
    (default: the mean anchor position; in a tunnel give at least a height guess, anchors on
    the walls at one height cannot tell above from below)."""

    ranges: UwbRangeSet
    guess_w_m: tuple[float, float, float] | None = None


LocalisationEvent = (ImuEvent | AttitudeEvent | RangesEvent | RangeEvent | AxisOffsetEvent
                     | InitialiseEvent | MultilaterationEvent)
"""What :meth:`LocalisationCore.step` takes."""


class LocalisationStatus(enum.Enum):
    """What an event did (the output's status)."""

    NOT_INITIALISED = "not_initialised"
    """The filter has not started: no estimate (an IMU sample is kept as the first input; a
    range set that does not multilaterate, or an axis offset, is not used)."""
    INITIALISED = "initialised"
    """The event (re-)initialised the filter."""
    UPDATED = "updated"
    """Predicted to the sample / fused (for a range set: see the verdicts, some may be gated);
    an attitude taken."""
    REJECTED = "rejected"
    """The measurement (one range, an axis offset) was gated out; a multilateration that
    failed while the filter runs on."""
    DROPPED = "dropped"
    """Not used: an IMU sample out of order, a range set or axis offset too old."""
    RESET = "reset"
    """The state or covariance became non-finite: the filter went back to its last finite
    state with an opened covariance (health LOST until fixes shrink it)."""


@dataclass(frozen=True)
class LocalisationOutput:
    """One event's result: ``status``, the estimate after the event (None only while
    NOT_INITIALISED), the ``verdicts`` of the event's ranges and an axis offset's ``nis``."""

    status: LocalisationStatus
    state: LocalisationState | None
    verdicts: tuple[RangeVerdict, ...] = ()
    nis: float = math.nan


# ------------------------------------------------------------------------------ the filter


@dataclass
class _Timing:
    t_ns: int | None = None
    last_fix_ns: int | None = None


class LocalisationCore:
    """UWB/IMU EKF (see the module docstring). Feed events in time order to :meth:`step`: an
    :class:`ImuEvent` per IMU sample (the estimate at IMU rate), a :class:`RangesEvent` per UWB
    cycle, an :class:`AxisOffsetEvent` per LiDAR centre fix."""

    def __init__(self, config: LocalisationParams | None = None) -> None:
        self.config = config if config is not None else LocalisationParams()
        self.kf = ExtendedKalmanFilter(dim_x=N_STATES, dim_z=1)
        self.stats = LocalisationStats()
        self.initialised = False
        self._time = _Timing()
        self._rot = np.eye(3)
        self._q_wb: tuple[float, float, float, float] | None = None
        self._u_f_b = np.zeros(3)  # last specific force (held through gaps)
        self._omega = (0.0, 0.0, 0.0)
        self._have_imu = False
        self._lever_b = np.asarray(self.config.tag_lever_arm_b_m, dtype=np.float64)
        self._rejected_sets = 0
        self._axis_rejected = 0
        self._after_outage = False  # an IMU outage since the last range set: re-initialise
        self._b = np.zeros((N_STATES, 3))
        cfg = self.config
        qz = cfg.accel_noise_density if cfg.accel_noise_density_z is None else (
            cfg.accel_noise_density_z)
        self._q_acc = np.array([cfg.accel_noise_density**2, cfg.accel_noise_density**2, qz**2])
        self._f = np.eye(N_STATES)
        self._good: tuple[NDArray[np.float64], NDArray[np.float64], int | None] | None = None
        """The last finite (x, P, t_ns): where a non-finite reset goes back to."""

    # -- the one entry point

    def step(self, event: LocalisationEvent) -> LocalisationOutput:
        """Handle one event (see the module docstring); returns what it did and the estimate
        after it."""
        S = LocalisationStatus
        out = self._step(event)
        if not self.initialised:
            return out
        kf = self.kf
        if np.isfinite(kf.x).all() and np.isfinite(kf.P).all():
            self._good = (kf.x.copy(), kf.P.copy(), self._time.t_ns)
            return out
        self._reset_nonfinite()
        return self._output(S.RESET, out.verdicts, out.nis)

    def _reset_nonfinite(self) -> None:
        """Back to the last finite state (or the origin at rest), covariance opened."""
        cfg = self.config
        self.stats.nonfinite_resets += 1
        if self._good is not None:
            x, p, t = self._good
            x, p = x.copy(), p.copy()
        else:
            x, p, t = np.zeros((N_STATES, 1)), np.zeros((N_STATES, N_STATES)), self._time.t_ns
        p[_P, :] = 0.0
        p[:, _P] = 0.0
        p[_V, :] = 0.0
        p[:, _V] = 0.0
        p[_P, _P] = np.eye(3) * cfg.reset_pos_std_m**2
        p[_V, _V] = np.eye(3) * cfg.init_vel_std_mps**2
        if not np.isfinite(p[_B, _B]).all():
            x[_B, 0] = 0.0
            p[_B, _B] = np.eye(3) * cfg.init_bias_std_mps2**2
        self.kf.x, self.kf.P = x, p
        self._time.t_ns = t if self._time.t_ns is None else max(t or 0, self._time.t_ns)
        self._have_imu = False  # the held specific force may be what broke it

    def _imu_plausible(self, imu: ImuSample, q_wb: ArrayLike | None) -> bool:
        cfg = self.config
        a = np.asarray(imu.accel_b_mps2, dtype=np.float64)
        w = np.asarray(imu.gyro_b_radps, dtype=np.float64)
        if not (np.isfinite(a).all() and np.isfinite(w).all()):
            return False
        if q_wb is not None:
            q = np.asarray(q_wb, dtype=np.float64)
            if not np.isfinite(q).all() or float(np.linalg.norm(q)) < 1e-6:
                return False
        if max(float(np.abs(a).max()), float(np.abs(w).max())) > 1e6:
            return False  # far out (and its norm would overflow)
        return (float(np.linalg.norm(a)) < cfg.imu_max_accel_mps2
                and float(np.linalg.norm(w)) < cfg.imu_max_gyro_radps)

    def _open_velocity_over_bound(self, imu: ImuSample) -> None:
        """A finite sample over ``imu_max_accel_mps2`` is not fused, but the vehicle did
        accelerate that hard over its interval (a touchdown on a stiff floor: 18 g for one 4 ms
        tick in a 30 m flight, where an IMU of 16 g range clips): the velocity is unknown by at
        least ``bound * dt`` [m/s] per axis, and its covariance says so. Held at the last
        sample's velocity with the covariance unchanged, that flight's estimate went on
        descending at the touchdown speed (0.7 m/s) and ended 0.28 m below the floor before
        the ranges pulled it back."""
        a = np.asarray(imu.accel_b_mps2, dtype=np.float64)
        t0 = self._time.t_ns
        if not (self.initialised and t0 is not None and np.isfinite(a).all()
                and float(np.abs(a).max()) <= 1e6 and imu.t_ns > t0):
            return  # not a measurement at all
        if float(np.linalg.norm(a)) < self.config.imu_max_accel_mps2:
            return  # rejected for its gyro or its attitude, not for an acceleration
        dt = min((imu.t_ns - t0) * 1e-9, self.config.max_imu_gap_s)
        dv = self.config.imu_max_accel_mps2 * dt
        self.kf.P[_V, _V] += np.eye(3) * dv * dv

    def _step(self, event: LocalisationEvent) -> LocalisationOutput:
        S = LocalisationStatus
        verdicts: tuple[RangeVerdict, ...] = ()
        nis = math.nan
        if isinstance(event, ImuEvent):
            if not self._imu_plausible(event.imu, event.q_wb):
                self.stats.imu_implausible += 1
                self._open_velocity_over_bound(event.imu)
                return self._output(S.REJECTED if self.initialised else S.NOT_INITIALISED)
            if not self._predict(event.imu, event.q_wb):
                return self._output(S.DROPPED if self.initialised else S.NOT_INITIALISED)
            status = S.UPDATED
        elif isinstance(event, AttitudeEvent):
            q = np.asarray(event.q_wb, dtype=np.float64)
            if not np.isfinite(q).all() or float(np.linalg.norm(q)) < 1e-6:
                return self._output(S.REJECTED)
            self._set_attitude(event.q_wb)
            status = S.UPDATED
        elif isinstance(event, RangesEvent):
            before, was = self.stats.initialisations, self.initialised
            verdicts, used = self._update_ranges(event.ranges, event.init_guess_w_m)
            if self.stats.initialisations > before:
                status = S.INITIALISED
            elif not was:
                status = S.NOT_INITIALISED
            else:
                status = S.UPDATED if used else S.DROPPED
        elif isinstance(event, RangeEvent):
            if not self.initialised:
                return self._output(S.NOT_INITIALISED)
            v = self._update_range(event.range)
            verdicts = (v,)
            status = S.UPDATED if v.accepted else S.REJECTED
        elif isinstance(event, AxisOffsetEvent):
            if not self.initialised:
                return self._output(S.NOT_INITIALISED)
            used, ok, nis = self._update_axis_offset(
                event.t_ns, event.offset_yz_m, event.cov_yz_m2, event.axis_point_w_m,
                event.left_w, event.up_w)
            status = S.DROPPED if not used else S.UPDATED if ok else S.REJECTED
        elif isinstance(event, InitialiseEvent):
            self._initialise(event.t_ns, event.pos_w_m, event.pos_cov_w_m2, event.vel_w_mps,
                             event.vel_std_mps, event.accel_bias_b_mps2)
            status = S.INITIALISED
        elif isinstance(event, MultilaterationEvent):
            if not self._initialise_from_ranges(event.ranges, event.guess_w_m):
                return self._output(S.REJECTED if self.initialised else S.NOT_INITIALISED)
            status = S.INITIALISED
        else:
            raise TypeError(f"not a localisation event: {type(event).__name__}")
        return self._output(status, verdicts, nis)

    def _output(self, status: LocalisationStatus, verdicts: tuple[RangeVerdict, ...] = (),
                nis: float = math.nan) -> LocalisationOutput:
        return LocalisationOutput(status, self.state() if self.initialised else None,
                                  verdicts, nis)

    # -- initialisation

    def _initialise(
        self,
        t_ns: int,
        pos_w_m: ArrayLike,
        pos_cov_w_m2: ArrayLike | None = None,
        vel_w_mps: ArrayLike = (0.0, 0.0, 0.0),
        vel_std_mps: float | None = None,
        accel_bias_b_mps2: ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        """Start (or restart) from a given position [m] (and covariance, default
        ``init_pos_std_floor_m²``), velocity [m/s] and accelerometer bias [m/s²]."""
        cfg = self.config
        x = np.zeros((N_STATES, 1))
        x[_P, 0] = np.asarray(pos_w_m, dtype=np.float64).reshape(3)
        x[_V, 0] = np.asarray(vel_w_mps, dtype=np.float64).reshape(3)
        x[_B, 0] = np.asarray(accel_bias_b_mps2, dtype=np.float64).reshape(3)
        p = np.zeros((N_STATES, N_STATES))
        if pos_cov_w_m2 is None:
            p[_P, _P] = np.eye(3) * cfg.init_pos_std_floor_m**2
        else:
            c = np.asarray(pos_cov_w_m2, dtype=np.float64).reshape(3, 3)
            p[_P, _P] = 0.5 * (c + c.T)
        vs = cfg.init_vel_std_mps if vel_std_mps is None else vel_std_mps
        p[_V, _V] = np.eye(3) * vs**2
        p[_B, _B] = np.eye(3) * cfg.init_bias_std_mps2**2
        self.kf.x = x
        self.kf.P = p
        self._time.t_ns = int(t_ns)
        self._time.last_fix_ns = int(t_ns)
        self._rejected_sets = 0
        self._after_outage = False
        self.initialised = True
        self.stats.initialisations += 1

    def _initialise_from_ranges(
        self, ranges: UwbRangeSet, guess_w_m: ArrayLike | None = None,
        vel_w_mps: ArrayLike = (0.0, 0.0, 0.0), vel_std_mps: float | None = None,
        accel_bias_b_mps2: ArrayLike = (0.0, 0.0, 0.0), prior_std_m: ArrayLike | None = None,
    ) -> bool:
        """Initialise from one ranging cycle by robust multilateration around ``guess_w_m``
        (default: the mean anchor position; in a tunnel give at least a height guess, anchors on
        the walls at one height cannot tell above from below), per axis ``prior_std_m`` [m]
        (default ``init_prior_std_m``), with the given velocity (std) and bias. Returns success."""
        cfg = self.config
        rs = tuple(r for r in ranges.ranges if self._range_plausible(r))
        if len(rs) < cfg.min_init_ranges:
            return False
        anchors = np.array([r.anchor_pos_w_m for r in rs], dtype=np.float64)
        meas = np.array([r.range_m for r in rs], dtype=np.float64)
        guess = anchors.mean(axis=0) if guess_w_m is None else np.asarray(guess_w_m, float)
        lever_w = self._rot @ self._lever_b
        res = multilaterate(anchors, meas, guess - lever_w,
                            cfg.init_prior_std_m if prior_std_m is None else prior_std_m,
                            range_std_m=cfg.range_std_m, min_ranges=cfg.min_init_ranges)
        if not res.ok:
            return False
        self._initialise(ranges.t_ns, res.pos_w_m,
                         res.cov_w_m2 * 4.0 + np.eye(3) * cfg.init_pos_std_floor_m**2,
                         vel_w_mps, vel_std_mps, accel_bias_b_mps2)
        return True

    # -- inputs

    def _set_attitude(self, q_wb_xyzw: ArrayLike) -> None:
        """The FCU's attitude estimate ``q_wb`` (x, y, z, w), used until the next one."""
        q = np.asarray(q_wb_xyzw, dtype=np.float64).reshape(4)
        self._rot = quat_to_rot(q)
        n = float(np.linalg.norm(q))
        self._q_wb = (float(q[0] / n), float(q[1] / n), float(q[2] / n), float(q[3] / n))

    def _predict(self, imu: ImuSample, q_wb_xyzw: ArrayLike | None = None) -> bool:
        """Propagate to ``imu.t_ns`` with the previous sample's specific force held over the
        interval, then store this one (``q_wb_xyzw``: the FCU attitude at this sample, else
        the last one given). False before initialisation or for a dropped (out-of-order)
        sample."""
        if q_wb_xyzw is not None:
            self._set_attitude(q_wb_xyzw)
        self.stats.imu_samples += 1
        t = int(imu.t_ns)
        if not self.initialised:
            self._store_imu(imu)
            return False
        t0 = self._time.t_ns
        assert t0 is not None
        if t < t0 or (t == t0 and self._have_imu):
            self.stats.imu_out_of_order += 1
            return False
        if t == t0:  # first sample at the initialisation stamp: the input for the next step
            self._store_imu(imu)
            return True
        dt = (t - t0) * 1e-9
        if dt > self.config.max_imu_gap_s:
            self.stats.imu_gaps += 1
        if dt > self.config.imu_outage_s:
            self.stats.imu_outages += 1
            self._after_outage = True
            c = self.config
            self._propagate(dt, accel_input=False, q_floor=np.array(
                [c.imu_outage_accel_std_mps2**2] * 2 + [c.imu_outage_accel_std_z_mps2**2]))
        elif self._q_wb is not None and self._have_imu:
            self._propagate(dt)
        else:  # no attitude yet (or no previous sample): constant velocity, inflated noise
            self._propagate(dt, accel_input=False)
        self._time.t_ns = t
        self._store_imu(imu)
        return True

    def _store_imu(self, imu: ImuSample) -> None:
        self._u_f_b = np.asarray(imu.accel_b_mps2, dtype=np.float64)
        self._have_imu = True
        self._omega = (float(imu.gyro_b_radps[0]), float(imu.gyro_b_radps[1]),
                       float(imu.gyro_b_radps[2]))

    def _propagate(self, dt: float, accel_input: bool = True,
                   q_floor: float | NDArray[np.float64] = 1.0) -> None:
        """Predict over ``dt`` [s]; without ``accel_input`` at constant velocity with white
        acceleration of at least ``q_floor`` [m²/s³] (per world axis, or one for all)."""
        cfg = self.config
        kf = self.kf
        f = self._f
        f[:] = np.eye(N_STATES)
        b = self._b
        b[:] = 0.0
        i3 = np.eye(3)
        f[_P, _V] = i3 * dt
        q_acc = self._q_acc
        if accel_input:
            r = self._rot
            f[_P, _B] = -0.5 * dt * dt * r
            f[_V, _B] = -dt * r
            b[_P] = i3 * (0.5 * dt * dt)
            b[_V] = i3 * dt
            u = (r @ self._u_f_b + GRAVITY_W_MPS2).reshape(3, 1)
        else:
            u = np.zeros((3, 1))
            q_acc = np.maximum(q_acc, q_floor)  # unknown acceleration: ~1 m/s² white
        q = np.zeros((N_STATES, N_STATES))
        qd = np.diag(q_acc)
        q[_P, _P] = qd * (dt**3 / 3.0)
        q[_P, _V] = q[_V, _P] = qd * (dt**2 / 2.0)
        q[_V, _V] = qd * dt
        q[_B, _B] = i3 * (cfg.accel_bias_random_walk**2 * dt)
        kf.F = f
        kf.B = b
        kf.Q = q
        kf.predict(u)

    def _advance_to(self, t_ns: int) -> None:
        t0 = self._time.t_ns
        assert t0 is not None
        if t_ns > t0:
            self._propagate((t_ns - t0) * 1e-9,
                            accel_input=self._q_wb is not None and self._have_imu)
            self._time.t_ns = t_ns

    # -- UWB

    def _update_ranges(
        self, ranges: UwbRangeSet, init_guess_w_m: ArrayLike | None = None
    ) -> tuple[tuple[RangeVerdict, ...], bool]:
        """Fuse one ranging cycle (sequential gated scalar updates); returns the verdicts and
        whether the set was used (False: stale, or no initialisation). Before initialisation
        this tries :meth:`_initialise_from_ranges` (with ``init_guess_w_m``)."""
        cfg = self.config
        self.stats.range_sets += 1
        if not self.initialised:
            if self._initialise_from_ranges(ranges, init_guess_w_m):
                return tuple(RangeVerdict(r.anchor_id, True, 0.0, 0.0, "init")
                             for r in ranges.ranges), True
            return (), False
        t0 = self._time.t_ns
        assert t0 is not None
        if ranges.t_ns < t0 - int(cfg.max_range_age_s * 1e9):
            self.stats.range_sets_stale += 1
            return (), False
        self._advance_to(int(ranges.t_ns))
        if self._after_outage and len(ranges.ranges) >= cfg.min_init_ranges:
            x, p = self.kf.x[:, 0], self.kf.P
            if self._initialise_from_ranges(
                    ranges, x[_P].copy(), vel_w_mps=x[_V].copy(),
                    vel_std_mps=float(math.sqrt(max(np.diag(p[_V, _V]).max(), 0.0))),
                    accel_bias_b_mps2=x[_B].copy(),
                    prior_std_m=np.sqrt(np.maximum(np.diag(p[_P, _P]), 1e-6))):
                return tuple(RangeVerdict(r.anchor_id, True, 0.0, 0.0, "init")
                             for r in ranges.ranges), True
        out = tuple(self._update_range(r) for r in ranges.ranges)
        if out and not any(v.accepted for v in out):
            self._rejected_sets += 1
        elif out:
            self._rejected_sets = 0
        if (
            self._rejected_sets >= cfg.reinit_after_rejected_sets
            and len(ranges.ranges) >= cfg.min_init_ranges
            and self.health() is not EstimateHealth.HEALTHY
        ):
            guess = self.kf.x[_P, 0].copy() if init_guess_w_m is None else init_guess_w_m
            if self._initialise_from_ranges(ranges, guess):
                return tuple(RangeVerdict(r.anchor_id, True, 0.0, 0.0, "init")
                             for r in ranges.ranges), True
        return out, True

    def _range_plausible(self, r: UwbRange) -> bool:
        """Finite, in (0, ``uwb_max_range_m``), from a finite anchor position."""
        return (math.isfinite(r.range_m) and 0.0 < r.range_m < self.config.uwb_max_range_m
                and all(math.isfinite(c) for c in r.anchor_pos_w_m))

    def _rssi_nlos(self, r: UwbRange, predicted_m: float) -> bool:
        cfg = self.config
        if cfg.rssi_1m_dbm is None:
            return False
        expected = cfg.rssi_1m_dbm - 10.0 * cfg.rssi_path_loss_exponent * math.log10(
            max(predicted_m, 0.1))
        return r.rssi_dbm < expected - cfg.rssi_nlos_margin_db

    def _update_range(self, r: UwbRange) -> RangeVerdict:
        """Gate, then fuse, one range at the current filter time."""
        cfg = self.config
        kf = self.kf
        anchor = np.asarray(r.anchor_pos_w_m, dtype=np.float64)
        if not self._range_plausible(r):
            self.stats.ranges_implausible += 1
            return RangeVerdict(r.anchor_id, False, math.nan, math.nan, "implausible")
        lever_w = self._rot @ self._lever_b
        hx = float(range_h(kf.x, anchor, lever_w)[0, 0])
        h = range_jacobian(kf.x, anchor, lever_w)
        var = cfg.range_std_m**2
        reason = "ok"
        if self._rssi_nlos(r, hx):
            self.stats.ranges_nlos_rssi += 1
            if cfg.rssi_nlos_policy == "reject":
                self.stats.ranges_gated += 1
                return RangeVerdict(r.anchor_id, False, r.range_m - hx, float("nan"), "nlos_rssi")
            var = cfg.nlos_range_std_m**2
        hp = h[0, _P]
        s = float(hp @ kf.P[_P, _P] @ hp) + var
        y = float(r.range_m) - hx
        nis = y * y / s
        if nis > cfg.gate_chi2:
            reason = "gate"
        elif cfg.positive_gate_sigma is not None and y > cfg.positive_gate_sigma * math.sqrt(s):
            reason = "positive_gate"
        if reason != "ok":
            self.stats.ranges_gated += 1
            return RangeVerdict(r.anchor_id, False, y, nis, reason)
        kf.update(np.array([[float(r.range_m)]]), range_jacobian, range_h,
                  R=np.array([[var]]), args=(anchor, lever_w), hx_args=(anchor, lever_w))
        self._symmetrise()
        self.stats.ranges_accepted += 1
        self._time.last_fix_ns = self._time.t_ns
        return RangeVerdict(r.anchor_id, True, y, nis, "ok")

    # -- tunnel axis pseudo-measurement

    def _update_axis_offset(
        self,
        t_ns: int,
        offset_yz_m: ArrayLike,
        cov_yz_m2: ArrayLike,
        axis_point_w_m: ArrayLike,
        left_w: ArrayLike,
        up_w: ArrayLike,
    ) -> tuple[bool, bool, float]:
        """Fuse an axis offset (see :class:`AxisOffsetEvent`; requires initialisation).
        Returns (used: not too old, accepted, NIS)."""
        t0 = self._time.t_ns
        assert t0 is not None
        if t_ns < t0 - int(self.config.max_range_age_s * 1e9):
            return False, False, float("nan")
        self._advance_to(int(t_ns))
        kf = self.kf
        a = np.asarray(axis_point_w_m, dtype=np.float64).reshape(3)
        basis = np.vstack([np.asarray(left_w, float).reshape(3), np.asarray(up_w, float)
                           .reshape(3)])
        z = np.asarray(offset_yz_m, dtype=np.float64).reshape(2, 1)
        rm = np.asarray(cov_yz_m2, dtype=np.float64).reshape(2, 2)
        y = z - axis_offset_h(kf.x, a, basis)
        s = basis @ kf.P[_P, _P] @ basis.T + rm
        nis = float((y.T @ np.linalg.solve(s, y)).item())
        if nis > self.config.axis_gate_chi2:
            self.stats.axis_gated += 1
            self._axis_rejected += 1
            if self._axis_rejected < self.config.axis_reset_after:
                return True, False, nis
            # persistent disagreement: the estimate has left its covariance along the section
            # (e.g. a flip to the mirror height); open the covariance there and take the fix
            self.stats.axis_resets += 1
            kf.P[_P, _P] += basis.T @ np.diag(y[:, 0] ** 2) @ basis
        self._axis_rejected = 0
        kf.update(z, axis_offset_jacobian, axis_offset_h, R=rm, args=(a, basis),
                  hx_args=(a, basis))
        self._symmetrise()
        self.stats.axis_accepted += 1
        self._time.last_fix_ns = self._time.t_ns
        return True, True, nis

    def _symmetrise(self) -> None:
        p = self.kf.P
        self.kf.P = 0.5 * (p + p.T)

    # -- outputs

    @property
    def t_ns(self) -> int | None:
        """Filter time [ns] (``None`` before the first input)."""
        return self._time.t_ns

    def pos_std_max_m(self) -> float:
        """Largest position standard deviation [m] (sqrt of the covariance's top eigenvalue;
        inf for a non-finite covariance)."""
        if not np.isfinite(self.kf.P[_P, _P]).all():
            return math.inf
        return float(math.sqrt(max(np.linalg.eigvalsh(self.kf.P[_P, _P])[-1], 0.0)))

    def health(self, t_ns: int | None = None) -> EstimateHealth:
        """Health at ``t_ns`` (default the filter time) by the rules in the module docstring."""
        if not self.initialised or self._time.last_fix_ns is None:
            return EstimateHealth.LOST
        cfg = self.config
        t = self._time.t_ns if t_ns is None else t_ns
        assert t is not None
        since = (t - self._time.last_fix_ns) * 1e-9
        std = self.pos_std_max_m()
        if since > cfg.lost_after_s or std > cfg.lost_pos_std_m:
            return EstimateHealth.LOST
        if since > cfg.degraded_after_s or std > cfg.degraded_pos_std_m:
            return EstimateHealth.DEGRADED
        return EstimateHealth.HEALTHY

    def state(self) -> LocalisationState:
        """The current estimate (requires initialisation)."""
        if not self.initialised:
            raise RuntimeError("not initialised")
        x, p = self.kf.x[:, 0], self.kf.P
        t = self._time.t_ns
        assert t is not None
        return LocalisationState(
            t_ns=t,
            pos_w_m=x[_P].copy(),
            vel_w_mps=x[_V].copy(),
            accel_bias_b_mps2=x[_B].copy(),
            q_wb=self._q_wb if self._q_wb is not None else (0.0, 0.0, 0.0, 1.0),
            omega_b_radps=self._omega,
            pos_cov_w_m2=p[_P, _P].copy(),
            vel_cov_w_m2ps2=p[_V, _V].copy(),
            health=self.health(),
        )

    def with_config(self, **changes: object) -> LocalisationCore:
        """A fresh core with some config fields changed (convenience for studies)."""
        return LocalisationCore(replace(self.config, **changes))  # type: ignore[arg-type]

