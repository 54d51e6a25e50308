"""SfM + CPU dense benchmark (``.venv/bin/pytest tests/bench/test_bench_reconstruct.py -s``).

Renders 40 frames (640x360, LED on, textures on, 0.5 m apart) in the straight highway tunnel,
reconstructs them on 2 threads (:func:`services.inspection.reconstruct.reconstruct`, priors
= truth + 7 cm) and builds the dense cloud (:func:`services.inspection.dense.dense_cloud`),
then prints wall time per step and the figure **per 100 images** (linear scaling: extraction,
sequential matching with a fixed window and the dense step are linear in the image count;
incremental mapping grows faster, so the 100-image mapping figure is a lower bound).
Budget: SfM under 10 min per 100 images on 2 cores (a 250 m tunnel at 2 m spacing is ~125).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pybullet as p

from services.inspection.dense import dense_cloud
from services.inspection.reconstruct import FrameInput, ReconstructOptions, reconstruct
from sim.pybullet_world import connect_direct, load_tunnel_into_pybullet
from sim.sensors.camera import Camera, CameraConfig
from sim.worlds.tunnel import highway_tunnel

N = 40
BUDGET_PER_100_S = 600.0


def test_bench_reconstruct_per_100_images(tmp_path: Path) -> None:
    cid = connect_direct()
    try:
        load_tunnel_into_pybullet(highway_tunnel(80.0), cid)
        cam = Camera(cid, CameraConfig(width=640, height=360), seed=1)
        rng = np.random.default_rng(0)
        q = np.array([0.0, 0.0, 0.0, 1.0])
        frames = []
        for i in range(N):
            body = np.array([5.0 + 0.5 * i, 0.0, 3.5])
            t, _ = cam.optical_pose(body, q)
            frames.append(
                FrameInput(f"{i:04d}.png", cam.render(body, q), t + rng.normal(0, 0.07, 3),
                           np.eye(3) * 0.07**2, q, "body")
            )  # fmt: skip
    finally:
        p.disconnect(cid)
    t0 = time.perf_counter()
    res = reconstruct(frames, cam.intrinsics, tmp_path, ReconstructOptions(num_threads=2))
    sfm_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    dn = dense_cloud(res.reconstruction, res.image_dir, image_order=res.registered)
    dense_s = time.perf_counter() - t1
    scale = 100.0 / N
    print(f"\n{res.summary()}")
    for k, v in res.timings_s.items():
        print(f"  {k:<10} {v:7.2f} s  -> {v * scale:7.1f} s / 100 images")
    print(f"  SfM total  {sfm_s:7.2f} s  -> {sfm_s * scale:7.1f} s / 100 images (2 threads)")
    print(
        f"  dense      {dense_s:7.2f} s  -> {dense_s * scale:7.1f} s / 100 images "
        f"({len(dn.points)} points, {dn.points_per_m:.0f} / m of path)"
    )
    assert res.n_registered == N
    assert sfm_s * scale < BUDGET_PER_100_S
