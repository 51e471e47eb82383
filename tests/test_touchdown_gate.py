"""Touchdown gate: the pure decision core and the descent profile (companion.mission.touchdown_gate),
and the gate in a lockstep landing (Simulation B: the figure eight's turn is waited out)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.mission.touchdown_gate import (
    ArrivalForecast,
    GateReason,
    GateState,
    TouchdownGate,
    TouchdownGateConfig,
    blend_duration_s,
    blend_to_rest,
    descent_duration_s,
    descent_profile,
)


def _feed(gate: TouchdownGate, t0: float, t1: float, accel: tuple[float, float] | None, tilt: float,
          dt: float = 0.01) -> float:
    t = t0
    while t < t1 - 1e-9:
        gate.observe(t, accel, tilt)
        t += dt
    return t


def test_commit_on_a_straight_road() -> None:
    g = TouchdownGate(TouchdownGateConfig())
    _feed(g, 0.0, 2.0, (0.1, -0.05), 2.0)
    d = g.at_commit(2.0, 2.5)
    assert d.go and d.reason is GateReason.CLEAR
    assert g.state is GateState.COMMITTED


def test_hold_when_the_platform_turns() -> None:
    g = TouchdownGate(TouchdownGateConfig())
    _feed(g, 0.0, 2.0, (1.5, 0.8), 2.0)
    d = g.at_commit(2.0, 2.5)
    assert not d.go and d.reason is GateReason.PLATFORM_TURNING
    assert g.state is GateState.HOLDING and g.holds == 1
    assert d.predicted_accel_m_s2 == pytest.approx(math.hypot(1.5, 0.8), rel=1e-6)


def test_trend_of_a_turn_building_up_holds() -> None:
    """|a| 0.1 now but rising 0.3 m/s^2 per second: within 1.5 s it is past 0.5 m/s^2."""
    g = TouchdownGate(TouchdownGateConfig())
    t = 0.0
    while t < 2.0:
        g.observe(t, (0.1 + 0.3 * max(0.0, t - 0.5), 0.0), 1.0)
        t += 0.01
    assert g.predicted_accel_max(2.0, 2.5) > 0.5
    assert not g.at_commit(2.0, 2.5).go


def test_no_data_never_commits() -> None:
    g = TouchdownGate(TouchdownGateConfig())
    d = g.at_commit(0.0, 2.0)
    assert not d.go and d.reason is GateReason.NO_DATA


def test_disabled_gate_always_commits() -> None:
    g = TouchdownGate(TouchdownGateConfig(enabled=False))
    _feed(g, 0.0, 1.0, (3.0, 0.0), 20.0)
    assert g.at_commit(1.0, 2.0).go
    assert not g.should_balk(1.5, 2.0, math.inf)


def _holding(cfg: TouchdownGateConfig | None = None) -> TouchdownGate:
    g = TouchdownGate(cfg or TouchdownGateConfig())
    _feed(g, 0.0, 1.0, (2.0, 0.0), 10.0)
    assert not g.at_commit(1.0, 2.5).go
    return g


def test_release_needs_every_condition() -> None:
    g = _holding()
    # settling first
    _feed(g, 1.0, 1.5, (2.0, 0.0), 1.0)
    assert g.in_hold(1.5, 0.05, 0.05).reason is GateReason.SETTLING
    # the turn ends at 2.0 s; at 2.6 s the 1.5 s trend still remembers it
    _feed(g, 1.5, 2.0, (2.0, 0.0), 1.0)
    _feed(g, 2.0, 2.6, (0.1, 0.0), 1.0)
    assert g.in_hold(2.6, 0.05, 0.05).reason is GateReason.PLATFORM_TURNING
    _feed(g, 2.6, 5.0, (0.1, 0.0), 1.0)
    # calm, but off the roof centre
    assert g.in_hold(5.0, 0.5, 0.05).reason is GateReason.OFFSET
    # calm, centred, tilted (a gust)
    _feed(g, 5.0, 5.5, (0.1, 0.0), 6.0)
    assert g.in_hold(5.5, 0.05, 0.05).reason is GateReason.TILT
    assert g.state is GateState.HOLDING
    _feed(g, 5.5, 6.0, (0.1, 0.0), 1.0)
    d = g.in_hold(6.0, 0.05, 0.05)
    assert d.go and d.reason is GateReason.CLEAR
    assert g.state is GateState.RELEASING
    assert g.held_s == pytest.approx(5.0, abs=0.02)


def test_a_hold_descends_on_the_way_in_when_the_blend_is_over_by_the_last_balk_height() -> None:
    """Still closing in (0.6 m off, tilted braking, before settle_s): a forecast that the reference will
    be over the roof by the last height a balk can go around from, the vehicle on its reference, releases
    (ARRIVING); any forecast figure out of its limit, a turning platform, or a turn within recent_turn_s
    does not. (``_holding`` turns until 1 s: recent_turn_s 2 s here, so that at 4 s the turn is not
    recent.)"""
    cfg = TouchdownGateConfig(recent_turn_s=2.0)
    on_time = ArrivalForecast(offset_m=0.03, relative_speed_m_s=0.1, tracking_offset_m=0.1,
                              tracking_speed_m_s=0.2, tilt_deg=3.0)
    late = [ArrivalForecast(0.08, 0.1, 0.1, 0.2, 3.0), ArrivalForecast(0.03, 0.2, 0.1, 0.2, 3.0),
            ArrivalForecast(0.03, 0.1, 0.3, 0.2, 3.0), ArrivalForecast(0.03, 0.1, 0.1, 0.4, 3.0),
            ArrivalForecast(0.03, 0.1, 0.1, 0.2, 5.0)]
    for forecast in late:
        g = _holding(cfg)
        _feed(g, 1.0, 6.0, (0.1, 0.0), 12.0)
        assert g.in_hold(1.2, 0.6, 1.0, arrival=forecast).reason is GateReason.SETTLING
        assert g.in_hold(6.0, 0.6, 1.0, arrival=forecast).reason is GateReason.OFFSET
    # the platform turning, or in a steady turn (0.8 m/s^2, not calm outright): no descent on the way in
    for turn in ((2.0, 0.0), (0.8, 0.0)):
        g = _holding(cfg)
        _feed(g, 1.0, 3.0, turn, 12.0)
        assert not g.in_hold(1.2, 0.6, 1.0, arrival=on_time).go
        assert not g.in_hold(3.0, 0.6, 1.0, arrival=on_time).go
    g = _holding(cfg)
    _feed(g, 1.0, 4.0, (0.1, 0.0), 12.0)
    d = g.in_hold(4.0, 0.6, 1.0, arrival=on_time)
    assert d.go and d.reason is GateReason.ARRIVING and g.state is GateState.RELEASING
    # the turn 3 s ago, within the default recent_turn_s (6 s): the measured offset rules
    g = _holding()
    _feed(g, 1.0, 4.0, (0.1, 0.0), 12.0)
    assert g.in_hold(4.0, 0.6, 1.0, arrival=on_time).reason is GateReason.OFFSET
    # flared or not, the forecast's tilt is held to max_tilt_deg (not flared_max_tilt_deg)
    g = _holding(cfg)
    _feed(g, 1.0, 4.0, (0.1, 0.0), 12.0)
    assert g.in_hold(4.0, 0.6, 1.0, flared=True, arrival=late[-1]).reason is GateReason.OFFSET
    # off (arrival_offset_m = 0): the measured offset rules
    g = _holding(TouchdownGateConfig(recent_turn_s=2.0, arrival_offset_m=0.0))
    _feed(g, 1.0, 4.0, (0.1, 0.0), 1.0)
    assert g.in_hold(4.0, 0.6, 1.0, arrival=on_time).reason is GateReason.OFFSET


def test_timeout_drops_tilt_but_never_the_platform_condition() -> None:
    cfg = TouchdownGateConfig(max_hold_s=5.0, give_up_s=20.0)
    g = _holding(cfg)
    # a steady wind: tilt 8 deg forever (within timeout_max_tilt_deg), platform calm
    _feed(g, 1.0, 5.9, (0.1, 0.0), 8.0)
    assert g.in_hold(5.9, 0.05, 0.05).reason is GateReason.TILT
    _feed(g, 5.9, 6.1, (0.1, 0.0), 8.0)
    d = g.in_hold(6.1, 0.05, 0.05)
    assert d.go and d.reason is GateReason.TIMEOUT
    # a platform that keeps turning: no release at the timeout, EXPIRED at give_up_s
    g = _holding(cfg)
    _feed(g, 1.0, 6.5, (1.0, 0.0), 1.0)
    assert g.in_hold(6.5, 0.05, 0.05).reason is GateReason.PLATFORM_TURNING
    _feed(g, 6.5, 21.1, (1.0, 0.0), 1.0)
    d = g.in_hold(21.1, 0.05, 0.05)
    assert not d.go and d.reason is GateReason.GAVE_UP
    assert g.state is GateState.EXPIRED


def test_a_hold_that_cannot_keep_station_is_out_of_reach() -> None:
    """A platform turning harder than the vehicle can follow: the hold is metres off the roof, turn after
    turn. Lost time (beyond lost_offset_m, after settling) adds up over the landing's holds; at max_lost_s
    the gate expires with OUT_OF_REACH (the caller aborts: the platform is out of reach)."""
    cfg = TouchdownGateConfig(lost_offset_m=5.0, max_lost_s=4.0)
    g = _holding(cfg)                                  # hold entered at t = 1.0
    t = 1.0
    while t < 2.5 - 1e-9:                              # far off while settling in: not counted
        assert g.in_hold(t, 12.0, 8.0).reason is GateReason.SETTLING
        t += 0.1
    assert g.lost_s == 0.0
    # caught up (1 m off) and lost again (9 m off), 1 s each: only the lost seconds count
    for k in range(6):
        off = 9.0 if k % 2 == 0 else 1.0
        for _ in range(10):
            g.observe(t, (8.0, 0.0), 35.0)
            d = g.in_hold(t, off, 6.0)
            t += 0.1
        assert g.state is GateState.HOLDING and d.reason is GateReason.PLATFORM_TURNING
    assert g.lost_s == pytest.approx(2.7, abs=0.05)
    g.reset(t)                                         # a new landing starts afresh
    assert g.lost_s == 0.0
    g = _holding(cfg)
    t = 2.5
    while g.state is GateState.HOLDING and t < 20.0:
        d = g.in_hold(t, 9.0, 6.0)
        t += 0.1
    assert g.state is GateState.EXPIRED and d.reason is GateReason.OUT_OF_REACH
    assert t == pytest.approx(2.5 + 4.1, abs=0.15)


def test_balk_when_a_turn_starts_after_commit() -> None:
    g = TouchdownGate(TouchdownGateConfig())
    _feed(g, 0.0, 2.0, (0.05, 0.0), 1.0)
    assert g.at_commit(2.0, 2.5).go
    assert not g.should_balk(2.0, 2.0, math.inf)
    t = 2.0
    while t < 3.0:
        g.observe(t, (0.05 + 1.5 * (t - 2.0), 0.0), 1.0)
        t += 0.01
    assert g.should_balk(3.0, 1.0, math.inf)
    # too late to go around: fly it out
    assert not g.should_balk(3.0, 0.3, math.inf)
    g.hold(3.0, GateReason.PLATFORM_TURNING)
    assert g.state is GateState.HOLDING and g.holds == 1


def test_reset_keeps_statistics() -> None:
    g = _holding()
    g.reset(4.0)
    assert g.state is GateState.PENDING and g.hold_since_s is None
    assert g.held_s == pytest.approx(3.0)
    assert g.holds == 1


def test_nonfinite_observations_are_ignored() -> None:
    g = TouchdownGate(TouchdownGateConfig())
    g.observe(0.0, (math.nan, 0.0), math.inf)
    assert g.predicted_accel_max(0.0, 1.0) == math.inf
    assert g.recent_tilt_deg(0.0) == math.inf


@pytest.mark.parametrize("bad", [
    {"commit_t_go_s": 0.1}, {"hold_height_m": 0.0}, {"max_platform_accel_m_s2": -1.0},
    {"max_hold_s": 30.0, "give_up_s": 20.0}, {"balk_accel_m_s2": 0.1}, {"descent_speed_m_s": 0.0},
    {"max_offset_m": 0.0}, {"lost_offset_m": 0.1}, {"max_lost_s": 0.0},
])
def test_config_is_validated(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="expected"):
        TouchdownGateConfig(**bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("h0", [0.2, 0.8, 1.3, 3.0])
def test_descent_profile_is_continuous_and_ends_at_the_touchdown_speed(h0: float) -> None:
    v_max, a, v_td = 1.0, 2.0, 0.4
    dt = 1e-3
    prev = descent_profile(h0, 0.0, v_max, a, v_td)
    assert prev == (pytest.approx(h0), 0.0, -a)
    t = dt
    t_zero = None
    while t < 6.0:
        z, zd, zdd = descent_profile(h0, t, v_max, a, v_td)
        assert abs(z - prev[0]) <= v_max * dt + 1e-9          # position continuous, speed limited
        assert abs(zd - prev[1]) <= a * dt + 1e-9             # velocity continuous, accel limited
        assert -v_max - 1e-9 <= zd <= 0.0
        assert abs(zdd) <= a + 1e-9
        # consistent: velocity integrates to position
        assert (z - prev[0]) / dt == pytest.approx(0.5 * (zd + prev[1]), abs=2e-3)
        if t_zero is None and z <= 0.0:
            t_zero = t
            assert zd == pytest.approx(-v_td, abs=5e-3)
        prev = (z, zd, zdd)
        t += dt
    assert t_zero is not None
    assert prev[1] == pytest.approx(-v_td)


@pytest.mark.parametrize("h0", [0.05, 0.2, 0.8, 1.3, 3.0])
def test_descent_duration_is_when_the_profile_reaches_the_touchdown_point(h0: float) -> None:
    t_d = descent_duration_s(h0, 1.3, 3.0, 0.4)
    assert descent_profile(h0, t_d, 1.3, 3.0, 0.4)[0] == pytest.approx(0.0, abs=1e-9)
    assert descent_profile(h0, t_d - 0.01, 1.3, 3.0, 0.4)[0] > 0.0


@pytest.mark.parametrize("v0", [0.5, 1.3, 2.5, 4.0])
def test_a_descent_started_on_the_way_down_is_continuous_and_ends_at_the_touchdown_speed(v0: float) -> None:
    """From the station reference still descending (v0 m/s down at 2 m): the profile starts at that speed,
    speeds up or slows to the cruise, and ends at the touchdown speed on reaching 0; from 4 m/s it cannot
    brake at 3 m/s^2 within 2 m and brakes harder, at once."""
    h0, v_max, a, v_td = 2.0, 1.3, 3.0, 0.4
    z, zd, _ = descent_profile(h0, 0.0, v_max, a, v_td, v0)
    assert z == pytest.approx(h0) and zd == pytest.approx(-v0)
    t_d = descent_duration_s(h0, v_max, a, v_td, initial_speed_m_s=v0)
    z, zd, _ = descent_profile(h0, t_d, v_max, a, v_td, v0)
    assert z == pytest.approx(0.0, abs=1e-9) and zd == pytest.approx(-v_td, abs=1e-9)
    dt, prev, t = 1e-3, descent_profile(h0, 0.0, v_max, a, v_td, v0), 1e-3
    a_lim = max(a, (v0 * v0 - v_td * v_td) / (2.0 * h0))
    while t < t_d:
        cur = descent_profile(h0, t, v_max, a, v_td, v0)
        assert abs(cur[1] - prev[1]) <= a_lim * dt + 1e-9
        assert (cur[0] - prev[0]) / dt == pytest.approx(0.5 * (cur[1] + prev[1]), abs=2e-3)
        prev, t = cur, t + dt
    assert descent_duration_s(h0, v_max, a, v_td, to_height_m=0.6, initial_speed_m_s=v0) < t_d


def test_descent_duration_to_a_height() -> None:
    t_low = descent_duration_s(1.3, 1.3, 3.0, 0.4, to_height_m=0.6)
    assert descent_profile(1.3, t_low, 1.3, 3.0, 0.4)[0] == pytest.approx(0.6, abs=1e-6)
    assert 0.0 < t_low < descent_duration_s(1.3, 1.3, 3.0, 0.4)
    assert descent_duration_s(1.3, 1.3, 3.0, 0.4, to_height_m=2.0) == 0.0


def test_the_station_blend_ends_at_rest_in_finite_time() -> None:
    """From the plan's state at the commit (7 m behind, closing at 6.4 m/s, braking): the quintic is
    continuous with it, ends at the station with zero relative velocity and acceleration at its duration,
    and stays there; its duration is the plan's time to go when that is flyable within the limit, longer
    only when not."""
    e0, v0, a0 = np.array([-7.0, 0.5, 1.0]), np.array([6.4, 0.0, -1.0]), np.array([-2.0, 0.0, 0.3])
    t = blend_duration_s(e0, v0, a0, 5.0, min_s=2.5)
    assert t == pytest.approx(2.5)
    e, v, a = blend_to_rest(e0, v0, a0, t, 0.0)
    assert np.allclose(e, e0) and np.allclose(v, v0) and np.allclose(a, a0)
    for s_ in (t - 1e-6, t, t + 3.0):
        e, v, a = blend_to_rest(e0, v0, a0, t, s_)
        assert np.all(np.abs(e) < 1e-5) and np.all(np.abs(v) < 1e-4) and np.all(np.abs(a) < 1e-2)
    peak = max(float(np.abs(blend_to_rest(e0, v0, a0, t, f * t)[2]).max()) for f in np.linspace(0, 1, 201))
    assert peak <= 5.0 * 1.01
    # the same start with only 1 s to go would need more than 5 m/s^2: the blend takes longer
    t_short = blend_duration_s(e0, v0, a0, 5.0, min_s=1.0)
    assert 1.0 < t_short <= 2.5
    peak = max(float(np.abs(blend_to_rest(e0, v0, a0, t_short, f * t_short)[2]).max())
               for f in np.linspace(0, 1, 201))
    assert peak <= 5.0 * 1.01
    assert max(float(np.abs(blend_to_rest(e0, v0, a0, t_short - 0.05, f * (t_short - 0.05))[2]).max())
               for f in np.linspace(0, 1, 41)) > 5.0


def test_descent_from_the_hold_is_short() -> None:
    """From 1.3 m: 1.64 s at 1 m/s and 2 m/s^2 (the 0.4 m/s descent corridor would take 3.25 s)."""
    t = 0.0
    while descent_profile(1.3, t, 1.0, 2.0, 0.4)[0] > 0.0:
        t += 1e-3
    assert t == pytest.approx(0.5 + 0.84 + 0.3, abs=0.01)


def _fly(gate: TouchdownGateConfig) -> tuple[dict, list[str]]:
    import dataclasses

    from companion.guidance import GuidanceConfig
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report
    from sitl.scenario import load_scenario

    cfg = dataclasses.replace(GuidanceConfig(), touchdown_gate=gate)
    # the land command 2 s after the start (PX4's velocity hold meanwhile): the vehicle reaches the roof as
    # the figure eight's turn builds up; commanded at the start it is there before the turn (OFFBOARD at once)
    ll = LockstepLanding(load_scenario("sim_b_figure_eight"), seed=1, vision=False, config=cfg, land_at_s=2.0)
    rep = build_report(ll.run())
    return rep, [e for _, e in ll.guidance.log.events]


def test_sim_b_waits_out_the_turn() -> None:
    """Simulation B, landing commanded 2 s after the start, reaches the roof as the figure eight's turn builds
    up: with the gate it holds above the roof (the platform turned a moment ago: no descent on the way in
    either), descends on the straight and touches down level; without it, it touches down in the turn."""
    rep, events = _fly(TouchdownGateConfig())
    assert rep["outcome"] == "landed" and rep["success"], rep
    assert any(e.startswith(("touchdown gate: hold", "touchdown gate: balk")) for e in events), events
    assert any(e.startswith("touchdown gate: descend") for e in events), events
    assert not any("(arriving:" in e for e in events), events
    td = rep["touchdown"]
    assert abs(td["roll_deg"]) <= 3.0 and abs(td["pitch_deg"]) <= 3.0, td
    assert td["horizontal_error_m"] <= 0.10 and td["horizontal_relative_speed_m_s"] <= 0.2, td
    rep0, events0 = _fly(TouchdownGateConfig(enabled=False))
    assert not any("touchdown gate" in e for e in events0)
    tilt0 = max(abs(rep0["touchdown"]["roll_deg"]), abs(rep0["touchdown"]["pitch_deg"]))
    # the margin: 1.2 deg with the gate, 2.3 without
    assert tilt0 > max(abs(td["roll_deg"]), abs(td["pitch_deg"])) + 0.5, (rep0["touchdown"], td)


def test_timeout_keeps_the_offset_and_a_tilt_cap() -> None:
    """A vehicle still catching up after a turn it could not follow (30 deg, off the roof centre) does
    not descend at the timeout; once over the roof at a wind's 8 deg it does."""
    cfg = TouchdownGateConfig(max_hold_s=5.0, give_up_s=60.0)
    g = _holding(cfg)
    _feed(g, 1.0, 7.0, (0.1, 0.0), 30.0)
    assert g.in_hold(7.0, 0.05, 0.05).reason is GateReason.TILT
    assert g.in_hold(7.0, 0.6, 0.05).reason is GateReason.OFFSET
    _feed(g, 7.0, 7.5, (0.1, 0.0), 8.0)
    assert g.in_hold(7.5, 0.05, 0.05).reason is GateReason.TIMEOUT


