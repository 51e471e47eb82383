"""Whole-landing benchmarks (lockstep, DGPS only): variable vs fixed sampling time, the MPC against the
precision-landing baseline, landing time against the time-optimal bound, and the lockstep real-time
factor of a whole landing.

``{scenario}/variable_vs_fixed_h`` puts the two MPC kinds side by side on Simulations A and B: outcome,
touchdown error, total planning CPU (the sum of every replan's wall time, T_A searches included), replans
and their statuses, and the fixed/variable CPU ratio. The fixed-h baseline is ``GuidanceKind.MPC_FIXED_H``
with ``GuidanceConfig``'s defaults (h = 0.1 s, 200 knots: see docs/planner.md). Each scenario is also
flown with the touchdown gate off (its peer), and on seeds 2 and 3; the real-time factor of the MPC
landing is the median and range of ``RTF_RUNS`` identical runs (target >= 20x on the median).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from bench.figures import stats, target
from companion.guidance import GuidanceConfig, GuidanceKind
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import load_scenario

SCENARIOS = ("sim_a_straight", "sim_b_figure_eight")
RTF_RUNS = 5
OTHER_SEEDS = (2, 3)         # accuracy on more than one seed (seed 1 is the side-by-side above)


def fly(name: str, kind: GuidanceKind, seed: int = 1, gate: bool = True) -> dict[str, Any]:
    cfg = GuidanceConfig(kind=kind)
    if not gate:
        cfg = dataclasses.replace(cfg, touchdown_gate=dataclasses.replace(cfg.touchdown_gate, enabled=False))
    run = LockstepLanding(load_scenario(name), seed=seed, config=cfg, vision=False).run()
    rep = build_report(run)
    plans = run.guidance.log.plans
    rep["planning_cpu_s"] = sum(p.solve_time_s for p in plans)
    return rep


def _row(rep: dict[str, Any]) -> dict[str, Any]:
    td = rep.get("touchdown") or {}
    return {
        "outcome": rep["outcome"], "success": rep["success"],
        "time_to_touchdown_s": rep["time_to_touchdown_s"],
        "time_optimal_bound_s": rep["time_optimal_bound_s"],
        "horizontal_error_m": td.get("horizontal_error_m"),
        "horizontal_relative_speed_m_s": td.get("horizontal_relative_speed_m_s"),
        "vertical_speed_m_s": td.get("vertical_speed_m_s"),
        "roll_deg": td.get("roll_deg"), "pitch_deg": td.get("pitch_deg"),
        "planning_cpu_s": round(rep["planning_cpu_s"], 4), "solves": rep["mpc"]["solves"],
        "statuses": rep["mpc"]["statuses"], "touchdown_gate_held_s": rep["touchdown_gate"]["held_s"],
        "realtime_factor": rep["realtime_factor"],
    }


def _side_by_side(var: dict[str, Any], fixed: dict[str, Any]) -> dict[str, Any]:
    keys = ("outcome", "horizontal_error_m", "planning_cpu_s", "solves", "statuses")
    cpu_v, cpu_f = var["planning_cpu_s"], fixed["planning_cpu_s"]
    return {"variable_h": {k: var[k] for k in keys}, "fixed_h": {k: fixed[k] for k in keys},
            "planning_cpu_fixed_over_variable": round(cpu_f / cpu_v, 2) if cpu_v else None}


def run(quick: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {}
    kinds = (GuidanceKind.MPC, GuidanceKind.MPC_FIXED_H, GuidanceKind.BASELINE)
    for name in SCENARIOS:
        for kind in kinds:
            rep = fly(name, kind)
            out[f"{name}/{kind.value}"] = _row(rep)
            if kind is GuidanceKind.MPC and rep["time_to_touchdown_s"] and rep["time_optimal_bound_s"]:
                out[f"{name}/mpc_time_over_bound"] = round(rep["time_to_touchdown_s"]
                                                           / rep["time_optimal_bound_s"], 3)
        out[f"{name}/variable_vs_fixed_h"] = _side_by_side(out[f"{name}/{GuidanceKind.MPC.value}"],
                                                           out[f"{name}/{GuidanceKind.MPC_FIXED_H.value}"])
        # the touchdown gate's peer: the same landing with the gate off (it commits whenever the plan does)
        out[f"{name}/mpc_without_touchdown_gate"] = _row(fly(name, GuidanceKind.MPC, gate=False))
        for seed in () if quick else OTHER_SEEDS:
            out[f"{name}/mpc_seed{seed}"] = _row(fly(name, GuidanceKind.MPC, seed))
    # the real-time factor: these VMs' CPU time per run varies by up to 1.6x between identical runs
    # (deterministic landings, same instructions), so each scenario is flown RTF_RUNS times: median and
    # range, the target judged on the median
    runs = 2 if quick else RTF_RUNS
    for name in SCENARIOS:
        rtfs = [out[f"{name}/mpc"]["realtime_factor"]] + [fly(name, GuidanceKind.MPC)["realtime_factor"]
                                                          for _ in range(runs - 1)]
        out[f"{name}/mpc_lockstep_realtime_factor"] = target(stats([r for r in rtfs if r]), ">=", 20.0, "x")
    return out
