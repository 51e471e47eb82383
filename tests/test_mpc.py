"""Landing MPC: discretisation, QP vs an independent solver, constraints, T_A choice, interpolation; the
QP core, the time grids and the T_A search as components."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import minimize

from companion.mpc import (
    FixedStepPlanner,
    InterpolationMethod,
    LandingPlanner,
    LandingQp,
    MpcConfig,
    MpcConfigError,
    OsqpSettings,
    Plan,
    PlannerMode,
    PlanStatus,
    PlanValidationError,
    PlatformPrediction,
    QpStatus,
    VehicleKinematics,
    discretize,
    eq12_time_to_go,
    map_osqp_status,
    time_optimal_bound,
)
from companion.mpc.core import Candidate, PlannerCore
from companion.mpc.grid import FixedStepGrid, VariableStepGrid
from companion.mpc.qp import QpBounds
from companion.mpc.search import (
    SLIP_FACTORS,
    Evaluator,
    TouchdownSearch,
    golden_section,
    golden_then_ladder,
    shorten,
)
from companion.mpc.time_optimal import TimeOptimalError


def _platform(pos=(0.0, 0.0, 2.0), vel=(3.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), t=0.0, roof=2.0, predictor=None):
    return PlatformPrediction(t, pos, vel, acc, roof, predictor)


def _check_plan(plan: Plan, platform: PlatformPrediction, cfg: MpcConfig, mode: PlannerMode) -> None:
    tol = 1e-6
    assert np.all(np.abs(plan.acceleration_m_s2[1:]) <= cfg.a_max_m_s2 * (1 + tol))
    assert np.all(np.abs(plan.jerk_m_s3) <= cfg.j_max_m_s3 * (1 + tol))
    p_end, v_end = platform.predict(plan.t_end_s)
    assert np.allclose(plan.position_m[-1], p_end, atol=1e-3)
    v_target = v_end.copy()
    v_target[cfg.up_axis] -= cfg.touchdown_vertical_speed_m_s
    assert np.allclose(plan.velocity_m_s[-1], v_target, atol=1e-3)
    pp, _ = platform.predict_many(plan.knot_times_s)
    floor = platform.roof_height_m if mode is PlannerMode.SEARCHING else pp[1:-1, 2]
    assert np.all(plan.position_m[1:-1, 2] >= floor - 1e-3)
    for arr in (plan.position_m, plan.velocity_m_s, plan.acceleration_m_s2, plan.jerk_m_s3):
        assert np.all(np.isfinite(arr))


@pytest.mark.parametrize("h", [1e-3, 0.01, 0.1, 0.4, 2.0])
def test_discretize_matches_expm(h: float) -> None:
    a = np.array([[0, 1, 0], [0, 0, 1], [0, 0, 0]], dtype=float)
    b = np.array([[0], [0], [1]], dtype=float)
    aug = np.zeros((4, 4))
    aug[:3, :3], aug[:3, 3:] = a, b
    e = expm(aug * h)
    ad, bd = discretize(h)
    assert ad.shape == (3, 3) and bd.shape == (3, 1)
    np.testing.assert_allclose(ad, e[:3, :3], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(bd, e[:3, 3:], rtol=1e-12, atol=1e-16)
    with pytest.raises(ValueError):
        discretize(0.0)


def test_osqp_status_map() -> None:
    assert map_osqp_status(1) is QpStatus.SOLVED
    assert map_osqp_status(-3) is QpStatus.PRIMAL_INFEASIBLE
    assert map_osqp_status(-2) is QpStatus.MAX_ITER
    assert map_osqp_status(12345) is QpStatus.ERROR


def _feasible_instance(rng: np.random.Generator, n: int):
    """Random x0/defects with a known feasible trajectory (terminal p = v = 0 reached, |a| < 2,
    |j| < 1.5, floor -5): a random small jerk sequence is run backwards from the terminal state."""
    ad, bd = discretize(1.0)
    for _ in range(1000):
        defects = rng.normal(size=(1, n, 3)) * 0.1
        defects[:, :, 2] = 0.0
        u = rng.uniform(-0.25, 0.25, n)
        x = np.zeros((n + 1, 3))
        x[n] = (0.0, 0.0, rng.uniform(-0.2, 0.2))
        ad_inv = np.linalg.inv(ad)
        for k in range(n - 1, -1, -1):
            x[k] = ad_inv @ (x[k + 1] - bd[:, 0] * u[k] - defects[0, k])
        if np.all(np.abs(x[1:, 2]) < 1.9) and np.all(x[1:n, 0] > -4.9):
            return x[0][None, :], defects
    raise AssertionError("no feasible instance")


@pytest.mark.parametrize("seed", range(4))
def test_qp_matches_slsqp(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 6
    qp = LandingQp(n, 1, False, OsqpSettings(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000, polish=True))
    nv = qp.n_var
    x0, defects = _feasible_instance(rng, n)
    pos_lo = np.full((1, n), -np.inf)
    pos_hi = np.full((1, n), np.inf)
    pos_lo[0, :-1] = -5.0
    pos_lo[0, -1] = pos_hi[0, -1] = 0.0
    vel_lo = vel_hi = np.zeros((1, 1))
    acc_lo, acc_hi = np.full((1, n), -2.0), np.full((1, n), 2.0)
    jerk_lo, jerk_hi = np.full((1, n), -1.5), np.full((1, n), 1.5)
    w = np.zeros((1, nv))
    w[0, 0:3 * (n + 1):3] = rng.uniform(0.5, 2.0, n + 1)
    w[0, 1:3 * (n + 1):3] = rng.uniform(0.0, 1.0, n + 1)
    w[0, 3 * (n + 1):] = rng.uniform(0.1, 1.0, n)
    b = QpBounds(x0, defects, pos_lo, pos_hi, vel_lo, vel_hi, acc_lo, acc_hi, jerk_lo, jerk_hi, w)
    sol = qp.solve(b)
    assert sol.status is QpStatus.SOLVED        # feasible by construction: never skipped
    ad, bd = discretize(1.0)

    def unpack(z):
        return z[: 3 * (n + 1)].reshape(n + 1, 3), z[3 * (n + 1):]

    def eqs(z):
        x, u = unpack(z)
        r = [x[0] - x0[0]]
        r += [x[k + 1] - ad @ x[k] - bd[:, 0] * u[k] - defects[0, k] for k in range(n)]
        r += [np.array([x[n, 0], x[n, 1]])]
        return np.concatenate(r)

    def ineqs(z):
        x, u = unpack(z)
        return np.concatenate([x[1:n, 0] + 5.0, 2.0 - x[1:, 2], x[1:, 2] + 2.0, 1.5 - u, u + 1.5])

    z_init = np.zeros(nv)
    res = minimize(lambda z: float(np.sum(w[0] * z * z)), z_init, jac=lambda z: 2 * w[0] * z,
                   constraints=[{"type": "eq", "fun": eqs}, {"type": "ineq", "fun": ineqs}],
                   method="SLSQP", options={"maxiter": 500, "ftol": 1e-12})
    assert res.success
    assert sol.cost == pytest.approx(res.fun, rel=1e-4, abs=1e-6)
    z_osqp = np.concatenate([sol.states[0].ravel(), sol.jerk[0]])
    np.testing.assert_allclose(z_osqp, res.x, atol=2e-3 * max(1.0, np.max(np.abs(res.x))))


def test_time_optimal_bound_reference_case() -> None:
    t = time_optimal_bound([6, -3, 5], [-1, 0.5, 0], [0, 0, 0], 5.0, 10.0)
    assert t == pytest.approx(2.562, abs=1e-3)


def test_a_ruckig_error_code_outside_its_enum_is_a_time_optimal_error() -> None:
    """campaign_road seed 33: an along-track speed range of 3 mm/s above the platform's (a split of the
    speed disc the track-frame box tries) makes ruckig return -101, which its Python enum does not know
    (a ValueError)."""
    with pytest.raises(TimeOptimalError, match="ruckig failed"):
        time_optimal_bound([-18.6016, -44.6232, 10.7213], [-15.6764, -0.0027, -0.0647], [0, 0, 0], 3.5, 10.0,
                           [0.0, 0.0, -0.4], (np.array([-57.4842, -9.0395, -1e4]),
                                              np.array([0.003462387148214674, 9.0395, 1e4])))


def _bisect_feasibility(cfg: MpcConfig, rel_p, rel_v, lo: float, hi: float) -> float:
    plat = _platform(pos=(0.0, 0.0, 2.0), vel=(0.0, 0.0, 0.0))
    veh = VehicleKinematics(np.array(rel_p) + plat.position_m, rel_v, (0, 0, 0))
    for _ in range(22):
        mid = 0.5 * (lo + hi)
        r = LandingPlanner(cfg).solve_at(0.0, veh, plat, PlannerMode.LANDING, mid)
        if r.status is PlanStatus.SOLVED:
            hi = mid
        else:
            lo = mid
    return hi


def test_feasibility_limit_matches_ruckig() -> None:
    cfg = MpcConfig(terminal_acceleration_free=False, touchdown_vertical_speed_m_s=0.0, bound_margin=0.0)
    t_star = time_optimal_bound([6, -3, 5], [-1, 0.5, 0], [0, 0, 0], 5.0, 10.0)
    t_qp = _bisect_feasibility(cfg, (6, -3, 5), (-1, 0.5, 0), 0.5 * t_star, 2 * t_star)
    assert t_star * 0.999 <= t_qp <= t_star * 1.005
    # free terminal acceleration can only make it easier
    t_free = _bisect_feasibility(MpcConfig(touchdown_vertical_speed_m_s=0.0, bound_margin=0.0),
                                 (6, -3, 5), (-1, 0.5, 0), 0.5 * t_star, 2 * t_star)
    assert t_free <= t_qp * 1.001


@pytest.mark.parametrize("mode", list(PlannerMode))
def test_plan_respects_constraints(mode: PlannerMode) -> None:
    cfg = MpcConfig()
    plat = _platform()
    veh = VehicleKinematics((-20.0, 8.0, 12.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    r = LandingPlanner(cfg).plan(0.0, veh, plat, mode)
    assert r.status is PlanStatus.SOLVED and r.plan is not None
    assert r.searched and r.t_go_s == pytest.approx(r.h_s * cfg.horizon_steps)
    assert r.plan.position_m.shape == (21, 3) and r.plan.jerk_m_s3.shape == (20, 3)
    _check_plan(r.plan, plat, cfg, mode)


def test_turning_platform_callback() -> None:
    cfg = MpcConfig()
    omega, radius = 0.2, 20.0

    def predictor(t):
        return ((radius * math.cos(omega * t), radius * math.sin(omega * t), 2.0),
                (-radius * omega * math.sin(omega * t), radius * omega * math.cos(omega * t), 0.0))

    p0, v0 = predictor(0.0)
    plat = PlatformPrediction(0.0, p0, v0, (0, 0, 0), 2.0, predictor)
    veh = VehicleKinematics((0.0, -10.0, 10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    r = LandingPlanner(cfg).plan(0.0, veh, plat, PlannerMode.LANDING)
    assert r.status is PlanStatus.SOLVED
    _check_plan(r.plan, plat, cfg, PlannerMode.LANDING)


def test_receding_approach_loop_all_solved_h_decreasing() -> None:
    cfg = MpcConfig()
    planner = LandingPlanner(cfg)
    plat = _platform()
    veh = VehicleKinematics((-10.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    t, t_end, hs = 0.0, 8.0, []
    while t_end - t >= 0.2 - 1e-9:
        r = planner.solve_at(t, veh, plat, PlannerMode.LANDING, t_end - t)
        assert r.status is PlanStatus.SOLVED, (t, r.status)
        hs.append(r.h_s)
        t += 0.02
        veh = VehicleKinematics(*r.plan.sample(t))
    assert np.all(np.diff(hs) < 0)
    _check_plan(planner.last_valid_plan, plat, cfg, PlannerMode.LANDING)


def test_plan_loop_with_search_and_tracking() -> None:
    cfg = MpcConfig()
    planner = LandingPlanner(cfg)
    plat = _platform()
    veh = VehicleKinematics((-15.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    t, hs, statuses = 0.0, [], []
    for _ in range(2000):
        r = planner.plan(t, veh, plat, PlannerMode.LANDING)
        statuses.append(r.status)
        if r.status is PlanStatus.FINAL_APPROACH:
            break
        assert r.status is PlanStatus.SOLVED, (t, r.status)
        hs.append(r.h_s)
        t += 0.02
        veh = VehicleKinematics(*r.plan.sample(t))
    assert statuses[-1] is PlanStatus.FINAL_APPROACH
    assert np.all(np.diff(hs) <= 1e-12)


@pytest.mark.parametrize("start", [(-15.0, 5.0, 8.0), (-8.0, -4.0, 5.0)])
def test_searching_receding_loops_all_solved(start) -> None:
    """SEARCHING: forced-T receding approach down to T = 0.2 s and the full plan() loop: every solve ends
    solved (no INFEASIBLE near the floor, no MAX_ITER), h never grows in plan()."""
    cfg = MpcConfig()
    plat = _platform()
    planner = LandingPlanner(cfg)
    veh, t, t_end = VehicleKinematics(start, (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.0, 8.0
    while t_end - t >= 0.2 - 1e-9:
        r = planner.solve_at(t, veh, plat, PlannerMode.SEARCHING, t_end - t)
        assert r.status is PlanStatus.SOLVED, (t, r.status)
        t += 0.02
        veh = VehicleKinematics(*r.plan.sample(t))
    _check_plan(planner.last_valid_plan, plat, cfg, PlannerMode.SEARCHING)
    planner = LandingPlanner(cfg)
    veh, t, hs = VehicleKinematics(start, (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.0, []
    for _ in range(2000):
        r = planner.plan(t, veh, plat, PlannerMode.SEARCHING)
        if r.status is PlanStatus.FINAL_APPROACH:
            break
        assert r.status is PlanStatus.SOLVED, (t, r.status)
        hs.append(r.h_s)
        t += 0.02
        veh = VehicleKinematics(*r.plan.sample(t))
    assert r.status is PlanStatus.FINAL_APPROACH
    assert np.all(np.diff(hs) <= 1e-12)


def test_eq12_robust_cases() -> None:
    cfg = MpcConfig()
    # receding platform: uses the minimum closing speed
    t = eq12_time_to_go(np.array([-10.0, 0, 0]), np.array([-2.0, 0, 0]), cfg)
    assert t == pytest.approx(10.0 / cfg.min_closing_speed_m_s)
    assert eq12_time_to_go(np.array([3.0, 4, 0]), np.zeros(3), cfg) == pytest.approx(5.0)
    assert eq12_time_to_go(np.array([1e-4, 0, 0]), np.zeros(3), cfg) == cfg.t_go_min_s
    assert eq12_time_to_go(np.array([10.0, 0, 0]), np.array([-5.0, 0, 0]), cfg) == pytest.approx(2.0)
    assert math.isnan(eq12_time_to_go(np.array([np.nan, 0, 0]), np.zeros(3), cfg))


@pytest.mark.parametrize("case", ["receding", "zero_rel_vel", "tiny_distance"])
def test_plan_robust_t_a(case: str) -> None:
    cfg = MpcConfig()
    if case == "receding":
        plat = _platform(vel=(3.0, 0.0, 0.0))
        veh = VehicleKinematics((-10.0, 0.0, 6.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    elif case == "zero_rel_vel":
        plat = _platform(vel=(3.0, 0.0, 0.0))
        veh = VehicleKinematics((-10.0, 0.0, 6.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    else:
        plat = _platform(vel=(3.0, 0.0, 0.0))
        veh = VehicleKinematics((0.0, 0.0, 2.001), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    r = LandingPlanner(cfg).plan(0.0, veh, plat, PlannerMode.LANDING)
    assert r.status is PlanStatus.SOLVED
    assert math.isfinite(r.t_go_s) and cfg.t_go_min_s <= r.t_go_s <= cfg.t_go_max_s
    _check_plan(r.plan, plat, cfg, PlannerMode.LANDING)


def test_nan_inputs_give_error_status_not_nan() -> None:
    planner = LandingPlanner(MpcConfig())
    plat = _platform()
    good = VehicleKinematics((-10.0, 0.0, 6.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    first = planner.plan(0.0, good, plat, PlannerMode.SEARCHING)
    assert first.status is PlanStatus.SOLVED
    bad = VehicleKinematics((np.nan, 0.0, 6.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    r = planner.plan(0.02, bad, plat, PlannerMode.SEARCHING)
    assert r.status is PlanStatus.INVALID_INPUT and r.plan is first.plan
    r = planner.plan(0.02, good, _platform(vel=(np.inf, 0, 0)), PlannerMode.SEARCHING)
    assert r.status is PlanStatus.INVALID_INPUT and r.plan is first.plan
    r = planner.plan(math.nan, good, plat, PlannerMode.SEARCHING)
    assert r.status is PlanStatus.INVALID_INPUT
    r = LandingPlanner(MpcConfig()).plan(0.0, bad, plat, PlannerMode.LANDING)
    assert r.status is PlanStatus.INVALID_INPUT and r.plan is None


def test_w_a_trades_time_against_effort() -> None:
    """W_A T^2 + E(T): a larger W_A picks a sooner touchdown, and the effort of its plan is larger."""
    plat = _platform()
    veh = VehicleKinematics((-25.0, 8.0, 12.0), (5.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    t_go, effort = [], []
    for w_a in (0.002, 0.01, 0.05):
        r = LandingPlanner(MpcConfig(w_a_1_s2=w_a)).plan(0.0, veh, plat, PlannerMode.SEARCHING)
        assert r.status is PlanStatus.SOLVED and r.plan is not None
        t_go.append(r.t_go_s)
        effort.append(float(np.sum(r.plan.acceleration_m_s2 ** 2)) / r.plan.n_intervals)
    assert t_go[0] > t_go[1] > t_go[2]
    assert effort[0] < effort[1] < effort[2]


def test_the_papers_criterion_leaves_w_a_inert_for_a_receding_platform() -> None:
    """Sim A's start (the platform 52 m ahead, driving away 1 m/s faster than the vehicle): eq. 11's J(T), a
    knot sum of the relative position, grows with T, so J(T) + W_A T^2 is smallest at the shortest feasible
    T whatever W_A (why the effort criterion replaced it)."""
    plat = PlatformPrediction(0.0, (56.0, 7.0, 2.08), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.08)
    veh = VehicleKinematics((4.0, -20.0, 20.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    t_go = [LandingPlanner(MpcConfig(time_criterion="paper", w_a_1_s2=w)).plan(0.0, veh, plat,
                                                                             PlannerMode.SEARCHING).t_go_s
            for w in (20.0, 2000.0)]
    assert t_go[0] == pytest.approx(t_go[1], rel=1e-6)


def test_infeasible_keeps_last_plan() -> None:
    planner = LandingPlanner(MpcConfig())
    veh = VehicleKinematics((-10.0, 0.0, 6.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    first = planner.plan(0.0, veh, _platform(), PlannerMode.LANDING)
    assert first.status is PlanStatus.SOLVED
    fast = _platform(pos=(10.0, 0.0, 2.0), vel=(40.0, 0.0, 0.0), t=0.02)
    r = planner.plan(0.02, veh, fast, PlannerMode.LANDING)
    assert r.status is PlanStatus.INFEASIBLE
    assert r.plan is first.plan and planner.last_valid_plan is first.plan


def test_sample_interpolation_both_ways() -> None:
    cfg = MpcConfig()
    plat = _platform()
    veh = VehicleKinematics((-12.0, 4.0, 9.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    plan = LandingPlanner(cfg).plan(0.0, veh, plat, PlannerMode.LANDING).plan
    assert plan is not None
    for k in (0, 5, 20):
        for m in InterpolationMethod:
            p, v, a = plan.sample(plan.t0_s + k * plan.h_s, m)
            np.testing.assert_allclose(p, plan.position_m[k], atol=1e-9)
            np.testing.assert_allclose(v, plan.velocity_m_s[k], atol=1e-9)
            np.testing.assert_allclose(a, plan.acceleration_m_s2[k], atol=1e-9)
    # exact: velocity is the derivative of position
    t, dt = plan.t0_s + 3.37 * plan.h_s, 1e-6
    p1, v1, a1 = plan.sample(t - dt)
    p2, v2, a2 = plan.sample(t + dt)
    _, v, a = plan.sample(t)
    np.testing.assert_allclose((p2 - p1) / (2 * dt), v, atol=1e-5)
    np.testing.assert_allclose((v2 - v1) / (2 * dt), a, atol=1e-5)
    # linear: eq. 15 midpoint is the knot average
    pl, vl, al = plan.sample(plan.t0_s + 3.5 * plan.h_s, InterpolationMethod.LINEAR)
    np.testing.assert_allclose(pl, 0.5 * (plan.position_m[3] + plan.position_m[4]), atol=1e-12)
    np.testing.assert_allclose(al, 0.5 * (plan.acceleration_m_s2[3] + plan.acceleration_m_s2[4]), atol=1e-12)
    # after the end: constant velocity
    pe, ve, ae = plan.sample(plan.t_end_s + 1.0)
    np.testing.assert_allclose(pe, plan.position_m[-1] + plan.velocity_m_s[-1], atol=1e-9)
    assert np.all(ae == 0.0)


def test_plan_validation_rejects_nan() -> None:
    z = np.zeros((3, 3))
    with pytest.raises(PlanValidationError):
        Plan(0.0, 0.1, z, z, z, np.full((2, 3), np.nan))
    with pytest.raises(MpcConfigError):
        MpcConfig(h_min_s=0.5, h_max_s=0.1)


def test_fixed_step_planner() -> None:
    cfg = MpcConfig()
    plat = _platform()
    veh = VehicleKinematics((-10.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    fixed = FixedStepPlanner(cfg, h_s=0.1, n_knots=60)
    r = fixed.plan(0.0, veh, plat, PlannerMode.LANDING, t_go_s=5.0)     # terminal inside the horizon
    assert r.status is PlanStatus.SOLVED and r.plan.n_intervals == 50
    _check_plan(r.plan, plat, cfg, PlannerMode.LANDING)
    r = fixed.plan(0.0, veh, plat, PlannerMode.LANDING, t_go_s=8.0)     # beyond: terminal cost
    assert r.status is PlanStatus.SOLVED and r.plan.n_intervals == 60
    # the benchmark baseline (h = 0.05 s, 160 knots) solves its first, longest problem
    r = FixedStepPlanner(cfg, h_s=0.05, n_knots=160).plan(0.0, veh, plat, PlannerMode.LANDING, t_go_s=8.0)
    assert r.status is PlanStatus.SOLVED and r.plan.n_intervals == 160
    _check_plan(r.plan, plat, cfg, PlannerMode.LANDING)


def test_landing_terminal_acceleration_is_predicted_and_capped() -> None:
    """LANDING pins a(T) to the platform's acceleration *at touchdown* (turning: rotated), its horizontal
    norm capped at the tilt budget."""
    omega, radius = 0.3, 10.0          # centripetal 0.9 m/s^2

    def predictor(t):
        return ((radius * math.cos(omega * t), radius * math.sin(omega * t), 2.0),
                (-radius * omega * math.sin(omega * t), radius * omega * math.cos(omega * t), 0.0))

    p0, v0 = predictor(0.0)
    a0 = (-radius * omega ** 2, 0.0, 0.0)
    plat = PlatformPrediction(0.0, p0, v0, a0, 2.0, predictor)
    veh = VehicleKinematics((p0[0] - 1.0, p0[1] - 2.0, 5.0), v0, (0.0, 0.0, 0.0))
    for cap in (5.0, 0.5):
        cfg = MpcConfig(landing_terminal_accel_max_m_s2=cap)
        r = LandingPlanner(cfg).plan(0.0, veh, plat, PlannerMode.LANDING)
        assert r.status is PlanStatus.SOLVED
        _check_plan(r.plan, plat, cfg, PlannerMode.LANDING)
        t_end = r.plan.t_end_s
        a_true = -radius * omega ** 2 * np.array([math.cos(omega * t_end), math.sin(omega * t_end)])
        a_end = r.plan.acceleration_m_s2[-1, :2]
        expect = a_true * min(1.0, cap / float(np.linalg.norm(a_true)))
        assert np.allclose(a_end, expect, atol=0.02), (a_end, expect)


@pytest.mark.parametrize("kw", [dict(landing_final_knots=0, q_l_final_vel_s2_m2=0.0, q_l_final_acc_s4_m2=0.0),
                                dict(landing_final_knots=3),
                                dict(landing_final_knots=0, landing_settle_s=0.3)])
def test_landing_settling_weights_keep_plans_valid(kw) -> None:
    """The settling weights over the last knots (knot or seconds window) change the shape, never the
    constraints; a receding LANDING loop stays solved with them (P updates with the window)."""
    cfg = MpcConfig(**kw)
    planner = LandingPlanner(cfg)
    plat = _platform(pos=(0.0, 0.0, 2.0), vel=(3.0, 0.0, 0.0))
    veh = VehicleKinematics((-6.0, 1.5, 6.0), (4.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    t, plans = 0.0, []
    for _ in range(60):
        r = planner.plan(t, veh, plat, PlannerMode.LANDING)
        if r.status is PlanStatus.FINAL_APPROACH:
            break
        assert r.status is PlanStatus.SOLVED, r.status
        _check_plan(r.plan, plat, cfg, PlannerMode.LANDING)
        plans.append(r.plan)
        t += 0.1
        p, v, a = r.plan.sample(t)
        veh = VehicleKinematics(p, v, a)
    assert len(plans) > 5


# ---------------------------------------------------------------- the QP core and the grids as components
def test_core_solve_one_candidate() -> None:
    """``PlannerCore.solve``: one QP at (h, terminal knot), an exact plan on the terminal conditions and
    its T_A criterion; the loose search instances solve the same candidate within their tolerance."""
    cfg = MpcConfig()
    core = PlannerCore(cfg, cfg.horizon_steps, velocity_rows_every_knot=False,
                       weight_h_ref_s=cfg.weight_reference_h_s)
    core.build_search_instances()
    assert core.n_knots == cfg.horizon_steps
    plat = _platform()
    veh = VehicleKinematics((-20.0, 8.0, 12.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    t_go = 10.0
    for mode in PlannerMode:
        c = core.solve(0.0, t_go / cfg.horizon_steps, cfg.horizon_steps, veh, plat, mode)
        assert c.status is PlanStatus.SOLVED and c.plan is not None and c.plan.mode is mode
        assert c.t_go_s == pytest.approx(t_go) and c.plan.n_intervals == cfg.horizon_steps
        assert c.iterations > 0 and math.isfinite(c.objective)
        assert c.objective >= cfg.w_a_1_s2 * t_go ** 2       # J(T) >= 0 on top of W_A T^2
        _check_plan(c.plan, plat, cfg, mode)
        s = core.solve(0.0, t_go / cfg.horizon_steps, cfg.horizon_steps, veh, plat, mode, search=True)
        assert s.status is PlanStatus.SOLVED
        assert s.objective == pytest.approx(c.objective, rel=0.05)
    bad = _platform(predictor=lambda t: ((math.nan, 0.0, 2.0), (3.0, 0.0, 0.0)))
    c = core.solve(0.0, 0.5, cfg.horizon_steps, veh, bad, PlannerMode.LANDING)
    assert c.status is PlanStatus.INVALID_INPUT and c.plan is None and c.objective == math.inf


def test_core_beyond_the_horizon_uses_the_terminal_cost() -> None:
    """A fixed-h core asked for a touchdown beyond its knots plans all of them (terminal cost)."""
    cfg = MpcConfig()
    core = PlannerCore(cfg, 60, velocity_rows_every_knot=True, weight_h_ref_s=cfg.weight_reference_h_s,
                       fixed_h_s=0.1)
    veh = VehicleKinematics((-10.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    inside = core.solve(0.0, 0.1, 50, veh, _platform(), PlannerMode.LANDING)
    assert inside.status is PlanStatus.SOLVED and inside.plan.n_intervals == 50
    _check_plan(inside.plan, _platform(), cfg, PlannerMode.LANDING)
    beyond = core.solve(0.0, 0.1, 80, veh, _platform(), PlannerMode.LANDING)
    assert beyond.status is PlanStatus.SOLVED and beyond.plan.n_intervals == 60
    assert beyond.t_go_s == pytest.approx(8.0)


def test_grids_map_time_to_go_to_knots() -> None:
    cfg = MpcConfig()
    var = VariableStepGrid(cfg)
    assert var.h_of(8.0) == 8.0 / cfg.horizon_steps
    assert (var.t_max_s, var.t_far_max_s) == (cfg.t_go_max_s, cfg.t_go_far_max_s)
    fixed = FixedStepGrid(cfg, 0.1, 200)
    assert fixed.h_of(8.0) == 0.1 and fixed.t_max_s == pytest.approx(20.0)
    assert [fixed.knot_of(t) for t in (0.0, 0.04, 0.26, 13.44, 99.0)] == [1, 1, 3, 134, 200]
    veh = VehicleKinematics((-10.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    plat = _platform()
    a = fixed.solve(0.0, 5.02, veh, plat, PlannerMode.LANDING, True)
    assert a.status is PlanStatus.SOLVED and a.plan.n_intervals == 50 and a.plan.h_s == 0.1
    assert fixed.solve(0.0, 4.98, veh, plat, PlannerMode.LANDING, True) is a      # same knot: memoised
    fixed.clear_memo()
    assert fixed.solve(0.0, 4.98, veh, plat, PlannerMode.LANDING, True) is not a
    k = fixed.solve_knot(0.0, 50, veh, plat, PlannerMode.LANDING)
    assert k.status is PlanStatus.SOLVED and k.plan.n_intervals == 50
    with pytest.raises(MpcConfigError):
        FixedStepGrid(cfg, math.inf, 200)


# ---------------------------------------------------------------- the T_A search as a component
class _FakeGrid:
    """A grid whose criterion is analytic: ``(T - t_best)^2 + 1``, infeasible below ``t_min``."""

    def __init__(self, t_best: float, t_min: float = 0.0, t_max: float = 20.0, t_far_max: float = 40.0):
        self.t_best, self.t_min = t_best, t_min
        self.t_max_s, self.t_far_max_s = t_max, t_far_max
        self.calls: list[tuple[float, bool]] = []

    def solve(self, t_s, t_go_s, vehicle, platform, mode, search=False, wide=False,
              track_first=False) -> Candidate:
        self.calls.append((t_go_s, search))
        if t_go_s < self.t_min:
            return Candidate(t_go_s, PlanStatus.INFEASIBLE, None, math.inf, 0)
        return Candidate(t_go_s, PlanStatus.SOLVED, None, (t_go_s - self.t_best) ** 2 + 1.0, 1)

    def h_of(self, t_go_s: float) -> float:
        return t_go_s / 20


def _evaluator(grid: _FakeGrid) -> Evaluator:
    veh = VehicleKinematics((-20.0, 0.0, 10.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    return Evaluator(grid, 0.0, veh, _platform(), PlannerMode.SEARCHING)


def test_a_longer_horizon_searches_the_same_bracket() -> None:
    """Issue 18: the T_A search's bracket is the reference grid's (N_ref h_max = 20 s) whatever N, so a
    fresh search from a slow diagonal start (eq. 12's closing speed at its floor, its estimate at the
    ceiling) chooses the same touchdown time at N = 40 and 80 as at N = 20. With the ceiling N h_max the
    bracket was 4x wider at N = 80 and its six solves chose 10.57 s against 9.67 s."""
    veh = VehicleKinematics((20.006, -24.9995, 14.997), (-0.0042, -0.0014, -0.0204), (0.0, 0.0, 0.0))
    plat = PlatformPrediction(0.07, (50.165, 7.0019, 2.0875), (2.9852, -0.0021, 0.0445), (0.0, 0.0, 0.0), 2.0)
    t_go = {}
    for n in (20, 40, 80):
        cfg = MpcConfig(horizon_steps=n)
        assert cfg.t_go_max_s == pytest.approx(20.0)
        r = LandingPlanner(cfg).plan(0.07, veh, plat, PlannerMode.SEARCHING)
        assert r.status is PlanStatus.SOLVED and r.searched
        t_go[n] = r.t_go_s
    assert t_go[40] == pytest.approx(t_go[20], rel=0.02), t_go
    assert t_go[80] == pytest.approx(t_go[20], rel=0.02), t_go
    assert MpcConfig(horizon_steps=10).t_go_max_s == pytest.approx(10.0)     # below N_ref: N h_max


def test_golden_section_finds_the_minimum_within_its_budget() -> None:
    grid = _FakeGrid(t_best=7.0)
    ev = _evaluator(grid)
    best = golden_section(ev, 2.0, 16.0, max_evaluations=12)
    assert ev.n_eval == 12 and len(grid.calls) == 12 and all(search for _, search in grid.calls)
    assert best is not None and abs(best.t_go_s - 7.0) < 0.1
    ev = _evaluator(_FakeGrid(t_best=7.0))
    assert golden_section(ev, 3.0, 3.0, max_evaluations=6).t_go_s == 3.0 and ev.n_eval == 1


def test_golden_then_ladder_climbs_past_an_infeasible_bracket_then_bisects_back() -> None:
    grid = _FakeGrid(t_best=25.5, t_min=25.0)
    ev = _evaluator(grid)
    best = golden_then_ladder(ev, 2.0, 8.0, t_far_max_s=40.0, max_evaluations=6)
    # 8 -> 16 -> 32 (the first feasible), then back towards 16: 24 (infeasible), 28, 26
    assert [t for t, _ in grid.calls[-5:]] == [16.0, 32.0, 24.0, 28.0, 26.0]
    assert best is not None and best.t_go_s == 26.0
    # the ladder's top is the last rung: 20 -> 40, then 30, 25, 22.5 (22.5 infeasible: 25 kept)
    grid = _FakeGrid(t_best=20.0, t_min=24.0)
    best = golden_then_ladder(_evaluator(grid), 2.0, 20.0, t_far_max_s=40.0, max_evaluations=6)
    assert [t for t, _ in grid.calls[-4:]] == [40.0, 30.0, 25.0, 22.5] and best.t_go_s == 25.0
    assert golden_then_ladder(_evaluator(_FakeGrid(30.0, t_min=45.0)), 2.0, 8.0, 40.0, 6) is None


def test_shorten_keeps_the_committed_time_unless_shorter_is_better() -> None:
    cfg = MpcConfig()
    flat = _FakeGrid(t_best=10.0)
    keep = flat.solve(0.0, 10.0, None, None, PlannerMode.SEARCHING)
    ev = _evaluator(flat)
    assert shorten(ev, keep, 2.0, cfg) is keep and ev.n_eval == 1        # uphill: one probe only
    downhill = _FakeGrid(t_best=6.0)
    ev = _evaluator(downhill)
    best = shorten(ev, downhill.solve(0.0, 10.0, None, None, PlannerMode.SEARCHING), 2.0, cfg)
    assert best.t_go_s < 10.0 and ev.n_eval <= cfg.search_evaluations
    assert best.objective < (10.0 - 6.0) ** 2 + 1.0


def test_touchdown_search_stages() -> None:
    """``TouchdownSearch.run``: slips first when the committed time is infeasible, a fresh search
    without a committed time, no search when the bound is out of reach."""
    cfg = MpcConfig()
    veh = VehicleKinematics((-20.0, 0.0, 10.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    plat = _platform()
    grid = _FakeGrid(t_best=9.0, t_min=8.5)
    out = TouchdownSearch(cfg, grid).run(0.0, veh, plat, PlannerMode.SEARCHING, 8.0, None)
    # the committed 8 s re-solved, then the first slips until one is feasible
    assert [t for t, _ in grid.calls] == pytest.approx([8.0] + [8.0 * f for f in SLIP_FACTORS[:2]])
    assert out.searched and out.best is not None and out.best.t_go_s == pytest.approx(8.0 * SLIP_FACTORS[1])
    assert out.n_solves == 3 and out.status is PlanStatus.SOLVED
    grid = _FakeGrid(t_best=9.0)
    out = TouchdownSearch(cfg, grid).run(0.0, veh, plat, PlannerMode.SEARCHING, None, None)
    assert out.searched and out.n_solves == cfg.search_evaluations == len(grid.calls)
    assert all(search for _, search in grid.calls)
    far = _FakeGrid(t_best=9.0, t_far_max=0.5)
    out = TouchdownSearch(cfg, far).run(0.0, veh, plat, PlannerMode.SEARCHING, None, None)
    assert not out.searched and out.best is None and out.status is PlanStatus.INFEASIBLE and not far.calls

