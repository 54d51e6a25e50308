"""CPU budget of the whole stack per simulated second (issue 11: real time on 2 cores).

``flock /tmp/adit/heavy.lock .venv/bin/pytest tests/bench/test_bench_cpu_budget.py -s``

A real-time factor measured on a shared, loaded 2-core machine says as much about the other
users as about the stack. The CPU seconds each process spends per second of simulated time do
not: they are what the stack costs, whatever else runs. This bench flies ``adit mission``
(deploy/mission.toml, the highway, lockstep by default so the flight is the same whatever the
load) and samples every process of the stack (the supervisor and each service it spawned,
named by its ``adit service NAME`` command line) with psutil, together with the sim clock
(``sim/status`` on the bus). The table: CPU seconds (user + system, all threads) per simulated
second over the flight (from the first status after the stack is up to the last), per service
and in total. Real time at 1.0 on 2 cores needs the total well under 2.0 (the NUC's share
apart, the simulator's processes stand in for the world, not for the drone).

In lockstep the sim waits for the stack, so a service's cost per sim-second there is its cost
in real time too, except for work paced by the wall clock (idle polling loops, timers), which
lockstep's slower clock inflates per sim-second: the printed wall rate tells how slow it ran.

Options: ``ADIT_BENCH_CPU_MODE`` (``lockstep`` or ``realtime``), ``ADIT_BENCH_CPU_LENGTH`` [m]
(default 20), ``ADIT_BENCH_CPU_LIDAR`` (``64x512``, the mission profile's, or ``128x1024``),
``ADIT_BENCH_CPU_FOXGLOVE=1`` (the profile's Foxglove bridge on, no client),
``ADIT_BENCH_CPU_CAMERA=1`` (``adit mission --camera``).

Measured (2026-12-18, lockstep, highway 20 m, 64x512, the shared 2-core VM; CPU-s per sim-s):

================  ======  ======  =========================================================
process           before  after   (after: deskew per column, LiDAR rays per component, the
                                  sim sensors on the wall clock; FCU IMU errors on)
================  ======  ======  =========================================================
physics            0.439   0.413
fcu                0.303   0.324  its own attitude estimator on in the after-run
localisation       0.277   0.280
recorder           0.252   0.251
lidar              0.277   0.239
controller         0.195   0.225
mavlink_bridge     0.222   0.221
imu                0.250   0.211
navigator          0.194   0.164
mission            0.126   0.149
tracker            0.141   0.147
uwb                0.119   0.091
supervisor         0.070   0.069
total              2.867   2.784  of which Zenoh's native threads 0.60 (after)
================  ======  ======  =========================================================

No process dominates: the floor is per message. Each received sample costs ~0.1 ms of CPU
here (Zenoh's rx/net threads + the Python callback, decode, queue and executor; 0.13 ms for a
bare ``subscribe_raw`` of a 218-byte JSON SimTruth at 460 Hz, loaded machine), and the stack
receives ~5000 samples per sim-second (the 250 Hz clock, truth, motors and IMU fanned out to
the services and the recorder).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil

from messages.codec import decode
from messages.sim import SimStatus
from messages.topics import SIM_STATUS
from services.runtime.bus import Bus, BusConfig, BusError, BusMode, HubRole, RawSample
from tests.harness.net import free_port, isolated_mission_stack

ROOT = Path(__file__).resolve().parents[2]
MODE = os.environ.get("ADIT_BENCH_CPU_MODE", "lockstep")
LENGTH_M = float(os.environ.get("ADIT_BENCH_CPU_LENGTH", "20"))
LIDAR = os.environ.get("ADIT_BENCH_CPU_LIDAR", "64x512")
FOXGLOVE = os.environ.get("ADIT_BENCH_CPU_FOXGLOVE", "0") == "1"
CAMERA = os.environ.get("ADIT_BENCH_CPU_CAMERA", "0") == "1"
TIMEOUT_S = 470.0
POLL_S = 0.25


def _name(p: psutil.Process, root_pid: int) -> str:
    if p.pid == root_pid:
        return "supervisor"
    try:
        cmd = p.cmdline()
    except psutil.Error:
        return f"pid {p.pid}"
    if "service" in cmd and cmd.index("service") + 1 < len(cmd):
        return cmd[cmd.index("service") + 1]
    return " ".join(os.path.basename(c) for c in cmd[:3])[:18] if cmd else f"pid {p.pid}"


_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _native_cpu(pid: int, comm: str) -> dict[int, float]:
    """CPU [s] of each thread of ``pid`` not named ``comm``: threads started by native code
    (Zenoh's Rust runtime names its own); CPython leaves its threads with the process' name."""
    out: dict[int, float] = {}
    with contextlib.suppress(OSError):
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(OSError, ValueError, IndexError):
                stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
                name, rest = stat[stat.index("(") + 1:stat.rindex(")")], stat[stat.rindex(")") + 2:]
                if name != comm:
                    f = rest.split()
                    out[int(tid)] = (int(f[11]) + int(f[12])) * _TICK_S
    return out


def _cpu(p: psutil.Process) -> float | None:
    try:
        t = p.cpu_times()
    except psutil.Error:
        return None
    return t.user + t.system


def test_bench_cpu_seconds_per_simulated_second_of_each_service(tmp_path: Path) -> None:
    stack = isolated_mission_stack("cpu")
    hub, vehicle, ws = stack.hub, stack.vehicle, free_port()
    channels, columns = (int(v) for v in LIDAR.split("x"))
    sets = [*stack.sets,
            f"services.lidar.params.channels={channels}",
            f"services.lidar.params.columns={columns}"]
    if FOXGLOVE:
        sets += ["services.foxglove.enabled=true", f"services.foxglove.params.port={ws}"]
    cmd = [sys.executable, "-m", "services.tools.cli", "mission", "--world", "highway",
           "--length", f"{LENGTH_M:g}", "--mode", MODE, "--run-dir", str(tmp_path / "run"),
           "--no-status", "--timeout", str(TIMEOUT_S - 60)]
    if CAMERA:
        cmd.append("--camera")
    for s in sets:
        cmd += ["--set", s]
    load_before = os.getloadavg()
    log = (tmp_path / "mission.log").open("w")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    root = psutil.Process(proc.pid)

    lock = threading.Lock()
    sim_t: list[int] = []  # the latest sim status t_ns (a one-element box)

    def on_status(s: RawSample) -> None:
        with contextlib.suppress(Exception):
            t = decode(SimStatus, s.payload).t_ns
            with lock:
                sim_t[:] = [t]

    # per pid: (name, CPU at the first sample in the window, its sim time, latest CPU, sim time)
    first: dict[int, tuple[str, float, int]] = {}
    last: dict[int, tuple[float, int]] = {}
    procs: dict[int, psutil.Process] = {root.pid: root}
    comm: dict[int, str] = {}
    native_first: dict[tuple[int, int], float] = {}  # (pid, tid) -> CPU [s]
    native_last: dict[tuple[int, int], float] = {}
    wall0 = sim0 = wall1 = sim1 = None
    bus = None
    rc = None
    try:
        deadline = time.monotonic() + 180.0
        while bus is None:  # the supervisor hosts the hub
            try:
                bus = Bus(BusConfig(mode=BusMode.PEER, vehicle=vehicle,
                                    hub=f"tcp/127.0.0.1:{hub}", hub_role=HubRole.CONNECT))
            except BusError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.5)
        bus.subscribe_raw(f"adit/{vehicle}/{SIM_STATUS.name}", on_status)
        t_end = time.monotonic() + TIMEOUT_S
        while proc.poll() is None and time.monotonic() < t_end:
            time.sleep(POLL_S)
            with lock:
                now_sim = sim_t[0] if sim_t else None
            if now_sim is None:
                continue  # the sim's clock has not started: imports and start-up, not flight
            with contextlib.suppress(psutil.Error):
                for c in root.children(recursive=True):
                    procs.setdefault(c.pid, c)
            now = time.monotonic()
            for pid, p in procs.items():
                cpu = _cpu(p)
                if cpu is None:
                    continue
                if pid not in first:
                    first[pid] = (_name(p, root.pid), cpu, now_sim)
                    with contextlib.suppress(psutil.Error):
                        comm[pid] = p.name()[:15]
                last[pid] = (cpu, now_sim)
                for tid, t in _native_cpu(pid, comm.get(pid, "")).items():
                    native_first.setdefault((pid, tid), t)
                    native_last[(pid, tid)] = t
            if wall0 is None:
                wall0, sim0 = now, now_sim
            wall1, sim1 = now, now_sim
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(20)
        if bus is not None:
            bus.close()
        log.close()
    load_after = os.getloadavg()
    assert sim0 is not None and sim1 is not None and wall0 is not None and wall1 is not None
    sim_s = (sim1 - sim0) * 1e-9
    assert sim_s > 5.0, f"only {sim_s:.1f} s of sim time sampled; see {tmp_path}/mission.log"
    per: dict[str, float] = {}
    native: dict[str, float] = {}
    for pid, (name, cpu0, _) in first.items():
        per[name] = per.get(name, 0.0) + (last[pid][0] - cpu0)  # a restarted service adds up
        native[name] = native.get(name, 0.0) + sum(
            native_last[k] - t0 for k, t0 in native_first.items() if k[0] == pid)
    total = sum(per.values())
    print(f"\nCPU budget ({MODE}, highway {LENGTH_M:g} m, LiDAR {LIDAR}"
          f"{', Foxglove bridge' if FOXGLOVE else ''}{', camera' if CAMERA else ''}; mission "
          f"rc {rc}; {sim_s:.1f} s sim in {wall1 - wall0:.1f} s wall = "
          f"{sim_s / (wall1 - wall0):.2f}x; load average {load_before[0]:.2f} before, "
          f"{load_after[0]:.2f} after, {os.cpu_count()} CPUs)")
    print(f"  {'process':<18} {'CPU-s / sim-s':>13} {'share':>6} {'native threads':>15}")
    for name, cpu in sorted(per.items(), key=lambda kv: -kv[1]):
        print(f"  {name:<18} {cpu / sim_s:13.3f} {100 * cpu / total:5.1f}% "
              f"{native[name] / sim_s:15.3f}")
    print(f"  {'total':<18} {total / sim_s:13.3f} {'':6} {sum(native.values()) / sim_s:15.3f}")
    print("  (native threads: the CPU of threads not named as the process, Zenoh's runtime; "
          "the rest is the Python threads)")
    assert rc == 0, f"the mission failed (rc {rc}); see {tmp_path}/mission.log"
    assert len(per) >= 8, f"only {sorted(per)} sampled"
