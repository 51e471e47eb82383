"""``companion report``: the landing report and figures rebuilt from a flight's own logs (.tlog + .jsonl),
compared with the SITL's ground truth of the same touchdown. A lockstep flight through the service core
(fast); the real-time loopback test does the same across processes.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from companion.common.frames import ned_to_enu, quat_to_euler
from companion.mission.modes import MissionMode
from companion.reporting.logs import NoFlightError, load_flight
from companion.reporting.plots import FIGURES
from companion.reporting.report import build_log_report
from companion.service.core import ServiceState

from helpers import TOL, Bench


def truth_figures(ev) -> dict:
    rp, rv = ned_to_enu(ev.relative_position_ned_m), ned_to_enu(ev.relative_velocity_ned_m_s)
    roll, pitch, _ = quat_to_euler(ev.attitude_q)
    return {
        "time_s": ev.time_s,
        "horizontal_error_m": math.hypot(rp[0], rp[1]),
        "relative_position_m": rp,
        "horizontal_relative_speed_m_s": math.hypot(rv[0], rv[1]),
        "vertical_speed_m_s": rv[2],
        "roll_deg": math.degrees(roll),
        "pitch_deg": math.degrees(pitch),
    }


def assert_matches_truth(td: dict, truth: dict) -> None:
    """The report's touchdown block against the truth figures, within ``TOL``."""
    for k in (
        "horizontal_error_m",
        "horizontal_relative_speed_m_s",
        "vertical_speed_m_s",
        "roll_deg",
        "pitch_deg",
    ):
        assert abs(td[k] - truth[k]) <= TOL[k], (k, td[k], truth[k])
    for a, b in zip(td["relative_position_m"][:2], truth["relative_position_m"][:2]):
        assert abs(a - b) <= TOL["relative_position_m"], (
            td["relative_position_m"],
            truth["relative_position_m"],
        )
    assert abs(td["autopilot_time_s"] - truth["time_s"]) <= TOL["time_s"]


@pytest.fixture(scope="module")
def landed(tmp_path_factory: pytest.TempPathFactory) -> Bench:
    b = Bench(tmp_path_factory.mktemp("flight"))
    assert b.run(3.0, lambda b: b.svc.link_up(b.clock.now()))
    assert b.cmd("land")["ok"]
    assert b.run(40.0, lambda b: b.svc.guidance.mode is MissionMode.ENDING)
    assert b.run(10.0, lambda b: b.svc.state is ServiceState.IDLE)
    return b


def test_report_from_logs_reproduces_the_truth_touchdown(landed: Bench) -> None:
    ev = next(e for e in landed.sim.contact.events if e.kind == "roof")
    rep = build_log_report(load_flight(landed.cfg.service.log_dir))
    assert rep["outcome"] == "landed"
    td = rep["touchdown"]
    assert td["detected_by"] == "position+radar"
    assert_matches_truth(td, truth_figures(ev))
    assert [m["mode"] for m in rep["modes"]] == ["beginning", "searching", "landing", "ending"]
    assert rep["mpc"]["solves"] > 20 and rep["setpoints_sent"] > 500 and rep["platform_updates"] > 100
    assert rep["limits"]["max_abs_accel_m_s2"] <= 5.0 + 1e-6
    assert rep["time_optimal_bound_s"] < rep["time_to_touchdown_s"]
    assert rep["vision"] == "disabled"
    # the same keys as `sitl fly`'s report where they mean the same thing
    for k in (
        "outcome",
        "success",
        "time_to_touchdown_s",
        "time_optimal_bound_s",
        "touchdown",
        "modes",
        "mpc",
        "limits",
        "limits_checked",
        "setpoints_sent",
        "platform_updates",
    ):
        assert k in rep


def test_companion_report_cli_json_and_plots(landed: Bench, tmp_path: Path) -> None:
    logs = landed.cfg.service.log_dir
    out = subprocess.run(
        [sys.executable, "-m", "companion", "report", str(logs), "--plots", str(tmp_path / "f"), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    assert rep["outcome"] == "landed"
    assert sorted(Path(p).name for p in rep["plots"]) == sorted(FIGURES)
    for name in FIGURES:
        assert (tmp_path / "f" / name).stat().st_size > 5000
    text = subprocess.run(
        [sys.executable, "-m", "companion", "report", str(logs)], capture_output=True, text=True, timeout=60
    )
    assert text.returncode == 0 and "touchdown.horizontal_error_m" in text.stdout


def test_report_of_a_killed_flight_and_of_nothing(tmp_path: Path) -> None:
    b = Bench(tmp_path / "k")
    assert b.run(3.0, lambda b: b.svc.link_up(b.clock.now()))
    assert b.cmd("land")["ok"]
    b.run(6.0)
    b.svc.flight_log.flush()  # what the 1 s flush had written when it was killed
    b.svc.tlog.flush()
    rep = build_log_report(load_flight(b.cfg.service.log_dir))
    assert rep["outcome"] == "interrupted" and rep["touchdown"] is None
    with pytest.raises(NoFlightError):
        load_flight(tmp_path / "empty")
    out = subprocess.run(
        [sys.executable, "-m", "companion", "report", str(tmp_path / "nothing")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 4 and "no such log directory" in out.stderr


@pytest.mark.parametrize("seed", [3, 4])
def test_the_contact_instant_holds_across_seeds(tmp_path: Path, seed: int) -> None:
    """Seed 3 put the logs' contact 0.21 s early while the bias was fitted together with a radar lag (on a
    steady descent the two trade off freely); the bias alone puts it within tens of ms. Seed 4 was a
    strict xfail until 2026-12-21 (its logs put the contact 0.11 s after the truth's on a faster descent);
    with SEARCHING's terminal acceleration pinned its flight descends as the others do, and it holds."""
    b = Bench(tmp_path, seed=seed)
    assert b.run(3.0, lambda b: b.svc.link_up(b.clock.now()))
    assert b.cmd("land")["ok"]
    assert b.run(40.0, lambda b: b.svc.guidance.mode is MissionMode.ENDING)
    assert b.run(10.0, lambda b: b.svc.state is ServiceState.IDLE)
    ev = next(e for e in b.sim.contact.events if e.kind == "roof")
    td = build_log_report(load_flight(b.cfg.service.log_dir))["touchdown"]
    assert td["detected_by"] == "position+radar"
    assert_matches_truth(td, truth_figures(ev))
