"""Campaign rows carry ``feasible`` and the summary scores both groups (issue 16 item 3); the shipped
``campaign_road`` family (item 4) validates, draws what it says and flies."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from companion.common.configio import ConfigError, load_toml
from sitl.harness.campaign import (
    feasibility_groups,
    initial_feasibility,
    load_base,
    run_campaign,
    run_one,
    summarise,
    variant,
    variant_data,
)
from sitl.harness.companion_config import load_guidance_file
from sitl.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
ROAD = str(ROOT / "config" / "scenarios" / "campaign_road.toml")
ENVELOPE = str(ROOT / "config" / "scenarios" / "campaign_envelope.toml")
ROAD_CONFIG = ROOT / "config" / "companion_road.toml"


def test_the_groups_score_landings_and_safe_aborts() -> None:
    rows = [
        {"run_seed": 0, "feasible": True, "success": True, "outcome": "landed"},
        {"run_seed": 1, "feasible": True, "success": False, "outcome": "aborted", "abort_reason": "x"},
        {"run_seed": 2, "feasible": True, "success": False, "outcome": "crashed"},
        {"run_seed": 3, "feasible": False, "success": False, "outcome": "aborted",
         "abort_reason": "platform_unreachable"},
        {"run_seed": 4, "feasible": False, "success": False, "outcome": "aborted",
         "abort_reason": "planner_failed"},
        {"run_seed": 5, "feasible": False, "success": False, "outcome": "crashed"},
        {"run_seed": 6, "success": True, "outcome": "landed"},              # a row from before the flag
    ]
    g = feasibility_groups(rows)
    assert g["feasible"]["runs"] == 3 and g["feasible"]["count"] == 1 and g["feasible"]["rate"] == 0.3333
    assert g["feasible"]["unsafe_outcomes"] == 1
    assert g["feasible"]["outcomes"] == {"aborted": 1, "crashed": 1, "landed": 1}
    assert g["infeasible"]["runs"] == 3 and g["infeasible"]["count"] == 2          # aborted, not crashed
    assert g["infeasible"]["abort_reasons"] == {"planner_failed": 1, "platform_unreachable": 1}
    assert g["infeasible"]["unsafe_outcomes"] == 1
    lo, hi = g["infeasible"]["ci95"]
    assert lo < 2 / 3 < hi
    assert g["feasibility_unknown_runs"] == 1 and not g["goals_met"]
    assert summarise(rows, {})["infeasible"] == g["infeasible"]
    # every group doing what it should: goals met although not every run "succeeded"
    assert feasibility_groups([rows[0], rows[3], rows[4]])["goals_met"]


def test_feasible_is_the_rendezvous_test_on_the_runs_start() -> None:
    # campaign_envelope with the reference vehicle: run 4 drives at 13.4 m/s, run 5 at 3.2 m/s
    fast, slow = variant(ENVELOPE, 4), variant(ENVELOPE, 5)
    assert fast.platform.speed_m_s > 12.0 > slow.platform.speed_m_s
    assert not initial_feasibility(fast).exists and initial_feasibility(slow).exists
    # the scenario's vehicle decides, not the companion's: the road vehicle catches 13.4 m/s
    import dataclasses
    quick = dataclasses.replace(fast, vehicle=dataclasses.replace(fast.vehicle, max_speed_m_s=35.0))
    assert initial_feasibility(quick).exists


def test_campaign_road_validates_and_draws_what_it_says() -> None:
    sc = load_scenario(ROAD)
    v = sc.vehicle
    assert (v.drag_coefficient_n_s2_m2[:2], v.max_tilt_deg, v.max_speed_m_s) == ((0.005, 0.005), 40.0, 35.0)
    assert (sc.limits.attitude_deg, sc.limits.horizontal_error_m, sc.limits.horizontal_speed_m_s) == \
        (40.0, 0.3, 0.5)
    assert sc.disturbance.moments == "paper_eq19" and sc.sensors.noise and not sc.mission.vision
    bearings = []
    for seed in range(60):
        r = variant(ROAD, seed)
        p, q = r.platform, r.vehicle
        assert r.platform.path == "straight" and 5.0 <= p.speed_m_s <= 30.0
        dx = q.initial_position_m[0] - p.initial_position_m[0]
        dy = q.initial_position_m[1] - p.initial_position_m[1]
        assert 10.0 - 1e-9 <= math.hypot(dx, dy) <= 60.0 + 1e-9 and 5.0 <= q.initial_position_m[2] <= 20.0
        hd = math.radians(p.heading_deg)
        along = dx * math.cos(hd) + dy * math.sin(hd)
        bearings.append(along / math.hypot(dx, dy))
        # along the road at 0-1.1x the platform's speed
        vx, vy, vz = q.initial_velocity_m_s
        ratio = (vx * math.cos(hd) + vy * math.sin(hd)) / p.speed_m_s
        assert -1e-9 <= ratio <= 1.1 + 1e-9 and abs(-vx * math.sin(hd) + vy * math.cos(hd)) < 1e-9 and vz == 0
        w = r.disturbance.wind_m_s
        assert math.hypot(w[0], w[1]) <= 5.0 + 1e-9 and 0.0 <= r.disturbance.gust_m_s <= 1.5
    assert min(bearings) < -0.5 and max(bearings) > 0.5              # behind and ahead (and alongside)


def test_the_ratio_draw_leaves_the_other_draws_alone(tmp_path: Path) -> None:
    base, sc = load_base(ROAD)
    no_ratio = json.loads(json.dumps(base))
    del no_ratio["campaign"]["start_speed_ratio"]
    sc2 = scenario_from_dict(no_ratio, "x")
    a, b = variant_data(base, 11, sc), variant_data(no_ratio, 11, sc2)
    assert a["platform"] == b["platform"] and a["disturbance"] == b["disturbance"]
    assert a["vehicle"]["initial_position_m"] == b["vehicle"]["initial_position_m"]
    assert a["vehicle"]["initial_velocity_m_s"] != b["vehicle"]["initial_velocity_m_s"]
    both = json.loads(json.dumps(base))
    both["campaign"]["start_speed_m_s"] = [0.0, 3.0]
    with pytest.raises(ConfigError) as ei:
        scenario_from_dict(both, "both.toml")
    assert ei.value.key == "campaign.start_speed_ratio" and "start_speed_m_s" in ei.value.expected


def test_the_road_config_matches_the_road_scenarios_vehicle() -> None:
    g = load_guidance_file(ROAD_CONFIG).guidance
    v = load_scenario(ROAD).vehicle
    gv = g.vehicle
    assert (gv.drag_coefficient_n_s2_m2, gv.max_tilt_deg, gv.max_speed_m_s, gv.mass_kg) == \
        (v.drag_coefficient_n_s2_m2, v.max_tilt_deg, v.max_speed_m_s, v.mass_kg)
    road = load_toml(ROAD)
    assert g.touchdown_attitude_deg == road["limits"]["attitude_deg"]


@pytest.mark.slow
def test_a_campaign_road_run_flies_and_a_small_campaign_splits_by_feasible(tmp_path: Path) -> None:
    """A campaign_road run with the road config flies to a safe or scored end and carries ``feasible``; a
    two-run envelope campaign (one platform faster than the vehicle) fills both groups and the plots."""
    row = run_one(ROAD, 3, config=load_guidance_file(ROAD_CONFIG).guidance)
    assert row["feasible"] is True and row["feasibility_bound_s"] > 0.0 and row["outcome"] != "error", row
    res = run_campaign(ENVELOPE, 2, 4, tmp_path / "env", workers=1)          # runs 4 (13.4 m/s) and 5
    by_seed = {r["run_seed"]: r for r in res.rows}
    assert by_seed[4]["feasible"] is False and by_seed[5]["feasible"] is True
    assert by_seed[4]["outcome"] == "aborted" and by_seed[4]["abort_reason"] == "platform_unreachable"
    s = json.loads((tmp_path / "env" / "summary.json").read_text())
    assert s["infeasible"]["runs"] == 1 and s["infeasible"]["count"] == 1 and s["feasible"]["runs"] == 1
    assert s["goals_met"] == (by_seed[5]["success"] is True)
    assert (tmp_path / "env" / "success_vs_speed.png").stat().st_size > 1000
