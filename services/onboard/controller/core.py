"""Linear MPC position controller core: full-state reference -> body rates + collective thrust.

Pure: no bus, no clock reads, no logging. :meth:`ControllerCore.step` takes a
:class:`ControllerInput` (the tick time, the latest :class:`~messages.state.StateEstimate` and the
tracker's :class:`~messages.navigation.Reference`) and returns a :class:`ControllerOutput` holding
the :class:`~messages.control.AttitudeRateThrust` command (100 Hz) and a
:class:`ControllerStatus`.

MPC formulation (world frame, x along the tunnel, z up)
-------------------------------------------------------
* State ``x = [p, v]`` (6), input ``u = a`` (3): the acceleration produced by the thrust, gravity
  removed (``m a = T z_b - m g e_z``). Exact double-integrator discretisation at ``dt = 0.01 s``
  with a constant disturbance acceleration ``d`` (drag, thrust-model error) estimated online:
  ``p+ = p + dt v + dt^2/2 (u + d)``, ``v+ = v + dt (u + d)``.
* Cost over ``N`` steps: ``sum (x_k - r_k)' Q (x_k - r_k) + (x_N - r_N)' Q_N (x_N - r_N)
  + sum (u_k - a_ref_k)' R (u_k - a_ref_k) + sum (u_k - u_{k-1})' S (u_k - u_{k-1})
  + sum (rho1 s_k + rho2 s_k^2)``; ``Q_N`` is the discrete-time LQR cost-to-go (DARE), so the
  short horizon behaves like an infinite one; ``u_{-1}`` is the previous command.
* Hard input constraints per step: tilt ``|a_xy| <= tan(tilt_max) (a_z + g)`` as an inscribed
  polygon of ``n_poly`` half-planes (linear, conservative by ``cos(pi / n_poly)``); collective
  thrust ``T_min / m - g <= a_z <= T_max cos(tilt_max) / m - g`` (so ``|a + g|`` stays within
  ``[T_min, T_max] / m`` at any admissible tilt).
* Soft state constraints (slack ``s_k >= 0``): vertical speed ``-vz_down <= v_z <= vz_up`` and
  horizontal speed ``|v_xy| <= vxy_max`` (polygon), so a state already outside them never makes
  the QP infeasible.
* Sparse QP (states and inputs as variables) solved by OSQP: set up once; each tick only ``q``
  and the bounds of the initial-state / disturbance rows change, and the solver warm-starts from
  the previous solution.

Command
-------
``u_0`` -> thrust vector ``f = u_0 + g e_z`` (projected once more onto the tilt/thrust set) ->
desired attitude (body z along ``f``, heading from the reference) -> body rates by a quaternion
P law plus a differential-flatness feed-forward from the reference jerk and heading rate;
collective thrust ``m f . z_b`` normalised by the airframe's full thrust (hover ~0.34 for the
T650). Invalid input (None/NaN), a failed or infeasible solve, or a non-finite solution give a
safe hover command (level the current heading, hover thrust), its status saying why.
"""

from __future__ import annotations

import bisect
import collections
import contextlib
import enum
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp
from osqp.interface import SolverStatus

from domain.constants import GRAVITY_MPS2
from domain.vehicle import AirframeParams
from messages.control import AttitudeRateThrust
from messages.navigation import Reference
from messages.rotation import matrix_to_quat as rotmat_to_quat
from messages.rotation import quat_from_rotvec, quat_mul
from messages.rotation import quat_to_matrix as quat_to_rotmat
from messages.state import StateEstimate

_ACCEPT = (int(SolverStatus.OSQP_SOLVED), int(SolverStatus.OSQP_SOLVED_INACCURATE))
_DEGRADED = (int(SolverStatus.OSQP_MAX_ITER_REACHED), int(SolverStatus.OSQP_TIME_LIMIT_REACHED))


def _default_airframe() -> AirframeParams:
    return AirframeParams()


