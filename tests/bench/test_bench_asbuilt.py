"""As-built accuracy benchmark (issue 13): flights the measurement was not tuned on.

``make bench`` (or one case at a time, each well under 10 min on 2 cores:
``flock /tmp/adit/heavy.lock .venv/bin/pytest -q -s tests/bench/test_bench_asbuilt.py -k
"highway and 1"``, then ``-k summary``). For each world (the highway and the circular metro
bore) and seed (1, 2, 3: the as-built deviation, textures and sensor errors are the seed's)
it flies ``adit mission --world W --seed S --length 35 --camera`` with the realistic sensor
errors on (the profile's defaults: LiDAR range noise and bias, IMU, UWB, camera distortion,
motion blur, auto-exposure), reconstructs with ``adit reconstruct`` on the frozen default
settings (:class:`services.inspection.sections.SectionSettings`) and keeps the run under
``recordings/bench_asbuilt/<world>-<seed>/`` (a case whose report is there is not flown again
unless ``ADIT_BENCH_REDO=1``). A variant of the flight (another camera mount, LED power, ...)
runs with ``ADIT_BENCH_SET="KEY=VALUE;KEY=VALUE"`` (``adit mission --set``) under
``recordings/bench_asbuilt/<ADIT_BENCH_VARIANT>/``, and the summary reads that folder.

The summary pools every **counted** station (measured: it passed the coverage gate; inside
the flown stretch) of every run and prints median / p95 / max of |area error| against the
**true as-built** section (cut from the world's mesh, evaluation only), the coverage over the
flown stretch (every station, measured or not), cloud-to-mesh and F-scores per run, and the
scale's convergence, beside the issue's goals. It asserts only that the runs happened: the
figures are reported, not tuned on.

Measured 2026-12-18 on the shared 2-core VM (load 2-3; each flight ~80-100 s and each
reconstruction ~110-120 s of wall time), camera tilted 5 deg up (deploy/mission.toml): only
3 of the 6 cases ran (highway seeds 1 and 2, metro seed 1; the heavy lock's queue held the
rest). 13 counted stations: |area error| vs the true as-built median 0.42 %, p95 1.49 %, max
1.55 % (goals 0.10 / 0.25 / 0.5 %); highway alone 0.25-0.26 % median per run, metro 1.02 %
(every metro station low: the LiDAR fit moved the scale by -0.42 %, and a LiDAR range offset
is 0.57 % of area per cm at the metro's 3.5 m median range); coverage min 0.89 over the
stations in full view (a highway station just after take-off, crown 42 %), median 1.0; cloud
to mesh median 5.6-8.3 cm, F@2cm 0.11-0.13, F@5cm 0.37-0.53 (goals 1 cm, 0.80, 0.95);
155 of 171 selected images registered (the unregistered ones at landing). With the level
camera (highway seed 1) 2 of 7 stations were measured (crown 0-68 % at three).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "recordings" / "bench_asbuilt" / os.environ.get("ADIT_BENCH_VARIANT", "")
OVERRIDES = [kv for kv in os.environ.get("ADIT_BENCH_SET", "").split(";") if kv.strip()]
WORLDS = ("highway", "metro")
SEEDS = (1, 2, 3)
LENGTH_M = 35.0
GOALS = {"area_error_pct_median": 0.10, "area_error_pct_p95": 0.25, "area_error_pct_max": 0.5,
         "c2m_median_m": 0.01, "fscore_2cm": 0.80, "fscore_5cm": 0.95, "coverage_min": 0.95}


def _adit(*args: str, log: Path, timeout: float) -> int:
    with log.open("a") as fh:
        return subprocess.call([sys.executable, "-m", "services.tools.cli", *args], cwd=ROOT,
                               stdout=fh, stderr=subprocess.STDOUT, timeout=timeout)


def _case(world: str, seed: int) -> Path:
    return RESULTS / f"{world}-{seed}"


@pytest.mark.timeout(1200)
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("world", WORLDS)
def test_bench_asbuilt_flight(world: str, seed: int) -> None:
    run = _case(world, seed)
    report_path = run / "reconstruction" / "report.json"
    if not report_path.is_file() or os.environ.get("ADIT_BENCH_REDO"):
        run.mkdir(parents=True, exist_ok=True)
        log = run / "bench.log"
        t0 = time.perf_counter()
        rc = _adit("mission", "--world", world, "--seed", str(seed), "--length", str(LENGTH_M),
                   "--camera", "--run-dir", str(run), "--no-status", "--timeout", "700",
                   *[a for kv in OVERRIDES for a in ("--set", kv)], log=log, timeout=800)
        t1 = time.perf_counter()
        assert (run / "summary.json").is_file(), f"the flight made no summary (rc {rc}): {log}"
        rc = _adit("reconstruct", str(run), "--out", str(run / "reconstruction"),
                   "--no-progress", log=log, timeout=600)
        t2 = time.perf_counter()
        assert rc == 0 and report_path.is_file(), f"reconstruct failed (rc {rc}): {log}"
        (run / "bench_timing.json").write_text(json.dumps(
            {"flight_wall_s": round(t1 - t0, 1), "reconstruct_wall_s": round(t2 - t1, 1),
             "load_1min": os.getloadavg()[0]}))
    r = json.loads(report_path.read_text())
    s = json.loads((run / "summary.json").read_text())
    print(f"\n{world} seed {seed}: flown {s.get('distance_m')} m, images "
          f"{r['images_selected']}/{r['images_total']} kept, {r['registered_images']} "
          f"registered; stations counted {r['stations_counted']}, not measured "
          f"{r['stations_not_measured']}, coverage min {r['coverage_min']}; area error vs "
          f"truth median/p95/max {r['area_error_pct_median']}/{r['area_error_pct_p95']}/"
          f"{r['area_error_pct_max']} %; c2m median {r['c2m_median_m']} m, F@2cm "
          f"{r['fscore_2cm']}, F@5cm {r['fscore_5cm']}; scale {r['scale']}")
    assert r["registered_images"] >= 2


def _collect() -> list[tuple[str, dict, dict]]:
    out = []
    for world in WORLDS:
        for seed in SEEDS:
            run = _case(world, seed)
            rp = run / "reconstruction" / "report.json"
            if rp.is_file():
                timing = run / "bench_timing.json"
                out.append((f"{world}-{seed}", json.loads(rp.read_text()),
                            json.loads(timing.read_text()) if timing.is_file() else {}))
    return out


def summarise(runs: list[tuple[str, dict, dict]]) -> dict:
    """Pooled figures over the runs' counted stations (see the module docstring)."""
    err, cov, sel, reg = [], [], 0, 0
    per_run = {}
    for name, r, t in runs:
        counted = [s for s in r["stations"] if s["counted"] and s["area_error_pct"] is not None]
        flown = [s for s in r["stations"]
                 if s["in_flown_stretch"] and s.get("in_full_view", True)]
        err += [abs(s["area_error_pct"]) for s in counted]
        cov += [s["coverage"] for s in flown]
        sel += r["images_selected"]
        reg += r["registered_images"]
        per_run[name] = {
            "counted": len(counted), "flown_stations": len(flown),
            "coverage_min": r["coverage_min"],
            "crown_coverage_min": (r.get("coverage_by_sector_min") or {}).get("crown"),
            "c2m_median_m": r["c2m_median_m"], "fscore_2cm": r["fscore_2cm"],
            "fscore_5cm": r["fscore_5cm"], "scale_converged": (r.get("scale") or {}).get(
                "converged"), "registered": f"{r['registered_images']}/{r['images_selected']}",
            **t}
    e = np.asarray(err)
    return {
        "runs": len(runs), "stations_counted": len(e),
        "stations_in_flown_stretch": len(cov),
        "area_error_pct_median": float(np.median(e)) if len(e) else None,
        "area_error_pct_p95": float(np.percentile(e, 95)) if len(e) else None,
        "area_error_pct_max": float(e.max()) if len(e) else None,
        "coverage_min": float(min(cov)) if cov else None,
        "coverage_median": float(np.median(cov)) if cov else None,
        "c2m_median_m_median": _med([v["c2m_median_m"] for v in per_run.values()]),
        "fscore_2cm_median": _med([v["fscore_2cm"] for v in per_run.values()]),
        "fscore_5cm_median": _med([v["fscore_5cm"] for v in per_run.values()]),
        "images_registered_of_selected": f"{reg}/{sel}",
        "per_run": per_run,
    }


def _med(v):
    a = [x for x in v if x is not None]
    return float(np.median(a)) if a else None


def test_bench_asbuilt_summary() -> None:
    runs = _collect()
    if not runs:
        pytest.skip("no benchmark run yet (run the flight cases first)")
    summary = summarise(runs)
    (RESULTS / "summary.json").write_text(json.dumps(summary, indent=1))
    print("\n" + json.dumps(summary, indent=1))
    print("goals:", GOALS)
    assert summary["runs"] >= 1
