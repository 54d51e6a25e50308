"""Software-in-the-loop: airframe + flight-controller loops + MAVLink endpoint in one process.

:class:`Sitl` advances a :class:`Physics` (here :class:`FlatGroundPhysics`: the
:mod:`sim.airframe` integrator over a flat floor; a PyBullet tunnel can replace it later) at
``physics_hz`` and runs the flight controller (:class:`~sim.fcu.mavlink_server.FcuCore` +
:class:`~sim.fcu.control.FlightController`) every ``physics_hz / control_hz`` steps, all on sim
time. Two ways to drive it:

* lockstep: :meth:`Sitl.step` / :meth:`Sitl.run_for` advance a number of physics steps as fast
  as the CPU allows (deterministic when fed through :meth:`Sitl.handle` instead of sockets);
* real time: :meth:`Sitl.run_realtime` or :meth:`Sitl.start` (background thread) pace sim time
  against the monotonic wall clock, for clients such as MAVSDK that run on wall time.

The flight controller flies on its own attitude estimate (:mod:`sim.fcu.ahrs`: its IMU with
the ``imu_errors`` of an ICM-42688-P, a Mahony filter; no magnetometer, so its yaw drifts) and
reports that over MAVLink; ``imu_errors.enabled = False`` gives it the true attitude.

``gnss`` puts a simulated receiver (:mod:`sim.fcu.gnss`) on the airframe: a fix from the true
position where the sky is visible, none where it is not (inside a tunnel).

With ``network=True`` a :class:`~sim.fcu.mavlink_server.MavlinkUdpShell` serves the PX4 SITL
ports (offboard API: sends to ``api_remote_port`` = 14540; NUC bridge: binds ``nuc_bind_port``).
The true state is :meth:`Sitl.true_state` (thread-safe copy) and optionally a trajectory record.

Run ``python -m sim.fcu.sitl`` for a real-time SITL on the default PX4 ports.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim import airframe as af
from sim.fcu.ahrs import AhrsParams, FcuAttitude, FcuImuErrors, FcuImuModel
from sim.fcu.control import ControlOutput, FlightController
from sim.fcu.gnss import GnssParams, GnssReceiver
from sim.fcu.mavlink_server import (
    FcuConfig,
    FcuCore,
    FcuSensors,
    MavlinkUdpShell,
    Outgoing,
    px4_sitl_links,
)


class Physics(Protocol):
    """What the SITL needs from a physics back-end (world frame, SI units)."""

    @property
    def state(self) -> af.State:
        """Current true state (the back-end's own object; copy before sharing)."""
        ...

    def step(self, motor_cmds: np.ndarray, dt: float) -> af.State:
        """Advance by ``dt`` [s] under normalised motor commands (NaN = stopped)."""
        ...


class FlatGroundPhysics:
    """:func:`sim.airframe.step` above an infinite flat floor at ``ground_z`` [m].

    Contact is inelastic and sticky: when the centre of mass would go below the floor it is put
    back on it, downward speed is removed, the airframe is levelled (yaw kept) and horizontal and
    angular motion stop. It lifts off as soon as thrust beats weight. ``touching`` tells whether
    the last step ended in contact.
    """

    def __init__(
        self,
        params: af.AirframeParams,
        state: af.State,
        ground_z: float = 0.0,
        wind_w: np.ndarray | None = None,
    ) -> None:
        self.params = params
        self._state = state
        self.ground_z = ground_z
        self.wind_w = np.zeros(3) if wind_w is None else np.asarray(wind_w, dtype=float)
        self.touching = state.pos_w[2] <= ground_z + 1e-9

    @property
    def state(self) -> af.State:
        return self._state

    def step(self, motor_cmds: np.ndarray, dt: float) -> af.State:
        prev = self._state
        new = af.step(self.params, prev, motor_cmds, dt, self.wind_w)
        self.touching = False
        if new.pos_w[2] <= self.ground_z:
            self.touching = True
            pos = new.pos_w.copy()
            pos[2] = self.ground_z
            pos[:2] = prev.pos_w[:2]
            vel = np.zeros(3)
            yaw = af.quat_to_euler(new.q_wb)[2]
            new = af.State(
                pos_w=pos,
                vel_w=vel,
                q_wb=af.quat_from_euler(0.0, 0.0, yaw),
                omega_b=np.zeros(3),
                rpm=new.rpm,
                acc_w=(vel - prev.vel_w) / dt,
            )
        self._state = new
        return new


@dataclass(frozen=True)
class SitlConfig:
    """Configuration of :class:`Sitl`."""

    airframe: af.AirframeParams = field(default_factory=af.AirframeParams)
    fcu: FcuConfig = field(default_factory=FcuConfig)
    physics_hz: float = 500.0
    control_hz: float = 250.0
    """Flight-controller rate [Hz]; must divide ``physics_hz``."""
    initial_pos_w: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_yaw: float = 0.0
    ground_z: float = 0.0
    wind_w: tuple[float, float, float] = (0.0, 0.0, 0.0)
    network: bool = True
    host: str = "127.0.0.1"
    api_remote_port: int = 14540
    """Where the offboard-API link sends until someone talks to it (MAVSDK udpin port)."""
    api_bind_port: int = 14580
    """Local port of the offboard-API link; 0 = any free port."""
    nuc_bind_port: int = 14280
    """Local port the NUC bridge talks to; 0 = any free port."""
    nuc_remote_port: int | None = 14030
    """Where the NUC link sends until the NUC talks to it (None: wait for the NUC)."""
    record_every: int = 0
    """Record (t, pos, vel) every N physics steps into :attr:`Sitl.trajectory`; 0 = off."""
    boot_t_ns: int = 0
    """Sim time at start [ns]."""
    gnss: GnssParams | None = None
    """A GNSS receiver on the airframe (None: none, as in a tunnel-only setup)."""
    imu_errors: FcuImuErrors = field(default_factory=FcuImuErrors)
    """The flight controller's IMU errors (on by default): it flies on, and reports, its own
    attitude estimate (:mod:`sim.fcu.ahrs`); ``enabled = False``: the true attitude."""
    ahrs: AhrsParams = field(default_factory=AhrsParams)


class Sitl:
    """Airframe + flight controller + MAVLink endpoint, on sim time (see module doc)."""

    def __init__(self, config: SitlConfig | None = None, physics: Physics | None = None) -> None:
        self.cfg = cfg = config or SitlConfig()
        ratio = cfg.physics_hz / cfg.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ValueError("control_hz must divide physics_hz")
        self.control_every = round(ratio)
        self.dt = 1.0 / cfg.physics_hz
        self.dt_ns = round(1e9 / cfg.physics_hz)
        self.t_ns = cfg.boot_t_ns
        init = af.State(
            pos_w=np.array(cfg.initial_pos_w, dtype=float),
            q_wb=af.quat_from_euler(0.0, 0.0, cfg.initial_yaw),
        )
        self.physics: Physics = physics or FlatGroundPhysics(
            cfg.airframe, init, cfg.ground_z, np.array(cfg.wind_w)
        )
        self.core = FcuCore(cfg.fcu, self.t_ns)
        self.controller = FlightController(cfg.fcu.control)
        self.gnss = None if cfg.gnss is None else GnssReceiver(cfg.gnss)
        self.imu = FcuImuModel(cfg.imu_errors, cfg.ahrs, cfg.control_hz)
        self.attitude: FcuAttitude | None = None
        """The flight controller's IMU sample and attitude estimate of the last control tick."""
        self.shell: MavlinkUdpShell | None = None
        if cfg.network:
            links = px4_sitl_links(
                cfg.api_remote_port,
                cfg.api_bind_port,
                cfg.nuc_bind_port,
                cfg.nuc_remote_port,
                cfg.host,
            )
            self.shell = MavlinkUdpShell(self.core, links)
        self.steps = 0
        self.motor_cmds = np.full(4, math.nan)
        self.last_control: ControlOutput | None = None
        self.trajectory: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.on_control: Callable[[Sitl], None] | None = None
        """Called after every control tick (in the SITL's thread)."""
        self._lock = threading.Lock()
        self._truth = self.physics.state.copy()
        self._was_armed = False
        self._imu_vel_w: np.ndarray | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.slipped_s = 0.0
        """Sim time lost against the wall clock in real-time runs (the CPU could not keep up)."""

    # ------------------------------------------------------------------ queries

    @property
    def t_s(self) -> float:
        """Sim time since boot [s]."""
        return (self.t_ns - self.cfg.boot_t_ns) * 1e-9

    def true_state(self) -> af.State:
        """Copy of the true state after the last step (safe from any thread)."""
        with self._lock:
            return self._truth.copy()

    def port(self, link: str) -> int:
        """Local UDP port of a link (``"api"`` or ``"nuc"``)."""
        if self.shell is None:
            raise RuntimeError("network is off")
        return self.shell.port(link)

    # ------------------------------------------------------------------ inputs

    def handle(self, msg: mavlink.MAVLink_message, link: str = "api") -> list[Outgoing]:
        """Feed one message to the core at the current sim time (lockstep tests)."""
        out = self.core.handle(msg, link, self.t_ns)
        if self.shell is not None:
            self.shell.send(out)
        return out

    # ------------------------------------------------------------------ stepping

    def _control_tick(self) -> list[Outgoing]:
        s = self.physics.state
        # IMU as delta-velocity over the control period (like a real IMU's integrated output),
        # so short events such as a touchdown are not missed between control ticks.
        period = self.control_every * self.dt
        acc_w = s.acc_w if self._imu_vel_w is None else (s.vel_w - self._imu_vel_w) / period
        self._imu_vel_w = s.vel_w.copy()
        f_b = af.quat_to_rotmat(s.q_wb).T @ (acc_w - af.G_W)
        motors = np.nan_to_num(np.asarray(self.motor_cmds, dtype=float), nan=0.0)
        hover = max(self.core.cfg.control.hover_thrust_norm, 1e-3)
        att = self.imu.sample(self.t_ns, s.q_wb, s.omega_b, f_b, float(np.mean(motors)) / hover)
        self.attitude = att
        sensors = FcuSensors(
            q_wb=att.q_wb,
            omega_b=att.omega_b,
            specific_force_b=att.specific_force_b,
            truth_pos_w=s.pos_w,
            truth_vel_w=s.vel_w,
            baro_alt_m=float(s.pos_w[2] - self.cfg.initial_pos_w[2]),
            gnss=None if self.gnss is None else self.gnss.sample(self.t_ns, s.pos_w, s.vel_w),
        )
        thrust = None if self.last_control is None else self.last_control.thrust_norm
        out = self.core.update(self.t_ns, sensors, thrust)
        # dead-reckoned too (a failsafe flying on it): that velocity is the AHRS's own specific
        # force integrated, so it aids nothing but keeps the accelerometer from being taken for
        # gravity while the failsafe brakes (the tilt ran 15 deg toward the apparent vertical)
        self.imu.observe_velocity(self.t_ns, self.core.estimator.vel_w
                                  if self.core.position_usable(self.t_ns) else None,
                                  on_ground=self.core.landed)
        if self.controller.p is not self.core.cfg.control:  # a PARAM_SET changed a gain/limit
            self.controller.set_params(self.core.cfg.control)
        if self.core.armed and not self._was_armed:
            self.controller.reset()
        self._was_armed = self.core.armed
        ctl = self.controller.update(
            self.core.setpoint(),
            self.core.estimate(),
            self.control_every * self.dt,
            landed=self.core.landed,
        )
        self.last_control = ctl
        self.motor_cmds = ctl.motor_cmds
        if self.on_control is not None:
            self.on_control(self)
        return out

    def step(self, n: int = 1) -> list[Outgoing]:
        """Advance ``n`` physics steps (lockstep). Polls the sockets at every control tick when
        the network is on. Returns what the core emitted (also sent, if networked)."""
        emitted: list[Outgoing] = []
        for _ in range(n):
            if self.steps % self.control_every == 0:
                if self.shell is not None:
                    self.shell.poll(self.t_ns)
                out = self._control_tick()
                if self.shell is not None:
                    self.shell.send(out)
                emitted.extend(out)
            state = self.physics.step(self.motor_cmds, self.dt)
            self.steps += 1
            self.t_ns += self.dt_ns
            with self._lock:
                self._truth = state.copy()
            if self.cfg.record_every and self.steps % self.cfg.record_every == 0:
                self.trajectory.append((self.t_s, state.pos_w.copy(), state.vel_w.copy()))
        return emitted

    def run_for(self, duration_s: float) -> list[Outgoing]:
        """Lockstep for ``duration_s`` of sim time."""
        return self.step(round(duration_s * self.cfg.physics_hz))

    def run_realtime(
        self,
        duration_s: float | None = None,
        stop: threading.Event | None = None,
        realtime_factor: float = 1.0,
        max_lag_s: float = 0.1,
    ) -> None:
        """Pace sim time to the monotonic clock until ``duration_s`` of sim time or ``stop``.

        Incoming MAVLink is handled as soon as it arrives (between physics steps). If the CPU
        cannot keep up by more than ``max_lag_s`` the sim slips (wall time is re-anchored)
        rather than bursting.
        """
        stop = stop or self._stop
        end_ns = None if duration_s is None else self.t_ns + round(duration_s * 1e9)
        wall0 = time.perf_counter()
        sim0 = self.t_ns
        while not stop.is_set() and (end_ns is None or self.t_ns < end_ns):
            now = time.perf_counter()
            target = sim0 + (now - wall0) * 1e9 * realtime_factor
            if target - self.t_ns > max_lag_s * 1e9:
                self.slipped_s += (target - self.t_ns) * 1e-9
                wall0 = now - (self.t_ns - sim0) / (1e9 * realtime_factor)
                target = self.t_ns
            while self.t_ns + self.dt_ns <= target:
                self.step(1)
            next_wall = wall0 + (self.t_ns + self.dt_ns - sim0) / (1e9 * realtime_factor)
            timeout = next_wall - time.perf_counter()
            if self.shell is not None:
                if timeout > 0 and self.shell.wait(timeout):
                    self.shell.poll(self.t_ns)
            elif timeout > 0:
                time.sleep(timeout)

    def start(self, realtime_factor: float = 1.0, max_lag_s: float = 0.1) -> None:
        """Run :meth:`run_realtime` in a daemon thread until :meth:`stop`. A larger
        ``max_lag_s`` lets the SITL catch up after the OS kept it off the CPU for a while
        (a loaded machine) instead of losing that time against the wall clock."""
        if self._thread is not None:
            raise RuntimeError("already running")
        self._stop.clear()
        self._thread = threading.Thread(
            target=self.run_realtime,
            kwargs={"stop": self._stop, "realtime_factor": realtime_factor,
                    "max_lag_s": max_lag_s},
            name="sitl",
            daemon=True,
        )
        self._thread.start()

    def stop(self) -> None:
        """Stop the background thread (if any)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def close(self) -> None:
        """Stop and close the sockets."""
        self.stop()
        if self.shell is not None:
            self.shell.close()
            self.shell = None

    def __enter__(self) -> Sitl:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> None:
    """Real-time SITL on PX4's ports (API link -> 127.0.0.1:14540, NUC bridge on 14280)."""
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--api-remote-port", type=int, default=14540)
    ap.add_argument("--api-bind-port", type=int, default=14580)
    ap.add_argument("--nuc-bind-port", type=int, default=14280)
    ap.add_argument(
        "--truth-position",
        action="store_true",
        help="use the simulator's truth as local position (no NUC estimate needed)",
    )
    ap.add_argument(
        "--gnss",
        action="store_true",
        help="a GNSS receiver under open sky (global position and home, as MAVSDK's examples "
        "and QGC expect; the local position then needs no NUC)",
    )
    args = ap.parse_args(argv)
    fcu = FcuConfig(local_position_source="truth" if args.truth_position else "nuc")
    cfg = SitlConfig(
        fcu=fcu,
        api_remote_port=args.api_remote_port,
        api_bind_port=args.api_bind_port,
        nuc_bind_port=args.nuc_bind_port,
        gnss=GnssParams() if args.gnss else None,
    )
    with Sitl(cfg) as sitl:
        print(
            f"SITL up: api link port {sitl.port('api')} -> {args.api_remote_port}, "
            f"NUC link port {sitl.port('nuc')}"
        )
        with contextlib.suppress(KeyboardInterrupt):
            sitl.run_realtime()


if __name__ == "__main__":
    main()
