"""The fixed-sampling-time baseline (FixedStepPlanner): its QP, its T_A choice on the grid, and a whole
closed-loop landing (issue 3: variable versus fixed h side by side)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.guidance import GuidanceConfig, GuidanceKind
from companion.mpc import (
    FixedStepPlanner,
    LandingPlanner,
    LandingQp,
    MpcConfig,
    OsqpSettings,
    PlannerMode,
    PlanStatus,
    PlatformPrediction,
    VehicleKinematics,
)
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import load_scenario


def _sim_a_start() -> tuple[VehicleKinematics, PlatformPrediction]:
    """Sim A when SEARCHING starts: 58 m behind and 18 m above the roof, platform at 3 m/s."""
    plat = PlatformPrediction(0.0, (52.06, 7.01, 2.08), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.08)
    veh = VehicleKinematics((0.0, -20.0, 20.0), (1.93, 0.0, 0.0), (0.0, 0.0, 0.0))
    return veh, plat


def _check_plan(plan, plat: PlatformPrediction, cfg: MpcConfig) -> None:
    assert np.all(np.abs(plan.acceleration_m_s2[1:]) <= cfg.a_max_m_s2 * (1 + 1e-6))
    assert np.all(np.abs(plan.jerk_m_s3) <= cfg.j_max_m_s3 * (1 + 1e-6))
    p_end, v_end = plat.predict(plan.t_end_s)
    np.testing.assert_allclose(plan.position_m[-1], p_end, atol=1e-3)
    v_end = v_end.copy()
    v_end[cfg.up_axis] -= cfg.touchdown_vertical_speed_m_s
    np.testing.assert_allclose(plan.velocity_m_s[-1], v_end, atol=1e-3)


def test_qp_step_update_matches_a_freshly_built_qp() -> None:
    """``set_step_and_cost`` (update(Px, Ax) in place) gives the QP that a new instance with that step
    would solve."""
    n = 30
    s = OsqpSettings(eps_abs=1e-7, eps_rel=1e-7, max_iter=50000)
    qp = LandingQp(n, 1, True, s, step=1.0 / n)
    rng = np.random.default_rng(0)
    w = rng.uniform(0.1, 1.0, qp.n_var)
    lo = np.full(qp.n_con, -1e30)
    hi = np.full(qp.n_con, 1e30)
    lo[:3] = hi[:3] = (1.0, -0.5, 0.2)                     # initial state
    lo[3:qp.off_pos] = hi[3:qp.off_pos] = 0.0              # no defects
    lo[qp.off_jerk:] = -3.0
    hi[qp.off_jerk:] = 3.0
    qp.set_step_and_cost(1.0 / 12, w)
    fresh = LandingQp(n, 1, True, s, step=1.0 / 12)
    fresh.set_cost_diag(w)
    st1, x1, _ = qp.solve_lu(lo, hi)
    x1 = np.array(x1)
    st2, x2, _ = fresh.solve_lu(lo, hi)
    assert st1.value == st2.value == "solved"
    np.testing.assert_allclose(x1, np.array(x2), atol=1e-5)
    assert qp.step == 1.0 / 12
    for step in (1.0 / 7, 0.3, 1.0):        # the coded fast path builds exactly the matrix for that step
        np.testing.assert_array_equal(qp._coefficients(step)[qp._codes()], qp._constraint_matrix(step).data)


def test_fixed_h_chooses_t_a_on_its_grid_with_the_same_criterion() -> None:
    """Without a forced time-to-go the baseline runs the variable-h planner's T_A search, every candidate
    on its grid; the result is a full rendezvous (terminal equality, limits) with the touchdown on a knot,
    and the next replan keeps tracking that touchdown time."""
    cfg = MpcConfig()
    veh, plat = _sim_a_start()
    fixed = FixedStepPlanner(cfg, h_s=0.1, n_knots=200)
    r = fixed.plan(0.0, veh, plat, PlannerMode.SEARCHING)
    assert r.status is PlanStatus.SOLVED and r.searched and r.h_s == 0.1
    assert r.plan.h_s == 0.1 and r.plan.n_intervals == round(r.t_go_s / 0.1)
    _check_plan(r.plan, plat, cfg)
    var = LandingPlanner(cfg).plan(0.0, veh, plat, PlannerMode.SEARCHING)
    assert var.status is PlanStatus.SOLVED
    assert abs(r.t_go_s - var.t_go_s) <= 1.0              # same criterion: a similar T_A (13.1 vs 13.4 s)
    t_end = r.plan.t_end_s
    t1 = 0.1
    r1 = fixed.plan(t1, VehicleKinematics(*r.plan.sample(t1)), plat, PlannerMode.SEARCHING)
    assert r1.status is PlanStatus.SOLVED and not r1.searched
    assert math.isclose(r1.plan.t_end_s, t_end, abs_tol=1e-9)   # the committed touchdown, on the grid
    for mode in PlannerMode:                                      # both objectives solve the long QP
        f = FixedStepPlanner(cfg, h_s=0.1, n_knots=200)
        rr = f.plan(0.0, veh, plat, mode, t_go_s=13.4)
        assert rr.status is PlanStatus.SOLVED and rr.plan.n_intervals == 134
        _check_plan(rr.plan, plat, cfg)


@pytest.mark.slow
def test_fixed_h_baseline_lands_sim_a_in_lockstep(monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 3: the fixed-h baseline flies the whole DGPS-only Sim A landing; every replan's status is
    recorded (the same as the planner returned), none failed, every setpoint finite."""
    returned: list[str] = []
    plan = FixedStepPlanner.plan

    def recording_plan(self, *args, **kwargs):
        res = plan(self, *args, **kwargs)
        returned.append(res.status.value)
        return res

    monkeypatch.setattr(FixedStepPlanner, "plan", recording_plan)
    cfg = GuidanceConfig(kind=GuidanceKind.MPC_FIXED_H)
    run = LockstepLanding(load_scenario("sim_a_straight"), seed=1, config=cfg, vision=False).run()
    rep = build_report(run)
    log = run.guidance.log
    assert isinstance(run.guidance.replanner.planner, FixedStepPlanner)
    assert rep["outcome"] == "landed" and rep["success"], rep["touchdown"]
    assert rep["touchdown"]["horizontal_error_m"] <= 0.10
    assert len(returned) == len(log.plans) > 50
    assert [p.status for p in log.plans] == returned              # every solve's status recorded
    assert set(returned) <= {PlanStatus.SOLVED.value, PlanStatus.FINAL_APPROACH.value}, rep["mpc"]
    assert rep["mpc"]["failed"] == 0
    assert all(p.h_s == cfg.fixed_h_s for p in log.plans if p.status == "solved")
    assert log.setpoints and all(math.isfinite(x) for sp in log.setpoints
                                 for x in (*sp.position_m, *sp.velocity_m_s, *sp.acceleration_m_s2))
    assert not any("setpoint refused" in e for _, e in log.events)
    assert rep["limits"]["max_abs_accel_m_s2"] <= 5.0 + 1e-6
