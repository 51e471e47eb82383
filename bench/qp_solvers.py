"""The landing QP solved by OSQP and its peers, on the QPs the planner really solves (issue 18, item 2).

Records the QPs of lockstep landings (Sim A, Sim B, a campaign_ab sample; DGPS only; N = 10..80) on the
current code (``bench.qp_record``), keeps a stratified sample of whole candidates (3 per-axis QPs), and
solves each sampled QP with every solver (``bench.qp_peers``), two ways where the solver allows it:

- **warm**: the instance was set up for, and has solved, the QP's predecessor on the same planner
  instance (untimed); timed: the update to this QP (bounds, ``P`` if it changed) + the solve. This is
  what a replan pays.
- **cold**: timed: set-up + solve from nothing.

plus ``osqp flight (wall)``: OSQP's own solve inside the landing, timed by the planner (update + solve), and
``osqp 1e-6``: OSQP warm at the peers' accuracy (eps 1e-6, polish) for a like-for-like ratio. The
reference is Clarabel at 1e-10. Per solver and (N, mode): weighted (by the sample's strata) median and
p99 time, the solver's own "solved" fraction, the fraction *solved and feasible* (bound violation
<= 1e-6, scaled units), the objective gap to the reference; per N the 3-axis tracking candidate's time.

    python -m bench.qp_solvers --plot qp_solvers.png              # record fresh, solve, table, plot
    python -m bench.qp_solvers --record DIR  /  --replay DIR      # the two halves
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench import qp_record
from bench.qp_peers import (
    PEER_TOL,
    ClarabelPeer,
    Condensed,
    DaqpPeer,
    OsqpPeer,
    PiqpPeer,
    ProxsuitePeer,
    Qp,
    reference,
    relative_gap,
)
from bench.qp_record import FlightSpec, Recording, Sampled

NS = (10, 20, 40, 80)
OSQP_TIGHT_MAX_N = 20
EASY, EASY_QUICK = 10, 6      # sampled candidates per flight and stratum (ordinary, hard): ~5 min in all
SCENARIOS = ("sim_a_straight", "sim_b_figure_eight")
CAMPAIGN = "campaign_ab"


def machine() -> dict[str, Any]:
    """CPU model, cores, load average (1, 5, 15 min), Python and the solvers' versions."""
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "load_avg": [round(x, 2) for x in os.getloadavg()],
            "python": platform.python_version()}


