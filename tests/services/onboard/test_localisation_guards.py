"""The EKF's input guards and crash-only restart: implausible IMU samples and ranges are rejected
and counted (never fused), a non-finite state resets the filter with its health saying so, and a
restarted node resumes from its checkpoint in the run folder instead of the take-off pose."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from domain.constants import GRAVITY_MPS2
from messages.common import EstimateHealth
from messages.control import AttitudeState
from messages.sensors import ImuSample, UwbRange, UwbRangeSet
from services.onboard.localisation.core import (
    ImuEvent,
    InitialiseEvent,
    LocalisationCore,
    LocalisationStatus,
    RangeEvent,
    RangesEvent,
)
from services.onboard.localisation.node import LocalisationNode, LocalisationNodeConfig
from services.runtime.clock import SimClock
from services.runtime.service import ServiceContext

Q = (0.0, 0.0, 0.0, 1.0)
DT = 4_000_000
S = LocalisationStatus


def hover(t_ns: int, accel=(0.0, 0.0, GRAVITY_MPS2), gyro=(0.0, 0.0, 0.0)) -> ImuEvent:
    return ImuEvent(ImuSample(t_ns=t_ns, frame_id="imu", accel_b_mps2=accel, gyro_b_radps=gyro), Q)


def started() -> LocalisationCore:
    core = LocalisationCore()
    core.step(InitialiseEvent(0, (2.0, 0.0, 1.0)))
    for k in range(1, 26):
        core.step(hover(k * DT))
    return core


@pytest.mark.parametrize(("accel", "gyro"), [
    ((1e308, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((math.inf, 0.0, 9.8), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, math.nan), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 16.0 * GRAVITY_MPS2), (0.0, 0.0, 0.0)),   # at the 16 g bound
    ((0.0, 0.0, 9.8), (0.0, 35.0, 0.0)),                  # at the 35 rad/s bound
    ((0.0, 0.0, 9.8), (0.0, 0.0, math.inf)),
])
def test_an_implausible_imu_sample_is_rejected_and_counted(accel, gyro) -> None:
    core = started()
    before = core.state()
    out = core.step(hover(26 * DT, accel, gyro))
    assert out.status is S.REJECTED
    assert core.stats.imu_implausible == 1
    assert core.t_ns == before.t_ns  # the filter did not move
    out = core.step(hover(27 * DT))  # and runs on with the next good sample
    assert out.status is S.UPDATED
    assert np.isfinite(out.state.pos_w_m).all()
    assert np.linalg.norm(out.state.pos_w_m - np.array([2.0, 0.0, 1.0])) < 0.01


def test_an_acceleration_over_the_bound_opens_the_velocity() -> None:
    """A touchdown on a stiff floor: one 4 ms sample over the 16 g bound is rejected, but the
    vehicle did stop in it: the velocity covariance opens by at least (16 g x 4 ms)^2 per axis
    (a NaN sample, no measurement at all, opens nothing)."""
    core = started()
    before = np.diag(core.state().vel_cov_w_m2ps2).copy()
    out = core.step(hover(26 * DT, (0.0, 0.0, math.nan)))
    assert out.status is S.REJECTED
    np.testing.assert_array_equal(np.diag(core.state().vel_cov_w_m2ps2), before)
    out = core.step(hover(26 * DT, (0.0, 0.0, 18.5 * GRAVITY_MPS2)))
    assert out.status is S.REJECTED and core.stats.imu_implausible == 2
    dv = 16.0 * GRAVITY_MPS2 * DT * 1e-9
    opened = np.diag(core.state().vel_cov_w_m2ps2) - before
    assert np.all(opened >= dv * dv * (1.0 - 1e-9))
    assert core.t_ns == 25 * DT  # the filter did not move


def test_a_plausible_hard_manoeuvre_is_fused() -> None:
    core = started()
    out = core.step(hover(26 * DT, (0.0, 0.0, 15.0 * GRAVITY_MPS2), (0.0, 0.0, 34.0)))
    assert out.status is S.UPDATED and core.stats.imu_implausible == 0


@pytest.mark.parametrize("range_m", [math.inf, math.nan, -1.0, 0.0, 1e308, 300.0])
def test_an_implausible_range_is_rejected_and_counted(range_m: float) -> None:
    core = started()
    out = core.step(RangeEvent(UwbRange(anchor_id="A", anchor_pos_w_m=(10.0, 5.0, 2.5),
                                        range_m=range_m, rssi_dbm=-80.0)))
    assert out.status is S.REJECTED
    assert out.verdicts[0].reason == "implausible"
    assert core.stats.ranges_implausible == 1 and core.stats.ranges_accepted == 0
    assert np.isfinite(core.kf.x).all() and np.isfinite(core.kf.P).all()


def test_a_range_from_a_non_finite_anchor_is_rejected() -> None:
    core = started()
    r = UwbRange(anchor_id="A", anchor_pos_w_m=(10.0, math.inf, 2.5),
                 range_m=9.0, rssi_dbm=-80.0)
    out = core.step(RangesEvent(UwbRangeSet(core.t_ns, "tag", (r,))))
    assert out.verdicts[0].reason == "implausible" and core.stats.ranges_implausible == 1


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
def test_a_non_finite_state_resets_the_filter_and_the_health_says_lost() -> None:
    core = started()
    good = core.state()
    core.kf.P[3, 3] = math.inf  # what an overflow inside the filter would leave
    out = core.step(hover(26 * DT))
    assert out.status is S.RESET
    assert core.stats.nonfinite_resets == 1
    st = out.state
    assert np.isfinite(core.kf.x).all() and np.isfinite(core.kf.P).all()
    assert np.allclose(st.pos_w_m, good.pos_w_m, atol=1e-6)
    assert st.health is EstimateHealth.LOST
    out = core.step(hover(27 * DT))  # the filter runs on from there
    assert out.status is S.UPDATED and np.isfinite(out.state.pos_w_m).all()


# ------------------------------------------------------------------ the node's checkpoint

def _fly(svc, bus, t0_ns: int, n: int, wait_until) -> None:
    att = bus.publisher("fcu/attitude", AttitudeState)
    imu = bus.publisher("sensors/imu", ImuSample)
    att.publish(AttitudeState(t_ns=t0_ns, q_wb=Q, omega_b_radps=(0.0, 0.0, 0.0)))
    wait_until(lambda: svc._attitude is not None)
    for k in range(n):
        imu.publish(ImuSample(t_ns=t0_ns + k * DT, frame_id="imu",
                              accel_b_mps2=(0.0, 0.0, GRAVITY_MPS2),
                              gyro_b_radps=(0.0, 0.0, 0.0)))
    wait_until(lambda: svc.counters["rx.imu"] >= n)


def test_a_restarted_node_resumes_from_its_checkpoint(bus, wait_until, tmp_path) -> None:
    cfg = LocalisationNodeConfig(initial_pos_w_m=(2.0, 0.0, 0.0))

    def start() -> LocalisationNode:
        svc = LocalisationNode(ServiceContext(name="localisation", config=cfg, bus=bus,
                                              clock=SimClock(), run_dir=tmp_path))
        svc.start()
        return svc

    first = start()
    try:
        _fly(first, bus, 0, 100, wait_until)
        wait_until(lambda: first.counters["checkpoints"] >= 3)
    finally:
        first.stop()
    ck_path = tmp_path / "localisation.state.json"
    ck = json.loads(ck_path.read_text())
    assert ck["pos_w_m"] == pytest.approx([2.0, 0.0, 0.0], abs=0.05)
    # the vehicle moved on while the node was down: say the checkpoint was taken 20 m up the
    # tunnel at 1 m/s (a restarted node must not jump back to the take-off pose)
    ck.update(pos_w_m=[22.0, 0.1, 4.0], vel_w_mps=[1.0, 0.0, 0.0])
    ck_path.write_text(json.dumps(ck))
    t_ck = ck["t_ns"]
    second = start()
    try:
        _fly(second, bus, t_ck + 500_000_000, 10, wait_until)
        wait_until(lambda: second.core.initialised)
        assert second.counters["resumed"] == 1
        pos = second.core.state().pos_w_m
        assert pos == pytest.approx([22.5, 0.1, 4.0], abs=0.1)  # carried 0.5 s at 1 m/s
    finally:
        second.stop()


def test_no_checkpoint_without_a_run_folder_and_a_bad_one_is_ignored(tmp_path) -> None:
    from services.onboard.localisation.node import _read_checkpoint

    assert _read_checkpoint(tmp_path / "none.json") is None
    bad = tmp_path / "bad.json"
    bad.write_text('{"t_ns": 1, "pos_w_m": [1e999, 0, 0]}')
    assert _read_checkpoint(bad) is None
    bad.write_text("{not json")
    assert _read_checkpoint(bad) is None