@dataclass(frozen=True)
class ControllerParams:
    """MPC weights, limits and the thrust model (defaults: the T650 of :mod:`domain.vehicle`)."""

    airframe: AirframeParams = field(default_factory=_default_airframe)
    """Mass and full thrust come from here (``thrust_norm = T / (4 thrust_max_n)``)."""
    rate_hz: float = 100.0
    horizon: int = 30
    """Steps of ``1 / rate_hz`` in the prediction horizon."""
    q_pos: tuple[float, float, float] = (60.0, 60.0, 80.0)
    q_vel: tuple[float, float, float] = (12.0, 12.0, 14.0)
    r_acc: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Weight on the deviation from the reference acceleration (feed-forward)."""
    s_dacc: tuple[float, float, float] = (0.5, 0.5, 0.5)
    """Weight on the change of acceleration between steps (smoothness, attitude lag)."""
    slack_lin: float = 1000.0
    slack_quad: float = 100.0
    tilt_max_rad: float = math.radians(35.0)
    thrust_min_norm: float = 0.08
    thrust_max_norm: float = 0.9
    vz_up_mps: float = 1.5
    vz_down_mps: float = 1.0
    vxy_max_mps: float = 4.0
    """Horizontal speed limit (soft); ``inf`` drops those rows."""
    n_poly: int = 8
    """Half-planes approximating the tilt and horizontal-speed circles."""
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)
    """Attitude P gains [1/s] (roll, pitch, yaw) of the rate law."""
    rate_max_radps: tuple[float, float, float] = (3.5, 3.5, 2.0)
    vertical_priority: bool = True
    """Collective thrust ``m f_z / z_b,z`` (keeps the commanded vertical acceleration while the
    attitude lags) instead of ``m f . z_b`` (the demand projected on the current body z)."""
    flatness_ff: bool = True
    """Add the body-rate feed-forward of the reference jerk and heading rate."""
    jerk_horizon_s: float = 0.1
    """Extrapolate the reference with its jerk for at most this long, then at constant
    acceleration (a single Reference carries no more of the future)."""
    max_pos_err_m: float = 1.0
    """Reference governor: when the reference is further than this from the estimate, the whole
    horizon is shifted toward the vehicle so that it is this far. A short horizon with an LQR
    terminal cost would otherwise trade the (soft) speed limits for a large position error."""
    dist_gain: float = 0.0
    """Per-estimate gain of the disturbance-acceleration observer (0 disables it). Off by
    default: in the closed loop of the cores it takes out the drag (0.01 gives < 2 cm ramp
    error), but in the full process stack it destabilised the loop (0.01: a lateral limit
    cycle of +-0.8 m, +-25 deg roll at 3 m/s; 0.002: a vertical runaway 8 s into the flight).

    Why (issue 11): its residual is the estimate's velocity change minus the thrust
    acceleration *at the estimated attitude*, ``T/m R(q_est) e_z``. The attitude reaches the
    NUC over MAVLink tens of milliseconds after the IMU-driven velocity, and (now) carries the
    FCU's own estimation error: every attitude error ``delta`` is a phantom acceleration
    ``g delta`` sideways (and ``T/m sin(tilt) delta`` vertically in a tilted manoeuvre). With
    the latency the phantom is proportional to the roll rate, so the observer, a 1 s low-pass
    of it fed back through the MPC, becomes a lagged rate feedback that drives the lateral
    loop into a limit cycle; in z it integrates the tilted-manoeuvre phantom into seconds of
    wrong offset (the runaway). In the closed loop of the cores the attitude is exact and on
    time, so none of this showed there (tests/harness: a 50 ms late attitude alone turns a
    clean 3 m/s flight with gain 0.002 into a 0.4 m vertical excursion lasting 15 s).

    The fix is at that cause: what a mass or thrust mismatch changes (battery sag, payload)
    is the thrust's *magnitude*, and the magnitude of the measured specific force
    ``|dv/dt + g e_z|`` does not depend on the attitude at all: :attr:`thrust_adapt_tau_s`
    estimates the thrust scale from it, on by default. The drag (the only other steady
    disturbance) is left as a 5-10 cm along-track lag at 3 m/s."""
    dist_max_mps2: float = 3.0
    thrust_adapt_tau_s: float = 2.0
    """Time constant of the thrust-scale estimate ``eta`` [s] (0: off, ``eta = 1``): the ratio
    of the measured specific-force magnitude (the estimate's velocity change over
    ``thrust_adapt_window_s``, gravity added back) to the commanded one (``T_cmd / m``),
    low-passed. The commanded thrust is divided by ``eta``: integral action on the thrust
    model (zero steady-state height error under a mass or thrust-coefficient mismatch),
    independent of the attitude estimate (see :attr:`dist_gain` for why that matters)."""
    thrust_adapt_window_s: float = 0.1
    """Baseline of the velocity difference [s] (differentiating 100 Hz estimates tick by tick
    turns every UWB / LiDAR correction step of the EKF into an acceleration spike)."""
    thrust_scale_bounds: tuple[float, float] = (0.8, 1.25)
    """``eta`` is clipped to this range."""
    thrust_adapt_min_height_m: float = 0.3
    """``eta`` is only learned this far above the lowest height the estimate has had (the
    floor): on the ground the floor, not the thrust, holds the vehicle up, and the ratio would
    wind up to ``g m / T`` (a take-off that then never comes)."""
    predict_estimate: bool = True
    """Carry the estimate from its stamp to the tick time (at most ``max_predict_s``) with the
    accelerations the vehicle had meanwhile (thrust at its attitude + the disturbance): over
    the bus the estimate arrives tens of milliseconds late, and the loop without this goes into
    a lateral limit cycle at ~40 ms (measured in the closed-loop harness)."""
    max_predict_s: float = 0.15
    actuation_delay_s: float = 0.0
    """Known delay from command to thrust (link + flight controller) [s]: the MPC plans from
    the state predicted that far ahead with the commands already sent."""
    ref_timeout_s: float = 0.5
    """A reference older than this (or an estimate) is invalid -> hover fallback."""
    max_iter: int = 200
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    warm_start: bool = True
    osqp_settings: tuple[tuple[str, object], ...] = ()
    """Extra OSQP settings as (name, value) pairs (override the ones above)."""

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError("rate_hz must be positive")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def thrust_full_n(self) -> float:
        """Collective thrust at ``thrust_norm = 1`` [N]."""
        return 4.0 * self.airframe.thrust_max_n

    @property
    def hover_thrust_norm(self) -> float:
        return self.airframe.weight_n / self.thrust_full_n

    @property
    def az_min_mps2(self) -> float:
        return self.thrust_min_norm * self.thrust_full_n / self.airframe.mass_kg - GRAVITY_MPS2

    @property
    def az_max_mps2(self) -> float:
        f = self.thrust_max_norm * self.thrust_full_n / self.airframe.mass_kg
        return f * math.cos(self.tilt_max_rad) - GRAVITY_MPS2


@dataclass(frozen=True)
class ReferenceHorizon:
    """The planned reference at ``t_ns + k dt`` for ``k = 0..N`` (world frame): ``pos`` /
    ``vel`` / ``acc`` / ``jerk`` (N+1, 3) [m, m/s, m/s^2, m/s^3], ``heading`` / ``heading_rate``
    (N+1,) [rad, rad/s]; e.g. an in-process tracker's preview, instead of extrapolating one
    reference sample."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray
    heading: np.ndarray
    heading_rate: np.ndarray


