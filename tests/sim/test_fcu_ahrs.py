"""The SITL's own attitude estimator (sim.fcu.ahrs): the Mahony core and the FCU's IMU model."""

from __future__ import annotations

import math

import numpy as np

from domain.constants import GRAVITY_MPS2
from messages.rotation import quat_from_euler, quat_to_euler
from sim.fcu.ahrs import Ahrs, AhrsParams, FcuImuErrors, FcuImuModel

DT_NS = 4_000_000  # 250 Hz


def _level_f(roll: float, pitch: float) -> np.ndarray:
    """Specific force at rest for a body at roll/pitch (gravity seen in the body)."""
    from messages.rotation import quat_to_matrix

    r = quat_to_matrix(quat_from_euler(roll, pitch, 0.3))
    return r.T @ np.array([0.0, 0.0, GRAVITY_MPS2])


def test_static_converges_roll_pitch_to_gravity() -> None:
    """Started 10 / -8 deg off (as if level at boot), a static body at roll 5, pitch -3 deg:
    roll and pitch converge to the accelerometer's gravity within 0.05 deg in ~10 / kp s."""
    roll, pitch = math.radians(5.0), math.radians(-3.0)
    f = _level_f(roll, pitch)
    ahrs = Ahrs(AhrsParams(kp_radps=1.0, ki_radps2=0.05))
    ahrs.update(0, np.zeros(3), np.array([0.0, 0.0, GRAVITY_MPS2]))  # initialised level
    ahrs.q_wb = quat_from_euler(math.radians(15.0), math.radians(-11.0), 0.3)
    errs = []
    for k in range(1, 250 * 15):
        q = ahrs.update(k * DT_NS, np.zeros(3), f)
        r, p, _ = quat_to_euler(q)
        errs.append(max(abs(r - roll), abs(p - pitch)))
    assert errs[0] > math.radians(5.0)
    assert max(errs[-250:]) < math.radians(0.05)


