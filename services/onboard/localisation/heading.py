"""Heading observation: the offset between the FCU's yaw and the world's, from the LiDAR's axis.

The flight controller has no usable magnetometer underground (steel, rebar, cables): its yaw is
gyro-integrated and drifts with the z gyro bias (sim: :mod:`sim.fcu.ahrs`; a Pixhawk's EKF2
without a heading source does the same). The localisation flies on ``q_world = Rz(delta) q_fcu``
and this pure core estimates ``delta`` [rad]: the FCU frame's yaw offset from the world.

Observation: the navigator's straight-line fit of the LiDAR cross-section centroids gives the
tunnel axis' direction in the estimate's world, ``psi_meas`` (:class:`~messages.navigation.
AxisOffset`'s ``axis_yaw_rad``); the tunnel design says where the axis really points,
``psi_design`` (at the fit's station). The estimate's yaw error is ``psi_meas - psi_design``,
so the offset that would have been right is ``z = delta_used - wrap(psi_meas - psi_design)``,
with ``delta_used`` the offset the scan was placed with (:meth:`HeadingCore.offset_at` at the
scan's time).

State ``[delta, delta_rate]`` (the drift of a constant gyro bias is a ramp: a rate state
follows it without lag), constant-rate model with white-noise rate (the gyro's bias random
walk) and white-noise angle (the gyro's angle random walk); scalar Kalman update per fix,
gated at the chi-square 99 % bound (1 dof); ``reset_after`` consecutive rejections re-open
the covariance (the design is a trusted absolute reference: a stuck estimate must not stay
stuck). Integer-nanosecond time, no clock, no bus.
"""

from __future__ import annotations

import collections
import enum
import math
from dataclasses import dataclass

import numpy as np

from domain.frames import wrap_pi

CHI2_1DOF_99 = 6.634896601021214


@dataclass(frozen=True)
class HeadingParams:
    """Tuning of :class:`HeadingCore`.

    * ``initial_std_rad``: 1-sigma of the offset before the first fix (the FCU's boot heading:
      a few degrees); ``initial_rate_std_radps``: of its rate (the FCU's residual z gyro bias,
      0.1 deg/s for the ICM-42688-P; a larger prior lets the short-term wobble of the FCU's yaw
      through manoeuvres pass for a rate, which then runs away while no fix comes: measured
      +1.2 deg over a 10 s landing with 0.3 deg/s);
    * ``angle_noise_rad_rts``: angle random walk of the FCU's yaw [rad/sqrt(s)] (its gyro's
      white noise, vibration included); ``rate_noise_radps_rts``: random walk of the rate
      [rad/s/sqrt(s)] (the gyro's bias instability, with margin);
    * ``min_std_rad``: floor on a fix's 1-sigma (the fit's standard error is optimistic about
      an as-built lining that deviates from the design); ``design_std_rad``: the design
      axis' own direction error, added in quadrature;
    * ``reset_after``: consecutive gated fixes that re-open the covariance.
    """

    initial_std_rad: float = math.radians(3.0)
    initial_rate_std_radps: float = math.radians(0.1)
    angle_noise_rad_rts: float = 1.0e-3
    rate_noise_radps_rts: float = 1.0e-4
    min_std_rad: float = 0.003
    design_std_rad: float = 0.003
    reset_after: int = 20
    history: int = 64
    """Offsets remembered for :meth:`HeadingCore.offset_at` (one per fix and per query)."""

    def __post_init__(self) -> None:
        vals = (self.initial_std_rad, self.initial_rate_std_radps, self.angle_noise_rad_rts,
                self.rate_noise_radps_rts, self.min_std_rad, self.design_std_rad)
        if min(vals) < 0 or not all(math.isfinite(v) for v in vals):
            raise ValueError("heading noise figures must be finite and >= 0")
        if self.reset_after < 1 or self.history < 2:
            raise ValueError("reset_after must be >= 1 and history >= 2")


class HeadingVerdict(enum.Enum):
    """What :meth:`HeadingCore.update` did with a fix."""

    FUSED = "fused"
    GATED = "gated"
    RESET = "reset"
    """Gated ``reset_after`` times in a row: the covariance re-opened and this fix fused."""
    INVALID = "invalid"


