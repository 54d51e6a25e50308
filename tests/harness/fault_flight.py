"""One short ``adit mission`` flight with an injected fault (the fault-injection suite's launcher).

``python -m tests.harness.fault_flight --run-dir DIR [--kill SERVICE] [--kill-at-m M]
[--length M] [--timeout S] [--hostile-waypoints S] [--link-drop-s S] [--no-standby]
[--camera] [--set KEY=VALUE ...]`` flies ``adit mission``'s stack (deploy/mission.toml, the
highway, lockstep) under the mission supervisor, with ``[supervisor] standby`` on (a warm
spare per restartable service) unless ``--no-standby``. The fault starts once the mission
status says NAVIGATE at ``--kill-at-m`` metres or more:

* ``--kill SERVICE``: the service's process group is SIGKILLed; the supervisor restarts it
  (its ``on-failure`` policy) and the time from the kill to the new process's liveliness token
  (ready: its setup done, its subscriptions declared) is measured. For the recorder, the
  recording's gap is measured too (``recording_gap_s``: the wall time between the last message
  the killed recorder's file kept and the first of its successor's file; ``recording_gap_sim_s``
  the same in sim time, from the recorded clock).
* ``--hostile-waypoints S``: a peer with no business on ``nav/waypoint`` (the supervisor's own
  bus session) publishes, at every mission status for S s of sim time, waypoints 1 km to the
  side, fresh-stamped; the geofences must reject them.
* ``--link-drop-s S``: the FCU <-> bridge MAVLink link runs through a UDP relay, which drops
  every datagram both ways for S s of sim time, then forwards again.
* ``--freeze SERVICE``: SIGSTOP the service's process group for good (the estimate gone, for
  ``localisation``; the supervisor's heartbeat watchdog is turned off so it stays frozen), and
  measure the landing that follows: ``landing_lateral_drift_m``, the largest sideways (y)
  displacement of the true position from where the vehicle was when it started to land.

Writes ``DIR/summary.json`` (as ``adit mission``) and ``DIR/fault.json``: ``killed`` (service),
``killed_pid``, ``killed_at_m`` (mission distance at the fault), ``killed_phase``,
``restart_to_ready_s`` (None: it never came back), ``restarts`` (the supervisor's count),
``phases`` (the mission phases seen, in order, with the distance at each), ``hostile_sent``,
``link_dropped`` (datagrams dropped) and ``recording_gap_s`` where they apply.
Exit status: 0 when the mission landed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

from messages.mission import MissionPhase
from messages.navigation import Waypoint
from messages.topics import WAYPOINT
from services.tools import mission_cli
from tests.harness.net import isolated_mission_stack


class LinkRelay:
    """A UDP relay between the SITL's NUC link and the bridge that can drop everything.

    The FCU sends to :attr:`fcu_side` (its ``nuc_remote_port``) and the bridge to
    :attr:`bridge_side` (its ``udp_remote_port``); each datagram goes on from the other socket,
    so each end sees the relay's port it was configured to talk to."""

    def __init__(self, fcu_port: int, bridge_port: int) -> None:
        self._a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # faces the FCU
        self._b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # faces the bridge
        self._a.bind(("127.0.0.1", 0))
        self._b.bind(("127.0.0.1", 0))
        self.fcu_side = self._a.getsockname()[1]
        self.bridge_side = self._b.getsockname()[1]
        self._to = {self._a: (self._b, ("127.0.0.1", bridge_port)),
                    self._b: (self._a, ("127.0.0.1", fcu_port))}
        self.dropping = False
        self.dropped = 0
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="link-relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            ready, _, _ = select.select([self._a, self._b], [], [], 0.1)
            for sock in ready:
                try:
                    data = sock.recv(65535)
                except OSError:
                    continue
                if self.dropping:
                    self.dropped += 1
                    continue
                out, addr = self._to[sock]
                with contextlib.suppress(OSError):
                    out.sendto(data, addr)

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=1.0)
        self._a.close()
        self._b.close()


