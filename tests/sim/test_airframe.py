"""The T650-class airframe model: parameters, hover balance, motor lag, torques' signs, drag and
the RK4 integrator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import airframe as af

P = af.AirframeParams()


def test_parameters_match_the_t650_class() -> None:
    assert P.thrust_max_n == pytest.approx(25.0, abs=0.1)
    assert P.thrust_to_weight == pytest.approx(2.9, abs=0.05)
    assert af.hover_thrust_norm(P) == pytest.approx(1.0 / P.thrust_to_weight)
    assert 0.0 < af.hover_motor_cmd(P) < 1.0


def test_hover_thrust_balances_gravity() -> None:
    s = af.hover_state(P, np.array([0.0, 0.0, 2.0]))
    w = af.aero_wrench(P, s)
    assert w.force_w[2] == pytest.approx(P.weight_n, rel=1e-12)
    assert np.allclose(w.force_w[:2], 0.0)
    assert np.allclose(w.torque_b, 0.0, atol=1e-12)
    cmd = np.full(4, af.hover_motor_cmd(P))
    assert np.allclose(af.rpm_command(P, cmd), af.hover_rpm(P))
    for _ in range(500):  # 1 s
        s = af.step(P, s, cmd, 0.002)
    assert abs(s.pos_w[2] - 2.0) < 1e-9
    assert np.linalg.norm(s.vel_w) < 1e-9
    assert np.allclose(s.specific_force_b(), [0.0, 0.0, af.GRAVITY_MPS2], atol=1e-6)


@pytest.mark.parametrize(("start", "cmd", "tau"), [(0.2, 0.9, 0.0125), (0.9, 0.2, 0.025)])
def test_motor_first_order_lag(start: float, cmd: float, tau: float) -> None:
    rpm0 = af.rpm_command(P, np.full(4, start))
    target = af.rpm_command(P, np.full(4, cmd))
    rpm = rpm0.copy()
    dt = 1e-4
    t = 0.0
    while abs(rpm[0] - rpm0[0]) < (1.0 - math.exp(-1.0)) * abs(target[0] - rpm0[0]):
        rpm = af.motor_step(P, rpm, np.full(4, cmd), dt)
        t += dt
    assert t == pytest.approx(tau, abs=2e-4)
    # exact discretisation: one big step equals many small ones
    big = af.motor_step(P, rpm0, np.full(4, cmd), 0.01)
    small = rpm0.copy()
    for _ in range(100):
        small = af.motor_step(P, small, np.full(4, cmd), 1e-4)
    assert np.allclose(big, small)


def test_nan_command_stops_the_motors() -> None:
    rpm = np.full(4, af.hover_rpm(P))
    for _ in range(200):
        rpm = af.motor_step(P, rpm, np.full(4, math.nan), 0.002)
    assert np.all(rpm < 10.0)
    assert np.all(af.rpm_command(P, np.zeros(4)) == P.rpm_min)


def test_inverse_thrust_curve() -> None:
    thrusts = np.array([1.0, 5.0, 10.0, 20.0])
    cmds = af.motor_cmd_for_thrust(P, thrusts)
    rpm = af.rpm_command(P, cmds)
    assert np.allclose(P.k_thrust * rpm**2, thrusts)
    assert af.motor_cmd_for_thrust(P, np.array([100.0]))[0] == 1.0
    assert af.motor_cmd_for_thrust(P, np.array([0.0]))[0] == 0.0


def _torque_for(rpm: np.ndarray) -> np.ndarray:
    return af.aero_wrench(P, af.State(rpm=rpm)).torque_b


def test_torque_signs_of_the_x_quad() -> None:
    h = af.hover_rpm(P)
    # PX4 quad X: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right (FLU body)
    left = _torque_for(np.array([h, h + 100, h + 100, h]))
    assert left[0] > 0.0  # more thrust on the left (+y) side rolls left side up: +roll (FLU)
    front = _torque_for(np.array([h + 100, h, h + 100, h]))
    assert front[1] < 0.0  # nose up is -pitch about +y (FLU)
    ccw = _torque_for(np.array([h + 100, h + 100, h, h]))
    assert ccw[2] < 0.0  # faster CCW rotors twist the body clockwise: -yaw (z up)
    a = P.allocation_matrix()
    thrusts = P.k_thrust * np.array([h + 100, h + 100, h, h]) ** 2
    assert np.allclose(a @ thrusts, [np.sum(thrusts), *ccw])


def test_drag_opposes_air_relative_velocity_and_wind_is_relative() -> None:
    s = af.hover_state(P)
    moving = af.State(q_wb=s.q_wb, rpm=s.rpm, vel_w=np.array([3.0, 0.0, 0.0]))
    f_moving = af.aero_wrench(P, moving).force_w
    assert f_moving[0] < 0.0
    f_wind = af.aero_wrench(P, s, wind_w=np.array([-3.0, 0.0, 0.0])).force_w
    assert np.allclose(f_wind, f_moving)
    spinning = af.State(rpm=s.rpm, omega_b=np.array([0.0, 0.0, 2.0]))
    assert af.aero_wrench(P, spinning).torque_b[2] < 0.0


def test_free_fall_and_quaternion_norm() -> None:
    no_drag = af.AirframeParams(
        drag_lin=(0.0, 0.0, 0.0),
        drag_quad=(0.0, 0.0, 0.0),
        drag_ang=(0.0, 0.0, 0.0),
        k_rotor_drag=0.0,
    )
    s = af.State(pos_w=np.array([0.0, 0.0, 10.0]), omega_b=np.array([0.3, -0.2, 1.0]))
    for _ in range(1000):  # 1 s, motors stopped, tumbling
        s = af.step(no_drag, s, np.full(4, math.nan), 0.001)
    assert s.pos_w[2] == pytest.approx(10.0 - 0.5 * af.GRAVITY_MPS2, abs=1e-9)
    assert np.linalg.norm(s.q_wb) == pytest.approx(1.0, abs=1e-12)
    # torque-free rotation conserves angular momentum in the world frame
    j = no_drag.inertia
    h0 = j * np.array([0.3, -0.2, 1.0])
    h1 = af.quat_to_rotmat(s.q_wb) @ (j * s.omega_b)
    assert np.allclose(h1, h0, atol=1e-6)


def test_quaternion_helpers_round_trip() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-1.2, 1.2, 3)
        q = af.quat_from_euler(roll, pitch, yaw)
        assert np.allclose(af.quat_to_euler(q), (roll, pitch, yaw))
        r = af.quat_to_rotmat(q)
        q2 = af.rotmat_to_quat(r)
        assert np.allclose(af.quat_to_rotmat(q2), r)
        assert np.allclose(af.quat_to_rotmat(af.quat_mul(q, af.quat_conj(q))), np.eye(3))
