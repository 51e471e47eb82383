"""Paper-style figures (companion.reporting.plots): what each figure draws (axes, labels, lines and their
data, read back from matplotlib's Figure objects) for a synthetic run with known data; empty and short
runs still give every figure, with a "no data" note where nothing can be drawn; the PNGs are written."""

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
from companion.reporting.plots import (
    DEFAULT_A_MAX_M_S2,
    DEFAULT_ATTITUDE_DEG,
    FIGURES,
    draw_figures,
    write_plots,
)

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


def _lines(ax) -> dict[str, object]:  # noqa: ANN001 - a matplotlib Axes
    """The labelled lines of an axes by label (mode marks and limit lines have no label or a "±" one)."""
    return {ln.get_label(): ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}


def _texts(fig) -> list[str]:  # noqa: ANN001 - a matplotlib Figure
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def _trace_arrays(run: SimpleNamespace) -> dict[str, np.ndarray]:
    tr = run.trace
    return {"t": np.array([r.t_s for r in tr]), "vp": np.array([r.vehicle_position_m for r in tr]),
            "vv": np.array([r.vehicle_velocity_m_s for r in tr]),
            "pp": np.array([r.platform_position_m for r in tr]),
            "att": np.array([[r.roll_deg, r.pitch_deg, r.yaw_deg] for r in tr]),
            "sp_t": np.array([s.t_s for s in run.guidance.log.setpoints]),
            "sp_p": np.array([s.position_m for s in run.guidance.log.setpoints])}


def test_every_figure_is_drawn_with_its_title() -> None:
    figs = draw_figures(_fake_run())
    assert list(figs) == list(FIGURES)
    for name, fig in figs.items():
        title = fig._suptitle.get_text()        # noqa: SLF001 - matplotlib keeps the suptitle there
        assert "synthetic_straight" in title and "seed 3" in title and "touchdown at 12.0 s" in title, name


@pytest.mark.parametrize(("name", "key", "unit"), [("fig06_positions.png", "vp", "m"),
                                                    ("fig07_velocities.png", "vv", "m/s")])
def test_position_and_velocity_figures_plot_the_trace_per_axis(name: str, key: str, unit: str) -> None:
    run = _fake_run()
    d = _trace_arrays(run)
    fig = draw_figures(run)[name]
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == [f"{a} [{unit}]" for a in ("x (east)", "y (north)", "z (up)")]
    assert axes[-1].get_xlabel() == "time [s]"
    for j, ax in enumerate(axes):
        lines = _lines(ax)
        assert set(lines) == {"quadrotor", "platform", "setpoint"}, lines
        np.testing.assert_allclose(lines["quadrotor"].get_xdata(), d["t"])
        np.testing.assert_allclose(lines["quadrotor"].get_ydata(), d[key][:, j])
        assert len(lines["setpoint"].get_xdata()) == len(run.guidance.log.setpoints)
        lo, hi = ax.get_xlim()
        assert lo == pytest.approx(0.0) and hi == pytest.approx(12.0)   # the run's time span
    if key == "vp":
        np.testing.assert_allclose(_lines(axes[0])["platform"].get_ydata(), d["pp"][:, 0])
        np.testing.assert_allclose(_lines(axes[2])["setpoint"].get_ydata(), d["sp_p"][:, 2])
    # the mode changes are marked: SEARCHING at 2 s, LANDING at 8 s, on the top axes
    assert {"SEARCHING", "LANDING (platform_in_range)"} <= {t.strip() for t in _texts(fig)}


def test_attitude_figure_draws_roll_pitch_yaw_and_the_touchdown_band() -> None:
    run = _fake_run()
    d = _trace_arrays(run)
    ax, ay = draw_figures(run)["fig08_attitude.png"].axes
    lines = _lines(ax)
    assert set(lines) == {"roll", "pitch"}
    np.testing.assert_allclose(lines["roll"].get_ydata(), d["att"][:, 0])
    np.testing.assert_allclose(lines["pitch"].get_ydata(), d["att"][:, 1])
    np.testing.assert_allclose(_lines(ay)["yaw"].get_ydata(), d["att"][:, 2])
    band = [p for p in ax.patches if p.get_label().startswith("±")]
    assert len(band) == 1 and band[0].get_label() == f"±{DEFAULT_ATTITUDE_DEG:g}° touchdown band"
    assert ax.get_ylabel() == "angle [deg]" and ay.get_ylabel() == "yaw [deg]"


def test_acceleration_figure_differentiates_the_velocity_and_draws_the_limit() -> None:
    run = _fake_run()
    axes = draw_figures(run)["fig09_acceleration.png"].axes
    assert [ax.get_ylabel() for ax in axes][0] == "x (east) [m/s²]"
    limit = [ln for ln in axes[0].get_lines() if ln.get_label() == f"±{DEFAULT_A_MAX_M_S2:g} m/s²"]
    assert len(limit) == 1 and limit[0].get_ydata()[0] == pytest.approx(DEFAULT_A_MAX_M_S2)
    # the synthetic vehicle's x velocity is (50 + 3 t) / 12 + 3 t / 12 m/s: d/dt = 0.5 m/s^2
    acc = _lines(axes[0])["quadrotor (d/dt of velocity)"].get_ydata()
    assert np.median(acc) == pytest.approx(0.5, abs=0.01)