@dataclass(frozen=True)
class ControllerInput:
    """One tick at ``t_ns``: the latest estimate and reference (None: none usable, e.g. stale,
    which gives the hover fallback) and optionally the reference's whole ``horizon``."""

    t_ns: int
    estimate: StateEstimate | None
    reference: Reference | None
    horizon: ReferenceHorizon | None = None


class ControllerStatus(enum.Enum):
    """What a tick's command is (the output's status)."""

    OK = "ok"
    """The MPC's command (the QP solved)."""
    SOLVER_DEGRADED = "solver_degraded"
    """The MPC's command from a QP accepted but not converged (iteration or time limit)."""
    NO_ESTIMATE = "no_estimate"
    NO_REFERENCE = "no_reference"
    INVALID_ESTIMATE = "invalid_estimate"
    INVALID_REFERENCE = "invalid_reference"
    STALE_REFERENCE = "stale_reference"
    INVALID_HORIZON = "invalid_horizon"
    SOLVER_FAILED = "solver_failed"
    """Bad bounds, a solver error, an infeasible / failed solve or a non-finite solution."""


_MPC = (ControllerStatus.OK, ControllerStatus.SOLVER_DEGRADED)


@dataclass(frozen=True)
class ControllerOutput:
    """One controller tick."""

    command: AttitudeRateThrust
    status: ControllerStatus
    """Whether ``command`` is the MPC's or the safe hover fallback, and why."""
    reason: str
    """"" when fine; else why (invalid input, solver status, ...)."""
    acc_cmd_w: tuple[float, float, float]
    """Commanded thrust acceleration (gravity removed), world [m/s^2]."""
    q_des_wb: tuple[float, float, float, float]
    solver_status: str
    """OSQP status string ("" when not solved)."""
    iterations: int
    solve_time_s: float
    """OSQP's own solve time (its internal timer) [s]."""
    dist_w_mps2: tuple[float, float, float]
    """Current disturbance-acceleration estimate [m/s^2]."""
    predicted_xv_w: np.ndarray | None = field(default=None, compare=False, repr=False)
    """The MPC's predicted states ``[p, v]`` (N+1, 6) [m, m/s, world] at ``predicted_t_ns +
    k dt_s``, row 0 the state it planned from: a read-only view of this tick's QP solution (no
    copy; OSQP returns a new solution array per solve, so the view stays valid). None for the
    hover fallback."""
    predicted_acc_w: np.ndarray | None = field(default=None, compare=False, repr=False)
    """The planned thrust accelerations ``u_k`` (N, 3) [m/s^2, world, gravity removed] over
    each step (row 0 before the tilt/thrust projection that gives ``acc_cmd_w``); read-only
    view like ``predicted_xv_w``; None for the hover fallback."""
    predicted_t_ns: int = 0
    """Time of the prediction's state 0 [ns]: the tick time plus ``actuation_delay_s``."""

    @property
    def fallback(self) -> bool:
        """True: the safe hover command replaced the MPC output (see ``status``, ``reason``)."""
        return self.status not in _MPC


# --------------------------------------------------------------------------------------------
# attitude helpers
# --------------------------------------------------------------------------------------------


def attitude_from_thrust_dir(z_b_w: np.ndarray, yaw: float) -> np.ndarray:
    """Attitude (x, y, z, w) with body z along unit ``z_b_w`` and heading ``yaw``."""
    x_c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y_b = np.cross(z_b_w, x_c)
    n = float(np.linalg.norm(y_b))
    y_b = np.array([-math.sin(yaw), math.cos(yaw), 0.0]) if n < 1e-6 else y_b / n
    x_b = np.cross(y_b, z_b_w)
    return rotmat_to_quat(np.column_stack([x_b, y_b, z_b_w]))


def _quat_err_vec(q: np.ndarray, q_d: np.ndarray) -> np.ndarray:
    """``2 * vec(q^-1 q_d)`` with the short-way sign: the rotation from q to q_d, body frame."""
    x1, y1, z1, w1 = -q[0], -q[1], -q[2], q[3]
    x2, y2, z2, w2 = q_d
    e = np.array(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )
    w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    return 2.0 * e if w >= 0.0 else -2.0 * e


def _yaw_of(q: np.ndarray) -> float:
    x, y, z, w = (float(c) for c in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _finite(*arrs: object) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(a, dtype=float)))) for a in arrs)


# --------------------------------------------------------------------------------------------
# the controller
# --------------------------------------------------------------------------------------------


