"""Replan cost against the horizon N (issue 18, item 3): the planner as it is, N = 10 .. 160, both modes.

Per N and mode, on the synthetic approach of ``bench.mpc_bench`` (platform at 3 m/s, 2 m roof):

- **receding approach**: one forced solve per replan (``solve_at``, T_go 8 s -> 0.2 s every 20 ms, the
  vehicle flying the last plan): its time and its statuses, replan-level (solved / inaccurate / capped
  / ...) and QP-level (OSQP's verdict on every solve, the tight retries counted);
- **plan loop**: ``plan()`` every 20 ms from 15 m behind until FINAL_APPROACH: tracking replans and
  re-search replans apart, and the amortised cost per replan.

Times are the CPU time of the process around each call (``time.process_time``: the machine is shared,
another user's load is not the planner's cost) and, beside it, the planner's own wall time
(``PlanResult.solve_time_s``). The log-log slope of each median between N = 20 and 160 (two-point and
least-squares over 20, 40, 80, 160) is the growth exponent (target <= 1.1: at most linear).

    python -m bench.mpc_scaling --plot mpc_scaling.png
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from companion.mpc import (
    LandingPlanner,
    MpcConfig,
    PlannerMode,
    PlanStatus,
    PlatformPrediction,
    VehicleKinematics,
)
from companion.mpc.qp import LandingQp

NS = (10, 20, 40, 80, 160)
SLOPE_NS = (20, 40, 80, 160)
DT_S = 0.02
CPU_BUDGET_S = 30.0     # per (N, mode) and loop: a longer run stops there and says so ("truncated")


def _platform() -> PlatformPrediction:
    return PlatformPrediction(0.0, (0.0, 0.0, 2.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0)


def _stats(cpu_s: list[float], wall_s: list[float]) -> dict[str, Any]:
    if not cpu_s:
        return {"n": 0, "cpu_median_ms": math.nan, "cpu_p99_ms": math.nan, "cpu_max_ms": math.nan,
                "wall_median_ms": math.nan, "wall_p99_ms": math.nan}
    c, w = np.array(cpu_s) * 1e3, np.array(wall_s) * 1e3
    return {"n": len(cpu_s), "cpu_median_ms": float(np.median(c)), "cpu_p99_ms": float(np.percentile(c, 99)),
            "cpu_max_ms": float(c.max()), "wall_median_ms": float(np.median(w)),
            "wall_p99_ms": float(np.percentile(w, 99))}


class QpCounter:
    """A landing-QP observer (OSQP or DAQP) that counts the solver's verdicts (and the tight retries)."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def __call__(self, qp: Any, lo: Any, hi: Any, status: Any, x: Any, iterations: int,
                 solve_s: float) -> None:
        key = status.value + (" (retry)" if qp.last_solve_tight else "")
        self.counts[key] = self.counts.get(key, 0) + 1