class HeadingCore:
    """The FCU yaw offset filter (see the module doc)."""

    def __init__(self, params: HeadingParams | None = None,
                 initial_offset_rad: float = 0.0) -> None:
        self.p = p = params or HeadingParams()
        self.x = np.array([float(initial_offset_rad), 0.0])
        self.P = np.diag([p.initial_std_rad ** 2, p.initial_rate_std_radps ** 2])
        self.t_ns: int | None = None
        self.rejected_in_row = 0
        self.fused = 0
        self.gated = 0
        self._hist: collections.deque[tuple[int, float, float]] = collections.deque(
            maxlen=p.history)

    def _predicted(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        if self.t_ns is None or t_ns <= self.t_ns:
            return self.x.copy(), self.P.copy()
        dt = (t_ns - self.t_ns) * 1e-9
        f = np.array([[1.0, dt], [0.0, 1.0]])
        qa, qr = self.p.angle_noise_rad_rts ** 2, self.p.rate_noise_radps_rts ** 2
        q = np.array([[qa * dt + qr * dt ** 3 / 3.0, qr * dt ** 2 / 2.0],
                      [qr * dt ** 2 / 2.0, qr * dt]])
        return f @ self.x, f @ self.P @ f.T + q

    def offset(self, t_ns: int | None = None) -> float:
        """The offset ``delta`` [rad] at ``t_ns`` (default: the last fix's time), wrapped."""
        if t_ns is None or self.t_ns is None:
            return wrap_pi(float(self.x[0]))
        return wrap_pi(float(self.x[0] + self.x[1] * max(t_ns - self.t_ns, 0) * 1e-9))

    def remember(self, t_ns: int) -> float:
        """The offset at ``t_ns``, remembered as the one applied then (:meth:`offset_at`)."""
        d = self.offset(t_ns)
        if not self._hist or t_ns > self._hist[-1][0]:
            self._hist.append((t_ns, d, float(self.x[1])))
        return d

    def offset_at(self, t_ns: int) -> float:
        """The offset that was applied at ``t_ns``: from the latest remembered state at or
        before it (the current one when none is)."""
        for t, d, r in reversed(self._hist):
            if t <= t_ns:
                return wrap_pi(d + r * (t_ns - t) * 1e-9)
        return self.offset(t_ns)

    @property
    def std_rad(self) -> float:
        """1-sigma of the offset [rad]."""
        return math.sqrt(max(float(self.P[0, 0]), 0.0))

    @property
    def rate_radps(self) -> float:
        """The offset's rate [rad/s] (minus the FCU's residual z gyro bias)."""
        return float(self.x[1])

    def update(self, t_ns: int, offset_meas_rad: float, std_rad: float) -> HeadingVerdict:
        """Fuse a measured offset [rad] (``delta_used - wrap(psi_meas - psi_design)``) with
        its 1-sigma [rad] at ``t_ns`` [ns]. A fix older than the filter is fused at the filter's
        time (the offset changes by micro-radians in a scan's latency)."""
        if not (math.isfinite(offset_meas_rad) and math.isfinite(std_rad) and std_rad > 0.0):
            return HeadingVerdict.INVALID
        t = t_ns if self.t_ns is None else max(t_ns, self.t_ns)
        x, P = self._predicted(t)
        r = max(std_rad, self.p.min_std_rad) ** 2 + self.p.design_std_rad ** 2
        y = wrap_pi(offset_meas_rad - float(x[0]))
        s = float(P[0, 0]) + r
        verdict = HeadingVerdict.FUSED
        if y * y / s > CHI2_1DOF_99:
            self.rejected_in_row += 1
            if self.rejected_in_row < self.p.reset_after:
                self.gated += 1
                self.x, self.P, self.t_ns = x, P, t
                return HeadingVerdict.GATED
            P = np.diag([y * y + self.p.initial_std_rad ** 2, self.p.initial_rate_std_radps ** 2])
            s = float(P[0, 0]) + r
            verdict = HeadingVerdict.RESET
        self.rejected_in_row = 0
        k = P[:, 0] / s
        x = x + k * y
        P = P - np.outer(k, P[0, :])
        self.x, self.P, self.t_ns = x, 0.5 * (P + P.T), t
        self.fused += 1
        return verdict
