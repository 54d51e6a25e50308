"""Ray-casting benchmark: PyBullet's rayTestBatch (the reference) against Embree (embreex), side
by side in one run on the same rays (run by ``make bench``; the default test run ignores
``tests/bench``).

Goal context (issue 11): real time with the full-resolution OS0-128 (128 x 1024 = 131072 rays)
at 10 Hz on 2 cores, so one scan must cost well under 100 ms of one core. Each case is a full
sweep of the LiDAR model (:meth:`sim.sensors.lidar.Lidar.scan` with one pose per column, noise,
unit errors: what ``sim.lidar`` does per scan) and the bare ray cast, in the highway tunnel and
the mine drift, interleaved so machine noise hits every backend alike. Two clocks:
``time.process_time`` (CPU of this process, all its threads: what the cores spend; the
assertions use it) and ``time.perf_counter`` (wall, printed). Also timed: the navigator's
deskew of one 131k-point sweep (domain.deskew, onboard).
"""

from __future__ import annotations

import time
from collections import defaultdict

import numpy as np
import pytest

N_SCANS = 12
N_WARMUP = 2


def _stats(samples: list[tuple[float, float]]) -> tuple[float, float, float, float]:
    a = np.asarray(samples) * 1e3
    return (float(np.median(a[:, 0])), float(np.percentile(a[:, 0], 95)),
            float(np.median(a[:, 1])), float(np.percentile(a[:, 1], 95)))


@pytest.mark.parametrize("world", ["highway", "mine_drift"])
def test_embree_vs_pybullet_full_os0_128_scan(world: str) -> None:
    import pybullet as p

    from messages.rotation import quat_from_euler
    from sim.pybullet_world import connect_direct, load_tunnel_into_pybullet
    from sim.raycast import EmbreeCaster, PybulletCaster
    from sim.sensors.lidar import Lidar, LidarConfig, LidarErrorModel, LidarUnitErrors
    from sim.worlds.tunnel import highway_tunnel, mine_drift

    tun = highway_tunnel(200.0) if world == "highway" else mine_drift(0)
    cid = connect_direct()
    load_tunnel_into_pybullet(tun, cid, textures=False)
    cfg = LidarConfig()
    assert cfg.n_rays == 131072
    unit = LidarUnitErrors.draw(cfg.channels, LidarErrorModel(), np.random.default_rng(0))
    casters = {"pybullet": PybulletCaster(cid), "embree x1": EmbreeCaster(tun.mesh, threads=1),
               "embree x2": EmbreeCaster(tun.mesh, threads=2)}
    lidars = {k: Lidar(c, cfg, unit=unit) for k, c in casters.items()}
    # a sweep at 3 m/s, yawing 0.5 rad/s: one pose per column
    t = cfg.column_times_s()
    p0 = tun.axis_point(100.0 if world == "highway" else 60.0)
    pos = p0 + np.outer(t, [3.0, 0.0, 0.0])
    q = np.array([quat_from_euler(0.02, -0.01, 0.5 * ti) for ti in t])
    dirs = lidars["pybullet"]._true_dirs
    scan_t: dict[str, list] = defaultdict(list)
    cast_t: dict[str, list] = defaultdict(list)
    for i in range(N_WARMUP + N_SCANS):
        for name, lid in lidars.items():
            rng = np.random.default_rng(i)
            w0, c0 = time.perf_counter(), time.process_time()
            lid.scan(pos, q, rng)
            w1, c1 = time.perf_counter(), time.process_time()
            casters[name].cast(p0, dirs, cfg.max_range)
            w2, c2 = time.perf_counter(), time.process_time()
            if i >= N_WARMUP:
                scan_t[name].append((c1 - c0, w1 - w0))
                cast_t[name].append((c2 - c1, w2 - w1))
    print(f"\n  {world} ({tun.mesh.n_faces} triangles), OS0-128 128 x 1024, {N_SCANS} scans "
          "[ms]: CPU median / p95 | wall median / p95")
    med = {}
    for name in lidars:
        s, c = _stats(scan_t[name]), _stats(cast_t[name])
        med[name] = s[0]
        print(f"    {name:>10}: sweep {s[0]:6.1f} / {s[1]:6.1f} | {s[2]:6.1f} / {s[3]:6.1f}   "
              f"bare cast {c[0]:6.1f} / {c[1]:6.1f} | {c[2]:6.1f} / {c[3]:6.1f}")
    wall = {k: _stats(v)[2] for k, v in scan_t.items()}
    print(f"    ratio pybullet / embree x1: CPU {med['pybullet'] / med['embree x1']:.1f}x, wall "
          f"{wall['pybullet'] / wall['embree x1']:.1f}x; embree x2 wall vs x1 "
          f"{wall['embree x1'] / wall['embree x2']:.2f}x (2 threads help only on idle cores)")
    for c in casters.values():
        getattr(c, "close", lambda: None)()
    p.disconnect(cid)
    # the real-time limit of a 10 Hz sweep (measured: ~30-65 ms of CPU here, depending on load)
    assert med["embree x1"] < 100.0, "an Embree sweep must cost under 100 ms of one core"
    assert med["pybullet"] > 2.0 * med["embree x1"]


def test_deskew_of_a_full_sweep() -> None:
    """The navigator's extra cost per scan with per-point times (onboard, numpy)."""
    from domain.deskew import SweepMotion, deskew_xyzi
    from domain.vehicle import SensorMount

    rng = np.random.default_rng(0)
    xyzi = rng.uniform(-10, 10, (131072, 4)).astype(np.float32)
    t_off = np.tile(np.round(np.arange(1024) * 1e8 / 1024), 128).astype(np.uint32)
    motion = SweepMotion((3.0, 0.2, 0.0), (0.01, -0.02, 0.5))
    mount = SensorMount((0.0, 0.0, 0.1))
    times = []
    for _ in range(30):
        c0 = time.thread_time()
        deskew_xyzi(xyzi, t_off, motion, mount)
        times.append(time.thread_time() - c0)
    med, p99 = np.median(times[5:]) * 1e3, np.percentile(times[5:], 99) * 1e3
    print(f"\n  deskew 131072 points: CPU median {med:.2f} ms, p99 {p99:.2f} ms")
    # measured ~18-24 ms of CPU here under a load of ~20 on 2 cores with per-point cos / sin;
    # ~4 ms (load ~11) with the per-column rotations of domain.deskew (the same float32
    # output): it adds to the navigator's 5 ms budget on a full 131k sweep (the mission flies
    # 64 x 512)
    assert med < 30.0