def recording_gap(run: Path) -> tuple[float | None, float | None]:
    """(wall gap [s], sim gap [s]) between the first recording file that ends early and the
    next one: the data a recorder crash lost (None, None: fewer than two files)."""
    from messages import codec
    from messages.topics import CLOCK
    from services.runtime.recorder.reader import Recording

    clock = codec.codec_for(CLOCK.message_type)
    spans = []
    for f in sorted(run.glob("*.mcap"), key=lambda p: p.stat().st_mtime):
        first = last = None
        sim_first = sim_last = None
        with Recording(f) as rec:
            for m in rec.messages():
                first = m.log_time_ns if first is None else min(first, m.log_time_ns)
                last = m.log_time_ns if last is None else max(last, m.log_time_ns)
                if m.key.endswith("/" + CLOCK.name):
                    with contextlib.suppress(Exception):
                        t = clock.decode(m.payload).t_ns
                        sim_first = t if sim_first is None else min(sim_first, t)
                        sim_last = t if sim_last is None else max(sim_last, t)
        if first is not None:
            spans.append((first, last, sim_first, sim_last))
    spans.sort()
    if len(spans) < 2:
        return None, None
    (_, last, _, sim_last), (first, _, sim_first, _) = spans[0], spans[1]
    sim_gap = None if sim_last is None or sim_first is None else (sim_first - sim_last) / 1e9
    return (first - last) / 1e9, sim_gap


