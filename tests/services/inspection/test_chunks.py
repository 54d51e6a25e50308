"""Long tunnels in chunks (issue 14): the plan, the merge on shared priors and overlaps, and a
chunked reconstruction of a short synthetic flight on a local Dask cluster of 2 workers."""

from __future__ import annotations

import dataclasses
import itertools
import time
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pytest

from domain.design import highway_design
from services.inspection.chunks import (
    ChunkOptions,
    ChunkResult,
    merge_chunks,
    plan_chunks,
    reconstruct_chunked,
    seam_sections,
)
from services.inspection.dense import DenseOptions
from services.inspection.reconstruct import FrameInput, ReconstructOptions


def _line(n: int, step: float) -> np.ndarray:
    return np.column_stack([np.arange(n) * step, np.zeros(n), np.full(n, 3.5)])


def test_plan_covers_every_image_with_shared_overlaps():
    c = _line(101, 1.0)  # 100 m of path, an image a metre
    ranges = plan_chunks(c, 30.0, 6.0)
    assert ranges[0][0] == 0 and ranges[-1][1] == 101
    for (a0, a1), (b0, b1) in itertools.pairwise(ranges):
        assert b0 < a1 and a1 - b0 >= 2  # neighbours share images
        assert b0 > a0 and b1 > a1
    for i0, i1 in ranges:
        assert 25.0 <= c[i1 - 1, 0] - c[i0, 0] <= 45.0  # ~ the chunk length (the last: + tail)
    assert plan_chunks(c[:10], 30.0, 6.0) == [(0, 10)]  # shorter than a chunk: one
    with pytest.raises(ValueError):
        plan_chunks(c, 5.0, 5.0)


def test_merge_on_priors_and_overlaps():
    """Two chunks off the priors by a known similarity each (one 0.2 % too long): after the
    merge the shared cameras agree, the scale step is measured and the overlap is not
    doubled."""
    pri = _line(21, 1.0)
    ranges = [(0, 12), (8, 21)]
    rng = np.random.default_rng(0)
    wall = np.column_stack([rng.uniform(0, 20, 4000), np.full(4000, 3.0), rng.uniform(0, 6, 4000)])
    results = []
    for k, (s, shift) in enumerate(((1.0, (0.0, 0.1, 0.0)), (1.002, (0.05, -0.02, 0.03)))):
        i0, i1 = ranges[k]

        def off(x, s=s, shift=shift):  # the chunk's own frame: priors -> chunk
            return (x - 10.0) * s + 10.0 + np.asarray(shift)
        mine = (wall[:, 0] >= i0 - 0.5) & (wall[:, 0] <= i1 - 0.5)
        results.append(ChunkResult(k, [f"{i:03d}" for i in range(i0, i1)], off(pri[i0:i1]),
                                   pri[i0:i1], off(wall[mine]).astype(np.float32),
                                   np.zeros((mine.sum(), 3), np.uint8), i1 - i0))
    pts, _, tf, seams = merge_chunks(results, ranges, pri)
    scales = [t[0] for t in tf]
    assert scales[0] == pytest.approx(1.0, abs=1e-6) and scales[1] == pytest.approx(1 / 1.002,
                                                                                      abs=1e-6)
    assert seams[0].n_shared == 4 and seams[0].seam_centre_rms_m < 1e-6
    assert abs(seams[0].seam_scale_step) < 1e-6
    assert len(pts) == pytest.approx(len(wall), rel=0.02)  # each wall point once
    assert np.abs(pts[:, 1] - 3.0).max() < 1e-4  # back on the wall
    # without the prior alignment the seam would show the 0.2 % step
    raw = [dataclasses.replace(r, priors_w_m=r.centres_w_m) for r in results]
    _, _, _, seams_raw = merge_chunks(raw, ranges, pri)
    assert seams_raw[0].seam_scale_step == pytest.approx(1 / 1.002 - 1, abs=1e-4)


N_FRAMES = 28
SPACING_M = 0.5


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """28 frames (480x270) every 0.5 m along a straight highway tunnel, as JPEG files with
    their prior poses (the camera recorder's optical-frame pose)."""
    from domain.camera import Intrinsics
    from services.onboard.camera_recorder.core import camera_pose
    from sim.pybullet_world import connect_direct, load_tunnel_into_pybullet
    from sim.sensors.camera import Camera, CameraConfig
    from sim.worlds.tunnel import highway_tunnel

    folder = tmp_path_factory.mktemp("chunks")
    cid = connect_direct()
    frames = []
    try:
        load_tunnel_into_pybullet(highway_tunnel(60.0), cid)
        cfg = CameraConfig(width=480, height=270, supersample=1)
        cam = Camera(cid, cfg, seed=1)
        q_wb = np.array([0.0, 0.0, 0.0, 1.0])
        for i in range(N_FRAMES):
            body = np.array([5.0 + SPACING_M * i, 0.0, 3.5])
            rgb = cam.render(body, q_wb)
            t, q = camera_pose(body, q_wb, cfg.mount_position_b_m)
            path = folder / f"frame_{i:03d}.jpg"
            cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 95])
            frames.append(FrameInput(name=path.name, image=path, position_w_m=np.asarray(t),
                                     position_cov_m2=np.eye(3) * 0.01, quat_xyzw=np.asarray(q),
                                     attitude_frame="optical"))
        k = cam.calibration(0, "camera_front_optical")
    finally:
        p.disconnect(physicsClientId=cid)
    intr = Intrinsics.from_calibration(k)
    assert intr.distortion.is_zero  # SfM and the dense stereo take pinhole images
    return frames, intr, folder


