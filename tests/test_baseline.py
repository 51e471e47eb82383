"""Baseline precision landing: closed loop on a point mass chasing a platform at 3 m/s, limits, NaN safety."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from companion.baseline import (
    BaselineError,
    BaselinePhase,
    PrecisionLandingBaseline,
    PrecisionLandingConfig,
    SetpointCommand,
)
from companion.estimation.platform_kf import PlatformEstimate, PlatformKalmanFilter, PlatformMeasurement

DT_S = 0.02            # 50 Hz guidance loop
TAU_S = 0.3            # vehicle velocity-tracking time constant
ROOF_Z_M = 2.0
Vec = tuple[float, float, float]


def platform_truth(t_s: float, speed_m_s: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Paper simulation A: the platform starts at [50, 7, 2] m and drives along +x."""
    return np.array([50.0 + speed_m_s * t_s, 7.0, ROOF_Z_M]), np.array([speed_m_s, 0.0, 0.0])


def platform_circle(t_s: float, speed_m_s: float = 3.0,
                    radius_m: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """From the same start, a left-turning circle of radius 20 m at 3 m/s (0.45 m/s^2 centripetal)."""
    w = speed_m_s / radius_m
    th = w * t_s
    p = np.array([50.0 + radius_m * math.sin(th), 7.0 + radius_m * (1.0 - math.cos(th)), ROOF_Z_M])
    return p, np.array([speed_m_s * math.cos(th), speed_m_s * math.sin(th), 0.0])


Truth = Callable[[float], tuple[np.ndarray, np.ndarray]]


def truth_estimate(t_s: float, truth: Truth = platform_truth) -> PlatformEstimate:
    p, v = truth(t_s)
    return PlatformEstimate(t_s, tuple(p), tuple(v), (0.0, 0.0, 0.0), (0.02, 0.02, 0.02), True)


@dataclass
class Run:
    landed: bool
    t_s: float
    horizontal_error_m: float
    relative_speed_m_s: float
    commands: list[SetpointCommand]
    phases: list[BaselinePhase]


def simulate(ctrl: PrecisionLandingBaseline, use_kf: bool = False, t_max_s: float = 80.0,
             p0: Vec = (0.0, -20.0, 20.0), v0: Vec = (2.0, 0.0, 0.0), seed: int = 0,
             truth: Truth = platform_truth) -> Run:
    """Point mass with first-order velocity tracking (v' = (v_cmd - v) / tau) until it reaches the roof."""
    p, v = np.array(p0, dtype=float), np.array(v0, dtype=float)
    rng = np.random.default_rng(seed)
    kf = PlatformKalmanFilter()
    next_fix_s = 0.0
    cmds: list[SetpointCommand] = []
    phases: list[BaselinePhase] = []
    t = 0.0
    while t < t_max_s:
        if use_kf:
            # DGPS at 10 Hz, delivered 50 ms late, 0.02 m / 0.02 m/s noise
            while next_fix_s + 0.05 <= t + 1e-9:
                pt, vt = truth(next_fix_s)
                kf.update(PlatformMeasurement(next_fix_s, tuple(pt + rng.normal(0, 0.02, 3)),
                                              tuple(vt + rng.normal(0, 0.02, 3))))
                next_fix_s += 0.1
            est = kf.predict(t)
        else:
            est = truth_estimate(t, truth)
        cmd = ctrl.update(t, tuple(p), tuple(v), est)
        cmds.append(cmd)
        phases.append(ctrl.phase)
        v = v + (np.asarray(cmd.velocity_m_s) - v) * DT_S / TAU_S
        p = p + v * DT_S
        t += DT_S
        pt, vt = truth(t)
        if p[2] <= pt[2]:
            return Run(True, t, float(np.linalg.norm(p[:2] - pt[:2])), float(np.linalg.norm(v[:2] - vt[:2])),
                       cmds, phases)
    pt, vt = truth(t)
    return Run(False, t, float(np.linalg.norm(p[:2] - pt[:2])), float(np.linalg.norm(v[:2] - vt[:2])),
               cmds, phases)


@pytest.mark.parametrize("use_kf", [False, True], ids=["truth", "dgps_kf"])
def test_lands_on_platform_moving_at_3_m_s(use_kf: bool) -> None:
    # Given the paper's simulation-A geometry; When the baseline flies the point mass
    ctrl = PrecisionLandingBaseline()
    run = simulate(ctrl, use_kf=use_kf)
    # Then it reaches the roof on the platform, aligned and moving with it
    assert run.landed, run.t_s
    assert run.horizontal_error_m < 0.2, run.horizontal_error_m
    assert run.relative_speed_m_s < 0.3, run.relative_speed_m_s
    # and it went through the phases in order
    order = [BaselinePhase.ALIGNING, BaselinePhase.DESCENDING, BaselinePhase.FINAL_APPROACH,
             BaselinePhase.TOUCHDOWN]
    seen = [ph for i, ph in enumerate(run.phases) if i == 0 or ph is not run.phases[i - 1]]
    if use_kf:   # no estimate before the first DGPS fix arrives (50 ms)
        assert seen[0] is BaselinePhase.HOLD
        seen = seen[1:]
    assert seen == order, seen
    assert 20.0 < run.t_s < 60.0


@pytest.mark.parametrize("use_kf", [False, True], ids=["truth", "dgps_kf"])
def test_lands_on_a_turning_platform(use_kf: bool) -> None:
    # the P + velocity feed-forward law lags a turning platform (~0.15 m on a 20 m circle at 3 m/s)
    run = simulate(PrecisionLandingBaseline(), use_kf=use_kf, truth=platform_circle)
    assert run.landed
    assert run.horizontal_error_m < 0.3, run.horizontal_error_m


def test_commands_are_finite_and_respect_limits() -> None:
    cfg = PrecisionLandingConfig()
    run = simulate(PrecisionLandingBaseline(cfg))
    vel = np.array([c.velocity_m_s for c in run.commands])
    acc = np.array([c.acceleration_m_s2 for c in run.commands])
    pos = np.array([c.position_m for c in run.commands])
    assert np.all(np.isfinite(vel)) and np.all(np.isfinite(acc)) and np.all(np.isfinite(pos))
    eps = 1e-9
    assert np.max(np.linalg.norm(vel[:, :2], axis=1)) <= cfg.max_horizontal_speed_m_s + eps
    assert np.max(np.linalg.norm(acc[:, :2], axis=1)) <= cfg.max_horizontal_accel_m_s2 + eps
    assert np.max(np.abs(acc[:, 2])) <= cfg.max_vertical_accel_m_s2 + eps
    assert np.max(vel[:, 2]) <= cfg.max_climb_speed_m_s + eps
    assert np.min(vel[:, 2]) >= -cfg.descent_speed_m_s - eps
    # the velocity command is the derivative of the reference
    assert np.allclose(np.diff(vel, axis=0) / DT_S, acc[1:], atol=1e-9)


def test_does_not_descend_below_safe_height_while_not_aligned() -> None:
    # Given a vehicle low above the roof height, far from the platform
    cfg = PrecisionLandingConfig()
    ctrl = PrecisionLandingBaseline(cfg)
    run = simulate(ctrl, p0=(0.0, -20.0, ROOF_Z_M + 0.5), v0=(0.0, 0.0, 0.0), t_max_s=4.0)
    # When aligning, Then it climbs (never commands a descent) towards roof + safe height
    aligning = [c for c, ph in zip(run.commands, run.phases) if ph is BaselinePhase.ALIGNING]
    assert len(aligning) == len(run.commands)
    assert all(c.velocity_m_s[2] >= -1e-12 for c in aligning)
    assert run.commands[-1].position_m[2] > ROOF_Z_M + 1.5


def test_loses_alignment_and_stops_descending() -> None:
    ctrl = PrecisionLandingBaseline()
    est = truth_estimate(0.0)
    p_over = np.array(est.position_m) + np.array([0.0, 0.0, 5.0])
    v_with = np.array(est.velocity_m_s)
    ctrl.update(0.0, tuple(p_over), tuple(v_with), est)
    assert ctrl.phase is BaselinePhase.DESCENDING
    # platform suddenly 1 m away (beyond unalign radius 0.8 m)
    est2 = PlatformEstimate(0.02, (est.position_m[0] + 1.0, est.position_m[1], est.position_m[2]),
                            est.velocity_m_s, (0.0, 0.0, 0.0), (0.02,) * 3, True)
    ctrl.update(0.02, tuple(p_over), tuple(v_with), est2)
    assert ctrl.phase is BaselinePhase.ALIGNING


PHASE_CASES = [
    # (horizontal error m, relative speed m/s, height above roof m, expected phase from a fresh start)
    (5.0, 0.0, 10.0, BaselinePhase.ALIGNING),
    (0.2, 1.0, 10.0, BaselinePhase.ALIGNING),        # aligned but too fast relative to the platform
    (0.2, 0.2, 10.0, BaselinePhase.DESCENDING),
    (0.2, 0.2, 0.8, BaselinePhase.FINAL_APPROACH),
    (0.2, 0.2, 0.01, BaselinePhase.TOUCHDOWN),
]


@pytest.mark.parametrize("err_m,rel_m_s,height_m,phase", PHASE_CASES)
def test_phase_selection(err_m: float, rel_m_s: float, height_m: float, phase: BaselinePhase) -> None:
    est = truth_estimate(0.0)
    p = (est.position_m[0] - err_m, est.position_m[1], est.position_m[2] + height_m)
    v = (est.velocity_m_s[0] - rel_m_s, 0.0, 0.0)
    ctrl = PrecisionLandingBaseline()
    ctrl.update(0.0, p, v, est)
    assert ctrl.phase is phase


def test_invalid_platform_holds_altitude_and_stops() -> None:
    ctrl = PrecisionLandingBaseline()
    invalid = PlatformEstimate(0.0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (math.inf,) * 3, False)
    p, v = np.array([0.0, 0.0, 10.0]), np.array([4.0, 0.0, -1.0])
    cmd = ctrl.update(0.0, tuple(p), tuple(v), invalid)
    for k in range(1, 300):
        vc = np.asarray(cmd.velocity_m_s)
        v = v + (vc - v) * DT_S / TAU_S
        p = p + v * DT_S
        cmd = ctrl.update(k * DT_S, tuple(p), tuple(v), invalid)
        assert ctrl.phase is BaselinePhase.HOLD
    assert np.linalg.norm(cmd.velocity_m_s) < 0.05
    assert abs(p[2] - 10.0) < 1.0


NAN = float("nan")


@pytest.mark.parametrize("case", ["vehicle_nan", "platform_nan", "platform_inf_velocity"])
def test_never_commands_nan(case: str) -> None:
    ctrl = PrecisionLandingBaseline()
    good = truth_estimate(0.0)
    ctrl.update(0.0, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), good)
    p: Vec = (0.0, 0.0, 10.0)
    v: Vec = (0.0, 0.0, 0.0)
    est = good
    if case == "vehicle_nan":
        p = (NAN, 0.0, 10.0)
    elif case == "platform_nan":
        est = PlatformEstimate(0.02, (NAN, 7.0, 2.0), (3.0, 0.0, 0.0), (0.0,) * 3, (0.02,) * 3, True)
    else:
        est = PlatformEstimate(0.02, (50.0, 7.0, 2.0), (math.inf, 0.0, 0.0), (0.0,) * 3, (0.02,) * 3, True)
    cmd = ctrl.update(0.02, p, v, est)
    values = cmd.position_m + cmd.velocity_m_s + cmd.acceleration_m_s2
    assert all(math.isfinite(x) for x in values)
    assert ctrl.phase is BaselinePhase.HOLD


def test_time_must_not_go_backwards_and_first_state_must_be_finite() -> None:
    ctrl = PrecisionLandingBaseline()
    with pytest.raises(BaselineError):
        ctrl.update(0.0, (NAN, 0.0, 0.0), (0.0, 0.0, 0.0), truth_estimate(0.0))
    ctrl.update(1.0, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), truth_estimate(1.0))
    with pytest.raises(BaselineError):
        ctrl.update(0.5, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), truth_estimate(0.5))
    # repeated time stamp: allowed, no integration
    a = ctrl.update(1.0, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), truth_estimate(1.0))
    assert a.acceleration_m_s2 == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("kwargs", [
    {"position_gain_1_s": 0.0}, {"max_horizontal_speed_m_s": float("nan")},
    {"align_radius_m": 1.0, "unalign_radius_m": 0.5}, {"final_descent_speed_m_s": 2.0},
    {"touchdown_height_m": -0.1},
])
def test_invalid_config_raises(kwargs: dict[str, float]) -> None:
    with pytest.raises(BaselineError):
        PrecisionLandingConfig(**kwargs)
