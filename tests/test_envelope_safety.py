"""Beyond the vehicle's capability the landing must end safely (issue 6, the envelope campaign).

``sitl campaign campaign_envelope`` (platform to 15 m/s, wind to 10 m/s) crashed 10 runs in 300, all
figure eights at 6.6-9.9 m/s whose turns (v^2 / 4.2 m: 10-23 m/s^2) the vehicle (a_max 5 m/s^2) cannot
follow: the touchdown gate held 1.3 m above the roof, the vehicle tilted at its 35 deg limit metres
beside it, and when the platform got 30 m away (LANDING -> SEARCHING) the guidance flew the old landing
plan past its end, its extrapolation metres below the roof, into the ground. Here some of those runs
(by campaign seed, lockstep) must end safely: landed within the limits, or aborted with a climb (the
system says the platform is out of reach); never a crash, never on the ground, no refused or
non-finite setpoint.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from companion.common.configio import load_toml
from companion.mission.safe_climb import SafeClimb
from companion.runloop import FlightEnd
from sitl.dynamics.contact import GEAR_HEIGHT_M
from sitl.harness.campaign import variant
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import scenario_from_dict

SCENARIOS = Path(__file__).resolve().parent.parent / "config" / "scenarios"
ENVELOPE = str(SCENARIOS / "campaign_envelope.toml")
SIM_A = SCENARIOS / "sim_a_straight.toml"


def _fly(seed: int) -> tuple[dict[str, Any], Any]:
    sc = variant(ENVELOPE, seed)
    run = LockstepLanding(sc, seed=seed).run()
    return build_report(run), run


def _assert_safe(rep: dict[str, Any], run: Any) -> None:
    assert run.end not in (FlightEnd.CRASHED, FlightEnd.LANDED_OFF_ROOF), (run.end, rep["modes"])
    assert rep["outcome"] in ("landed", "aborted"), (rep["outcome"], rep["modes"])
    if rep["outcome"] == "landed":
        assert rep["success"], rep["touchdown"]
    events = [e for _, e in run.guidance.log.events]
    assert not [e for e in events if e.startswith("setpoint refused")]
    for sp in run.guidance.log.setpoints:
        assert all(math.isfinite(x) for x in (*sp.position_m, *sp.velocity_m_s, *sp.acceleration_m_s2))
    assert not [e for e in run.contact_events if e.kind != "roof"], run.contact_events


def _assert_aborted_with_a_climb(rep: dict[str, Any], run: Any, reasons: tuple[str, ...]) -> None:
    assert rep["outcome"] == "aborted"
    assert rep["modes"][-1]["reason"] in reasons, rep["modes"]
    tr = run.trace
    i = next(k for k, r in enumerate(tr) if r.mode == "ABORT")
    z0 = tr[i].vehicle_position_m[2]
    assert tr[-1].vehicle_position_m[2] > z0 + 3.0                              # it climbed
    # from the abort on: never lower than a little under where it started (a descent is stopped at once:
    # within its braking distance at the climb's acceleration), well above the roof
    sink = max(0.0, -tr[i].vehicle_velocity_m_s[2])
    stop_m = sink * sink / (2.0 * run.guidance.config.safe_climb.climb_accel_m_s2)
    assert min(r.vehicle_position_m[2] for r in tr[i:]) > z0 - 0.25 - max(0.25, stop_m)
    assert min(r.vehicle_position_m[2] - r.platform_position_m[2] for r in tr[i:]) > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [133, 250])
def test_figure_eight_the_vehicle_cannot_follow_aborts_with_a_climb(seed: int) -> None:
    """Figure eights at 6.6-6.8 m/s in 8-9 m/s wind: the hold cannot keep station; the gate says the
    platform is out of reach and the mission aborts with a climb (both crashed into the ground)."""
    rep, run = _fly(seed)
    _assert_safe(rep, run)
    _assert_aborted_with_a_climb(rep, run, ("platform_unreachable",))
    assert any("platform out of reach" in e for _, e in run.guidance.log.events)


@pytest.mark.slow
def test_platform_out_of_reach_in_searching_aborts_with_a_smooth_climb() -> None:
    """A figure eight at 9.9 m/s in 9.9 m/s wind (seed 14): the planner finds no rendezvous and the mission
    aborts (since the vehicle's speed is the autopilot's 12 m/s, not 15, from LANDING, descending at 2 m/s,
    5.8 s in). The abort brakes and climbs on a reference the vehicle can fly (the old fixed hold point
    saturated the tilt: +12 m overshoot, then a fall at 10 m/s)."""
    rep, run = _fly(14)
    _assert_safe(rep, run)
    _assert_aborted_with_a_climb(rep, run, ("planner_failed", "platform_unreachable"))
    tr = run.trace
    i = next(k for k, r in enumerate(tr) if r.mode == "ABORT")
    z_hold = tr[i].vehicle_position_m[2] + run.guidance.config.abort_climb_m
    assert max(r.vehicle_position_m[2] for r in tr[i:]) < z_hold + 1.0           # no overshoot
    # no fall: never sinking faster than when the abort began (here at 2 m/s from the landing's descent)
    assert min(r.vehicle_velocity_m_s[2] for r in tr[i:]) > min(-1.5, tr[i].vehicle_velocity_m_s[2] - 0.1)


@pytest.mark.slow
def test_platform_braking_hard_under_the_vehicle_aborts_with_an_immediate_climb() -> None:
    """Sim A, the platform brakes at 8 m/s^2 (beyond a_max) 1.35 s before touchdown: the vehicle overshoots
    the roof low over it (missed approach) and the abort stops the descent at once and climbs."""
    d = load_toml(SIM_A)
    d["mission"]["vision"] = False
    calm = LockstepLanding(scenario_from_dict(d, "no-brake"), seed=1).run()    # when it touches down
    t_touchdown_s = build_report(calm)["time_to_touchdown_s"]
    d["faults"] = {"platform_brake_at_s": t_touchdown_s - 1.3, "platform_brake_m_s2": 8.0}
    run = LockstepLanding(scenario_from_dict(d, "hard-brake"), seed=1).run()
    rep = build_report(run)
    _assert_safe(rep, run)
    assert rep["outcome"] == "aborted" and rep["modes"][-1]["reason"] == "missed_approach"
    tr = run.trace
    i = next(k for k, r in enumerate(tr) if r.mode == "ABORT")
    h0 = tr[i].vehicle_position_m[2] - tr[i].platform_position_m[2]
    heights = [r.vehicle_position_m[2] - r.platform_position_m[2] for r in tr[i:]]
    assert min(heights) > h0 - 0.25                                           # the descent stops at once
    assert min(heights) - GEAR_HEIGHT_M > 0.1                                 # gear 10 cm clear of the roof
    assert heights[-1] > h0 + 3.0                                             # and it climbs


def test_safe_climb_brakes_and_climbs_within_its_limits() -> None:
    sc = SafeClimb(0.0, (0.0, 0.0, 5.0), (12.0, -3.0, -2.0), 10.0, acceleration_m_s2=(4.0, 0.0, -1.0))
    cfg = sc.config
    prev = sc.sample(0.0)
    t, dt = 0.0, 0.01
    while t < 15.0:
        t += dt
        p, v, a = sc.sample(t)
        # one consistent trajectory: the position moves with the velocity, the velocity with the accel
        for i in range(3):
            assert p[i] - prev[0][i] == pytest.approx(0.5 * (v[i] + prev[1][i]) * dt, abs=1e-3)
            assert v[i] - prev[1][i] == pytest.approx(0.5 * (a[i] + prev[2][i]) * dt, abs=1e-3)
            jerk = cfg.climb_jerk_m_s3 if i == 2 else cfg.jerk_m_s3
            assert abs(a[i] - prev[2][i]) <= jerk * dt + 1e-9
        assert math.hypot(a[0], a[1]) <= max(cfg.brake_accel_m_s2, 4.0) + 1e-9
        assert abs(v[2]) <= cfg.climb_speed_m_s + 0.1 and p[2] < 10.3    # (it starts at -2 m/s, sinking)
        prev = (p, v, a)
    p, v, a = prev
    assert p[2] == pytest.approx(10.0, abs=0.05)
    assert math.hypot(v[0], v[1]) < 0.05 and abs(v[2]) < 0.05
    # it stopped within the braking distance of 12.4 m/s at 3 m/s^2 (plus the ramps)
    assert 20.0 < math.hypot(p[0], p[1]) < 40.0


def test_a_platform_never_in_reach_ends_the_search_with_a_climb() -> None:
    """A figure eight at 13.1 m/s (seed 201), faster than the vehicle's 12 m/s: the mission says at once
    that no rendezvous exists and aborts with a climb (it used to chase until the run's 90 s ran out,
    then for max_search_s, 45 s)."""
    rep, run = _fly(201)
    _assert_safe(rep, run)
    _assert_aborted_with_a_climb(rep, run, ("platform_unreachable",))
    assert [m["mode"] for m in rep["modes"]] == ["beginning", "searching", "abort"]
    t_search = rep["modes"][1]["t_s"]
    assert rep["modes"][2]["t_s"] - t_search < 1.5
    assert any("no rendezvous within the vehicle's limits" in e for _, e in run.guidance.log.events)