def landing_drift(run: Path) -> float | None:
    """The largest |y - y0| of the true position from the first LAND / EMERGENCY_LAND status
    on [m] (y0: the true y then); None without a landing."""
    from services.tools.evaluate import FlightData

    data = FlightData.from_recording(run, truth_stride=1)
    landing = (MissionPhase.LAND, MissionPhase.EMERGENCY_LAND)
    t0 = next((st.t_ns for st in data.status if st.phase in landing), None)
    if t0 is None or not data.truth_t:
        return None
    ys = [p[1] for t, p in zip(data.truth_t, data.truth_p, strict=True) if t >= t0]
    return round(max(abs(y - ys[0]) for y in ys), 3) if ys else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run-dir", required=True)
    ap.add_argument("--kill", default="")
    ap.add_argument("--kill-at-m", type=float, default=8.0)
    ap.add_argument("--length", type=float, default=25.0)
    ap.add_argument("--timeout", type=float, default=400.0)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--hostile-waypoints", type=float, default=0.0, metavar="S")
    ap.add_argument("--link-drop-s", type=float, default=0.0, metavar="S")
    ap.add_argument("--no-standby", action="store_true")
    ap.add_argument("--camera", action="store_true")
    ap.add_argument("--freeze", default="")
    ns = ap.parse_args(argv)

    # its own hub, vehicle name and MAVLink ports: another flight may be running on this host
    stack = isolated_mission_stack("fault")
    nuc_b, nuc_r = stack.nuc_bind_port, stack.nuc_remote_port
    isolated = list(stack.sets)
    relay = None
    if ns.link_drop_s > 0:
        relay = LinkRelay(nuc_b, nuc_r)
        isolated += [f"services.fcu.params.nuc_remote_port={relay.fcu_side}",
                     f"services.mavlink_bridge.params.udp_remote_port={relay.bridge_side}"]
    isolated.append(f"supervisor.standby={'false' if ns.no_standby else 'true'}")
    if ns.freeze:
        isolated.append("supervisor.heartbeat_timeout_s=0.0")
    ns.overrides = isolated + ns.overrides
    margs = argparse.Namespace(world="highway", length=ns.length, mode=None, centring=None,
                               timeout=ns.timeout, camera=ns.camera, ideal=False,
                               profile=str(mission_cli.DEFAULT_PROFILE), run_dir=ns.run_dir,
                               no_status=True, overrides=ns.overrides)
    base = mission_cli._supervisor_class()
    fault: dict[str, Any] = {"killed": ns.kill or None, "killed_pid": None, "killed_at_m": None,
                             "killed_phase": None, "restart_to_ready_s": None, "restarts": 0,
                             "phases": []}
    if ns.hostile_waypoints > 0:
        fault["hostile_sent"] = 0
    fault_t_ns: list[int] = []  # sim time the fault started

    class FaultSupervisor(base):  # type: ignore[misc, valid-type]
        killed_t: float | None = None
        _hostile: Any = None

        def _timed_faults(self, st: Any) -> None:
            if not fault_t_ns:
                if st.phase is MissionPhase.NAVIGATE and st.distance_m >= ns.kill_at_m:
                    fault_t_ns.append(st.t_ns)
                    fault.update(killed_at_m=st.distance_m, killed_phase=st.phase.value)
                else:
                    return
            age_s = (st.t_ns - fault_t_ns[0]) / 1e9
            if ns.freeze and "frozen_pid" not in fault:
                child = self._children.get(ns.freeze)
                if child is not None:
                    fault["frozen_pid"] = child.proc.pid
                    os.killpg(child.pgid, signal.SIGSTOP)
            if relay is not None:
                relay.dropping = age_s < ns.link_drop_s
                fault["link_dropped"] = relay.dropped
            if ns.hostile_waypoints > 0 and age_s < ns.hostile_waypoints and self.bus:
                if self._hostile is None:
                    self._hostile = self.bus.publisher(WAYPOINT.name, Waypoint)
                x = 2.0 + st.distance_m + 4.0  # ahead of the vehicle, 1 km to the side
                self._hostile.publish(Waypoint(t_ns=st.t_ns, seq=10**6 + fault["hostile_sent"],
                                               c_w_m=(x, 1000.0, 2.5), heading_rad=1.5,
                                               hold=False))
                fault["hostile_sent"] += 1

        def _handle(self, item: tuple[Any, ...]) -> None:
            super()._handle(item)
            if item[0] == "mission":
                st = item[1]
                if not fault["phases"] or fault["phases"][-1][0] != st.phase.value:
                    fault["phases"].append((st.phase.value, st.distance_m))
                self._timed_faults(st)
                if (ns.kill and self.killed_t is None and st.phase is MissionPhase.NAVIGATE
                        and st.distance_m >= ns.kill_at_m):
                    child = self._children.get(ns.kill)
                    if child is not None:
                        self.killed_t = time.monotonic()
                        fault.update(killed_pid=child.proc.pid, killed_at_m=st.distance_m,
                                     killed_phase=st.phase.value)
                        os.killpg(child.pgid, signal.SIGKILL)
            elif (item[0] == "alive" and item[1] == ns.kill and item[2]
                  and self.killed_t is not None and fault["restart_to_ready_s"] is None):
                child = self._children.get(ns.kill)
                if child is not None and child.proc.pid != fault["killed_pid"]:
                    fault["restart_to_ready_s"] = round(item[3] - self.killed_t, 3)

    # adit mission's own flow, with the fault-injecting supervisor
    orig = mission_cli._supervisor_class
    mission_cli._supervisor_class = lambda: FaultSupervisor  # type: ignore[assignment]
    try:
        rc = mission_cli.mission(margs)
    finally:
        mission_cli._supervisor_class = orig  # type: ignore[assignment]
        if relay is not None:
            relay.close()
    run = Path(ns.run_dir)
    status = run / "status.json"
    if ns.kill and status.is_file():
        try:
            row = json.loads(status.read_text())["services"].get(ns.kill) or {}
            fault["restarts"] = row.get("restarts", 0)
            fault["counters"] = row.get("counters")
        except (ValueError, KeyError, AttributeError):
            pass
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        fault["physics_counters"] = json.loads(status.read_text())["services"]["physics"][
            "counters"]
    if ns.freeze:
        with contextlib.suppress(Exception):
            fault["landing_lateral_drift_m"] = landing_drift(run)
    if ns.kill == "recorder":
        with contextlib.suppress(Exception):
            fault["recording_gap_s"], fault["recording_gap_sim_s"] = recording_gap(run)
    (run / "fault.json").write_text(json.dumps(fault, indent=2) + "\n")
    print(json.dumps(fault))
    return rc


if __name__ == "__main__":
    sys.exit(main())
