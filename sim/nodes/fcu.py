"""``sim.fcu``: the Pixhawk-side SITL flight controller as its own process.

For every ``SimTruth(t, step)`` from the physics it builds the flight controller's sensors
(its IMU with the ``errors`` of an ICM-42688-P and its own attitude estimate from it,
:mod:`sim.fcu.ahrs`, never the true attitude; baro height from ``z``), runs
:class:`~sim.fcu.mavlink_server.FcuCore` + :class:`~sim.fcu.control.FlightController` at ``t``
and publishes ``MotorCommand(t, step)``. A repeated truth (the physics resends a tick while it
waits) is answered with the same command, never recomputed, so lockstep runs stay
deterministic. The MAVLink endpoint (:class:`~sim.fcu.mavlink_server.MavlinkUdpShell`, PX4 SITL
ports: offboard API sending to ``api_remote_port`` = 14540, NUC bridge on ``nuc_bind_port``) is
polled at each tick with the **sim** time, so an unmodified MAVSDK client flies the simulated
drone through the bus-coupled sim.

``auto_takeoff_alt_m > 0`` arms and takes off (AUTO.TAKEOFF) by itself at
``auto_takeoff_at_s`` of sim time: a hover without any client, for demos and tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from domain.vehicle import VehicleSpec
from messages.sim import MotorCommand, SimTruth
from messages.topics import SIM_MOTORS, SIM_TRUTH
from services.runtime.instance import Port
from services.runtime.service import Service
from sim.fcu.ahrs import AhrsParams, FcuAttitude, FcuImuErrors, FcuImuModel
from sim.fcu.control import ControlParams, FlightController
from sim.fcu.gnss import GnssParams, GnssReceiver, OpenSky, PortalSky
from sim.fcu.mavlink_server import (
    FcuConfig,
    FcuCore,
    FcuSensors,
    MavlinkUdpShell,
    Outgoing,
    px4_sitl_links,
)


@dataclass(frozen=True)
class FcuNodeConfig:
    local_position_source: str = "nuc"
    """``"nuc"``: VISION_POSITION_ESTIMATE / ODOMETRY from the NUC link (as on the drone);
    ``"truth"``: the simulator's truth."""
    takeoff_alt_m: float = 2.5
    disarm_preflight_s: float = 10.0
    auto_takeoff_alt_m: float = 0.0
    """> 0: arm and take off to this height by itself (no client needed)."""
    auto_takeoff_at_s: float = 0.2
    network: bool = True
    host: str = "127.0.0.1"
    # Port: instance N of the profile adds N ([deploy] instance, services.runtime.instance)
    api_remote_port: Port = 14540
    api_bind_port: Port = 14580
    """0: any free port."""
    nuc_bind_port: Port = 14280
    nuc_remote_port: Port = 14030
    """0: wait for the NUC to talk first."""
    tick_hz: float = 250.0
    """Control period of the first tick (later ones use the truth's time step)."""
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    """The profile's ``[vehicle]``: the flight controller's model of the ``airframe`` (hover
    thrust, allocation) is the airframe that flies."""
    gnss: bool = False
    """A GNSS receiver on the airframe (:mod:`sim.fcu.gnss`): a fix where the sky is visible,
    fused by the FCU beside the NUC's vision (global position, home, EKF origin)."""
    gnss_portal_x_m: float | None = None
    """With ``gnss``: the tunnel portal is the plane ``x`` = this [m, world], the bore along
    +x: no fix beyond it. None: open sky everywhere."""
    errors: FcuImuErrors = field(default_factory=FcuImuErrors)
    """The FCU's IMU errors (:class:`sim.fcu.ahrs.FcuImuErrors`, ICM-42688-P figures), on by
    default: the FCU flies on, and reports over MAVLink, its own attitude estimate
    (:class:`sim.fcu.ahrs.Ahrs`), whose yaw drifts. ``enabled = false`` (``--ideal``): a
    perfect IMU, and the true attitude is reported."""
    ahrs: AhrsParams = field(default_factory=AhrsParams)
    """Gains of the FCU's attitude estimator."""

    def __post_init__(self) -> None:
        if self.local_position_source not in ("nuc", "truth"):
            raise ValueError("local_position_source must be 'nuc' or 'truth'")


def _command(command: int, *params: float) -> mavlink.MAVLink_message:
    """A COMMAND_LONG as if received from a ground station (sysid 255)."""
    p = list(params) + [math.nan] * (7 - len(params))
    msg = mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)
    buf = msg.pack(mavlink.MAVLink(None, srcSystem=255, srcComponent=190))
    return mavlink.MAVLink(None).parse_buffer(buf)[0]