def versions() -> dict[str, str]:
    from importlib import metadata
    out = {}
    for pkg in ("osqp", "daqp", "proxsuite", "piqp", "clarabel", "numpy", "scipy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def require_solvers() -> None:
    """Fail at once, naming the extra, if a peer solver is not installed (rather than on every QP)."""
    from importlib.util import find_spec
    missing = [m for m in ("osqp", "daqp", "proxsuite", "piqp", "clarabel", "threadpoolctl")
               if find_spec(m) is None]
    if missing:
        raise ImportError(f"bench.qp_solvers needs {', '.join(missing)}: pip install -e '.[qpbench]'")


# --------------------------------------------------------------------------------------------- solving
@dataclass(frozen=True)
class Variant:
    """One way of solving: a solver adapter factory, warm (update + solve) or cold (set-up + solve)."""

    name: str
    make: Callable[[], Any]
    warm: bool
    max_n: int = 10_000     # solve only QPs of horizons up to this


def variants() -> list[Variant]:
    out = []
    for name, make in (("osqp", OsqpPeer), ("daqp", DaqpPeer),
                       ("proxsuite", ProxsuitePeer), ("piqp", PiqpPeer), ("clarabel", ClarabelPeer)):
        out.append(Variant(f"{name} warm", make, True))
        out.append(Variant(f"{name} cold", make, False))
    # OSQP at the peers' accuracy, for a like-for-like ratio; at N = 80 it costs 0.1-0.3 s a solve and
    # would take most of the bench's time, so only on the small horizons
    out.insert(2, Variant("osqp 1e-6 warm", lambda: OsqpPeer(PEER_TOL), True, OSQP_TIGHT_MAX_N))
    return out


@dataclass
class Solved:
    """One variant's figures on one QP."""

    time_s: float
    solved: bool
    violation: float
    gap: float
    iterations: int
    infeasible: bool = False    # the solver declared the QP primal infeasible
    skipped: bool = False       # not solved with this variant (``Variant.max_n``): in no figure


REPEAT_BELOW_S = 3e-3     # solves cheaper than this are repeated (timer and cache noise)
clock = time.process_time  # CPU time of the process (all its threads): another user's load does not count


def _timed(v: Variant, qp: Qp, prev: Qp | None, repeats: int) -> tuple[float, Any]:
    """The least CPU time of up to ``repeats`` timed solves, each from a fresh instance, and the first
    one's outcome. CPU time, not wall time: the machine is shared, and a preempted solve says nothing
    about the solver; a solve dearer than ``REPEAT_BELOW_S`` is timed once."""
    best, first = math.inf, None
    for _ in range(repeats):
        if best < math.inf and best > REPEAT_BELOW_S:
            break
        peer = v.make()
        if v.warm:
            peer.setup(prev if prev is not None else qp)
            if prev is not None:
                peer.solve()
            t0 = clock()
            if prev is None or not peer.update(qp):
                peer.setup(qp)
            out = peer.solve()
        else:
            t0 = clock()
            peer.setup(qp)
            out = peer.solve()
        best = min(best, clock() - t0)
        first = out if first is None else first
    return best, first


def replay(rec: Recording, picks: list[Sampled], names: set[str] | None = None, repeats: int = 3
           ) -> tuple[list[dict[str, Any]], dict[str, list[Solved]], dict[str, float]]:
    """Solve every sampled QP with every variant (and the reference). Returns the per-QP context rows,
    the figures per variant (aligned with the rows) and the DAQP condensing set-up time per N (median, s)."""
    vs = [v for v in variants() if names is None or v.name in names or v.name.split()[0] in names]
    rows: list[dict[str, Any]] = []
    figs: dict[str, list[Solved]] = {v.name: [] for v in vs}
    figs["osqp flight (wall)"] = []
    from threadpoolctl import threadpool_limits
    gc_was = gc.isenabled()
    gc.disable()
    # one BLAS thread: the condensing's dense algebra (DAQP) on OpenBLAS's default 2 threads cost 25x the
    # CPU on this shared 2-core machine (np.linalg.inv of 243 x 243: 87 ms vs 3.3 ms)
    limits = threadpool_limits(1)
    try:
        for gi, s in enumerate(picks):
            for i, ip in zip(s.events, s.prev):
                e = rec.events[i]
                qp = rec.qp(e)
                prev = rec.qp(rec.events[ip]) if ip >= 0 else None
                ref = reference(qp)
                f_ref = qp.objective(ref.z) if ref.z is not None else math.nan
                rows.append({"n": e.n, "mode": e.mode, "search": e.search, "tight": e.tight, "group": gi,
                             "weight": s.weight, "hard": s.hard, "flight": e.flight, "ref_ok": ref.solved,
                             "infeasible": ref.infeasible, "event": i})
                x = e.x
                figs["osqp flight (wall)"].append(Solved(e.osqp_s, e.status == "solved",
                                                  qp.violation(x) if x is not None else math.inf,
                                                  relative_gap(qp.objective(x), f_ref) if x is not None
                                                  else math.inf, e.iterations,
                                                  e.status == "primal_infeasible"))
                for v in vs:
                    if e.n > v.max_n:
                        figs[v.name].append(Solved(math.nan, False, math.nan, math.nan, 0, skipped=True))
                        continue
                    try:
                        dt, out = _timed(v, qp, prev, repeats)
                    except Exception as exc:    # a solver that rejects a QP: a failed solve, not a crash
                        figs[v.name].append(Solved(math.nan, False, math.inf, math.inf, 0))
                        print(f"  {v.name}: {type(exc).__name__}: {exc}", file=sys.stderr)
                        continue
                    z = out.z
                    figs[v.name].append(Solved(dt, out.solved, qp.violation(z) if z is not None else math.inf,
                                               relative_gap(qp.objective(z), f_ref) if z is not None
                                               else math.inf, out.iterations, out.infeasible))
        by_n: dict[int, list[float]] = {}
        for r in rows:        # the condensing alone (DAQP's set-up once per A, P), CPU s
            if len(by_n.get(r["n"], [])) < 20:
                c0 = clock()
                Condensed.build(rec.qp(rec.events[r["event"]]))
                by_n.setdefault(r["n"], []).append(clock() - c0)
    finally:
        limits.restore_original_limits()
        if gc_was:
            gc.enable()
    return rows, figs, {str(n): float(np.median(t)) for n, t in sorted(by_n.items())}


# ------------------------------------------------------------------------------------------ statistics
def wquantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    """Weighted quantile (q in [0, 100]) of a stratified sample: the value below which a fraction q of the
    weight lies (the lower one at a tie, so p99 of 100 equal-weight values is the 99th smallest)."""
    ok = np.isfinite(values)
    if not np.any(ok):
        return math.nan
    v, w = values[ok], weights[ok]
    order = np.argsort(v, kind="stable")
    cw = np.cumsum(w[order])
    k = int(np.searchsorted(cw, q / 100.0 * cw[-1] * (1 - 1e-12), side="left"))
    return float(v[order][min(k, v.size - 1)])


def _summary(sel: list[int], figs: list[Solved], rows: list[dict[str, Any]], weights: np.ndarray
             ) -> dict[str, Any]:
    """Times over every QP of ``sel``; verdicts, violation and gap over those with a reference optimum;
    the infeasible ones (both references say so) counted apart, with how many the solver detected."""
    t = np.array([figs[i].time_s for i in sel])
    feas = [i for i in sel if rows[i]["ref_ok"]]
    infeas = [i for i in sel if rows[i]["infeasible"]]
    w = weights[feas]
    solved = np.array([figs[i].solved for i in feas], dtype=bool)
    viol = np.array([figs[i].violation for i in feas])
    gap = np.array([figs[i].gap for i in feas])
    ok = solved & (viol <= PEER_TOL)
    wsum = float(np.sum(w)) or math.nan
    return {"qps": len(sel), "median_ms": 1e3 * wquantile(t, weights[sel], 50),
            "p99_ms": 1e3 * wquantile(t, weights[sel], 99),
            "max_ms": float(np.nanmax(t)) * 1e3 if np.any(np.isfinite(t)) else math.nan,
            "solved_pct": 100.0 * float(np.sum(w * solved)) / wsum,
            "solved_feasible_pct": 100.0 * float(np.sum(w * ok)) / wsum,
            "violation_p99": wquantile(viol, w, 99), "gap_median": wquantile(gap, w, 50),
            "gap_p99": wquantile(gap, w, 99), "infeasible_qps": len(infeas),
            "infeasible_detected": sum(figs[i].infeasible for i in infeas),
            "no_reference": len(sel) - len(feas) - len(infeas)}


def tabulate(rows: list[dict[str, Any]], figs: dict[str, list[Solved]]) -> dict[str, Any]:
    """Per variant: per (N, mode) QP figures, per N the 3-axis tracking candidate's time and all QPs'."""
    weights = np.array([r["weight"] for r in rows])
    ns = sorted({r["n"] for r in rows})
    modes = sorted({r["mode"] for r in rows})
    out: dict[str, Any] = {}
    for name, f in figs.items():
        per: dict[str, Any] = {}
        for n in ns:
            for mode in modes:
                sel = [i for i, r in enumerate(rows)
                       if r["n"] == n and r["mode"] == mode and not f[i].skipped]
                if sel:
                    per[f"N{n}/{mode}"] = _summary(sel, f, rows, weights)
            sel = [i for i, r in enumerate(rows) if r["n"] == n and not f[i].skipped]
            if not sel:
                continue
            per[f"N{n}/all"] = _summary(sel, f, rows, weights)
            # tracking candidates: the per-axis solves of one candidate on the tracking instances, summed
            groups: dict[int, list[int]] = {}
            for i in sel:
                if not rows[i]["search"]:
                    groups.setdefault(rows[i]["group"], []).append(i)
            t = np.array([sum(f[i].time_s for i in g) for g in groups.values()])
            w = np.array([rows[g[0]]["weight"] for g in groups.values()])
            per[f"N{n}/tracking_candidate"] = {"candidates": len(groups),
                                               "median_ms": 1e3 * wquantile(t, w, 50),
                                               "p99_ms": 1e3 * wquantile(t, w, 99)}
        out[name] = per
    return out


def pick(table: dict[str, Any]) -> dict[str, Any]:
    """The measured choice: among the warm variants of the peers and OSQP at the planner's settings, those
    solved and feasible on >= 99.9 % of the QPs at every N; of these the lowest tracking-candidate p99 at
    N = 20 (ties: the lower p99 over all QPs at the largest N)."""
    ns = sorted({int(k.split("/")[0][1:]) for per in table.values() for k in per})
    ok: list[tuple[float, float, str]] = []
    for name, per in table.items():
        if not name.endswith("warm") or name.startswith("osqp 1e-6"):
            continue
        if all(per[f"N{n}/all"]["solved_feasible_pct"] >= 99.9 for n in ns):
            n20 = 20 if 20 in ns else ns[0]
            ok.append((per[f"N{n20}/tracking_candidate"]["p99_ms"], per[f"N{ns[-1]}/all"]["p99_ms"], name))
    if not ok:
        return {"pick": None, "reason": "no variant solved >= 99.9 % feasibly at every N"}
    ok.sort()
    t20, tbig, name = ok[0]
    return {"pick": name, "reason": f"solved and feasible >= 99.9 % at every N; lowest N=20 tracking p99 "
                                    f"({t20:.3f} ms, 3 axes); p99 at N={ns[-1]}: {tbig:.3f} ms",
            "eligible": [n for _, _, n in ok]}


def print_table(table: dict[str, Any]) -> None:
    keys = sorted({k for per in table.values() for k in per if not k.endswith("tracking_candidate")},
                  key=lambda k: (int(k.split("/")[0][1:]), k))
    print(f"{'N/mode':18s} {'solver':18s} {'qps':>5s} {'med ms':>8s} {'p99 ms':>8s} {'max ms':>8s} "
          f"{'solved%':>8s} {'feas%':>7s} {'viol p99':>9s} {'gap med':>9s} {'gap p99':>9s} {'infeas.':>7s}")
    for k in keys:
        for name, per in table.items():
            s = per.get(k)
            if s is None:
                continue
            print(f"{k:18s} {name:18s} {s['qps']:5d} {s['median_ms']:8.3f} {s['p99_ms']:8.3f} "
                  f"{s['max_ms']:8.2f} {s['solved_pct']:8.1f} {s['solved_feasible_pct']:7.1f} "
                  f"{s['violation_p99']:9.1e} {s['gap_median']:9.1e} {s['gap_p99']:9.1e} "
                  f"{s['infeasible_detected']:3d}/{s['infeasible_qps']:<3d}")
        print()
    ns = sorted({int(k.split("/")[0][1:]) for k in keys})
    print("tracking candidate (3 axes, tracking instances), median / p99 ms:")
    print(f"{'solver':18s} " + " ".join(f"{'N=' + str(n):>15s}" for n in ns))
    nan = {"median_ms": math.nan, "p99_ms": math.nan}
    for name, per in table.items():
        cells = [per.get(f"N{n}/tracking_candidate", nan) for n in ns]
        print(f"{name:18s} " + " ".join(f"{c['median_ms']:7.3f}/{c['p99_ms']:7.3f}" for c in cells))


def plot(table: dict[str, Any], path: Path) -> None:
    """Time vs N per solver, log-log: the 3-axis tracking candidate (left), every QP (right); median solid,
    p99 dashed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    for name, per in table.items():
        if name.endswith("cold") and not name.startswith("osqp"):
            continue
        ns = sorted({int(k.split("/")[0][1:]) for k in per})
        if not ns:
            continue
        for ax, key in zip(axes, ("tracking_candidate", "all")):
            med = [per[f"N{n}/{key}"]["median_ms"] for n in ns]
            p99 = [per[f"N{n}/{key}"]["p99_ms"] for n in ns]
            (line,) = ax.loglog(ns, med, "o-", label=name)
            ax.loglog(ns, p99, "--", color=line.get_color())
    axes[0].set_title("tracking candidate, 3 axes (median —, p99 - -)")
    axes[1].set_title("every sampled QP, one axis (median —, p99 - -)")
    all_ns = sorted({int(k.split("/")[0][1:]) for per in table.values() for k in per})
    for ax in axes:
        ax.set_xlabel("horizon N")
        ax.set_xticks(all_ns, [str(n) for n in all_ns])
        ax.minorticks_off()
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("CPU time per solve, ms (osqp flight: wall time in flight)")
    axes[1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------ the bench
def flights(ns: tuple[int, ...], campaign_runs: int) -> list[FlightSpec]:
    scen = [(s, 1) for s in SCENARIOS] + [(f"{CAMPAIGN}#{i}", i) for i in range(campaign_runs)]
    return [FlightSpec(s, seed, n) for n in ns for s, seed in scen]


def record(ns: tuple[int, ...], campaign_runs: int, easy: int, hard: int) -> tuple[Recording, list[Sampled],
                                                                                  dict[str, str]]:
    rec = Recording([], {}, {}, {}, {})
    ends = {}
    for spec in flights(ns, campaign_runs):
        ends[spec.id] = qp_record.fly(spec, rec)
        print(f"  flew {spec.id}: {ends[spec.id]}, {rec.wall_s[spec.id]:.1f} s", file=sys.stderr, flush=True)
    return rec, qp_record.sample(rec, easy, hard), ends


def run(quick: bool = False, plot_path: Path | None = None, ns: tuple[int, ...] = NS,
        campaign_runs: int | None = None, easy: int | None = None, hard: int | None = None,
        replay_dir: Path | None = None, solvers: set[str] | None = None, verbose: bool = True
        ) -> dict[str, Any]:
    """Record fresh (or load ``replay_dir``), solve, print the table; the figures as a dict."""
    require_solvers()
    before = machine()
    t0 = time.perf_counter()
    ends: dict[str, str] = {}
    if replay_dir is not None:
        rec, picks = qp_record.load(replay_dir)
    else:
        runs = campaign_runs if campaign_runs is not None else (1 if quick else 3)
        rec, picks, ends = record(ns, runs, easy or (EASY_QUICK if quick else EASY),
                                  hard or (EASY_QUICK if quick else EASY))
    t_rec = time.perf_counter() - t0
    rows, figs, daqp_setup = replay(rec, picks, solvers)
    t_solve = time.perf_counter() - t0 - t_rec
    table = tabulate(rows, figs)
    choice = pick(table)
    after = machine()
    n_total = len(rec.events)
    result = {"machine_before": before, "machine_after": after, "versions": versions(),
              "flights": ends, "flight_wall_s": rec.wall_s, "qps_recorded": n_total, "qps_solved": len(rows),
              "reference_failures": sum(not r["ref_ok"] and not r["infeasible"] for r in rows),
              "infeasible_qps": sum(r["infeasible"] for r in rows),
              "record_s": t_rec, "solve_s": t_solve, "daqp_condense_setup_median_s_by_n": daqp_setup,
              "table": table, "choice": choice}
    if verbose:
        print(f"machine: {before['cpu']}, {before['cores']} cores; load avg before {before['load_avg']}, "
              f"after {after['load_avg']}; {result['versions']}")
        print(f"recorded {n_total} QPs in {len(rec.wall_s)} flights ({t_rec:.0f} s); solved a sample of "
              f"{len(rows)} with every solver ({t_solve:.0f} s); infeasible (both references): "
              f"{result['infeasible_qps']}; no reference: {result['reference_failures']}")
        print_table(table)
        print(f"choice: {choice}")
    if plot_path is not None:
        plot(table, plot_path)
        result["plot"] = str(plot_path)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.qp_solvers", description=__doc__.split("\n")[0])
    ap.add_argument("--n", default=",".join(map(str, NS)), help="horizons N, comma-separated")
    ap.add_argument("--campaign-runs", type=int, default=None, help="campaign_ab runs flown (default 3)")
    ap.add_argument("--easy", type=int, default=None, help="sampled ordinary candidates per flight")
    ap.add_argument("--hard", type=int, default=None, help="sampled hard candidates per flight")
    ap.add_argument("--quick", action="store_true", help="1 campaign run, smaller samples")
    ap.add_argument("--solvers", default=None, help="only these (e.g. osqp,daqp), comma-separated")
    ap.add_argument("--plot", type=Path, default=None, help="write the time-vs-N plot (PNG) here")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--record", type=Path, metavar="DIR", help="fly, keep the sampled QPs in DIR; no solving")
    g.add_argument("--replay", type=Path, metavar="DIR", help="solve the QPs kept in DIR (no flying)")
    args = ap.parse_args(argv)
    ns = tuple(int(x) for x in args.n.split(","))
    if args.record is not None:
        runs = args.campaign_runs if args.campaign_runs is not None else (1 if args.quick else 3)
        rec, picks, ends = record(ns, runs, args.easy or (EASY_QUICK if args.quick else EASY),
                                  args.hard or (EASY_QUICK if args.quick else EASY))
        qp_record.save(rec, picks, args.record)
        print(f"kept {sum(len(s.events) for s in picks)} of {len(rec.events)} QPs in {args.record}: {ends}")
        return 0
    solvers = set(args.solvers.split(",")) if args.solvers else None
    res = run(args.quick, args.plot, ns, args.campaign_runs, args.easy, args.hard, args.replay, solvers)
    if args.json is not None:
        import json
        args.json.write_text(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
