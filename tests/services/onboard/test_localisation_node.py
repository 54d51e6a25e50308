"""``localisation`` node over the in-memory bus: simulated IMU (250 Hz) + FCU attitude + UWB
ranges (10 Hz, anchors along a 100 m highway tunnel) in, a StateEstimate per IMU sample out that
tracks the truth; outliers gated; attitude required."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from domain.frames import wrap_pi
from messages.common import EstimateHealth, ServiceState
from messages.control import AttitudeState
from messages.navigation import AxisOffset
from messages.rotation import quat_mul, yaw_of_quat
from messages.sensors import UwbRangeSet
from services.onboard.localisation.core import LocalisationParams
from services.onboard.localisation.node import (
    AxisFusionConfig,
    InitMode,
    LocalisationNode,
    LocalisationNodeConfig,
)
from services.runtime.config import build_config
from services.runtime.registry import resolve_kind
from sim.sensors.imu import Imu, ImuConfig
from sim.sensors.uwb import AnchorLayout, Uwb, UwbConfig, anchors_along_tunnel
from sim.worlds.spec import WorldSpec
from sim.worlds.tunnel import highway_tunnel
from tests.conftest import ServiceRig

IMU_HZ = 250
DT_NS = 1_000_000_000 // IMU_HZ
UWB_EVERY = IMU_HZ // 10
YAW = 0.3
Q_WB = (0.0, 0.0, math.sin(YAW / 2), math.cos(YAW / 2))
P0 = np.array([3.0, 0.5, 1.5])
_TUNNEL = highway_tunnel(100.0)
# every 20 m an anchor on each wall, 2.5 m and 5.5 m above the floor, swapping sides: with one
# height only, the height is poorly observable (see tests/services/onboard/test_localisation.py)
ANCHORS = [replace(a, anchor_id=f"{a.anchor_id}{tag}")
           for tag, h, side in (("L", 2.5, 1), ("H", 5.5, -1))
           for a in anchors_along_tunnel(_TUNNEL, AnchorLayout(height_m=h, first_side=side))]


def truth(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Hover for 1 s, then a smooth start along the tunnel (x) to 1 m/s: position, accel."""
    tau = max(t_s - 1.0, 0.0)
    w = 2.0 * math.pi / 4.0
    if tau > 2.0:  # half a period of acceleration, then constant speed
        x = 2.0 * 0.5 + (tau - 2.0) * 1.0
        ax = 0.0
    else:
        x = 0.5 * (tau - math.sin(w * tau) / w)
        ax = 0.5 * w * math.sin(w * tau)
    return P0 + np.array([x, 0.0, 0.0]), np.array([ax, 0.0, 0.0])


