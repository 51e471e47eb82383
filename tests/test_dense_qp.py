"""Contract tests of the condensed DAQP QP: the three axes solved together are the axes solved alone, and
both are the uncondensed QP's solution (OSQP at a tight tolerance), on QPs the planner really poses."""

from __future__ import annotations

import numpy as np
import pytest

from companion.mpc import LandingPlanner, MpcConfig, PlannerMode, PlatformPrediction, VehicleKinematics
from companion.mpc.dense_qp import CondensedAxes, CondensedQp
from companion.mpc.qp import LandingQp, OsqpSettings, QpStatus

N = 20


def _posed(mode: PlannerMode, replans: int = 6) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The (cost diagonal (3, n_var), lo (3, n_con), hi (3, n_con)) of every candidate the planner solved
    in a few replans of an approach (its own QPs, recorded through the observers)."""
    calls: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []

    def record(qp, lo, hi, status, x, iterations, solve_s) -> None:  # noqa: ANN001
        calls.append((qp.tag.axis, qp.p_diag / 2.0, lo.copy(), hi.copy()))

    planner = LandingPlanner(MpcConfig(horizon_steps=N))
    plat = PlatformPrediction(0.0, (0.0, 0.0, 2.0), (3.0, 0.5, 0.0), (0.0, 0.2, 0.0), 2.0)
    veh, t = VehicleKinematics((-15.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.0
    LandingQp.observers.append(record)
    try:
        for _ in range(replans):
            planner.plan(t, veh, plat, mode)
            t += 0.1
            assert planner.last_valid_plan is not None
            veh = VehicleKinematics(*planner.last_valid_plan.sample(t))
    finally:
        LandingQp.observers.remove(record)
    out = []
    for i in range(0, len(calls) - 2, 3):
        axes = calls[i:i + 3]
        if [a[0] for a in axes] == [0, 1, 2]:       # a whole candidate (an infeasible axis stops early)
            out.append(tuple(np.array([a[k] for a in axes]) for k in (1, 2, 3)))
    assert len(out) >= replans
    return out       # type: ignore[return-value]


def _fresh_axes(cost: np.ndarray) -> list[CondensedQp]:
    axes = [CondensedQp(N, True, 1.0 / N) for _ in range(3)]
    for ax, q in enumerate(axes):
        q.set_cost_diag(cost[ax])
    return axes


@pytest.mark.parametrize("mode", list(PlannerMode))
def test_three_axes_together_are_the_axes_alone(mode: PlannerMode) -> None:
    """One warm-started CondensedAxes over the whole sequence (weights and patterns changing as the planner
    changed them) against cold, separate solves of each axis: the same status and jerk."""
    posed = _posed(mode)
    joint_axes = [CondensedQp(N, True, 1.0 / N) for _ in range(3)]
    joint = CondensedAxes(joint_axes)
    solved = 0
    for cost, lo, hi in posed:
        for ax, q in enumerate(joint_axes):
            q.set_cost_diag(cost[ax])
        st, jerk, _ = joint.solve(np.ascontiguousarray(lo), np.ascontiguousarray(hi), N)
        alone = [q.solve_jerk(lo[ax], hi[ax]) for ax, q in enumerate(_fresh_axes(cost))]
        worst = next((a[0] for a in alone if a[0] is not QpStatus.SOLVED), QpStatus.SOLVED)
        assert st is worst
        if st is QpStatus.SOLVED:
            assert jerk is not None
            solved += 1
            for ax in range(3):
                u = alone[ax][1]
                assert u is not None
                np.testing.assert_allclose(jerk[ax], u[:N], rtol=1e-9, atol=1e-9 * max(1.0, abs(u).max()))
    assert solved >= len(posed) // 2


def test_a_changed_pattern_is_followed() -> None:
    """An equality row turned into an inequality and back (DAQP's constraint senses change): the joint
    solve follows it, and matches fresh separate solves each time."""
    cost, lo, hi = _posed(PlannerMode.LANDING, replans=2)[-1]
    q0 = CondensedQp(N, True, 1.0 / N)
    row = q0.off_acc + N - 1               # the last acceleration row (pinned in LANDING)
    joint_axes = [CondensedQp(N, True, 1.0 / N) for _ in range(3)]
    joint = CondensedAxes(joint_axes)
    for ax, q in enumerate(joint_axes):
        q.set_cost_diag(cost[ax])
    for pinned in (True, False, True):
        lo2, hi2 = lo.copy(), hi.copy()
        if not pinned:
            lo2[:, row] = -abs(hi[:, q0.off_acc])
            hi2[:, row] = abs(hi[:, q0.off_acc])
        st, jerk, _ = joint.solve(lo2, hi2, N)
        alone = [q.solve_jerk(lo2[ax], hi2[ax]) for ax, q in enumerate(_fresh_axes(cost))]
        assert st is QpStatus.SOLVED and all(a[0] is QpStatus.SOLVED for a in alone)
        assert jerk is not None
        for ax in range(3):
            np.testing.assert_allclose(jerk[ax], alone[ax][1], rtol=1e-9, atol=1e-9)


def test_the_condensed_qp_is_the_uncondensed_one() -> None:
    """Each axis of a few LANDING candidates: DAQP's jerk is OSQP's on the uncondensed QP at 1e-7."""
    tight = OsqpSettings(eps_abs=1e-7, eps_rel=1e-7, eps_retry=1e-7, max_iter=200000, polish=True)
    compared = 0
    for cost, lo, hi in _posed(PlannerMode.LANDING, replans=3)[:6]:
        for ax, q in enumerate(_fresh_axes(cost)):
            st, u, _ = q.solve_jerk(lo[ax], hi[ax])
            ref = LandingQp(N, 1, True, tight, 1.0 / N)
            ref.set_cost_diag(cost[ax])
            st_ref, u_ref, _ = ref.solve_jerk(lo[ax].copy(), hi[ax].copy(), tight=True)
            if st_ref is QpStatus.PRIMAL_INFEASIBLE:
                assert st is QpStatus.PRIMAL_INFEASIBLE
                continue
            assert st is QpStatus.SOLVED and st_ref is QpStatus.SOLVED
            assert u is not None and u_ref is not None
            np.testing.assert_allclose(u, u_ref, atol=1e-3 * max(1.0, abs(u_ref).max()))
            compared += 1
    assert compared >= 6


def test_axes_of_different_dynamics_are_refused() -> None:
    with pytest.raises(ValueError, match="same condensed dynamics"):
        CondensedAxes([CondensedQp(N, True, 1.0 / N), CondensedQp(N, True, 1.0 / N),
                       CondensedQp(10, True, 0.1)])


def test_the_planner_runs_blas_on_one_thread() -> None:
    """A planner built, the process's BLAS runs one thread (its threads put a 4-5 ms tail on replans at
    N >= 80 on a 2-core machine)."""
    from threadpoolctl import threadpool_info
    LandingPlanner(MpcConfig(horizon_steps=N))
    blas = [lib for lib in threadpool_info() if lib["user_api"] == "blas"]
    assert blas and all(lib["num_threads"] == 1 for lib in blas), blas
