"""Two missions on one computer at once (issue 10): ``adit mission --instance N`` moves every
port of the stack (Zenoh hub, MAVLink links) by N, so two short flights started together both
complete, and neither hears the other (each recording holds one simulator's truth)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.tools.evaluate import FlightData
from services.tools.mission_cli import DEFAULT_PROFILE
from tests.harness.net import free_instances

ROOT = Path(__file__).resolve().parents[3]
LENGTH_M = 10.0


@pytest.mark.timeout(600)
def test_two_missions_at_once_on_two_instances(tmp_path: Path) -> None:
    instances = free_instances(DEFAULT_PROFILE, 2)
    procs = {}
    for n in instances:
        cmd = [sys.executable, "-m", "services.tools.cli", "mission", "--world", "highway",
               "--length", f"{LENGTH_M:g}", "--instance", str(n), "--run-dir",
               str(tmp_path / f"i{n}"), "--no-status", "--timeout", "400"]
        procs[n] = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True,
                                    env={**os.environ, "PYTHONUNBUFFERED": "1"})
    outs = {n: p.communicate(timeout=500)[0] for n, p in procs.items()}
    hubs, fcu_ports = set(), set()
    for n in instances:
        run = tmp_path / f"i{n}"
        summary_path = run / "summary.json"
        assert summary_path.is_file(), outs[n][-3000:]
        s = json.loads(summary_path.read_text())
        print(n, json.dumps({k: s.get(k) for k in (
            "distance_m", "mean_speed_mps", "centring_rms_m", "ekf_rmse_m", "flight_time_s",
            "wall_time_s")}))
        assert s["landed"], (s["final_reason"], outs[n][-3000:])
        assert s["collisions"] == 0
        assert s["distance_m"] >= LENGTH_M - 2.0
        assert procs[n].returncode == 0, outs[n][-3000:]
        cfg = json.loads((run / "config.json").read_text())
        assert cfg["deploy"]["instance"] == n
        hubs.add(cfg["bus"]["hub"])
        fcu = cfg["services"]["fcu"]["params"]
        fcu_ports.add((fcu["api_remote_port"], fcu["nuc_bind_port"]))
        assert fcu["nuc_bind_port"] == 14280 + n
        # one simulator on this bus: its truth stamps never fall in the order they were
        # recorded, and repeat only as its last state (a second simulator's truth, on the same
        # 4 ms grid from 0, would step back or repeat about every other stamp)
        dt = np.diff(np.asarray(FlightData.from_recording(run, truth_stride=1).truth_t))
        assert dt.size > 100 and np.all(dt >= 0)
        assert np.count_nonzero(dt == 0) < 0.01 * dt.size
    assert len(hubs) == 2 and len(fcu_ports) == 2
