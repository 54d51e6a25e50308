"""The SITL's reported attitude is its own estimate: it differs from the truth by its estimator's
error (issue 11), and equals it under ``--ideal`` (errors.enabled = false).

The bus-coupled sim's FCU (:class:`sim.nodes.fcu.FcuLoop`) hovers by itself (auto take-off, the
truth as local position so no NUC is needed) over :mod:`sim.airframe`; the ATTITUDE_QUATERNION
it streams over MAVLink is compared with the physics' true attitude."""

from __future__ import annotations

import math

import numpy as np
import pytest

from domain import frames
from domain.vehicle import VehicleSpec
from messages.rotation import quat_conj, quat_mul, quat_to_euler
from messages.sim import SimTruth
from sim import airframe as af
from sim.fcu.ahrs import FcuImuErrors
from sim.fcu.sitl import FlatGroundPhysics
from sim.nodes.fcu import FcuLoop, FcuNodeConfig

TICK_NS = 4_000_000


def _fly(errors: FcuImuErrors, seconds: float) -> dict[str, np.ndarray]:
    """Hover ``seconds``: per ATTITUDE_QUATERNION, the reported and the true (roll, pitch,
    yaw) error [rad] and the integral of the IMU's true z gyro bias [rad]."""
    vehicle = VehicleSpec()
    loop = FcuLoop(FcuNodeConfig(network=False, local_position_source="truth",
                                 auto_takeoff_alt_m=1.5, vehicle=vehicle, errors=errors))
    phys = FlatGroundPhysics(vehicle.airframe, af.State(pos_w=np.zeros(3),
                                                        q_wb=af.quat_from_euler(0.0, 0.0, 0.3)))
    motors = np.full(4, math.nan)
    err, bias_int, acc = [], [], 0.0
    for k in range(round(seconds * 250)):
        s = phys.state
        f_b = af.quat_to_rotmat(s.q_wb).T @ (s.acc_w - af.G_W)
        truth = SimTruth(k * TICK_NS, k, tuple(s.pos_w), tuple(s.vel_w), tuple(s.acc_w),
                         tuple(s.q_wb), tuple(s.omega_b), tuple(f_b), phys.touching)
        cmd, out = loop.tick(truth)
        assert loop.attitude is not None
        acc += float(loop.attitude.gyro_bias_true_b[2]) * TICK_NS * 1e-9
        for o in out:
            if o.msg.get_type() == "ATTITUDE_QUATERNION":
                q_rep = frames.quat_ned_frd_to_wb(frames.wxyz_to_xyzw(
                    [o.msg.q1, o.msg.q2, o.msg.q3, o.msg.q4]))
                d = quat_mul(quat_conj(s.q_wb), q_rep)  # truth^-1 * reported, body frame
                r, p, _ = quat_to_euler(d)
                dyaw = math.remainder(quat_to_euler(q_rep)[2] - quat_to_euler(s.q_wb)[2],
                                      math.tau)
                err.append((k * TICK_NS * 1e-9, r, p, dyaw))
                bias_int.append(acc)
        motors = np.asarray(cmd.motors_norm, dtype=float) if cmd.armed else np.full(4, math.nan)
        for _ in range(2):  # physics at 500 Hz
            phys.step(motors, 0.002)
    assert phys.state.pos_w[2] > 1.0  # it flew on its own estimate
    e = np.array(err)
    return {"t": e[:, 0], "roll": e[:, 1], "pitch": e[:, 2], "yaw": e[:, 3],
            "bias_int": np.array(bias_int), "initial_yaw_error": np.array(
                loop.imu.initial_yaw_error_rad)}


@pytest.mark.parametrize("seed", [11])
def test_reported_attitude_is_the_estimate_not_the_truth(seed: int) -> None:
    errors = FcuImuErrors(seed=seed)
    r = _fly(errors, 25.0)
    air = r["t"] > 10.0  # hovering
    tilt = np.hypot(r["roll"][air], r["pitch"][air])
    # reported != truth: a tilt error (accelerometer bias / g ~ 0.3 deg, vibration) ...
    assert float(np.max(tilt)) > math.radians(0.02)
    # ... bounded by the estimator's expected magnitude (3 sigma of the bias over g + noise)
    bound = 3.0 * math.sqrt(2.0) * errors.accel_bias_std_mps2 / 9.80665 + math.radians(0.3)
    assert float(np.max(tilt)) < bound
    # yaw: the boot heading error, then the drift of the unobservable z gyro bias
    yaw = r["yaw"] - r["yaw"][0]
    assert abs(float(r["yaw"][0]) - float(r["initial_yaw_error"])) < math.radians(0.1)
    predicted = r["bias_int"] - r["bias_int"][0]
    assert abs(float(predicted[-1])) > math.radians(0.5)  # the drift is there ...
    sigma = math.hypot(errors.gyro_noise_density_radps_rthz * math.sqrt(250.0),
                       errors.vibration_gyro_std_radps)
    walk = 3.0 * sigma * math.sqrt(TICK_NS * 1e-9 * 25.0)
    # ... and it is the one the bias predicts (to 10 % plus the angle random walk)
    assert abs(float(yaw[-1] - predicted[-1])) < 0.1 * abs(float(predicted[-1])) + walk


def test_ideal_reports_the_truth() -> None:
    r = _fly(FcuImuErrors(enabled=False), 12.0)
    for key in ("roll", "pitch", "yaw"):
        assert float(np.max(np.abs(r[key]))) < 1e-5  # float32 on the wire