def test_a_steady_circle_is_no_reason_to_wait() -> None:
    """|a| = 0.8 m/s^2 whose vector rotates (a circle at 4 m/s, r = 20 m): commit; the same |a| rising
    (a figure eight's turn building up): hold."""
    g = TouchdownGate(TouchdownGateConfig())
    w = 4.0 / 20.0
    t = 0.0
    while t < 2.0:
        g.observe(t, (0.8 * math.cos(w * t), 0.8 * math.sin(w * t)), 4.0)
        t += 0.01
    assert g.steady_turn(2.0, 2.5)
    assert g.at_commit(2.0, 2.5).go
    g = TouchdownGate(TouchdownGateConfig())
    t = 0.0
    while t < 2.0:
        g.observe(t, (0.2 + 0.3 * t, 0.0), 4.0)
        t += 0.01
    assert not g.steady_turn(2.0, 2.5)
    assert not g.at_commit(2.0, 2.5).go


def test_always_hold_holds_a_calm_approach_too() -> None:
    g = TouchdownGate(TouchdownGateConfig(always_hold=True))
    _feed(g, 0.0, 2.0, (0.05, 0.0), 1.0)
    d = g.at_commit(2.0, 2.5)
    assert not d.go and g.state is GateState.HOLDING
    _feed(g, 2.0, 4.0, (0.05, 0.0), 1.0)
    assert g.in_hold(4.0, 0.05, 0.05).go          # calm, settled, level: descend


