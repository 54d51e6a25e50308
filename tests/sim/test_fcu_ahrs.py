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
