"""Replan time in closed loop: every ``LandingPlanner.plan`` call of whole lockstep landings (Sim A, Sim B
and the diagonal approach, seeds 1-3, DGPS only), the shipped config against the per-axis approach
(``config/companion_per_axis_approach.toml``, the default before 2026-12-21), flown alternately in one
process.

Why beside ``bench.mpc_bench``: its receding approach is one synthetic chase whose searches solve two or
three candidates; real flights also slip the committed touchdown, relax a lagged acceleration and, with the
shipped config, solve a too-fast candidate a second time in the track frame, and those searches set the p99.
Times are wall (``perf_counter``) of each call, as the guidance logs them (``PlanRecord.solve_time_s``).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.figures import stats, target

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("sim_a_straight", "sim_b_figure_eight", "sim_a_diagonal")
CONFIGS = {"shipped": "companion.toml", "per_axis": "companion_per_axis_approach.toml"}
TRACKING_P99_MS = 1.0        # issue 15's targets, raw on this machine
EVERY_REPLAN_P99_MS = 3.0


def _ms(values_s: list[float]) -> dict[str, float]:
    a = np.asarray(values_s) * 1e3
    return {"n": int(a.size), "median_ms": round(float(np.median(a)), 4),
            "p99_ms": round(float(np.percentile(a, 99)), 4), "max_ms": round(float(a.max()), 4)}


def replan_times(seeds: tuple[int, ...] = (1, 2, 3)) -> dict[str, dict[str, list[float]]]:
    """Per config: the replan times (s) of every ``plan`` call, split into tracking and searched ones."""
    from companion.common.configio import load_toml
    from companion.mpc import LandingPlanner
    from sitl.harness.companion_config import load_guidance_file
    from sitl.harness.lockstep import LockstepLanding
    from sitl.scenario import scenario_from_dict

    guidance = {k: load_guidance_file(ROOT / "config" / f).guidance for k, f in CONFIGS.items()}
    out: dict[str, dict[str, list[float]]] = {k: {"tracking": [], "search": []} for k in CONFIGS}
    current: list[str] = []
    original = LandingPlanner.plan

    def timed(self: LandingPlanner, *args: Any, **kwargs: Any) -> Any:
        r = original(self, *args, **kwargs)
        out[current[0]]["search" if r.searched else "tracking"].append(r.solve_time_s)
        return r

    LandingPlanner.plan = timed          # type: ignore[method-assign]
    try:
        for name in SCENARIOS:
            d = load_toml(ROOT / "config" / "scenarios" / f"{name}.toml")
            d["mission"]["vision"] = False
            for seed in seeds:
                for key, cfg in guidance.items():
                    current[:] = [key]
                    LockstepLanding(scenario_from_dict(d, name), seed=seed, config=cfg).run()
    finally:
        LandingPlanner.plan = original   # type: ignore[method-assign]
    return out


def run(seeds: tuple[int, ...] = (1, 2, 3), repeats: int = 3) -> dict[str, Any]:
    """``repeats`` times the same flights (this VM's speed drifts over minutes: the median of the repeats'
    p99 is the figure judged, their range beside it); the ratio shipped / per-axis is taken within each
    repeat."""
    t0 = time.perf_counter()
    per: dict[str, dict[str, list[float]]] = {k: {} for k in CONFIGS}
    ratio: list[float] = []
    last: dict[str, Any] = {}
    for _ in range(repeats):
        times = replan_times(seeds)
        for key, t in times.items():
            every = t["tracking"] + t["search"]
            last[key] = {"tracking": _ms(t["tracking"]), "search": _ms(t["search"]),
                         "every_replan": _ms(every)}
            for part, fig in last[key].items():
                for name in ("median_ms", "p99_ms", "max_ms"):
                    per[key].setdefault(f"{part}_{name}", []).append(fig[name])
        shipped, per_axis = last["shipped"]["every_replan"], last["per_axis"]["every_replan"]
        ratio.append(shipped["p99_ms"] / per_axis["p99_ms"])
    result: dict[str, Any] = {"flights": f"{', '.join(SCENARIOS)}; seeds {list(seeds)}; DGPS only",
                              "repeats": repeats}
    for key in CONFIGS:
        figs: dict[str, Any] = {"replans_per_repeat": last[key]["every_replan"]["n"]}
        figs.update({k: stats(v) for k, v in per[key].items()})
        figs["tracking_p99"] = target(stats(per[key]["tracking_p99_ms"]), "<=", TRACKING_P99_MS, "ms")
        figs["every_replan_p99"] = target(stats(per[key]["every_replan_p99_ms"]), "<=", EVERY_REPLAN_P99_MS,
                                          "ms")
        result[key] = figs
    result["every_replan_p99_shipped_over_per_axis"] = stats(ratio)
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    return result


if __name__ == "__main__":
    from bench.figures import flatten, fmt
    from bench.machine import machine

    print(machine())
    for k, v in flatten(run()):
        print(f"{k}: {fmt(v)}")