def test_hold_in_wind_and_after_a_recent_turn() -> None:
    cfg = TouchdownGateConfig(hold_in_wind_deg=4.0, recent_turn_s=6.0)
    # calm road, calm air: commit
    g = TouchdownGate(cfg)
    _feed(g, 0.0, 8.0, (0.1, 0.0), 2.0)
    assert g.at_commit(8.0, 2.5, wind_tilt_deg=2.0).go
    # calm road, but moving with the platform takes 5 deg: the steady descent instead of the braking
    g = TouchdownGate(cfg)
    _feed(g, 0.0, 8.0, (0.1, 0.0), 2.0)
    d = g.at_commit(8.0, 2.5, wind_tilt_deg=5.0)
    assert not d.go and d.reason is GateReason.WIND and g.state is GateState.HOLDING
    # a turn 4 s ago (a figure eight's short straight): hold; 7 s ago: commit
    for turned_until, go in ((4.0, False), (1.0, True)):
        g = TouchdownGate(cfg)
        t = _feed(g, 0.0, turned_until, (1.5, 0.0), 2.0)
        _feed(g, t, 8.0, (0.05, 0.0), 2.0)
        d = g.at_commit(8.0, 2.5)
        assert d.go is go and (go or d.reason is GateReason.RECENT_TURN)
    # both rules off
    off = TouchdownGate(TouchdownGateConfig(hold_in_wind_deg=45.0, recent_turn_s=0.0))
    t = _feed(off, 0.0, 4.0, (1.5, 0.0), 2.0)
    _feed(off, t, 8.0, (0.05, 0.0), 2.0)
    assert off.at_commit(8.0, 2.5, wind_tilt_deg=10.0).go