class FcuLoop:
    """Bus-free: SimTruth in, MotorCommand (+ MAVLink to send) out, on sim time."""

    def __init__(self, cfg: FcuNodeConfig) -> None:
        self.cfg = cfg
        fcu = FcuConfig(local_position_source=cfg.local_position_source,
                        takeoff_alt_m=cfg.auto_takeoff_alt_m if cfg.auto_takeoff_alt_m > 0
                        else cfg.takeoff_alt_m,
                        disarm_preflight_s=cfg.disarm_preflight_s,
                        control=ControlParams(airframe=cfg.vehicle.airframe))
        self.core = FcuCore(fcu, 0)
        self.controller = FlightController(fcu.control)
        self.gnss: GnssReceiver | None = None
        if cfg.gnss:
            sky = OpenSky() if cfg.gnss_portal_x_m is None else PortalSky(cfg.gnss_portal_x_m)
            self.gnss = GnssReceiver(GnssParams(sky=sky))
        self._z0: float | None = None
        self._last_t: int | None = None
        self._thrust: float | None = None
        self._was_armed = False
        self._auto_done = cfg.auto_takeoff_alt_m <= 0
        self.imu = FcuImuModel(cfg.errors, cfg.ahrs, cfg.tick_hz)
        self.attitude: FcuAttitude | None = None
        """The FCU's IMU sample and attitude estimate of the last tick."""
        self._motors = np.zeros(4)

    def handle(self, msg: mavlink.MAVLink_message, link: str, t_ns: int) -> list[Outgoing]:
        return self.core.handle(msg, link, t_ns)

    def tick(self, truth: SimTruth) -> tuple[MotorCommand, list[Outgoing]]:
        t = truth.t_ns
        out: list[Outgoing] = []
        if self._z0 is None:
            self._z0 = truth.pos_w_m[2]
        if not self._auto_done and t * 1e-9 >= self.cfg.auto_takeoff_at_s:
            self._auto_done = True
            out += self.core.handle(_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), "api", t)
            out += self.core.handle(_command(mavlink.MAV_CMD_NAV_TAKEOFF), "api", t)
        pos = np.array(truth.pos_w_m)
        dt = 1.0 / self.cfg.tick_hz if self._last_t is None or t <= self._last_t \
            else (t - self._last_t) * 1e-9
        # The FCU's IMU and attitude estimator (the truth only drives the sensor model): what
        # the loops fly on and what MAVLink reports. Vibration scales with the motors' command.
        hover = max(self.core.cfg.control.hover_thrust_norm, 1e-3)
        att = self.imu.sample(t, np.array(truth.q_wb), np.array(truth.omega_b_radps),
                              np.array(truth.specific_force_b_mps2),
                              float(np.mean(self._motors)) / hover)
        self.attitude = att
        sensors = FcuSensors(
            q_wb=att.q_wb, omega_b=att.omega_b,
            specific_force_b=att.specific_force_b, truth_pos_w=pos,
            truth_vel_w=np.array(truth.vel_w_mps), baro_alt_m=float(pos[2] - self._z0),
            gnss=None if self.gnss is None else self.gnss.sample(t, pos,
                                                                 np.array(truth.vel_w_mps)))
        out += self.core.update(t, sensors, self._thrust)
        # dead-reckoned too (a failsafe flying on it; see sim.fcu.sitl's tick)
        self.imu.observe_velocity(t, self.core.estimator.vel_w
                                  if self.core.position_usable(t) else None,
                                  on_ground=self.core.landed)
        if self.controller.p is not self.core.cfg.control:  # a PARAM_SET changed a gain/limit
            self.controller.set_params(self.core.cfg.control)
        if self.core.armed and not self._was_armed:
            self.controller.reset()
        self._was_armed = self.core.armed
        self._last_t = t
        ctl = self.controller.update(self.core.setpoint(), self.core.estimate(), dt,
                                     landed=self.core.landed)
        self._thrust = ctl.thrust_norm
        motors = np.asarray(ctl.motor_cmds, dtype=float)
        armed = bool(self.core.armed) and not bool(np.all(np.isnan(motors)))
        motors = np.clip(np.nan_to_num(motors, nan=0.0), 0.0, 1.0)
        self._motors = motors if armed else np.zeros(4)
        cmd = MotorCommand(t_ns=t, step=truth.step, armed=armed,
                           motors_norm=tuple(float(m) for m in motors))
        return cmd, out


class FcuNode(Service[FcuNodeConfig]):
    """The SITL flight controller process (see module doc)."""

    Config = FcuNodeConfig
    inputs = {"truth": SIM_TRUTH}
    outputs = {"motors": SIM_MOTORS}

    def setup(self) -> None:
        cfg = self.config
        self.loop = FcuLoop(cfg)
        self.shell: MavlinkUdpShell | None = None
        if cfg.network:
            self.shell = MavlinkUdpShell(self.loop.core, px4_sitl_links(
                cfg.api_remote_port, cfg.api_bind_port, cfg.nuc_bind_port,
                cfg.nuc_remote_port or None, cfg.host))
            self.log.info(f"MAVLink: api link port {self.shell.port('api')} -> "
                          f"{cfg.api_remote_port}, NUC link port {self.shell.port('nuc')}")
        self._pub = self.publisher("motors")
        self._last: MotorCommand | None = None
        self.subscribe("truth", self._on_truth, depth=10000)

    def teardown(self) -> None:
        if self.shell is not None:
            self.shell.close()

    def port(self, link: str) -> int:
        if self.shell is None:
            raise RuntimeError("network is off")
        return self.shell.port(link)

    def _on_truth(self, truth: SimTruth) -> None:
        last = self._last
        if last is not None and truth.step <= last.step:
            if truth.step == last.step:
                self.counters["repeated_ticks"] += 1
                self._pub.publish(last)
            else:
                self.counters["stale_ticks"] += 1
            return
        if self.shell is not None:
            self.shell.poll(truth.t_ns)
        cmd, out = self.loop.tick(truth)
        if self.shell is not None:
            self.shell.send(out)
        self._last = cmd
        self._pub.publish(cmd)
        self.counters["ticks"] += 1