class ControllerCore:
    """Linear MPC on the translational dynamics + attitude law (see module doc)."""

    def __init__(self, params: ControllerParams | None = None) -> None:
        self.p = params or ControllerParams()
        self._build()
        self._reset()

    # ---------------------------------------------------------------- setup

    def _build(self) -> None:
        p = self.p
        n = p.horizon
        if n < 2:
            raise ValueError("horizon must be >= 2")
        if p.az_min_mps2 >= p.az_max_mps2:
            raise ValueError("thrust limits leave no vertical acceleration range")
        dt = p.dt_s
        a1 = np.array([[1.0, dt], [0.0, 1.0]])
        b1 = np.array([[0.5 * dt * dt], [dt]])
        # state order [px, py, pz, vx, vy, vz]
        ad = np.kron(a1, np.eye(3))
        bd = np.kron(b1, np.eye(3))
        self._ad, self._bd = ad, bd
        q = np.diag([*p.q_pos, *p.q_vel])
        r = np.diag(p.r_acc)
        s = np.diag(p.s_dacc)
        qn = scipy.linalg.solve_discrete_are(ad, bd, q, r)
        self._q, self._r, self._s, self._qn = q, r, s, qn

        nx, nu = 6, 3
        self._nxv = nx * (n + 1)
        self._nuv = nu * n
        nsv = n
        self._nz = self._nxv + self._nuv + nsv
        iu = self._nxv  # first input index
        isl = self._nxv + self._nuv

        # ---- cost
        blocks = [np.zeros((nx, nx))] + [q] * (n - 1) + [qn]
        px = sp.block_diag(blocks)
        d = sp.diags(
            [np.r_[2.0 * np.ones(n - 1), 1.0], -np.ones(n - 1), -np.ones(n - 1)], [0, 1, -1]
        )
        pu = sp.kron(sp.eye(n), r) + sp.kron(d, s)
        ps = sp.eye(nsv) * p.slack_quad
        self._P = sp.block_diag([px, pu, ps], format="csc")
        self._q_lin = np.zeros(self._nz)
        self._q_lin[isl:] = p.slack_lin

        # ---- constraints
        rows: list[sp.spmatrix] = []
        lo: list[np.ndarray] = []
        hi: list[np.ndarray] = []
        # dynamics: x0 = x_init ; x_{k+1} - A x_k - B u_k = B d
        ax = sp.kron(sp.eye(n + 1), -sp.eye(nx)) + sp.kron(sp.eye(n + 1, k=-1), ad)
        bu = sp.kron(sp.vstack([sp.csc_matrix((1, n)), sp.eye(n)]), bd)
        rows.append(sp.hstack([ax, bu, sp.csc_matrix((nx * (n + 1), nsv))]))
        self._n_eq = nx * (n + 1)
        lo.append(np.zeros(self._n_eq))
        hi.append(np.zeros(self._n_eq))

        kp = p.n_poly
        ang = 2.0 * math.pi * np.arange(kp) / kp
        cs = np.column_stack([np.cos(ang), np.sin(ang)])
        shrink = math.cos(math.pi / kp)
        tan_t = math.tan(p.tilt_max_rad) * shrink
        # tilt: c . u_xy - tan_t u_z <= tan_t g
        tilt_row = sp.csc_matrix(np.column_stack([cs, -tan_t * np.ones(kp)]))
        rows.append(
            sp.hstack(
                [
                    sp.csc_matrix((kp * n, self._nxv)),
                    sp.kron(sp.eye(n), tilt_row),
                    sp.csc_matrix((kp * n, nsv)),
                ]
            )
        )
        lo.append(np.full(kp * n, -np.inf))
        hi.append(np.full(kp * n, tan_t * GRAVITY_MPS2))
        # vertical acceleration (thrust) box
        uz = sp.csc_matrix(np.array([[0.0, 0.0, 1.0]]))
        rows.append(
            sp.hstack(
                [sp.csc_matrix((n, self._nxv)), sp.kron(sp.eye(n), uz), sp.csc_matrix((n, nsv))]
            )
        )
        lo.append(np.full(n, p.az_min_mps2))
        hi.append(np.full(n, p.az_max_mps2))
        # soft vertical speed on x_1..x_N: vz + s >= -down ; vz - s <= up
        sel = sp.hstack([sp.csc_matrix((n, 1)), sp.eye(n)])  # picks x_1..x_N blocks
        vz = sp.csc_matrix(np.array([[0, 0, 0, 0, 0, 1.0]]))
        vz_rows = sp.kron(sel, vz)
        rows.append(sp.hstack([vz_rows, sp.csc_matrix((n, self._nuv)), sp.eye(n)]))
        lo.append(np.full(n, -p.vz_down_mps))
        hi.append(np.full(n, np.inf))
        rows.append(sp.hstack([vz_rows, sp.csc_matrix((n, self._nuv)), -sp.eye(n)]))
        lo.append(np.full(n, -np.inf))
        hi.append(np.full(n, p.vz_up_mps))
        # soft horizontal speed polygon
        if math.isfinite(p.vxy_max_mps):
            vrow = sp.csc_matrix(np.column_stack([np.zeros((kp, 3)), cs, np.zeros(kp)]))
            rows.append(
                sp.hstack(
                    [
                        sp.kron(sel, vrow),
                        sp.csc_matrix((kp * n, self._nuv)),
                        -sp.kron(sp.eye(n), np.ones((kp, 1))),
                    ]
                )
            )
            lo.append(np.full(kp * n, -np.inf))
            hi.append(np.full(kp * n, p.vxy_max_mps * shrink))
        # slack >= 0
        rows.append(sp.hstack([sp.csc_matrix((nsv, self._nxv + self._nuv)), sp.eye(nsv)]))
        lo.append(np.zeros(nsv))
        hi.append(np.full(nsv, np.inf))

        self._A = sp.vstack(rows, format="csc")
        self._l = np.concatenate(lo)
        self._u = np.concatenate(hi)
        self._iu = iu
        self._solver = osqp.OSQP()
        settings = {
            "verbose": False,
            "warm_starting": p.warm_start,
            "polishing": False,
            "max_iter": p.max_iter,
            "eps_abs": p.eps_abs,
            "eps_rel": p.eps_rel,
            "check_termination": 5,
            "adaptive_rho": True,
            "adaptive_rho_interval": 25,
        }
        settings.update(dict(p.osqp_settings))
        self._solver.setup(
            self._P, self._q_lin.copy(), self._A, self._l.copy(), self._u.copy(), **settings
        )
        # reference-dependent parts of q: q_x = -Q r_k (k = 1..N), q_u = -R a_ref_k - S u_prev
        self._qblocks = np.stack([q] * (n - 1) + [qn])  # (N, 6, 6)

    def _reset(self) -> None:
        """Forget the previous command, the disturbance estimate and the warm start."""
        self._u_prev = np.zeros(3)
        self._a_thrust = np.zeros(3)
        self._d_hat = np.zeros(3)
        self._eta = 1.0
        self._eta_ref: tuple[int, np.ndarray] | None = None
        self._z_min: float | None = None
        self._thr: collections.deque[tuple[int, float]] = collections.deque(maxlen=64)
        self._prev_xv: np.ndarray | None = None
        self._prev_t_ns: int | None = None
        # (tick t_ns, thrust acceleration at the attitude then, commanded acceleration,
        # commanded body rates)
        self._hist: collections.deque[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = (
            collections.deque(maxlen=64))
        self._hist_t: collections.deque[int] = collections.deque(maxlen=64)

    @property
    def solver(self) -> osqp.OSQP:
        """The OSQP instance (exposed for tests and diagnostics)."""
        return self._solver

    @property
    def dist_estimate(self) -> np.ndarray:
        return self._d_hat.copy()

    @property
    def thrust_scale(self) -> float:
        """The thrust-scale estimate ``eta`` (true over modelled specific force)."""
        return self._eta

    # ---------------------------------------------------------------- reference horizon

    def reference_horizon(
        self, t_ns: int, ref: Reference
    ) -> tuple[np.ndarray, np.ndarray, float, float]:
        """States ``r_k`` (N+1, 6) for ``t_ns + k dt``, accelerations (N+1, 3), heading and
        heading rate at ``t_ns``, extrapolated from one reference sample (jerk for at most
        ``jerk_horizon_s``, then constant acceleration)."""
        p = self.p
        n = p.horizon
        tau = max(0.0, (t_ns - ref.t_ns) * 1e-9) + p.dt_s * np.arange(n + 1)
        p0, v0 = np.asarray(ref.pos_w_m), np.asarray(ref.vel_w_mps)
        a0, j0 = np.asarray(ref.acc_w_mps2), np.asarray(ref.jerk_w_mps3)
        tj = np.minimum(tau, p.jerk_horizon_s)[:, None]
        tc = tau[:, None] - tj
        # constant jerk over [0, tj], then constant acceleration a1 over [tj, tau]
        a1 = a0 + j0 * tj
        v1 = v0 + a0 * tj + 0.5 * j0 * tj**2
        p1 = p0 + v0 * tj + 0.5 * a0 * tj**2 + j0 * tj**3 / 6.0
        pos = p1 + v1 * tc + 0.5 * a1 * tc**2
        vel = v1 + a1 * tc
        heading = ref.heading_rad + ref.heading_rate_radps * float(tau[0])
        return np.hstack([pos, vel]), a1, heading, ref.heading_rate_radps

    # ---------------------------------------------------------------- the tick

    def step(self, inp: ControllerInput) -> ControllerOutput:
        """One 100 Hz tick. ``inp.horizon`` (optional, N+1 samples from ``t_ns``) replaces the
        extrapolation of ``inp.reference``."""
        p = self.p
        t_ns, estimate, reference, horizon = inp.t_ns, inp.estimate, inp.reference, inp.horizon
        if estimate is None:
            return self._hover(t_ns, estimate, ControllerStatus.NO_ESTIMATE, "no estimate")
        if reference is None:
            return self._hover(t_ns, estimate, ControllerStatus.NO_REFERENCE, "no reference")
        pos = np.asarray(estimate.pos_w_m, dtype=float)
        vel = np.asarray(estimate.vel_w_mps, dtype=float)
        q = np.asarray(estimate.q_wb, dtype=float)
        if not _finite(pos, vel, q, estimate.omega_b_radps) or np.linalg.norm(q) < 0.5:
            self._prev_xv = None
            return self._hover(t_ns, estimate, ControllerStatus.INVALID_ESTIMATE,
                               "invalid estimate")
        ref_vals = (
            *reference.pos_w_m,
            *reference.vel_w_mps,
            *reference.acc_w_mps2,
            *reference.jerk_w_mps3,
            reference.heading_rad,
            reference.heading_rate_radps,
        )
        if not _finite(ref_vals):
            return self._hover(t_ns, estimate, ControllerStatus.INVALID_REFERENCE,
                               "invalid reference")
        if abs(t_ns - reference.t_ns) * 1e-9 > p.ref_timeout_s:
            return self._hover(t_ns, estimate, ControllerStatus.STALE_REFERENCE,
                               "stale reference")

        if horizon is not None:
            rx = np.hstack([horizon.pos, horizon.vel])
            ra = np.asarray(horizon.acc)
            heading = float(horizon.heading[0])
            heading_rate = float(horizon.heading_rate[0])
            jerk_ref = np.asarray(horizon.jerk[0])
            if rx.shape[0] < p.horizon + 1 or not _finite(rx, ra, heading, heading_rate):
                return self._hover(t_ns, estimate, ControllerStatus.INVALID_HORIZON,
                                   "invalid horizon")
        else:
            rx, ra, heading, heading_rate = self.reference_horizon(t_ns, reference)
            jerk_ref = np.asarray(reference.jerk_w_mps3)

        x_est = np.hstack([pos, vel])
        self._update_disturbance(estimate.t_ns, x_est)
        self._update_thrust_scale(estimate.t_ns, x_est)
        x0 = x_est
        q_now = q / np.linalg.norm(q)
        if p.predict_estimate:
            age = min(max(t_ns - estimate.t_ns, 0), round(p.max_predict_s * 1e9))
            x0 = self._predict(x0, t_ns - age, t_ns, commanded=False)
            q_now = self._predict_attitude(q_now, t_ns - age, t_ns)
        if p.actuation_delay_s > 0.0:
            t_plan = t_ns + round(p.actuation_delay_s * 1e9)
            x0 = self._predict(x0, t_ns, t_plan, commanded=True)
            if horizon is None:
                rx, ra, heading, heading_rate = self.reference_horizon(t_plan, reference)
        pos = x0[:3]
        e0 = rx[0, :3] - pos
        en = float(np.linalg.norm(e0))
        if en > p.max_pos_err_m:
            rx = rx.copy()
            rx[:, :3] -= e0 * (1.0 - p.max_pos_err_m / en)
        sol, status, iters, stime, reason = self._solve(x0, rx, ra)
        if sol is None:
            return self._hover(t_ns, estimate, ControllerStatus.SOLVER_FAILED, reason, status,
                               iters, stime)
        t_plan = t_ns + round(p.actuation_delay_s * 1e9) if p.actuation_delay_s > 0.0 else t_ns
        return self._command(t_ns, q_now, sol, heading, heading_rate, jerk_ref, status, iters,
                             stime, reason, t_plan)

    # ---------------------------------------------------------------- internals

    def _remember(self, t_ns: int, u_applied: np.ndarray, rates: np.ndarray) -> None:
        if self._hist_t and t_ns <= self._hist_t[-1]:  # time went back (a replay): start over
            self._hist.clear()
            self._hist_t.clear()
            self._thr.clear()
        self._hist.append((t_ns, self._a_thrust.copy(), u_applied.copy(), rates.copy()))
        self._hist_t.append(t_ns)

    def _entry_at(self, t_ns: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """The history entry of the latest tick at or before ``t_ns`` (the oldest before it)."""
        i = bisect.bisect_right(self._hist_t, t_ns) - 1
        return self._hist[max(i, 0)]

    def _steps(self, t_from: int, t_to: int) -> Iterator[tuple[int, int]]:
        """``(t, dt_ns)`` from ``t_from`` to ``t_to`` [ns] in steps of at most one period."""
        step = round(self.p.dt_s * 1e9)
        t = t_from
        while t < t_to:
            dt_ns = min(step, t_to - t)
            yield t, dt_ns
            t += dt_ns

    def _predict_attitude(self, q: np.ndarray, t_from: int, t_to: int) -> np.ndarray:
        """Attitude ``q`` (x, y, z, w) at ``t_from`` carried to ``t_to`` with the body rates
        commanded meanwhile (the flight controller's rate loop follows them within a few
        milliseconds): with rate commands the attitude loop closes through the estimate, so
        its delay matters as much as the position's."""
        if t_to <= t_from or not self._hist:
            return q
        for t, dt_ns in self._steps(t_from, t_to):
            q = quat_mul(q, quat_from_rotvec(self._entry_at(t)[3] * (dt_ns * 1e-9)))
        return q / np.linalg.norm(q)

    def _accel_at(self, t_ns: int, commanded: bool) -> np.ndarray:
        """The acceleration acting at ``t_ns`` from the tick history: the thrust acceleration at
        the attitude of the latest tick at or before it (``commanded``: the command of the
        latest tick at or before ``t_ns - actuation_delay_s``), plus the disturbance."""
        if not self._hist:
            return self._d_hat.copy()
        if commanded:
            t_ns -= round(self.p.actuation_delay_s * 1e9)
        entry = self._entry_at(t_ns)
        return (entry[2] if commanded else entry[1]) + self._d_hat

    def _predict(self, x: np.ndarray, t_from: int, t_to: int, commanded: bool) -> np.ndarray:
        """State ``x = [p, v]`` at ``t_from`` carried to ``t_to`` [ns] under the accelerations
        of :meth:`_accel_at`, in steps of at most one control period."""
        if t_to <= t_from:
            return x
        pos, vel = x[:3].copy(), x[3:].copy()
        for t, dt_ns in self._steps(t_from, t_to):
            a = self._accel_at(t, commanded)
            dt = dt_ns * 1e-9
            pos += vel * dt + 0.5 * a * dt * dt
            vel += a * dt
        return np.hstack([pos, vel])

    def _update_disturbance(self, t_est_ns: int, x_est: np.ndarray) -> None:
        """Disturbance observer on consecutive *estimates* (their own stamps: an estimate
        used on two ticks, or one that arrives late, is no velocity change)."""
        p = self.p
        prev_t = self._prev_t_ns
        if prev_t is not None and t_est_ns <= prev_t:
            return
        if p.dist_gain > 0.0 and self._prev_xv is not None and prev_t is not None:
            dt = (t_est_ns - prev_t) * 1e-9
            if 0.5 * p.dt_s <= dt <= 5.0 * p.dt_s:
                a = self._accel_at(prev_t, commanded=False)  # includes the current d_hat
                innov = (x_est[3:] - self._prev_xv[3:]) / dt - a
                self._d_hat = self._d_hat + p.dist_gain * innov
                nrm = float(np.linalg.norm(self._d_hat))
                if nrm > p.dist_max_mps2:
                    self._d_hat *= p.dist_max_mps2 / nrm
        self._prev_xv = x_est
        self._prev_t_ns = t_est_ns

    def _update_thrust_scale(self, t_est_ns: int, x_est: np.ndarray) -> None:
        """Thrust-scale estimate (see :attr:`ControllerParams.thrust_adapt_tau_s`)."""
        p = self.p
        if p.thrust_adapt_tau_s <= 0.0:
            return
        z = float(x_est[2])
        self._z_min = z if self._z_min is None else min(self._z_min, z)
        if z < self._z_min + p.thrust_adapt_min_height_m:
            self._eta_ref = None  # on (or near) the floor: nothing to learn
            return
        ref = self._eta_ref
        if ref is None or t_est_ns < ref[0]:
            self._eta_ref = (t_est_ns, x_est[3:].copy())
            return
        dt = (t_est_ns - ref[0]) * 1e-9
        if dt < p.thrust_adapt_window_s:
            return
        self._eta_ref = (t_est_ns, x_est[3:].copy())
        if dt > 5.0 * p.thrust_adapt_window_s:
            return  # a gap (estimates lost): restart the baseline
        f_meas = float(np.linalg.norm((x_est[3:] - ref[1]) / dt + np.array(
            [0.0, 0.0, GRAVITY_MPS2])))
        # the commanded specific force over the baseline (the ticks' raw T / m)
        cmds = [f for t, f in self._thr if ref[0] <= t < t_est_ns]
        if not cmds:
            return
        f_cmd = sum(cmds) / len(cmds)
        if f_cmd < 0.3 * GRAVITY_MPS2:
            return  # a cut: the ratio of small numbers says nothing
        lo, hi = p.thrust_scale_bounds
        k = min(dt / p.thrust_adapt_tau_s, 1.0)
        self._eta = min(max(self._eta + k * (f_meas / f_cmd - self._eta), lo), hi)

    def _solve(
        self, x0: np.ndarray, rx: np.ndarray, ra: np.ndarray
    ) -> tuple[np.ndarray | None, str, int, float, str]:
        """The QP's solution vector ``[x_0..x_N, u_0..u_{N-1}, s]`` (None on failure), OSQP's
        status, iterations, solve time [s] and why it is degraded or failed ("" when fine)."""
        p = self.p
        n = p.horizon
        qv = self._q_lin
        # states x_1..x_N
        qx = -np.einsum("kij,kj->ki", self._qblocks, rx[1 : n + 1])
        qv[6 : self._nxv] = qx.ravel()
        qu = -(ra[:n] @ self._r)
        qu[0] -= self._s @ self._u_prev
        qv[self._iu : self._iu + self._nuv] = qu.ravel()
        bdist = self._bd @ self._d_hat
        lo, hi = self._l, self._u
        lo[:6] = -x0
        hi[:6] = -x0
        lo[6 : self._n_eq] = np.tile(-bdist, n)
        hi[6 : self._n_eq] = lo[6 : self._n_eq]
        if not (lo <= hi).all():
            return None, "", 0, 0.0, "inconsistent bounds (lower > upper)"
        try:
            self._solver.update(q=qv, l=lo, u=hi)
            res = self._solver.solve(raise_error=False)
        except Exception as exc:  # noqa: BLE001 - any solver failure -> hover
            return None, "", 0, 0.0, f"solver error: {exc!r}"
        info = res.info
        status = str(info.status)
        iters = int(info.iter)
        stime = float(info.solve_time)
        sv = int(info.status_val)
        x = res.x
        if x is None or sv not in _ACCEPT + _DEGRADED:
            self._cold()
            return None, status, iters, stime, f"solver status {status}"
        x = np.asarray(x, dtype=float)
        if not _finite(x[self._iu : self._iu + 3]):
            self._cold()
            return None, status, iters, stime, "non-finite solution"
        return x, status, iters, stime, "" if sv in _ACCEPT else f"degraded: {status}"

    def _cold(self) -> None:
        """Drop the warm start after a failure (the next solve starts from zero)."""
        with contextlib.suppress(Exception):
            self._solver.warm_start(x=np.zeros(self._nz), y=np.zeros(self._A.shape[0]))

    def _project(self, u: np.ndarray) -> np.ndarray:
        """Thrust acceleration ``f = u + g e_z`` inside the tilt / thrust set."""
        p = self.p
        m = p.airframe.mass_kg
        f_min = p.thrust_min_norm * p.thrust_full_n / m
        f_max = p.thrust_max_norm * p.thrust_full_n / m
        f = np.array([u[0], u[1], u[2] + GRAVITY_MPS2])
        f[2] = min(max(f[2], f_min), f_max)
        fxy_max = min(f[2] * math.tan(p.tilt_max_rad), math.sqrt(max(f_max**2 - f[2] ** 2, 0.0)))
        fxy = math.hypot(f[0], f[1])
        if fxy > fxy_max:
            f[:2] *= fxy_max / fxy
        return f

    def _command(
        self,
        t_ns: int,
        q: np.ndarray,
        sol: np.ndarray,
        heading: float,
        heading_rate: float,
        jerk_ref: np.ndarray,
        status: str,
        iters: int,
        stime: float,
        reason: str,
        t_plan: int,
    ) -> ControllerOutput:
        """The command of the QP solution ``sol`` (its ``u_0``), with the predicted trajectory
        planned from ``t_plan`` [ns] as read-only views into ``sol``."""
        p = self.p
        m = p.airframe.mass_kg
        iu = self._iu
        xv = sol[: self._nxv].reshape(p.horizon + 1, 6)
        acc = sol[iu : iu + self._nuv].reshape(p.horizon, 3)
        xv.flags.writeable = False
        acc.flags.writeable = False
        f = self._project(sol[iu : iu + 3])
        fn = float(np.linalg.norm(f))
        z_d = f / fn
        q_d = attitude_from_thrust_dir(z_d, heading)
        r_wb = quat_to_rotmat(q)
        if p.vertical_priority:
            # keep the commanded vertical acceleration while the attitude still turns
            thrust_n = m * float(f[2]) / max(float(r_wb[2, 2]), math.cos(p.tilt_max_rad))
        else:
            thrust_n = m * float(np.dot(f, r_wb[:, 2]))  # PX4: demand projected on body z
        t_full = p.thrust_full_n
        thrust_n = thrust_n / self._eta  # the thrust model's learned scale (1: off)
        thrust_n = min(max(thrust_n, p.thrust_min_norm * t_full), p.thrust_max_norm * t_full)
        rates = np.asarray(p.att_p) * _quat_err_vec(q, q_d)
        if p.flatness_ff:
            r_d = quat_to_rotmat(q_d)
            h = (jerk_ref - float(np.dot(z_d, jerk_ref)) * z_d) / fn
            w_d = np.array(
                [
                    -float(np.dot(h, r_d[:, 1])),
                    float(np.dot(h, r_d[:, 0])),
                    heading_rate * float(z_d[2]),
                ]
            )
            rates = rates + r_wb.T @ (r_d @ w_d)
        lim = np.asarray(p.rate_max_radps)
        rates = np.clip(rates, -lim, lim)
        u_applied = f - np.array([0.0, 0.0, GRAVITY_MPS2])
        self._u_prev = u_applied
        # what the thrust does at the current attitude (for the observer and the prediction)
        self._a_thrust = self._eta * thrust_n / m * r_wb[:, 2] - np.array(
            [0.0, 0.0, GRAVITY_MPS2])
        self._thr.append((t_ns, thrust_n / m))
        self._remember(t_ns, u_applied, rates)
        cmd = AttitudeRateThrust(
            t_ns=t_ns,
            rates_b_radps=(float(rates[0]), float(rates[1]), float(rates[2])),
            thrust_norm=min(max(thrust_n / t_full, 0.0), 1.0),
        )
        return ControllerOutput(
            command=cmd,
            status=ControllerStatus.SOLVER_DEGRADED if reason else ControllerStatus.OK,
            reason=reason,
            acc_cmd_w=(float(u_applied[0]), float(u_applied[1]), float(u_applied[2])),
            q_des_wb=(float(q_d[0]), float(q_d[1]), float(q_d[2]), float(q_d[3])),
            solver_status=status,
            iterations=iters,
            solve_time_s=stime,
            dist_w_mps2=(float(self._d_hat[0]), float(self._d_hat[1]), float(self._d_hat[2])),
            predicted_xv_w=xv,
            predicted_acc_w=acc,
            predicted_t_ns=t_plan,
        )

    def _hover(
        self,
        t_ns: int,
        est: StateEstimate | None,
        why: ControllerStatus,
        reason: str,
        status: str = "",
        iters: int = 0,
        stime: float = 0.0,
    ) -> ControllerOutput:
        """Safe hover: hover thrust, rates that level the current heading (zero rates when the
        attitude is unknown)."""
        p = self.p
        rates = np.zeros(3)
        q_d = np.array([0.0, 0.0, 0.0, 1.0])
        if est is not None and _finite(est.q_wb) and np.linalg.norm(est.q_wb) > 0.5:
            q = np.asarray(est.q_wb, dtype=float)
            q = q / np.linalg.norm(q)
            yaw = _yaw_of(q)
            q_d = np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)])
            lim = np.asarray(p.rate_max_radps)
            rates = np.clip(np.asarray(p.att_p) * _quat_err_vec(q, q_d), -lim, lim)
        self._u_prev = np.zeros(3)
        self._a_thrust = np.zeros(3)
        if est is not None and _finite(est.q_wb) and np.linalg.norm(est.q_wb) > 0.5:
            z_b = quat_to_rotmat(np.asarray(est.q_wb) / np.linalg.norm(est.q_wb))[:, 2]
            self._a_thrust = GRAVITY_MPS2 * z_b - np.array([0.0, 0.0, GRAVITY_MPS2])
        self._remember(t_ns, np.zeros(3), rates)
        cmd = AttitudeRateThrust(
            t_ns=t_ns,
            rates_b_radps=(float(rates[0]), float(rates[1]), float(rates[2])),
            thrust_norm=min(max(p.hover_thrust_norm / self._eta, 0.0), 1.0),
        )
        return ControllerOutput(
            command=cmd,
            status=why,
            reason=reason,
            acc_cmd_w=(0.0, 0.0, 0.0),
            q_des_wb=(float(q_d[0]), float(q_d[1]), float(q_d[2]), float(q_d[3])),
            solver_status=status,
            iterations=iters,
            solve_time_s=stime,
            dist_w_mps2=(float(self._d_hat[0]), float(self._d_hat[1]), float(self._d_hat[2])),
        )


__all__ = [
    "ControllerCore",
    "ControllerInput",
    "ControllerOutput",
    "ControllerParams",
    "ControllerStatus",
    "ReferenceHorizon",
    "attitude_from_thrust_dir",
]
