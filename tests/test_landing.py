"""Issue 3 acceptance: whole DGPS-only landings, lockstep and over real UDP, and a seeded sweep."""

from __future__ import annotations

import pytest

from companion.guidance import GuidanceConfig, GuidanceKind
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.harness.sweep import random_scenario
from sitl.scenario import load_scenario

PAPER = ("sim_a_straight", "sim_b_figure_eight")


def _fly(name: str, seed: int = 1, kind: GuidanceKind = GuidanceKind.MPC) -> dict:
    run = LockstepLanding(load_scenario(name), seed=seed, config=GuidanceConfig(kind=kind),
                          vision=False).run()
    return build_report(run) | {"_run": run}


def _assert_paper_limits(rep: dict) -> None:
    td = rep["touchdown"]
    assert rep["outcome"] == "landed", rep
    assert rep["success"], td
    assert td["horizontal_error_m"] <= 0.10
    assert td["horizontal_relative_speed_m_s"] <= 0.3
    assert abs(td["roll_deg"]) <= 6.0 and abs(td["pitch_deg"]) <= 6.0
    assert abs(td["vertical_speed_m_s"]) <= 1.0


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER)
def test_paper_simulation_lands_within_limits(name: str) -> None:
    rep = _fly(name)
    _assert_paper_limits(rep)
    mpc = rep["mpc"]
    assert mpc["failed"] == 0, mpc["statuses"]            # every solve solved
    assert rep["limits"]["max_abs_accel_m_s2"] <= 5.0 + 1e-6
    assert rep["limits"]["max_abs_jerk_m_s3"] <= 10.0 + 1e-6
    hs = [p.h_s for p in rep["_run"].guidance.log.plans if p.status == "solved"]
    assert hs[-1] < 0.5 * hs[0]                             # sampling time falls towards touchdown
    assert [m["mode"] for m in rep["modes"]][:3] == ["beginning", "searching", "landing"]
    assert rep["modes"][-1]["mode"] == "ending"
    assert rep["time_to_touchdown_s"] >= rep["time_optimal_bound_s"]


def _fly_realtime(name: str) -> dict:
    from sitl.harness.realtime import fly_realtime
    return fly_realtime(load_scenario(name), 1, GuidanceConfig())


@pytest.mark.realtime
@pytest.mark.parametrize("name", PAPER)
def test_paper_simulation_flies_the_whole_mission_over_realtime_udp(name: str) -> None:
    """Two processes, real UDP, wall clock: the same guidance runs the whole mission and the report is
    built from the SITL's ground truth."""
    rep = _fly_realtime(name)
    modes = [m["mode"] for m in rep["modes"]]
    assert modes[:3] == ["beginning", "searching", "landing"], modes
    assert rep["outcome"] in ("landed", "crashed", "timeout"), rep["outcome"]
    assert rep["setpoints_sent"] >= 50 * 5                 # >= 50 Hz for the flight
    assert rep["platform_updates"] >= 10 * 5                # the platform radio's FOLLOW_TARGET at 10 Hz
    assert rep["mpc"]["solves"] > 20
    assert rep["limits"]["max_abs_accel_m_s2"] <= 5.0 + 1e-6


@pytest.mark.realtime
@pytest.mark.parametrize("name", PAPER)
def test_paper_simulation_lands_within_limits_over_realtime_udp(name: str) -> None:
    """Sim A over UDP: 5 of 5 runs within the limits (0.045-0.059 m) since replans stay on the flown plan;
    Sim B since the touchdown gate waits out the figure eight's turn (0.014-0.029 m, roll 0.1-0.2 deg)."""
    _assert_paper_limits(_fly_realtime(name))


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER)
def test_precision_landing_baseline_flies_the_same_scenarios(name: str) -> None:
    rep = _fly(name, kind=GuidanceKind.BASELINE)
    assert rep["outcome"] in ("landed", "timeout", "missed", "crashed", "aborted")
    assert rep["setpoints_sent"] > 100


SWEEP_SEEDS = list(range(20))


def _sweep_one(seed: int) -> tuple[int, bool, str, float | None]:
    rep = build_report(LockstepLanding(random_scenario(seed), seed=seed).run())
    return seed, rep["success"], rep["outcome"], (rep["touchdown"] or {}).get("horizontal_error_m")


# The target: >= 95 % (19 of 20). Measured on this tree: 19/20; the failure is seed 13, a
# figure-eight at 4.7 m/s whose turns accelerate the platform at up to 4.5 m/s^2 (the vehicle's limit is
# 5): the touchdown falls in a turn and the vehicle touches down tilted ~21 deg, sliding at 1.7 m/s.
SWEEP_MIN_SUCCESS = 19


@pytest.mark.slow
def test_seeded_sweep_lands_at_least_19_of_20() -> None:
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=2) as ex:
        results = list(ex.map(_sweep_one, SWEEP_SEEDS))
    failures = [r for r in results if not r[1]]
    print("sweep failures (seed, success, outcome, error):", failures)
    assert len(SWEEP_SEEDS) - len(failures) >= SWEEP_MIN_SUCCESS, failures
