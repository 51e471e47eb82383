"""The vehicle described once (issue 16 item 1, companion side): companion.toml's [vehicle] and [limits]
attitude_deg, and every guidance threshold derived from them in one place (companion.guidance.vehicle_spec).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from companion.appconfig import load_app_config
from companion.cli import main as companion_main
from companion.common.configio import ConfigError, load_toml
from companion.guidance import GuidanceConfig
from companion.guidance.feasibility import rendezvous_exists
from companion.guidance.vehicle_spec import (
    TILT_MARGINS_DEG,
    TILT_RATIOS,
    VehicleSpec,
    VehicleSpecError,
    derive,
)
from sitl.harness.campaign import initial_feasibility, variant
from sitl.harness.companion_config import load_guidance_file
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import SCHEMA as SCENARIO_SCHEMA
from sitl.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "config" / "companion.toml"
ROAD = ROOT / "config" / "companion_road.toml"
ROAD_VEHICLE = VehicleSpec(drag_coefficient_n_s2_m2=(0.005, 0.005, 0.01), max_tilt_deg=40.0,
                           max_speed_m_s=35.0)


def test_the_companion_vehicle_defaults_are_the_sitl_reference_vehicle() -> None:
    sv = SCENARIO_SCHEMA["vehicle"]
    v = VehicleSpec()
    assert v.mass_kg == sv["mass_kg"].default
    assert v.drag_coefficient_n_s2_m2 == tuple(sv["drag_coefficient_n_s2_m2"].default)
    assert v.max_tilt_deg == sv["max_tilt_deg"].default
    assert v.max_speed_m_s == sv["max_speed_m_s"].default == 12.0     # MPC_XY_VEL_MAX, not the old 15


def test_the_shipped_config_derives_todays_thresholds_and_the_12_m_s_speed() -> None:
    g = load_app_config(SHIPPED).guidance
    assert g == GuidanceConfig()
    # the one speed, in the guidance and in the planner
    assert g.max_vehicle_speed_m_s == g.mpc.max_speed_m_s == 12.0
    assert g.vehicle_ballistic_coefficient_kg_m2 == 29.4            # rho m / (2 c) = 1.225 * 0.96 / 0.04
    assert g.max_setpoint_speed_m_s == 20.0 and g.max_setpoint_accel_m_s2 == pytest.approx(8.0, abs=1e-3)
    assert g.strain_tilt_deg == 30.0
    # today's touchdown tilts for the 6 deg limit, exactly
    tg, fl = g.touchdown_gate, g.touchdown_flare
    assert (tg.max_tilt_deg, tg.flared_max_tilt_deg, tg.timeout_max_tilt_deg, tg.hold_in_wind_deg) == \
        (4.5, 9.0, 12.0, 9.0)
    assert fl.max_tilt_deg == 3.5 and g.mission.missed_approach_tilt_deg == 20.0


def test_the_tilts_follow_the_attitude_limit_capped_at_the_vehicle_tilt() -> None:
    d = derive(VehicleSpec(), 12.0, 5.0 / 3.0, 1.165, 6.0 / 7.0)
    assert dict(d.tilts_deg) == {k: min(max(12.0 * n / m, 12.0 - TILT_MARGINS_DEG.get(k, 99.0)), 35.0)
                                 for k, (n, m) in TILT_RATIOS.items()}
    assert d.tilt_deg("touchdown_flare.max_tilt_deg") == 9.5             # 2.5 below the limit, not 7/12 (7)
    assert d.tilt_deg("touchdown_gate.max_tilt_deg") == 9.0
    assert d.tilt_deg("mission.missed_approach_tilt_deg") == 35.0          # 40, capped at the 35 deg vehicle
    road = dict(derive(ROAD_VEHICLE, 40.0, 5.0 / 3.0, 1.165, 6.0 / 7.0).tilts_deg)
    assert road["touchdown_gate.max_tilt_deg"] == 30.0
    assert road["touchdown_gate.flared_max_tilt_deg"] == road["touchdown_gate.timeout_max_tilt_deg"] == 40.0
    assert road["touchdown_flare.max_tilt_deg"] == 37.5
    # the capped values still satisfy the gate's own order (max <= flared, timeout)
    g = GuidanceConfig(vehicle=dataclasses.replace(ROAD_VEHICLE, max_tilt_deg=20.0),
                       touchdown_attitude_deg=40.0)
    assert g.touchdown_gate.max_tilt_deg == g.touchdown_gate.flared_max_tilt_deg == 20.0
    with pytest.raises(VehicleSpecError, match="touchdown attitude limit"):
        GuidanceConfig(touchdown_attitude_deg=1.0)


def test_derived_values_cannot_be_set_apart_from_the_vehicle() -> None:
    g = GuidanceConfig()
    # a sub-config's copy is overwritten from the vehicle: no second knob
    h = dataclasses.replace(g, mpc=dataclasses.replace(g.mpc, max_speed_m_s=20.0),
                            touchdown_gate=dataclasses.replace(g.touchdown_gate, max_tilt_deg=1.0))
    assert h.mpc.max_speed_m_s == 12.0 and h.touchdown_gate.max_tilt_deg == 4.5
    with pytest.raises(TypeError):
        GuidanceConfig(max_vehicle_speed_m_s=15.0)  # type: ignore[call-arg]
    fast = dataclasses.replace(g, vehicle=ROAD_VEHICLE)
    assert fast.max_vehicle_speed_m_s == fast.mpc.max_speed_m_s == 35.0
    assert fast.vehicle_ballistic_coefficient_kg_m2 == pytest.approx(117.6)
    assert fast.strain_tilt_deg == pytest.approx(40.0 * 6.0 / 7.0)


def test_the_drag_caps_the_top_speed() -> None:
    # the reference vehicle: 20.1 m/s at 35 deg (docs/sitl.md), so the autopilot's 12 m/s is the limit
    assert VehicleSpec().max_level_speed_m_s == pytest.approx(20.06, abs=0.01)
    assert VehicleSpec().top_speed_m_s == 12.0
    draggy = VehicleSpec(drag_coefficient_n_s2_m2=(0.2, 0.2, 0.4))
    assert draggy.top_speed_m_s == pytest.approx(6.34, abs=0.01)
    assert GuidanceConfig(vehicle=draggy).mpc.max_speed_m_s == draggy.top_speed_m_s


def test_the_speed_reserve_lowers_the_plans_top_speed() -> None:
    """c v^2 / m + reserve = g tan(tilt): a 3.5 m/s^2 reserve leaves the low-drag vehicle 30.1 m/s of its 35;
    the planner, the guidance and the rendezvous test all take the lowered speed."""
    assert ROAD_VEHICLE.top_speed_with_reserve_m_s(0.0) == ROAD_VEHICLE.top_speed_m_s == 35.0
    v = ROAD_VEHICLE.top_speed_with_reserve_m_s(3.5)
    g_tan = 9.80665 * math.tan(math.radians(40.0))
    assert v == pytest.approx(math.sqrt(0.96 * (g_tan - 3.5) / 0.005), rel=1e-3)
    assert v == pytest.approx(30.13, abs=0.01)
    assert ROAD_VEHICLE.top_speed_with_reserve_m_s(0.5) == 35.0          # the autopilot's limit still caps
    g = GuidanceConfig(vehicle=ROAD_VEHICLE, speed_reserve_accel_m_s2=3.5)
    assert g.mpc.max_speed_m_s == g.max_vehicle_speed_m_s == pytest.approx(30.13, abs=0.01)
    # a platform at 30.5 m/s is beyond the plans' speed though below the autopilot's
    f = rendezvous_exists([-20.0, 0.0, 10.0], [0.0, 0.0, 0.0], [30.5, 0.0, 0.0], ROAD_VEHICLE, g.mpc,
                          speed_reserve_accel_m_s2=3.5)
    assert not f.exists and "30.1 m/s" in f.why
    assert rendezvous_exists([-20.0, 0.0, 10.0], [0.0, 0.0, 0.0], [30.5, 0.0, 0.0], ROAD_VEHICLE,
                             g.mpc).exists
    with pytest.raises(VehicleSpecError, match="speed_reserve_accel_m_s2"):
        GuidanceConfig(vehicle=ROAD_VEHICLE, speed_reserve_accel_m_s2=8.3)


@pytest.mark.parametrize("kw, match", [
    ({"mass_kg": 0.0}, "mass_kg"), ({"max_tilt_deg": 70.0}, "max_tilt_deg"),
    ({"max_speed_m_s": 0.5}, "max_speed_m_s"), ({"drag_coefficient_n_s2_m2": (0.0, 0.0, 0.1)}, "x \\+ y > 0"),
    ({"drag_coefficient_n_s2_m2": (0.1, math.nan, 0.1)}, "drag_coefficient"),
])
def test_a_bad_vehicle_spec_is_refused(kw: dict, match: str) -> None:
    with pytest.raises(VehicleSpecError, match=match):
        VehicleSpec(**kw)


def _load(tmp_path: Path, text: str):  # noqa: ANN202
    p = tmp_path / "c.toml"
    p.write_text(text)
    return load_app_config(p)


def test_the_vehicle_table_maps_onto_the_guidance(tmp_path: Path) -> None:
    g = _load(tmp_path, "[vehicle]\nmass_kg = 1.5\ndrag_coefficient_n_s2_m2 = [0.01, 0.03, 0.05]\n"
                        "max_tilt_deg = 30.0\nmax_speed_m_s = 10.0\n[limits]\nattitude_deg = 8.0\n").guidance
    assert g.vehicle == VehicleSpec(1.5, (0.01, 0.03, 0.05), 30.0, 10.0)
    assert g.mpc.max_speed_m_s == 10.0 and g.max_setpoint_speed_m_s == pytest.approx(50.0 / 3.0)
    assert g.vehicle_ballistic_coefficient_kg_m2 == pytest.approx(1.225 * 1.5 / 0.04)
    assert g.touchdown_gate.max_tilt_deg == 6.0
    assert g.touchdown_flare.max_tilt_deg == 5.5                         # 8 - 2.5 (7/12 of 8: 4.67)


@pytest.mark.parametrize("text, key, expected", [
    ("[vehicle]\nmax_speed_m_s = 50.0\n", "vehicle.max_speed_m_s", "a number in [1, 40] m/s"),
    ("[vehicle]\nmax_tilt_deg = \"steep\"\n", "vehicle.max_tilt_deg", "a number in [5, 60] deg"),
    ("[vehicle]\nmass_kg = 0.0\n", "vehicle.mass_kg", "a number in [0.05, 50] kg"),
    ("[vehicle]\ndrag_coefficient_n_s2_m2 = [0.02, 0.02]\n", "vehicle.drag_coefficient_n_s2_m2",
     "an array of 3 numbers in [0, 5] N s^2/m^2"),
    ("[vehicle]\ndrag_coefficient_n_s2_m2 = [0.0, 0.0, 0.04]\n", "vehicle.drag_coefficient_n_s2_m2",
     "x + y > 0"),
    ("[vehicle]\nthrust_to_weight = 2.0\n", "vehicle.thrust_to_weight", "a known key"),
    ("[limits]\nattitude_deg = 1.0\n", "limits.attitude_deg", "a number in [2, 90] deg"),
    ("[guidance]\nmax_setpoint_speed_factor = 0.5\n", "guidance.max_setpoint_speed_factor", "in [1, 5]"),
    ("[guidance]\nspeed_reserve_accel_m_s2 = 7.0\n", "guidance.speed_reserve_accel_m_s2",
     "a number < 6.867 m/s^2 (g tan of vehicle.max_tilt_deg, 35 deg"),
    # the keys that became derived say where they come from now
    ("[guidance]\nmax_setpoint_speed_m_s = 20.0\n", "guidance.max_setpoint_speed_m_s",
     "derived from vehicle.max_speed_m_s"),
    ("[guidance]\nvehicle_ballistic_coefficient_kg_m2 = 29.4\n",
     "guidance.vehicle_ballistic_coefficient_kg_m2",
     "derived from vehicle.mass_kg and vehicle.drag_coefficient_n_s2_m2"),
    ("[mpc]\nmax_speed_m_s = 15.0\n", "mpc.max_speed_m_s", "derived from vehicle.max_speed_m_s"),
    ("[touchdown_gate]\nmax_tilt_deg = 4.5\n", "touchdown_gate.max_tilt_deg",
     "derived from limits.attitude_deg"),
    ("[touchdown_gate]\nhold_in_wind_deg = 4.0\n", "touchdown_gate.hold_in_wind_deg",
     "derived from limits.attitude_deg"),
])
def test_bad_vehicle_and_derived_keys_name_the_key(tmp_path: Path, text: str, key: str,
                                                    expected: str) -> None:
    with pytest.raises(ConfigError) as ei:
        _load(tmp_path, text)
    assert ei.value.key == key and expected in ei.value.expected, str(ei.value)
    assert str(ei.value).startswith(f"{tmp_path / 'c.toml'}: key '{key}': expected ")


def test_the_road_config_is_the_shipped_one_with_the_road_vehicle_and_limits() -> None:
    """Besides [vehicle] and [limits], the setpoint rate, the speed reserve, the planner's acceleration
    limit, its ladder for the speed, velocity setpoints and the planner's time weight, terminal
    acceleration and track-frame candidates as the road was measured with (config/companion_road.toml
    says why at each)."""
    shipped, road = load_toml(SHIPPED), load_toml(ROAD)
    speed = {("guidance", "setpoint_rate_hz"): 100.0, ("guidance", "speed_reserve_accel_m_s2"): 3.0,
             ("mpc", "a_max_m_s2"): 3.0, ("mpc", "far_h_max_s"): 3.0,
             ("mpc", "w_a_1_s2"): 0.1, ("mpc", "terminal_acceleration_free"): True,
             ("mpc", "track_frame_candidates"): "fallback", ("budget", "velocity_setpoints"): "always"}

    def rest(cfg: dict[str, Any]) -> dict[str, Any]:
        return {k: {kk: vv for kk, vv in v.items() if (k, kk) not in speed} if isinstance(v, dict) else v
                for k, v in cfg.items() if k not in ("vehicle", "limits")}
    assert rest(road) == rest(shipped)
    assert all(road[t][k] == v for (t, k), v in speed.items())
    assert all(k not in shipped[t] for t, k in speed)          # the shipped config keeps the defaults
    assert road["vehicle"] == {"mass_kg": 0.96, "drag_coefficient_n_s2_m2": [0.005, 0.005, 0.01],
                               "max_tilt_deg": 40.0, "max_speed_m_s": 35.0}
    assert road["limits"] == {"horizontal_error_m": 0.3, "horizontal_speed_m_s": 0.5, "attitude_deg": 40.0,
                              "vertical_speed_m_s": 1.0}
    cfg = load_app_config(ROAD)
    assert cfg.guidance.vehicle == ROAD_VEHICLE
    assert cfg.guidance.mpc.max_speed_m_s == pytest.approx(31.68, abs=0.01)    # the 3 m/s^2 reserve
    assert cfg.guidance.setpoint_rate_hz == 100.0 and cfg.guidance.mpc.a_max_m_s2 == 3.0
    assert cfg.guidance.mpc.t_go_far_max_s == 60.0 and cfg.guidance.mpc.rendezvous_limit_s == 40.0
    assert cfg.guidance.touchdown_attitude_deg == cfg.limits.attitude_deg == 40.0
    # ... the same vehicle the road scenarios fly
    road_30 = load_toml(ROOT / "config" / "scenarios" / "road_30.toml")["vehicle"]
    assert all(road_30[k] == road["vehicle"][k] for k in road["vehicle"])


def test_config_check_prints_the_derived_values(capsys: pytest.CaptureFixture[str]) -> None:
    assert companion_main(["config", "check", str(ROAD)]) == 0
    out = capsys.readouterr().out
    assert "derived: vehicle: 0.96 kg, drag [0.005, 0.005, 0.01]" in out
    assert "plan speed (mpc.max_speed_m_s) 31.68 m/s" in out and "ballistic coefficient 117.6 kg/m^2" in out
    assert "touchdown attitude limit 40 deg -> touchdown_gate.max_tilt_deg 30," in out
    assert "touchdown_flare.max_tilt_deg 37.5" in out


def test_the_documented_road_commands(tmp_path: Path) -> None:
    """docs/guidance.md: `companion config check config/companion_road.toml` and `sitl fly road_30 --config
    config/companion_road.toml` (the report judges road_30's own [limits]: 40 deg, 0.3 m, 0.5 m/s)."""
    def run(cmd: str) -> subprocess.CompletedProcess[str]:
        argv = shlex.split(cmd)
        return subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True,
                              timeout=600)
    out = run("companion config check config/companion_road.toml")
    assert out.returncode == 0 and "derived: touchdown attitude limit 40 deg" in out.stdout, out.stderr
    report = tmp_path / "road_30.json"
    out = run(f"sitl fly road_30 --config config/companion_road.toml --report {report}")
    assert out.returncode in (0, 3), out.stderr[-2000:]
    rep = json.loads(report.read_text())
    assert rep["scenario"] == "road_30"
    assert rep["limits_checked"]["attitude_deg"] == 40.0, rep["limits_checked"]
    assert rep["outcome"] in ("landed", "aborted") and (out.returncode == 0) == rep["success"]


