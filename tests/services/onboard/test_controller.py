"""MPC controller core (services.onboard.controller.core) in closed loop with the T650 model under
the
simulated flight controller's rate loop (tests.harness.rate_loop_plant)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from domain.vehicle import AirframeParams, hover_thrust_norm
from messages.navigation import Reference, Waypoint
from services.onboard.controller import (
    ControllerCore,
    ControllerInput,
    ControllerParams,
    ControllerStatus,
    ReferenceHorizon,
)
from services.onboard.tracker import TrackerCore, TrackerInput
from tests.harness.rate_loop_plant import RateLoopPlant, tilt_of_quat


def ref_at(t_ns, pos, vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), heading=0.0) -> Reference:
    return Reference(t_ns, tuple(pos), tuple(vel), tuple(acc), (0.0, 0.0, 0.0), heading, 0.0)


def fly(ctrl: ControllerCore, plant: RateLoopPlant, ticks: int, ref_fn):
    """Closed loop for ``ticks`` controller ticks; ``ref_fn(t_ns)`` gives the reference."""
    log = SimpleNamespace(
        t=[], pos=[], vel=[], ref=[], tilt=[], tilt_des=[], thrust=[], fallback=[], iters=[]
    )
    for _ in range(ticks):
        t = plant.t_ns
        est = plant.estimate()
        ref = ref_fn(t)
        out = ctrl.step(ControllerInput(t, est, ref))
        plant.apply(out.command)
        log.t.append(t * 1e-9)
        log.pos.append(est.pos_w_m)
        log.vel.append(est.vel_w_mps)
        log.ref.append(ref.pos_w_m)
        log.tilt.append(plant.tilt_rad())
        log.tilt_des.append(tilt_of_quat(out.q_des_wb))
        log.thrust.append(out.command.thrust_norm)
        log.fallback.append(out.fallback)
        log.iters.append(out.iterations)
    for k in ("t", "pos", "vel", "ref", "tilt", "tilt_des", "thrust", "iters"):
        setattr(log, k, np.asarray(getattr(log, k), dtype=float))
    return log


def check_constraints(log, p: ControllerParams) -> None:
    assert not any(log.fallback)
    assert log.tilt_des.max() <= p.tilt_max_rad + 1e-6  # commanded: hard
    assert log.tilt.max() <= p.tilt_max_rad + math.radians(3.0)  # flown, attitude-loop lag
    assert log.thrust.min() >= p.thrust_min_norm - 1e-9
    assert log.thrust.max() <= p.thrust_max_norm + 1e-9
    vz = log.vel[:, 2]
    assert vz.max() <= p.vz_up_mps + 0.1  # soft constraint
    assert vz.min() >= -p.vz_down_mps - 0.1


def test_hover_thrust_matches_airframe():
    p = ControllerParams()
    assert p.hover_thrust_norm == pytest.approx(hover_thrust_norm(AirframeParams()))
    assert 0.32 < p.hover_thrust_norm < 0.36
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.0))
    log = fly(ctrl, plant, 200, lambda t: ref_at(t, (0.0, 0.0, 1.0)))
    assert log.thrust[-50:] == pytest.approx(p.hover_thrust_norm, abs=0.01)
    assert np.linalg.norm(log.pos[-1] - [0, 0, 1]) < 0.01


TIGHT = {"tilt_max_rad": math.radians(20.0), "vz_up_mps": 0.4, "vz_down_mps": 0.3}


@pytest.mark.parametrize(
    "goal",
    [(4.0, 1.0, 3.0), (-3.0, 0.0, 1.0), (2.0, -2.0, -1.0), (0.0, 0.0, 4.0), (0.0, 0.0, -2.0)],
)
@pytest.mark.parametrize("limits", [{}, TIGHT], ids=["default", "tight"])
def test_step_respects_tilt_thrust_and_vertical_speed(goal, limits):
    p = ControllerParams(**limits)
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.0))
    log = fly(ctrl, plant, 600, lambda t: ref_at(t, goal))
    check_constraints(log, p)
    vz = log.vel[:, 2]
    if goal[0] or goal[1]:
        assert log.tilt_des.max() > (0.9 if limits else 0.6) * p.tilt_max_rad
    vertical = limits or not (goal[0] or goal[1])
    if vertical and goal[2] > 2.0:
        assert vz.max() > 0.9 * p.vz_up_mps  # the vertical-speed limit is active
    if vertical and goal[2] < 0.0:
        assert vz.min() < -0.9 * p.vz_down_mps
    if not limits:
        err = np.linalg.norm(log.pos - np.asarray(goal), axis=1)
        assert err[-1] < 0.03
        assert err[-100:].max() < 0.05


def test_ramp_tracking_error_small():
    p = ControllerParams(dist_gain=0.01)  # the observer (off by default) takes out the drag
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.5))
    v = np.array([1.5, 0.3, 0.2])

    def ramp(t_ns):
        t = t_ns * 1e-9
        return ref_at(t_ns, np.array([0.0, 0.0, 1.5]) + v * t, vel=v)

    log = fly(ctrl, plant, 800, ramp)
    check_constraints(log, p)
    err = np.linalg.norm(log.pos - log.ref, axis=1)
    assert err.max() < 0.5  # the reference starts at 1.5 m/s, the vehicle at rest
    assert err[300:].max() < 0.02  # drag taken out by the disturbance observer
    assert np.linalg.norm(log.vel[-1] - v) < 0.02


def test_ramp_tracking_without_the_observer_lags_by_the_drag_only():
    p = ControllerParams()
    assert p.dist_gain == 0.0
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.5))
    v = np.array([1.5, 0.3, 0.2])

    def ramp(t_ns):
        return ref_at(t_ns, np.array([0.0, 0.0, 1.5]) + v * t_ns * 1e-9, vel=v)

    log = fly(ctrl, plant, 800, ramp)
    check_constraints(log, p)
    err = np.linalg.norm(log.pos - log.ref, axis=1)
    assert err[300:].max() < 0.08
    assert np.linalg.norm(log.vel[-1] - v) < 0.02


def test_tracker_in_the_loop():
    p = ControllerParams()
    ctrl, plant, tr = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.0)), TrackerCore()
    wps = {
        0: Waypoint(0, 1, (8.0, 1.0, 2.0), 0.6, True),
        350: Waypoint(0, 2, (4.0, -1.0, 1.2), -2.5, True),
    }
    current = None
    errs, yaw_err = [], []
    for k in range(1000):
        current = wps.get(k, current)
        t = plant.t_ns
        est = plant.estimate()
        ref = tr.step(TrackerInput(t, current, est)).reference
        out = ctrl.step(ControllerInput(t, est, ref))
        assert not out.fallback
        plant.apply(out.command)
        errs.append(np.linalg.norm(np.subtract(ref.pos_w_m, est.pos_w_m)))
        q = est.q_wb
        yaw = math.atan2(2 * (q[3] * q[2] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
        yaw_err.append(abs(math.remainder(yaw - ref.heading_rad, 2 * math.pi)))
    errs = np.array(errs)
    assert errs.max() < 0.06
    assert np.mean(errs) < 0.02
    assert errs[-1] < 0.01
    assert max(yaw_err) < 0.1 and yaw_err[-1] < 0.01
    assert tr.progress.reached
    assert tr.progress.reseeds == 0


def test_invalid_input_gives_flagged_hover():
    p = ControllerParams()
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.0), yaw=0.4)
    est = plant.estimate()
    cases = [
        (est, Reference(0, (math.nan, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 0.0, 0.0)),
        (est, None),
        (None, ref_at(0, (1.0, 0.0, 1.0))),
        (est, ref_at(-(10**9), (1.0, 0.0, 1.0))),  # stale
    ]
    import dataclasses

    cases.append((dataclasses.replace(est, vel_w_mps=(math.inf, 0.0, 0.0)), ref_at(0, (0, 0, 1))))
    why = [ControllerStatus.INVALID_REFERENCE, ControllerStatus.NO_REFERENCE,
           ControllerStatus.NO_ESTIMATE, ControllerStatus.STALE_REFERENCE,
           ControllerStatus.INVALID_ESTIMATE]
    for (e, r), status in zip(cases, why, strict=True):
        out = ctrl.step(ControllerInput(0, e, r))
        assert out.fallback and out.reason and out.status is status
        assert out.command.thrust_norm == pytest.approx(p.hover_thrust_norm)
        assert out.command.rates_b_radps == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)  # level
    # recovers on the next valid tick
    out = ctrl.step(ControllerInput(0, est, ref_at(0, (0.0, 0.0, 1.0), heading=0.4)))
    assert not out.fallback and out.status is ControllerStatus.OK


def test_fallback_levels_a_tilted_vehicle():
    ctrl, plant = ControllerCore(), RateLoopPlant(pos_w=(0.0, 0.0, 1.0))
    fly(ctrl, plant, 30, lambda t: ref_at(t, (5.0, 0.0, 1.0)))  # pitched forward now
    est = plant.estimate()
    out = ctrl.step(ControllerInput(plant.t_ns, est, None))
    assert out.fallback
    # a forward tilt (positive pitch about body y, FLU) is levelled by a negative y rate
    assert plant.tilt_rad() > math.radians(10.0)
    assert out.command.rates_b_radps[1] < -0.5


def test_solver_failure_gives_hover(monkeypatch):
    p = ControllerParams()
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.0))
    est, ref = plant.estimate(), ref_at(0, (1.0, 0.0, 1.0))
    assert not ctrl.step(ControllerInput(0, est, ref)).fallback

    real_solve = ctrl.solver.solve

    def infeasible(raise_error=None):
        res = real_solve(raise_error=False)
        res.info.status, res.info.status_val = "primal infeasible", 3
        return res

    monkeypatch.setattr(ctrl.solver, "solve", infeasible)
    out = ctrl.step(ControllerInput(10**7, est, ref))
    assert out.fallback and "infeasible" in out.reason
    assert out.status is ControllerStatus.SOLVER_FAILED
    assert out.command.thrust_norm == pytest.approx(p.hover_thrust_norm)

    def boom(raise_error=None):
        raise RuntimeError("injected")

    monkeypatch.setattr(ctrl.solver, "solve", boom)
    out = ctrl.step(ControllerInput(2 * 10**7, est, ref))
    assert out.fallback and "injected" in out.reason
    monkeypatch.setattr(ctrl.solver, "solve", real_solve)
    assert not ctrl.step(ControllerInput(3 * 10**7, est, ref)).fallback


def test_infeasible_bounds_give_hover():
    """Inconsistent (lower > upper) or primal-infeasible bounds injected into the QP."""
    p = ControllerParams()
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.0))
    est, ref = plant.estimate(), ref_at(0, (1.0, 0.0, 1.0))
    saved_l, saved_u = ctrl._l.copy(), ctrl._u.copy()
    n_eq, n_tilt = ctrl._n_eq, p.n_poly * p.horizon
    # thrust box with lower > upper
    ctrl._l[n_eq + n_tilt : n_eq + n_tilt + p.horizon] = p.az_max_mps2 + 5.0
    out = ctrl.step(ControllerInput(0, est, ref))
    assert out.fallback and "bounds" in out.reason
    assert out.command.thrust_norm == pytest.approx(p.hover_thrust_norm)
    ctrl._l[:] = saved_l
    # tilt polygon that needs more vertical acceleration than the thrust allows
    ctrl._u[n_eq : n_eq + n_tilt] = -100.0
    out = ctrl.step(ControllerInput(10**7, est, ref))
    assert out.fallback and "infeasible" in out.reason
    assert out.command.thrust_norm == pytest.approx(p.hover_thrust_norm)
    ctrl._u[:] = saved_u
    assert not ctrl.step(ControllerInput(2 * 10**7, est, ref)).fallback


def test_params_validation():
    with pytest.raises(ValueError):
        ControllerCore(ControllerParams(thrust_min_norm=0.6, thrust_max_norm=0.5))
    with pytest.raises(ValueError):
        ControllerCore(ControllerParams(horizon=1))


def test_warm_start_reduces_iterations():
    def iters(warm: bool) -> np.ndarray:
        ctrl = ControllerCore(ControllerParams(warm_start=warm))
        plant = RateLoopPlant(pos_w=(0.0, 0.0, 1.0))
        v = np.array([1.0, 0.0, 0.1])
        log = fly(
            ctrl, plant, 300, lambda t: ref_at(t, np.array([0.0, 0.0, 1.0]) + v * t * 1e-9, vel=v)
        )
        return log.iters

    warm, cold = iters(True), iters(False)
    assert warm.mean() < 0.7 * cold.mean()


def test_horizon_from_tracker_preview():
    """The tracker's own preview can replace the extrapolation of one reference sample."""
    p = ControllerParams()
    ctrl, plant, tr = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.0)), TrackerCore()
    wp = Waypoint(0, 1, (5.0, 0.0, 1.0), 0.0, True)
    errs = []
    for _ in range(500):
        t = plant.t_ns
        est = plant.estimate()
        ref = tr.step(TrackerInput(t, wp, est)).reference
        horizon = ReferenceHorizon(**tr.preview(t, p.horizon + 1))
        out = ctrl.step(ControllerInput(t, est, ref, horizon))
        assert not out.fallback
        plant.apply(out.command)
        errs.append(np.linalg.norm(np.subtract(ref.pos_w_m, est.pos_w_m)))
    assert max(errs) < 0.05 and errs[-1] < 0.01


