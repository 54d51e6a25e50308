"""The SITL loop in lockstep (sim time, no sockets): ground contact, takeoff/hold/land, an
attitude-rate client, position setpoints on the NUC's estimate, a link loss at cruise, and
real-time pacing."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from domain import frames
from sim import airframe as af
from sim.fcu.control import TrajectorySetpoint
from sim.fcu.estimator import LandedState
from sim.fcu.mavlink_server import FcuConfig, Px4Mode
from sim.fcu.sitl import Sitl, SitlConfig


def wire(msg: mav.MAVLink_message) -> mav.MAVLink_message:
    sender = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    return mav.MAVLink(None).parse_buffer(msg.pack(sender))[0]


def cmd(sitl: Sitl, command: int, *params: float) -> int:
    p = list(params) + [math.nan] * (7 - len(params))
    out = sitl.handle(wire(mav.MAVLink_command_long_message(1, 1, command, 0, *p)))
    return next(o.msg.result for o in out if o.msg.get_type() == "COMMAND_ACK")


def lockstep(fcu: FcuConfig | None = None, **kw: object) -> Sitl:
    return Sitl(SitlConfig(fcu=fcu or FcuConfig(), network=False, **kw))  # type: ignore[arg-type]


def send_vision(sitl: Sitl) -> None:
    s = sitl.true_state()
    n = frames.flu_to_ned(s.pos_w)
    r, p, y = af.quat_to_euler(frames.quat_wb_to_ned_frd(s.q_wb))
    sitl.handle(wire(mav.MAVLink_vision_position_estimate_message(0, *n, r, p, y)), "nuc")


def test_disarmed_vehicle_rests_on_the_ground() -> None:
    sitl = lockstep(initial_pos_w=(2.0, 1.0, 0.0))
    sitl.run_for(1.0)
    s = sitl.true_state()
    assert s.pos_w == pytest.approx([2.0, 1.0, 0.0])
    assert np.all(s.rpm == 0.0)
    assert sitl.core.landed_state == LandedState.ON_GROUND
    assert s.specific_force_b() == pytest.approx([0.0, 0.0, af.GRAVITY_MPS2], abs=1e-6)


def test_takeoff_hold_land_and_auto_disarm() -> None:
    sitl = lockstep(FcuConfig(local_position_source="truth"), record_every=25)
    sitl.run_for(0.2)
    assert cmd(sitl, 400, 1) == mav.MAV_RESULT_ACCEPTED
    assert cmd(sitl, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    assert sitl.core.mode == Px4Mode.AUTO_TAKEOFF
    for _ in range(60):
        sitl.run_for(0.1)
        if sitl.core.mode == Px4Mode.AUTO_LOITER:
            break
    assert sitl.core.mode == Px4Mode.AUTO_LOITER
    assert sitl.true_state().pos_w[2] == pytest.approx(2.5, abs=0.15)
    sitl.run_for(2.0)
    z_hold = [p[2] for _, p, _ in sitl.trajectory[-20:]]
    assert max(z_hold) - min(z_hold) < 0.05
    assert cmd(sitl, mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    for _ in range(100):
        sitl.run_for(0.1)
        if not sitl.core.armed:
            break
    s = sitl.true_state()
    assert not sitl.core.armed  # COM_DISARM_LAND after touchdown
    assert s.pos_w[2] == pytest.approx(0.0, abs=1e-9)
    assert np.linalg.norm(s.pos_w[:2]) < 0.1
    descent = [v[2] for _, p, v in sitl.trajectory if 0.5 < p[2] < 2.0 and v[2] < -0.1]
    assert np.median(descent) == pytest.approx(-0.7, abs=0.1)  # MPC_LAND_SPEED


def test_attitude_rate_client_then_offboard_loss_descends_without_position() -> None:
    """A rate + thrust client needs no local position; when it goes silent the vehicle
    fails over to Land (descend, no position) and disarms on the ground."""
    sitl = lockstep(FcuConfig(), record_every=25)
    assert cmd(sitl, 400, 1) == mav.MAV_RESULT_ACCEPTED

    def rates(thrust: float) -> None:
        m = mav.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, thrust)
        sitl.handle(wire(m))

    rates(0.40)
    assert cmd(sitl, 176, 1, 6) == mav.MAV_RESULT_ACCEPTED
    hover = af.hover_thrust_norm(sitl.cfg.airframe)
    for k in range(60):  # 3 s at 20 Hz: accelerate up 1 s, brake 1 s, hover thrust 1 s
        rates(0.40 if k < 20 else 0.29 if k < 40 else hover)
        sitl.run_for(0.05)
    s = sitl.true_state()
    assert s.pos_w[2] > 1.0
    assert np.degrees(np.abs(af.quat_to_euler(s.q_wb)[:2])).max() < 1.0
    assert sitl.core.mode == Px4Mode.OFFBOARD
    sitl.run_for(1.1)  # silence
    assert sitl.core.mode == Px4Mode.AUTO_LAND and sitl.core.failsafe == "offboard_loss"
    for _ in range(150):
        sitl.run_for(0.1)
        if not sitl.core.armed:
            break
    assert not sitl.core.armed
    assert sitl.true_state().pos_w[2] == pytest.approx(0.0, abs=1e-9)


def test_position_setpoint_on_the_nuc_estimate_in_ned() -> None:
    sitl = lockstep(FcuConfig(disarm_preflight_s=0.0))
    for _ in range(10):
        send_vision(sitl)
        sitl.run_for(0.032)
    assert cmd(sitl, 400, 1) == mav.MAV_RESULT_ACCEPTED
    # world target (1.0 fwd, 0.5 left, 2.0 up) = NED (1.0, -0.5, -2.0), yaw 30 deg right (NED)
    target = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b1001_1111_1000, 1.0, -0.5, -2.0,
        0, 0, 0, 0, 0, 0, math.radians(30.0), 0,
    )  # fmt: skip
    sitl.handle(wire(target))
    assert cmd(sitl, 176, 1, 6) == mav.MAV_RESULT_ACCEPTED
    for _ in range(250):  # 8 s, vision at ~31 Hz, setpoints at ~31 Hz
        send_vision(sitl)
        sitl.handle(wire(target))
        sitl.run_for(0.032)
    s = sitl.true_state()
    assert s.pos_w == pytest.approx([1.0, 0.5, 2.0], abs=0.05)
    assert af.quat_to_euler(s.q_wb)[2] == pytest.approx(math.radians(-30.0), abs=0.02)
    assert sitl.core.estimate().pos_w == pytest.approx(s.pos_w, abs=0.02)


@pytest.mark.parametrize("client", ["velocity", "rates"])
def test_link_loss_at_cruise_brakes_holds_and_lands_on_the_fcu_estimate(client: str) -> None:
    """Cruising at 2 m/s on the NUC's vision, the NUC link drops (vision and setpoints stop
    together) and the FCU lands on its own dead-reckoned estimate, braked to a stop and holding
    its horizontal position, and disarms -- instead of a level descent that coasts on at the
    cruise speed. A velocity client: position loss -> land at 0.5 s (PX4: a velocity setpoint
    needs a position). A rate client (the NUC's MPC): the stale rates levelled after 0.2 s,
    offboard loss -> hold at 1 s -> land 2 s after the last aiding.

    With the FCU's IMU errors and its AHRS (the default): the AHRS is aided with the
    dead-reckoned velocity too; without that aiding the braking pulled its tilt toward the
    apparent vertical (15 deg in 1.5 s for the velocity client, 11 deg for the rate client,
    which then flew back at 2.3 m/s: measured, 2026-12-18), the dead reckoning with it."""
    sitl = lockstep(FcuConfig(disarm_preflight_s=0.0), record_every=25)
    for _ in range(10):
        send_vision(sitl)
        sitl.run_for(0.032)
    assert cmd(sitl, 400, 1) == mav.MAV_RESULT_ACCEPTED

    def target(vx: float) -> mav.MAVLink_set_position_target_local_ned_message:
        # velocity x, y and vz, height 2 m (NED -2), yaw 0
        return mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b1001_1100_0011, 0.0, 0.0, -2.0,
            vx, 0, 0, 0, 0, 0, 0.0, 0,
        )  # fmt: skip

    sitl.handle(wire(target(0.0)))
    assert cmd(sitl, 176, 1, 6) == mav.MAV_RESULT_ACCEPTED
    for k in range(250):  # climb to 2 m, then 4 s at 2 m/s (MPC_XY_VEL_MAX) along +x
        send_vision(sitl)
        sitl.handle(wire(target(0.0 if k < 125 else 2.5)))
        sitl.run_for(0.032)
    if client == "rates":  # the client switches to hover rates + thrust just before the drop
        hover = af.hover_thrust_norm(sitl.cfg.airframe)
        for _ in range(3):
            send_vision(sitl)
            sitl.handle(wire(mav.MAVLink_set_attitude_target_message(
                0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, hover)))
            sitl.run_for(0.032)
    s = sitl.true_state()
    assert s.vel_w[0] == pytest.approx(2.0, abs=0.2)  # MPC_XY_VEL_MAX
    x_drop = s.pos_w[0]
    if client == "velocity":
        sitl.run_for(0.6)
        assert sitl.core.mode == Px4Mode.AUTO_LAND and sitl.core.failsafe == "position_loss"
        assert isinstance(sitl.core.setpoint(), TrajectorySetpoint)  # the FCU's own estimate
        sitl.run_for(1.5)
    else:
        sitl.run_for(1.1)
        assert sitl.core.mode == Px4Mode.AUTO_LOITER and sitl.core.failsafe == "offboard_loss"
        sitl.run_for(1.1)
        assert sitl.core.mode == Px4Mode.AUTO_LAND
    s = sitl.true_state()
    assert np.linalg.norm(s.vel_w[:2]) < 0.4  # braked to a stop
    for _ in range(150):
        sitl.run_for(0.1)
        if not sitl.core.armed:
            break
    assert not sitl.core.armed
    s = sitl.true_state()
    assert s.pos_w[2] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < s.pos_w[0] - x_drop < 4.0  # 2 m/s for up to the 1 s of COM_OF_LOSS_T
    assert abs(s.pos_w[1]) < 0.5  # 0.25 m: the IMU errors over ~4 s of dead reckoning
    xs = [p[0] for _, p, _ in sitl.trajectory if p[0] > x_drop]
    assert max(xs) - s.pos_w[0] < 1.0  # it held where it stopped, did not wander back


def test_realtime_pacing_follows_the_wall_clock() -> None:
    sitl = lockstep()
    t0 = time.perf_counter()
    sitl.run_realtime(duration_s=0.5)
    wall = time.perf_counter() - t0
    assert sitl.t_s == pytest.approx(0.5, abs=0.003)
    assert 0.45 < wall < 1.0