def test_gyro_bias_gives_predicted_yaw_drift_and_tilt_bias_is_learned() -> None:
    """Static and level with a gyro bias (0.2, -0.3, 0.1) deg/s: the accelerometer cannot see
    the z bias, so the yaw drifts at exactly b_z; the x/y biases are learned by the integral
    term (tilt stays < 0.05 deg at the end)."""
    bias = np.radians([0.2, -0.3, 0.1])
    f = np.array([0.0, 0.0, GRAVITY_MPS2])
    ahrs = Ahrs(AhrsParams(kp_radps=1.0, ki_radps2=0.05))
    n = 250 * 120
    yaws = []
    for k in range(n):
        q = ahrs.update(k * DT_NS, bias, f)
        yaws.append(quat_to_euler(q)[2])
    yaws = np.unwrap(np.array(yaws))
    t = np.arange(n) * DT_NS * 1e-9
    rate = np.polyfit(t[n // 2:], yaws[n // 2:], 1)[0]
    assert abs(rate - bias[2]) < 0.02 * bias[2]
    np.testing.assert_allclose(ahrs.bias_b[:2], bias[:2], atol=math.radians(0.01))
    r, p, _ = quat_to_euler(ahrs.q_wb)
    assert max(abs(r), abs(p)) < math.radians(0.05)


def test_linear_acceleration_compensation() -> None:
    """A level body accelerating forward at 2 m/s^2 feels (2, 0, g): without the linear
    acceleration the filter pitches toward the thrust (~11.5 deg); told a_w it stays level."""
    f = np.array([2.0, 0.0, GRAVITY_MPS2])
    out = {}
    for name, acc in (("blind", None), ("aided", np.array([2.0, 0.0, 0.0]))):
        ahrs = Ahrs(AhrsParams(accel_gate_mps2=5.0))
        ahrs.update(0, np.zeros(3), np.array([0.0, 0.0, GRAVITY_MPS2]))
        for k in range(1, 250 * 3):
            ahrs.update(k * DT_NS, np.zeros(3), f, acc)
        out[name] = abs(quat_to_euler(ahrs.q_wb)[1])
    assert out["blind"] > math.radians(8.0)
    assert out["aided"] < math.radians(0.01)


def test_bad_sample_and_gap() -> None:
    ahrs = Ahrs()
    q0 = ahrs.update(0, np.zeros(3), np.array([0.0, 0.0, GRAVITY_MPS2]))
    q1 = ahrs.update(DT_NS, np.array([math.nan, 0.0, 0.0]), np.zeros(3))
    np.testing.assert_array_equal(q0, q1)
    ahrs.q_wb = quat_from_euler(0.2, 0.0, 1.0)
    q2 = ahrs.update(DT_NS + 10**9, np.zeros(3), np.array([0.0, 0.0, GRAVITY_MPS2]))
    r, p, y = quat_to_euler(q2)  # re-initialised level from the accelerometer, heading kept
    assert abs(r) < 1e-9 and abs(p) < 1e-9 and abs(y - 1.0) < 1e-9


def test_imu_model_errors_on_and_ideal() -> None:
    """Hovering still (true attitude fixed): errors on, the estimate differs from the truth
    by a bounded tilt (the accelerometer bias over g) and a yaw that drifts at the drawn z
    bias; ideal, it is the truth."""
    q_true = quat_from_euler(0.0, 0.0, 0.4)
    f = np.array([0.0, 0.0, GRAVITY_MPS2])
    for enabled in (True, False):
        m = FcuImuModel(FcuImuErrors(enabled=enabled, seed=3))
        yaw_err = []
        tilt = []
        bz_int = [0.0]  # integral of the true z bias (it random-walks) [rad]
        for k in range(250 * 60):
            a = m.sample(k * DT_NS, q_true, np.zeros(3), f, motor_ratio=1.0)
            bz_int.append(bz_int[-1] + float(a.gyro_bias_true_b[2]) * DT_NS * 1e-9)
            r, p, y = quat_to_euler(a.q_wb)
            yaw_err.append(math.remainder(y - 0.4, math.tau))
            tilt.append(max(abs(r), abs(p)))
        if enabled:
            # the accelerometer bias is a tilt error no AHRS can see (b / g), plus the noise
            tilt_bound = float(np.linalg.norm(m.accel_bias[:2])) / GRAVITY_MPS2
            assert max(tilt[250 * 20:]) < tilt_bound + math.radians(0.3)
            drift = yaw_err[-1] - yaw_err[250 * 10]
            predicted = bz_int[-1] - bz_int[250 * 10 + 1]
            # and the yaw's angle random walk: the gyro's white noise (sensor + vibration)
            # integrated over the 50 s, 3 sigma
            e = m.errors
            sigma = math.hypot(e.gyro_noise_density_radps_rthz * math.sqrt(250.0),
                               e.vibration_gyro_std_radps)
            walk = 3.0 * sigma * math.sqrt(DT_NS * 1e-9 * 50.0)
            assert abs(drift - predicted) < 0.05 * abs(predicted) + walk
            assert abs(yaw_err[-1]) > math.radians(0.1)
        else:
            assert max(tilt) < 1e-9 and max(abs(e) for e in yaw_err) < 1e-9


def _ramp_on_the_pad(on_ground: bool) -> float:
    """A level vehicle at rest, the velocity estimate it is aided with ramping at 0.3 m/s^2
    sideways (the NUC's estimate drifting: it is propagated with this very attitude): the
    largest tilt error over the last 10 s of 20 [rad]."""
    m = FcuImuModel(FcuImuErrors(seed=3))
    f = np.array([0.0, 0.0, GRAVITY_MPS2])
    tilt = []
    for k in range(250 * 20):
        a = m.sample(k * DT_NS, np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), f)
        m.observe_velocity(k * DT_NS, np.array([0.0, 0.3 * k * DT_NS * 1e-9, 0.0]), on_ground)
        r, p, _ = quat_to_euler(a.q_wb)
        tilt.append(math.hypot(r, p))
    return max(tilt[250 * 10:])


def test_on_the_ground_the_accelerometer_alone_levels_the_estimate() -> None:
    """In the air the aiding's acceleration tilts the estimate (0.3 / g = 1.75 deg); on the
    ground the vehicle does not accelerate: the estimate stays within the accelerometer bias
    over g of the truth, whatever the velocity estimate does."""
    assert _ramp_on_the_pad(False) > math.radians(1.2)
    m = FcuImuModel(FcuImuErrors(seed=3))
    bound = float(np.linalg.norm(m.accel_bias[:2])) / GRAVITY_MPS2 + math.radians(0.1)
    assert _ramp_on_the_pad(True) < bound


def test_aided_through_roll_reversals_on_the_sitl() -> None:
    """MAVSDK's offboard_attitude in lockstep (x500 class, GNSS-aided, errors on): 0.7 thrust
    up, roll +30 deg, roll -30 deg at 0.6 thrust, 2 s each. The velocity's derivative lags
    the accelerometer; set against the raw accelerometer the lag was a 5.2 deg tilt error
    after the reversal (truth -34.9 deg). Against the accelerometer filtered alike it is the
    tilt error alone: < 2.5 deg (0.6-1.7 deg over seeds 1, 2, 3, 11)."""
    from pymavlink.dialects.v20 import common as mav

    from domain import frames
    from messages.rotation import quat_conj, quat_mul
    from sim import airframe as af
    from sim.fcu.control import ControlParams
    from sim.fcu.gnss import GnssParams
    from sim.fcu.mavlink_server import FcuConfig, Px4Mode
    from sim.fcu.sitl import Sitl, SitlConfig

    frame = af.AirframeParams(mass_kg=2.0, arm_m=0.25, inertia_kgm2=(0.022, 0.022, 0.040),
                              k_thrust=9.4e-8, rpm_min=950.0, rpm_max=9550.0)
    sitl = Sitl(SitlConfig(airframe=frame, physics_hz=250.0, network=False,
                           fcu=FcuConfig(control=ControlParams(airframe=frame)),
                           gnss=GnssParams(seed=7), imu_errors=FcuImuErrors(seed=11)))
    err, roll = [], []

    def on_control(s: Sitl) -> None:
        if s.core.mode is Px4Mode.OFFBOARD and s.attitude is not None:
            q = s.physics.state.q_wb
            r, p, _ = quat_to_euler(quat_mul(quat_conj(q), s.attitude.q_wb))
            err.append(math.hypot(r, p))
            roll.append(quat_to_euler(q)[0])

    sitl.on_control = on_control
    sender = mav.MAVLink(None, srcSystem=245, srcComponent=190)

    def send(msg: mav.MAVLink_message) -> list:
        return sitl.handle(mav.MAVLink(None).parse_buffer(msg.pack(sender))[0])

    def attitude(roll_deg: float, thrust: float) -> None:
        q = frames.quat_wb_to_ned_frd(quat_from_euler(math.radians(roll_deg), 0.0, 0.0))
        send(mav.MAVLink_set_attitude_target_message(0, 1, 1, 7, [q[3], q[0], q[1], q[2]],
                                                     0, 0, 0, thrust))

    sitl.run_for(5.0)  # a GNSS fix
    send(mav.MAVLink_command_long_message(1, 1, 400, 0, 1, *[math.nan] * 6))  # arm
    attitude(0.0, 0.0)
    send(mav.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, *[math.nan] * 5))  # offboard
    for roll_deg, thrust in ((0.0, 0.7), (30.0, 0.6), (-30.0, 0.6), (0.0, 0.6)):
        for _ in range(40):
            attitude(roll_deg, thrust)
            sitl.run_for(0.05)
    assert math.degrees(max(roll)) > 28.0 and math.degrees(min(roll)) < -28.0  # it rolled
    assert max(err) < math.radians(2.5)
