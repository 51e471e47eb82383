"""``make bench``: every benchmark, printed. Ratios are against a baseline measured in the same run
(these machines are noisy); absolute wall-clock figures are printed, never asserted in tests."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def section(title: str, fn: Callable[[], dict[str, Any]], results: dict[str, Any]) -> bool:
    print(f"\n== {title}", flush=True)
    t0 = time.perf_counter()
    try:
        res = fn()
    except Exception:
        traceback.print_exc()
        results[title] = {"error": traceback.format_exc(limit=3)}
        return False
    for k, v in res.items():
        if isinstance(v, (dict, list)):
            v = json.dumps(v)
        print(f"  {k:48s} {_fmt(v)}")
    print(f"  ({time.perf_counter() - t0:.1f} s)")
    results[title] = res
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.run")
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--json", metavar="FILE", help="also write all figures as JSON")
    ap.add_argument("--plots", metavar="DIR", default="runs/bench", help="where the plots go (runs/bench)")
    args = ap.parse_args(argv)
    sec = 5.0 if args.quick else 20.0
    results: dict[str, Any] = {}
    ok = True

    from bench import control_bench, physics_bench
    ok &= section("physics 1 kHz: real-time factor (target >= 20x with the controller)",
                  lambda: physics_bench.run(sec), results)
    ok &= section("physics 1 kHz + estimator + INDI 1 kHz: real-time factor (target >= 20x); "
                  "INDI vs PID position RMS under eq. 19", lambda: control_bench.run(sec), results)
    try:
        from bench import mpc_bench
        ok &= section("MPC replan time (3 axes, N = 20; target p99 <= 1 ms); variable vs fixed h",
                      mpc_bench.run, results)
    except ImportError as e:
        print(f"mpc bench unavailable: {e}")
    try:
        from bench import qp_solvers
        ok &= section("MPC QP solvers on the planner's recorded QPs (N = 10-80): OSQP, DAQP, ProxSuite, "
                      "PIQP, Clarabel",
                      lambda: qp_solvers.run(args.quick, Path(args.plots) / "qp_solvers.png"), results)
    except ImportError as e:
        print(f"qp solver bench unavailable: {e}")
    from bench import mpc_scaling
    ok &= section("MPC replan time vs N = 10-160 (targets: log-log slope <= 1.1 for N = 20-160; every "
                  "receding QP solved)",
                  lambda: mpc_scaling.run(plot_path=Path(args.plots) / "mpc_scaling.png"), results)
    try:
        from bench import landing_bench
        ok &= section("whole landings (lockstep, DGPS only)", lambda: landing_bench.run(args.quick), results)
    except ImportError as e:
        print(f"landing bench unavailable: {e}")
    try:
        from bench import camera_bench, vision_bench
        ok &= section("camera renderer 640x480 (SITL)", camera_bench.run, results)
        ok &= section("detector 640x480, one core: fps full frame / with the tracker ROI (target >= 100)",
                      vision_bench.run, results)
    except ImportError as e:
        print(f"vision benches unavailable: {e}")
    try:
        from bench import lens_bench
        ok &= section("lens distortion (sim_a_wide_lens): calibrated vs pinhole assumed; render, undistort",
                      lambda: lens_bench.run((1,) if args.quick else (1, 2, 3)), results)
    except ImportError as e:
        print(f"lens bench unavailable: {e}")
    try:
        from bench import pad_bench
        pad_plot = os.path.join(os.path.dirname(args.json) or ".", "pad_bench.png") if args.json \
            else os.path.join("bench-out", "pad_bench.png")
        ok &= section("landing pads side by side: rings vs AprilTag on the same Sim A approach and decoys",
                      lambda: pad_bench.run(args.quick, pad_plot), results)
    except ImportError as e:
        print(f"pad bench unavailable: {e}")
    try:
        from bench import cpu_budget
        ok &= section("CPU budget: Sim A real time with vision, the companion on one core and at a quarter "
                      "of it (python -m bench.cpu_budget for more runs)",
                      lambda: cpu_budget.bench_section(args.quick), results)
    except ImportError as e:
        print(f"cpu budget bench unavailable: {e}")
    try:
        from bench import campaign_bench
        ok &= section("Monte Carlo campaign throughput (campaign_ab): local workers vs Ray",
                      lambda: campaign_bench.run(args.quick), results)
    except ImportError as e:
        print(f"campaign bench unavailable: {e}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2, default=str)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
