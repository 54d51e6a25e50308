"""Fault injection on the whole stack (issue 12): short ``adit mission`` flights (25 m of the
highway, lockstep, every service its own process under the supervisor) with one onboard service
SIGKILLed in NAVIGATE. The supervisor restarts it (``on-failure``), the sim steps on past the
gap (lockstep gates are waived after ``lockstep_timeout_s``; deploy/mission.toml paces the sim at
``waived_realtime_factor`` meanwhile, so a cold restart of tens of seconds on a loaded machine
costs a fraction of a second of flight), and the restarted service resumes
(the EKF from its checkpoint, the mission manager from its persisted phase and the FCU status,
the tracker seeding from the estimate, the controller and navigator stateless). Each case must
end with 0 collisions and the mission's whole length flown and landed.

A 1 s LiDAR dropout (the simulated LiDAR blind for 1 s of sim time from x = 16 m: no scan
at all) must lead to HOLD, then NAVIGATE again, and the same outcome; ``make test`` flies it in
the navigator-kill flight, after the navigator is back.

A hostile peer (an anonymous bus session) publishes waypoints 1 km to the side, fresh-stamped,
for 5 s of NAVIGATE while the recorder is SIGKILLed: the geofences reject the waypoints (0
collisions, the mission completes), and the recording's gap (the killed recorder's last kept
message to its successor's first) is at most 1 s of wall time (its open chunk, at most
``flush_interval_s`` = 0.5 s, plus the restart).

``make test`` flies one representative kill (the navigator: the lockstep deadlock of the issue)
followed by the dropout in one flight under a 30 % UWB NLOS rate, and the hostile peer with the
recorder crash.
The whole matrix (every onboard service, the NLOS rate, the link drop, the estimate gone while
landing) is ``tests/bench/test_bench_fault_injection.py`` (``make bench``): each flight takes
minutes on a loaded two-core machine.

The restart-to-ready time (SIGKILL -> the new process's liveliness token) is measured and
printed; the flights run with ``[supervisor] standby`` (a warm spare per service), and the
<= 1 s goal is asserted without a flight in tests/services/runtime/test_fault_restart.py (a
flight's restarts share two cores with the lockstep sim: reported here, not asserted).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[3]
LENGTH_M = 25.0
RESTART_GOAL_S = 1.0
DROPOUT_AT_X_M = 16.0


def fly_with_kill(run: Path, kill: str, kill_at_m: float = 8.0,
                  extra: tuple[str, ...] = ()) -> tuple[dict[str, Any], dict[str, Any], str]:
    """One flight with ``kill`` SIGKILLed at ``kill_at_m`` in NAVIGATE: (summary, fault, log)."""
    cmd = [sys.executable, "-m", "tests.harness.fault_flight", "--run-dir", str(run),
           "--length", str(LENGTH_M), "--kill-at-m", str(kill_at_m), "--timeout", "500",
           *extra]
    if kill:
        cmd += ["--kill", kill]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=580,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    log = proc.stdout[-4000:] + proc.stderr[-3000:]
    summary_path, fault_path = run / "summary.json", run / "fault.json"
    assert summary_path.is_file() and fault_path.is_file(), log
    return json.loads(summary_path.read_text()), json.loads(fault_path.read_text()), log


def check_flight(summary: dict[str, Any], fault: dict[str, Any], log: str) -> None:
    """0 collisions, the whole length flown, landed; the kill happened in NAVIGATE and the
    service came back."""
    print(json.dumps({"killed": fault["killed"], "killed_at_m": fault["killed_at_m"],
                      "restart_to_ready_s": fault["restart_to_ready_s"],
                      "phases": fault["phases"],
                      **{k: summary.get(k) for k in ("distance_m", "collisions", "landed",
                                                     "min_clearance_m", "centering_max_m",
                                                     "ekf_rmse_m", "wall_time_s")}}))
    assert fault["killed_phase"] == "navigate", log
    assert fault["restart_to_ready_s"] is not None, f"{fault['killed']} never came back\n{log}"
    assert summary["collisions"] == 0, log
    assert summary["landed"], log
    assert summary["distance_m"] >= LENGTH_M - 2.0, log
    assert summary["min_clearance_m"] > 0.5, log


def check_restart_goal(fault: dict[str, Any]) -> None:
    assert fault["restart_to_ready_s"] <= RESTART_GOAL_S, fault


@pytest.mark.processes
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_nlos_a_navigator_sigkill_then_a_lidar_dropout_complete_the_mission(
        tmp_path: Path) -> None:
    """One flight, three faults (one flight instead of three keeps ``make test`` short): the
    UWB at a 30 % NLOS rate all along (the sim's default is 15 %), the navigator SIGKILLed at
    6 m, then the LiDAR blind for 1 s from x = 16 m. After the dropout the mission must go
    NAVIGATE -> HOLD -> NAVIGATE; the estimate's error stays bounded (EKF RMSE < 0.5 m, the
    bench's bound)."""
    summary, fault, log = fly_with_kill(tmp_path / "run", "navigator", kill_at_m=6.0, extra=(
        "--set", "services.uwb.params.nlos_prob=0.3",
        "--set", f"services.lidar.params.dropout_after_x_m={DROPOUT_AT_X_M}",
        "--set", "services.lidar.params.dropout_s=1.0"))
    check_flight(summary, fault, log)
    # from the last NAVIGATE entered before the dropout (the mission's distance counts from
    # the take-off point, about 2 m short of x, hence 1 m of margin)
    seen = [p for p, _ in fault["phases"]]
    start = max(i for i, (p, d) in enumerate(fault["phases"])
                if p == "navigate" and d < DROPOUT_AT_X_M - 1.0)
    assert seen[start:start + 3] == ["navigate", "hold", "navigate"], (fault["phases"], log)
    assert fault["phases"][start + 1][1] >= DROPOUT_AT_X_M - 4.0, (fault["phases"], log)
    assert summary["ekf_rmse_m"] < 0.5, summary


@pytest.mark.processes
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_hostile_peer_and_a_recorder_crash_leave_the_mission_and_its_recording(
        tmp_path: Path) -> None:
    summary, fault, log = fly_with_kill(tmp_path / "run", "recorder",
                                        extra=("--hostile-waypoints", "5"))
    print({k: fault.get(k) for k in ("hostile_sent", "recording_gap_s", "recording_gap_sim_s")})
    check_flight(summary, fault, log)
    assert fault["hostile_sent"] > 0, log
    assert fault["recording_gap_s"] is not None, (fault, log)
    assert fault["recording_gap_s"] <= 1.0, fault