def receding(n: int, mode: PlannerMode, t_go0: float = 8.0, t_go_end: float = 0.2,
             budget_s: float = CPU_BUDGET_S) -> dict[str, Any]:
    """The forced receding approach at horizon ``n``: times, replan statuses, QP statuses. A failed
    replan leaves the vehicle where it was (the next one is posed from the same state), so every replan
    of the schedule is counted."""
    p = LandingPlanner(MpcConfig(horizon_steps=n))
    plat = _platform()
    veh, t = VehicleKinematics((-10.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.0
    cpu, wall, statuses, last = [], [], [], None
    counter = QpCounter()
    LandingQp.observers.append(counter)
    truncated = False
    try:
        while t_go0 - t >= t_go_end - 1e-9:
            if sum(cpu) > budget_s:
                truncated = True
                break
            c0 = time.process_time()
            r = p.solve_at(t, veh, plat, mode, t_go0 - t)
            cpu.append(time.process_time() - c0)
            wall.append(r.solve_time_s)
            statuses.append(r.status)
            last = r.plan if r.plan is not None else last
            t += DT_S
            if last is not None:        # no plan yet: the next replan starts from the same state
                veh = VehicleKinematics(*last.sample(t))
    finally:
        LandingQp.observers.remove(counter)
    out = _stats(cpu, wall)
    out["statuses"] = {st.value: statuses.count(st) for st in PlanStatus if st in statuses}
    out["qp_statuses"] = dict(sorted(counter.counts.items()))
    out["all_solved"] = (not truncated and out["statuses"].get("solved", 0) == len(statuses)
                         and set(counter.counts) == {"solved"})
    out["truncated"] = truncated
    return out


def plan_loop(n: int, mode: PlannerMode, max_replans: int = 3000, budget_s: float = CPU_BUDGET_S
              ) -> dict[str, Any]:
    """``plan()`` every 20 ms until FINAL_APPROACH: tracking and re-search replans apart."""
    p = LandingPlanner(MpcConfig(horizon_steps=n))
    plat = _platform()
    veh, t = VehicleKinematics((-15.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.0
    tr_c, tr_w, se_c, se_w = [], [], [], []
    solved = n_solves = 0
    truncated = False
    for _ in range(max_replans):
        if sum(tr_c) + sum(se_c) > budget_s:
            truncated = True
            break
        c0 = time.process_time()
        r = p.plan(t, veh, plat, mode)
        c = time.process_time() - c0
        if r.status is PlanStatus.FINAL_APPROACH:
            break
        (se_c if r.searched else tr_c).append(c)
        (se_w if r.searched else tr_w).append(r.solve_time_s)
        solved += r.status is PlanStatus.SOLVED
        n_solves += r.n_solves
        t += DT_S
        if p.last_valid_plan is None:
            break
        veh = VehicleKinematics(*p.last_valid_plan.sample(t))
    every = tr_c + se_c
    return {"tracking": _stats(tr_c, tr_w), "search": _stats(se_c, se_w), "replans": len(every),
            "solved": solved, "qp_solves": n_solves,
            "amortised_cpu_ms": 1e3 * sum(every) / max(len(every), 1), "approach_s": t,
            "truncated": truncated}


def slope(ns: tuple[int, ...], values: list[float]) -> dict[str, float]:
    """Log-log growth of ``values`` over ``ns``: two-point (first to last) and least squares."""
    x, y = np.log(np.array(ns, dtype=float)), np.log(np.array(values, dtype=float))
    if not np.all(np.isfinite(y)):
        return {"two_point": math.nan, "fit": math.nan}
    return {"two_point": float((y[-1] - y[0]) / (x[-1] - x[0])), "fit": float(np.polyfit(x, y, 1)[0])}


def series(res: dict[str, Any], ns: tuple[int, ...]) -> dict[str, Callable[[int, str], float]]:
    return {"receding (1 solve)": lambda n, m: res[f"N{n}/{m}"]["receding"]["cpu_median_ms"],
            "tracking replan": lambda n, m: res[f"N{n}/{m}"]["plan_loop"]["tracking"]["cpu_median_ms"],
            "search replan": lambda n, m: res[f"N{n}/{m}"]["plan_loop"]["search"]["cpu_median_ms"],
            "amortised per replan": lambda n, m: res[f"N{n}/{m}"]["plan_loop"]["amortised_cpu_ms"]}


def run(ns: tuple[int, ...] = NS, plot_path: Path | None = None, verbose: bool = True) -> dict[str, Any]:
    """Measure every N and mode; the figures, the slopes, the targets' verdicts."""
    from bench.qp_solvers import machine
    before = machine()
    t0 = time.perf_counter()
    res: dict[str, Any] = {}
    for n in ns:
        for mode in PlannerMode:
            res[f"N{n}/{mode.value}"] = {"receding": receding(n, mode), "plan_loop": plan_loop(n, mode)}
            if verbose:
                r = res[f"N{n}/{mode.value}"]
                print(f"  N={n:3d} {mode.value:9s} receding {r['receding']['cpu_median_ms']:.3f} ms "
                      f"{r['receding']['statuses']} {r['receding']['qp_statuses']}; tracking "
                      f"{r['plan_loop']['tracking'].get('cpu_median_ms', math.nan):.3f} ms, search "
                      f"{r['plan_loop']['search'].get('cpu_median_ms', math.nan):.3f} ms", file=sys.stderr,
                      flush=True)
    slopes: dict[str, Any] = {}
    sl_ns = tuple(n for n in SLOPE_NS if n in ns)
    if len(sl_ns) >= 2:
        for name, get in series(res, ns).items():
            for mode in PlannerMode:
                slopes[f"{name}/{mode.value}"] = slope(sl_ns, [get(n, mode.value) for n in sl_ns])
    targets = {
        "receding_all_solved": {f"N{n}/{m.value}": res[f"N{n}/{m.value}"]["receding"]["all_solved"]
                                for n in ns for m in PlannerMode},
        "slope_le_1.1": {k: v["two_point"] <= 1.1 and v["fit"] <= 1.1 for k, v in slopes.items()},
    }
    if 20 in ns:
        targets["tracking_p99_N20_le_0.5ms"] = {
            m.value: res[f"N20/{m.value}"]["plan_loop"]["tracking"]["cpu_p99_ms"] <= 0.5 for m in PlannerMode}
    out = {"machine_before": before, "machine_after": machine(), "wall_s": time.perf_counter() - t0,
           "results": res, "slopes": slopes, "targets": targets}
    if verbose:
        print_table(out, ns)
    if plot_path is not None:
        plot(out, ns, plot_path)
        out["plot"] = str(plot_path)
    return out


def print_table(out: dict[str, Any], ns: tuple[int, ...]) -> None:
    b, a = out["machine_before"], out["machine_after"]
    print(f"machine: {b['cpu']}, {b['cores']} cores; load avg before {b['load_avg']}, after {a['load_avg']}")
    print(f"{'N':>4s} {'mode':9s} {'receding med/p99 ms':>20s} {'tracking med/p99':>17s} "
          f"{'search med/p99':>17s} {'amort.':>7s} {'loop ok':>9s}  receding statuses / QP statuses")
    for n in ns:
        for mode in PlannerMode:
            r = out["results"][f"N{n}/{mode.value}"]
            rc, tr, se = r["receding"], r["plan_loop"]["tracking"], r["plan_loop"]["search"]
            print(f"{n:4d} {mode.value:9s} {rc['cpu_median_ms']:9.3f}/{rc['cpu_p99_ms']:9.3f} "
                  f"{tr.get('cpu_median_ms', math.nan):8.3f}/{tr.get('cpu_p99_ms', math.nan):8.3f} "
                  f"{se.get('cpu_median_ms', math.nan):8.3f}/{se.get('cpu_p99_ms', math.nan):8.3f} "
                  f"{r['plan_loop']['amortised_cpu_ms']:7.3f} "
                  f"{r['plan_loop']['solved']:4d}/{r['plan_loop']['replans']:<4d}  "
                  f"{rc['statuses']} / {rc['qp_statuses']}"
                  + "".join(f" [{k} truncated at {CPU_BUDGET_S:.0f} s CPU]" for k, v in
                            (("receding", rc), ("plan loop", r["plan_loop"])) if v["truncated"]))
    print("log-log slope of the median CPU time, N = 20..160 (two-point / least squares):")
    for k, v in out["slopes"].items():
        print(f"  {k:36s} {v['two_point']:5.2f} / {v['fit']:5.2f}")
    for k, v in out["targets"].items():
        print(f"target {k}: {'met' if all(v.values()) else 'MISSED'} {v}")


def plot(out: dict[str, Any], ns: tuple[int, ...], path: Path) -> None:
    """Median CPU time per replan vs N, log-log, one panel per mode, the slope in the legend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for ax, mode in zip(axes, PlannerMode):
        for name, get in series(out["results"], ns).items():
            s = out["slopes"].get(f"{name}/{mode.value}", {}).get("fit", math.nan)
            ax.loglog(ns, [get(n, mode.value) for n in ns], "o-", label=f"{name} (slope {s:.2f})")
        ref = [ns[0], ns[-1]]
        base = out["results"][f"N{ns[0]}/{mode.value}"]["receding"]["cpu_median_ms"]
        ax.loglog(ref, [base, base * ns[-1] / ns[0]], "k:", label="slope 1")
        ax.set_title(f"{mode.value}: CPU time per replan (median)")
        ax.set_xlabel("horizon N")
        ax.set_xticks(list(ns), [str(n) for n in ns])
        ax.minorticks_off()
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("ms")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.mpc_scaling", description=__doc__.split("\n")[0])
    ap.add_argument("--n", default=",".join(map(str, NS)), help="horizons N, comma-separated")
    ap.add_argument("--plot", type=Path, default=None, help="write the log-log plot (PNG) here")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = ap.parse_args(argv)
    out = run(tuple(int(x) for x in args.n.split(",")), args.plot)
    if args.json is not None:
        import json
        args.json.write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