class Rig(ServiceRig):
    """A simulated flight along the tunnel: IMU samples, FCU attitude and UWB ranges in."""

    def __init__(self, bus, start_service, typed_inbox, wait_until, **config) -> None:
        config.setdefault("initial_pos_w_m", tuple(P0))
        anchors = config.pop("_anchors", ANCHORS)
        super().__init__(bus, start_service, typed_inbox, wait_until, LocalisationNode,
                         name="localisation", config=LocalisationNodeConfig(**config))
        self.estimates = self.out["estimate"]
        self.imu_pub, self.att_pub = self.pubs["imu"], self.pubs["attitude"]
        self.uwb_pub = self.pubs["ranges"]
        self.imu = Imu(ImuConfig(rate_hz=IMU_HZ), seed=3)
        self.uwb = Uwb(anchors, UwbConfig(outlier_prob=0.0), seed=4)
        self.truth: dict[int, np.ndarray] = {}
        self.outliers = 0

    def fly(self, t_end_s: float, *, attitude: bool = True, outlier_every: int = 0,
            sync: bool = True, axis_offsets: bool = False,
            fcu_yaw_error: Callable[[float], float] | None = None) -> None:
        """``fcu_yaw_error(t_s)`` [rad]: the FCU reports its yaw that much short of the truth
        (a drifting gyro-integrated heading) and each axis offset carries the axis direction
        the scan saw (a heading fix)."""
        svc = self.svc

        def q_fcu(t_ns: int) -> tuple[float, ...]:
            if fcu_yaw_error is None:
                return Q_WB
            d = fcu_yaw_error(t_ns * 1e-9)
            return tuple(float(v) for v in quat_mul((0.0, 0.0, -math.sin(0.5 * d),
                                                      math.cos(0.5 * d)), Q_WB))

        axis_pub = self.pubs["axis_offset"] if axis_offsets else None
        if attitude:
            self.att_pub.publish(AttitudeState(t_ns=0, q_wb=Q_WB, omega_b_radps=(0, 0, 0)))
            self.wait_until(lambda: svc._attitude is not None)
        for k in range(int(t_end_s * IMU_HZ) + 1):
            t_ns = k * DT_NS
            pos, acc = truth(t_ns * 1e-9)
            self.truth[t_ns] = pos
            if attitude:
                self.att_pub.publish(AttitudeState(t_ns=t_ns, q_wb=q_fcu(t_ns),
                                                   omega_b_radps=(0.0, 0.0, 0.0)))
            reading = self.imu.step(acc, Q_WB, (0.0, 0.0, 0.0), dt_s=DT_NS * 1e-9)
            self.imu_pub.publish(Imu.to_message(reading, t_ns))
            if k % UWB_EVERY == 0:
                ranges = self.uwb.measure_message(pos, t_ns)
                n = k // UWB_EVERY
                if outlier_every and n % outlier_every == outlier_every - 1 and ranges.ranges:
                    r0 = ranges.ranges[0]
                    bad = type(r0)(**{**r0.__dict__, "range_m": r0.range_m + 5.0})
                    ranges = UwbRangeSet(ranges.t_ns, ranges.tag_id, (bad, *ranges.ranges[1:]))
                    self.outliers += 1
                self.uwb_pub.publish(ranges)
                if axis_pub is not None:  # what the navigator's scan of the section says
                    _, yz = _TUNNEL.centreline.world_to_section(pos[None])
                    off = yz[0] - _TUNNEL.profiles.centroid_at(np.array([pos[0]]))[0]
                    est = svc.core.state().pos_w_m if svc.core.initialised else tuple(pos)
                    if fcu_yaw_error is None:
                        axis_pub.publish(AxisOffset(t_ns, off[0] / math.cos(YAW), off[1], 0.02,
                                                    0.02, YAW, tuple(est)))
                    else:  # the straight tunnel runs along x: the scan sees it at -YAW
                        if sync:  # the estimate's yaw read once this sample's attitude is in
                            self.wait_until(lambda t=t_ns, n=k + 1: svc._attitude is not None
                                            and svc._attitude.t_ns >= t and svc.counters[
                                                "imu_samples"] >= n,
                                            what=f"attitude {k}")
                        yaw_est = (yaw_of_quat(svc.core.state().q_wb) if svc.core.initialised
                                   else yaw_of_quat(q_fcu(t_ns)))
                        axis_pub.publish(AxisOffset(
                            t_ns, off[0] / math.cos(YAW), off[1], 0.02, 0.02, yaw_est,
                            tuple(est), wrap_pi(yaw_est - YAW), 0.003, 3.0))
                if sync:  # lockstep every ranging cycle (the IMU queue never overflows)
                    self.wait_until(lambda n=k + 1: svc.counters["imu_samples"] >= n,
                                    what=f"imu sample {k}")
        done = "imu_samples" if attitude else "imu_without_attitude"
        self.wait_until(lambda: svc.counters[done] >= int(t_end_s * IMU_HZ) + 1)


@pytest.mark.parametrize("observe", [True, False])
def test_heading_observation_removes_the_fcu_yaw_drift(bus, start_service, typed_inbox,
                                                      wait_until, observe) -> None:
    """The FCU's yaw is 2 deg off at boot and drifts at 0.3 deg/s (no magnetometer): with the
    axis fixes' heading observation the estimate's yaw follows the truth within 0.3 deg after
    2 s; without it, it carries the FCU's error (issue 11)."""
    def err(t_s: float) -> float:
        return math.radians(2.0 + 0.3 * t_s)

    rig = Rig(bus, start_service, typed_inbox, wait_until,
              axis=AxisFusionConfig(enabled=True, observe_heading=observe),
              world=WorldSpec(length_m=100.0))
    rig.fly(6.0, axis_offsets=True, fcu_yaw_error=err)
    est = rig.estimates.wait_for(int(6.0 * IMU_HZ) + 1)
    late = [e for e in est if e.t_ns >= 2_000_000_000]
    yaw_err = max(abs(wrap_pi(yaw_of_quat(e.q_wb) - YAW)) for e in late)
    c = rig.svc.counters
    if observe:
        assert c["heading_fused"] >= 50 and c.get("heading_gated", 0) <= 3
        assert yaw_err < math.radians(0.3), math.degrees(yaw_err)
    else:
        assert c.get("heading_fused", 0) == 0
        assert yaw_err > math.radians(2.5)


def test_kind_and_config_from_toml_tables() -> None:
    assert resolve_kind("localisation") is LocalisationNode
    cfg = build_config(LocalisationNodeConfig, {
        "core": {"range_std_m": 0.15, "positive_gate_sigma": 2.0},
        "init_mode": "multilateration", "initial_pos_w_m": [2, 0, 0.3],
        "anchors": [["A000", [10.0, 5.95, 2.5]]], "output_rate_hz": 100})
    assert cfg.init_mode is InitMode.MULTILATERATION and cfg.core.range_std_m == 0.15
    assert cfg.anchors == (("A000", (10.0, 5.95, 2.5)),)
    with pytest.raises(ValueError):
        LocalisationNodeConfig(output_rate_hz=-1.0)