def test_chunked_reconstruction_on_two_local_workers(flight, tmp_path):
    frames, intr, _ = flight
    t0 = time.perf_counter()
    res = reconstruct_chunked(
        frames, intr, tmp_path, ChunkOptions(chunk_length_m=8.0, overlap_m=3.0, n_workers=2,
                                             memory_limit="2GiB"),
        reconstruct_options=ReconstructOptions(max_num_features=4096),
        dense_options=DenseOptions(n_planes=64))
    wall = time.perf_counter() - t0
    sm = res.summary()
    print(f"\n  chunked: {wall:.1f} s, {sm}")
    assert sm["n_chunks"] == 2 and res.n_workers == 2
    assert len({c.pid for c in res.chunks}) == 2  # the two chunks ran in two worker processes
    for c in res.chunks:
        assert c.error is None, c.error
        assert len(c.names) >= 0.8 * c.n_images and len(c.points) > 1000
        assert c.peak_rss_mib > 0
    seam = res.seams[0]
    assert seam.n_shared >= 4
    assert seam.seam_centre_rms_m < 0.05 and abs(seam.seam_scale_step) < 0.02
    # the merged cloud lies on the tunnel's design surface (this world is its design sweep),
    # each overlap once
    design = highway_design(60.0)
    prof = design.profiles.at(0.0)

    def off_design(points):
        return np.abs(prof.signed_distance(design.centreline.world_to_section(points)[1]))
    d = off_design(res.points)
    own = [float(np.median(off_design(c.points.astype(np.float64)))) for c in res.chunks]
    print(f"  off the design surface: merged median {100 * np.median(d):.1f} cm, the chunks' "
          f"own clouds {[round(100 * v, 1) for v in own]} cm")
    assert np.median(d) < 0.1 and np.median(d) <= 1.1 * max(own)  # the merge adds no error
    s, _ = design.centreline.world_to_section(res.points)
    assert len(res.points) < 0.75 * sum(len(c.points) for c in res.chunks)
    assert s.min() < 12.0 and s.max() > 25.0
    # the two chunks' dense surfaces agree where both reach (the seam on the dense surface)
    (cmp,) = seam_sections(res, design, design.centreline)
    print(f"  seam on the dense surface: {cmp}")
    assert cmp["stations"] >= 3 and abs(cmp["radius_step_median"]) < 0.01


def test_chunked_reconstruction_needs_priors(tmp_path):
    with pytest.raises(ValueError, match="prior position"):
        reconstruct_chunked([FrameInput("a.jpg", Path("a.jpg"))] * 3, None, tmp_path)


def test_similarity_of_a_straight_path_adds_no_roll():
    from services.inspection.chunks import similarity

    rng = np.random.default_rng(1)
    src = _line(20, 0.5) + rng.normal(0.0, 0.003, (20, 3))  # a straight path, mm noise
    yaw = np.deg2rad(1.0)
    r = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    dst = 1.01 * src @ r.T + [1.0, 2.0, 3.0]
    s, rot, _ = similarity(src, dst)
    assert s == pytest.approx(1.01, abs=1e-3)
    np.testing.assert_allclose(rot @ [1.0, 0.0, 0.0], r @ [1.0, 0.0, 0.0], atol=2e-3)
    # no roll about the path: the up direction stays up (Umeyama alone turns it at random)
    assert (rot @ [0.0, 0.0, 1.0])[2] > 0.999
    # a path that turns fixes the rotation: the full Umeyama
    bend = np.column_stack([np.arange(20.0), 0.05 * np.arange(20.0) ** 2, np.zeros(20)])
    s, rot, _ = similarity(bend, bend @ r.T)
    np.testing.assert_allclose(rot, r, atol=1e-9)


def test_seam_on_the_dense_surface():
    """Two chunks' clouds of one lining, chunk 1's 0.3 % larger about the axis: the seam's
    radius step is measured where both reach."""
    from services.inspection.chunks import ChunkedResult, Seam
    from tests.services.inspection.analysis.simbuilt import built_tunnel

    t = built_tunnel("metro", 12.0, seed=1)
    pts = t.sample(600.0, 0.002, 1)
    axis = t.design.centreline
    s, yz = axis.world_to_section(pts)
    c = t.design.profiles.at(0.0).centroid
    a_pts = pts[s < 8.0]
    sb, yzb = s[s > 4.0], yz[s > 4.0]
    b_pts = axis.section_to_world(sb, c + 1.003 * (yzb - c))
    eye = (1.0, np.eye(3), np.zeros(3))
    chunks = tuple(ChunkResult(k, points=p.astype(np.float32)) for k, p in enumerate((a_pts,
                                                                                       b_pts)))
    res = ChunkedResult(np.vstack([a_pts, b_pts]), np.zeros((0, 3), np.uint8), chunks,
                        ((0, 10), (6, 16)), (eye, eye), (Seam(0, 4, 0.0, 0.0),), 0.0, 2)
    (cmp,) = seam_sections(res, t.design, axis)
    assert cmp["stations"] >= 3
    assert cmp["radius_step_median"] == pytest.approx(0.003, abs=0.0005)
    assert cmp["area_step_pct"] == pytest.approx(0.6, abs=0.1)
