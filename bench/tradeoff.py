"""The time weight's trade-off (issue 15): ``[mpc] w_a_1_s2`` against success, accuracy and time.

For each W_A, ``campaign_ab`` flown lockstep (DGPS only) on the same seeds through ``sitl campaign
--config`` (a companion config file holding only ``[mpc] w_a_1_s2``; everything else the shipped
defaults): success (Wilson 95 % interval), touchdown error p50 / p99, time over the time-optimal bound
p50 / p90, unsafe outcomes. The Pareto front is the set of weights no other weight beats on both success
and time over the bound (p50); the plot draws time over the bound against success, one point per weight.

    python -m bench.tradeoff --weights 0.02,0.05,0.1,0.2,0.5 --runs 200 --seed 0 \\
        --out runs/tradeoff --plot runs/tradeoff/tradeoff.png

Each weight's campaign lives in ``OUT/w_<W_A>/`` and resumes where it stopped. Not part of ``make bench``
(1,000 landings: about an hour of CPU on a 2-core machine). The seeds flown are tuning seeds: the default
is chosen on them (docs/planner.md, "Touchdown time"); held-out figures come from another range.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from bench.machine import load_average, machine

DEFAULT_WEIGHTS = (0.02, 0.05, 0.1, 0.2, 0.5)
SCENARIO = "campaign_ab"


def config_text(w_a: float) -> str:
    """The companion config of one weight: only W_A set, the shipped defaults elsewhere."""
    return (f"# bench.tradeoff: W_A = {w_a:g}, everything else the shipped defaults\n"
            f"[mpc]\nw_a_1_s2 = {w_a!r}\n")


def row(w_a: float, summary: dict[str, Any]) -> dict[str, Any]:
    """One weight's figures from its campaign summary."""
    err, tob = summary.get("horizontal_error_m") or {}, summary.get("time_over_bound") or {}
    return {"w_a_1_s2": w_a, "runs": summary["runs"], "success_rate": summary["success_rate"],
            "success_rate_ci95": summary["success_rate_ci95"], "unsafe_outcomes": summary["unsafe_outcomes"],
            "error_p50_m": err.get("p50"), "error_p99_m": err.get("p99"),
            "time_over_bound_p50": tob.get("p50"), "time_over_bound_p90": tob.get("p90"),
            "stages_median_s": summary.get("stages_median_s", {}),
            "failures_by_cause": summary.get("failures_by_cause", {})}


def pareto(rows: list[dict[str, Any]]) -> list[float]:
    """The weights on the front: no other weight has success >= and time over the bound (p50) <=, one of
    them strictly."""
    def beats(a: dict[str, Any], b: dict[str, Any]) -> bool:
        ge = a["success_rate"] >= b["success_rate"] and a["time_over_bound_p50"] <= b["time_over_bound_p50"]
        gt = a["success_rate"] > b["success_rate"] or a["time_over_bound_p50"] < b["time_over_bound_p50"]
        return ge and gt
    ok = [r for r in rows if r["time_over_bound_p50"] is not None]
    return [r["w_a_1_s2"] for r in ok if not any(beats(o, r) for o in ok if o is not r)]


