"""The fault-injection matrix (issue 12), ``make bench``: 25 m highway flights in lockstep, each
with one fault from 8 m of NAVIGATE on (tests/harness/fault_flight.py), ``[supervisor] standby``
on (a warm spare per restartable service):

* SIGKILL of each onboard service (and of the recorder): 0 collisions, the mission's length
  flown and landed; the restart-to-ready time is printed and checked against the 1 s goal
  separately (``test_restart_to_ready_goal``), so a slow restart does not hide a flight result.
  The camera recorder is killed with the camera off (it runs, but has no frames to store: the
  camera on two cores slows a flight past the bench's time).
* the recorder's kill: the recording's gap (the last message of the killed recorder's file to
  the first of the next file) <= 1 s of wall time.
* a hostile peer publishing waypoints 1 km to the side for 5 s: 0 collisions, completes.
* a 30 % UWB NLOS rate for the whole flight (the sim's default is 15 %): 0 collisions,
  completes, EKF RMSE bounded (< 0.5 m). 2026-12-18: passes with the FCU's IMU errors off
  (EKF RMSE 0.088 m, 25.1 m); with them on (the default since f7949db) 0 collisions and EKF
  RMSE 0.18 m, but 20.6 m flown: the navigator's path count (the estimate's jitter counted in
  >= 0.25 m steps from the first scan) ended the mission early.
* the MAVLink link FCU <-> bridge dropped for 3 s (realtime 0.3x): 0 collisions, lands (the
  FCU's offboard-loss failsafe may end the mission early: the distance is printed, not
  asserted). Passes with 93f0fa9 (one flight, 17:38, FCU errors on: 0 collisions, landed,
  min clearance 2.83 m; the SITL's failsafe holds and lands on its own dead reckoning); failed
  before 41c0e99 (a level descent without position, 6 m sideways into the wall).
* a 1 s LiDAR dropout: HOLD, then NAVIGATE again, completes.
* the estimate gone for good (the localisation SIGSTOPped in NAVIGATE; realtime 0.3x): the
  lateral drift of the landing that follows is printed (the issue's "no 1.5 m drift"; asserted
  < 1.0 m; 0.78 m measured before 41c0e99, 0.10 m with 93f0fa9: the FCU's land braked and held
  on its own dead reckoning).

``make test`` flies the navigator kill, the LiDAR dropout and the hostile peer with a recorder
crash (tests/services/onboard/test_fault_injection.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.services.onboard.test_fault_injection import (
    LENGTH_M,
    check_flight,
    check_restart_goal,
    fly_with_kill,
)

REALTIME = ("--set", 'services.physics.params.mode="realtime"',
            "--set", "services.physics.params.realtime_factor=0.3")
"""A missing estimate waives its lockstep gate at 0.01x real time: a fault that stops the
estimate for seconds of sim time is flown in realtime (at a factor two cores hold)."""
ONBOARD = ["navigator", "localisation", "mavlink_bridge", "tracker", "controller", "mission",
           "camera_recorder", "recorder"]
_faults: dict[str, dict] = {}


@pytest.mark.timeout(600)
@pytest.mark.parametrize("service", ONBOARD)
def test_sigkill_in_navigate_completes_the_mission(tmp_path: Path, service: str) -> None:
    extra = ("--set", "services.camera_recorder.enabled=true") \
        if service == "camera_recorder" else ()
    summary, fault, log = fly_with_kill(tmp_path / "run", service, extra=extra)
    _faults[service] = fault
    check_flight(summary, fault, log)
    if service == "recorder":
        assert fault["recording_gap_s"] is not None and fault["recording_gap_s"] <= 1.0, fault


@pytest.mark.parametrize("service", ONBOARD)
def test_restart_to_ready_goal(service: str) -> None:
    if service not in _faults:
        pytest.skip("its flight did not run")
    check_restart_goal(_faults[service])


def _no_collision_completes(summary: dict, log: str) -> None:
    assert summary["collisions"] == 0, log
    assert summary["landed"], log
    assert summary["distance_m"] >= LENGTH_M - 2.0, log


@pytest.mark.timeout(600)
def test_hostile_waypoints_are_fenced_off(tmp_path: Path) -> None:
    summary, fault, log = fly_with_kill(tmp_path / "run", "", extra=(
        "--hostile-waypoints", "5"))
    print(json.dumps({"hostile_sent": fault.get("hostile_sent"), "phases": fault["phases"],
                      **{k: summary.get(k) for k in ("distance_m", "collisions",
                                                     "centring_lateral_max_m")}}))
    assert fault["hostile_sent"] > 0, log
    _no_collision_completes(summary, log)


@pytest.mark.timeout(600)
def test_a_30_percent_nlos_rate_keeps_the_error_bounded(tmp_path: Path) -> None:
    summary, _, log = fly_with_kill(tmp_path / "run", "", extra=(
        "--set", "services.uwb.params.nlos_prob=0.3"))
    print(json.dumps({k: summary.get(k) for k in ("distance_m", "collisions", "ekf_rmse_m",
                                                  "centring_lateral_max_m")}))
    _no_collision_completes(summary, log)
    assert summary["ekf_rmse_m"] < 0.5, summary


@pytest.mark.timeout(600)
def test_a_3_s_link_drop_recovers(tmp_path: Path) -> None:
    summary, fault, log = fly_with_kill(tmp_path / "run", "", extra=("--link-drop-s", "3",
                                                                     *REALTIME))
    print(json.dumps({"link_dropped": fault.get("link_dropped"), "phases": fault["phases"],
                      **{k: summary.get(k) for k in ("distance_m", "collisions", "landed")}}))
    assert fault["link_dropped"] > 0, log
    assert summary["collisions"] == 0 and summary["landed"], log


@pytest.mark.timeout(600)
def test_a_landing_without_the_estimate_stays_centred(tmp_path: Path) -> None:
    summary, fault, log = fly_with_kill(tmp_path / "run", "", extra=(
        "--freeze", "localisation", *REALTIME))
    print(json.dumps({"landing_lateral_drift_m": fault.get("landing_lateral_drift_m"),
                      "phases": fault["phases"],
                      **{k: summary.get(k) for k in ("distance_m", "collisions", "landed")}}))
    assert summary["collisions"] == 0, log
    assert fault["landing_lateral_drift_m"] is not None, log
    assert fault["landing_lateral_drift_m"] < 1.0, fault
