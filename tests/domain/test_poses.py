"""domain.poses: the forward-progress count shared by the navigator and the mission manager."""

from __future__ import annotations

import numpy as np
import pytest

from domain.poses import ProgressCounter, forward_step


def test_forward_step_counts_the_advance_along_the_heading_only() -> None:
    level = (0.0, 0.0, 0.0, 1.0)
    assert forward_step((0.0, 0.0), (0.2, 0.0, 3.0), level, 0.25) is None  # no step yet
    assert forward_step((0.0, 0.0), (0.3, 0.4, 3.0), level, 0.25) == pytest.approx(0.3)
    assert forward_step((0.0, 0.0), (0.0, 0.5, 3.0), level, 0.25) == pytest.approx(0.0)
    assert forward_step((0.0, 0.0), (-0.5, 0.0, 3.0), level, 0.25) == pytest.approx(-0.5)
    yaw90 = (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4))
    assert forward_step((0.0, 0.0), (0.0, 0.5, 3.0), yaw90, 0.25) == pytest.approx(0.5)
    c = ProgressCounter(0.25)
    for x, y in ((0, 0), (1, 0), (1, 1), (2, 1), (2, 0), (1.5, 0)):  # back 0.5 m at the end
        c.update((x, y, 3.0), level)
    assert c.distance_m == pytest.approx(1.5)
