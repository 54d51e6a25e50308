"""The flight controller's own attitude: its IMU (with errors) and its attitude estimator.

A Pixhawk does not know its attitude: it estimates it from its IMU. This module is that part
of the SITL, in two pieces:

* :class:`Ahrs` (pure core, integer-ns time): a Mahony explicit complementary filter
  (Mahony, Hamel, Pflimlin, "Nonlinear complementary filters on the special orthogonal group",
  IEEE TAC 2008). The gyro, less its estimated bias, is integrated; the accelerometer's
  direction corrects roll and pitch and, through the integral term, the x/y gyro biases::

      v     = f_b / |f_b|                          measured "up" (specific force) in the body
      v_hat = R_hat^T (a_w + g e_z) / |...|        predicted, with the linear acceleration a_w
      w_mes = v x v_hat
      q_hat <- q_hat * exp((w_gyro - b_hat + kp w_mes) dt),   b_hat <- b_hat - ki w_mes dt

  ``a_w`` is the vehicle's linear acceleration in the estimator's world frame when the caller
  knows it (the SITL passes the derivative of its velocity estimate, which the NUC's vision
  aiding corrects: a velocity-aided AHRS, as ArduPilot's DCM aids with GNSS velocity), else 0.
  Without it a multirotor's accelerometer, which in forward acceleration mostly feels the
  thrust along body z, pulls the estimate toward level.

  A velocity's derivative must be low-passed, so it lags the accelerometer. Set against the
  instantaneous ``f_b`` the lag is a direction error wherever the acceleration changes: in
  MAVSDK's offboard_attitude (30 deg rolls one way, then the other) the estimate was 5 deg off
  after each reversal. So with ``a_w`` the caller may also give ``f_w``, the specific force
  rotated into the world by this estimate and low-passed by the *same* filter (ArduPilot's DCM
  likewise sets the GPS velocity change against the sum of ``R f_b`` over the same interval):
  then ``v = R_hat^T f_w / |f_w|``, both sides lag alike and their difference is the tilt
  error alone. On the ground (the land detector's) ``a_w = 0``: see
  :meth:`FcuImuModel.observe_velocity`.

  Gravity and ``v`` are both along z when level, so ``w_mes`` has no z component: **the z
  gyro bias is not observable and the yaw drifts** at about ``b_gz`` (no magnetometer
  underground: steel and rebar make it useless). The yaw is the FCU's own; the NUC has to
  observe heading itself.
* :class:`FcuImuModel` (simulator side): the FCU's IMU from the truth (the model of
  :class:`sim.sensors.imu.Imu` with the :class:`FcuImuErrors` datasheet figures, plus motor
  vibration while the motors run) feeding an :class:`Ahrs`. ``errors.enabled = False``
  (``adit mission --ideal``): a perfect IMU and the estimator is bypassed: the FCU reports
  the true attitude (a Mahony filter on a perfect IMU would still add its accelerometer-
  correction error during accelerations, and the ideal run is the regression reference).

Frames: world (x along the tunnel, y left, z up; the FCU's world is its own, its yaw drifts),
body FLU; quaternions (x, y, z, w); SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from domain.constants import GRAVITY_MPS2
from messages.rotation import quat_from_euler, quat_to_euler, quat_to_matrix
from sim.sensors.imu import ImuConfig


@dataclass(frozen=True)
class AhrsParams:
    """Gains of :class:`Ahrs`.

    ``kp_radps`` [rad/s]: accelerometer correction gain (the tilt converges with a time
    constant ~ 1 / kp); ``ki_radps2`` [rad/s^2 per rad]: gyro-bias integral gain;
    ``bias_max_radps``: the bias estimate is clipped to this per axis [rad/s];
    ``accel_gate_mps2``: no correction from a sample whose specific-force magnitude differs
    from the predicted one by more than this [m/s^2] (a touchdown, a bump, saturation);
    ``bias_learn_max_rad``: the bias integrates only while the tilt error ``|w_mes|`` is
    below this [rad]: a large error (a bad start, a crash) is corrected by ``kp`` alone, not
    wound into a bias the slow integral pole (``ki / kp``, ~20 s) then takes long to forget;
    ``max_dt_s``: a longer gap between samples re-initialises the filter from the next one.
    """

    kp_radps: float = 1.0
    ki_radps2: float = 0.05
    bias_max_radps: float = 0.1
    accel_gate_mps2: float = 2.0
    bias_learn_max_rad: float = 0.035
    max_dt_s: float = 0.1

    def __post_init__(self) -> None:
        if min(self.kp_radps, self.ki_radps2, self.bias_max_radps, self.bias_learn_max_rad) < 0:
            raise ValueError("kp_radps, ki_radps2, bias_max_radps and bias_learn_max_rad must "
                             "be >= 0")
        if self.accel_gate_mps2 <= 0 or self.max_dt_s <= 0:
            raise ValueError("accel_gate_mps2 and max_dt_s must be > 0")


class Ahrs:
    """Mahony complementary filter (see the module doc). Pure: samples in, attitude out."""

    def __init__(self, params: AhrsParams | None = None, initial_yaw_rad: float = 0.0) -> None:
        self.p = params or AhrsParams()
        self.initial_yaw_rad = float(initial_yaw_rad)
        """Heading taken at initialisation [rad] (no magnetometer: the start pad's heading)."""
        self.q_wb = np.array([0.0, 0.0, 0.0, 1.0])
        self.bias_b = np.zeros(3)
        """Estimated gyro bias [rad/s, body]."""
        self.t_ns: int | None = None
        self.initialised = False
        self.gated = 0
        """Samples whose accelerometer correction was skipped (``accel_gate_mps2``)."""

    def rate_b(self, gyro_b: np.ndarray) -> np.ndarray:
        """The gyro less the estimated bias [rad/s, body] (what the rate loop flies on)."""
        return np.asarray(gyro_b, dtype=float) - self.bias_b

    def _initialise(self, t_ns: int, f_b: np.ndarray) -> None:
        n = float(np.linalg.norm(f_b))
        roll = pitch = 0.0
        if n > 0.5 * GRAVITY_MPS2:  # level from the accelerometer (at rest on the pad)
            roll = math.atan2(float(f_b[1]), float(f_b[2]))
            pitch = math.atan2(-float(f_b[0]), math.hypot(float(f_b[1]), float(f_b[2])))
        self.q_wb = quat_from_euler(roll, pitch, self.initial_yaw_rad)
        self.t_ns = t_ns
        self.initialised = True

    def update(
        self,
        t_ns: int,
        gyro_b_radps: np.ndarray,
        accel_b_mps2: np.ndarray,
        acc_w_mps2: np.ndarray | None = None,
        force_w_mps2: np.ndarray | None = None,
    ) -> np.ndarray:
        """One IMU sample at ``t_ns`` [ns]: gyro [rad/s, FLU], specific force [m/s^2, FLU] and
        optionally the linear acceleration [m/s^2, world] and, with it, the specific force in
        the world filtered alike (``f_w``, see the module doc; None: ``f_b`` itself is the
        measured direction). Returns ``q_wb`` (x, y, z, w)."""
        gyro = np.asarray(gyro_b_radps, dtype=float)
        f_b = np.asarray(accel_b_mps2, dtype=float)
        if not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(f_b))):
            return self.q_wb.copy()  # a bad sample loses nothing
        if not self.initialised or self.t_ns is None:
            self._initialise(t_ns, f_b)
            return self.q_wb.copy()
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0.0:
            return self.q_wb.copy()
        if dt > self.p.max_dt_s:
            yaw = quat_to_euler(self.q_wb)[2]  # keep the heading: nothing else gives it
            self.initial_yaw_rad = yaw
            self._initialise(t_ns, f_b)
            return self.q_wb.copy()
        self.t_ns = t_ns
        # plain floats: this runs at the FCU's rate in the SITL process (numpy's per-call
        # overhead on 3-vectors was ~100 us a sample on the loaded two-core machine)
        p = self.p
        wx, wy, wz = (float(gyro[0] - self.bias_b[0]), float(gyro[1] - self.bias_b[1]),
                      float(gyro[2] - self.bias_b[2]))
        ax, ay, az = (0.0, 0.0, 0.0) if acc_w_mps2 is None else (
            float(acc_w_mps2[0]), float(acc_w_mps2[1]), float(acc_w_mps2[2]))
        ux, uy, uz = ax, ay, az + GRAVITY_MPS2
        fx, fy, fz = float(f_b[0]), float(f_b[1]), float(f_b[2])
        nf = math.sqrt(fx * fx + fy * fy + fz * fz)
        nu = math.sqrt(ux * ux + uy * uy + uz * uz)
        qx, qy, qz, qw = (float(v) for v in self.q_wb)
        if acc_w_mps2 is not None and force_w_mps2 is not None:
            # the measured direction is f_w brought into the body by this estimate (R^T f_w)
            gx, gy, gz = (float(force_w_mps2[0]), float(force_w_mps2[1]),
                          float(force_w_mps2[2]))
            tx, ty, tz = 2.0 * (-qy * gz + qz * gy), 2.0 * (-qz * gx + qx * gz), \
                2.0 * (-qx * gy + qy * gx)
            fx = gx + qw * tx + (-qy * tz + qz * ty)
            fy = gy + qw * ty + (-qz * tx + qx * tz)
            fz = gz + qw * tz + (-qx * ty + qy * tx)
            nf = math.sqrt(fx * fx + fy * fy + fz * fz)
        if nf > 1e-3 and nu > 1e-3 and abs(nf - nu) <= p.accel_gate_mps2:
            vx, vy, vz = fx / nf, fy / nf, fz / nf
            ux, uy, uz = ux / nu, uy / nu, uz / nu
            # v_hat = R^T u (the world "up" in the body): rotate u by the conjugate of q
            tx = 2.0 * (-qy * uz + qz * uy)
            ty = 2.0 * (-qz * ux + qx * uz)
            tz = 2.0 * (-qx * uy + qy * ux)
            hx = ux + qw * tx + (-qy * tz + qz * ty)
            hy = uy + qw * ty + (-qz * tx + qx * tz)
            hz = uz + qw * tz + (-qx * ty + qy * tx)
            ex, ey, ez = vy * hz - vz * hy, vz * hx - vx * hz, vx * hy - vy * hx  # v x v_hat
            wx, wy, wz = wx + p.kp_radps * ex, wy + p.kp_radps * ey, wz + p.kp_radps * ez
            if math.sqrt(ex * ex + ey * ey + ez * ez) < p.bias_learn_max_rad:
                b = self.bias_b - p.ki_radps2 * dt * np.array([ex, ey, ez])
                self.bias_b = np.clip(b, -p.bias_max_radps, p.bias_max_radps)
        else:
            self.gated += 1
        # q <- q * exp(w dt)
        rx, ry, rz = wx * dt, wy * dt, wz * dt
        th = math.sqrt(rx * rx + ry * ry + rz * rz)
        if th > 1e-12:
            k = math.sin(0.5 * th) / th
            bx, by, bz, bw = rx * k, ry * k, rz * k, math.cos(0.5 * th)
            qx, qy, qz, qw = (qw * bx + qx * bw + qy * bz - qz * by,
                              qw * by - qx * bz + qy * bw + qz * bx,
                              qw * bz + qx * by - qy * bx + qz * bw,
                              qw * bw - qx * bx - qy * by - qz * bz)
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        self.q_wb = np.array([qx / n, qy / n, qz / n, qw / n])
        return self.q_wb.copy()