def fly_delayed(ctrl: ControllerCore, plant: RateLoopPlant, ticks: int, ref_fn, delay: int):
    """Closed loop with the estimate ``delay`` ticks late (stamped with its data's time, as the
    EKF's estimate reaches the controller over the bus); returns the true lateral positions."""
    hist, ys = [], []
    for _ in range(ticks):
        t = plant.t_ns
        hist.append(plant.estimate())
        est = hist[max(0, len(hist) - 1 - delay)]
        plant.apply(ctrl.step(ControllerInput(t, est, ref_fn(t))).command)
        ys.append(plant.state.pos_w[1])
    return np.asarray(ys)


def test_late_estimate_is_carried_to_the_tick():
    """A 60 ms late estimate of a vehicle in steady 2 m/s flight: with the prediction the MPC
    commands what it commands for a fresh estimate of the same flight; without, it sees the
    vehicle 12 cm behind and pushes forward."""
    from dataclasses import replace

    t_ns = 10_000_000_000
    ref = ref_at(t_ns, (20.0, 0.0, 2.0), vel=(2.0, 0.0, 0.0))

    def command(age_s: float, predict: bool) -> float:
        plant = RateLoopPlant(pos_w=(20.0 - 2.0 * age_s, 0.0, 2.0))
        plant.state.vel_w[:] = (2.0, 0.0, 0.0)
        est = replace(plant.estimate(), t_ns=t_ns - round(age_s * 1e9))
        ctrl = ControllerCore(ControllerParams(predict_estimate=predict, dist_gain=0.0))
        return ctrl.step(ControllerInput(t_ns, est, ref)).acc_cmd_w[0]

    fresh = command(0.0, True)
    assert command(0.06, True) == pytest.approx(fresh, abs=1e-6)
    assert command(0.06, False) > fresh + 0.3


