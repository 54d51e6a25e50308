"""The onboard heading observation (services.onboard.localisation.heading): the FCU's drifting
yaw offset from the LiDAR's axis direction against the design (issue 11)."""

from __future__ import annotations

import math

import numpy as np

from services.onboard.localisation.heading import HeadingCore, HeadingParams, HeadingVerdict

SCAN_NS = 100_000_000  # 10 Hz


def _true_offset(t_s: float) -> float:
    """The FCU frame's yaw offset from the world: a 2 deg boot error, then the drift of a
    -0.1 deg/s z gyro bias (the ICM-42688-P's residual after calibration)."""
    return math.radians(2.0) + math.radians(0.1) * t_s


def test_tracks_a_drifting_fcu_yaw_from_noisy_axis_fixes() -> None:
    rng = np.random.default_rng(5)
    core = HeadingCore()
    std = math.radians(0.2)
    assert abs(core.offset() - _true_offset(0.0)) > math.radians(1.5)  # starts at 0, not 2 deg
    errs = []
    for k in range(600):  # 60 s of scans
        t_ns = k * SCAN_NS
        # the scan was placed with the offset applied then; its axis direction error is the
        # residual; the measured offset is what the node computes from it
        used = core.offset_at(t_ns)
        psi_err = used - _true_offset(t_ns * 1e-9) + std * float(rng.standard_normal())
        v = core.update(t_ns, used - psi_err, std)
        assert v is HeadingVerdict.FUSED
        core.remember(t_ns + SCAN_NS // 2)  # attitudes applied between scans
        errs.append(core.offset(t_ns) - _true_offset(t_ns * 1e-9))
    errs_deg = np.degrees(np.abs(errs))
    assert float(np.max(errs_deg[300:])) < 0.15  # converged, no lag on the ramp
    assert abs(core.rate_radps - math.radians(0.1)) < math.radians(0.01)
    assert core.std_rad < math.radians(0.1)


def test_offset_at_is_the_one_applied_then() -> None:
    core = HeadingCore(initial_offset_rad=0.01)
    core.update(0, 0.02, 0.001)
    a = core.remember(SCAN_NS)
    core.update(2 * SCAN_NS, 0.05, 0.001)  # moves the estimate
    assert core.offset_at(SCAN_NS + 1) == a
    assert core.offset_at(3 * SCAN_NS) == core.offset(3 * SCAN_NS)


def test_outlier_is_gated_and_a_persistent_jump_reopens() -> None:
    p = HeadingParams(reset_after=5)
    core = HeadingCore(p)
    for k in range(50):
        core.update(k * SCAN_NS, 0.0, 0.003)
    before = core.offset()
    assert core.update(50 * SCAN_NS, math.radians(15.0), 0.003) is HeadingVerdict.GATED
    assert abs(core.offset() - before) < 1e-6
    verdicts = [core.update((51 + k) * SCAN_NS, math.radians(15.0), 0.003) for k in range(4)]
    assert verdicts[:3] == [HeadingVerdict.GATED] * 3 and verdicts[3] is HeadingVerdict.RESET
    assert abs(core.offset() - math.radians(15.0)) < math.radians(1.0)
    assert core.update(60 * SCAN_NS, math.nan, 0.003) is HeadingVerdict.INVALID
    assert core.update(60 * SCAN_NS, 0.1, 0.0) is HeadingVerdict.INVALID


def test_wraps_across_pi() -> None:
    core = HeadingCore(initial_offset_rad=math.pi - 0.01)
    for k in range(20):
        core.update(k * SCAN_NS, -math.pi + 0.01, 0.003)  # 0.02 rad away, across the cut
    assert abs(math.remainder(core.offset() - (-math.pi + 0.01), math.tau)) < 0.002
