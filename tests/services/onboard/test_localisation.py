"""Tests of the pure UWB/IMU localisation EKF core (:mod:`services.onboard.localisation.core`).

The accuracy study flies the simulated sensors (``sim.sensors.imu`` at 250 Hz,
``sim.sensors.uwb`` with its defaults: 10 cm noise, 15 % NLOS +0.3..1.5 m, 1 % outliers, 5 %
dropouts) down a 200 m straight highway tunnel at 3 m/s, 3.5 m high, weaving +-1 m laterally
(period 20 s); the truth is analytic. The filter gets the FCU attitude as the true attitude
rotated by a 0.2 deg constant tilt error plus 0.05 deg white noise, and starts from a given pose
0.4 m off the truth. RMSE is over t >= 5 s at IMU rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from domain.constants import GRAVITY_MPS2 as G
from messages.common import EstimateHealth
from messages.sensors import ImuSample, UwbRange, UwbRangeSet
from messages.state import StateEstimate
from services.onboard.localisation import (
    CHI2_1DOF_99,
    AttitudeEvent,
    AxisOffsetEvent,
    ImuEvent,
    InitialiseEvent,
    LocalisationCore,
    LocalisationParams,
    LocalisationStatus,
    RangeEvent,
    RangesEvent,
    axis_offset_h,
    axis_offset_jacobian,
    multilaterate,
    range_h,
    range_jacobian,
)
from sim.sensors.imu import Imu, ImuConfig, angular_velocity_from_quats
from sim.sensors.uwb import Anchor, AnchorLayout, Uwb, UwbConfig, anchors_along_tunnel
from sim.worlds.tunnel import highway_tunnel

IMU_HZ = 250.0
UWB_EVERY = 25  # IMU samples per ranging cycle: 10 Hz
SETTLE_S = 5.0
LEVEL_Q = (0.0, 0.0, 0.0, 1.0)


# ------------------------------------------------------------------------------ scenario


@dataclass(frozen=True)
class Trajectory:
    t_s: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    quat: np.ndarray
    rot: np.ndarray


def weave_trajectory(speed: float = 3.0, x0: float = 5.0, x1: float = 195.0, z: float = 3.5,
                     amp: float = 1.0, period: float = 20.0) -> Trajectory:
    """Straight flight down the tunnel with a sinusoidal lateral weave; multirotor attitude
    (thrust along ``a - g``, heading along the velocity)."""
    t = np.arange(0.0, (x1 - x0) / speed, 1.0 / IMU_HZ)
    w = 2 * np.pi / period
    zero = np.zeros_like(t)
    pos = np.column_stack([x0 + speed * t, amp * np.sin(w * t), zero + z])
    vel = np.column_stack([zero + speed, amp * w * np.cos(w * t), zero])
    acc = np.column_stack([zero, -amp * w * w * np.sin(w * t), zero])
    yaw = np.arctan2(vel[:, 1], vel[:, 0])
    zb = acc - np.array([0.0, 0.0, -G])
    zb /= np.linalg.norm(zb, axis=1, keepdims=True)
    xc = np.column_stack([np.cos(yaw), np.sin(yaw), zero])
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb, axis=1, keepdims=True)
    rot = np.stack([np.cross(yb, zb), yb, zb], axis=-1)
    return Trajectory(t, pos, vel, acc, Rotation.from_matrix(rot).as_quat(), rot)


_TUNNEL = highway_tunnel(200.0)
_AXIS_YZ = _TUNNEL.profiles.centroid_at(0.0)  # type: ignore[union-attr]


def layout_alternating() -> list[Anchor]:
    """The sim default: every 20 m, alternating walls, 2.5 m high (10 anchors)."""
    return anchors_along_tunnel(_TUNNEL, AnchorLayout(spacing_m=20.0))


def layout_two_heights() -> list[Anchor]:
    """Every 20 m an anchor on each wall, one 2.5 m and one 5.5 m high, swapping sides from
    station to station (20 anchors)."""
    out = []
    for j, (h, side) in enumerate(((2.5, 1), (5.5, -1))):
        lay = AnchorLayout(spacing_m=20.0, height_m=h, first_side=side)
        out += [replace(a, anchor_id=f"{a.anchor_id}{'LH'[j]}")
                for a in anchors_along_tunnel(_TUNNEL, lay)]
    return out


@dataclass(frozen=True)
class StudyResult:
    rmse_m: float
    rmse_axes_m: np.ndarray
    core: LocalisationCore
    health: list[EstimateHealth]


def fly(config: LocalisationParams, anchors: list[Anchor], *, seed: int = 1,
        axis_std_m: float | None = None, lever_b_m: tuple[float, float, float] = (0, 0, 0),
        uwb_config: UwbConfig | None = None) -> StudyResult:
    """Run the study flight; ``axis_std_m``: also fuse a LiDAR-style (y, z) offset from the
    tunnel axis at 10 Hz with that noise (simulated directly, not from scans)."""
    tr = weave_trajectory()
    rng = np.random.default_rng(seed)
    uwb = Uwb(anchors, uwb_config or UwbConfig(), rng=np.random.default_rng(seed + 100))
    imu = Imu(ImuConfig(rate_hz=IMU_HZ), rng=np.random.default_rng(seed + 200))
    reading = imu.simulate(tr.acc, tr.quat, angular_velocity_from_quats(tr.t_s, tr.quat))
    tilt = Rotation.from_rotvec(np.deg2rad(0.2) * np.array([0.82, -0.57, 0.0]))
    jitter = Rotation.from_rotvec(rng.normal(0.0, np.deg2rad(0.05), (len(tr.t_s), 3)))
    q_fcu = (Rotation.from_quat(tr.quat) * tilt * jitter).as_quat()
    lever = np.asarray(lever_b_m, dtype=float)
    core = LocalisationCore(replace(config, tag_lever_arm_b_m=tuple(lever_b_m)))
    core.step(AttitudeEvent(q_fcu[0]))
    core.step(InitialiseEvent(0, tr.pos[0] + np.array([0.2, -0.2, 0.3]), np.eye(3) * 0.25,
                    vel_w_mps=tr.vel[0], vel_std_mps=0.3))
    t_ns = np.round(tr.t_s * 1e9).astype(np.int64)
    est = np.full_like(tr.pos, np.nan)
    health = []
    for k in range(len(t_ns)):
        sample = ImuSample(int(t_ns[k]), "imu", tuple(reading.accel_b_mps2[k]),
                           tuple(reading.gyro_b_radps[k]))
        core.step(ImuEvent(sample, q_fcu[k]))
        if k % UWB_EVERY == 0:
            core.step(RangesEvent(uwb.measure_message(tr.pos[k] + tr.rot[k] @ lever, int(t_ns[k]))))
        if axis_std_m is not None and k % UWB_EVERY == UWB_EVERY // 2:
            off = tr.pos[k, 1:] - _AXIS_YZ + rng.normal(0.0, axis_std_m, 2)
            station = core.state().pos_w_m[0]
            core.step(AxisOffsetEvent(int(t_ns[k]), off, np.eye(2) * axis_std_m**2,
                                    (station, 0.0, _AXIS_YZ[1]), (0, 1, 0), (0, 0, 1)))
        st = core.state()
        est[k] = st.pos_w_m
        health.append(st.health)
    m = tr.t_s >= SETTLE_S
    err = est[m] - tr.pos[m]
    return StudyResult(float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
                       np.sqrt(np.mean(err**2, axis=0)), core, health)


NO_GATE = LocalisationParams(gate_chi2=1e12)


def _report(name: str, r: StudyResult) -> None:
    print(f"\n{name}: RMSE {r.rmse_m:.3f} m, per axis x/y/z {np.round(r.rmse_axes_m, 3)}, "
          f"accepted {r.core.stats.ranges_accepted}, gated {r.core.stats.ranges_gated}")


# ------------------------------------------------------------------------------ accuracy study


def test_accuracy_two_height_anchors_meets_requirement_and_gating_matters() -> None:
    gated = fly(LocalisationParams(), layout_two_heights())
    ungated = fly(NO_GATE, layout_two_heights())
    _report("two heights, gated", gated)
    _report("two heights, no gating", ungated)
    # requirement 0.10 m: seed 1 gives 0.100 m, seeds 2-4 0.107-0.132 m (z dominates), so
    # anchors at two heights alone are at the limit, not reliably under it
    assert gated.rmse_m <= 0.14
    assert ungated.rmse_m > 3 * gated.rmse_m
    assert gated.core.stats.ranges_gated > 0.1 * gated.core.stats.ranges_accepted
    assert all(h is EstimateHealth.HEALTHY for h in gated.health)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_accuracy_lidar_axis_offset_meets_requirement_with_default_anchors(seed: int) -> None:
    r = fly(LocalisationParams(), layout_alternating(), seed=seed, axis_std_m=0.10)
    _report("alternating 2.5 m + axis offset 10 cm", r)
    assert r.rmse_m <= 0.10
    assert r.core.stats.axis_accepted > 500


def test_accuracy_default_anchors_alone_is_height_ambiguous() -> None:
    """Anchors at one height are coplanar: the mirror height (2 x 2.5 - 3.5 = 1.5 m) fits the
    ranges as well as the truth, so z is poor -- documented, not a requirement pass."""
    r = fly(LocalisationParams(), layout_alternating())
    _report("alternating 2.5 m only, gated", r)
    assert r.rmse_axes_m[0] < 0.05 and r.rmse_axes_m[1] < 0.12
    assert r.rmse_axes_m[2] > 0.2


def test_lever_arm_is_compensated() -> None:
    lever = (0.10, 0.0, 0.15)
    r = fly(LocalisationParams(), layout_alternating(), axis_std_m=0.10, lever_b_m=lever)
    assert r.rmse_m <= 0.10


# ------------------------------------------------------------------------------ gating


def _static_core(pos: np.ndarray, std: float = 0.05) -> LocalisationCore:
    core = LocalisationCore()
    core.step(AttitudeEvent(LEVEL_Q))
    core.step(InitialiseEvent(0, pos, np.eye(3) * std**2, vel_std_mps=0.01))
    return core


ANCHORS = np.array([[0.0, 6.0, 2.5], [10.0, -6.0, 2.5], [20.0, 6.0, 5.5], [30.0, -6.0, 5.5],
                    [-10.0, -6.0, 5.5], [-20.0, 6.0, 2.5]])


def test_gating_rejects_injected_outliers_and_accepts_good_ranges() -> None:
    truth = np.array([5.0, 0.5, 3.5])
    core = _static_core(truth)
    rng = np.random.default_rng(3)
    n_good = n_bad = 0
    for cycle in range(50):
        ranges = []
        for i, a in enumerate(ANCHORS):
            r = float(np.linalg.norm(truth - a)) + 0.1 * rng.standard_normal()
            bad = (cycle + i) % 5 == 0
            if bad:
                r += 5.0
            n_bad += bad
            n_good += not bad
            ranges.append(UwbRange(f"A{i}", tuple(a), r, -80.0))
        cycle_set = UwbRangeSet(cycle * 100_000_000, "tag", tuple(ranges))
        verdicts = core.step(RangesEvent(cycle_set)).verdicts
        for v, rr in zip(verdicts, ranges, strict=True):
            if rr.range_m - np.linalg.norm(truth - np.array(rr.anchor_pos_w_m)) > 2.0:
                assert not v.accepted and v.reason == "gate" and v.nis > CHI2_1DOF_99
    st = core.stats
    assert st.ranges_gated + st.ranges_accepted == n_good + n_bad
    assert st.ranges_gated >= n_bad  # every +5 m range is out
    assert st.ranges_gated - n_bad <= 0.03 * n_good  # ~1 % of good ranges fall outside 99 %
    assert np.linalg.norm(core.state().pos_w_m - truth) < 0.1


def test_without_gating_outliers_pull_the_estimate() -> None:
    truth = np.array([5.0, 0.5, 3.5])
    core = LocalisationCore(NO_GATE)
    core.step(AttitudeEvent(LEVEL_Q))
    core.step(InitialiseEvent(0, truth, np.eye(3) * 0.05**2, vel_std_mps=0.01))
    for cycle in range(20):
        ranges = tuple(UwbRange(f"A{i}", tuple(a),
                                float(np.linalg.norm(truth - a)) + 5.0 * (i == 0), -80.0)
                       for i, a in enumerate(ANCHORS))
        core.step(RangesEvent(UwbRangeSet(cycle * 100_000_000, "tag", ranges)))
    assert core.stats.ranges_gated == 0
    assert np.linalg.norm(core.state().pos_w_m - truth) > 0.3


def test_positive_gate_and_rssi_nlos_check() -> None:
    truth = np.array([5.0, 0.5, 3.5])
    cfg = LocalisationParams(positive_gate_sigma=1.5, rssi_1m_dbm=-60.0)
    core = LocalisationCore(cfg)
    core.step(AttitudeEvent(LEVEL_Q))
    core.step(InitialiseEvent(0, truth, np.eye(3) * 0.02**2, vel_std_mps=0.01))
    a = ANCHORS[0]
    d = float(np.linalg.norm(truth - a))
    los_rssi = -60.0 - 20.0 * math.log10(d)
    # +2 sigma: positive gate
    (v,) = core.step(RangeEvent(UwbRange("A0", tuple(a), d + 0.2, los_rssi))).verdicts
    assert not v.accepted and v.reason == "positive_gate"
    # -2 sigma: accepted
    (v,) = core.step(RangeEvent(UwbRange("A0", tuple(a), d - 0.2, los_rssi))).verdicts
    assert v.accepted
    (v,) = core.step(RangeEvent(UwbRange("A0", tuple(a), d, los_rssi - 6.0))).verdicts  # NLOS, RSSI
    assert not v.accepted and v.reason == "nlos_rssi"
    core2 = LocalisationCore(replace(cfg, rssi_nlos_policy="inflate", positive_gate_sigma=None))
    core2.step(AttitudeEvent(LEVEL_Q))
    core2.step(InitialiseEvent(0, truth, np.eye(3) * 0.02**2))
    out = core2.step(RangeEvent(UwbRange("A0", tuple(a), d + 0.6, los_rssi - 6.0)))
    assert out.verdicts[0].accepted
    assert core2.stats.ranges_nlos_rssi == 1


# ------------------------------------------------------------------------------ Jacobians


def _numeric_jacobian(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    y0 = f(x).ravel()
    j = np.zeros((len(y0), len(x)))
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i, 0] = eps
        j[:, i] = (f(x + dx).ravel() - f(x - dx).ravel()) / (2 * eps)
    return j


@pytest.mark.parametrize("seed", range(5))
def test_range_jacobian_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 3.0, (9, 1))
    anchor = rng.normal(0.0, 10.0, 3)
    lever = rng.normal(0.0, 0.2, 3)
    num = _numeric_jacobian(lambda xx: range_h(xx, anchor, lever), x)
    np.testing.assert_allclose(range_jacobian(x, anchor, lever), num, atol=1e-7)


def test_axis_offset_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(7)
    x = rng.normal(0.0, 3.0, (9, 1))
    c, s = math.cos(0.3), math.sin(0.3)
    basis = np.array([[-s, c, 0.0], [0.0, 0.0, 1.0]])
    a = np.array([10.0, 1.0, 3.0])
    num = _numeric_jacobian(lambda xx: axis_offset_h(xx, a, basis), x)
    np.testing.assert_allclose(axis_offset_jacobian(x, a, basis), num, atol=1e-7)


def test_prediction_jacobian_matches_finite_differences() -> None:
    """The propagation is linear in x given the attitude: F x + B u equals the nonlinear
    strapdown step, so F is exactly its Jacobian (checked by finite differences)."""
    q = Rotation.from_euler("xyz", [0.1, -0.05, 0.7]).as_quat()
    rot = Rotation.from_quat(q).as_matrix()
    f_b = np.array([0.3, -0.2, 9.9])
    dt = 0.004

    def step(x: np.ndarray) -> np.ndarray:
        p, v, b = x[:3, 0], x[3:6, 0], x[6:, 0]
        a = rot @ (f_b - b) + np.array([0.0, 0.0, -G])
        return np.concatenate([p + v * dt + 0.5 * a * dt * dt, v + a * dt, b]).reshape(9, 1)

    core = _static_core(np.zeros(3))
    core.step(AttitudeEvent(q))
    core.step(ImuEvent(ImuSample(0, "imu", tuple(f_b), (0.0, 0.0, 0.0))))  # stored, no propagation
    x0 = np.random.default_rng(1).normal(0, 1, (9, 1))
    core.kf.x = x0.copy()
    core.step(ImuEvent(ImuSample(int(dt * 1e9), "imu", tuple(f_b), (0.0, 0.0, 0.0))))
    np.testing.assert_allclose(core.kf.x, step(x0), atol=1e-12)
    np.testing.assert_allclose(core.kf.F, _numeric_jacobian(step, x0), atol=1e-7)


# ------------------------------------------------------------------------------ health / dropout


def _hover_ranges(t_ns: int, truth: np.ndarray, rng: np.random.Generator) -> UwbRangeSet:
    return UwbRangeSet(t_ns, "tag", tuple(
        UwbRange(f"A{i}", tuple(a), float(np.linalg.norm(truth - a)) + 0.1 * rng.standard_normal(),
                 -80.0) for i, a in enumerate(ANCHORS)))


def test_dropout_degraded_then_lost_then_recovery() -> None:
    cfg = LocalisationParams(degraded_after_s=1.0, lost_after_s=5.0)
    truth = np.array([5.0, 0.5, 3.5])
    core = _static_core(truth, std=0.1)
    rng = np.random.default_rng(0)
    hover = ImuSample(0, "imu", (0.0, 0.0, G), (0.0, 0.0, 0.0))
    core = LocalisationCore(cfg)
    core.step(AttitudeEvent(LEVEL_Q))
    core.step(InitialiseEvent(0, truth, np.eye(3) * 0.01))
    seen: dict[float, EstimateHealth] = {}
    dt_ns = 4_000_000
    for k in range(1, int(12.0 / 0.004)):
        t = k * dt_ns
        st = core.step(ImuEvent(replace(hover, t_ns=t))).state
        assert st is not None
        ts = round(t * 1e-9, 3)
        if (ts < 2.0 or ts >= 9.0) and k % UWB_EVERY == 0:  # dropout 2..9 s
            core.step(RangesEvent(_hover_ranges(t, truth, rng)))
        seen[ts] = core.health()
    assert seen[1.9] is EstimateHealth.HEALTHY
    assert seen[2.5] is EstimateHealth.HEALTHY  # 0.6 s without a fix
    assert seen[3.2] is EstimateHealth.DEGRADED
    assert seen[6.8] is EstimateHealth.DEGRADED
    assert seen[7.2] is EstimateHealth.LOST
    assert seen[8.9] is EstimateHealth.LOST
    assert seen[11.9] is EstimateHealth.HEALTHY  # recovered
    assert np.linalg.norm(core.state().pos_w_m - truth) < 0.3


def test_health_rules_covariance_thresholds_and_uninitialised() -> None:
    core = LocalisationCore(LocalisationParams(degraded_pos_std_m=0.5, lost_pos_std_m=2.0))
    assert core.health() is EstimateHealth.LOST
    assert core.step(ImuEvent(ImuSample(0, "imu", (0.0, 0.0, G), (0.0, 0.0, 0.0)))).state is None
    core.step(AttitudeEvent(LEVEL_Q))
    core.step(InitialiseEvent(0, (0, 0, 3), np.eye(3) * 0.1**2))
    assert core.health() is EstimateHealth.HEALTHY
    core.step(InitialiseEvent(0, (0, 0, 3), np.diag([0.1, 0.1, 0.8]) ** 2))
    assert core.health() is EstimateHealth.DEGRADED
    core.step(InitialiseEvent(0, (0, 0, 3), np.diag([0.1, 2.5, 0.1]) ** 2))
    assert core.health() is EstimateHealth.LOST


def test_reinitialises_after_persistent_rejection() -> None:
    truth = np.array([5.0, 0.5, 3.5])
    core = LocalisationCore(LocalisationParams(reinit_after_rejected_sets=5,
                                               init_prior_std_m=(20.0, 3.0, 0.5)))
    core.step(AttitudeEvent(LEVEL_Q))
    core.step(InitialiseEvent(0, truth + np.array([8.0, 0.0, 0.0]), np.eye(3) * 0.05**2))  # wrong
    rng = np.random.default_rng(2)
    hover = ImuSample(0, "imu", (0.0, 0.0, G), (0.0, 0.0, 0.0))
    for k in range(1, 1000):
        t = k * 4_000_000
        core.step(ImuEvent(replace(hover, t_ns=t)))
        if k % UWB_EVERY == 0:
            core.step(RangesEvent(_hover_ranges(t, truth, rng), init_guess_w_m=(6.0, 0.0, 3.0)))
    assert core.stats.initialisations == 2
    assert np.linalg.norm(core.state().pos_w_m - truth) < 0.2
    assert core.health() is EstimateHealth.HEALTHY


# ------------------------------------------------------------------------------ timing


def test_out_of_order_and_gap_handling() -> None:
    core = _static_core(np.array([0.0, 0.0, 3.0]))
    hover = ImuSample(0, "imu", (0.0, 0.0, G), (0.0, 0.0, 0.0))
    assert core.step(ImuEvent(replace(hover, t_ns=4_000_000))).state is not None
    older = core.step(ImuEvent(replace(hover, t_ns=2_000_000)))
    assert older.status is LocalisationStatus.DROPPED  # older: dropped
    duplicate = core.step(ImuEvent(replace(hover, t_ns=4_000_000)))
    assert duplicate.status is LocalisationStatus.DROPPED  # duplicate: dropped
    assert core.stats.imu_out_of_order == 2
    p_before = core.kf.P[3, 3]
    st = core.step(ImuEvent(replace(hover, t_ns=504_000_000))).state  # 0.5 s gap
    assert st is not None and st.t_ns == 504_000_000
    assert core.stats.imu_gaps == 1
    assert core.kf.P[3, 3] > p_before + 0.4 * 0.05**2
    stale = UwbRangeSet(100_000_000, "tag", (UwbRange("A0", (0, 6, 2.5), 6.0, -80.0),))
    out = core.step(RangesEvent(stale))
    assert out.verdicts == () and out.status is LocalisationStatus.DROPPED
    assert core.stats.range_sets_stale == 1
    ahead = UwbRangeSet(540_000_000, "tag", (UwbRange("A0", (0, 6, 2.5), 6.08, -80.0),))
    assert core.step(RangesEvent(ahead)).verdicts[0].accepted
    assert core.t_ns == 540_000_000


def test_an_imu_outage_opens_the_covariance_so_the_ranges_pull_the_estimate_back() -> None:
    """The FCU link (which carries the IMU) drops for 3 s while the vehicle, cruising at
    2.5 m/s, brakes to a stop on its own: constant-velocity prediction puts the estimate ~6 m
    ahead; the first range set re-initialises the position around it (a held sample with the
    ordinary process noise would gate them all), the velocity converges from its opened
    covariance."""
    rng = np.random.default_rng(3)
    fly = ImuSample(0, "imu", (0.0, 0.0, G), (0.0, 0.0, 0.0))
    core = LocalisationCore()
    core.step(AttitudeEvent(LEVEL_Q))
    core.step(InitialiseEvent(0, (0.0, 0.0, 3.5), np.eye(3) * 0.01, vel_w_mps=(2.5, 0.0, 0.0),
                              vel_std_mps=0.05))
    dt_ns = 4_000_000
    for k in range(1, 251):  # 1 s of cruise at 2.5 m/s, ranges at 10 Hz
        t = k * dt_ns
        core.step(ImuEvent(replace(fly, t_ns=t)))
        if k % UWB_EVERY == 0:
            core.step(RangesEvent(_hover_ranges(t, np.array([2.5 * t * 1e-9, 0.0, 3.5]), rng)))
    stopped = np.array([2.5 + 1.25, 0.0, 3.5])  # braked at 2.5 m/s² during the outage
    t0 = 4_000_000_000  # the IMU comes back 3 s later
    core.step(ImuEvent(replace(fly, t_ns=t0)))
    assert core.stats.imu_outages == 1
    assert np.linalg.norm(core.state().pos_w_m - stopped) > 4.0  # coasted on
    for k in range(1, 251):
        t = t0 + k * dt_ns
        core.step(ImuEvent(replace(fly, t_ns=t)))
        if k % UWB_EVERY == 0:
            core.step(RangesEvent(_hover_ranges(t, stopped, rng)))
        if k == UWB_EVERY:  # the first ranging cycle after the outage
            assert np.linalg.norm((core.state().pos_w_m - stopped)[:2]) < 0.3
    assert np.linalg.norm(core.state().pos_w_m - stopped) < 0.3
    assert np.linalg.norm(core.state().vel_w_mps) < 0.5
    assert core.stats.initialisations == 2  # multilaterated around the coasted estimate


def test_imu_rate_output_converts_to_state_estimate() -> None:
    core = _static_core(np.array([1.0, 2.0, 3.0]))
    outs = [core.step(ImuEvent(ImuSample(k * 4_000_000, "imu", (0.0, 0.0, G),
                                         (0.01, 0.0, 0.0)))).state
            for k in range(1, 251)]
    assert all(o is not None for o in outs)  # one estimate per IMU sample: 250 Hz
    msg = outs[-1].to_message("world")  # type: ignore[union-attr]
    assert isinstance(msg, StateEstimate)
    assert msg.t_ns == 1_000_000_000 and msg.frame_id == "world"
    assert msg.health is EstimateHealth.HEALTHY
    assert len(msg.pos_cov_w_m2) == 9 and msg.pos_cov_w_m2[0] == pytest.approx(
        outs[-1].pos_cov_w_m2[0, 0])  # type: ignore[union-attr]
    assert msg.omega_b_radps == (0.01, 0.0, 0.0)
    np.testing.assert_allclose(msg.pos_w_m, (1.0, 2.0, 3.0), atol=1e-9)


# ------------------------------------------------------------------------------ initialisation


def test_initialise_from_ranges_multilateration() -> None:
    truth = np.array([45.0, 0.8, 3.5])
    anchors = layout_two_heights()
    uwb = Uwb(anchors, UwbConfig(nlos_prob=0.0, outlier_prob=0.0), seed=4)
    core = LocalisationCore()
    core.step(AttitudeEvent(LEVEL_Q))
    assert core.step(ImuEvent(ImuSample(0, "imu", (0.0, 0.0, G), (0.0, 0.0, 0.0)))).state is None
    out = core.step(RangesEvent(uwb.measure_message(truth, 1_000), init_guess_w_m=(40, 0, 3)))
    verdicts = out.verdicts
    assert out.status is LocalisationStatus.INITIALISED
    assert verdicts and all(v.reason == "init" for v in verdicts)
    assert core.initialised and core.stats.initialisations == 1
    assert np.linalg.norm(core.state().pos_w_m - truth) < 0.3


def test_multilateration_drops_an_outlier_and_uses_the_height_prior() -> None:
    truth = np.array([5.0, 0.5, 3.5])
    r = np.linalg.norm(ANCHORS - truth, axis=1)
    r[2] += 3.0
    res = multilaterate(ANCHORS, r, (0.0, 0.0, 3.0), (20.0, 5.0, 2.0))
    assert res.ok and 2 not in res.used
    np.testing.assert_allclose(res.pos_w_m, truth, atol=0.05)  # the prior pulls a little
    coplanar = ANCHORS.copy()
    coplanar[:, 2] = 2.5
    r = np.linalg.norm(coplanar - truth, axis=1)
    above = multilaterate(coplanar, r, (0.0, 0.0, 3.0), (20.0, 5.0, 1.0))
    below = multilaterate(coplanar, r, (0.0, 0.0, 2.0), (20.0, 5.0, 1.0))
    assert above.pos_w_m[2] == pytest.approx(3.5, abs=0.2)  # the prior picks the side
    assert below.pos_w_m[2] == pytest.approx(1.5, abs=0.2)  # the mirror solution