def test_prediction_keeps_the_loop_stable_with_a_late_estimate():
    """Recover from a 1 m lateral offset with the estimate 50 ms late: with the prediction the
    recovery settles; without it the loop rings (the limit cycle seen in the full stack)."""
    def hold(t_ns):
        return ref_at(t_ns, (0.0, 0.0, 2.0))

    res = {}
    for predict in (True, False):
        ctrl = ControllerCore(ControllerParams(predict_estimate=predict))
        plant = RateLoopPlant(pos_w=(0.0, 1.0, 2.0))
        ys = fly_delayed(ctrl, plant, 600, hold, delay=5)
        res[predict] = float(np.abs(ys[300:]).max())
    assert res[True] < 0.05, res
    assert res[False] > 2 * res[True], res


def test_prediction_in_steady_hover_stays_on_the_reference():
    """Hovering at the reference, the MPC's predicted trajectory over its horizon is the
    reference: every state within 1 cm and 1 cm/s of it, row 0 the planned-from state, the
    planned accelerations ~0; the arrays are read-only views (no copy) of the QP solution."""
    p = ControllerParams()
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(2.0, -0.3, 1.5))
    goal = (2.0, -0.3, 1.5)
    fly(ctrl, plant, 200, lambda t: ref_at(t, goal))
    t, est = plant.t_ns, plant.estimate()
    out = ctrl.step(ControllerInput(t, est, ref_at(t, goal)))
    xv, acc = out.predicted_xv_w, out.predicted_acc_w
    assert xv.shape == (p.horizon + 1, 6) and acc.shape == (p.horizon, 3)
    assert out.predicted_t_ns == t
    assert not xv.flags.writeable and not acc.flags.writeable
    assert not xv.flags.owndata and not acc.flags.owndata  # views, not copies
    with pytest.raises(ValueError):
        xv[0, 0] = 0.0
    assert np.abs(xv[:, :3] - goal).max() < 0.01
    assert np.abs(xv[:, 3:]).max() < 0.01
    assert np.linalg.norm(xv[0, :3] - est.pos_w_m) < 0.005  # planned from the estimate
    assert np.abs(acc).max() < 0.05
    # u_0 is the command's acceleration (the projection leaves a hover demand unchanged)
    assert acc[0] == pytest.approx(out.acc_cmd_w, abs=1e-9)


