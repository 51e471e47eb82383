"""The README's commands, run as a user would (console scripts from the venv)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


def _cli(name: str) -> list[str]:
    exe = BIN / name
    return [str(exe)] if exe.exists() else [sys.executable, "-m", name]


def run(args: list[str], timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("cmd", [["sitl", "run", "--help"], ["sitl", "fly", "--help"],
                                 ["sitl", "campaign", "--help"],
                                 ["companion", "marker", "--help"], ["companion", "detect", "--help"],
                                 ["companion", "run", "--help"], ["companion", "mission", "--help"],
                                 ["companion", "report", "--help"],
                                 ["companion", "config", "check", "--help"]])
def test_help(cmd: list[str]) -> None:
    out = run(_cli(cmd[0]) + cmd[1:])
    assert out.returncode == 0 and "usage" in out.stdout


def test_sitl_fly_with_report_and_plots(tmp_path: Path) -> None:
    rep, figs = tmp_path / "report.json", tmp_path / "figs"
    out = run(_cli("sitl") + ["fly", "sim_a_straight", "--report", str(rep), "--plots", str(figs)], 300)
    assert out.returncode in (0, 3), out.stderr
    d = json.loads(rep.read_text())
    for key in ("scenario", "seed", "outcome", "success", "time_to_touchdown_s", "time_optimal_bound_s",
                "touchdown", "modes", "mpc", "limits"):
        assert key in d
    assert d["outcome"] == "landed"
    assert len(list(figs.glob("fig*.png"))) == 7


def test_marker_and_detect(tmp_path: Path) -> None:
    pdf = tmp_path / "marker.pdf"
    assert run(_cli("companion") + ["marker", "--out", str(pdf)]).returncode == 0
    assert pdf.read_bytes().startswith(b"%PDF")
    import cv2

    from tools.training_views import random_view
    img, _truth = random_view(1, 12.0)   # a view the detector finds (seeded)
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), img)
    bad = tmp_path / "corrupt.png"
    bad.write_bytes(b"not an image")
    out = run(_cli("companion") + ["detect", str(frame), str(bad), "--json"])
    assert out.returncode == 1                      # the corrupt file is reported, the good one processed
    assert "corrupt.png" in (out.stdout + out.stderr)
    assert "near" in out.stdout



def test_config_check_of_the_shipped_config() -> None:
    out = run(_cli("companion") + ["config", "check", "config/companion.toml"])
    assert out.returncode == 0, out.stderr
    assert "config/companion.toml: ok" in out.stdout


def test_mission_status_without_a_service_says_so(tmp_path: Path) -> None:
    out = run(_cli("companion") + ["mission", "status", "--socket", str(tmp_path / "none.sock")])
    assert out.returncode == 3 and out.stderr.strip()


def test_sitl_campaign_example(tmp_path: Path) -> None:
    out_dir = tmp_path / "c"
    out = run(_cli("sitl") + ["campaign", "campaign_ab", "--runs", "2", "--seed", "0", "--workers", "2",
                              "--no-plots", "--out", str(out_dir)], 300)
    assert out.returncode in (0, 3), out.stderr
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["runs"] == 2
