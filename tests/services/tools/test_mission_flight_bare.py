"""The whole stack in a tunnel nobody modelled for us: ``adit mission --world egg_bore.ply``
with no design files, a shape that is not built in (an egg-shaped bore with a flat invert, on a
gentle plan curve and grade, its entrance away from the world origin). The simulator places
the UWB anchors on the mesh's own walls and starts the drone on its floor at the entrance; the
EKF starts at the surveyed take-off point; the onboard stack has no design. Asserts that it
takes off, flies the section without touching the lining, and lands (issue 10)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.harness.bare_mesh import egg_bore

ROOT = Path(__file__).resolve().parents[3]
# UWB-only EKF (no design, so no axis fusion) over a 20 m flight whose take-off transient
# weighs in; lockstep flights are close to, not exactly, reproducible. Measured here (the
# shared 2-core VM): 25 m: centring RMS 0.28 / max 0.46 m, EKF RMSE 0.23 m; this test's 20 m
# twice: 0.37 / 0.74 m, 0.38 m and 0.52 / 0.80 m, 0.37 m; clearance 2.2-2.4 m (against the
# mesh's own axis and surface); a 115 m flight of a longer egg bore: 0.24 / 0.47 m, 0.23 m.
# The centring follows the UWB-only estimate's lateral error; the bounds are sanity bounds
# (the bore is 8 m wide) that fail on a start-pose mismatch (the EKF metres off), a drift
# onto the lining, a crash or no landing, not the 0.10 m goal for designed worlds.
CENTRING_RMS_M = 0.8
CENTRING_MAX_M = 1.2
EKF_RMSE_M = 0.5


@pytest.mark.timeout(600)
def test_a_bare_mesh_of_an_unseen_shape_flies_end_to_end(tmp_path: Path) -> None:
    mesh = egg_bore(tmp_path / "site", "ply")
    assert sorted(p.name for p in mesh.parent.iterdir()) == ["egg_bore.ply"]  # no design
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "services.tools.cli", "mission", "--world", str(mesh),
           "--length", "20", "--run-dir", str(run), "--no-status", "--timeout", "400"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=500,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    summary_path = run / "summary.json"
    assert summary_path.is_file(), proc.stdout[-3000:] + proc.stderr[-3000:]
    s = json.loads(summary_path.read_text())
    print(json.dumps({k: s.get(k) for k in ("distance_m", "mean_speed_mps", "centring_rms_m",
                                             "centring_max_m", "ekf_rmse_m", "min_clearance_m",
                                             "flight_time_s", "wall_time_s")}))
    assert s["landed"], s["final_reason"]
    assert s["collisions"] == 0
    assert s["distance_m"] >= 15.0
    assert s["centring_rms_m"] < CENTRING_RMS_M and s["centring_max_m"] < CENTRING_MAX_M
    assert s["ekf_rmse_m"] < EKF_RMSE_M
    assert s["min_clearance_m"] > 1.5
    assert proc.returncode == 0, proc.stderr[-3000:]
