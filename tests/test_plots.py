"""Paper-style figures (companion.reporting.plots): every PNG written, valid, non-trivial; empty runs too."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from companion.common.trace import TraceRow
from companion.guidance import GuidanceLog, PlanRecord, SetpointRecord
from companion.mission.modes import MissionMode, Reason, Transition
from companion.mpc import Plan, PlannerMode
from companion.reporting.plots import FIGURES, write_plots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _plan(t0: float, h: float, start: np.ndarray, goal: np.ndarray, k: int = 10) -> Plan:
    s = np.linspace(0.0, 1.0, k + 1)[:, None]
    pos = start + (goal - start) * s
    vel = np.tile((goal - start) / (k * h), (k + 1, 1))
    return Plan(t0, h, pos, vel, np.zeros((k + 1, 3)), np.zeros((k, 3)), PlannerMode.SEARCHING)


def _fake_run(duration_s: float = 12.0, crash_at_s: float | None = None) -> SimpleNamespace:
    """A LandingRun-shaped object: straight-line platform, vehicle closing in, replans at 10 Hz."""
    end = duration_s if crash_at_s is None else crash_at_s
    trace, setpoints = [], []
    log = GuidanceLog()
    for i in range(int(end * 50) + 1):
        t = i / 50.0
        s = min(t / duration_s, 1.0)
        pp = (50.0 + 3.0 * t, 7.0, 2.0)
        vp = (s * pp[0], -20.0 + 27.0 * s, 20.0 - 18.0 * s * s)
        vv = (pp[0] / duration_s + 3.0 * s, 27.0 / duration_s, -36.0 * s / duration_s)
        mode = "BEGINNING" if t < 2.0 else ("SEARCHING" if t < 8.0 else "LANDING")
        trace.append(TraceRow(t, vp, vv, 3.0 * math.sin(t), -4.0 * math.cos(0.5 * t), 90.0 + t, pp,
                              (3.0, 0.0, 0.0), mode))
        setpoints.append(SetpointRecord(t, vp, vv, (math.sin(t), 0.5, -0.3)))
    log.setpoints = setpoints
    for j in range(int(end * 10)):
        t = j / 10.0
        log.platform_updates_s.append(t)
        if t < 2.0:
            continue
        row = trace[min(len(trace) - 1, int(t * 50))]
        h = 0.5 * max(0.1, 1.0 - t / duration_s)
        goal = np.array(row.platform_position_m) + np.array([3.0 * 20 * h, 0.0, 0.0])
        if j % 7 == 0:
            log.plans.append(PlanRecord(t, "infeasible", 0.02, h, math.nan, "searching", None))
        else:
            pl = _plan(t, h, np.array(row.vehicle_position_m), goal)
            pmode = "landing" if t >= 8 else "searching"
            log.plans.append(PlanRecord(t, "solved", 0.004, h, 20 * h, pmode, pl))
    history = [Transition(MissionMode.BEGINNING, 0.01, Reason.LAND_COMMANDED, MissionMode.IDLE),
               Transition(MissionMode.SEARCHING, 2.0, Reason.MODULES_READY, MissionMode.BEGINNING)]
    if end > 8.0:
        history.append(Transition(MissionMode.LANDING, 8.0, Reason.PLATFORM_IN_RANGE, MissionMode.SEARCHING))
    return SimpleNamespace(scenario=SimpleNamespace(name="synthetic_straight"), seed=3, trace=trace,
                           end_reason="crashed" if crash_at_s is not None else "touchdown", end_t_s=end,
                           guidance=SimpleNamespace(log=log, history=history))


def _check_pngs(paths: list[Path], out: Path, min_bytes: int = 5000) -> None:
    assert [p.name for p in paths] == list(FIGURES)
    for name in FIGURES:
        p = out / name
        assert p.is_file(), name
        data = p.read_bytes()
        assert data[:8] == PNG_MAGIC, name
        assert len(data) > min_bytes, (name, len(data))


def test_write_plots_synthetic_run(tmp_path: Path) -> None:
    run = _fake_run()
    paths = write_plots(run, tmp_path / "figs")
    _check_pngs(paths, tmp_path / "figs", min_bytes=20000)


def test_write_plots_crash_after_one_second(tmp_path: Path) -> None:
    run = _fake_run(crash_at_s=1.0)            # no plans at all, only a short trace
    assert not run.guidance.log.plans
    _check_pngs(write_plots(run, tmp_path), tmp_path)


@pytest.mark.parametrize("run", [
    SimpleNamespace(scenario=SimpleNamespace(name="empty"), trace=[],
                    guidance=SimpleNamespace(log=GuidanceLog(), history=[])),
    SimpleNamespace(),                          # nothing at all
    None,
], ids=["empty_log", "bare_namespace", "none"])
def test_write_plots_empty_run_never_raises(tmp_path: Path, run: object) -> None:
    _check_pngs(write_plots(run, str(tmp_path)), tmp_path, min_bytes=2000)


def test_single_trace_row_and_duplicate_stamps(tmp_path: Path) -> None:
    run = _fake_run(crash_at_s=0.0)
    run.trace.append(run.trace[-1])             # the lockstep's final trace can repeat the last stamp
    _check_pngs(write_plots(run, tmp_path), tmp_path, min_bytes=2000)
