"""``make bench``: every benchmark, printed and written as one JSON file.

Each section records the load average before and after it; the run records the machine (CPU model,
logical cores, Python and library versions), the date and the commit. Figures are raw: what was measured
on this machine, nothing scaled to another one. Repeated measurements are median and [min, max]; a figure
with a target is printed with "met" or "MISSED". Ratios are only taken between two peers doing the same
work in the same run. The JSON (``bench/out/results.json``, or ``--json FILE``) is what
``tools/results_page.py`` turns into docs/results.md. Absolute wall-clock figures are never asserted in
tests.

A section is ``section(title, fn, results)``: ``fn()`` returns the section's figures (a dict, nested dicts
allowed; ``bench.figures.stats`` for repeats, ``bench.figures.target`` for a figure with a target).
"""

from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench.figures import flatten, fmt, targets
from bench.machine import load_average, machine, utc_now

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_JSON = ROOT / "bench" / "out" / "results.json"
SCHEMA = 1

# ``--only``: sections whose title contains this text run, the others are left out of the run (a module
# setting, so a section added as one ``section(...)`` line needs nothing else)
_only: str | None = None


def section(title: str, fn: Callable[[], dict[str, Any]], results: dict[str, Any]) -> bool:
    """Run one benchmark section, print its figures, record them in ``results[title]`` with the load
    average before and after and the wall time. A section that raises is recorded as its error."""
    if _only is not None and _only.lower() not in title.lower():
        return True
    print(f"\n== {title}", flush=True)
    rec: dict[str, Any] = {"started_utc": utc_now(), "load_average_before": load_average()}
    t0 = time.perf_counter()
    try:
        figures = fn()
    except Exception:
        traceback.print_exc()
        rec.update(error=traceback.format_exc(limit=3), wall_s=round(time.perf_counter() - t0, 1),
                   load_average_after=load_average())
        results[title] = rec
        return False
    rec.update(wall_s=round(time.perf_counter() - t0, 1), load_average_after=load_average(), figures=figures)
    for k, v in flatten(figures):
        print(f"  {k:56s} {fmt(v)}")
    print(f"  ({rec['wall_s']:.1f} s; load average {rec['load_average_before']} -> "
          f"{rec['load_average_after']})", flush=True)
    results[title] = rec
    return True


def _commit() -> str | None:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if head.returncode != 0:
        return None
    return head.stdout.strip() + (" (with uncommitted changes)" if dirty.stdout.strip() else "")


def _print_targets(sections: dict[str, Any]) -> None:
    print("\n== targets (raw figures on this machine)")
    for title, rec in sections.items():
        for key, t in targets(rec.get("figures") or {}):
            print(f"  {t['status']:6s} {fmt(t['value'])} (target {t['target']})  {title}: {key}")
    failed = [title for title, rec in sections.items() if "error" in rec]
    for title in failed:
        print(f"  ERROR  section failed: {title}")


def _bench(name: str) -> Any:
    """A bench module, imported when its section runs (an import error is that section's error)."""
    return importlib.import_module(f"bench.{name}")


def run_sections(quick: bool, results: dict[str, Any], plots: Path = Path("runs/bench")) -> bool:
    sec = 5.0 if quick else 20.0
    ok = True
    ok &= section("physics 1 kHz: real-time factor", lambda: _bench("physics_bench").run(sec), results)
    ok &= section("physics 1 kHz + estimator + INDI 1 kHz: real-time factor; INDI vs PID position RMS under "
                  "eq. 19", lambda: _bench("control_bench").run(sec, quick=quick), results)
    ok &= section("MPC replan time (3 axes, N = 20); variable vs fixed h", lambda: _bench("mpc_bench").run(),
                  results)
    ok &= section("MPC replan time in closed loop (lockstep Sim A, Sim B, diagonal; seeds 1-3): shipped "
                  "config vs per-axis approach", lambda: _bench("replan_closed_loop").run(), results)
    ok &= section("MPC QP solvers on the planner's recorded QPs (N = 10-80): OSQP, DAQP, ProxSuite, PIQP, "
                  "Clarabel", lambda: _bench("qp_solvers").run(quick, plots / "qp_solvers.png"), results)
    ok &= section("MPC replan time vs N = 10-160 (targets: log-log slope <= 1.1 for N = 20-160; every "
                  "receding QP solved)",
                  lambda: _bench("mpc_scaling").run(plot_path=plots / "mpc_scaling.png"), results)
    ok &= section("whole landings (lockstep, DGPS only)", lambda: _bench("landing_bench").run(quick), results)
    ok &= section("camera renderer 640x480 (SITL)", lambda: _bench("camera_bench").run(), results)
    ok &= section("vision: detector 640x480 on one core; lockstep vision landings",
                  lambda: _bench("vision_bench").run(quick=quick), results)
    ok &= section("lens distortion (sim_a_wide_lens): calibrated vs pinhole assumed; render, undistort",
                  lambda: _bench("lens_bench").run((1,) if quick else (1, 2, 3)), results)
    ok &= section("landing pads side by side: rings vs AprilTag on the same Sim A approach and decoys",
                  lambda: _bench("pad_bench").run(quick, str(plots / "pad_bench.png")), results)
    ok &= section("CPU budget: Sim A real time with vision, the companion on one core and at a quarter "
                  "of it (python -m bench.cpu_budget for more runs)",
                  lambda: _bench("cpu_budget").bench_section(quick), results)
    ok &= section("Monte Carlo campaign throughput (campaign_ab): local workers vs Ray",
                  lambda: _bench("campaign_bench").run(quick), results)
    return bool(ok)


def main(argv: list[str] | None = None) -> int:
    global _only
    ap = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (fewer repeats)")
    ap.add_argument("--json", metavar="FILE", type=Path, default=DEFAULT_JSON,
                    help=f"where the figures go as JSON (default {DEFAULT_JSON.relative_to(ROOT)})")
    ap.add_argument("--plots", metavar="DIR", type=Path, default=Path("runs/bench"),
                    help="where the plots go (runs/bench)")
    ap.add_argument("--only", metavar="TEXT", help="only the sections whose title contains TEXT")
    args = ap.parse_args(argv)
    _only = args.only
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "command": "python -m bench.run" + "".join(f" {a}" for a in (sys.argv[1:] if argv is None else argv)),
        "quick": args.quick, "only": args.only,
        "machine": machine(), "commit": _commit(),
        "started_utc": utc_now(), "load_average_start": load_average(),
    }
    sections: dict[str, Any] = {}
    try:
        ok = run_sections(args.quick, sections, args.plots)
    finally:
        _only = None
    doc.update(finished_utc=utc_now(), load_average_end=load_average(), sections=sections)
    _print_targets(sections)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=1, default=str) + "\n")
    print(f"\nfigures written to {args.json}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
