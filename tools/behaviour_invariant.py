"""Behaviour fingerprint of the lockstep landings: record it, and compare two records bit for bit.

A restructuring that must not change behaviour (issue 13) is checked with it:

    python tools/behaviour_invariant.py record before.json        # on the old code
    python tools/behaviour_invariant.py record after.json         # on the new code
    python tools/behaviour_invariant.py compare before.json after.json
    python tools/behaviour_invariant.py record part.json --only sim_a_straight --campaign-runs 0
    python tools/behaviour_invariant.py compare before.json part.json --subset
    sitl campaign campaign_ab --runs 100 --seed 0 --out A     # on each code, then:
    python tools/behaviour_invariant.py compare-campaign A B

The cases: Sim A and Sim B, seeds 1-3, DGPS only and with vision; both with the fixed-h planner and the
precision-landing baseline (seed 1); the fault scenarios the tests fly
(``tests/test_faults.py``, ``tests/test_vision_faults.py``); and the 100 runs of
``sitl campaign campaign_ab --runs 100 --seed 0``. For each case the record holds the landing report
(wall-clock figures removed) and SHA-256 digests of the full-precision data behind it: the SITL's truth
trace, contact events, every setpoint sent, every plan (status, h, T_go and knots; not the solve time),
the platform estimates, the guidance events and the mode history. Equal digests mean the same floats,
not merely the same rounded report.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import struct
import sys
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SIM_A = ROOT / "config" / "scenarios" / "sim_a_straight.toml"
FOREVER = 3600.0
WALL_KEYS = {"wall_time_s", "realtime_factor", "solve_time_ms", "wall_s", "cpu_s_per_run"}

# (id, scenario, seed, vision, changes to Sim A's tables): the fault cases are those the tests fly
FAULT_CASES: list[tuple[str, dict[str, dict[str, Any]], bool]] = [
    ("dgps_dropout_short", {"faults": {"dgps_dropout_s": [9.0, 9.6]}}, False),
    ("dgps_dropout_long", {"faults": {"dgps_dropout_s": [9.0, 14.0]}}, False),
    ("dgps_jump", {"faults": {"dgps_jump_m": 5.0, "dgps_jump_s": [9.0, 10.0]}}, False),
    ("link_loss5_dup5", {"faults": {"link_loss": 0.05, "link_duplicate": 0.05}}, False),
    ("link_latency20ms", {"faults": {"link_latency_s": 0.02}}, False),
    ("link_severe", {"faults": {"link_loss": 0.2, "link_latency_s": 0.03, "link_jitter_s": 0.03,
                                "link_duplicate": 0.05}}, False),
    ("platform_brake", {"faults": {"platform_brake_at_s": 12.0, "platform_brake_m_s2": 3.0}}, False),
    ("platform_too_fast", {"platform": {"speed_m_s": 18.0}}, False),
    ("wind_gusts", {"disturbance": {"wind_m_s": [4.0, 2.0, 0.0], "gust_m_s": 1.5}}, False),
    ("vision_covered_searching", {"faults": {"marker_occluded_s": [8.0, 11.5]}}, True),
    ("vision_covered_landing", {"faults": {"marker_occluded_s": [11.2, 12.6]}}, True),
    ("vision_covered_for_good", {"faults": {"marker_occluded_s": [13.5, FOREVER]}}, True),
    ("vision_stall", {"faults": {"camera_stall_s": [11.2, 14.0]}}, True),
    ("vision_dead_searching", {"faults": {"camera_stall_s": [5.0, FOREVER]}}, True),
    ("vision_dead_landing", {"faults": {"camera_stall_s": [11.2, FOREVER]}}, True),
    ("vision_covered_landing_for_good", {"faults": {"marker_occluded_s": [11.2, FOREVER]}}, True),
]


def cases(campaign_runs: int) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for scen in ("sim_a_straight", "sim_b_figure_eight"):
        for seed in (1, 2, 3):
            for vision in (False, True):
                out.append({"id": f"{scen}/seed{seed}/{'vision' if vision else 'dgps'}", "kind": "scenario",
                            "scenario": scen, "seed": seed, "vision": vision})
    for kind in ("mpc_fixed_h", "baseline"):
        for scen in ("sim_a_straight", "sim_b_figure_eight"):
            out.append({"id": f"guidance_{kind}/{scen}/seed1", "kind": "scenario", "scenario": scen,
                        "seed": 1, "vision": False, "guidance": kind})
    for name, changes, vision in FAULT_CASES:
        out.append({"id": f"fault/{name}", "kind": "fault", "changes": changes, "seed": 1, "vision": vision})
    for i in range(campaign_runs):
        out.append({"id": f"campaign_ab/{i}", "kind": "campaign", "scenario": "campaign_ab", "seed": i,
                    "vision": False})
    return out


# ---------------------------------------------------------------------------------------------- digests
def _floats(h: Any, xs: Iterable[Any]) -> None:
    for x in xs:
        if isinstance(x, (tuple, list)):
            _floats(h, x)
        elif isinstance(x, str):
            h.update(x.encode())
            h.update(b"\0")
        elif x is None:
            h.update(b"N")
        else:
            h.update(struct.pack("<d", float(x)))


def _digest(rows: Iterable[Iterable[Any]]) -> str:
    h = hashlib.sha256()
    n = 0
    for r in rows:
        _floats(h, r)
        h.update(b"|")
        n += 1
    return f"{n}:{h.hexdigest()[:24]}"


def _strip_wall(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _strip_wall(v) for k, v in x.items() if k not in WALL_KEYS}
    if isinstance(x, list):
        return [_strip_wall(v) for v in x]
    return x


def _plan_rows(plans: Iterable[Any]) -> Iterable[tuple[Any, ...]]:
    import numpy as np
    for p in plans:
        knots: tuple[Any, ...] = ()
        if p.plan is not None:
            knots = tuple(np.asarray(getattr(p.plan, k), dtype=float).ravel().tolist()
                          for k in ("position_m", "velocity_m_s", "acceleration_m_s2"))
        yield (p.t_s, p.status, p.h_s, p.t_go_s, p.mode, knots)


def _end_reason(run: Any) -> str:
    end = getattr(run, "end", None)            # a FlightEnd (since issue 13), or the older string field
    return str(end.value) if end is not None else str(getattr(run, "end_reason", ""))


def fingerprint(run: Any, report: dict[str, Any]) -> dict[str, Any]:
    g = run.guidance
    log = g.log
    rep = _strip_wall(report)
    return {
        "report": rep,
        "end_reason": _end_reason(run),
        "end_t_s": run.end_t_s,
        "digests": {
            "trace": _digest((r.t_s, r.vehicle_position_m, r.vehicle_velocity_m_s, r.roll_deg, r.pitch_deg,
                              r.yaw_deg, r.platform_position_m, r.platform_velocity_m_s, r.mode)
                             for r in run.trace),
            "contacts": _digest((e.kind, e.time_s, e.relative_position_ned_m, e.relative_velocity_ned_m_s,
                                 e.attitude_q, sorted(e.extra.items())) for e in run.contact_events),
            "setpoints": _digest((s.t_s, s.position_m, s.velocity_m_s, s.acceleration_m_s2)
                                 for s in log.setpoints),
            "plans": _digest(_plan_rows(log.plans)),
            "estimates": _digest(log.platform_estimates),
            "platform_updates": _digest([t] for t in log.platform_updates_s),
            "events": _digest(log.events),
            "modes": _digest((tr.t_s, tr.from_mode.name if tr.from_mode else None, tr.mode.name,
                              tr.reason.value) for tr in g.history),
        },
    }


def fly(case: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """One case, in a worker process."""
    from companion.common.configio import load_toml
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report
    from sitl.scenario import load_scenario, scenario_from_dict

    if case["kind"] == "scenario":
        sc = load_scenario(case["scenario"])
    elif case["kind"] == "fault":
        d = load_toml(SIM_A)
        if not case["vision"]:
            d["mission"]["vision"] = False
        for table, kv in case["changes"].items():
            d.setdefault(table, {}).update(kv)
        sc = scenario_from_dict(d, "fault-test")
    else:
        from sitl.harness.campaign import variant
        sc = variant(case["scenario"], case["seed"])
    config = None
    if "guidance" in case:
        from companion.guidance import GuidanceConfig, GuidanceKind
        config = GuidanceConfig(kind=GuidanceKind(case["guidance"]))
    run = LockstepLanding(sc, seed=case["seed"], config=config, vision=case["vision"]).run()
    return case["id"], fingerprint(run, build_report(run))


def record(out: Path, workers: int, campaign_runs: int, only: str | None) -> int:
    todo = [c for c in cases(campaign_runs) if only is None or c["id"].startswith(only)]
    result: dict[str, Any] = {}
    with ProcessPoolExecutor(max_workers=workers) as ex:
        for i, (cid, fp) in enumerate(ex.map(fly, todo, chunksize=1)):
            result[cid] = fp
            print(f"[{i + 1}/{len(todo)}] {cid}: {fp['report'].get('outcome')} "
                  f"{fp['digests']['trace']}", file=sys.stderr, flush=True)
    out.write_text(json.dumps({"cases": result}, indent=1, sort_keys=True) + "\n")
    print(f"recorded {len(result)} cases in {out}")
    return 0


def _diff(a: Any, b: Any, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{path}.{k}: only in {'after' if k in b else 'before'}")
            else:
                out.extend(_diff(a[k], b[k], f"{path}.{k}"))
        return out
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return []
    return [] if a == b else [f"{path}: {a!r} -> {b!r}"]


def compare(before: Path, after: Path, subset: bool = False) -> int:
    a = json.loads(before.read_text())["cases"]
    b = json.loads(after.read_text())["cases"]
    if subset:                      # a partial record (``record --only``): only the cases it holds
        a = {k: v for k, v in a.items() if k in b}
    bad = 0
    for cid in sorted(set(a) | set(b)):
        if cid not in a or cid not in b:
            print(f"{cid}: only in {'after' if cid in b else 'before'}")
            bad += 1
            continue
        d = _diff(a[cid], b[cid])
        if d:
            bad += 1
            print(f"{cid}: DIFFERENT")
            for line in d[:12]:
                print(f"    {line}")
    same = len(set(a) & set(b)) - sum(1 for c in set(a) & set(b) if _diff(a[c], b[c]))
    print(f"{same} of {len(set(a) | set(b))} cases identical (digests of the full-precision trace, "
          f"setpoints, plans, estimates, events and modes, and the report without wall-clock figures)")
    return 0 if bad == 0 else 1


def compare_campaigns(before: Path, after: Path) -> int:
    """Two ``sitl campaign`` output directories: every run's row (``runs.jsonl``) and the summary, wall-clock
    figures removed, must be equal."""
    def rows(d: Path) -> dict[int, Any]:
        out = {}
        for line in (d / "runs.jsonl").read_text().splitlines():
            if line.strip():
                r = _strip_wall(json.loads(line))
                out[int(r["run_seed"])] = r
        return out
    a, b = rows(before), rows(after)
    bad = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    for k in bad[:12]:
        print(f"run {k}: DIFFERENT")
        for line in _diff(a.get(k), b.get(k))[:6]:
            print(f"    {line}")
    sa = _strip_wall(json.loads((before / "summary.json").read_text()))
    sb = _strip_wall(json.loads((after / "summary.json").read_text()))
    for k in ("scenario_file", "out_dir"):          # where each ran, not what it flew
        sa.pop(k, None)
        sb.pop(k, None)
    summary = _diff(sa, sb)
    for line in summary[:12]:
        print(f"summary{line}")
    print(f"{len(set(a) & set(b)) - len(bad)} of {len(set(a) | set(b))} campaign runs identical; summary "
          f"{'identical' if not summary else 'DIFFERENT'} (wall-clock figures removed)")
    return 0 if not bad and not summary else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="fly every case and write its fingerprint")
    r.add_argument("out", type=Path)
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--campaign-runs", type=int, default=100)
    r.add_argument("--only", help="only the cases whose id starts with this")
    c = sub.add_parser("compare", help="compare two records; exit 1 on any difference")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    c.add_argument("--subset", action="store_true", help="compare only the cases the second record holds")
    cc = sub.add_parser("compare-campaign", help="compare two `sitl campaign` output directories")
    cc.add_argument("before", type=Path)
    cc.add_argument("after", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "compare-campaign":
        return compare_campaigns(args.before, args.after)
    if args.cmd == "record":
        return record(args.out, args.workers, args.campaign_runs, args.only)
    return compare(args.before, args.after, args.subset)


if __name__ == "__main__":
    sys.exit(main())
