"""The MAVLink protocol/state core of the simulated flight controller, without sockets (plus one
loopback check of the UDP shell's addressing). Time is sim time passed in as ``t_ns``."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from domain import frames
from sim import airframe as af
from sim.fcu.control import AttitudeSetpoint, RateSetpoint, TrajectorySetpoint
from sim.fcu.mavlink_server import (
    FcuConfig,
    FcuCore,
    FcuSensors,
    MavlinkUdpShell,
    Outgoing,
    Px4Mode,
    UdpLinkConfig,
    attitude_target_to_setpoint,
    position_target_to_setpoint,
)

GCS_SYS, GCS_COMP = 245, 190
NAN = math.nan
TICK_NS = 4_000_000  # 250 Hz
LEVEL = FcuSensors(
    q_wb=np.array([0.0, 0.0, 0.0, 1.0]),
    omega_b=np.zeros(3),
    specific_force_b=np.array([0.0, 0.0, af.GRAVITY_MPS2]),
)


def wire(msg: mav.MAVLink_message, src=(GCS_SYS, GCS_COMP)) -> mav.MAVLink_message:
    """Round-trip through the MAVLink 2 wire format so the header carries the sender."""
    sender = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    return mav.MAVLink(None).parse_buffer(msg.pack(sender))[0]


def cmd_long(command: int, *params: float, target=(1, 1)) -> mav.MAVLink_command_long_message:
    p = list(params) + [0.0] * (7 - len(params))
    return mav.MAVLink_command_long_message(target[0], target[1], command, 0, *p)


def of_type(out: list[Outgoing], name: str) -> list[mav.MAVLink_message]:
    return [o.msg for o in out if o.msg.get_type() == name]


def vel_setpoint(vz_up: float = 0.0) -> mav.MAVLink_set_position_target_local_ned_message:
    mask = 0b1001_1100_0111  # velocity + yaw (position, acceleration, yaw rate ignored)
    return mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0, 0, -vz_up, 0, 0, 0, 0.0, 0
    )


def rate_setpoint(thrust: float = 0.5) -> mav.MAVLink_set_attitude_target_message:
    return mav.MAVLink_set_attitude_target_message(
        0, 1, 1, mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1, 0, 0, 0], 0.0, 0.0, 0.0, thrust
    )


class Harness:
    """A core on a sim clock, with an optional NUC sending VISION_POSITION_ESTIMATE at 30 Hz."""

    def __init__(self, **cfg: object) -> None:
        self.core = FcuCore(FcuConfig(**cfg))  # type: ignore[arg-type]
        self.t_ns = 0
        self.vision = False
        self.pos_w = np.zeros(3)
        self._next_vision_ns = 0

    def send(self, msg: mav.MAVLink_message, link: str = "api") -> list[Outgoing]:
        return self.core.handle(wire(msg), link, self.t_ns)

    def run(self, seconds: float, thrust: float | None = None, setpoints=None) -> list[Outgoing]:
        out: list[Outgoing] = []
        end = self.t_ns + round(seconds * 1e9)
        while self.t_ns < end:
            if self.vision and self.t_ns >= self._next_vision_ns:
                n = frames.flu_to_ned(self.pos_w)
                vpe = mav.MAVLink_vision_position_estimate_message(0, *n, 0.0, 0.0, 0.0)
                out += self.send(vpe, "nuc")
                self._next_vision_ns = self.t_ns + 33_333_333
            if setpoints is not None:
                out += self.send(setpoints)
            out += self.core.update(self.t_ns, LEVEL, thrust)
            self.t_ns += TICK_NS
        return out

    def arm(self) -> None:
        acks = of_type(self.send(cmd_long(400, 1.0)), "COMMAND_ACK")
        assert acks[0].result == mav.MAV_RESULT_ACCEPTED

    def set_mode(self, mode: Px4Mode) -> int:
        main, sub = mode.value
        out = self.send(cmd_long(176, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub))
        return of_type(out, "COMMAND_ACK")[0].result


# ---------------------------------------------------------------------------- heartbeat, modes


def test_px4_custom_mode_encoding() -> None:
    assert Px4Mode.OFFBOARD.custom_mode == 393216
    assert Px4Mode.AUTO_LOITER.custom_mode == 50593792
    assert Px4Mode.AUTO_LAND.custom_mode == 100925440
    for m in Px4Mode:
        assert Px4Mode.from_custom_mode(m.custom_mode) is m
    assert Px4Mode.from_main_sub(6, 0) is Px4Mode.OFFBOARD
    assert Px4Mode.from_main_sub(4, 0) is None
    assert Px4Mode.from_main_sub(9, 0) is None


def test_heartbeat_fields_and_rate() -> None:
    h = Harness()
    out = h.run(3.0)
    for link in ("api", "nuc"):
        hbs = [o.msg for o in out if o.msg.get_type() == "HEARTBEAT" and o.link in (link, None)]
        assert len(hbs) == 3  # 1 Hz, first one at boot
    hb = of_type(out, "HEARTBEAT")[-1]
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4
    assert hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == Px4Mode.AUTO_LOITER.custom_mode
    assert hb.system_status == mav.MAV_STATE_STANDBY
    h.arm()
    hb = of_type(h.run(1.0), "HEARTBEAT")[-1]
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mav.MAV_STATE_ACTIVE


def test_shell_sends_from_sysid_1_component_1_and_answers_the_sender() -> None:
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(2.0)
    core = FcuCore()
    shell = MavlinkUdpShell(
        core,
        [
            UdpLinkConfig("api", ("127.0.0.1", 0), client.getsockname()),
            UdpLinkConfig("nuc", ("127.0.0.1", 0)),
        ],
    )
    try:
        shell.send(core.update(0, LEVEL))
        parser = mav.MAVLink(None)
        msgs = parser.parse_buffer(client.recvfrom(4096)[0])
        hb = msgs[0]
        assert hb.get_type() == "HEARTBEAT"
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        # a command from another socket is answered there, addressed to its sender
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.settimeout(2.0)
        sender = mav.MAVLink(None, srcSystem=GCS_SYS, srcComponent=GCS_COMP)
        other.sendto(cmd_long(400, 1.0).pack(sender), ("127.0.0.1", shell.port("api")))
        assert shell.wait(2.0)
        assert shell.poll(1_000_000) == 1
        replies = parser.parse_buffer(other.recvfrom(4096)[0])
        ack = replies[0]
        assert ack.get_type() == "COMMAND_ACK"
        assert (ack.target_system, ack.target_component) == (GCS_SYS, GCS_COMP)
        assert shell.remote("api") == ("127.0.0.1", other.getsockname()[1])
        other.close()
    finally:
        shell.close()
        client.close()


# ---------------------------------------------------------------------------- commands


def test_arm_disarm_ack_is_immediate_and_addressed_to_the_sender() -> None:
    h = Harness()
    h.run(0.1)
    out = h.send(cmd_long(400, 1.0, NAN, NAN, NAN, NAN, NAN, NAN))  # MAVSDK sends NaN params
    ack = out[0]
    assert ack.link == "api"
    assert ack.msg.get_type() == "COMMAND_ACK"
    assert ack.msg.command == 400 and ack.msg.result == mav.MAV_RESULT_ACCEPTED
    assert (ack.msg.target_system, ack.msg.target_component) == (GCS_SYS, GCS_COMP)
    assert h.core.armed
    assert of_type(out, "HEARTBEAT")[0].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    ack = of_type(h.send(cmd_long(400, 0.0)), "COMMAND_ACK")[0]
    assert ack.result == mav.MAV_RESULT_ACCEPTED and not h.core.armed


def test_disarm_in_air_is_denied_unless_forced() -> None:
    h = Harness(disarm_preflight_s=0.0)
    h.arm()
    h.run(0.2, thrust=0.6)  # thrust above hover: the land detector sees a takeoff
    assert not h.core.landed
    ack = of_type(h.send(cmd_long(400, 0.0)), "COMMAND_ACK")[0]
    assert ack.result == mav.MAV_RESULT_DENIED and h.core.armed
    ack = of_type(h.send(cmd_long(400, 0.0, 21196)), "COMMAND_ACK")[0]
    assert ack.result == mav.MAV_RESULT_ACCEPTED and not h.core.armed


def test_unknown_commands_are_unsupported() -> None:
    h = Harness()
    ack = of_type(h.send(cmd_long(mav.MAV_CMD_DO_SET_SERVO, 1, 1500)), "COMMAND_ACK")[0]
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED and ack.command == mav.MAV_CMD_DO_SET_SERVO
    ci = mav.MAVLink_command_int_message(1, 1, 0, 31010, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = of_type(h.send(ci), "COMMAND_ACK")[0]
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED and ack.command == 31010


def test_commands_for_other_systems_are_ignored() -> None:
    h = Harness()
    assert h.send(cmd_long(400, 1.0, target=(2, 1))) == []
    assert h.send(cmd_long(400, 1.0, target=(1, 100))) == []
    assert not h.core.armed


def test_do_set_mode_offboard_needs_a_setpoint() -> None:
    h = Harness()
    h.arm()
    assert h.set_mode(Px4Mode.OFFBOARD) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert h.core.mode == Px4Mode.AUTO_LOITER
    h.send(rate_setpoint())
    main, sub = Px4Mode.OFFBOARD.value
    out = h.send(cmd_long(176, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | 128, main, sub))
    assert of_type(out, "COMMAND_ACK")[0].result == mav.MAV_RESULT_ACCEPTED
    assert h.core.mode == Px4Mode.OFFBOARD
    assert of_type(out, "HEARTBEAT")[0].custom_mode == 393216  # reported at once
    assert h.set_mode(Px4Mode.POSCTL) == mav.MAV_RESULT_DENIED  # needs RC: not emulated
    assert h.core.mode == Px4Mode.OFFBOARD


def test_request_message_and_home() -> None:
    h = Harness()
    out = h.send(cmd_long(512, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert of_type(out, "COMMAND_ACK")[0].result == mav.MAV_RESULT_ACCEPTED
    ver = of_type(out, "AUTOPILOT_VERSION")[0]
    assert ver.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert ver.capabilities & mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert ver.flight_sw_version >> 24 == 1
    out = h.send(cmd_long(512, mav.MAVLINK_MSG_ID_HOME_POSITION))
    assert of_type(out, "COMMAND_ACK")[0].result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    h.vision, h.pos_w = True, np.array([5.0, 1.0, 0.0])
    h.run(0.1)
    out = h.send(cmd_long(512, mav.MAVLINK_MSG_ID_HOME_POSITION))
    assert of_type(out, "COMMAND_ACK")[0].result == mav.MAV_RESULT_ACCEPTED
    home = of_type(out, "HOME_POSITION")[0]
    assert (home.x, home.y, home.z) == pytest.approx((5.0, -1.0, 0.0), abs=1e-6)  # NED
    assert of_type(h.send(cmd_long(520, 1)), "AUTOPILOT_VERSION")


def test_set_message_interval_applies_to_its_link() -> None:
    h = Harness()
    aq = mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    ack = of_type(h.send(cmd_long(511, aq, 100_000)), "COMMAND_ACK")[0]  # 10 Hz on "api"
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    out = h.run(2.0)
    api = [o for o in out if o.msg.get_type() == "ATTITUDE_QUATERNION" and o.link == "api"]
    nuc = [o for o in out if o.msg.get_type() == "ATTITUDE_QUATERNION" and o.link == "nuc"]
    assert len(api) == pytest.approx(20, abs=1)
    assert len(nuc) == pytest.approx(200, abs=2)
    h.send(cmd_long(511, aq, -1))
    assert not [
        o for o in h.run(0.5) if o.msg.get_type() == "ATTITUDE_QUATERNION" and o.link == "api"
    ]
    # a stream this SITL cannot produce (GPS_RAW_INT it can, since it has a GNSS receiver)
    ack = of_type(h.send(cmd_long(511, mav.MAVLINK_MSG_ID_WIND_COV, 1e5)), "COMMAND_ACK")[0]
    assert ack.result == mav.MAV_RESULT_DENIED


def test_timesync_and_ping_are_answered() -> None:
    h = Harness()
    h.t_ns = 123_000_000
    ts = of_type(h.send(mav.MAVLink_timesync_message(0, 42)), "TIMESYNC")[0]
    assert (ts.tc1, ts.ts1) == (123_000_000, 42)
    ping = of_type(h.send(mav.MAVLink_ping_message(7, 3, 0, 0)), "PING")[0]
    assert (ping.time_usec, ping.seq, ping.target_system) == (7, 3, GCS_SYS)


# ---------------------------------------------------------------------------- offboard


def test_offboard_loss_holds_then_lands() -> None:
    h = Harness(disarm_preflight_s=0.0, failsafe_hold_s=3.0)
    h.vision = True
    h.run(0.2)
    h.arm()
    h.send(vel_setpoint(1.0))
    assert h.set_mode(Px4Mode.OFFBOARD) == mav.MAV_RESULT_ACCEPTED
    h.run(2.0, thrust=0.5, setpoints=vel_setpoint(1.0))  # streaming: stays in offboard
    assert h.core.mode == Px4Mode.OFFBOARD
    t_last = h.t_ns - TICK_NS
    h.run(0.9, thrust=0.5)
    assert h.core.mode == Px4Mode.OFFBOARD
    out = h.run(0.2, thrust=0.5)
    assert h.core.mode == Px4Mode.AUTO_LOITER and h.core.failsafe == "offboard_loss"
    hb = of_type(out, "HEARTBEAT")[0]
    assert hb.custom_mode == Px4Mode.AUTO_LOITER.custom_mode
    assert hb.system_status == mav.MAV_STATE_CRITICAL
    assert (h.t_ns - t_last) / 1e9 == pytest.approx(1.1, abs=0.01)
    assert any("Failsafe" in str(m.text) for m in of_type(out, "STATUSTEXT"))
    h.run(2.8, thrust=0.5)
    assert h.core.mode == Px4Mode.AUTO_LOITER
    out = h.run(0.3, thrust=0.5)
    assert h.core.mode == Px4Mode.AUTO_LAND
    assert of_type(out, "HEARTBEAT")[0].custom_mode == Px4Mode.AUTO_LAND.custom_mode
    sp = h.core.setpoint()
    assert isinstance(sp, TrajectorySetpoint) and sp.vel_w[2] == pytest.approx(-0.7)


def test_offboard_loss_without_local_position_lands_at_once() -> None:
    h = Harness(disarm_preflight_s=0.0)
    h.arm()
    h.send(rate_setpoint())
    assert h.set_mode(Px4Mode.OFFBOARD) == mav.MAV_RESULT_ACCEPTED
    h.run(1.5, thrust=0.5)
    assert h.core.mode == Px4Mode.AUTO_LAND and h.core.failsafe == "offboard_loss"
    assert isinstance(h.core.setpoint(), AttitudeSetpoint)  # descend: no position to hold


def test_link_loss_holds_then_lands_on_the_dead_reckoned_estimate() -> None:
    """The NUC link drops: its vision and its rate setpoints stop together. The FCU holds on its
    own IMU-only estimate (EKF2_NOAID_TOUT), lands on it 2 s after the last aiding, moves the
    hold point with the estimate when the aiding comes back with a jump, and descends level
    only once dead reckoning has run out."""
    h = Harness(disarm_preflight_s=0.0)
    h.vision = True
    h.run(0.2)
    h.arm()
    h.send(rate_setpoint())
    assert h.set_mode(Px4Mode.OFFBOARD) == mav.MAV_RESULT_ACCEPTED
    h.run(1.0, thrust=0.5, setpoints=rate_setpoint())
    h.vision = False  # the link drops
    h.run(0.6, thrust=0.5)
    assert h.core.mode == Px4Mode.OFFBOARD  # rate setpoints need no position
    assert not h.core.local_position_valid() and h.core.estimator.dead_reckoning(h.t_ns)
    est = h.core.estimate()
    assert est.pos_w is not None and est.vel_w is not None  # the failsafes may fly it
    h.run(0.5, thrust=0.5)
    assert h.core.mode == Px4Mode.AUTO_LOITER and h.core.failsafe == "offboard_loss"
    sp = h.core.setpoint()
    assert isinstance(sp, TrajectorySetpoint)  # a hold, not a level descent
    assert np.isfinite(sp.pos_w).all()
    h.run(0.7, thrust=0.5)
    assert h.core.mode == Px4Mode.AUTO_LOITER
    h.run(0.3, thrust=0.5)  # 2.1 s after the last aiding
    assert h.core.mode == Px4Mode.AUTO_LAND and h.core.failsafe == "position_loss"
    sp = h.core.setpoint()
    assert isinstance(sp, TrajectorySetpoint) and np.isfinite(sp.pos_w[:2]).all()
    assert sp.vel_w[2] == pytest.approx(-0.7)
    hold = np.array(sp.pos_w[:2])
    # the link is back, the NUC's estimate 2 m to the left of the FCU's: the estimate resets
    # onto it and the hold point moves with it
    h.pos_w = h.core.estimator.pos_w + np.array([0.0, 2.0, 0.0])
    h.vision = True
    h.run(0.1, thrust=0.5)
    assert h.core.local_position_valid()
    sp = h.core.setpoint()
    assert isinstance(sp, TrajectorySetpoint)
    assert np.array(sp.pos_w[:2]) == pytest.approx(hold + np.array([0.0, 2.0]), abs=0.05)
    # no aiding for good: dead reckoning runs out 5 s after the last fix, then a level descent
    h.vision = False
    h.run(4.8, thrust=0.5)
    assert isinstance(h.core.setpoint(), TrajectorySetpoint)
    h.run(0.4, thrust=0.5)
    assert isinstance(h.core.setpoint(), AttitudeSetpoint)


def test_stale_rate_setpoints_level_the_vehicle_until_the_offboard_loss() -> None:
    """A body-rate setpoint is not flown for the whole COM_OF_LOSS_T once the setpoints stop:
    after rate_setpoint_timeout_s (0.2 s) the vehicle levels (yaw kept) at hover thrust
    (no baro here) until the failsafe takes over."""
    h = Harness(disarm_preflight_s=0.0)
    h.arm()
    pitching = mav.MAVLink_set_attitude_target_message(
        0, 1, 1, mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1, 0, 0, 0], 0.0, 0.3, 0.0, 0.6)
    h.send(pitching)
    assert h.set_mode(Px4Mode.OFFBOARD) == mav.MAV_RESULT_ACCEPTED
    h.run(0.5, thrust=0.6, setpoints=pitching)
    assert isinstance(h.core.setpoint(), RateSetpoint)
    h.run(0.15, thrust=0.6)
    assert isinstance(h.core.setpoint(), RateSetpoint)  # a late setpoint or two: still flown
    h.run(0.1, thrust=0.6)
    sp = h.core.setpoint()
    assert h.core.mode == Px4Mode.OFFBOARD and isinstance(sp, AttitudeSetpoint)
    assert sp.q_wb == pytest.approx((0.0, 0.0, 0.0, 1.0), abs=1e-9)  # level, heading kept
    assert sp.thrust_norm == pytest.approx(h.core.cfg.control.hover_thrust_norm)
    h.send(pitching)  # setpoints again: flown again
    assert isinstance(h.core.setpoint(), RateSetpoint)


def test_any_setpoint_is_proof_of_life() -> None:
    h = Harness(disarm_preflight_s=0.0)
    h.vision = True
    h.run(0.2)
    h.arm()
    h.send(vel_setpoint(0.5))
    assert h.set_mode(Px4Mode.OFFBOARD) == mav.MAV_RESULT_ACCEPTED
    for k in range(30):  # alternate the two setpoint types every 0.5 s
        h.send(rate_setpoint(0.4) if k % 2 else vel_setpoint(0.5))
        h.run(0.5, thrust=0.5)
    assert h.core.mode == Px4Mode.OFFBOARD


def test_position_offboard_refused_without_local_position() -> None:
    h = Harness(disarm_preflight_s=0.0)
    h.arm()
    h.send(vel_setpoint(1.0))
    assert h.set_mode(Px4Mode.OFFBOARD) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert h.core.mode != Px4Mode.OFFBOARD
    assert h.set_mode(Px4Mode.AUTO_LOITER) == mav.MAV_RESULT_ACCEPTED  # already there
    h.vision = True
    h.run(0.1)
    h.send(vel_setpoint(1.0))
    assert h.set_mode(Px4Mode.OFFBOARD) == mav.MAV_RESULT_ACCEPTED
    # the NUC's estimate stops: after the 0.5 s timeout the vehicle lands (descend)
    h.vision = False
    h.run(0.4, thrust=0.5, setpoints=vel_setpoint(1.0))
    assert h.core.mode == Px4Mode.OFFBOARD
    h.run(0.3, thrust=0.5, setpoints=vel_setpoint(1.0))
    assert h.core.mode == Px4Mode.AUTO_LAND and h.core.failsafe == "position_loss"


# ---------------------------------------------------------------------------- decoding


def test_attitude_target_rates_are_converted_to_flu() -> None:
    m = mav.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.6)
    sp = attitude_target_to_setpoint(m)
    assert isinstance(sp, RateSetpoint)
    assert sp.rates_b == pytest.approx((0.1, -0.2, -0.3))
    assert sp.thrust_norm == pytest.approx(0.6)
    # attitude mode: NED/FRD quaternion [w, x, y, z] -> FLU quaternion (x, y, z, w)
    q_ned = af.quat_from_euler(0.1, 0.2, 0.3)  # roll 0.1, pitch 0.2 (nose up), yaw 0.3 (right)
    m = mav.MAVLink_set_attitude_target_message(
        0, 1, 1, 7, frames.xyzw_to_wxyz(q_ned), 0, 0, 0, 0.4
    )
    sp = attitude_target_to_setpoint(m)
    assert isinstance(sp, AttitudeSetpoint)
    assert af.quat_to_euler(np.array(sp.q_wb)) == pytest.approx((0.1, -0.2, -0.3))
    m = mav.MAVLink_set_attitude_target_message(0, 1, 1, 128 | 64, [1, 0, 0, 0], 0, 0, 0, 0.9)
    assert attitude_target_to_setpoint(m, last_thrust=0.3).thrust_norm == pytest.approx(0.3)


def test_position_target_frames() -> None:
    pos_mask = 0b1001_1111_1000  # position + yaw
    m = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, pos_mask, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.5, 0
    )
    sp = position_target_to_setpoint(m, None, 0.0)
    assert sp.pos_w == pytest.approx((1.0, -2.0, 3.0))
    assert all(math.isnan(v) for v in sp.vel_w + sp.acc_w)
    assert sp.yaw == pytest.approx(-0.5)
    # body frame velocity: 1 m/s forward while heading +90 deg (left, world +y)
    vel_mask = 0b1001_1100_0111 | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    m = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_BODY_NED, vel_mask, 0, 0, 0, 1.0, 0, -0.5, 0, 0, 0, 0, 0
    )
    sp = position_target_to_setpoint(m, np.zeros(3), math.pi / 2)
    assert sp.vel_w == pytest.approx((0.0, 1.0, 0.5), abs=1e-12)
    assert math.isnan(sp.yaw)
    # offset frame: relative to the current position
    m = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_OFFSET_NED, pos_mask, 1.0, 0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    sp = position_target_to_setpoint(m, np.array([10.0, 2.0, 1.0]), 0.0)
    assert sp.pos_w == pytest.approx((11.0, 2.0, 2.0))
    m = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_GLOBAL, pos_mask, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    assert position_target_to_setpoint(m, None, 0.0) is None


def test_local_position_from_odometry_and_stream_only_when_valid() -> None:
    h = Harness()
    out = h.run(0.5)
    assert not of_type(out, "LOCAL_POSITION_NED")
    # ODOMETRY in LOCAL_NED with a body-FRD velocity, vehicle heading 90 deg left (NED yaw -90)
    q_ned = frames.quat_wb_to_ned_frd(af.quat_from_euler(0.0, 0.0, math.pi / 2))
    odo = mav.MAVLink_odometry_message(
        0, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, 2.0, -1.0, -3.0,
        frames.xyzw_to_wxyz(q_ned), 1.0, 0.0, 0.0, 0, 0, 0, [NAN] * 21, [NAN] * 21,
    )  # fmt: skip
    h.send(odo, "nuc")
    assert h.core.local_position_valid(h.t_ns)
    est = h.core.estimate()
    assert est.pos_w == pytest.approx([2.0, 1.0, 3.0])
    assert est.vel_w == pytest.approx([0.0, 1.0, 0.0], abs=1e-9)  # forward = world +y
    out = h.run(0.2)
    lp = of_type(out, "LOCAL_POSITION_NED")
    assert lp and (lp[0].x, lp[0].y, lp[0].z) == pytest.approx((2.0, -1.0, -3.0), abs=0.05)
    h.run(0.6)
    assert not h.core.local_position_valid(h.t_ns)
    assert not of_type(h.run(0.2), "LOCAL_POSITION_NED")


def test_estimator_tracks_the_nuc_estimate_with_the_imu() -> None:
    h = Harness()
    h.vision = True
    h.pos_w = np.array([1.0, 2.0, 3.0])
    h.run(1.0)
    assert h.core.estimate().pos_w == pytest.approx([1.0, 2.0, 3.0], abs=1e-6)
    assert h.core.estimate().vel_w == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)


def test_extended_sys_state_reports_landed_state() -> None:
    h = Harness(disarm_preflight_s=0.0)
    h.vision = True  # Hold needs a position (else it would fail over to Land: LANDING)
    ess = of_type(h.run(0.3), "EXTENDED_SYS_STATE")
    assert ess and ess[-1].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    h.arm()
    ess = of_type(h.run(0.5, thrust=0.6), "EXTENDED_SYS_STATE")
    assert ess[-1].landed_state == mav.MAV_LANDED_STATE_IN_AIR
    ess = of_type(h.run(1.0, thrust=0.05), "EXTENDED_SYS_STATE")  # low thrust, 1 g, no rates
    assert ess[-1].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert h.core.armed
    h.run(2.1, thrust=0.05)
    assert not h.core.armed  # COM_DISARM_LAND
