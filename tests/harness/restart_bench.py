"""Kill-to-ready time of each onboard service under the supervisor (issue 12's "restart <= 1 s
to ready"), without the simulator.

``python -m tests.harness.restart_bench --run-dir DIR [--services a,b] [--kills N]
[--no-standby] [--only-listed]`` runs deploy/mission.toml's NUC stack (the onboard services,
the camera recorder and the recorder; the simulator's services disabled; ``--only-listed``:
only the listed services and what they depend on) under the supervisor on its own hub,
vehicle name and MAVLink port. Once every service is ready (and, with ``[supervisor]
standby``, every warm spare has loaded), it SIGKILLs each listed service's process group
``--kills`` times in turn and measures the time from the kill to the restarted process's
liveliness token (ready: bus session open, setup done, subscriptions declared), as the
supervisor sees it; after each restart it waits for the stack to settle again (a new spare
loaded) before the next kill, so every kill meets a quiet stack.

Writes ``DIR/restart.json``: ``{"standby": bool, "services": {name: {"ready_s": [...],
"median_s", "max_s"}}}`` and prints it. Exit status 0 when every kill came back.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from services.runtime.profile import load_profile
from services.runtime.supervisor import core
from services.runtime.supervisor.runner import Supervisor
from tests.harness.net import free_port

ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / "deploy" / "mission.toml"
SIM = ("fcu", "imu", "lidar", "uwb", "camera", "physics")
ONBOARD = ("navigator", "tracker", "controller", "localisation", "mavlink_bridge", "mission",
           "camera_recorder", "recorder")
SETTLE_S = 0.5
"""Quiet time after the stack (and its spares) settled, before the next kill."""


class RestartBench(Supervisor):
    """The supervisor with a scripted killer: one kill at a time, each once the stack is quiet."""

    def __init__(self, *args: Any, plan: list[str], give_up_s: float, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.plan = list(plan)
        self.results: dict[str, list[float | None]] = {}
        self._victim: str | None = None
        self._killed_pid: int | None = None
        self._killed_t = 0.0
        self._quiet_since: float | None = None
        self._give_up_s = give_up_s

    def _settled(self) -> bool:
        if any(m.state is not core.State.RUNNING for m in self.core.machines.values()):
            return False
        if not self.profile.supervisor.standby:
            return True
        for name, m in self.core.machines.items():
            if m.restart.policy.value == "never":
                continue
            if name not in self._standbys:
                return False
            text = self._logs[name].path.read_text(errors="replace")
            started = len(re.findall(r"standby pid \d+ started$", text, re.MULTILINE))
            if text.count("standby: loaded") < started:  # the newest one is still loading
                return False
        return True

    def _handle(self, item: tuple[Any, ...]) -> None:
        super()._handle(item)
        if (item[0] == "alive" and item[2] and item[1] == self._victim
                and self._killed_pid is not None):
            child = self._children.get(item[1])
            if child is not None and child.proc.pid != self._killed_pid:
                self.results.setdefault(item[1], []).append(round(item[3] - self._killed_t, 3))
                self._victim = self._killed_pid = None
                self._quiet_since = None

    def _keep_standbys(self, now: float) -> None:
        super()._keep_standbys(now)
        if self.core.stopping:
            return
        if self._victim is not None:
            if now - self._killed_t > self._give_up_s:
                self.results.setdefault(self._victim, []).append(None)
                self._apply(self.core.stop(now, f"{self._victim} not back within "
                                                f"{self._give_up_s:g} s"))
            return
        if not self._settled():
            self._quiet_since = None
            return
        if self._quiet_since is None:
            self._quiet_since = now
            return
        if now - self._quiet_since < SETTLE_S:
            return
        if not self.plan:
            self._apply(self.core.stop(now, "bench done"))
            return
        name = self.plan.pop(0)
        child = self._children.get(name)
        if child is None:
            return
        self._victim, self._killed_pid = name, child.proc.pid
        self._killed_t = time.monotonic()
        os.killpg(child.pgid, signal.SIGKILL)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run-dir", required=True)
    ap.add_argument("--services", default=",".join(ONBOARD))
    ap.add_argument("--kills", type=int, default=3)
    ap.add_argument("--no-standby", action="store_true")
    ap.add_argument("--give-up-s", type=float, default=60.0)
    ap.add_argument("--only-listed", action="store_true",
                    help="run only the listed services (and what they depend on)")
    ns = ap.parse_args(argv)
    services = [s for s in ns.services.split(",") if s]
    hub, bind, remote = free_port(), free_port(), free_port()
    overrides: dict[str, Any] = {
        **{f"services.{s}.enabled": False for s in SIM},
        "services.camera_recorder.enabled": True,
        "services.camera_recorder.restart": {"policy": "on-failure", "max_restarts": 50,
                                             "window_s": 60.0, "backoff_initial_s": 0.1},
        "supervisor.startup_deadline_s": 120.0,
        "supervisor.standby": not ns.no_standby,
        "bus.hub": f"tcp/127.0.0.1:{hub}", "bus.vehicle": f"restart{hub}",
        "services.mavlink_bridge.params.udp_bind_host": "127.0.0.1",
        "services.mavlink_bridge.params.udp_bind_port": bind,
        "services.mavlink_bridge.params.udp_remote_port": remote,
    }
    for s in ONBOARD:  # the bench kills each service several times within a minute
        if s != "camera_recorder":
            overrides[f"services.{s}.restart.max_restarts"] = 50
    if ns.only_listed:
        full = load_profile(PROFILE, overrides)
        keep, todo = set(), list(services)
        while todo:
            s = todo.pop()
            if s not in keep:
                keep.add(s)
                todo += full.service(s).depends_on
        overrides.update({f"services.{s}.enabled": False for s in full.services
                          if s not in keep})
    profile = load_profile(PROFILE, overrides)
    plan = [s for _ in range(ns.kills) for s in services]
    bench = RestartBench(profile, run_dir=ns.run_dir, show_status=False,
                         out=open(os.devnull, "w"), plan=plan,  # noqa: SIM115
                         give_up_s=ns.give_up_s)
    bench.run()
    out: dict[str, Any] = {"standby": not ns.no_standby, "services": {}}
    ok = True
    for s in services:
        times = bench.results.get(s, [])
        good = [t for t in times if t is not None]
        ok = ok and len(good) == ns.kills
        out["services"][s] = {"ready_s": times,
                              "median_s": statistics.median(good) if good else None,
                              "max_s": max(good) if good else None}
    Path(ns.run_dir, "restart.json").write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