def test_estimate_tracks_truth_at_imu_rate_and_gates_outliers(bus, start_service, typed_inbox,
                                                              wait_until) -> None:
    rig = Rig(bus, start_service, typed_inbox, wait_until)
    rig.fly(6.0, outlier_every=5)
    n = int(6.0 * IMU_HZ) + 1
    est = rig.estimates.wait_for(n)
    svc = rig.svc
    # the counter is bumped after the put that the inbox may already have seen
    wait_until(lambda: svc.counters["published"] == n, what="the published counter")
    assert len(est) == n and svc.counters["published"] == n
    stamps = [e.t_ns for e in est]
    assert stamps == sorted(stamps)
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
    assert rate >= 100.0 and rate == pytest.approx(IMU_HZ, rel=0.01)
    err = np.array([np.linalg.norm(np.asarray(e.pos_w_m) - rig.truth[e.t_ns]) for e in est])
    settled = np.array([e.t_ns >= 1_000_000_000 for e in est])
    rmse = float(np.sqrt(np.mean(err[settled] ** 2)))
    assert rmse < 0.3, rmse
    assert err[settled].max() < 0.6
    last = est[-1]
    assert last.health is EstimateHealth.HEALTHY
    assert abs(last.vel_w_mps[0] - 1.0) < 0.3
    assert last.q_wb == pytest.approx(Q_WB)
    assert svc.state is ServiceState.RUNNING
    assert svc.counters["ranges_gated"] >= rig.outliers >= 10
    assert svc.counters["ranges_accepted"] > 2 * svc.counters["ranges_gated"]
    assert svc.counters.get("dropped.imu", 0) == 0
    assert svc.counters["imu_out_of_order"] == 0


def test_imu_without_fcu_attitude_is_not_used(bus, start_service, typed_inbox, wait_until):
    rig = Rig(bus, start_service, typed_inbox, wait_until)
    rig.fly(0.5, attitude=False, sync=False)
    svc = rig.svc
    wait_until(lambda: svc.counters["imu_without_attitude"] == int(0.5 * IMU_HZ) + 1)
    assert len(rig.estimates) == 0
    assert not svc.core.initialised
    assert svc.state is ServiceState.DEGRADED


def test_multilateration_init_and_decimated_output(bus, start_service, typed_inbox,
                                                   wait_until):
    rig = Rig(bus, start_service, typed_inbox, wait_until, init_mode="multilateration",
              core=LocalisationParams(min_init_ranges=3),
              initial_pos_w_m=(3.0, 0.0, 1.0), output_rate_hz=100.0)
    rig.fly(3.0)
    svc = rig.svc
    assert svc.counters["initialisations"] == 1
    est = rig.estimates.wait_for(lambda items: items and items[-1].t_ns >= 2_900_000_000)
    span_s = (est[-1].t_ns - est[0].t_ns) * 1e-9
    assert (len(est) - 1) / span_s == pytest.approx(100.0, rel=0.05)
    err = [np.linalg.norm(np.asarray(e.pos_w_m) - rig.truth[e.t_ns]) for e in est
           if e.t_ns >= 2_000_000_000]
    assert max(err) < 0.5


@pytest.mark.parametrize("fuse", [False, True])
def test_axis_offsets_make_the_height_observable(bus, start_service, typed_inbox, wait_until,
                                                 fuse) -> None:
    """Anchors at one height and a take-off height guessed 0.6 m high: the ranges alone leave
    the height error, the navigator's axis offsets against the design axis remove it."""
    one_row = anchors_along_tunnel(_TUNNEL, AnchorLayout(height_m=2.5, first_side=1))
    rig = Rig(bus, start_service, typed_inbox, wait_until, _anchors=one_row,
              initial_pos_w_m=tuple(P0 + np.array([0.0, 0.0, 0.6])), initial_pos_std_m=0.5,
              axis=AxisFusionConfig(enabled=fuse), world=WorldSpec(length_m=100.0))
    rig.fly(6.0, axis_offsets=True)
    est = rig.estimates.wait_for(int(6.0 * IMU_HZ) + 1)
    late = [e for e in est if e.t_ns >= 4_000_000_000]
    dz = max(abs(e.pos_w_m[2] - rig.truth[e.t_ns][2]) for e in late)
    dy = max(abs(e.pos_w_m[1] - rig.truth[e.t_ns][1]) for e in late)
    c = rig.svc.counters
    if fuse:
        assert c["axis_offsets_fused"] >= 50 and c["axis_offsets_gated"] <= 10
        assert dz < 0.05 and dy < 0.05, (dz, dy)
    else:
        assert c.get("axis_offsets_fused", 0) == 0
        assert dz > 0.1, dz  # what the fusion is for
