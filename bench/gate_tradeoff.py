"""Touchdown gate trade-off: the default gate against ``always_hold`` on the same campaign variants.

``python -m bench.gate_tradeoff [RUNS] [--workers K]`` flies campaign_ab seeds 0..RUNS-1 (default 200)
twice, lockstep, with the default guidance and with ``TouchdownGateConfig(always_hold=True)``, and prints
success, median time to touchdown, median time over the time-optimal bound and median touchdown error.
Not part of ``make bench`` (minutes of CPU). campaign_ab seeds 0-399 were looked at while tuning the gate
(docs/tuning-history.md): its figures on them are on the tuning set.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
from concurrent.futures import ProcessPoolExecutor
from typing import Any


def _one(args: tuple[int, bool]) -> dict[str, Any]:
    from companion.guidance import GuidanceConfig
    from companion.mission.touchdown_gate import TouchdownGateConfig
    from sitl.harness.campaign import failure_cause, variant
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report
    from sitl.scenario import resolve_scenario_path

    seed, always = args
    sc = variant(str(resolve_scenario_path("campaign_ab")), seed)
    cfg = dataclasses.replace(GuidanceConfig(), touchdown_gate=TouchdownGateConfig(always_hold=always))
    rep = build_report(LockstepLanding(sc, seed=seed, vision=False, config=cfg).run())
    td = rep.get("touchdown") or {}
    return {"seed": seed, "success": bool(rep["success"]), "cause": failure_cause(rep, sc.limits),
            "t": rep.get("time_to_touchdown_s"), "bound": rep.get("time_optimal_bound_s"),
            "err": td.get("horizontal_error_m")}


def run(runs: int = 200, workers: int = 2) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for always in (False, True):
        with ProcessPoolExecutor(workers) as ex:
            rows = list(ex.map(_one, [(s, always) for s in range(runs)]))
        ok = [r for r in rows if r["success"]]
        out["always_hold" if always else "default"] = {
            "success_rate": round(len(ok) / len(rows), 4),
            "time_to_touchdown_s_median": round(statistics.median(r["t"] for r in ok), 2) if ok else None,
            "time_over_bound_median": round(statistics.median(r["t"] / r["bound"] for r in ok
                                                              if r["t"] and r["bound"]), 3) if ok else None,
            "horizontal_error_m_median": round(statistics.median(r["err"] for r in ok), 4) if ok else None,
            "failures": [(r["seed"], r["cause"]) for r in rows if not r["success"]],
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="?", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    for k, v in run(a.runs, a.workers).items():
        print(k, v)


if __name__ == "__main__":
    main()
