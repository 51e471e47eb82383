"""Landing-MPC benchmark: replan time over a receding approach, variable vs fixed h.

``run()`` returns a dict (times in ms): the final-solve time per replan for 3 axes, N = 20
(``solve_at`` along a closed-loop approach, T_go 8 s -> 0.2 s every 20 ms, LANDING and SEARCHING),
separate vs stacked axes, the full ``plan()`` loop including the T_A search (both modes, with the
amortised per-replan cost), and the total planning
CPU of the variable-h planner vs a fixed-h baseline (h = 0.05 s, 160 knots, shrinking horizon) over
the same T_go schedule. The schedule forces T_go off the fixed grid (20 ms replans, 50 ms knots), so the
baseline's touchdown is re-quantised (``ceil``) at every replan; its last few solves (T_go <= 0.3 s,
4-6 knots left) can fail, which ``statuses`` lists. The closed-loop comparison (its own T_A search on
its grid, h = 0.1 s, 200 knots) is ``bench.landing_bench``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from bench.figures import target
from companion.mpc import (
    FixedStepPlanner,
    LandingPlanner,
    MpcConfig,
    PlannerMode,
    PlanStatus,
    PlatformPrediction,
    VehicleKinematics,
)


def _platform() -> PlatformPrediction:
    return PlatformPrediction(0.0, (0.0, 0.0, 2.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0)


def _start() -> VehicleKinematics:
    return VehicleKinematics((-10.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def _stats(times_s: list[float]) -> dict[str, float]:
    a = np.array(times_s) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
            "total_ms": float(a.sum())}


def _receding(planner_step, t_go0: float = 8.0, t_go_end: float = 0.2, dt: float = 0.02) -> dict:
    veh, t = _start(), 0.0
    times, iters, statuses, last = [], [], [], None
    while t_go0 - t >= t_go_end - 1e-9:
        r = planner_step(t, veh, t_go0 - t)
        times.append(r.solve_time_s)
        iters.append(r.iterations)
        statuses.append(r.status)
        last = r.plan if r.plan is not None else last
        t += dt
        if last is None:
            break
        veh = VehicleKinematics(*last.sample(t))
    out = _stats(times)
    out.update({"n": len(times), "n_solved": sum(s is PlanStatus.SOLVED for s in statuses),
                "statuses": {st.value: statuses.count(st) for st in PlanStatus if st in statuses},
                "iter_median": float(np.median(iters)), "iter_max": int(max(iters))})
    return out


def run() -> dict:
    """Run all measurements (about 10-20 s) and return them as a nested dict."""
    result: dict = {}
    plat = _platform()
    for stack in (False, True):
        cfg = MpcConfig(stack_axes=stack)
        for mode in PlannerMode:
            p = LandingPlanner(cfg)
            result[f"final_solve_{mode.value}_{'stacked' if stack else 'separate'}"] = _receding(
                lambda t, v, tg, p=p, mode=mode: p.solve_at(t, v, plat, mode, tg))
    # full plan() loop (search every k replans + tracking), both modes
    cfg = MpcConfig()
    for mode in PlannerMode:
        p = LandingPlanner(cfg)
        veh, t = VehicleKinematics((-15.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.0
        tr, ts, solved, n_solves = [], [], 0, 0
        for _ in range(3000):
            r = p.plan(t, veh, plat, mode)
            if r.status is PlanStatus.FINAL_APPROACH:
                break
            (ts if r.searched else tr).append(r.solve_time_s)
            solved += r.status is PlanStatus.SOLVED
            n_solves += r.n_solves
            t += 0.02
            veh = VehicleKinematics(*p.last_valid_plan.sample(t))
        every = tr + ts
        result[f"plan_loop_{mode.value}"] = {
            "tracking": _stats(tr), "search": _stats(ts), "n_solved": solved, "n": len(every),
            "all_replans": _stats(every), "amortised_ms_per_replan": 1e3 * sum(every) / len(every),
            "qp_solves": n_solves, "approach_duration_s": t}
    # variable vs fixed h, same T_go schedule (8 s -> 0.2 s, LANDING)
    fixed = FixedStepPlanner(dataclasses.replace(cfg), h_s=0.05, n_knots=160)
    result["fixed_h_0.05_n160_landing"] = _receding(
        lambda t, v, tg: fixed.plan(t, v, plat, PlannerMode.LANDING, t_go_s=tg))
    var = result["final_solve_landing_separate"]
    fixed_total = result["fixed_h_0.05_n160_landing"]["total_ms"]
    result["cpu_ratio_fixed_over_variable"] = fixed_total / var["total_ms"]
    for mode in PlannerMode:
        p99 = result[f"plan_loop_{mode.value}"]["tracking"]["p99_ms"]
        result[f"tracking_replan_p99_ms_{mode.value}"] = target(p99, "<=", 1.0, "ms")
    return result


if __name__ == "__main__":
    from bench.figures import flatten, fmt
    for k, v in flatten(run()):
        print(f"{k}: {fmt(v)}")
