"""What the simulator's sensor nodes share: the sample grid, per-sample noise streams, mounts.

Determinism contract (every sensor node):

* A sensor samples on a fixed grid of sim times ``t_k = round(k * 1e9 / rate_hz)`` [ns]. The
  sample for grid time ``t_k`` is taken from the **crossing truth**: the first
  :class:`~messages.sim.SimTruth` with ``t_ns >= t_k``, and is stamped with that truth's
  ``t_ns`` (never wall time). The IMU instead interpolates to ``t_k`` (see ``sim.nodes.imu``).
* A truth is known to be the crossing one only if the truth just before it (``step - 1``) was
  seen too (or it lies exactly on the grid). When truths were dropped around a grid time (an
  overloaded node under a bounded subscription queue) the sample is **skipped** (counter
  ``skipped``) rather than taken from a later truth: every sample a node does publish is the one
  an unloaded run publishes.
* The noise of sample ``k`` comes from its own generator ``default_rng([seed, salt, k])``
  (:func:`sample_rng`), so a skipped sample does not shift the noise of later ones.

Same truth sequence + same seed => byte-identical payloads (tested in
``tests/sim/test_sensor_nodes.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from messages.rotation import quat_mul, quat_to_matrix
from messages.sim import SimTruth

__all__ = ["Crossing", "SampleGrid", "mount_pose", "quat_mul", "sample_rng"]


def sample_rng(seed: int, salt: int, k: int) -> np.random.Generator:
    """The noise generator of sample ``k`` of a sensor (``salt`` tells sensors apart)."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, salt, max(int(k), 0)])


def mount_pose(truth: SimTruth, mount_position_b_m: ArrayLike,
               mount_quat_b_xyzw: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World position [m] and orientation ``q_ws (x, y, z, w)`` of a sensor mounted at
    ``mount_position_b_m`` / ``mount_quat_b_xyzw`` (sensor -> body) on the true body pose."""
    r_wb = quat_to_matrix(truth.q_wb)
    pos = np.asarray(truth.pos_w_m, dtype=np.float64) + r_wb @ np.asarray(mount_position_b_m,
                                                                          dtype=np.float64)
    q = quat_mul(truth.q_wb, mount_quat_b_xyzw)
    return pos, q / np.linalg.norm(q)


@dataclass(frozen=True)
class Crossing:
    """A grid time ``t_k = grid.time_ns(k)`` reached by ``truth`` (the crossing truth)."""

    k: int
    grid_t_ns: int
    truth: SimTruth


class SampleGrid:
    """Tracks a sensor's sample grid over the truth stream (see the module docstring).

    :meth:`feed` each truth in arrival order; it returns the :class:`Crossing` to sample now
    (or None). A truth older than the previous one (a restarted sim, a looping replay) starts
    the grid afresh. ``skipped`` counts grid times lost to gaps in the truth stream.
    """

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be > 0")
        self.rate_hz = float(rate_hz)
        self.skipped = 0
        self._prev: SimTruth | None = None

    def time_ns(self, k: int) -> int:
        """Grid time ``t_k`` [ns] (computed from ``k``, so it never drifts)."""
        return round(k * 1e9 / self.rate_hz)

    def index_at_or_before(self, t_ns: int) -> int:
        """Largest ``k`` with ``t_k <= t_ns``."""
        k = int(np.floor(t_ns * self.rate_hz / 1e9))
        while self.time_ns(k + 1) <= t_ns:
            k += 1
        while self.time_ns(k) > t_ns:
            k -= 1
        return k

    def feed(self, truth: SimTruth) -> Crossing | None:
        prev = self._prev
        if prev is not None and truth.t_ns <= prev.t_ns:
            if truth.t_ns == prev.t_ns:
                return None  # a duplicate
            prev = None  # time went back: start again
        self._prev = truth
        k = self.index_at_or_before(truth.t_ns)
        on_grid = self.time_ns(k) == truth.t_ns
        if prev is None:
            return Crossing(k, truth.t_ns, truth) if on_grid else None
        kp = self.index_at_or_before(prev.t_ns)
        if k == kp:
            return None  # no grid time in (prev, truth]
        if truth.step != prev.step + 1:
            # truths were lost: the crossing truth of some grid time may be among them
            if on_grid:
                self.skipped += k - kp - 1
                return Crossing(k, truth.t_ns, truth)
            self.skipped += k - kp
            return None
        self.skipped += k - kp - 1  # a sensor faster than the truth stream keeps the latest
        return Crossing(k, self.time_ns(k), truth)