def test_prediction_follows_the_dynamics_toward_a_step():
    """A reference 1 m ahead: the prediction starts at the vehicle, moves toward the goal, and
    each state follows the double integrator from the one before under the planned
    acceleration (the QP's equality rows), at the MPC's dt, to OSQP's tolerance (eps_abs =
    eps_rel = 1e-3: a few mm on the first row, whose warm start is the hover's solution)."""
    p = ControllerParams()
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 1.5))
    fly(ctrl, plant, 100, lambda t: ref_at(t, (0.0, 0.0, 1.5)))
    t, est = plant.t_ns, plant.estimate()
    out = ctrl.step(ControllerInput(t, est, ref_at(t, (1.0, 0.0, 1.5))))
    xv, acc = out.predicted_xv_w, out.predicted_acc_w
    dt = p.dt_s
    pos, vel = xv[:, :3], xv[:, 3:]
    assert np.abs(pos[0] - est.pos_w_m).max() < 0.01
    assert np.abs(pos[1:] - (pos[:-1] + dt * vel[:-1] + 0.5 * dt * dt * acc)).max() < 5e-3
    assert np.abs(vel[1:] - (vel[:-1] + dt * acc)).max() < 5e-3
    assert pos[-1, 0] > pos[0, 0] + 0.1 and vel[-1, 0] > 0.5
    assert acc[0, 0] > 0.5