def test_the_14_m_s_road_config_is_the_shipped_one_with_its_speed_and_limits() -> None:
    shipped, road = load_toml(SHIPPED), load_toml(ROOT / "config" / "companion_road_14.toml")
    # the planner as the road was measured with (the file says why)
    assert road["mpc"] == shipped["mpc"] | {"w_a_1_s2": 0.1, "terminal_acceleration_free": True,
                                         "track_frame_candidates": "fallback"}
    assert {k: v for k, v in road.items() if k not in ("vehicle", "limits", "mpc")} == \
        {k: v for k, v in shipped.items() if k not in ("vehicle", "limits", "mpc")}
    assert road["vehicle"] == shipped["vehicle"] | {"max_speed_m_s": 20.0}
    assert road["limits"] == shipped["limits"] | {"horizontal_error_m": 0.3, "horizontal_speed_m_s": 0.5,
                                                  "attitude_deg": 30.0}


@pytest.mark.parametrize("seed", range(4))
def test_the_reference_vehicle_lands_on_a_14_m_s_road_in_under_twice_its_bound(tmp_path: Path,
                                                                          seed: int) -> None:
    """docs/results.md (issue 16): `sitl fly road_14 --config config/companion_road_14.toml`, the paper's
    vehicle on a 50 km/h road with its autopilot limited to 20 m/s, lands within road_14's limits (30 deg,
    0.3 m, 0.5 m/s) in under 2x its time-optimal bound (5.02 s) on seeds 0-3 (8.52-9.87 s, 1.70-1.97x),
    touching down pitched 20-28 deg: the flare caps the thrust tilt 2.5 deg below the 30 deg limit, not at
    7/12 of it (17.5 deg: the vehicle drifted 0.3 m off the roof centre or missed the approach on seeds 0 and
    3); 8, 10 and 12 m/s land on all 4 (docs/results.md)."""
    report = tmp_path / "road_14.json"
    out = subprocess.run([sys.executable, "-m", "sitl", "fly", "road_14", "--seed", str(seed), "--config",
                          "config/companion_road_14.toml", "--report", str(report)],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    rep = json.loads(report.read_text())
    assert out.returncode == 0, rep.get("touchdown")
    assert rep["outcome"] == "landed" and rep["success"], rep["touchdown"]
    assert rep["limits_checked"]["attitude_deg"] == 30.0
    assert rep["time_to_touchdown_s"] < 2.0 * rep["time_optimal_bound_s"], rep["time_to_touchdown_s"]


@pytest.mark.parametrize("scenario, seed", [(n, s) for n in ("road_20", "road_30") for s in range(4)])
def test_the_low_drag_vehicle_lands_on_a_fast_road(scenario: str, seed: int) -> None:
    """docs/results.md (issue 16): the low-drag profile, its autopilot's position loop at 1.5/s (the
    scenarios' [autopilot]), config/companion_road.toml (100 Hz stream, 3 m/s^2 plans to 31.7 m/s), on a 72
    and a 108 km/h road: within the limits (40 deg, 0.3 m, 0.5 m/s) in under 1.6x the time-optimal bound with
    the plans' top speed (road_30: 25 m behind at the platform's speed, 1.7 m/s to spare: 15.7 s; the
    report's a/j bound, 6.1 s, ignores the speed) on seeds 0-3 (at 3/s and 50 Hz: missed approaches, the
    gear into the roof's rear edge)."""
    cfg = load_guidance_file(ROAD).guidance
    sc = load_scenario(scenario)
    bound = initial_feasibility(sc, cfg)
    assert bound.exists, bound.why
    run = LockstepLanding(sc, seed=seed, config=cfg, vision=False).run()
    rep = build_report(run)
    assert rep["outcome"] == "landed" and rep["success"], (rep["outcome"], rep["touchdown"])
    assert rep["time_to_touchdown_s"] < 1.6 * bound.bound_s, (rep["time_to_touchdown_s"], bound.bound_s)


@pytest.mark.parametrize("seed", [241, 293])
def test_a_chase_near_the_top_speed_lands(seed: int) -> None:
    """campaign_road seeds 241 and 293 (tuning set): a 27-29 m/s platform 47-60 m off, the vehicle at
    11-14 m/s; the rendezvous bound is 37.2 / 31.8 s, but near the plans' 31.7 m/s the closing speed is
    2-4 m/s and the QP's 2-3 s steps need 44+ s: with the ladder at 40 s every plan failed (planner_failed
    or, as the bound rose past 40 s during the chase, platform_unreachable). The road config's ladder goes
    to 60 s, its first feasible rung is bisected back, and a solved plan overrules the bound: 52.9, 58.8 s."""
    cfg = load_guidance_file(ROAD).guidance
    sc = variant("campaign_road", seed)
    bound = initial_feasibility(sc, cfg)
    assert bound.exists and 30.0 < bound.bound_s < 40.0, bound
    rep = build_report(LockstepLanding(sc, seed=seed, config=cfg, vision=False).run())
    assert rep["outcome"] == "landed" and rep["success"], (rep["outcome"], rep["modes"][-1], rep["touchdown"])
    assert rep["time_to_touchdown_s"] < 2.0 * bound.bound_s