def test_sampling_time_figure_plots_each_replan() -> None:
    run = _fake_run()
    recs = run.guidance.log.plans
    ah, asol = draw_figures(run)["fig10_sampling_time.png"].axes
    lines = _lines(ah)
    solved = [r for r in recs if r.status == "solved"]
    failed = [r for r in recs if r.status != "solved"]
    searching = [r.h_s for r in solved if r.mode == "searching"]
    landing = [r.h_s for r in solved if r.mode == "landing"]
    np.testing.assert_allclose(lines["solved (searching)"].get_ydata(), searching)
    np.testing.assert_allclose(lines["solved (landing)"].get_ydata(), landing)
    np.testing.assert_allclose(lines["not solved"].get_xdata(), [r.t_s for r in failed])
    assert ah.get_ylabel() == "sampling time h [s]" and asol.get_ylabel() == "solve time [ms]"
    solve = [ln for ln in asol.get_lines() if ln.get_marker() == "."]
    np.testing.assert_allclose(solve[0].get_ydata(), [1e3 * r.solve_time_s for r in recs])


def test_plan_update_figure_counts_updates_and_replans() -> None:
    run = _fake_run()
    log = run.guidance.log
    ax, ai = draw_figures(run)["fig11_plan_updates.png"].axes
    labels = {c.get_label() for c in ax.collections}
    n_solved = sum(r.status == "solved" for r in log.plans)
    assert labels == {f"platform update ({len(log.platform_updates_s)})", f"new plan ({n_solved})",
                      f"replan failed ({len(log.plans) - n_solved})"}
    between = _lines(ai)["between platform updates"].get_ydata()
    np.testing.assert_allclose(between, 0.1, atol=1e-9)          # the synthetic radio's 10 Hz


def test_trajectory_figure_draws_both_paths_and_the_plan_cluster() -> None:
    run = _fake_run()
    d = _trace_arrays(run)
    ax = draw_figures(run)["fig05_trajectory_3d.png"].axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x (east) [m]", "y (north) [m]",
                                                                   "z (up) [m]")
    lines = ax.get_lines()
    n_plans = sum(r.status == "solved" for r in run.guidance.log.plans)
    plan_label = next(ln.get_label() for ln in lines if ln.get_label().startswith("planned trajectories"))
    assert f"of {n_plans})" in plan_label
    quad = next(ln for ln in lines if ln.get_label() == "quadrotor")
    xs, ys, zs = quad.get_data_3d()
    np.testing.assert_allclose(zs, d["vp"][:, 2])
    assert max(zs) == pytest.approx(20.0) and min(zs) == pytest.approx(2.0)


def test_write_plots_writes_every_figure_as_png(tmp_path: Path) -> None:
    paths = write_plots(_fake_run(), tmp_path / "figs")
    assert [p.name for p in paths] == list(FIGURES)
    assert all(p.read_bytes()[:8] == PNG_MAGIC for p in paths)


def test_crash_after_one_second_draws_the_trace_and_notes_no_plans() -> None:
    run = _fake_run(crash_at_s=1.0)            # no plans at all, only a short trace
    assert not run.guidance.log.plans
    figs = draw_figures(run)
    assert list(figs) == list(FIGURES)
    assert "crashed at 1.0 s" in figs["fig06_positions.png"]._suptitle.get_text()  # noqa: SLF001
    assert len(_lines(figs["fig06_positions.png"].axes[0])["quadrotor"].get_xdata()) == 51
    assert _texts(figs["fig10_sampling_time.png"]).count("no plans") == 2


@pytest.mark.parametrize("run", [
    SimpleNamespace(scenario=SimpleNamespace(name="empty"), trace=[],
                    guidance=SimpleNamespace(log=GuidanceLog(), history=[])),
    SimpleNamespace(),                          # nothing at all
    None,
], ids=["empty_log", "bare_namespace", "none"])
def test_empty_run_gives_every_figure_marked_no_data(tmp_path: Path, run: object) -> None:
    figs = draw_figures(run)
    assert list(figs) == list(FIGURES)
    for name, fig in figs.items():
        data = [lab for ax in fig.axes for lab in _lines(ax) if not lab.startswith("±")]
        assert not data, (name, data)                          # no data line, only limits and notes
        notes = [t for t in _texts(fig) if t in ("no data", "no plans")]
        assert notes, name
    assert [p.name for p in write_plots(run, str(tmp_path))] == list(FIGURES)


def test_single_trace_row_and_duplicate_stamps() -> None:
    run = _fake_run(crash_at_s=0.0)
    run.trace.append(run.trace[-1])             # the lockstep's final trace can repeat the last stamp
    figs = draw_figures(run)
    assert list(figs) == list(FIGURES)
    # one distinct stamp: nothing to differentiate, the acceleration figure shows only the one setpoint
    acc = _lines(figs["fig09_acceleration.png"].axes[0])
    assert set(acc) == {"setpoint", f"±{DEFAULT_A_MAX_M_S2:g} m/s²"}, acc
    assert len(acc["setpoint"].get_xdata()) == 1
    assert len(_lines(figs["fig06_positions.png"].axes[0])["quadrotor"].get_xdata()) == 2