def test_hover_fallback_has_no_prediction():
    ctrl = ControllerCore()
    out = ctrl.step(ControllerInput(0, None, None))
    assert out.fallback and out.predicted_xv_w is None and out.predicted_acc_w is None


def _fly_mismatched(p: ControllerParams, ticks: int, att_delay: int = 5):
    """3 m/s along x at 2 m with the airframe 4 % heavier and its thrust coefficient 3 % lower
    than the MPC's model (sim.airframe.AirframeErrors), the estimate's attitude 50 ms late (as
    it reaches the NUC over MAVLink); returns the true heights and the thrust scale."""
    from dataclasses import replace

    from sim.airframe import AirframeErrors

    af = AirframeErrors().apply(AirframeParams())
    ctrl, plant = ControllerCore(p), RateLoopPlant(pos_w=(0.0, 0.0, 0.0), airframe=af)
    hist, z, eta = [], [], []
    for _ in range(ticks):
        t = plant.t_ns
        e = plant.estimate()
        hist.append(e)
        e = replace(e, q_wb=hist[max(0, len(hist) - 1 - att_delay)].q_wb)
        x = 3.0 * max(t * 1e-9 - 3.0, 0.0)  # climb to 2 m for 3 s, then fly
        zr = min(2.0, 2.0 * t * 1e-9 / 3.0)
        ref = ref_at(t, (x, 0.0, zr), vel=(3.0 if t > 3e9 else 0.0, 0.0, 0.0))
        plant.apply(ctrl.step(ControllerInput(t, e, ref)).command)
        z.append(plant.state.pos_w[2])
        eta.append(ctrl.thrust_scale)
    return np.asarray(z), np.asarray(eta)


def test_thrust_scale_takes_out_a_mass_mismatch_without_a_limit_cycle():
    """Under a constant mass/thrust mismatch (7 % less acceleration per command), the thrust
    scale estimate gives zero steady-state height error and no limit cycle; without it the
    MPC flies the mismatch as a height offset (issue 11)."""
    z, eta = _fly_mismatched(ControllerParams(), 3000)
    late = z[2000:] - 2.0  # 20-30 s
    assert abs(float(np.mean(late))) < 0.005  # no steady-state error
    assert float(np.ptp(late)) < 0.01  # and no limit cycle
    assert eta[-1] == pytest.approx(0.97 / 1.04, abs=0.01)  # the mismatch, learned
    assert float(np.max(np.abs(np.diff(eta[2000:])))) < 1e-3
    z0, eta0 = _fly_mismatched(ControllerParams(thrust_adapt_tau_s=0.0), 3000)
    assert np.all(eta0 == 1.0)
    assert float(np.mean(z0[2000:])) - 2.0 < -0.05  # the offset it takes out
