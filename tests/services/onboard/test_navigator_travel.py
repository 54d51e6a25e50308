"""The navigator's distance travelled (its ``mission_length_m``) is counted in steps of at least
0.25 m: an estimate jittering by centimetres while the drone hovers (preflight, take-off, a
failsafe hold, a restarted EKF) must not add up to metres and end the mission early."""

from __future__ import annotations

import numpy as np
import pytest

from services.onboard.navigator.core import TRAVEL_STEP_M, NavigatorCore, SensorMount, VehiclePose
from tests.services.onboard.test_navigator_paper import PAPER, box_points, step


def test_hover_jitter_does_not_add_up() -> None:
    pts = box_points(0.0, 60.0)
    nav = NavigatorCore(PAPER, SensorMount(), mission_length_m=25.0)
    rng = np.random.default_rng(1)
    for k in range(300):  # 30 s of scans hovering at x = 2 m, 3 cm of jitter
        dx, dy = rng.normal(0.0, 0.03, 2)
        step(nav, pts, VehiclePose((2.0 + dx, dy, 3.0)), k)
    assert nav.travelled_m < TRAVEL_STEP_M * 2  # was ~16 m (the sum of the jitter)
    for k in range(300, 320):  # then 10 m along the tunnel in 0.5 m steps
        step(nav, pts, VehiclePose((2.0 + 0.5 * (k - 299), 0.0, 3.0)), k)
    assert nav.travelled_m == pytest.approx(10.0, abs=0.6)


def test_outliers_and_sideways_jumps_do_not_add_up() -> None:
    """UWB NLOS outliers (jumps of tens of cm, any direction) while flying forward: the count
    is the forward progress, not the path (30 % NLOS made the path count 24.4 m for 20.5 m)."""
    pts = box_points(0.0, 60.0)
    nav = NavigatorCore(PAPER, SensorMount(), mission_length_m=50.0)
    rng = np.random.default_rng(2)
    for k in range(400):  # 20 m at 5 cm a scan, 30 % of the fixes 0.4 m off in a random direction
        x, y = 2.0 + 0.05 * k, 0.0
        if rng.random() < 0.3:
            a = rng.uniform(-np.pi, np.pi)
            x, y = x + 0.4 * np.cos(a), y + 0.4 * np.sin(a)
        step(nav, pts, VehiclePose((x, y, 3.0)), k)
    assert nav.travelled_m == pytest.approx(20.0, abs=0.5)


def test_a_zig_zag_across_the_tunnel_is_no_progress() -> None:
    pts = box_points(0.0, 60.0)
    nav = NavigatorCore(PAPER, SensorMount(), mission_length_m=50.0)
    for k, y in enumerate((0.0, -2.0, 2.0, -2.0, 2.0)):
        step(nav, pts, VehiclePose((5.0, y, 3.0)), k)
    assert nav.travelled_m == pytest.approx(0.0, abs=1e-9)
    # heading +90 deg (the body x along world y): the same moves are progress
    q = (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4))
    nav = NavigatorCore(PAPER, SensorMount(), mission_length_m=50.0)
    for k, y in enumerate((0.0, 1.0, 2.0, 3.0)):
        step(nav, pts, VehiclePose((5.0, y, 3.0), q), k)
    assert nav.travelled_m == pytest.approx(3.0)
