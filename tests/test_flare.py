"""Touchdown flare (companion.mission.flare): the drag observer, the setpoint transform, and a windy
campaign landing whose velocity-matched touchdown cannot be level (with and without the flare)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from companion.appconfig import load_app_config
from companion.common.configio import ConfigError
from companion.guidance import GuidanceConfig
from companion.mission.flare import (
    GRAVITY_M_S2,
    DisturbanceObserver,
    FlareConfig,
    FlareConfigError,
    TouchdownFlare,
    thrust_axis_up,
)


def test_thrust_axis_from_px4_euler_angles() -> None:
    # level: straight up; pitch up (nose up, NED/FRD) tilts the thrust backwards (south for yaw 0)
    assert thrust_axis_up(0.0, 0.0, 0.3) == pytest.approx((0.0, 0.0, 1.0))
    e, n, u = thrust_axis_up(0.0, math.radians(10.0), 0.0)
    assert n == pytest.approx(-math.sin(math.radians(10.0))) and e == pytest.approx(0.0, abs=1e-12)
    # roll right (positive) with yaw 0: thrust to the east; with yaw 90 deg (facing east): to the south
    e, n, _ = thrust_axis_up(math.radians(10.0), 0.0, 0.0)
    assert e > 0.17 and abs(n) < 1e-12
    e, n, _ = thrust_axis_up(math.radians(10.0), 0.0, math.radians(90.0))
    assert n < -0.17 and abs(e) < 1e-9
    assert math.fsum(c * c for c in thrust_axis_up(0.3, -0.2, 1.1)) == pytest.approx(1.0)


def _steady_samples(obs: DisturbanceObserver, drag_e: float, drag_n: float, accel_e: float = 0.0,
                    n: int = 100, dt: float = 0.02) -> tuple[float, float] | None:
    """A vehicle accelerating at accel_e (east) against a drag (drag_e, drag_n) m/s^2: the tilt the
    thrust needs is what the observer sees (yaw 0: roll tilts east, pitch tilts north)."""
    fe, fn = accel_e - drag_e, -drag_n                 # thrust's horizontal part
    roll = math.atan2(fe, GRAVITY_M_S2)
    pitch = -math.atan2(fn * math.cos(roll), GRAVITY_M_S2)
    out = None
    for k in range(n):
        t = k * dt
        out = obs.update(t, (3.0 + accel_e * t, 1.0, 0.0), roll, pitch, 0.0)
    return out


def test_observer_recovers_the_drag_from_attitude_and_velocity() -> None:
    obs = DisturbanceObserver(0.3)
    d = _steady_samples(obs, -1.2, 0.4)
    assert d is not None and d[0] == pytest.approx(-1.2, abs=0.03) and d[1] == pytest.approx(0.4, abs=0.03)
    # accelerating: the measured acceleration is not mistaken for drag
    obs = DisturbanceObserver(0.3)
    d = _steady_samples(obs, -0.5, 0.0, accel_e=2.0)
    assert d is not None and d[0] == pytest.approx(-0.5, abs=0.05)


def test_observer_ignores_repeats_garbage_and_gaps() -> None:
    obs = DisturbanceObserver(0.3, max_sample_gap_s=0.2)
    assert obs.update(0.0, (1.0, 0.0, 0.0), 0.0, 0.0, 0.0) is None
    assert obs.update(0.0, (1.0, 0.0, 0.0), 0.0, 0.0, 0.0) is None          # same sample again
    assert obs.update(0.02, (math.nan, 0.0, 0.0), 0.0, 0.0, 0.0) is None     # non-finite: ignored
    assert obs.update(0.5, (1.0, 0.0, 0.0), 0.0, 0.0, 0.0) is None           # gap: restart
    d = obs.update(0.52, (1.0, 0.0, 0.0), 0.0, 0.0, 0.0)
    assert d == pytest.approx((0.0, 0.0))
    assert obs.update(0.54, (1.0, 0.0, 0.0), 1.4, 0.0, 0.0) == d           # 80 deg: no thrust estimate


def _run_flare(flare: TouchdownFlare, drag: tuple[float, float], steps: int = 75, dt: float = 0.02,
               descent: float = 0.4) -> list:
    out = []
    h = 0.6
    for k in range(steps):
        # the setpoint of a velocity-matched touchdown on a straight road: no horizontal acceleration
        out.append(flare.apply(k * dt, (10.0, 5.0, 2.0 + h), (3.0, 0.0, -descent), (0.0, 0.0, 0.0), drag,
                               h, descent))
        h = max(0.0, h - descent * dt)
    return out


def test_flare_waits_for_the_last_fraction_of_a_second() -> None:
    fl = TouchdownFlare(FlareConfig(duration_s=0.35))
    assert not fl.should_start(0.6, 0.4)           # 1.5 s to contact
    assert fl.should_start(0.12, 0.4)
    assert not fl.should_start(0.12, -0.1)         # climbing
    assert not fl.should_start(math.nan, 0.4)
    assert not TouchdownFlare(FlareConfig(enabled=False)).should_start(0.05, 0.4)
    steps = _run_flare(fl, (-1.5, 0.0))
    first = next(i for i, s in enumerate(steps) if s.active)
    assert 0.6 - 0.4 * 0.02 * first <= 0.4 * 0.35 + 1e-9      # started at <= 0.35 s to contact
    assert not any(s.active for s in steps[:first])
    assert all(s.active for s in steps[first:])                # stays on: continuous drift


def test_flare_caps_the_thrust_tilt_and_carries_the_drift() -> None:
    cfg = FlareConfig(max_tilt_deg=3.5, max_deficit_m_s2=3.0)
    fl = TouchdownFlare(cfg)
    drag = (-1.5, 0.0)                      # 1.5 m/s^2 of drag to the west: 8.7 deg to stay matched
    steps = [s for s in _run_flare(fl, drag) if s.active]
    assert steps
    for s in steps:
        assert s.commanded_tilt_deg == pytest.approx(3.5, abs=1e-6)
        # the acceleration given up points along the drag (the vehicle falls behind, westwards)
        assert s.acceleration_m_s2[0] < 0.0 and s.acceleration_m_s2[1] == 0.0
        assert s.acceleration_m_s2[2] == 0.0
    # setpoint velocity and position integrate the deficit: consistent, monotone drift
    dv = [s.velocity_m_s[0] - 3.0 for s in steps]
    assert all(b < a for a, b in zip(dv, dv[1:]))
    a = steps[-1].acceleration_m_s2[0]
    assert dv[-1] == pytest.approx(a * 0.02 * (len(steps) - 1), rel=1e-6)   # the first step has dt = 0
    assert steps[-1].position_m[0] < 10.0


def test_flare_deficit_is_bounded_and_calm_air_changes_nothing() -> None:
    fl = TouchdownFlare(FlareConfig(max_tilt_deg=3.5, max_deficit_m_s2=0.6))
    steps = [s for s in _run_flare(fl, (-3.0, 1.0)) if s.active]
    assert steps and max(s.deficit_m_s2 for s in steps) == pytest.approx(0.6)
    assert all(math.hypot(s.acceleration_m_s2[0], s.acceleration_m_s2[1]) <= 0.6 + 1e-9 for s in steps)
    calm = TouchdownFlare(FlareConfig(max_tilt_deg=3.5))
    for s in _run_flare(calm, (-0.2, 0.1)):            # 1.3 deg of trim: below the cap
        assert s.position_m == (10.0, 5.0, s.position_m[2]) and s.velocity_m_s[:2] == (3.0, 0.0)
        assert s.acceleration_m_s2 == (0.0, 0.0, 0.0)
    # without a disturbance estimate the flare does not start
    none = TouchdownFlare()
    assert not any(s.active for s in _run_flare(none, None))  # type: ignore[arg-type]


def test_flare_config_is_validated_and_loaded(tmp_path) -> None:  # noqa: ANN001
    with pytest.raises(FlareConfigError, match="max_tilt_deg"):
        FlareConfig(max_tilt_deg=0.2)
    with pytest.raises(FlareConfigError, match="duration_s"):
        FlareConfig(duration_s=5.0)
    f = tmp_path / "c.toml"
    # the flare's tilt derives from the touchdown attitude limit (7/12 of it, at most 2.5 deg below it), not a
    # key of its own
    f.write_text("[touchdown_flare]\nduration_s = 0.5\n[limits]\nattitude_deg = 12.0\n")
    cfg = load_app_config(f)
    assert cfg.guidance.touchdown_flare.max_tilt_deg == 9.5 and cfg.guidance.touchdown_flare.duration_s == 0.5
    f.write_text("[touchdown_flare]\nmax_tilt_deg = 4.0\n")
    with pytest.raises(ConfigError, match="touchdown_flare.max_tilt_deg") as ei:
        load_app_config(f)
    assert "derived from limits.attitude_deg" in ei.value.expected


def test_windy_landing_is_level_with_the_flare_and_not_without() -> None:
    """Campaign run 4: a platform at 4.5 m/s through 4.9 m/s of wind: velocity-matched it touches down at
    7.4 deg of tilt; flared, within 6 deg (3.3), with the relative speed and error still inside their
    limits. (Run 55 was the witness until SEARCHING's terminal acceleration was pinned, 2026-12-21: it
    now touches down at 5.0 deg unflared; run 4 before it, until the vehicle's speed became the autopilot's
    12 m/s, and run 55 before that, until OFFBOARD was entered at once.)"""
    from sitl.harness.campaign import variant
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report

    def fly(enabled: bool) -> dict:
        sc = variant("config/scenarios/campaign_ab.toml", 4)
        cfg = dataclasses.replace(GuidanceConfig(),
                                  touchdown_flare=dataclasses.replace(FlareConfig(), enabled=enabled))
        run = LockstepLanding(sc, seed=4, config=cfg, vision=False).run()
        rep = build_report(run)
        return {"rep": rep, "events": [e for _, e in run.guidance.log.events if "flare" in e]}

    on, off = fly(True), fly(False)
    assert on["rep"]["outcome"] == off["rep"]["outcome"] == "landed"
    td_on, td_off = on["rep"]["touchdown"], off["rep"]["touchdown"]
    tilt_on = max(abs(td_on["roll_deg"]), abs(td_on["pitch_deg"]))
    tilt_off = max(abs(td_off["roll_deg"]), abs(td_off["pitch_deg"]))
    assert tilt_off > 6.0 and not off["rep"]["success"] and not off["events"]
    assert tilt_on <= 6.0 and on["rep"]["success"] and len(on["events"]) == 1
    assert td_on["horizontal_relative_speed_m_s"] <= 0.3 and td_on["horizontal_error_m"] <= 0.15
