"""Deskewing a spinning LiDAR's sweep: every point re-expressed in the sensor frame at one
reference time (pure numpy; used onboard by the navigator).

A spinning LiDAR measures its columns one after another over the sweep (100 ms at 10 Hz) and
reports each point in the sensor frame *of its own firing time*; a vehicle moving during the
sweep therefore bends the cloud (3 m/s over 100 ms: 30 cm). Given each point's time offset from
the reference time (``t_offset_ns`` of a :class:`~messages.sensors.LidarScan`, whose ``t_ns`` is
the usual reference) and the body's motion over the sweep, :func:`deskew_points` moves every
point into the sensor frame at the reference time.

Motion model (:class:`SweepMotion`): over the sweep the body moves with a constant world
velocity ``vel_w_mps`` and turns at a constant body rate ``omega_b_radps`` from its attitude
``q_wb`` at the reference time: ``R_wb(t) = R_wb(0) Exp(omega_b t)``,
``p_wb(t) = p_wb(0) + v_w t`` (what a state estimate gives: velocity in the world, rate in the
body). Or from two poses (:meth:`SweepMotion.between`), the constant motion joining them.

With the mount ``(t_bs, R_bs)`` (sensor -> body, :class:`~domain.vehicle.SensorMount`), a point
``p`` measured ``dt`` after the reference time is, in the sensor frame at the reference time,
``p_ref = Exp(w_s dt) (p + c) - c + v_s dt`` with ``w_s = R_bs^T omega_b``,
``v_s = R_bs^T R_wb(0)^T v_w`` and ``c = R_bs^T t_bs`` (the lever arm: a sensor off the rotation
axis also translates when the body turns). Frames FLU, quaternions ``(x, y, z, w)``, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from domain.vehicle import SensorMount
from messages.rotation import quat_conj, quat_mul, quat_normalize, quat_to_matrix

__all__ = ["SweepMotion", "deskew_points", "deskew_xyzi"]


@dataclass(frozen=True)
class SweepMotion:
    """The body's motion over a sweep (see the module docstring): world velocity
    ``vel_w_mps`` [m/s], body rate ``omega_b_radps`` [rad/s] (FLU), attitude ``q_wb`` at the
    reference time (x, y, z, w)."""

    vel_w_mps: tuple[float, float, float]
    omega_b_radps: tuple[float, float, float]
    q_wb: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        vals = (*self.vel_w_mps, *self.omega_b_radps, *self.q_wb)
        if len(vals) != 10 or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"invalid sweep motion {self}")

    @classmethod
    def between(cls, t0_s: float, pos0_w_m: ArrayLike, q0_wb: ArrayLike, t1_s: float,
                pos1_w_m: ArrayLike, q1_wb: ArrayLike) -> SweepMotion:
        """The constant motion from pose 0 at ``t0_s`` to pose 1 at ``t1_s`` [s], referenced
        to pose 0: ``v_w = (p1 - p0) / dt``, ``omega_b = Log(R0^T R1) / dt``."""
        dt = float(t1_s) - float(t0_s)
        if not dt > 0:
            raise ValueError("need t1_s > t0_s")
        q0 = quat_normalize(q0_wb)
        dq = quat_mul(quat_conj(q0), quat_normalize(q1_wb))
        if dq[3] < 0:
            dq = -dq  # the short way round
        s = float(np.linalg.norm(dq[:3]))
        angle = 2.0 * math.atan2(s, float(dq[3]))
        rotvec = dq[:3] * (angle / s) if s > 1e-12 else 2.0 * dq[:3]
        v = (np.asarray(pos1_w_m, dtype=np.float64) - np.asarray(pos0_w_m, dtype=np.float64)) / dt
        return cls(tuple(float(x) for x in v), tuple(float(x) for x in rotvec / dt),
                   tuple(float(x) for x in q0))


def deskew_points(xyz_s_m: ArrayLike, dt_s: ArrayLike, motion: SweepMotion,
                  mount: SensorMount | None = None) -> NDArray[np.float64]:
    """Points ``(N, 3)`` measured in the sensor frame ``dt_s (N,)`` seconds after the reference
    time (negative: before it), re-expressed in the sensor frame at the reference time, for a
    sensor on ``mount`` (default: at the body origin) of a body moving as ``motion``. Returns
    ``(N, 3)`` float64; NaN rows (no-returns) stay NaN."""
    p = np.asarray(xyz_s_m, dtype=np.float64).reshape(-1, 3)
    out = np.empty_like(p)
    _deskew_into(p, np.asarray(dt_s, dtype=np.float64).reshape(-1), motion, mount, out)
    return out


def _deskew_into(p: NDArray, dt: NDArray[np.float64], motion: SweepMotion,
                 mount: SensorMount | None, out: NDArray) -> None:
    """:func:`deskew_points` of ``p (N, >=3)`` (float32 or float64) into ``out[:, :3]``.

    ``p_ref = Exp(w_s dt) (p + c) - c + v_s dt = R(dt) p + b(dt)`` with the Rodrigues matrix
    ``R(dt)`` and ``b(dt) = R(dt) c - c + v_s dt``: 9 + 3 coefficients per point time. A
    spinning LiDAR's scan is rows of one sweep's column times (the per-point times repeat every
    ``period`` points, :func:`_period`), so the coefficients are computed once per column and
    broadcast over the rows; each output component is then three multiply-adds per point, in
    place in two reused buffers (no per-point cos / sin, no (N, 3) temporaries: 131k points,
    ~4x faster than per-point Rodrigues on component arrays)."""
    n = len(p)
    if len(dt) != n:
        raise ValueError(f"{len(dt)} point times for {n} points")
    mount = mount if mount is not None else SensorMount()
    r_bs = quat_to_matrix(mount.q_bs)
    r_wb = quat_to_matrix(motion.q_wb)
    w_s = r_bs.T @ np.asarray(motion.omega_b_radps, dtype=np.float64)
    v_s = r_bs.T @ (r_wb.T @ np.asarray(motion.vel_w_mps, dtype=np.float64))
    c = r_bs.T @ np.asarray(mount.t_bs_m, dtype=np.float64)
    period = _period(dt)
    shape = (n,) if period is None else (n // period, period)
    t = dt if period is None else dt[:period]
    rate = float(np.linalg.norm(w_s))
    if rate > 1e-12:  # Rodrigues: R = cos I + sin [k]x + (1 - cos) k k^T, k = w_s / rate
        k = w_s / rate
        th = rate * t
        cos, sin = np.cos(th), np.sin(th)
        skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        rot = (cos[:, None, None] * np.eye(3) + sin[:, None, None] * skew
               + (1.0 - cos)[:, None, None] * np.outer(k, k))  # (m, 3, 3)
    else:
        rot = np.broadcast_to(np.eye(3), (len(t), 3, 3))
    b = rot @ c - c + t[:, None] * v_s  # (m, 3)
    cols = [p[:, j].reshape(shape) for j in range(3)]
    acc = np.empty(shape)
    tmp = np.empty(shape)
    for i in range(3):
        np.multiply(cols[0], rot[:, i, 0], out=acc)
        acc += np.multiply(cols[1], rot[:, i, 1], out=tmp)
        acc += np.multiply(cols[2], rot[:, i, 2], out=tmp)
        np.add(acc, b[:, i], out=out[:, i].reshape(shape))


def _period(dt: NDArray[np.float64]) -> int | None:
    """The smallest ``p`` with ``dt`` made of identical rows of ``p`` times, if ``dt`` has
    enough points to be worth it and there is one (two passes over ``dt``), else None."""
    n = len(dt)
    if n < 4096:
        return None
    repeats = np.flatnonzero(dt[1:] == dt[0])
    if not len(repeats):
        return None
    p = int(repeats[0]) + 1
    if n % p or p > n // 2:
        return None
    if not np.array_equal(dt.reshape(-1, p), np.broadcast_to(dt[:p], (n // p, p))):
        return None
    return p


def deskew_xyzi(xyzi: NDArray[np.float32], t_offset_ns: ArrayLike, motion: SweepMotion,
                mount: SensorMount | None = None, ref_offset_ns: int = 0
                ) -> NDArray[np.float32]:
    """A LidarScan's ``xyzi (N, 4)`` float32 with its per-point ``t_offset_ns (N,)`` [ns after
    the scan's ``t_ns``] deskewed to ``t_ns + ref_offset_ns`` (see :func:`deskew_points`);
    intensity and NaN rows are kept. Returns a new ``(N, 4)`` float32 array."""
    dt = (np.asarray(t_offset_ns).astype(np.int64) - int(ref_offset_ns)) * 1e-9
    out = np.empty_like(xyzi, dtype=np.float32)
    _deskew_into(xyzi, dt, motion, mount, out)
    out[:, 3] = xyzi[:, 3]
    return out
