"""Similarity registration (services.inspection.register) on a synthetic tunnel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.inspection.groundtruth import sample_mesh_surface
from services.inspection.register import register_similarity
from services.inspection.sections import SectionSettings, measure_sections
from sim.worlds.tunnel import highway_tunnel


@pytest.fixture(scope="module")
def tunnel_clouds():
    tun = highway_tunnel(60.0)
    pts = sample_mesh_surface(tun.mesh, 400_000, seed=1)
    s, _ = tun.centreline.world_to_section(pts)
    return tun, pts[(s > 5.0) & (s < 55.0)]


def test_recovers_a_scale_error_and_the_cross_section_area(tunnel_clouds) -> None:
    """A cloud 0.15 % too large (the priors' scale error), shifted and rolled a little: the
    registration to the true cloud removes the 0.3 % area error."""
    tun, truth = tunnel_clouds
    rng = np.random.default_rng(2)
    c = truth.mean(axis=0)
    a = math.radians(0.2)
    roll = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    source = 1.0015 * (truth - c) @ roll.T + c + np.array([0.03, -0.02, 0.015])
    source = source + rng.normal(0.0, 0.01, source.shape)  # photogrammetric noise
    target = truth[rng.choice(len(truth), 150_000, replace=False)]
    sim = register_similarity(source, target)
    assert sim.scale == pytest.approx(1.0 / 1.0015, abs=2e-4)
    assert sim.rotation_deg == pytest.approx(0.2, abs=0.05)
    assert sim.converged and sim.iterations < 30
    # the scale's uncertainty from along-track blocks: small here, and it covers the error
    assert 0.0 < sim.scale_sigma < 2e-4
    assert abs(sim.scale - 1.0 / 1.0015) < 5 * sim.scale_sigma + 5e-5
    d = sim.to_dict()
    assert d["converged"] is True and d["scale_sigma_pct"] == pytest.approx(
        100 * sim.scale_sigma, abs=1e-5)
    cfg = SectionSettings(station_spacing_m=10.0, slab_width_m=1.0)
    before = measure_sections(source, tun.centreline, tun, settings=cfg)
    after = measure_sections(sim.apply(source), tun.centreline, tun, settings=cfg)
    assert all(m.area_measured for m in before + after)
    # the design is the true surface here, so the area against the design is the error
    e_before = np.median([m.area_vs_design_pct for m in before])
    e_after = np.median([abs(m.area_vs_design_pct) for m in after])
    assert e_before == pytest.approx(0.3, abs=0.05)
    assert e_after < 0.05


def test_a_fit_stopped_early_says_it_did_not_converge(tunnel_clouds) -> None:
    """Two iterations are not enough from a 2 % scale error: ``converged`` is false and the
    last step says how far from settled the scale was."""
    _, truth = tunnel_clouds
    c = truth.mean(axis=0)
    source = 1.02 * (truth[::4] - c) + c
    sim = register_similarity(source, truth[1::4], max_iter=2)
    assert not sim.converged and sim.iterations == 2
    assert abs(sim.last_step_scale) > 1e-5
    assert sim.to_dict()["converged"] is False


def test_clouds_far_apart_are_refused(tunnel_clouds) -> None:
    _, truth = tunnel_clouds
    with pytest.raises(ValueError, match="not roughly aligned"):
        register_similarity(truth[:20_000] + np.array([0.0, 50.0, 0.0]), truth[20_000:60_000])
    with pytest.raises(ValueError, match="too few"):
        register_similarity(truth[:10], truth)
