"""`make demo` (python -m sitl.demo): the SITL and the companion service as processes, the landing
commanded with the mission CLI, the report rebuilt from the flight's logs, everything stopped after; the
landing succeeded by the SITL's truth."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.scenario import load_scenario

pytestmark = pytest.mark.realtime


def test_demo_lands_through_the_service_and_reports_from_its_logs(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "sitl.demo", "--json", "--workdir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])["landing"]
    assert res["final_status"] == {"mode": "idle", "state": "idle"}  # back to idle after the flight
    assert res["companion_exit"] == 0  # SIGTERM: clean exit
    rep = res["report"]
    assert rep["modes"][0]["mode"] == "beginning" and rep["setpoints_sent"] > 250
    assert len(rep["plots"]) == 7 and all(Path(p).is_file() for p in rep["plots"])
    assert [m["mode"] for m in res["autopilot_mode_changes"]][:2] == ["POSCTL", "OFFBOARD"]
    assert (tmp_path / "companion.toml").is_file() and list((tmp_path / "logs").glob("flight-*.tlog"))
    # nothing left running: the SITL's truth was written on its clean exit
    assert (tmp_path / "truth.json").stat().st_size > 1000
    # the landing succeeded by the SITL's truth: its first contact is the roof, within the scenario's limits
    truth, lim = res["truth_touchdown"], load_scenario(res["scenario"]).limits
    assert truth is not None and truth["kind"] == "roof", truth
    assert truth["horizontal_error_m"] <= lim.horizontal_error_m, truth
    assert truth["horizontal_relative_speed_m_s"] <= lim.horizontal_speed_m_s, truth
    assert abs(truth["vertical_speed_m_s"]) <= lim.vertical_speed_m_s, truth
    assert max(abs(truth["roll_deg"]), abs(truth["pitch_deg"])) <= lim.attitude_deg, truth
    # and the companion's own report, from its logs, says the same
    assert rep["outcome"] == "landed" and rep["success"], rep


def test_demo_help() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "sitl.demo", "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and "companion mission land" in out.stdout
