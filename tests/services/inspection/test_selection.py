"""Image selection by geometric overlap (services.inspection.selection)."""

from __future__ import annotations

import dataclasses
import itertools

import cv2
import numpy as np
import pytest

from domain.camera import CameraModel, Distortion, Intrinsics
from services.inspection.selection import (
    CameraView,
    MeshRayCaster,
    NumpyRayCaster,
    compute_footprints,
    forward_views,
    image_overlap,
    iou_from_directional,
    overlap,
    overlap_matrix,
    pair_overlap_matrix,
    pair_overlaps,
    select_greedy,
    select_images,
)
from sim.sensors.camera import CameraConfig
from sim.worlds.tunnel import highway_tunnel

SPACING = 0.5


@pytest.fixture(scope="module")
def tunnel():
    return highway_tunnel(200.0)


@pytest.fixture(scope="module")
def footprints(tunnel):
    """D435i-like camera (69 deg, 1280x720) flying the road centre at 3.5 m, every 0.5 m."""
    views = forward_views(tunnel.centreline, np.arange(10.0, 25.01, SPACING))
    with MeshRayCaster(tunnel.mesh) as caster:
        return compute_footprints(views, caster)  # 96 x 54 footprint, 150 m range


def test_pybullet_caster_matches_numpy_reference(tunnel):
    view = forward_views(tunnel.centreline, [20.0])[0]
    u, v = np.meshgrid(np.linspace(0, 1279, 9), np.linspace(0, 719, 5))
    d = view.pixel_rays(u, v)
    with MeshRayCaster(tunnel.mesh) as caster:
        t_pb = caster.cast(view.t_w_opt, d, 40.0)
    t_np = NumpyRayCaster(tunnel.mesh).cast(view.t_w_opt, d, 40.0)
    assert np.array_equal(np.isfinite(t_pb), np.isfinite(t_np))
    ok = np.isfinite(t_np)
    assert ok.sum() > 30
    np.testing.assert_allclose(t_pb[ok], t_np[ok], atol=1e-3)
    # the top-left corner ray hits the lining ~7.3 m away; the centre ray leaves within 40 m
    assert t_np[0] == pytest.approx(7.33, abs=0.05)
    assert not np.isfinite(t_np[2 * 9 + 4])


def test_view_conventions(tunnel):
    view = forward_views(tunnel.centreline, [20.0])[0]
    np.testing.assert_allclose(view.t_w_opt, [20.0, 0.0, 3.5], atol=1e-9)
    np.testing.assert_allclose(view.r_w_opt[:, 2], [1, 0, 0], atol=1e-12)  # looks along +x
    uv, _, _ = view.project(np.array([[30.0, 0.0, 3.5], [30.0, -1.0, 2.5]]))
    np.testing.assert_allclose(uv[0], [view.intrinsics.cx, view.intrinsics.cy])
    assert uv[1, 0] > uv[0, 0] and uv[1, 1] > uv[0, 1]  # right and below
    body = CameraView.from_body_pose(CameraConfig(), [20.0, 0.0, 3.5], [0, 0, 0, 1])
    np.testing.assert_allclose(body.r_w_opt, view.r_w_opt, atol=1e-12)


def test_overlap_vs_spacing(footprints):
    fp = footprints
    assert len(fp[0].points) >= 0.8 * fp[0].n_rays
    assert overlap(fp[0], fp[0]) == pytest.approx(1.0, abs=0.005)  # depth-map interpolation
    ov = {d: overlap(fp[0], fp[round(d / SPACING)]) for d in (0.5, 1.0, 1.5, 2.0, 3.0)}
    vals = list(ov.values())
    assert all(a >= b for a, b in itertools.pairwise(vals))
    # field notes: 70 % of frame i visible in frame i+1 means <= ~1.5 m spacing
    assert ov[1.5] >= 0.70 > ov[2.0]
    assert ov[0.5] > 0.85
    # flying forward, the later image's content is (almost) all in the earlier one
    assert overlap(fp[4], fp[0]) > 0.95
    a, b = overlap(fp[0], fp[4]), overlap(fp[4], fp[0])
    assert float(iou_from_directional(a, b)) == pytest.approx(1 / (1 / a + 1 / b - 1))


def test_occlusion_is_respected(tunnel):
    """A camera looking at the wall from behind it (outside the tunnel) sees none of it."""
    views = forward_views(tunnel.centreline, [20.0, 21.0])
    flipped = CameraView(
        views[1].t_w_opt, views[1].r_w_opt @ np.diag([-1, 1, -1]), views[1].intrinsics
    )
    with MeshRayCaster(tunnel.mesh) as caster:
        fa, fb, fc = compute_footprints([*views, flipped], caster, max_range_m=30.0)
    assert overlap(fa, fb) > 0.7
    assert overlap(fa, fc) < 0.05  # fc looks backwards: fa's surface lies behind it


