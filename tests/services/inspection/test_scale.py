"""The metric scale's uncertainty and its warnings (services.inspection.pipeline.
scale_uncertainty): a registration that did not converge is flagged, never a silent number."""

from __future__ import annotations

import numpy as np
import pytest

from services.inspection.groundtruth import sample_mesh_surface
from services.inspection.pipeline import scale_uncertainty
from services.inspection.register import register_similarity
from services.inspection.results import LidarRegistration
from sim.worlds.tunnel import highway_tunnel


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    tun = highway_tunnel(50.0)
    pts = sample_mesh_surface(tun.mesh, 120_000, seed=4)
    s, _ = tun.centreline.world_to_section(pts)
    return pts[(s > 5.0) & (s < 35.0)]


def test_a_non_converged_registration_is_a_warning(cloud: np.ndarray) -> None:
    c = cloud.mean(axis=0)
    source = 1.02 * (cloud[::2] - c) + c
    fit = register_similarity(source, cloud[1::2], max_iter=2)
    assert not fit.converged
    reg = LidarRegistration(status="registered", **fit.to_dict())
    scale, warnings = scale_uncertainty(reg, prior_sigma=5e-4, has_lidar=True)
    assert scale.source == "lidar" and scale.converged is False and not scale.ok
    assert len(warnings) == 1 and "did not converge in 2 iterations" in warnings[0]
    assert "last scale step" in warnings[0]
    # the same fit run to convergence: no warning, and the scale's uncertainty is given
    done = register_similarity(source, cloud[1::2])
    assert done.converged
    scale, warnings = scale_uncertainty(
        LidarRegistration(status="registered", **done.to_dict()), prior_sigma=None,
        has_lidar=True)
    assert scale.ok and scale.converged and not warnings
    # the LiDAR's range offset, which the fit cannot see, is said per cm
    scale, warnings = scale_uncertainty(
        LidarRegistration(status="registered", **done.to_dict()), prior_sigma=None,
        has_lidar=True, lidar_median_range_m=4.0)
    assert scale.area_pct_per_cm_lidar_range_offset == pytest.approx(0.5)
    assert len(warnings) == 1 and "0.50 % of area per cm" in warnings[0]
    assert scale.sigma_pct is not None and 0.0 < scale.sigma_pct < 0.05
    assert scale.area_sigma_pct == pytest.approx(2 * scale.sigma_pct, abs=1e-5)
    assert scale.lidar_vs_prior_scale_pct == pytest.approx(100 * (1 / 1.02 - 1), abs=0.02)


def test_a_scale_far_from_the_priors_and_no_lidar_are_said() -> None:
    reg = LidarRegistration(status="registered", scale=0.997, scale_change_pct=-0.3,
                            converged=True, iterations=5, scale_sigma_pct=0.002)
    scale, warnings = scale_uncertainty(reg, prior_sigma=2e-4, has_lidar=True)
    assert scale.ok and len(warnings) == 1 and "drifted along the track" in warnings[0]
    assert scale.area_pct_per_cm_lidar_range_offset is None  # no range known
    scale, warnings = scale_uncertainty(None, prior_sigma=2e-4, has_lidar=False)
    assert scale.source == "priors" and scale.sigma_pct == pytest.approx(0.02)
    assert warnings == ["no LiDAR scans in the run: the metric scale is the position "
                        "priors' only"]
    scale, warnings = scale_uncertainty(
        LidarRegistration(status="not registered: too few points"), prior_sigma=None,
        has_lidar=True)
    assert not scale.ok and "failed (not registered: too few points)" in warnings[0]
