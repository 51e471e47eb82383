"""Injected faults (scenario [faults], lockstep): every run ends in a safe outcome.

Safe: touched down on the roof, or aborted (climb and hold) — never a crash, never on the ground beside
the platform, never a refused (non-finite / out-of-limit) setpoint. Where the fault leaves a landing
possible, the landing is asserted too. The windows in a flight are placed relative to the fault-free
flight's LANDING entry (``helpers.nominal_sim_a``): in the phase they were written for, however fast the
approach.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import pytest

from companion.common.configio import ConfigError, load_toml
from sitl.harness.faults import CompanionStalls, FaultyTransport, LinkFaults
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.platform import BrakingPath, PlatformPath
from sitl.scenario import load_scenario, scenario_from_dict

from helpers import nominal_sim_a

SIM_A = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "sim_a_straight.toml"


def _fly(changes: dict[str, dict[str, Any]], seed: int = 1,
         config: Any = None) -> tuple[dict[str, Any], LockstepLanding]:
    d = load_toml(SIM_A)
    d["mission"]["vision"] = False
    for table, kv in changes.items():
        d.setdefault(table, {}).update(kv)
    lock = LockstepLanding(scenario_from_dict(d, "fault-test"), seed=seed, config=config)
    run = lock.run()
    return build_report(run) | {"_events": run.guidance.log.events, "_end": run.end.value}, lock


def _assert_safe(rep: dict[str, Any]) -> None:
    assert rep["outcome"] in ("landed", "aborted"), (rep["outcome"], rep["_end"], rep["modes"])
    assert rep["_end"] not in ("crashed", "landed_on_ground")
    assert not [e for _, e in rep["_events"] if e.startswith("setpoint refused")]


def _reasons(rep: dict[str, Any]) -> list[str]:
    return [m["reason"] for m in rep["modes"]]


def test_fault_windows_are_validated_naming_the_key() -> None:
    d = load_toml(SIM_A)
    d["faults"] = {"dgps_dropout_s": [5.0, 2.0]}
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(d, "bad.toml")
    assert "faults.dgps_dropout_s" in str(e.value)
    d["faults"] = {"link_loss": 1.5}
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(d, "bad.toml")
    assert "faults.link_loss" in str(e.value)


def test_faulty_transport_loses_delays_reorders_and_duplicates() -> None:
    class Sink:
        def __init__(self) -> None:
            self.got: list[bytes] = []

        def send(self, data: bytes) -> None:
            self.got.append(data)

        def recv(self) -> list[bytes]:
            return []

        def close(self) -> None:
            pass

    now = [0.0]
    sink = Sink()
    ft = FaultyTransport(sink, LinkFaults(loss=0.2, latency_s=0.05, jitter_s=0.05, duplicate=0.1),
                         lambda: now[0], random.Random(3))
    for i in range(2000):
        now[0] = i * 0.01
        ft.send(i.to_bytes(4, "big"))
    now[0] += 1.0
    ft.pump()
    st = ft.stats
    assert 0.15 < st.lost / st.sent < 0.25 and st.duplicated > 100 and st.reordered > 100
    assert st.delivered == len(sink.got) == st.sent - st.lost + st.duplicated
    seq = [int.from_bytes(b, "big") for b in sink.got]
    assert seq != sorted(seq)                      # jitter reorders
    first = FaultyTransport(Sink(), LinkFaults(latency_s=0.05), lambda: now[0], random.Random(0))
    first.send(b"x")
    assert first.stats.delivered == 0              # not before its latency


def test_braking_path_is_an_exact_time_warp() -> None:
    sc = load_scenario("sim_a_straight")
    path = BrakingPath(PlatformPath(sc.platform), brake_at_s=4.0, decel_m_s2=2.0)
    assert path.state(3.0) == PlatformPath(sc.platform).state(3.0)
    st = path.state(4.5)
    assert st.velocity_ned_m_s[1] == pytest.approx(3.0 - 2.0 * 0.5)          # east, decelerating
    assert st.acceleration_ned_m_s2[1] == pytest.approx(-2.0)
    stopped = path.state(10.0)
    assert stopped.velocity_ned_m_s == pytest.approx((0.0, 0.0, 0.0))
    # stopping distance v^2 / (2 a) beyond the brake point
    assert stopped.position_ned_m[1] - path.state(4.0).position_ned_m[1] == pytest.approx(9.0 / 4.0)


@pytest.mark.slow
def test_short_dgps_dropout_still_lands() -> None:
    t_l = nominal_sim_a(False).landing_s
    rep, _ = _fly({"faults": {"dgps_dropout_s": [t_l + 0.8, t_l + 1.4]}})
    _assert_safe(rep)
    assert rep["success"], rep["touchdown"]


@pytest.mark.slow
def test_long_dgps_dropout_aborts_on_the_platform_watchdog() -> None:
    t_l = nominal_sim_a(False).landing_s
    rep, _ = _fly({"faults": {"dgps_dropout_s": [t_l + 0.8, t_l + 5.8]}})
    _assert_safe(rep)
    assert rep["outcome"] == "aborted" and "platform_data_timeout" in _reasons(rep)


@pytest.mark.slow
def test_dgps_jump_is_gated_and_the_landing_holds() -> None:
    """A 5 m DGPS jump for 1 s in LANDING, ending 2.5 s before the fault-free touchdown: gated (8 fixes
    rejected), then the filter re-initialised on it and back, and the landing holds. Ending 1.7 s before,
    the correction back comes too close to the roof: a missed approach (safe). Measured 2026-12-21, seed 1,
    the jump ending 1.7 / 1.9 / 2.0 / 2.2 / 2.5 / 3.0 s before touchdown: the shipped config missed
    approach / landed / missed approach / landed / landed / landed, the per-axis approach
    (config/companion_per_axis_approach.toml) missed approach, then landed in every other case."""
    t_td = nominal_sim_a(False).touchdown_s
    rep, lock = _fly({"faults": {"dgps_jump_m": 5.0, "dgps_jump_s": [t_td - 3.5, t_td - 2.5]}})
    _assert_safe(rep)
    assert rep["success"], rep["touchdown"]
    st = lock.guidance.kf.stats
    assert st.rejected_outlier > 0        # gated first; a jump that persists re-initialises the filter
    late, _ = _fly({"faults": {"dgps_jump_m": 5.0, "dgps_jump_s": [t_td - 2.7, t_td - 1.7]}})
    _assert_safe(late)
    assert late["outcome"] == "aborted" and _reasons(late)[-1] == "missed_approach", _reasons(late)


@pytest.mark.slow
@pytest.mark.parametrize("faults", [
    {"link_loss": 0.05, "link_duplicate": 0.05},
    {"link_latency_s": 0.02},
    {"link_loss": 0.2, "link_latency_s": 0.03, "link_jitter_s": 0.03, "link_duplicate": 0.05},
], ids=["loss5+dup5", "latency20ms", "severe"])
def test_link_faults_end_safely(faults: dict[str, float]) -> None:
    rep, lock = _fly({"faults": faults})
    _assert_safe(rep)
    assert lock.link_faults is not None and lock.link_faults[1].stats.sent > 100


@pytest.mark.slow
def test_platform_braking_under_the_vehicle_ends_safely() -> None:
    t_l = nominal_sim_a(False).landing_s
    rep, _ = _fly({"faults": {"platform_brake_at_s": t_l + 1.6, "platform_brake_m_s2": 3.0}})   # in LANDING
    _assert_safe(rep)
    assert rep["success"], rep["touchdown"]


@pytest.mark.slow
def test_platform_faster_than_the_vehicle_aborts_with_a_climb() -> None:
    rep, lock = _fly({"platform": {"speed_m_s": 18.0}})
    _assert_safe(rep)
    assert rep["outcome"] == "aborted"
    assert _reasons(rep)[-1] in ("planner_failed", "platform_unreachable")
    tr = lock.run_data.trace
    i = next(k for k, r in enumerate(tr) if r.mode == "ABORT")
    assert tr[-1].vehicle_position_m[2] > tr[i].vehicle_position_m[2]           # it climbed
    assert min(r.vehicle_position_m[2] for r in tr[i:]) > 5.0                      # never into the ground


@pytest.mark.slow
def test_wind_with_gusts_still_lands() -> None:
    rep, _ = _fly({"disturbance": {"wind_m_s": [4.0, 2.0, 0.0], "gust_m_s": 1.5}})
    _assert_safe(rep)
    assert rep["success"], rep["touchdown"]


def test_companion_stalls_are_seeded_and_last_from_20_ms_to_the_maximum() -> None:
    a = CompanionStalls(10.0, 0.08, 100.0, random.Random("stall:1"))
    b = CompanionStalls(10.0, 0.08, 100.0, random.Random("stall:1"))
    steps = [i / 100.0 for i in range(6000)]
    ra, rb = [a.at(t) for t in steps], [b.at(t) for t in steps]
    assert ra == rb and a.stalls_s
    assert all(0.02 <= d <= 0.08 for _, d in a.stalls_s)
    # inside a stall every step is skipped; about 10 a second start (binomial, 5 sigma)
    t0, d0 = a.stalls_s[0]
    assert all(r is None for t, r in zip(steps, ra, strict=True) if t0 < t < t0 + d0 - 1e-9)
    starts = len(a.stalls_s)
    assert 10 * 60 * 0.5 < starts < 10 * 60 * 1.2      # fewer than 600: steps inside stalls do not draw
    with pytest.raises(ValueError):
        CompanionStalls(10.0, 0.01, 100.0, random.Random(0))


@pytest.mark.parametrize("seed", [1, 2])
def test_a_stalling_companion_lands_on_velocity_setpoints_where_position_ones_tilt_hard(seed: int) -> None:
    """The quarter-CPU mechanism in lockstep: the loop stalls 20-80 ms about 10 times a second. The
    autopilot holds a position setpoint that the vehicle (11 m/s) flies past and brakes back to it; the
    irregular stream turns velocity setpoints on (the budget's ``irregular``), which a stall holds
    harmlessly."""
    out = _by_policy({"companion_stall_rate_hz": 10.0, "companion_stall_max_s": 0.08}, seed)
    for _, _, lock in out.values():
        assert lock.stalls is not None and len(lock.stalls.stalls_s) > 50
    rep, log, _ = out["irregular"]
    assert rep["success"] and rep["max_tilt_deg"] < 35.0, (rep["touchdown"], rep["max_tilt_deg"])
    assert any("velocity setpoints" in e for _, e in log.events)
    assert sum(s.by_velocity for s in log.setpoints) > 0.5 * len(log.setpoints)
    never, nlog, _ = out["never"]
    assert not any(s.by_velocity for s in nlog.setpoints)
    assert never["max_tilt_deg"] > rep["max_tilt_deg"] + 10.0, (never["max_tilt_deg"], rep["max_tilt_deg"])


@pytest.mark.parametrize("seed", [1, 2])
def test_a_lossy_link_is_seen_and_flown_on_velocity_setpoints(seed: int) -> None:
    """40 % of the datagrams lost each way. The autopilot holds each lost position setpoint while the
    vehicle flies on; the companion sees the loss in the autopilot's position stream
    (``companion.link.loss``: the setpoints it cannot see lost) and turns velocity setpoints on."""
    out = _by_policy({"link_loss": 0.4}, seed)
    rep, log, _ = out["irregular"]
    assert rep["success"] and rep["max_tilt_deg"] < 30.0, (rep["touchdown"], rep["max_tilt_deg"])
    assert any("of the position stream" in e for _, e in log.events)
    assert sum(s.by_velocity for s in log.setpoints) > 0.9 * len(log.setpoints)
    never, nlog, _ = out["never"]
    assert not any(s.by_velocity for s in nlog.setpoints)
    assert never["max_tilt_deg"] > rep["max_tilt_deg"] + 5.0, (never["max_tilt_deg"], rep["max_tilt_deg"])


@pytest.mark.slow
@pytest.mark.parametrize("faults", [
    {"link_loss": 0.4}, {"companion_stall_rate_hz": 10.0, "companion_stall_max_s": 0.08},
], ids=["loss", "stalls"])
def test_the_approach_replans_cautiously_while_the_link_is_irregular(faults: dict[str, float]) -> None:
    """The shipped config (every too-fast T_A candidate in the track frame, ``track_frame_candidates =
    "all"``) under the two faults above: while the link is irregular the planner flies the per-axis
    candidates (``LandingPlanner.plan(cautious=True)``), so the vehicle keeps the per-axis approach's tilt
    margin (measured 2026-12-21, seed 1: 21.8 deg under the loss, 23.5 under the stalls; without the rule
    34.6 and 30.4) where fault-free it flies at 30.4 deg of Sim A's 35, and still lands."""
    from companion.guidance import GuidanceConfig

    assert GuidanceConfig().mpc.track_frame_candidates == "all"
    rep, lock = _fly({"faults": faults})
    _assert_safe(rep)
    assert rep["success"] and rep["max_tilt_deg"] < 26.0, (rep["touchdown"], rep["max_tilt_deg"])
    assert lock.guidance.replanner.cautious_replans > 0.5 * len(lock.guidance.log.plans)
    nominal, nominal_lock = _fly({})
    assert nominal_lock.guidance.replanner.cautious_replans == 0
    assert nominal["max_tilt_deg"] > rep["max_tilt_deg"] + 4.0     # the approach's own, fault-free


def _by_policy(faults: dict[str, float], seed: int) -> dict[str, tuple[dict[str, Any], Any, LockstepLanding]]:
    """Sim A DGPS-only with ``faults``, flown with position setpoints only ("never") and with the default
    ("irregular"): each policy's report, guidance log and landing."""
    import dataclasses

    from companion.guidance import GuidanceConfig

    d = load_toml(SIM_A)
    d["mission"]["vision"] = False
    d.setdefault("faults", {}).update(faults)
    out = {}
    for pol in ("never", "irregular"):
        cfg = GuidanceConfig()
        cfg = dataclasses.replace(cfg, budget=dataclasses.replace(cfg.budget, velocity_setpoints=pol))
        lock = LockstepLanding(scenario_from_dict(d, "policy-test"), seed=seed, config=cfg)
        run = lock.run()
        out[pol] = (build_report(run), run.guidance.log, lock)
    return out