def test_a_recent_turn_is_a_sustained_acceleration_not_a_spike() -> None:
    """The platform filter's start-up transient (0.1-0.2 s above the limit on a straight road) and its
    noise spikes are no turn; a figure eight's turn (seconds above the limit) is."""
    cfg = TouchdownGateConfig(recent_turn_s=6.0, turn_confirm_s=0.5)
    for above_s, go in ((0.2, True), (0.45, True), (0.6, False), (2.0, False)):
        g = TouchdownGate(cfg)
        t = _feed(g, 0.1, 0.1 + above_s, (0.65, 0.0), 2.0)
        _feed(g, t, 5.0, (0.05, 0.0), 2.0)
        d = g.at_commit(5.0, 2.5)
        assert d.go is go, (above_s, d)
        assert go or d.reason is GateReason.RECENT_TURN
    # spikes that never last: no turn however many
    g = TouchdownGate(cfg)
    t = 0.0
    for _ in range(10):
        t = _feed(g, t, t + 0.3, (0.9, 0.0), 2.0)
        t = _feed(g, t, t + 0.1, (0.05, 0.0), 2.0)
    t = _feed(g, t, t + 2.0, (0.05, 0.0), 2.0)      # calm for longer than the trend window
    assert g.at_commit(t, 2.5).go
    # turn_confirm_s = 0: every sample above the limit counts (the rule as it was)
    g = TouchdownGate(TouchdownGateConfig(recent_turn_s=6.0, turn_confirm_s=0.0))
    t = _feed(g, 0.1, 0.2, (0.65, 0.0), 2.0)
    _feed(g, t, 5.0, (0.05, 0.0), 2.0)
    assert g.at_commit(5.0, 2.5).reason is GateReason.RECENT_TURN


