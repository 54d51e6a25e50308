"""Anomaly detection scored against the simulator's as-built model over worlds and seeds the
detector was not tuned on (issue 14; ``.venv/bin/pytest tests/bench/test_bench_anomaly_score.py
-s -o addopts=""``).

Per case: a 16 m stretch of a built-in world's as-built lining (default tolerances: smooth
radial deviation, ovalisation, axis drift, 2 mm roughness) with 12 injected spalls and bulges
(20-60 mm deep, 0.3-1.0 m across, on the lining) and, in the ``+generated`` cases, the model's own
raised-cosine over-/under-break pockets too; a cloud drawn from it (1500 points/m², 2 mm noise)
with cables, a catenary wire and, for rail, rails inside; the analysis against the design;
the score against the world's exported anomaly list (:mod:`services.inspection.analysis.scoring`).
Prints precision, recall and |depth| / size errors per case and over all cases
(median / p95 / max). The unit tests (tests/services/inspection/analysis/test_sim_asbuilt.py)
use other seeds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from domain.world import InjectedAnomaly
from services.inspection.analysis.analyse import analyse_cloud
from services.inspection.analysis.scoring import read_true_anomalies, score_anomalies
from tests.services.inspection.analysis.simbuilt import built_tunnel, write_truth
from tests.services.inspection.analysis.synth import clutter

LENGTH = 16.0
CASES = [("metro", 101, 0.0), ("metro", 102, 0.0), ("rail", 103, 0.0), ("rail", 104, 0.0),
         ("highway", 105, 0.0), ("box", 106, 0.0), ("metro", 107, 30.0), ("highway", 108, 30.0)]


def _injected(seed: int) -> tuple[InjectedAnomaly, ...]:
    rng = np.random.default_rng(seed)
    return tuple(InjectedAnomaly(station_m=1.2 + 1.15 * k + rng.uniform(-0.1, 0.1),
                                 angle_deg=float(rng.uniform(-25.0, 205.0)),
                                 diameter_m=float(rng.uniform(0.3, 1.0)),
                                 depth_m=float(rng.choice([-1.0, 1.0]) * rng.uniform(0.020, 0.060)))
                 for k in range(12))


def _stat(v) -> str:
    v = np.abs(np.asarray(v, dtype=float))
    if not len(v):
        return "n/a"
    return (f"median {1000 * np.median(v):.1f} / p95 {1000 * np.percentile(v, 95):.1f} / max "
            f"{1000 * v.max():.1f} mm")


def test_bench_anomaly_score(tmp_path: Path) -> None:
    all_depth, all_size, tp_d, n_d, tp_t, n_t = [], [], 0, 0, 0, 0
    for kind, seed, density in CASES:
        t = built_tunnel(kind, LENGTH, seed=seed, injected=_injected(seed),
                         pocket_density_per_100m=density)
        files = write_truth(t, tmp_path / f"{kind}{seed}", kind)
        truth = read_true_anomalies(files["anomalies_json"])
        prof = t.design.profiles.at(0.0)
        pts = np.vstack([t.sample(1500.0, 0.002, seed + 1),
                         clutter(prof, LENGTH, seed=seed + 2, rails=kind == "rail",
                                 stray_behind=3000)])
        an = analyse_cloud(pts, t.design, axis=t.design.centreline)
        sc = score_anomalies(an.anomalies, truth, an.design(0.5 * LENGTH), s_range=an.s_range)
        deep = [m for m in sc.matched if abs(m.truth.depth_m) >= sc.min_depth_m]
        dep = [m.depth_error_m for m in deep]
        size = [m.size_error_m for m in deep]
        all_depth += dep
        all_size += size
        tp_d += round((sc.precision or 0) * sc.n_detected)
        n_d += sc.n_detected
        tp_t += round((sc.recall or 0) * sc.n_true)
        n_t += sc.n_true
        false = [(round(a.station_m, 1), a.kind.value, round(1000 * a.depth_m))
                 for a in sc.false_alarms]
        print(f"\n  {kind} seed {seed}{' +generated' if density else ''}: {sc.n_true} true >= "
              f"20 mm, {sc.n_detected} detected: P {sc.precision} R {sc.recall}; "
              f"|depth err| {_stat(dep)}; |size err| {_stat(size)}; noise "
              f"{1000 * an.detection.sigma_m:.2f} mm; missed "
              f"{[(round(x.station_m, 1), round(1000 * x.depth_m)) for x in sc.missed]}; "
              f"false {false}")
    print(f"\n  ALL: precision {tp_d}/{n_d} = {tp_d / max(n_d, 1):.3f}, recall {tp_t}/{n_t} = "
          f"{tp_t / max(n_t, 1):.3f}; |depth err| {_stat(all_depth)}; |size err| "
          f"{_stat(all_size)}")
    assert n_t > 0
