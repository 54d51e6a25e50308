"""``navigator``: the LiDAR navigator on the bus (a thin shell over
:mod:`services.onboard.navigator.core`).

Per LiDAR scan (``scan`` = :data:`~messages.topics.LIDAR_SCAN`) the node picks the state
estimate (``estimate`` = :data:`~messages.topics.STATE_ESTIMATE`) nearest to the scan stamp
from a short buffer, runs :meth:`NavigatorCore.step` and publishes the resulting
:class:`~messages.navigation.Waypoint` on ``waypoint`` (:data:`~messages.topics.WAYPOINT`);
the core's hold outputs (bad scan, end of tunnel, mission complete, obstacle) are published too,
flagged ``hold``, so the tracker stops. The connectivity graph goes out on ``graph``
(:data:`~messages.topics.NAV_GRAPH`) at ``graph_rate_hz`` of the service clock. Each fresh scan
outside a junction also gives the vehicle's offset from the measured section centre on
``axis_offset`` (:data:`~messages.topics.NAV_AXIS_OFFSET`, always from polygon centroids), which
the EKF can fuse against the design axis.

A scan with per-point times (``t_offset_ns``: a spinning LiDAR's sweep, the simulator's with its
errors on, the Ouster driver's) is first deskewed (``deskew``, on by default) to its stamp with
the motion of that estimate (world velocity, body rate; :mod:`domain.deskew`), so the core sees
the sweep as if taken at once (counter ``deskewed``).

Scans are large and a step takes tens of milliseconds, so the scan subscription keeps only
``scan_depth`` samples: under load the oldest scans drop (``dropped.scan``) rather than queue.

Counters: ``status.<NavStatus>`` per processed scan; ``skipped.no_estimate``,
``skipped.stale_estimate``, ``skipped.invalid_estimate`` for scans not processed;
``step_errors`` for a scan the core refused. The state goes DEGRADED when no scan has produced a
fresh waypoint for ``degraded_after_s`` of scan time (bad scans or no usable estimate), and back
to RUNNING on the next good one.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

from domain.deskew import SweepMotion, deskew_xyzi
from domain.frames import wrap_pi
from domain.vehicle import VehicleSpec
from messages.common import EstimateHealth, ServiceState
from messages.navigation import AxisOffset
from messages.rotation import yaw_of_quat
from messages.sensors import LidarScan
from messages.state import StateEstimate
from messages.topics import LIDAR_SCAN, NAV_AXIS_OFFSET, NAV_GRAPH, STATE_ESTIMATE, WAYPOINT
from services.onboard.navigator.core import (
    NavigatorCore,
    NavigatorInput,
    NavigatorParams,
    NavOutput,
    NavStatus,
    VehiclePose,
)
from services.runtime.service import Service

__all__ = ["NavigatorNode", "NavigatorNodeConfig"]


@dataclass(frozen=True)
class NavigatorNodeConfig:
    """``navigator`` parameters.

    ``core``: the core's :class:`NavigatorParams` (the ``[...params.core]`` table);
    ``vehicle``: the profile's ``[vehicle]``, whose ``lidar_mount`` (``t_bs_m`` [m], ``q_bs``
    x, y, z, w) is the LiDAR frame in the body frame (the simulated LiDAR's too);
    ``mission_length_m``: distance to fly [m] (``inf``: until the tunnel
    ends); ``max_estimate_age_s``: the estimate used for a scan must be stamped within this of
    the scan [s]; ``estimate_buffer``: estimates kept to match scan stamps;
    ``graph_rate_hz``: graph publication rate; ``scan_depth``: scans queued at most;
    ``degraded_after_s``: scan time without a fresh waypoint before DEGRADED [s];
    ``deskew``: deskew scans that carry per-point times with the estimate's motion.
    """

    core: NavigatorParams = field(default_factory=NavigatorParams)
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    mission_length_m: float = math.inf
    max_estimate_age_s: float = 0.2
    estimate_buffer: int = 64
    graph_rate_hz: float = 1.0
    scan_depth: int = 2
    degraded_after_s: float = 1.0
    deskew: bool = True

    def __post_init__(self) -> None:
        if not self.max_estimate_age_s > 0:
            raise ValueError("max_estimate_age_s must be > 0")
        if self.estimate_buffer < 1 or self.scan_depth < 1:
            raise ValueError("estimate_buffer and scan_depth must be >= 1")
        if not self.graph_rate_hz > 0:
            raise ValueError("graph_rate_hz must be > 0")
        if not self.mission_length_m > 0:
            raise ValueError("mission_length_m must be > 0 (inf: no limit)")
        if not self.degraded_after_s >= 0:
            raise ValueError("degraded_after_s must be >= 0")


class NavigatorNode(Service[NavigatorNodeConfig]):
    """Scan + estimate -> waypoint, and the node graph (see the module docstring)."""

    Config = NavigatorNodeConfig
    inputs = {"scan": LIDAR_SCAN, "estimate": STATE_ESTIMATE}
    outputs = {"waypoint": WAYPOINT, "graph": NAV_GRAPH, "axis_offset": NAV_AXIS_OFFSET}

    def setup(self) -> None:
        cfg = self.config
        self.core = NavigatorCore(cfg.core, cfg.vehicle.lidar_mount,
                              cfg.mission_length_m)
        self._estimates: collections.deque[StateEstimate] = collections.deque(
            maxlen=cfg.estimate_buffer)
        self._max_age_ns = round(cfg.max_estimate_age_s * 1e9)
        self._bad_since_ns: int | None = None
        self.last_output: NavOutput | None = None
        self._wp_pub = self.publisher("waypoint")
        self._graph_pub = self.publisher("graph")
        self._axis_pub = self.publisher("axis_offset")
        self.subscribe("estimate", self._on_estimate, depth=100)
        self.subscribe("scan", self._on_scan, depth=cfg.scan_depth)
        self.timer(1.0 / cfg.graph_rate_hz, self._publish_graph, name="graph")

    # ---------------------------------------------------------------- handlers

    def _on_estimate(self, est: StateEstimate) -> None:
        if self._estimates and est.t_ns < self._estimates[-1].t_ns:
            self._estimates.clear()  # time went back (a replay loop): start over
        self._estimates.append(est)

    def _estimate_for(self, t_ns: int) -> StateEstimate | None:
        """The buffered estimate nearest to ``t_ns`` if usable, else None (counted)."""
        if not self._estimates:
            self.counters["skipped.no_estimate"] += 1
            return None
        est = min(self._estimates, key=lambda e: abs(e.t_ns - t_ns))
        if abs(est.t_ns - t_ns) > self._max_age_ns:
            self.counters["skipped.stale_estimate"] += 1
            return None
        if est.health is EstimateHealth.LOST or not all(
                math.isfinite(v) for v in (*est.pos_w_m, *est.vel_w_mps, *est.q_wb)):
            self.counters["skipped.invalid_estimate"] += 1
            return None
        return est

    def _on_scan(self, scan: LidarScan) -> None:
        est = self._estimate_for(scan.t_ns)
        if est is None:
            self._note_bad(scan.t_ns, "no usable state estimate for the scans")
            return
        try:
            inp = NavigatorInput.from_scan(scan, VehiclePose.from_state(est))
            if self.config.deskew and scan.t_offset_ns is not None:
                motion = SweepMotion(est.vel_w_mps, est.omega_b_radps, est.q_wb)
                inp = NavigatorInput(scan.t_ns, deskew_xyzi(
                    scan.xyzi, scan.t_offset_ns, motion, self.config.vehicle.lidar_mount),
                    inp.pose)
                self.counters["deskewed"] += 1
            out = self.core.step(inp)
        except (ValueError, FloatingPointError) as exc:  # e.g. a zero quaternion
            self.counters["step_errors"] += 1
            self.last_error = f"step: {exc}"
            self._note_bad(scan.t_ns, f"navigator step failed: {exc}")
            return
        self.last_output = out
        self.counters[f"status.{out.status.value}"] += 1
        self._wp_pub.publish(out.waypoint)
        if out.axis_offset is not None and out.fresh:
            left, up, s_left, s_up = out.axis_offset
            yaw = yaw_of_quat(est.q_wb)
            d = out.axis_direction  # the axis' direction in the estimate's world: a heading fix
            self._axis_pub.publish(AxisOffset(
                scan.t_ns, left, up, s_left, s_up, yaw, est.pos_w_m,
                *((0.0, 0.0, 0.0) if d is None else (wrap_pi(yaw + d[0]), d[1], d[2]))))
            self.counters["axis_offsets"] += 1
        if out.fresh or out.status in (NavStatus.END_OF_TUNNEL, NavStatus.MISSION_COMPLETE):
            self._bad_since_ns = None
            if self.state is ServiceState.DEGRADED:
                self.set_state(ServiceState.RUNNING)
        else:
            self._note_bad(scan.t_ns, f"bad scans: {out.reason}")

    def _note_bad(self, t_ns: int, reason: str) -> None:
        if self._bad_since_ns is None or t_ns < self._bad_since_ns:
            self._bad_since_ns = t_ns
        if t_ns - self._bad_since_ns >= round(self.config.degraded_after_s * 1e9):
            self.set_state(ServiceState.DEGRADED, reason)

    def _publish_graph(self, t_ns: int) -> None:
        if self.core.scan_index == 0:
            return
        self._graph_pub.publish(self.core.graph(t_ns))
        self.counters["graphs"] += 1
