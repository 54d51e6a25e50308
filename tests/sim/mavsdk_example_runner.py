"""Run MAVSDK-Python's example scripts (tests/sim/mavsdk_examples/) against a real-time SITL.

Each script runs unmodified in its own process (``run_example.py`` binds the ``mavsdk`` import
name to ``mavsdk_grpc`` there), talks to the SITL through its own ``mavsdk_server`` on the ports
the scripts hard-code (MAVLink ``udpin://0.0.0.0:14540``, gRPC 50051), and is bounded in time.
Those ports are fixed, so runs on this machine take an exclusive file lock first.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sim import airframe as af
from sim.fcu.control import ControlParams
from sim.fcu.gnss import GnssParams
from sim.fcu.mavlink_server import FcuConfig, Px4Mode
from sim.fcu.sitl import Sitl, SitlConfig

EXAMPLES = Path(__file__).resolve().parent / "mavsdk_examples"
REPO = Path(__file__).resolve().parents[2]
API_PORT = 14540
"""The MAVLink port every example listens on (``udpin://0.0.0.0:14540``)."""
LOCK_PATH = Path(tempfile.gettempdir()) / "adit-mavsdk-examples.lock"
NICE_BOOST = -5
"""Priority raise (niceness) of the SITL thread and of the script's process group. The
scripts time their manoeuvres with wall-clock sleeps, so the SITL must keep real time; on a
busy shared machine the scheduler keeps a normal-priority thread waiting for seconds. Both use
little CPU (the SITL ~15 % of a core), so the raise costs the other work on the machine little.
Without the privilege to raise it, they run at normal priority."""


def _raise_priority(tid: int = 0) -> None:
    """Raise the niceness of thread/process ``tid`` (0: the caller) by NICE_BOOST, if allowed."""
    with contextlib.suppress(PermissionError, OSError):
        tid = tid or threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + NICE_BOOST)

X500_CLASS = af.AirframeParams(
    mass_kg=2.0,
    arm_m=0.25,
    inertia_kgm2=(0.022, 0.022, 0.040),
    k_thrust=9.4e-8,
    rpm_min=950.0,
    rpm_max=9550.0,
)
"""An airframe like PX4's default SITL quad (x500: 2 kg, ~8.6 N per motor): hover at ~0.57 of
full thrust. offboard_attitude flies open-loop thrust values written for it ("hover at 60 %");
on the T650 (hover ~0.34) the same numbers climb at 1 g and leave any hall."""


@dataclass
class Sample:
    """What the SITL did, sampled on its control ticks (truth and the FCU's state)."""

    t_s: float
    pos_w: np.ndarray
    rpy: np.ndarray
    est_w: np.ndarray | None
    mode: Px4Mode
    armed: bool
    landed: bool


@dataclass
class Flight:
    samples: list[Sample] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def snapshot(self) -> list[Sample]:
        with self.lock:
            return list(self.samples)


def make_sitl(airframe: af.AirframeParams | None = None, gnss_seed: int = 7) -> Sitl:
    """A real-time SITL on the open apron (flat ground, sky visible: GNSS) sending to 14540."""
    frame = airframe or af.AirframeParams()
    cfg = SitlConfig(
        airframe=frame,
        # physics at the control rate: the real-time SITL then keeps up on a shared 2-core
        # machine (sim time must follow the scripts' wall-clock sleeps)
        physics_hz=250.0,
        fcu=FcuConfig(control=ControlParams(airframe=frame)),
        api_remote_port=API_PORT,
        api_bind_port=0,
        nuc_bind_port=0,
        nuc_remote_port=None,
        gnss=GnssParams(seed=gnss_seed),
        # the FCU's IMU errors on (the default): the scripts fly on its own attitude estimate
    )
    return Sitl(cfg)


def record(sitl: Sitl, every: int = 10) -> Flight:
    """Sample the flight every ``every`` control ticks (in the SITL thread)."""
    flight = Flight()
    n = [0]

    def hook(s: Sitl) -> None:
        n[0] += 1
        if n[0] == 1:
            _raise_priority()  # the SITL's own thread (Linux: per-thread niceness)
        if n[0] % every:
            return
        st = s.physics.state
        core = s.core
        est = core.estimator.pos_w.copy() if core.local_position_valid() else None
        smp = Sample(s.t_s, st.pos_w.copy(), np.array(af.quat_to_euler(st.q_wb)), est,
                     core.mode, core.armed, core.landed)
        with flight.lock:
            flight.samples.append(smp)

    sitl.on_control = hook
    return flight


@contextlib.contextmanager
def exclusive_ports(timeout_s: float = 600.0) -> Iterator[None]:
    """Hold the machine-wide lock on the examples' fixed ports."""
    with open(LOCK_PATH, "w") as f:
        t_end = time.monotonic() + timeout_s
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > t_end:
                    raise TimeoutError(f"{LOCK_PATH} held for {timeout_s} s") from None
                time.sleep(0.2)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@dataclass
class ExampleRun:
    name: str
    returncode: int | None
    """None: stopped by the test (a script that runs until interrupted)."""
    output: str
    wall_s: float
    timed_out: bool


class ExampleProcess:
    """One example script in its own process group (with its mavsdk_server)."""

    def __init__(self, name: str) -> None:
        self.name = name
        script = EXAMPLES / f"{name}.py"
        env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.sim.mavsdk_examples.run_example", str(script)],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True, preexec_fn=_raise_priority)
        self._lines: list[str] = []
        self._cv = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cv:
                self._lines.append(line.rstrip("\n"))
                self._cv.notify_all()
        with self._cv:
            self._cv.notify_all()

    @property
    def output(self) -> str:
        with self._cv:
            return "\n".join(self._lines)

    def wait_for(self, pred: Callable[[list[str]], bool], timeout_s: float) -> bool:
        """Wait until ``pred(lines so far)`` holds (False on timeout or exit without it)."""
        t_end = time.monotonic() + timeout_s
        with self._cv:
            while not pred(self._lines):
                left = t_end - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    return pred(self._lines)
                self._cv.wait(min(left, 0.2))
            return True

    def finish(self, timeout_s: float, stop: bool = False) -> ExampleRun:
        """Wait for the script to exit within ``timeout_s`` (or interrupt it now, ``stop``),
        then end whatever is left of its process group (its mavsdk_server)."""
        timed_out = False
        rc: int | None = None
        if stop:
            self._signal(signal.SIGINT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(5.0)
        else:
            try:
                rc = self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                timed_out = True
        wall = time.monotonic() - self.t0
        self._signal(signal.SIGKILL)
        self.proc.wait(5.0)
        self._reader.join(5.0)
        return ExampleRun(self.name, rc, self.output, wall, timed_out)

    def _signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, sig)


def run_example(name: str, timeout_s: float) -> ExampleRun:
    """Run a script that ends by itself, bounded by ``timeout_s``."""
    return ExampleProcess(name).finish(timeout_s)


class Gcs:
    """A second client on the SITL's NUC link sending COMMAND_LONGs (drives the telemetry
    examples through arming, takeoff and landing while they watch)."""

    def __init__(self, sitl: Sitl) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.dest = ("127.0.0.1", sitl.port("nuc"))
        self.mav = mav.MAVLink(None, srcSystem=255, srcComponent=190)

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [math.nan] * (7 - len(params))
        msg = mav.MAVLink_command_long_message(1, 1, command, 0, *p)
        self.sock.sendto(msg.pack(self.mav), self.dest)
        self.mav.seq = (self.mav.seq + 1) % 256

    def close(self) -> None:
        self.sock.close()