def test_dp_selection_on_tunnel_flight(footprints):
    m = overlap_matrix(footprints)
    centres = [f.view.t_w_opt for f in footprints]
    res = select_images(pair_overlap_matrix(m), threshold=0.70, centres=centres)
    assert res.indices[0] == 0 and res.indices[-1] == len(footprints) - 1
    assert res.min_overlap >= 0.70 and not res.violations
    steps = np.diff(res.indices) * SPACING
    assert steps.max() <= 1.5 + 1e-9
    assert res.count == len(footprints) // 3 + 1  # 1.5 m steps over 15 m
    assert res.length_m == pytest.approx(15.0)
    assert res.images_per_100m == pytest.approx(100 * res.count / 15.0)
    assert res.summary()["count"] == res.count


def test_pair_overlaps_select_the_same_images(tunnel):
    """The pruned pair overlaps give the selection of the full matrix, exactly: every value the
    DP reads is the full matrix's, bit for bit, and the others are bounds below the threshold.
    A flight with a hover, a yaw away and back and a 4 m jump (so pairs are pruned for several
    reasons) and a 0.25 m grid of stations."""
    s = np.concatenate([np.arange(10.0, 16.0, 0.25), np.full(6, 16.0), [20.0, 20.25, 20.5]])
    # a distorted lens (a recorded run's calibration: k3 < 0 folds far off-axis rays back in)
    k = Intrinsics.from_hfov(640, 360, 69.0)
    k = dataclasses.replace(k, distortion=Distortion(-0.0565, 0.0682, 0.00037, 0.00069, -0.0218))
    views = forward_views(tunnel.centreline, s, CameraModel(k))
    for idx, deg in zip(range(24, 30), (0, 20, 40, 40, 20, 0), strict=True):
        a = np.deg2rad(deg)  # the hover turns left and back
        rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        views[idx] = CameraView(views[idx].t_w_opt, rz @ views[idx].r_w_opt, k)
    with MeshRayCaster(tunnel.mesh) as caster:
        fps = compute_footprints(views, caster, grid=(48, 27), depth_grid=(64, 36))
    full = pair_overlap_matrix(overlap_matrix(fps))
    fast = pair_overlaps(fps, 0.70)
    iu = np.triu_indices(len(fps), 1)
    read = (full[iu] >= 0.70) | (iu[1] == iu[0] + 1)
    assert 0 < read.sum() < 0.5 * read.size  # most pairs are pruned
    assert np.array_equal(fast[iu][read], full[iu][read])
    assert np.all(fast[iu][~read] < 0.70) and np.all(fast[iu][~read] >= full[iu][~read])
    np.testing.assert_array_equal(fast, fast.T)
    a, b = select_images(full, threshold=0.70), select_images(fast, threshold=0.70)
    assert a.indices == b.indices and len(a.indices) > 4
    np.testing.assert_array_equal(a.successive_overlaps, b.successive_overlaps)
    assert a.violations == b.violations


def test_dp_beats_greedy_when_not_monotone():
    t = 0.7
    m = np.zeros((5, 5))
    m[0, 1] = m[0, 2] = 0.8
    m[2, 3] = 0.8
    m[3, 4] = 0.8
    m[1, 4] = 0.75  # reachable only from 1: greedy jumps past it
    assert select_greedy(m, t) == [0, 2, 3, 4]
    res = select_images(m, threshold=t)
    assert res.indices == [0, 1, 4]
    assert res.min_overlap == pytest.approx(0.75)
    assert res.median_overlap == pytest.approx(0.775)


def test_dp_equals_greedy_count_when_monotone():
    x = np.arange(30) * 0.4
    m = np.clip(1.0 - 0.2 * np.abs(x[:, None] - x[None, :]), 0, 1)
    res = select_images(m, threshold=0.7)
    assert res.count == len(select_greedy(m, 0.7))
    assert res.min_overlap >= 0.7


def test_gap_is_bridged_and_reported():
    m = np.zeros((4, 4))
    m[0, 1] = 0.9
    m[2, 3] = 0.9  # nothing reaches 2
    res = select_images(m, threshold=0.7)
    assert res.indices == [0, 1, 2, 3]
    assert res.violations == [(1, 2)]
    res_fn = select_images(lambda i, j: m[i, j], 4, threshold=0.7)
    assert res_fn.indices == res.indices


def _texture(h=360, w=480, seed=0):
    rng = np.random.default_rng(seed)
    img = rng.random((h, w)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 2.0)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def test_image_overlap_fallback():
    big = _texture(360, 720)
    a = big[:, :480]
    ov = {s: image_overlap(a, big[:, s : s + 480]) for s in (48, 144, 240)}
    assert ov[48].overlap > ov[144].overlap > ov[240].overlap > 0.1
    assert ov[48].hull_fraction > 0.5  # ORB skips a 31 px border
    unrelated = image_overlap(a, _texture(seed=1))
    assert unrelated.overlap < 0.05
    f = image_overlap(a, big[:, 48:528], model="fundamental")
    assert f.n_inliers > 50
