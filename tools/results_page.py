"""docs/results.md from one benchmark run and the campaign summaries.

    python tools/results_page.py RESULTS.json [--campaign docs/campaign/*.json] --out docs/results.md

RESULTS.json is what ``python -m bench.run`` (``make bench``) writes; the campaign summaries are the
``summary.json`` of ``sitl campaign`` runs. The page is the template (docs/results.md.in: the prose and
the figures that come from other commands, each naming its command) with its ``{{run}}``, ``{{targets}}``,
``{{landings}}``, ``{{campaigns}}`` and ``{{sections}}`` lines replaced by tables generated here: the run's
date, machine and load; every target with "met" or "MISSED"; the landings side by side; each campaign
with the command and seed range that produced it and whether those seeds were used while tuning; and
every figure of every section, one table per section, whatever the section (a new bench section needs
nothing here). ``results_page(...)`` is the pure part; tests/test_results_page.py checks that
docs/results.md is ``results_page`` of docs/results.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:          # run as a script from the checkout: bench/ is not installed
    sys.path.insert(0, str(ROOT))

from bench.figures import flatten, fmt, is_stats, is_target, targets  # noqa: E402

TEMPLATE = ROOT / "docs" / "results.md.in"
LANDINGS_SECTION = "whole landings (lockstep, DGPS only)"

# The campaign seeds looked at while the guidance was tuned (docs/tuning-history.md, the commit log):
# campaign_ab runs 0-1999 (failures of both 1000-run batches fixed one by one; gate and flare rules
# compared on 0-399 and 0-199), the envelope's 300 runs, the road's 0-299 (its setpoint rate and
# acceleration limit chosen on them) and 1000-1299 (two of its runs replayed for its velocity setpoints);
# campaign_ab 60000-60999 since its crash 60520 was replayed to find the replan tolerance.
# A campaign on other seeds is held out.
TUNING_SEEDS: dict[str, tuple[tuple[int, int], ...]] = {
    "campaign_ab": ((0, 1999), (60000, 60999), (90000, 90999)),
    "campaign_envelope": ((0, 299),),
    "campaign_road": ((0, 299), (1000, 1299)),
}
PLACEHOLDERS = ("{{run}}", "{{targets}}", "{{landings}}", "{{campaigns}}", "{{sections}}")


class PageError(ValueError):
    """A results file or template this page cannot be made from (names the file and what is wrong)."""


def _cell(v: Any) -> str:
    if isinstance(v, (list, tuple)) or (isinstance(v, Mapping) and not (is_stats(v) or is_target(v))):
        text = json.dumps(v, separators=(", ", ": "))
    else:
        text = fmt(v)
    return text.replace("|", "\\|").replace("\n", " ")


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(c) if not isinstance(c, str) else c.replace("|", "\\|")
                                for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _load(load: Any) -> str:
    return " / ".join(f"{x:g}" for x in load) if isinstance(load, list) else "not available"


# ------------------------------------------------------------------------------------------ the run
def run_block(doc: Mapping[str, Any]) -> str:
    m = doc.get("machine") or {}
    versions = m.get("versions") or {}
    cores = m.get("logical_cores")
    rows = [
        ("date (UTC)", f"{doc.get('started_utc')} to {doc.get('finished_utc')}"),
        ("machine", f"{m.get('cpu_model')}, {cores} logical cores ({m.get('platform')})"),
        ("software", ", ".join(f"{k} {v}" for k, v in versions.items() if v)),
        ("commit", str(doc.get("commit"))),
        ("command", f"`{doc.get('command')}`" + (" (short runs: `--quick`)" if doc.get("quick") else "")),
        ("load average (1 / 5 / 15 min), start → end",
         f"{_load(doc.get('load_average_start'))} → {_load(doc.get('load_average_end'))}"),
    ]
    out = _table(("the run", ""), rows)
    peak = max((rec.get(k) or [0.0])[0] for rec in (doc.get("sections") or {}).values()
               for k in ("load_average_before", "load_average_after"))
    if isinstance(cores, int) and peak > cores:
        out += (f"\n\nThe machine was shared: the 1-min load average reached {peak:g} on {cores} logical "
                "cores during the run, so wall-clock figures include time lost to other work.")
    return out


def targets_block(doc: Mapping[str, Any]) -> str:
    rows = []
    for title, rec in (doc.get("sections") or {}).items():
        if "error" in rec:
            rows.append(("**section failed**", title, "—", "—", "—"))
        for key, t in targets(rec.get("figures") or {}):
            status = t["status"] if t["status"] == "met" else f"**{t['status']}**"
            rows.append((status, fmt(t["value"]), t["target"], key, title))
    if not rows:
        return "No figure of this run has a target."
    return _table(("status", "measured", "target", "figure", "section"), rows)


LANDING_COLUMNS = (
    ("outcome", "outcome"), ("success", "within limits"), ("horizontal_error_m", "error [m]"),
    ("horizontal_relative_speed_m_s", "rel. speed [m/s]"), ("vertical_speed_m_s", "vert. speed [m/s]"),
    ("roll_deg", "roll [°]"), ("pitch_deg", "pitch [°]"), ("time_to_touchdown_s", "to touchdown [s]"),
    ("time_optimal_bound_s", "ruckig bound [s]"), ("touchdown_gate_held_s", "gate held [s]"),
    ("planning_cpu_s", "planning CPU [s]"),
    ("solves", "replans"),
)


def landings_block(doc: Mapping[str, Any]) -> str:
    rec = (doc.get("sections") or {}).get(LANDINGS_SECTION)
    if not rec or "figures" not in rec:
        return f"The run has no `{LANDINGS_SECTION}` section."
    rows = []
    for key, row in rec["figures"].items():
        if isinstance(row, Mapping) and "outcome" in row and "horizontal_error_m" in row:
            scenario, _, kind = key.partition("/")
            rows.append([scenario, kind, *(row.get(k) for k, _ in LANDING_COLUMNS)])
    return _table(("scenario", "guidance (seed 1 unless named)", *(h for _, h in LANDING_COLUMNS)), rows)


# ------------------------------------------------------------------------------------------ campaigns
def seed_range(summary: Mapping[str, Any]) -> tuple[int, int]:
    first = int(summary["seed"])
    return first, first + int(summary["runs"]) - 1


def tuned_on(summary: Mapping[str, Any]) -> bool:
    lo, hi = seed_range(summary)
    return any(lo <= b and a <= hi for a, b in TUNING_SEEDS.get(str(summary["scenario"]), ()))


def campaign_command(summary: Mapping[str, Any]) -> str:
    cmd = f"sitl campaign {summary['scenario']} --runs {summary['runs_requested']} --seed {summary['seed']}"
    if summary.get("engine") == "ray":
        cmd += " --ray local"
    elif summary.get("workers"):
        cmd += f" --workers {summary['workers']}"
    cfg = summary.get("config_file")
    if cfg and Path(cfg).name != "companion.toml":      # flown with another companion config than the shipped
        parts = Path(cfg).parts
        rel = Path(*parts[parts.index("config"):]) if "config" in parts else Path(Path(cfg).name)
        cmd += f" --config {rel}"
    return cmd + (" --vision" if summary.get("vision") else "")


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f} %"


MAX_SEEDS_LISTED = 12


def _failures(cause: str, seeds: Sequence[int]) -> str:
    if len(seeds) <= MAX_SEEDS_LISTED:
        return f"{cause}: {', '.join(map(str, seeds))}"
    return f"{cause}: {len(seeds)} runs ({', '.join(map(str, seeds[:MAX_SEEDS_LISTED]))}, …)"


def campaigns_block(campaigns: Sequence[tuple[str, Mapping[str, Any]]]) -> str:
    if not campaigns:
        return "No campaign summaries were given."
    tuning = ", ".join(f"`{sc}` seeds " + ", ".join(f"{a}–{b}" for a, b in rs)
                       for sc, rs in TUNING_SEEDS.items())
    rows = []
    for name, s in campaigns:
        lo, hi = seed_range(s)
        ci = s.get("success_rate_ci95") or [None, None]
        err = s.get("horizontal_error_m") or {}
        causes = s.get("failures_by_cause") or {}
        fails = "; ".join(_failures(cause, seeds) for cause, seeds in causes.items())
        rows.append((f"`{name}`", s["scenario"], f"{lo}–{hi}", "tuning" if tuned_on(s) else "**held out**",
                     f"`{campaign_command(s)}`",
                     f"{s['successes']}/{s['runs']} = {_pct(s['success_rate'])} "
                     f"({100 * ci[0]:.2f}–{100 * ci[1]:.2f} %)" if ci[0] is not None else "—",
                     str(s.get("unsafe_outcomes")), str(s.get("runs_with_refused_setpoints")),
                     " / ".join(str(err.get(k)) for k in ("p50", "p90", "p99")), fails or "none"))
    commands = sorted({campaign_command(s) for _, s in campaigns})
    out = [f"Seeds used while tuning: {tuning}.", "", "The commands that produced these summaries:", "",
           "```sh", *commands, "```", "",
           _table(("summary", "scenario", "seeds", "seeds were", "command", "success (Wilson 95 %)",
                   "unsafe", "refused setpoints", "error p50 / p90 / p99 [m]", "failures by cause: seeds"),
                  rows)]
    for sc in sorted({s["scenario"] for _, s in campaigns}):
        mine = [s for _, s in campaigns if s["scenario"] == sc]
        tun = [s for s in mine if tuned_on(s)]
        held = [s for s in mine if not tuned_on(s)]
        if not held:
            out.append(f"\n`{sc}`: no held-out campaign; its figures are on seeds used while tuning.")
            continue
        h_ok, h_n = sum(s["successes"] for s in held), sum(s["runs"] for s in held)
        line = f"\n`{sc}` on held-out seeds: {h_ok}/{h_n} = {_pct(h_ok / h_n)}"
        if tun:
            t_ok, t_n = sum(s["successes"] for s in tun), sum(s["runs"] for s in tun)
            diff = 100.0 * (h_ok / h_n - t_ok / t_n)
            verdict = (f"**lower** than on the tuning seeds by {-diff:.1f} points" if diff < 0
                       else "not lower than on the tuning seeds")
            line += f", against {t_ok}/{t_n} = {_pct(t_ok / t_n)} on the tuning seeds: {verdict}."
        else:
            line += "."
        out.append(line)
    return "\n".join(out)


# ------------------------------------------------------------------------------------------ sections
def sections_block(doc: Mapping[str, Any]) -> str:
    out = []
    for title, rec in (doc.get("sections") or {}).items():
        out.append(f"### {title}\n")
        out.append(f"Started {rec.get('started_utc')}, {rec.get('wall_s')} s; load average "
                   f"{_load(rec.get('load_average_before'))} → {_load(rec.get('load_average_after'))}.\n")
        if "error" in rec:
            out.append(f"**The section failed:**\n\n```text\n{rec['error'].strip()}\n```\n")
            continue
        rows = [(f"`{k}`", v) for k, v in flatten(rec.get("figures") or {})]
        out.append(_table(("figure", "measured"), rows) + "\n")
    return "\n".join(out).rstrip()


# ------------------------------------------------------------------------------------------ the page
def results_page(doc: Mapping[str, Any], campaigns: Sequence[tuple[str, Mapping[str, Any]]],
                 template: str) -> str:
    """The page: ``template`` with each placeholder line replaced by its generated block."""
    if doc.get("schema") != 1:
        raise PageError(f"results schema {doc.get('schema')!r}: expected 1 "
                        "(a file from `python -m bench.run`)")
    blocks = {"{{run}}": run_block(doc), "{{targets}}": targets_block(doc),
              "{{landings}}": landings_block(doc), "{{campaigns}}": campaigns_block(campaigns),
              "{{sections}}": sections_block(doc)}
    lines = template.splitlines()
    for ph in PLACEHOLDERS:
        if lines.count(ph) != 1:
            raise PageError(f"template: the line {ph} must appear exactly once")
    return "\n".join(blocks.get(line, line) for line in lines).rstrip() + "\n"


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise PageError(f"{path}: {e}") from e


def load_campaigns(paths: Sequence[Path]) -> list[tuple[str, Mapping[str, Any]]]:
    out = []
    for p in sorted(paths, key=lambda q: q.name):
        s = _read_json(p)
        missing = [k for k in ("scenario", "seed", "runs", "runs_requested", "successes", "success_rate")
                   if k not in s]
        if missing:
            raise PageError(f"{p}: not a campaign summary (missing {', '.join(missing)})")
        try:
            name = str(p.resolve().relative_to(ROOT))
        except ValueError:
            name = str(p)
        out.append((name, s))
    return out


def page_from_files(results: Path, campaigns: Sequence[Path], template: Path = TEMPLATE) -> str:
    try:
        tpl = template.read_text()
    except OSError as e:
        raise PageError(f"{template}: {e}") from e
    return results_page(_read_json(results), load_campaigns(campaigns), tpl)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/results_page.py", description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="the JSON `python -m bench.run` wrote")
    ap.add_argument("--campaign", type=Path, nargs="*", default=[], help="campaign summary.json files")
    ap.add_argument("--template", type=Path, default=TEMPLATE)
    ap.add_argument("--out", type=Path, help="the page to write (default: print it)")
    a = ap.parse_args(argv)
    try:
        page = page_from_files(a.results, a.campaign, a.template)
    except PageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.out is None:
        sys.stdout.write(page)
    else:
        a.out.write_text(page)
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
