"""Foxglove bridge latency WHILE THE MISSION FLIES (issue 15's goal; ``make bench`` runs it).

``flock /tmp/adit/heavy.lock .venv/bin/pytest tests/bench/test_bench_foxglove_flight.py -s``

``adit mission`` (deploy/mission.toml: the twelve processes of sim + NUC stack + recorder, on
its own hub, vehicle name and MAVLink ports) flies the highway with the profile's own bridge
service on (``services.foxglove.enabled = true``: the kind ``foxglove_bridge``, what ``adit
view`` runs from outside the stack). The bench process is the viewer: a WebSocket client
(:class:`tests.harness.foxglove_ws.FoxgloveClient`) subscribed to the LiDAR channel and to
every other channel advertised by then (what Foxglove with the shipped layout does).

Latency of a scan = its arrival at the WebSocket client - its arrival at a second, plain bus
subscriber in the bench process (the bus put time as another subscriber sees it, ~0.1-1 ms
after the LiDAR node's put; the scan's ``t_ns`` is sim time, not wall time, so it cannot be the
reference). Both stamps are ``time.time_ns()`` in this process, matched by the scan's ``t_ns``.
Also printed: the bridge's own share (WebSocket arrival - the log time the bridge stamps when
the sample reaches it), the scans bridged of those put, and the rate received (wall clock).

The mode: ``ADIT_BENCH_FOX_MODE`` (``lockstep``, the default, or ``realtime``), the flight
``ADIT_BENCH_FOX_LENGTH`` [m] (default 25), the LiDAR ``ADIT_BENCH_FOX_LIDAR`` (``64x512``,
the mission profile's, or ``128x1024``: the OS0-128's 131k points, 2 MB a scan). Lockstep runs
the physics at what the loaded machine manages (~0.3x real time on 2 cores), so the scans reach
the bridge at ~3 Hz of wall time, not 10; ``realtime`` paces the sim to the wall clock (10 Hz
of scans) if the machine holds it, which is reported (the rate received).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

from messages.stamps import timestamp_to_ns
from messages.topics import LIDAR_SCAN
from services.runtime.bus import Bus, BusConfig, BusError, BusMode, HubRole, RawSample
from tests.harness.foxglove_ws import FoxgloveClient, Received
from tests.harness.net import free_port, isolated_mission_stack

ROOT = Path(__file__).resolve().parents[2]
BUDGET_P99_S = 0.100
MODE = os.environ.get("ADIT_BENCH_FOX_MODE", "lockstep")
LENGTH_M = float(os.environ.get("ADIT_BENCH_FOX_LENGTH", "25"))
LIDAR = os.environ.get("ADIT_BENCH_FOX_LIDAR", "64x512")
TIMEOUT_S = 540.0


def _ts_ns(payload: bytes) -> int:
    return timestamp_to_ns(PointCloud.FromString(payload).timestamp)


def _connect(port: int, deadline: float, on_message) -> FoxgloveClient:  # type: ignore[no-untyped-def]
    """The bridge comes up when the supervisor starts its service: retry until then."""
    while True:
        try:
            return FoxgloveClient(port, on_message=on_message)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def test_bench_lidar_scan_latency_to_a_websocket_client_while_the_mission_flies(
        tmp_path: Path) -> None:
    stack = isolated_mission_stack("fox")
    hub, vehicle, ws = stack.hub, stack.vehicle, free_port()
    channels, columns = (int(v) for v in LIDAR.split("x"))
    sets = [*stack.sets,
            "services.foxglove.enabled=true", f"services.foxglove.params.port={ws}",
            f"services.lidar.params.channels={channels}",
            f"services.lidar.params.columns={columns}"]
    cmd = [sys.executable, "-m", "services.tools.cli", "mission", "--world", "highway",
           "--length", f"{LENGTH_M:g}", "--mode", MODE, "--run-dir", str(tmp_path / "run"),
           "--no-status", "--timeout", str(TIMEOUT_S - 60)]
    for s in sets:
        cmd += ["--set", s]
    load_before = os.getloadavg()
    t0 = time.monotonic()
    log = (tmp_path / "mission.log").open("w")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)

    on_bus: dict[int, int] = {}
    at_ws: dict[int, tuple[int, int]] = {}  # t_ns -> (client arrival, the bridge's log time)
    lock = threading.Lock()
    scans_key = f"adit/{vehicle}/{LIDAR_SCAN.name}"

    def on_sample(s: RawSample) -> None:
        now = time.time_ns()
        with lock:
            on_bus[_ts_ns(s.payload)] = now

    def on_message(m: Received) -> None:
        if m.topic == scans_key:
            with lock:
                at_ws[_ts_ns(m.payload)] = (m.recv_ns, m.log_time_ns)

    bus = None
    client = None
    try:
        deadline = time.monotonic() + 180.0
        while bus is None:  # the supervisor hosts the hub
            try:
                bus = Bus(BusConfig(mode=BusMode.PEER, vehicle=vehicle,
                                    hub=f"tcp/127.0.0.1:{hub}", hub_role=HubRole.CONNECT))
            except BusError:  # not up yet
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.5)
        bus.subscribe_raw(scans_key, on_sample)
        client = _connect(ws, deadline, on_message)
        topics = client.wait_topics(scans_key, timeout_s=180.0)
        client.subscribe(*topics)  # the LiDAR and everything else advertised by now
        rc = proc.wait(timeout=TIMEOUT_S)
        time.sleep(1.0)  # the last frames in flight
    finally:
        if proc.poll() is None:
            proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(20)
        if client is not None:
            client.close()
        if bus is not None:
            bus.close()
        log.close()
    wall = time.monotonic() - t0
    load_after = os.getloadavg()
    with lock:
        both = sorted(t for t in at_ws if t in on_bus)
        lat = np.asarray([(at_ws[t][0] - on_bus[t]) / 1e6 for t in both])
        own = np.asarray([(at_ws[t][0] - at_ws[t][1]) / 1e6 for t in both])
        arrivals = np.asarray(sorted(at_ws[t][0] for t in both)) / 1e9
        n_bus = len(on_bus)
    assert len(both) >= 20, (f"only {len(both)} scans reached both the bus subscriber and the "
                             f"WebSocket client (mission rc {rc}); see {tmp_path}/mission.log")
    rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
    sim_rate = (len(both) - 1) / ((both[-1] - both[0]) / 1e9)
    p50, p99, worst = np.median(lat), np.percentile(lat, 99), lat.max()
    print(f"\nFoxglove bridge in flight ({MODE}, highway {LENGTH_M:g} m, LiDAR {LIDAR}, mission "
          f"rc {rc}, {wall:.0f} s wall; load average {load_before[0]:.2f} before, "
          f"{load_after[0]:.2f} after, {os.cpu_count()} CPUs): {len(both)} of {n_bus} scans "
          f"put reached the client at {rate:.2f} Hz wall ({sim_rate:.2f} Hz sim); "
          f"bus -> WebSocket client p50 {p50:.1f} ms, p99 {p99:.1f} ms, max {worst:.1f} ms; "
          f"the bridge's own share p50 {np.median(own):.1f} ms, p99 "
          f"{np.percentile(own, 99):.1f} ms")
    assert rc == 0, f"the mission failed (rc {rc}); see {tmp_path}/mission.log"
    assert p99 <= BUDGET_P99_S * 1e3, f"p99 {p99:.1f} ms over the {BUDGET_P99_S * 1e3:.0f} ms goal"