def plot(rows: list[dict[str, Any]], front: list[float], default: float, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for r in rows:
        if r["time_over_bound_p50"] is None:
            continue
        x, y = r["time_over_bound_p50"], 100.0 * r["success_rate"]
        lo, hi = (100.0 * v for v in r["success_rate_ci95"])
        on = r["w_a_1_s2"] in front
        ax.errorbar([x], [y], yerr=[[y - lo], [hi - y]], xerr=[[0.0], [r["time_over_bound_p90"] - x]],
                    fmt="o" if on else "s", color="C0" if on else "0.6", capsize=3)
        label = f"W_A {r['w_a_1_s2']:g}" + (" (default)" if r["w_a_1_s2"] == default else "")
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(6, 6), fontsize=8)
    pts = sorted((r["time_over_bound_p50"], 100.0 * r["success_rate"])
                 for r in rows if r["w_a_1_s2"] in front)
    if len(pts) > 1:
        ax.plot(*zip(*pts), "-", color="C0", lw=1, label="Pareto front")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlabel("time over the time-optimal bound, p50 (bar to p90)")
    ax.set_ylabel("success, % (Wilson 95 % interval)")
    ax.set_title(f"{SCENARIO}: the time weight W_A, {rows[0]['runs']} runs each", fontsize=10)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run(weights: tuple[float, ...] = DEFAULT_WEIGHTS, runs: int = 200, seed: int = 0,
        out: Path = Path("runs/tradeoff"), workers: int | None = None, plot_path: Path | None = None,
        verbose: bool = True) -> dict[str, Any]:
    """Fly (or resume) each weight's campaign; the table, the front, the default's place on it."""
    from companion.mpc import MpcConfig
    from sitl.harness.campaign import run_campaign

    before = load_average()
    rows = []
    for w in weights:
        d = out / f"w_{w:g}"
        d.mkdir(parents=True, exist_ok=True)
        cfg = d / "companion.toml"
        cfg.write_text(config_text(w))
        res = run_campaign(SCENARIO, runs, seed, d, workers=workers, plots=False, config=cfg)
        rows.append(row(w, res.summary))
        if verbose:
            print(f"  W_A {w:g}: {res.ran_now} flown, {res.summary['runs']} in all", file=sys.stderr,
                  flush=True)
    default = MpcConfig().w_a_1_s2
    front = pareto(rows)
    result = {"machine": machine(), "load_average_before": before, "load_average_after": load_average(),
              "scenario": SCENARIO, "seeds": [seed, seed + runs - 1], "rows": rows, "pareto_front": front,
              "default_w_a_1_s2": default, "default_on_front": default in front}
    if plot_path is not None:
        result["plot"] = str(plot(rows, front, default, plot_path))
    if verbose:
        print_table(result)
    return result


def print_table(res: dict[str, Any]) -> None:
    m = res["machine"]
    print(f"machine: {m.get('cpu_model')}, {m.get('logical_cores')} cores; "
          f"load before {res['load_average_before']}, after {res['load_average_after']}")
    print(f"{res['scenario']} seeds {res['seeds'][0]}-{res['seeds'][1]}, lockstep, DGPS only")
    print("   W_A  runs  success (95 % CI)        unsafe  err p50/p99 m    t/bound p50/p90  front")
    for r in res["rows"]:
        lo, hi = r["success_rate_ci95"]
        print(f"{r['w_a_1_s2']:6g} {r['runs']:5d}  {100 * r['success_rate']:6.2f} %"
              f" ({100 * lo:5.1f}-{100 * hi:5.1f})"
              f"  {r['unsafe_outcomes']:6d}  {r['error_p50_m']:.3f}/{r['error_p99_m']:.3f}    "
              f"{r['time_over_bound_p50']:.2f}/{r['time_over_bound_p90']:.2f}        "
              f"{'yes' if r['w_a_1_s2'] in res['pareto_front'] else ''}")
    print(f"default W_A = {res['default_w_a_1_s2']:g}: "
          f"{'on' if res['default_on_front'] else 'NOT on'} the front")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.tradeoff", description=__doc__.split("\n")[0])
    ap.add_argument("--weights", default=",".join(f"{w:g}" for w in DEFAULT_WEIGHTS),
                    help="W_A values (1/s^2), comma-separated")
    ap.add_argument("--runs", type=int, default=200, help="campaign runs per weight")
    ap.add_argument("--seed", type=int, default=0, help="the first campaign seed")
    ap.add_argument("--out", type=Path, default=Path("runs/tradeoff"), help="where the campaigns go")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: the cores)")
    ap.add_argument("--plot", type=Path, default=None, help="write the Pareto plot (PNG) here")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    try:
        weights = tuple(float(w) for w in a.weights.split(",") if w.strip())
    except ValueError:
        ap.error(f"--weights: expected numbers separated by commas, got {a.weights!r}")
    if not weights or any(w < 0 for w in weights):
        ap.error("--weights: expected one or more numbers >= 0")
    res = run(weights, a.runs, a.seed, a.out, a.workers, a.plot)
    if a.json is not None:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
