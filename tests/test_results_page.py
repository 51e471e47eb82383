"""The results page and the benchmark JSON it comes from (issue 14 items 1-4).

docs/results.md is ``tools/results_page.py`` of docs/results.json (one ``make bench`` run) and the campaign
summaries: no drift, and the page names the run's machine and date. ``python -m bench.run`` writes the JSON
with the machine and each section's load average. Targets say "met" or "MISSED" from the raw figure; a
campaign on held-out seeds is compared with the tuning seeds. No figure in bench/, README or docs is
scaled to another machine.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from bench.figures import fmt, stats, target, targets
from tools.results_page import (
    TEMPLATE,
    PageError,
    campaign_command,
    campaigns_block,
    page_from_files,
    results_page,
    tuned_on,
)

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results.json"
PAGE = ROOT / "docs" / "results.md"
CAMPAIGNS = sorted((ROOT / "docs" / "campaign").glob("*.json"))
PAGE_CMD = ("python tools/results_page.py docs/results.json --campaign docs/campaign/*.json "
            "--out docs/results.md")


def test_results_page_is_generated_from_the_committed_run(tmp_path: Path) -> None:
    """The documented command, writing to a scratch file: the page in docs/ is exactly what it gives."""
    out = tmp_path / "results.md"
    cmd = PAGE_CMD.replace("--out docs/results.md", f"--out {out}")
    cmd = cmd.replace("python ", f"{sys.executable} ", 1)
    res = subprocess.run(cmd, shell=True, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert out.read_text() == PAGE.read_text(), (
        "docs/results.md is not what docs/results.json gives: regenerate it with `" + PAGE_CMD + "`")
    assert PAGE.read_text() == page_from_files(RESULTS, CAMPAIGNS)


def test_the_page_names_the_machine_the_date_and_every_campaign() -> None:
    doc = json.loads(RESULTS.read_text())
    page = PAGE.read_text()
    m = doc["machine"]
    assert m["cpu_model"] and isinstance(m["logical_cores"], int)
    assert f"{m['cpu_model']}, {m['logical_cores']} logical cores" in page
    assert doc["started_utc"][:10] in page and doc["started_utc"].endswith("Z")
    assert not doc["quick"] and doc["only"] is None          # the committed run is a whole `make bench`
    for sec in doc["sections"].values():
        assert "error" not in sec, sec["error"]
        assert len(sec["load_average_before"]) == 3 and len(sec["load_average_after"]) == 3
    for p in CAMPAIGNS:
        s = json.loads(p.read_text())
        assert f"`docs/campaign/{p.name}`" in page and f"`{campaign_command(s)}`" in page
    assert "**held out**" in page                            # at least one campaign on held-out seeds


def test_no_figure_is_scaled_to_another_machine() -> None:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "docs" / "results.md.in",
             *sorted((ROOT / "bench").glob("*.py"))]
    scaled = re.compile(r"reference speed|reference machine|yardstick|REFERENCE_DGPS", re.IGNORECASE)
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in pages
            for i, line in enumerate(p.read_text().splitlines(), 1) if scaled.search(line)]
    assert not hits, hits


def test_bench_run_writes_the_json_the_page_is_made_from(tmp_path: Path) -> None:
    """`python -m bench.run --json FILE`, one short section: the JSON names the machine, the commit, each
    section's load average before and after; targets print met/MISSED; the page renders it."""
    out = tmp_path / "results.json"
    res = subprocess.run([sys.executable, "-m", "bench.run", "--quick", "--only", "physics 1 kHz: real",
                          "--json", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["schema"] == 1 and doc["quick"] and doc["only"] == "physics 1 kHz: real"
    assert doc["command"].startswith("python -m bench.run --quick")
    m = doc["machine"]
    assert m["cpu_model"] and m["logical_cores"] >= 1 and m["versions"]["numpy"] and m["versions"]["osqp"]
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", m["date_utc"])
    assert list(doc["sections"]) == ["physics 1 kHz: real-time factor"]
    sec = doc["sections"]["physics 1 kHz: real-time factor"]
    assert sec["figures"]["steps"] == 5000 and sec["figures"]["physics_loop_real_time_factor"] > 0
    assert len(sec["load_average_before"]) == 3 and sec["wall_s"] > 0
    assert "load average" in res.stdout and f"figures written to {out}" in res.stdout
    page = results_page(doc, [], TEMPLATE.read_text())
    assert "`physics_loop_real_time_factor`" in page and "No campaign summaries were given." in page


def test_a_target_is_judged_on_the_raw_figure_and_a_repeat_on_its_median() -> None:
    assert target(20.5, ">=", 20.0, "x") == {"value": 20.5, "target": ">= 20x", "status": "met"}
    assert target(19.9, ">=", 20.0, "x")["status"] == "MISSED"
    assert target(31.0, "<=", 30.0, "ms")["target"] == "<= 30 ms"
    assert target(None, ">=", 25.0)["status"] == "MISSED"         # nothing measured meets nothing
    rep = stats([30.0, 10.0, 12.0])
    assert (rep["median"], rep["min"], rep["max"], rep["n"]) == (12.0, 10.0, 30.0, 3)
    assert target(rep, ">=", 20.0)["status"] == "MISSED"           # the best repeat (30) does not count
    assert fmt(target(rep, ">=", 20.0)) == "12 [10, 30] (median, n = 3)  (target >= 20: MISSED)"
    with pytest.raises(ValueError):
        target(1.0, ">", 0.0)
    figures = {"a": {"b": target(1.0, "<=", 2.0)}, "c": 3.0}
    assert [k for k, _ in targets(figures)] == ["a/b"]


def _summary(scenario: str, seed: int, runs: int, ok: int) -> dict[str, object]:
    return {"scenario": scenario, "seed": seed, "runs": runs, "runs_requested": runs, "successes": ok,
            "success_rate": ok / runs, "success_rate_ci95": [0.9, 1.0], "workers": 2, "engine": "local",
            "unsafe_outcomes": 0, "runs_with_refused_setpoints": 0, "failures_by_cause": {}}


def test_held_out_campaigns_are_marked_and_compared_with_the_tuning_seeds() -> None:
    tuning = _summary("campaign_ab", 0, 1000, 999)
    held = _summary("campaign_ab", 7000, 1000, 993)
    assert tuned_on(tuning) and tuned_on(_summary("campaign_ab", 1990, 20, 20))   # overlaps 0-1999
    assert not tuned_on(held) and not tuned_on(_summary("campaign_ab", 2000, 10, 10))
    assert not tuned_on(_summary("campaign_envelope", 300, 10, 5))
    text = campaigns_block([("t.json", tuning), ("h.json", held)])
    assert "7000–7999 | **held out**" in text and "0–999 | tuning" in text
    assert ("`campaign_ab` on held-out seeds: 993/1000 = 99.3 %, against 999/1000 = 99.9 % on the tuning "
            "seeds: **lower** than on the tuning seeds by 0.6 points.") in text
    better = campaigns_block([("t.json", tuning), ("h.json", _summary("campaign_ab", 7000, 100, 100))])
    assert "not lower than on the tuning seeds" in better
    only_tuning = campaigns_block([("e.json", _summary("campaign_envelope", 0, 300, 126))])
    assert "`campaign_envelope`: no held-out campaign" in only_tuning
    assert campaign_command(held) == "sitl campaign campaign_ab --runs 1000 --seed 7000 --workers 2"


def test_bad_results_and_templates_are_refused_naming_the_problem(tmp_path: Path) -> None:
    doc = json.loads(RESULTS.read_text())
    with pytest.raises(PageError, match="schema"):
        results_page({**doc, "schema": 0}, [], TEMPLATE.read_text())
    with pytest.raises(PageError, match=r"\{\{targets\}\}"):
        results_page(doc, [], TEMPLATE.read_text().replace("{{targets}}", ""))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(PageError, match="bad.json"):
        page_from_files(bad, [])
    not_summary = tmp_path / "summary.json"
    not_summary.write_text("{}")
    with pytest.raises(PageError, match="not a campaign summary"):
        page_from_files(RESULTS, [not_summary])
    res = subprocess.run([sys.executable, "tools/results_page.py", str(bad)], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2 and "bad.json" in res.stderr