def test_predicted_drag_tilt_from_the_drag_now() -> None:
    from companion.mission.flare import AIR_DENSITY_KG_M3, GRAVITY_M_S2, predicted_drag_tilt_deg

    bc = 29.4
    k = AIR_DENSITY_KG_M3 / (2.0 * bc)
    wind = (-4.0, 1.0)

    def drag(v: tuple[float, float]) -> tuple[float, float]:
        ax, ay = v[0] - wind[0], v[1] - wind[1]
        n = math.hypot(ax, ay)
        return (-k * n * ax, -k * n * ay)

    v_now, v_plat = (6.0, -2.0), (3.0, 0.5)
    tilt = predicted_drag_tilt_deg(drag(v_now), v_now, v_plat, bc)
    air = math.hypot(v_plat[0] - wind[0], v_plat[1] - wind[1])
    assert tilt == pytest.approx(math.degrees(math.atan2(k * air * air, GRAVITY_M_S2)), rel=1e-9)
    assert predicted_drag_tilt_deg((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), bc) == 0.0


def test_a_hold_in_a_hard_turn_lands() -> None:
    """campaign_ab #1942: a 4.5 m/s figure eight in 2.5 m/s of wind, the hold in a 2.7 m/s^2 turn near
    the tilt limit. The platform filter gated out true fixes in the turn and re-initialised, stepping
    the hold point by up to 0.7 m/s; the autopilot's mixer clipped saturated rotors one by one and lost
    the attitude torque; the vehicle rocked to 56 deg and hit the roof. Now: no re-initialisation (the
    turn's jerk is in the filter's process noise), thrust gives way before torque, tilt stays < 40 deg."""
    from sitl.harness.campaign import variant
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report

    seed = 1942
    ll = LockstepLanding(variant("config/scenarios/campaign_ab.toml", seed), seed=seed)
    run = ll.run()
    rep = build_report(run)
    t_hold = next(t for t, e in run.guidance.log.events if e.startswith("touchdown gate: hold"))
    assert run.guidance.kf.stats.reinitialisations == 0
    # the hold and the descent from it (the approach's tilt is the planner's, bounded by its own limits)
    cos = [math.cos(math.radians(r.roll_deg)) * math.cos(math.radians(r.pitch_deg))
           for r in run.trace if r.t_s >= t_hold]
    tilt = math.degrees(math.acos(min(cos)))
    assert tilt < 40.0, tilt
    assert rep["outcome"] == "landed" and rep["success"], (rep["outcome"], rep["touchdown"])


def _campaign_run(seed: int) -> tuple[dict, list[str]]:
    from sitl.harness.campaign import variant
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report

    ll = LockstepLanding(variant("config/scenarios/campaign_ab.toml", seed), seed=seed, vision=False)
    rep = build_report(ll.run())
    return rep, [e for _, e in ll.guidance.log.events]


def test_a_hold_from_a_fast_approach_does_not_dip_below_the_station() -> None:
    """campaign_ab #437: the hold begins with the plan 11.7 m out closing at 10.6 m/s and 5.5 m above the
    station descending at 5.3 m/s. The horizontal blend needs 4.8 s within a_max; stretched to that, the
    vertical quintic dipped 0.9 m below the station, low over the roof while off it: MISSED_APPROACH. The
    vertical now blends on its own (the plan's 2.5 s) and the landing is made."""
    rep, events = _campaign_run(437)
    assert any(e.startswith("touchdown gate: hold") for e in events), events
    assert rep["outcome"] == "landed" and rep["success"], (rep["outcome"], rep["touchdown"])