@dataclass(frozen=True)
class FcuImuErrors:
    """The flight controller's IMU errors, on by default (``enabled = False``: a perfect IMU and
    the true attitude reported, ``adit mission --ideal``). 1-sigma values, per axis.

    Figures of the TDK InvenSense ICM-42688-P (the IMU of the Pixhawk 6C/6X and of many
    Cube/Holybro boards; datasheet DS-000347 rev 1.8, table 1 and 2), at the 250 Hz the SITL
    samples:

    * ``gyro_noise_density_radps_rthz``: 0.0028 deg/s/sqrt(Hz) (rate noise spectral density)
      = 4.9e-5 rad/s/sqrt(Hz);
    * ``gyro_bias_std_radps``: 0.1 deg/s = 1.75e-3 rad/s. The datasheet's initial zero-rate
      offset is +-0.5 deg/s; PX4 calibrates it away at rest (its gyro calibration) and what is
      left is the drift with temperature, +-0.005 deg/s/degC over the ~20 degC the board warms
      from boot to flight: 0.1 deg/s. The z part of it is the yaw drift (6 deg a minute).
    * ``gyro_random_walk_radps2_rthz``: not in the datasheet; 2e-5 rad/s^2/sqrt(Hz), the
      consumer-MEMS value of :class:`sim.sensors.imu.ImuConfig` (Kalibr's ADIS16448 figure);
    * ``accel_noise_density_mps2_rthz``: 70 ug/sqrt(Hz) (low-noise mode) = 6.9e-4
      m/s^2/sqrt(Hz);
    * ``accel_bias_std_mps2``: 5 mg = 0.049 m/s^2: the datasheet's zero-g offset is +-20 mg,
      PX4's six-position accelerometer calibration leaves a fraction of it;
    * ``accel_random_walk_mps3_rthz``: not in the datasheet; 3e-3, as ``ImuConfig``;
    * ``vibration_accel_std_mps2`` / ``vibration_gyro_std_radps``: motor/propeller vibration
      left after the vibration-damped mount and PX4's IMU low-pass filters (IMU_ACCEL_CUTOFF
      30 Hz, IMU_GYRO_CUTOFF 40 Hz): white, per sample, scaled by the motors' mean command
      over the hover command (none with the motors off). PX4's log-analysis guide calls
      accelerometer vibration of a few m/s^2 peak "good"; 0.5 m/s^2 / 0.01 rad/s 1 sigma is a
      well-mounted board.
    * ``initial_yaw_std_rad``: the heading the FCU takes at boot (no magnetometer in the tunnel:
      the start pad's surveyed heading, aligned by hand): 1 deg = 0.0175 rad.
    """

    enabled: bool = True
    gyro_noise_density_radps_rthz: float = 4.9e-5
    gyro_bias_std_radps: float = 1.75e-3
    gyro_random_walk_radps2_rthz: float = 2.0e-5
    accel_noise_density_mps2_rthz: float = 6.9e-4
    accel_bias_std_mps2: float = 0.049
    accel_random_walk_mps3_rthz: float = 3.0e-3
    vibration_accel_std_mps2: float = 0.5
    vibration_gyro_std_radps: float = 0.01
    initial_yaw_std_rad: float = 0.0175
    seed: int = 11
    """Seed of the unit's draws (biases, initial heading error) and of its noise."""

    def __post_init__(self) -> None:
        vals = (self.gyro_noise_density_radps_rthz, self.gyro_bias_std_radps,
                self.gyro_random_walk_radps2_rthz, self.accel_noise_density_mps2_rthz,
                self.accel_bias_std_mps2, self.accel_random_walk_mps3_rthz,
                self.vibration_accel_std_mps2, self.vibration_gyro_std_radps,
                self.initial_yaw_std_rad)
        if min(vals) < 0 or not all(math.isfinite(v) for v in vals):
            raise ValueError("FCU IMU error figures must be finite and >= 0")

    def imu_config(self, rate_hz: float) -> ImuConfig:
        """The :class:`ImuConfig` of these figures (noiseless when disabled)."""
        cfg = ImuConfig(rate_hz=rate_hz,
                        accel_noise_density=self.accel_noise_density_mps2_rthz,
                        accel_random_walk=self.accel_random_walk_mps3_rthz,
                        accel_bias_turn_on_std=self.accel_bias_std_mps2,
                        gyro_noise_density=self.gyro_noise_density_radps_rthz,
                        gyro_random_walk=self.gyro_random_walk_radps2_rthz,
                        gyro_bias_turn_on_std=self.gyro_bias_std_radps)
        return cfg if self.enabled else cfg.noiseless()


