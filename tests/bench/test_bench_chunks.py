"""Chunked reconstruction of a long tunnel on a local Dask cluster (issue 14).

``.venv/bin/pytest tests/bench/test_bench_chunks.py -s -o addopts=""``; environment:
``ADIT_BENCH_CHUNK_PATH_M`` (camera path length, default 600 m), ``ADIT_BENCH_CHUNK_WORKERS``
(comma-separated worker counts, default ``1,2``), ``ADIT_BENCH_CHUNK_LENGTH_M`` /
``ADIT_BENCH_CHUNK_OVERLAP_M`` (default 100 / 16 m), ``ADIT_BENCH_CHUNK_SPACING_M`` (image
spacing, default 2 m: what the selection keeps at 70 % overlap).

Renders frames (640x360, LED and textures on) along the centre of a straight highway tunnel,
priors = truth + 5 cm noise, and for every worker count reconstructs them in chunks
(:func:`services.inspection.chunks.reconstruct_chunked`). Prints, per worker count: wall time,
peak resident memory per worker process, per seam the images shared, the shared cameras'
disagreement and the along-track **scale step** (``s - 1``; the area error it adds is
``(1 + s)^2 - 1``), and per chunk its along-track scale against the truth (the merged camera
centres against the true ones). The goal: the seams add <= 0.05 % area error.

SfM costs ~10 min per 100 images on 2 cores here (tests/bench/test_bench_reconstruct.py), so a
600 m flight (300 images) needs ~30 min of CPU: on a 2-core machine run it with a shorter
``ADIT_BENCH_CHUNK_PATH_M`` per command, or on a bigger machine.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from domain.camera import Intrinsics
from domain.design import highway_design
from services.inspection.chunks import (
    ChunkOptions,
    reconstruct_chunked,
    seam_sections,
    similarity,
)
from services.inspection.reconstruct import FrameInput
from sim.pybullet_world import connect_direct, load_tunnel_into_pybullet
from sim.sensors.camera import Camera, CameraConfig
from sim.worlds.tunnel import highway_tunnel


def _env(name: str, default: str) -> str:
    return os.environ.get(name, default)


def test_bench_chunked_reconstruction(tmp_path: Path) -> None:
    path_m = float(_env("ADIT_BENCH_CHUNK_PATH_M", "600"))
    workers = [int(w) for w in _env("ADIT_BENCH_CHUNK_WORKERS", "1,2").split(",")]
    chunk_m = float(_env("ADIT_BENCH_CHUNK_LENGTH_M", "100"))
    overlap_m = float(_env("ADIT_BENCH_CHUNK_OVERLAP_M", "16"))
    spacing = float(_env("ADIT_BENCH_CHUNK_SPACING_M", "2"))
    n = int(path_m / spacing) + 1
    cid = connect_direct()
    rng = np.random.default_rng(0)
    frames, truth = [], []
    t0 = time.perf_counter()
    try:
        load_tunnel_into_pybullet(highway_tunnel(path_m + 20.0), cid)
        cfg = CameraConfig(width=640, height=360)
        cam = Camera(cid, cfg, seed=1)
        q_wb = np.array([0.0, 0.0, 0.0, 1.0])
        for i in range(n):
            body = np.array([5.0 + spacing * i, 0.0, 3.5])
            t, _ = cam.optical_pose(body, q_wb)
            img = tmp_path / "img" / f"frame_{i:04d}.jpg"
            img.parent.mkdir(exist_ok=True)
            cv2.imwrite(str(img), cv2.cvtColor(cam.render(body, q_wb), cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 95])
            truth.append(t)
            frames.append(FrameInput(name=img.name, image=img,
                                     position_w_m=t + rng.normal(0.0, 0.05, 3),
                                     position_cov_m2=np.eye(3) * 0.05 ** 2))
        intr = Intrinsics.from_calibration(cam.calibration())
    finally:
        p.disconnect(physicsClientId=cid)
    truth = np.array(truth)
    print(f"\n  {n} frames over {path_m:.0f} m rendered in {time.perf_counter() - t0:.0f} s; "
          f"chunks {chunk_m:g} m, overlap {overlap_m:g} m")
    for w in workers:
        res = reconstruct_chunked(frames, intr, tmp_path / f"w{w}",
                                  ChunkOptions(chunk_length_m=chunk_m, overlap_m=overlap_m,
                                               n_workers=w, memory_limit="3GiB"))
        sm = res.summary()
        peak: dict[int, float] = {}
        for c in res.chunks:
            peak[c.pid] = max(peak.get(c.pid, 0.0), c.peak_rss_mib)
        print(f"  workers {w}: wall {res.wall_s:.0f} s, {sm['n_chunks']} chunks, "
              f"{sm['n_points']} points; peak RSS per worker [MiB] "
              f"{sorted(round(v) for v in peak.values())}")
        name_to_i = {f.name: i for i, f in enumerate(frames)}
        for k, c in enumerate(res.chunks):
            if c.error is not None or res.transforms[k] is None:
                print(f"    chunk {k}: FAILED: {c.error}")
                continue
            idx = [name_to_i[nm] for nm in c.names]
            s_true = similarity(res.merged_centres(k), truth[idx])[0]
            print(f"    chunk {k}: images {res.ranges[k]}, registered {len(c.names)}/"
                  f"{c.n_images}, timings {c.timings_s}, scale vs truth {s_true - 1:+.2e}")
        design = highway_design(path_m + 20.0)
        for cmp in seam_sections(res, design, design.centreline):
            print(f"    seam {cmp['chunks']} on the dense surface: {cmp['stations']} stations, "
                  f"radius step {cmp['radius_step_median']}, area step {cmp['area_step_pct']} %")
        for s in res.seams:
            step = s.seam_scale_step
            area = None if step is None else 100 * ((1 + abs(step)) ** 2 - 1)
            print(f"    seam {s.a}|{s.a + 1}: {s.n_shared} shared, centre RMS "
                  f"{s.seam_centre_rms_m}, scale step {step}, area error "
                  f"{'n/a' if area is None else f'{area:.4f} %'}")
        assert sm["n_chunks"] >= 1 and all(c.error is None for c in res.chunks)
