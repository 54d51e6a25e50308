"""The MAVLink bridge node against the SITL flight controller over real UDP loopback."""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from messages import codec as _codec
from messages.common import EstimateHealth, FlightMode, ServiceState
from messages.control import (
    AttitudeRateThrust,
    AttitudeState,
    CommandResult,
    VehicleCommand,
    VehicleCommandKind,
    VehicleStatus,
)
from messages.sensors import ImuSample
from messages.state import StateEstimate
from messages.topics import (
    ATTITUDE_RATE_CMD,
    FCU_ATTITUDE,
    FCU_COMMAND,
    FCU_IMU,
    STATE_ESTIMATE,
    VEHICLE_STATUS,
)
from services.onboard.mavlink_bridge.core import MavlinkBridgeParams
from services.onboard.mavlink_bridge.node import (
    LinkKind,
    MavlinkBridgeNode,
    MavlinkBridgeNodeConfig,
)
from services.runtime.bus import Bus
from services.runtime.clock import WallClock
from services.runtime.registry import resolve_kind
from services.runtime.service import ServiceContext
from sim.fcu.control import RateSetpoint
from sim.fcu.mavlink_server import Px4Mode
from sim.fcu.sitl import Sitl, SitlConfig


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Collector:
    """Keeps every message of a topic (decoded on the Zenoh thread)."""

    def __init__(self, bus: Bus, name: str, message_type: type) -> None:
        self.items: list[Any] = []
        self._lock = threading.Lock()
        codec = _codec.codec_for(message_type)

        def on_sample(sample: Any) -> None:
            with self._lock:
                self.items.append(codec.decode(sample.payload))

        bus.subscribe_raw(bus.key(name), on_sample)

    def last(self) -> Any:
        with self._lock:
            return self.items[-1] if self.items else None

    def mark(self) -> int:
        with self._lock:
            return len(self.items)

    def wait(self, pred: Callable[[Any], bool], timeout_s: float = 3.0, since: int = 0) -> Any:
        """The newest message (of those from index ``since`` on) that satisfies ``pred``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                for m in reversed(self.items[since:]):
                    if pred(m):
                        return m
            time.sleep(0.01)
        raise AssertionError(f"no matching message in {timeout_s} s; last: {self.last()}")


class Feeder:
    """Publishes a message from ``make()`` at ``hz`` on a thread while ``enabled``."""

    def __init__(self, bus: Bus, name: str, message_type: type, make: Callable[[], Any],
                 hz: float) -> None:
        self.pub = bus.publisher(name, message_type)
        self.make, self.period = make, 1.0 / hz
        self.enabled = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            if self.enabled.is_set():
                self.pub.publish(self.make())

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


@pytest.fixture
def rig() -> Iterator[tuple[Bus, Sitl, MavlinkBridgeNode]]:
    bridge_port = _free_udp_port()
    # the FCU's IMU errors on (the default): it reports its own estimate, not the truth
    sitl = Sitl(SitlConfig(api_bind_port=0, api_remote_port=_free_udp_port(), nuc_bind_port=0,
                           nuc_remote_port=bridge_port))
    bus = Bus.in_memory()
    cfg = MavlinkBridgeNodeConfig(udp_bind_host="127.0.0.1", udp_bind_port=bridge_port,
                                  udp_remote_port=sitl.port("nuc"),
                                  core=MavlinkBridgeParams(link_timeout_s=1.0))
    bridge = MavlinkBridgeNode(ServiceContext("mavlink_bridge", cfg, bus, WallClock()))
    sitl.start()
    bridge.start()
    try:
        yield bus, sitl, bridge
    finally:
        bridge.stop()
        sitl.close()
        bus.close()


def _request(bus: Bus, kind: VehicleCommandKind,
             mode: FlightMode = FlightMode.UNKNOWN) -> CommandResult:
    return bus.request(FCU_COMMAND.name, VehicleCommand(time.time_ns(), kind, mode),
                       CommandResult, timeout_s=2.0)


def test_bridge_flies_the_sitl_through_arm_offboard_hold_disarm(rig) -> None:
    bus, sitl, bridge = rig
    status = Collector(bus, VEHICLE_STATUS.name, VehicleStatus)
    attitude = Collector(bus, FCU_ATTITUDE.name, AttitudeState)
    imu = Collector(bus, FCU_IMU.name, ImuSample)

    def make_estimate() -> StateEstimate:
        s = sitl.true_state()
        return StateEstimate(
            t_ns=time.time_ns(), frame_id="world", pos_w_m=tuple(float(x) for x in s.pos_w),
            vel_w_mps=tuple(float(x) for x in s.vel_w), q_wb=tuple(float(x) for x in s.q_wb),
            omega_b_radps=tuple(float(x) for x in s.omega_b),
            pos_cov_w_m2=(0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01),
            vel_cov_w_m2ps2=(0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01), health=EstimateHealth.HEALTHY)

    rates_sent = (0.0, 0.0, 0.05)
    estimates = Feeder(bus, STATE_ESTIMATE.name, StateEstimate, make_estimate, 30.0)
    rates = Feeder(bus, ATTITUDE_RATE_CMD.name, AttitudeRateThrust,
                   lambda: AttitudeRateThrust(time.time_ns(), rates_sent, 0.1), 50.0)
    try:
        # the FCU's status and attitude reach the bus (SITL boots in AUTO.LOITER, disarmed)
        st = status.wait(lambda m: m.mode is FlightMode.HOLD)
        assert not st.armed
        # plumbing: the SITL's attitude (its estimate, tests/sim/test_fcu_attitude.py checks
        # that one) reaches the bus unchanged; at rest it moves ~0.1 deg/s (the yaw drift)
        att = attitude.wait(lambda m: True)
        assert sitl.attitude is not None
        dot = abs(float(np.dot(att.q_wb, sitl.attitude.q_wb)))
        assert 2.0 * math.acos(min(dot, 1.0)) < 1e-3
        acc = imu.wait(lambda m: True).accel_b_mps2
        assert acc[2] == pytest.approx(9.81, abs=0.3)  # FLU: specific force up at rest
        deadline = time.monotonic() + 2.0
        while bridge.state is not ServiceState.RUNNING and time.monotonic() < deadline:
            time.sleep(0.01)
        assert bridge.state is ServiceState.RUNNING

        # estimates through the bridge give the SITL a local position
        estimates.enabled.set()
        deadline = time.monotonic() + 2.0
        while not sitl.core.local_position_valid() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sitl.core.local_position_valid()

        # offboard without setpoints is refused by the FCU (and the bridge says why)
        res = _request(bus, VehicleCommandKind.SET_MODE, FlightMode.OFFBOARD)
        assert not res.accepted and res.detail == "MAV_RESULT_TEMPORARILY_REJECTED"

        res = _request(bus, VehicleCommandKind.ARM)
        assert res == CommandResult(res.t_ns, VehicleCommandKind.ARM, True, "MAV_RESULT_ACCEPTED")
        status.wait(lambda m: m.armed)

        rates.enabled.set()
        time.sleep(0.2)
        res = _request(bus, VehicleCommandKind.SET_MODE, FlightMode.OFFBOARD)
        assert res.accepted, res
        assert sitl.core.mode is Px4Mode.OFFBOARD
        st = status.wait(lambda m: m.mode is FlightMode.OFFBOARD and m.armed)
        sp = sitl.core.offboard_setpoint
        assert isinstance(sp, RateSetpoint)
        assert sp.rates_b == pytest.approx(rates_sent) and sp.thrust_norm == pytest.approx(0.1)

        res = _request(bus, VehicleCommandKind.SET_MODE, FlightMode.HOLD)
        assert res.accepted, res
        status.wait(lambda m: m.mode is FlightMode.HOLD and m.armed)
        rates.enabled.clear()
        mark = status.mark()
        res = _request(bus, VehicleCommandKind.DISARM)
        assert res.accepted, res
        status.wait(lambda m: not m.armed, since=mark)
        assert bridge.counters["commands.accepted"] == 4
        assert bridge.counters["tx.ODOMETRY"] > 3

        # link loss: the FCU falls silent -> mode UNKNOWN, service DEGRADED; back when it returns
        sitl.stop()
        status.wait(lambda m: m.mode is FlightMode.UNKNOWN, timeout_s=3.0, since=status.mark())
        assert bridge.state is ServiceState.DEGRADED
        assert "FCU link lost" in bridge.last_error
        res = _request(bus, VehicleCommandKind.ARM)
        assert not res.accepted and "no FCU link" in res.detail
        mark = status.mark()
        sitl.start()
        status.wait(lambda m: m.mode is FlightMode.HOLD, timeout_s=3.0, since=mark)
        time.sleep(0.05)
        assert bridge.state is ServiceState.RUNNING
        assert bridge.counters["link_losses"] == 1
    finally:
        estimates.stop()
        rates.stop()


def test_command_times_out_when_nobody_acks() -> None:
    """A silent "FCU" that only sends heartbeats: the request is answered rejected on timeout."""
    from pymavlink.dialects.v20 import common as mavlink

    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind(("127.0.0.1", 0))
    bridge_port = _free_udp_port()
    bus = Bus.in_memory()
    cfg = MavlinkBridgeNodeConfig(udp_bind_host="127.0.0.1", udp_bind_port=bridge_port,
                                  udp_remote_port=fake.getsockname()[1],
                                  core=MavlinkBridgeParams(command_timeout_s=0.3))
    bridge = MavlinkBridgeNode(ServiceContext("mavlink_bridge", cfg, bus, WallClock()))
    bridge.start()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Px4Mode.AUTO_LOITER.custom_mode, 3, 3)
    try:
        fake.sendto(hb.pack(mav), ("127.0.0.1", bridge_port))
        time.sleep(0.1)
        t0 = time.monotonic()
        res = _request(bus, VehicleCommandKind.ARM)
        assert not res.accepted and res.detail.startswith("timeout"), res
        assert 0.25 < time.monotonic() - t0 < 1.0
        fake.settimeout(0.5)
        seen = []
        for _ in range(10):  # the bridge sent COMMAND_LONGs (and resent) to the "FCU"
            try:
                seen += mavlink.MAVLink(None).parse_buffer(fake.recv(65535)) or []
            except TimeoutError:
                break
        longs = [m for m in seen if m.get_type() == "COMMAND_LONG"]
        assert longs and longs[0].command == 400
    finally:
        bridge.stop()
        bus.close()
        fake.close()


def test_serial_link_names_the_missing_device() -> None:
    bus = Bus.in_memory()
    try:
        cfg = MavlinkBridgeNodeConfig(link=LinkKind.SERIAL, serial_device="/dev/ttyNOPE_adit")
        bridge = MavlinkBridgeNode(ServiceContext("mavlink_bridge", cfg, bus, WallClock()))
        with pytest.raises(RuntimeError, match="/dev/ttyNOPE_adit"):
            bridge.start()
    finally:
        bus.close()


def test_registered_kind() -> None:
    assert resolve_kind("mavlink_bridge") is MavlinkBridgeNode