@dataclass(frozen=True)
class FcuAttitude:
    """What the FCU measures and estimates at one tick: ``q_wb`` its attitude estimate
    (x, y, z, w), ``omega_b`` the bias-corrected gyro [rad/s, FLU], ``specific_force_b`` the
    accelerometer [m/s^2, FLU]; ``gyro_bias_true_b`` the IMU's true gyro bias (evaluation)."""

    q_wb: np.ndarray
    omega_b: np.ndarray
    specific_force_b: np.ndarray
    gyro_bias_true_b: np.ndarray


@dataclass
class FcuImuModel:
    """The FCU's IMU and estimator, fed from the truth (simulator side; see the module doc)."""

    errors: FcuImuErrors = field(default_factory=FcuImuErrors)
    ahrs: AhrsParams = field(default_factory=AhrsParams)
    rate_hz: float = 250.0
    accel_lpf_tau_s: float = 0.1
    """Low-pass time constant of the linear acceleration the estimator is aided with (the
    derivative of the FCU's velocity estimate, :meth:`observe_velocity`) and of the specific
    force in the world it is set against (the same filter: :class:`Ahrs`'s ``f_w``) [s]."""

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.errors.seed)
        self.imu_config = cfg = self.errors.imu_config(self.rate_hz)
        # the unit's turn-on biases (as sim.sensors.imu.Imu draws them), then a random walk
        self.accel_bias = cfg.accel_bias_turn_on_std * rng.standard_normal(3)
        self.gyro_bias = cfg.gyro_bias_turn_on_std * rng.standard_normal(3)
        self.initial_yaw_error_rad = self.errors.initial_yaw_std_rad * float(
            rng.standard_normal()) if self.errors.enabled else 0.0
        """The error of the heading the FCU boots with [rad]."""
        self._rng = rng
        self._z = np.empty((0, 18))
        self._k = 0
        self.filter: Ahrs | None = None
        self._t_ns: int | None = None
        self._vel: tuple[int, np.ndarray] | None = None
        self._acc_w = np.zeros(3)
        self._force_w = np.array([0.0, 0.0, GRAVITY_MPS2])
        self._f_w_last: np.ndarray | None = None  # R_hat f_b of the last sample [m/s^2, world]
        self._acc_valid = False
        self._on_ground = False

    def observe_velocity(self, t_ns: int, vel_w_mps: np.ndarray | None,
                         on_ground: bool = False) -> None:
        """The FCU's velocity estimate [m/s, world] after a tick (None: its local position is
        not valid) and whether its land detector has the vehicle on the ground.

        On the ground the vehicle does not accelerate: the next samples are aided with
        ``a_w = 0``, the accelerometer alone levels the estimate (to its bias over g). The
        velocity is not used there: the NUC's estimate it follows is propagated with this very
        attitude, so its derivative carries the tilt error back, and nothing but the NUC's
        corrections tells the two apart. With the vehicle still, those are weak: on the pad
        before take-off a 30 m flight's FCU tilt error swung between -1.2 and +2.4 deg with a
        3-4 s period, the NUC's estimate 0.3 m and 0.4 m/s off with it.

        In the air its derivative, low-passed, is the linear acceleration the next samples'
        attitude estimate is aided with: the NUC's vision corrects that velocity, so a tilt
        error shows in it. The last sample's specific force, rotated into the world by the
        estimate, goes through the same filter (:class:`Ahrs`'s ``f_w``): the velocity was
        propagated with it, so the two agree but for the aiding's corrections. Unknown (no
        aiding) while there is none."""
        self._on_ground = on_ground
        if on_ground or vel_w_mps is None or self._f_w_last is None:
            self._vel, self._acc_valid = None, False
            return
        v = np.asarray(vel_w_mps, dtype=float).copy()
        if self._vel is not None and t_ns > self._vel[0]:
            dt = (t_ns - self._vel[0]) * 1e-9
            k = min(dt / self.accel_lpf_tau_s, 1.0)
            self._acc_w = self._acc_w + k * ((v - self._vel[1]) / dt - self._acc_w)
            self._force_w = self._force_w + k * (self._f_w_last - self._force_w)
            self._acc_valid = True
        elif self._vel is None:
            # start both filters on one consistent pair: no error to begin with
            self._force_w = self._f_w_last.copy()
            self._acc_w = self._force_w - np.array([0.0, 0.0, GRAVITY_MPS2])
        self._vel = (t_ns, v)

    def _draws(self) -> np.ndarray:
        """18 standard normals for one sample (noise, vibration, bias walk of each sensor),
        drawn in blocks (fixed order: deterministic)."""
        if self._k >= len(self._z):
            self._z = self._rng.standard_normal((1024, 18))
            self._k = 0
        z = self._z[self._k]
        self._k += 1
        return z

    def sample(
        self,
        t_ns: int,
        q_wb_true: np.ndarray,
        omega_b_true: np.ndarray,
        specific_force_b_true: np.ndarray,
        motor_ratio: float = 0.0,
    ) -> FcuAttitude:
        """The IMU sample and attitude estimate at ``t_ns`` from the true attitude, body rate
        [rad/s] and specific force [m/s^2]; ``motor_ratio``: the motors' mean command over
        the hover command (vibration scale). The estimator is aided with the acceleration
        of :meth:`observe_velocity`.

        The IMU model is :class:`sim.sensors.imu.Imu`'s (white noise of the densities over
        ``dt``, turn-on bias plus random walk, saturation), written for one sample a tick."""
        e, cfg = self.errors, self.imu_config
        q_true = np.asarray(q_wb_true, dtype=float)
        dt = 1.0 / self.rate_hz if self._t_ns is None or t_ns <= self._t_ns \
            else (t_ns - self._t_ns) * 1e-9
        self._t_ns = t_ns
        gyro = np.asarray(omega_b_true, dtype=float)
        acc = np.asarray(specific_force_b_true, dtype=float)
        bias_g = self.gyro_bias.copy()
        if e.enabled:
            z = self._draws()
            sq = math.sqrt(dt)
            vib = max(float(motor_ratio), 0.0)
            acc = (acc + self.accel_bias + (cfg.accel_noise_density / sq) * z[0:3]
                   + (e.vibration_accel_std_mps2 * vib) * z[6:9])
            gyro = (gyro + bias_g + (cfg.gyro_noise_density / sq) * z[3:6]
                    + (e.vibration_gyro_std_radps * vib) * z[9:12])
            self.accel_bias = self.accel_bias + (cfg.accel_random_walk * sq) * z[12:15]
            self.gyro_bias = self.gyro_bias + (cfg.gyro_random_walk * sq) * z[15:18]
            acc = np.clip(acc, -cfg.accel_range_mps2, cfg.accel_range_mps2)
            gyro = np.clip(gyro, -cfg.gyro_range_radps, cfg.gyro_range_radps)
        else:
            return FcuAttitude(q_true.copy(), gyro.copy(), acc.copy(), bias_g)
        if self.filter is None:
            self.filter = Ahrs(self.ahrs, quat_to_euler(q_true)[2] + self.initial_yaw_error_rad)
        if self._acc_valid:
            q = self.filter.update(t_ns, gyro, acc, self._acc_w, self._force_w)
        elif self._on_ground:
            q = self.filter.update(t_ns, gyro, acc, np.zeros(3))
        else:
            q = self.filter.update(t_ns, gyro, acc)
        self._f_w_last = quat_to_matrix(q) @ acc
        return FcuAttitude(q, self.filter.rate_b(gyro), acc, bias_g)
