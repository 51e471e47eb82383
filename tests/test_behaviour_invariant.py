"""tools/behaviour_invariant.py: a lockstep landing's fingerprint is reproducible; compare tells a change."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOOL = [sys.executable, str(ROOT / "tools" / "behaviour_invariant.py")]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*TOOL, *args], cwd=ROOT, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_record_twice_is_identical_and_compare_finds_a_change(tmp_path: Path) -> None:
    a, b = tmp_path / "before.json", tmp_path / "after.json"
    for out in (a, b):
        r = _run("record", str(out), "--only", "sim_a_straight/seed1/dgps", "--campaign-runs", "0",
                 "--workers", "1")
        assert r.returncode == 0, r.stderr[-2000:]
    same = _run("compare", str(a), str(b))
    assert same.returncode == 0 and "1 of 1 cases identical" in same.stdout, same.stdout
    rec = json.loads(b.read_text())
    case = rec["cases"]["sim_a_straight/seed1/dgps"]
    rows = int(case["digests"]["trace"].split(":")[0])
    assert case["report"]["outcome"] == "landed" and rows > 300         # trace rows: a whole landing
    case["digests"]["setpoints"] = "0:tampered"
    b.write_text(json.dumps(rec))
    diff = _run("compare", str(a), str(b))
    assert diff.returncode == 1 and "DIFFERENT" in diff.stdout and "setpoints" in diff.stdout


def test_compare_campaign_tells_rows_apart(tmp_path: Path) -> None:
    row = {"run_seed": 0, "outcome": "landed", "success": True, "horizontal_error_m": 0.05, "wall_s": 3.1}
    for name, wall, err in (("a", 3.1, 0.05), ("b", 9.9, 0.05), ("c", 3.1, 0.06)):
        d = tmp_path / name
        d.mkdir()
        (d / "runs.jsonl").write_text(json.dumps(row | {"wall_s": wall, "horizontal_error_m": err}) + "\n")
        (d / "summary.json").write_text(json.dumps({"runs": 1, "cpu_s_per_run": wall, "out_dir": str(d)}))
    assert _run("compare-campaign", str(tmp_path / "a"), str(tmp_path / "b")).returncode == 0   # wall only
    assert _run("compare-campaign", str(tmp_path / "a"), str(tmp_path / "c")).returncode == 1
