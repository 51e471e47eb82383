"""Monte Carlo campaigns: replayable variants, statistics, resume, local workers and a local Ray instance."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from companion.common.configio import ConfigError
from sitl.harness.campaign import (
    CampaignError,
    load_base,
    run_campaign,
    summarise,
    variant,
    variant_data,
    wilson_interval,
)
from sitl.scenario import scenario_from_dict

SCENARIO = """
name = "campaign_test"
duration_s = 40
[vehicle]
initial_position_m = [0.0, -12.0, 10.0]
[platform]
path = "straight"
initial_position_m = [10.0, 0.0, 1.0]
speed_m_s = 2.0
[disturbance]
moments = "paper_eq19"
[mission]
vision = false
[campaign]
platform_speed_m_s = [0.0, 3.0]
platform_heading_deg = [0.0, 360.0]
platform_paths = "straight,circle"
start_distance_m = [10.0, 20.0]
start_height_m = [6.0, 10.0]
wind_m_s = [0.0, 3.0]
gust_m_s = [0.0, 1.0]
"""


@pytest.fixture()
def scenario_file(tmp_path: Path) -> Path:
    p = tmp_path / "campaign_test.toml"
    p.write_text(SCENARIO)
    return p


def test_variant_depends_only_on_the_run_seed_and_stays_in_its_ranges(scenario_file: Path) -> None:
    base, sc = load_base(str(scenario_file))
    a, b = variant_data(base, 7, sc), variant_data(base, 7, sc)
    assert a == b                                        # replayable from the seed alone
    assert variant_data(base, 8, sc) != a
    for seed in range(40):
        v = variant(str(scenario_file), seed)
        assert 0.0 <= v.platform.speed_m_s <= 3.0
        assert v.platform.path in ("straight", "circle")
        p, q = v.vehicle.initial_position_m, v.platform.initial_position_m
        assert 10.0 - 1e-9 <= math.hypot(p[0] - q[0], p[1] - q[1]) <= 20.0 + 1e-9
        assert 6.0 <= p[2] <= 10.0
        w = v.disturbance.wind_m_s
        assert math.hypot(w[0], w[1]) <= 3.0 + 1e-9 and w[2] == 0.0
        assert 0.0 <= v.disturbance.gust_m_s <= 1.0


def test_campaign_ranges_are_validated_naming_the_key(tmp_path: Path) -> None:
    import tomllib
    data = tomllib.loads(SCENARIO)
    data["campaign"]["platform_speed_m_s"] = [3.0, 1.0]
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(data, "bad.toml")
    assert "campaign.platform_speed_m_s" in str(e.value) and "bad.toml" in str(e.value)
    data["campaign"]["platform_speed_m_s"] = [0.0, 1.0]
    data["campaign"]["platform_paths"] = "straight,zigzag"
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(data, "bad.toml")
    assert "campaign.platform_paths" in str(e.value)


def test_wilson_interval_matches_known_values() -> None:
    lo, hi = wilson_interval(990, 1000)
    assert lo == pytest.approx(0.98170, abs=2e-4) and hi == pytest.approx(0.99457, abs=2e-4)
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=2e-3)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_summary_counts_failures_by_cause_with_their_seeds() -> None:
    rows = [
        {"run_seed": 1, "success": True, "outcome": "landed", "horizontal_error_m": 0.05,
         "time_to_touchdown_s": 10.0, "time_optimal_bound_s": 5.0},
        {"run_seed": 2, "success": False, "outcome": "landed", "cause": "landed_outside:attitude",
         "horizontal_error_m": 0.08},
        {"run_seed": 3, "success": False, "outcome": "crashed", "cause": "crashed"},
        {"run_seed": 4, "success": False, "outcome": "aborted", "cause": "aborted"},
    ]
    s = summarise(rows, {"scenario": "x"})
    assert s["runs"] == 4 and s["successes"] == 1 and s["success_rate"] == 0.25
    assert s["unsafe_outcomes"] == 1
    assert s["failures_by_cause"] == {"aborted": [4], "crashed": [3], "landed_outside:attitude": [2]}
    assert s["horizontal_error_m"]["max"] == 0.08
    assert s["time_over_bound"]["p50"] == 2.0


@pytest.mark.slow
def test_campaign_runs_resumes_and_refuses_a_mismatched_resume(scenario_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = run_campaign(str(scenario_file), 2, 50, out, workers=2, plots=False)
    assert first.ran_now == 2 and len(first.rows) == 2
    second = run_campaign(str(scenario_file), 3, 50, out, workers=1, plots=True)
    assert second.ran_now == 1                           # only the missing run
    assert [r["run_seed"] for r in second.rows] == [50, 51, 52]
    assert second.rows[:2] == first.rows
    summary = json.loads((out / "summary.json").read_text())
    # these three variants (a 0-3 m/s platform, 10-20 m away) all land within the limits: measured
    # 0.005, 0.052, 0.055 m
    assert summary["runs"] == 3 and summary["successes"] == 3 and summary["success_rate"] == 1.0, summary
    assert [r["outcome"] for r in second.rows] == ["landed"] * 3, second.rows
    assert summary["unsafe_outcomes"] == 0
    assert (out / "error_histogram.png").stat().st_size > 1000
    assert (out / "success_vs_speed.png").exists() and (out / "success_vs_wind.png").exists()
    with pytest.raises(CampaignError):
        run_campaign(str(scenario_file), 3, 51, out, workers=1)     # another seed, same directory
    # a run replays from its seed: the same outcome and touchdown error
    from sitl.harness.campaign import replay
    rep = replay(str(scenario_file), 51)
    row = second.rows[1]
    assert rep["outcome"] == row["outcome"]
    assert (rep["touchdown"] or {}).get("horizontal_error_m") == row["horizontal_error_m"]


@pytest.mark.slow
def test_campaign_on_a_local_ray_instance(scenario_file: Path, tmp_path: Path) -> None:
    import ray  # noqa: F401 - in the dev and campaign extras: a missing Ray is a broken install, not a skip
    res = run_campaign(str(scenario_file), 2, 60, tmp_path / "ray", workers=2, ray_address="local",
                       plots=False)
    assert res.summary["engine"] == "ray" and res.summary["runs"] == 2
    local = run_campaign(str(scenario_file), 2, 60, tmp_path / "local", workers=1, plots=False)
    # the engine does not change a run: same seeds, same results
    key = ("run_seed", "outcome", "horizontal_error_m", "time_to_touchdown_s")
    assert [[r[k] for k in key] for r in res.rows] == [[r[k] for k in key] for r in local.rows]


def test_trim_tilt_and_the_attainable_success_rate() -> None:
    """The steady tilt needed to ride with the platform through the mean wind; runs whose trim alone
    exceeds the attitude limit are reported apart (they cannot meet it)."""
    import dataclasses
    from types import SimpleNamespace

    from sitl.harness.campaign import summarise, trim_tilt_deg
    from sitl.scenario import load_scenario
    from sitl.simulation import Simulation

    sc = load_scenario("sim_a_straight")
    still = dataclasses.replace(sc, platform=dataclasses.replace(sc.platform, path="stationary"),
                                disturbance=dataclasses.replace(sc.disturbance, wind_m_s=(10.0, 0.0, 0.0)))
    run = SimpleNamespace(sim=Simulation(still, seed=0), end_t_s=5.0)
    # sin(theta) / cos^2(theta) = c v^2 / (m g): the body-axis drag turns with the tilt (11.7 deg, not the
    # 12.0 deg of tan(theta) = c v^2 / (m g))
    th = math.radians(trim_tilt_deg(still, run))
    assert math.sin(th) / math.cos(th) ** 2 == pytest.approx(0.02 * 100.0 / (0.96 * 9.80665), rel=1e-9)
    expect = 11.749
    assert trim_tilt_deg(still, run) == pytest.approx(expect, abs=1e-3)
    no_wind = dataclasses.replace(still.disturbance, wind_m_s=(0.0, 0.0, 0.0))
    calm = dataclasses.replace(still, disturbance=no_wind)
    calm_run = SimpleNamespace(sim=Simulation(calm, seed=0), end_t_s=5.0)
    assert trim_tilt_deg(calm, calm_run) == pytest.approx(0.0)
    rows = [{"run_seed": i, "success": i < 8, "outcome": "landed", "trim_tilt_deg": 9.0 if i >= 9 else 1.0,
             "cause": None if i < 8 else "landed_outside:attitude"} for i in range(10)]
    s = summarise(rows, {"attitude_limit_deg": 6.0})
    assert s["success_rate"] == 0.8
    assert s["attainable_runs"] == 9 and s["attainable_success_rate"] == pytest.approx(8 / 9, abs=1e-4)


# campaign_ab seeds 0-19: measured 20 of 20 within the limits (the 1000-run campaigns' failures are runs
# 789, 1090, 1641, 1943): the guard leaves one failure of room, none for an unsafe outcome
FIXED_SEEDS = (0, 20)
FIXED_MIN_SUCCESS = 19


@pytest.mark.slow
def test_campaign_ab_lands_on_a_fixed_seed_set(tmp_path: Path) -> None:
    first, runs = FIXED_SEEDS
    res = run_campaign("campaign_ab", runs, first, tmp_path / "ab", workers=2, plots=False)
    s = res.summary
    assert [r["run_seed"] for r in res.rows] == list(range(first, first + runs))
    assert s["successes"] >= FIXED_MIN_SUCCESS, s["failures_by_cause"]
    assert s["unsafe_outcomes"] == 0 and s["runs_with_refused_setpoints"] == 0, s
