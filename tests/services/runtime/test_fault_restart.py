"""Restart to ready (issue 12): a SIGKILLed onboard service is ready again within a bound.

``[supervisor] standby = true`` keeps a warm spare per restartable service (imports done,
profile loaded, waiting on stdin); a restart activates it, so the kill-to-ready time is the
supervisor's reaping, the restart delay (0.1 s, systemd's default RestartSec, in
deploy/mission.toml) and the service's bus session + setup + liveliness token. A per-service
process also loads only its own service's class (``lean_overrides``): a cold start no longer
imports the simulator, the EKF's scipy and the MPC's osqp into every service.

The process test runs deploy/mission.toml's localisation, navigator and recorder under the
supervisor (no simulator: ``tests.harness.restart_bench``) and SIGKILLs each twice. Bound
asserted: every kill ready within :data:`BOUND_S` = 1.0 s, the issue's goal (measured on this
two-core machine shared by ~7 agents at load 10: 0.18-0.33 s; the spread under load is
scheduling, so the bound has 3x margin; the cold path without a standby measured 1.9-23 s).
The recorder's ready means its new file exists (setup creates it), so this also bounds the
recording's gap after a recorder crash.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from services.runtime.supervisor.commands import lean_overrides

ROOT = Path(__file__).resolve().parents[3]
BOUND_S = 1.0


def _profile(tmp_path: Path, bus: str = "") -> Path:
    p = tmp_path / "p.toml"
    p.write_text(textwrap.dedent(f"""
        [bus]
        mode = "peer"
        {bus}

        [services.talker]
        kind = "talker"

        [services.listener]
        kind = "listener"
        depends_on = ["talker"]

        [services.rec]
        kind = "recorder"
    """))
    return p


def test_a_service_process_loads_only_its_own_service(tmp_path: Path) -> None:
    p = _profile(tmp_path)
    got = lean_overrides(p, "listener", {"services.listener.params.x": 1})
    assert got == {"services.listener.params.x": 1, "services.talker.enabled": False,
                   "services.rec.enabled": False}


def test_the_whole_profile_loads_where_it_is_needed(tmp_path: Path) -> None:
    p = _profile(tmp_path)
    # the recorder writes every service's configuration into its files
    assert lean_overrides(p, "rec", {}) == {}
    # an unknown name: the full load names the services there are
    assert lean_overrides(p, "nope", {}) == {}
    # the access-control list is derived from every service's wiring
    tls = _profile(tmp_path, '[bus.tls]\nroot_ca = "ca.crt"\ncerts_dir = "c"')
    assert lean_overrides(tls, "listener", {}) == {}
    assert lean_overrides(p, "listener", {"bus.tls.root_ca": "ca.crt"}) == {
        "bus.tls.root_ca": "ca.crt"}
    bad = tmp_path / "bad.toml"
    bad.write_text("[services\n")
    assert lean_overrides(bad, "listener", {}) == {}


def test_lean_load_keeps_the_service_config(tmp_path: Path) -> None:
    from services.runtime.profile import load_profile

    mission = ROOT / "deploy" / "mission.toml"
    full = load_profile(mission)
    lean = load_profile(mission, lean_overrides(mission, "tracker", {}))
    assert list(lean.services) == ["tracker"]
    assert lean.service("tracker").config == full.service("tracker").config
    assert lean.service("tracker").restart == full.service("tracker").restart
    assert lean.bus == full.bus and lean.world == full.world


@pytest.mark.processes
@pytest.mark.timeout(300)
def test_a_killed_service_is_ready_again_within_a_second(tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "tests.harness.restart_bench", "--run-dir", str(run),
         "--services", "localisation,navigator,recorder", "--kills", "2", "--only-listed",
         "--give-up-s", "30"],
        cwd=ROOT, capture_output=True, text=True, timeout=280)
    out = run / "restart.json"
    assert out.is_file(), proc.stdout[-2000:] + proc.stderr[-3000:]
    res = json.loads(out.read_text())
    print(json.dumps(res))
    assert res["standby"]
    for name, r in res["services"].items():
        assert None not in r["ready_s"] and len(r["ready_s"]) == 2, (name, r)
        assert r["max_s"] <= BOUND_S, (name, r)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # the restarted recorder started a new file (its setup creates it): one per process
    assert len(list(run.glob("*.mcap"))) >= 3, sorted(p.name for p in run.iterdir())
