"""Body poses over time and the camera's optical pose: shared by the camera recorder (online) and
the inspection (offline, from a run's estimates).

:class:`PoseBuffer` keeps body-pose estimates (time-ordered) and :meth:`PoseBuffer.pose_at`
interpolates the body pose at any time inside the buffer: linear in position, spherical-linear
(:func:`slerp`, shortest arc) in attitude. A time outside the buffer, or between two estimates
further apart than ``max_gap_s``, has no pose (``None``); it never extrapolates.

:func:`camera_pose` turns a body pose into the pose of the camera's **optical** frame (x right,
y down, z forward) by :func:`domain.camera.optical_pose`: ``t_w_opt = p_wb + R_wb t_bm`` and
``R_w_opt = R_wb R_bm R_MOUNT_OPTICAL``, with the mount ``(t_bm, q_bm)`` the camera's FLU frame
(x = optical axis) in the body.

Quaternions are ``(x, y, z, w)``, ``q_ab`` rotates vectors from ``b`` into ``a``.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from domain.camera import optical_pose
from domain.vehicle import SensorMount
from messages.rotation import matrix_to_quat, quat_normalize, yaw_of_quat

__all__ = ["PoseBuffer", "ProgressCounter", "TimedPose", "camera_pose", "forward_step",
           "slerp"]


class ProgressCounter:
    """Distance flown forward [m]: the horizontal displacement along the vehicle's heading, in
    steps of at least ``min_step_m`` (shared by the navigator's ``T_l`` count and the mission
    manager's length).

    A step is taken once the estimate is ``min_step_m`` or more from the last anchor, and adds
    its component along the heading (``yaw_of_quat(q_wb)``), signed: an estimate that jitters
    (hover, a hold, UWB NLOS outliers of tens of cm, a restarted EKF) adds nothing on average,
    sideways jumps add nothing at all, and moving back counts back. (The path length, the sum
    of |step|, made 30 % NLOS count 24.4 m for 20.5 m flown: every outlier added.) In a bend
    the heading follows the axis, so the count is the arc length flown."""

    def __init__(self, min_step_m: float = 0.25) -> None:
        self.min_step_m = float(min_step_m)
        self.distance_m = 0.0
        self._anchor: tuple[float, float] | None = None

    def reset(self, pos_w_m: ArrayLike, distance_m: float | None = None) -> None:
        """Anchor at ``pos_w_m`` [m, world] (and set the count, when given)."""
        p = np.asarray(pos_w_m, dtype=np.float64)
        self._anchor = (float(p[0]), float(p[1]))
        if distance_m is not None:
            self.distance_m = float(distance_m)

    def update(self, pos_w_m: ArrayLike, q_wb: ArrayLike) -> float:
        """Feed one estimate (position [m, world], attitude (x, y, z, w)); returns the count."""
        p = np.asarray(pos_w_m, dtype=np.float64)
        if self._anchor is None:
            self.reset(p)
            return self.distance_m
        advance = forward_step(self._anchor, p, q_wb, self.min_step_m)
        if advance is not None:
            self.distance_m += advance
            self._anchor = (float(p[0]), float(p[1]))
        return self.distance_m


def forward_step(anchor_xy: tuple[float, float], pos_w_m: ArrayLike, q_wb: ArrayLike,
                 min_step_m: float) -> float | None:
    """The signed advance [m] along the heading of ``q_wb`` (x, y, z, w) from ``anchor_xy`` to
    ``pos_w_m`` [m, world] once they are ``min_step_m`` or more apart horizontally, else
    ``None`` (no step yet: keep the anchor). See :class:`ProgressCounter`."""
    p = np.asarray(pos_w_m, dtype=np.float64)
    dx, dy = float(p[0]) - anchor_xy[0], float(p[1]) - anchor_xy[1]
    if math.hypot(dx, dy) < min_step_m:
        return None
    yaw = yaw_of_quat(np.asarray(q_wb, dtype=np.float64))
    return dx * math.cos(yaw) + dy * math.sin(yaw)


@dataclass(frozen=True)
class TimedPose:
    """A body pose at ``t_ns``: position [m, world] and attitude ``q_wb`` (x, y, z, w)."""

    t_ns: int
    position: NDArray[np.float64]
    quat_xyzw: NDArray[np.float64]


def slerp(q0: ArrayLike, q1: ArrayLike, a: float) -> NDArray[np.float64]:
    """Spherical linear interpolation from ``q0`` (``a = 0``) to ``q1`` (``a = 1``), shortest
    arc; normalised output."""
    p = quat_normalize(q0)
    q = quat_normalize(q1)
    d = float(np.dot(p, q))
    if d < 0.0:  # q and -q are the same rotation: take the short way
        q, d = -q, -d
    if d > 0.9995:  # nearly identical: lerp is exact to 1e-7 and avoids 0/0
        return quat_normalize(p + a * (q - p))
    th = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(th)
    return quat_normalize((np.sin((1.0 - a) * th) * p + np.sin(a * th) * q) / s)


class PoseBuffer:
    """Time-ordered body poses (at most ``max_len``; the oldest are dropped).

    ``max_gap_s``: two estimates further apart than this are not interpolated across.
    Out-of-order estimates are inserted in place; an estimate with an existing stamp replaces it.
    """

    def __init__(self, max_len: int = 2000, max_gap_s: float = 0.5) -> None:
        if max_len < 2 or max_gap_s <= 0:
            raise ValueError("need max_len >= 2 and max_gap_s > 0")
        self.max_gap_ns = int(max_gap_s * 1e9)
        self._t: deque[int] = deque(maxlen=max_len)
        self._p: deque[TimedPose] = deque(maxlen=max_len)

    def __len__(self) -> int:
        return len(self._t)

    @property
    def span_ns(self) -> tuple[int, int] | None:
        return (self._t[0], self._t[-1]) if self._t else None

    def add(self, t_ns: int, position: ArrayLike, quat_xyzw: ArrayLike) -> None:
        pose = TimedPose(int(t_ns), np.asarray(position, dtype=np.float64).reshape(3).copy(),
                         quat_normalize(quat_xyzw))
        if not self._t or t_ns > self._t[-1]:
            self._t.append(pose.t_ns)
            self._p.append(pose)
            return
        t = list(self._t)
        k = bisect.bisect_left(t, pose.t_ns)
        if k < len(t) and t[k] == pose.t_ns:
            self._p[k] = pose
            return
        if len(t) == self._t.maxlen and k == 0:
            return  # older than everything in a full buffer
        self._t.insert(k, pose.t_ns)
        self._p.insert(k, pose)

    def clear(self) -> None:
        self._t.clear()
        self._p.clear()

    def pose_at(self, t_ns: int) -> TimedPose | None:
        """The interpolated body pose at ``t_ns``, or ``None`` (outside the buffer or in a gap
        longer than ``max_gap_s``)."""
        if not self._t or t_ns < self._t[0] or t_ns > self._t[-1]:
            return None
        t = self._t
        k = bisect.bisect_left(t, t_ns)
        if t[k] == t_ns:
            return self._p[k]
        a_pose, b_pose = self._p[k - 1], self._p[k]
        gap = b_pose.t_ns - a_pose.t_ns
        if gap > self.max_gap_ns:
            return None
        a = (t_ns - a_pose.t_ns) / gap
        pos = (1.0 - a) * a_pose.position + a * b_pose.position
        return TimedPose(int(t_ns), pos, slerp(a_pose.quat_xyzw, b_pose.quat_xyzw, a))

    def newer_than(self, t_ns: int) -> bool:
        """Whether an estimate at or after ``t_ns`` has arrived (a frame at ``t_ns`` can be
        decided: interpolated or dropped)."""
        return bool(self._t) and self._t[-1] >= t_ns


def camera_pose(
    body_position: ArrayLike,
    q_wb: ArrayLike,
    mount_position_b_m: ArrayLike = (0.15, 0.0, 0.0),
    mount_quat_b_xyzw: ArrayLike = (0.0, 0.0, 0.0, 1.0),
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Optical-frame position [m, world] and quaternion ``q_w_opt`` (x, y, z, w) of a camera
    on a body at ``(body_position, q_wb)`` (see the module docstring)."""
    mount = SensorMount(tuple(np.asarray(mount_position_b_m, dtype=np.float64).reshape(3)),
                        tuple(np.asarray(mount_quat_b_xyzw, dtype=np.float64).reshape(4)))
    t, r = optical_pose(body_position, q_wb, mount)
    return t, quat_normalize(matrix_to_quat(r))
