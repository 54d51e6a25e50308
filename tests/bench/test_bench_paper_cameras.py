"""The paper's two cameras (Table 1) in the camera simulator: what a frame costs
(``.venv/bin/pytest tests/bench/test_bench_paper_cameras.py -s``; issue 16).

The D435i as deploy/paper.toml renders it (1280 x 720, 87 deg, the profile's supersample 2,
errors on) beside the GoPro Hero 10's 3840 x 2160 (Linear FoV ~92 deg assumed) at supersample 1
(the profile's 2 would render 7680 x 4320 = 33 Mpx a frame), interleaved frame by frame in the
textured highway tunnel. The cost of a flight follows: the GoPro records 30 fps, so a 96 s
flight is 2880 frames; the D435i 10 fps, 960 frames. Nothing is asserted: the figures decide
whether deploy/paper.toml can carry the GoPro (it does not: see its camera section).
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from sim.pybullet_world import connect_direct, load_tunnel_into_pybullet
from sim.sensors.camera import Camera, CameraConfig, CameraErrors
from sim.worlds.tunnel import highway_tunnel
from tests.bench.test_bench_camera import _poses, _time

N_FRAMES = 3
FLIGHT_S = 96.0  # the paper's 200 m


@pytest.fixture(scope="module")
def client():
    cid = connect_direct()
    load_tunnel_into_pybullet(highway_tunnel(100.0), cid)
    yield cid
    p.disconnect(cid)


def test_bench_the_papers_cameras(client) -> None:
    poses = _poses(N_FRAMES + 1)
    d435 = Camera(client, CameraConfig(width=1280, height=720, hfov_deg=87.0, supersample=2,
                                       rate_hz=10.0).with_errors(CameraErrors()))
    gopro = Camera(client, CameraConfig(width=3840, height=2160, hfov_deg=92.0, supersample=1,
                                        rate_hz=30.0).with_errors(CameraErrors()))
    vel, omega = [2.08, 0.0, 0.0], [0.0, 0.0, 0.05]
    rows = _time({
        "D435i 1280x720 ss2": lambda k: d435.render_frame(*poses[k], vel_w_mps=vel,
                                                          omega_b_radps=omega),
        "GoPro 3840x2160 ss1": lambda k: gopro.render_frame(*poses[k], vel_w_mps=vel,
                                                            omega_b_radps=omega),
    }, N_FRAMES)
    print(f"\nthe paper's cameras, {N_FRAMES} frames each, wall time on this machine:")
    for name, (med, p95) in rows.items():
        fps = 30.0 if name.startswith("GoPro") else 10.0
        print(f"  {name:20s} median {med:6.2f} s  p95 {p95:6.2f} s a frame; a {FLIGHT_S:g} s "
              f"flight at {fps:g} fps: {FLIGHT_S * fps:.0f} frames, {FLIGHT_S * fps * med / 60:.0f}"
              f" min of rendering on one core")
    assert all(np.isfinite(m) and m > 0 for m, _ in rows.values())
