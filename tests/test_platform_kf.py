"""Platform Kalman filter: accuracy with latency, out-of-sequence/NaN handling, gating, turning prediction."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from companion.estimation.platform_kf import (
    FusionStatus,
    PlatformKalmanFilter,
    PlatformKfConfig,
    PlatformKfError,
    PlatformMeasurement,
    PredictionModel,
    predict_constant_turn,
    process_noise,
    transition_matrix,
)

Vec = tuple[float, float, float]
Truth = Callable[[float], tuple[Vec, Vec, Vec]]

RATE_HZ = 10.0
LATENCY_S = 0.05
NOISE_POS_M = 0.02
NOISE_VEL_M_S = 0.02
DURATION_S = 30.0
WARMUP_S = 2.0


def straight(t: float) -> tuple[Vec, Vec, Vec]:
    """3 m/s along +x (plus a little +y), roof at 2 m."""
    return (50.0 + 3.0 * t, 7.0 + 0.5 * t, 2.0), (3.0, 0.5, 0.0), (0.0, 0.0, 0.0)


def circle(t: float, radius_m: float = 10.0, speed_m_s: float = 3.0) -> tuple[Vec, Vec, Vec]:
    """Counter-clockwise circle at 3 m/s, radius 10 m (centripetal 0.9 m/s^2), roof at 2 m."""
    w = speed_m_s / radius_m
    th = w * t
    p = (radius_m * math.sin(th), radius_m * (1.0 - math.cos(th)), 2.0)
    v = (speed_m_s * math.cos(th), speed_m_s * math.sin(th), 0.0)
    a = (-speed_m_s * w * math.sin(th), speed_m_s * w * math.cos(th), 0.0)
    return p, v, a


def measurements(truth: Truth, seed: int,
                 duration_s: float = DURATION_S) -> list[tuple[float, PlatformMeasurement]]:
    """(arrival_s, measurement) at RATE_HZ, measured LATENCY_S before arrival, gaussian noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(duration_s * RATE_HZ)):
        t_meas = k / RATE_HZ
        p, v, _ = truth(t_meas)
        pn = tuple(float(x) for x in np.asarray(p) + rng.normal(0.0, NOISE_POS_M, 3))
        vn = tuple(float(x) for x in np.asarray(v) + rng.normal(0.0, NOISE_VEL_M_S, 3))
        out.append((t_meas + LATENCY_S, PlatformMeasurement(t_meas, pn, vn)))  # type: ignore[arg-type]
    return out


def run_filter(truth: Truth, seed: int, compensate: bool) -> tuple[float, float]:
    """RMS position / velocity error of the estimate at each arrival time, after warm-up.

    ``compensate=False`` is the naive filter that time-stamps each fix with its arrival time.
    """
    kf = PlatformKalmanFilter()
    pos_err, vel_err = [], []
    for arrival_s, m in measurements(truth, seed):
        if not compensate:
            m = PlatformMeasurement(arrival_s, m.position_m, m.velocity_m_s)
        status = kf.update(m)
        assert status in (FusionStatus.FUSED, FusionStatus.INITIALISED)
        est = kf.predict(arrival_s)
        assert est.valid
        if arrival_s < WARMUP_S:
            continue
        p, v, _ = truth(arrival_s)
        pos_err.append(np.linalg.norm(np.subtract(est.position_m, p)))
        vel_err.append(np.linalg.norm(np.subtract(est.velocity_m_s, v)))
    return float(np.sqrt(np.mean(np.square(pos_err)))), float(np.sqrt(np.mean(np.square(vel_err))))


@pytest.mark.parametrize("name,truth", [("straight", straight), ("circle", circle)])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_accuracy_at_arrival_time_with_latency_compensation(name: str, truth: Truth, seed: int) -> None:
    # Given noisy 10 Hz fixes delivered 50 ms late; When the estimate is predicted to the arrival time
    pos_rms, vel_rms = run_filter(truth, seed, compensate=True)
    # Then it is within the requirements
    assert pos_rms < 0.05, (name, pos_rms)
    assert vel_rms < 0.1, (name, vel_rms)


@pytest.mark.parametrize("truth", [straight, circle])
def test_latency_compensation_beats_arrival_stamping(truth: Truth) -> None:
    comp_pos, _ = run_filter(truth, 7, compensate=True)
    naive_pos, _ = run_filter(truth, 7, compensate=False)
    # the naive filter lags by ~ speed * latency = 0.15 m
    assert naive_pos > 0.1
    assert comp_pos < 0.5 * naive_pos


def test_state_is_kept_at_measurement_time_and_predict_does_not_modify() -> None:
    kf = PlatformKalmanFilter()
    for _, m in measurements(straight, 0, duration_s=2.0):
        kf.update(m)
    t_state = kf.state_time_s
    assert t_state == pytest.approx(1.9)
    a = kf.predict(3.0)
    b = kf.predict(3.0)
    assert a == b
    assert kf.state_time_s == t_state
    # prediction ahead follows the constant velocity and its uncertainty grows with the horizon
    assert np.allclose(a.position_m, straight(3.0)[0], atol=0.2)
    assert kf.predict(2.0).position_std_m[0] < a.position_std_m[0] < kf.predict(5.0).position_std_m[0]


def test_out_of_order_and_duplicate_measurements_are_rejected_and_counted() -> None:
    kf = PlatformKalmanFilter()
    ms = [m for _, m in measurements(straight, 0, duration_s=1.0)]
    assert kf.update(ms[0]) is FusionStatus.INITIALISED
    assert kf.update(ms[2]) is FusionStatus.FUSED
    before = kf.predict(0.3)
    # older than the last fused
    assert kf.update(ms[1]) is FusionStatus.REJECTED_OUT_OF_ORDER
    # duplicate time stamp
    assert kf.update(ms[2]) is FusionStatus.REJECTED_OUT_OF_ORDER
    assert kf.predict(0.3) == before
    assert kf.update(ms[3]) is FusionStatus.FUSED
    assert kf.stats.rejected_out_of_order == 2
    assert kf.stats.fused == 3


NAN = float("nan")
INF = float("inf")


@pytest.mark.parametrize("t,p,v", [
    (NAN, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),
    (INF, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)),
    (1.0, (NAN, 2.0, 3.0), (0.0, 0.0, 0.0)),
    (1.0, (1.0, 2.0, INF), (0.0, 0.0, 0.0)),
    (1.0, (1.0, 2.0, 3.0), (0.0, -INF, 0.0)),
    (1.0, (1.0, 2.0, 3.0), (0.0, 0.0, NAN)),
])
def test_nonfinite_measurements_never_poison_the_state(t: float, p: Vec, v: Vec) -> None:
    kf = PlatformKalmanFilter()
    # before initialisation: rejected, still uninitialised
    assert kf.update(PlatformMeasurement(t, p, v)) is FusionStatus.REJECTED_NONFINITE
    assert not kf.initialised
    assert not kf.predict(1.0).valid
    kf.update(PlatformMeasurement(0.5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)))
    before = kf.predict(2.0)
    assert kf.update(PlatformMeasurement(t, p, v)) is FusionStatus.REJECTED_NONFINITE
    after = kf.predict(2.0)
    assert after == before
    assert all(math.isfinite(x) for x in after.position_m + after.velocity_m_s + after.acceleration_m_s2)
    assert kf.stats.rejected_nonfinite == 2


def test_dgps_jump_is_gated_then_reinitialised() -> None:
    # Given a converged filter on a straight path
    cfg = PlatformKfConfig(max_consecutive_rejections=5)
    kf = PlatformKalmanFilter(cfg)
    ms = measurements(straight, 4, duration_s=10.0)
    for _, m in ms[:50]:
        kf.update(m)
    # When the DGPS jumps by 3 m (e.g. a new base-station fix) and stays there
    jump = np.array([3.0, -2.0, 0.0])
    statuses = []
    for _, m in ms[50:60]:
        mj = PlatformMeasurement(m.measured_at_s, tuple(float(x) for x in np.add(m.position_m, jump)),  # type: ignore[arg-type]
                                 m.velocity_m_s)
        statuses.append(kf.update(mj))
    # Then the first four are rejected, the fifth re-initialises from itself, the rest are fused
    assert statuses[:4] == [FusionStatus.REJECTED_OUTLIER] * 4
    assert statuses[4] is FusionStatus.REINITIALISED
    assert statuses[5:] == [FusionStatus.FUSED] * 5
    assert kf.stats.rejected_outlier == 4
    assert kf.stats.reinitialisations == 1
    assert kf.stats.consecutive_rejections == 0
    t_end = ms[59][1].measured_at_s
    p_true = np.add(straight(t_end)[0], jump)
    assert np.linalg.norm(np.subtract(kf.predict(t_end).position_m, p_true)) < 0.1


def test_single_outlier_is_rejected_without_reinitialisation() -> None:
    kf = PlatformKalmanFilter()
    ms = measurements(straight, 5, duration_s=5.0)
    for _, m in ms[:20]:
        kf.update(m)
    m = ms[20][1]
    spike = PlatformMeasurement(m.measured_at_s, (m.position_m[0] + 1.0, m.position_m[1], m.position_m[2]),
                                m.velocity_m_s)
    assert kf.update(spike) is FusionStatus.REJECTED_OUTLIER
    assert kf.stats.consecutive_rejections == 1
    for _, m in ms[21:]:
        assert kf.update(m) is FusionStatus.FUSED
    assert kf.stats.consecutive_rejections == 0
    assert kf.stats.reinitialisations == 0


def test_predict_before_initialisation_is_invalid_and_finite() -> None:
    est = PlatformKalmanFilter().predict(3.0)
    assert not est.valid
    assert est.position_m == (0.0, 0.0, 0.0)
    assert not PlatformKalmanFilter().predict_state(3.0, 1.0).valid


def test_extrapolation_limit_marks_invalid() -> None:
    kf = PlatformKalmanFilter(PlatformKfConfig(max_extrapolation_s=5.0))
    kf.update(PlatformMeasurement(0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)))
    assert kf.predict(4.9).valid
    assert not kf.predict(5.1).valid
    assert not kf.predict_state(3.0, 2.5).valid


@pytest.mark.parametrize("horizon_s", [2.0, 2.5, 3.0])
def test_turning_predictor_beats_constant_acceleration_on_a_circle(horizon_s: float) -> None:
    # Given a filter tracking the 10 m circle at 3 m/s
    kf = PlatformKalmanFilter()
    errs: dict[PredictionModel, list[float]] = {m: [] for m in PredictionModel}
    for arrival_s, m in measurements(circle, 11, duration_s=25.0):
        kf.update(m)
        if arrival_s < WARMUP_S:
            continue
        p_true = circle(arrival_s + horizon_s)[0]
        for model in PredictionModel:
            pred = kf.predict_state(arrival_s, horizon_s, model)
            assert pred.valid and pred.model is model
            errs[model].append(float(np.linalg.norm(np.subtract(pred.position_m, p_true))))
    rms = {m: float(np.sqrt(np.mean(np.square(e)))) for m, e in errs.items()}
    # Then the circle predictor is several times better than the parabola
    assert rms[PredictionModel.CONSTANT_TURN] < 0.4, rms
    assert rms[PredictionModel.CONSTANT_TURN] < 0.3 * rms[PredictionModel.CONSTANT_ACCELERATION], rms


def test_both_predictors_agree_on_a_straight_line() -> None:
    kf = PlatformKalmanFilter()
    for _, m in measurements(straight, 12, duration_s=10.0):
        kf.update(m)
    t = 10.0
    ca = kf.predict_state(t, 3.0, PredictionModel.CONSTANT_ACCELERATION)
    ct = kf.predict_state(t, 3.0, PredictionModel.CONSTANT_TURN)
    p_true = straight(t + 3.0)[0]
    assert np.linalg.norm(np.subtract(ca.position_m, p_true)) < 0.5
    assert np.linalg.norm(np.subtract(ct.position_m, p_true)) < 0.5
    assert ca.position_m == kf.predict(t + 3.0).position_m


@pytest.mark.parametrize("ctra", [False, True])
def test_constant_turn_exact_on_noise_free_circle(ctra: bool) -> None:
    p, v, a = circle(1.0)
    for h in (0.5, 2.0, 5.0):
        pp, vv = predict_constant_turn(p, v, a, h, use_tangential_acceleration=ctra)
        pt, vt, _ = circle(1.0 + h)
        assert np.allclose(pp, pt, atol=1e-9)
        assert np.allclose(vv, vt, atol=1e-9)


@pytest.mark.parametrize("p,v,a,h,ctra,expect_p,expect_v", [
    # below min speed: parabola (either variant)
    ((0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (1.0, 0.0, 0.0), 2.0, False, (2.2, 0.0, 0.0), (2.1, 0.0, 0.0)),
    # straight acceleration, CTRA: parabola
    ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (1.0, 0.0, 0.5), 2.0, True, (6.0, 0.0, 1.0), (4.0, 0.0, 1.0)),
    # straight acceleration, CTRV: constant speed horizontally, parabola vertically
    ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (1.0, 0.0, 0.5), 2.0, False, (4.0, 0.0, 1.0), (2.0, 0.0, 1.0)),
    # CTRA deceleration stops at zero speed (no reversing): 2 m/s, -1 m/s^2 -> stops after 2 m
    ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 5.0, True, (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    # CTRV quarter circle: 1 m/s, omega = 0.5 rad/s (a = 0.5 m/s^2 to the left), h = pi s -> radius 2
    ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.5, 0.0), math.pi, False, (2.0, 2.0, 0.0), (0.0, 1.0, 0.0)),
    # turn rate clamped to 1.5 rad/s: 1 m/s with 3 m/s^2 lateral -> half circle of radius 1/1.5 in pi/1.5 s
    ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 3.0, 0.0), math.pi / 1.5, False, (0.0, 2.0 / 1.5, 0.0),
     (-1.0, 0.0, 0.0)),
])
def test_constant_turn_limits(p: Vec, v: Vec, a: Vec, h: float, ctra: bool,
                              expect_p: Vec, expect_v: Vec) -> None:
    pp, vv = predict_constant_turn(p, v, a, h, use_tangential_acceleration=ctra)
    assert np.allclose(pp, expect_p, atol=1e-9)
    assert np.allclose(vv, expect_v, atol=1e-9)


def test_model_matrices() -> None:
    f = transition_matrix(0.5)
    assert np.allclose(f @ np.array([1.0, 2.0, 4.0]), [1.0 + 1.0 + 0.5, 2.0 + 2.0, 4.0])
    q = process_noise(0.1, 2.0)
    assert np.allclose(q, q.T)
    assert np.all(np.linalg.eigvalsh(q) >= -1e-15)
    assert np.all(process_noise(-0.1, 2.0) == 0.0)


@pytest.mark.parametrize("kwargs", [
    {"jerk_psd_m2_s5": 0.0}, {"position_noise_std_m": -1.0}, {"gate_chi2": float("nan")},
    {"max_consecutive_rejections": 0}, {"max_extrapolation_s": float("inf")},
])
def test_invalid_config_raises(kwargs: dict[str, float]) -> None:
    with pytest.raises(PlatformKfError):
        PlatformKfConfig(**kwargs)  # type: ignore[arg-type]


def test_negative_horizon_raises() -> None:
    kf = PlatformKalmanFilter()
    kf.update(PlatformMeasurement(0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)))
    with pytest.raises(PlatformKfError):
        kf.predict_state(0.0, -1.0)


def _tight(t: float) -> tuple[Vec, Vec, Vec]:
    """4.5 m/s on a 4.2 m radius: 4.8 m/s^2, its vector turning at 1.07 rad/s (jerk 5.2 m/s^3), the
    hardest turn of a 5 m/s figure eight in the campaign."""
    return circle(t, radius_m=4.2, speed_m_s=4.5)


def _fuse_all(kf: PlatformKalmanFilter, ms: list[tuple[float, PlatformMeasurement]]) -> list[FusionStatus]:
    return [kf.update(m) for _, m in ms]


def test_a_hard_turn_is_tracked_not_gated() -> None:
    """The turn's jerk enters the process noise: every fix is fused. Without it (turn_jerk_time_s = 0)
    the constant-acceleration filter is overconfident, gates true fixes out and re-initialises (each
    re-initialisation stepped the hold point by up to 0.7 m/s: campaign_ab #1942)."""
    ms = measurements(_tight, 11, duration_s=20.0)
    kf = PlatformKalmanFilter()
    assert set(_fuse_all(kf, ms)[1:]) == {FusionStatus.FUSED}
    t = ms[-1][1].measured_at_s
    est, (_, v, _) = kf.predict(t), _tight(t)
    assert np.linalg.norm(np.subtract(est.velocity_m_s, v)) < 0.15
    off = PlatformKalmanFilter(PlatformKfConfig(turn_jerk_time_s=0.0))
    _fuse_all(off, ms)
    assert off.stats.rejected_outlier > 0 and off.stats.reinitialisations > 0


def test_a_jump_in_a_hard_turn_is_still_gated() -> None:
    kf = PlatformKalmanFilter()
    ms = measurements(_tight, 12, duration_s=8.0)
    _fuse_all(kf, ms[:50])
    m = ms[50][1]
    jump = PlatformMeasurement(m.measured_at_s, (m.position_m[0] + 1.0, m.position_m[1], m.position_m[2]),
                               m.velocity_m_s)
    assert kf.update(jump) is FusionStatus.REJECTED_OUTLIER
    assert set(_fuse_all(kf, ms[51:])) == {FusionStatus.FUSED}


def test_a_copy_is_independent_of_the_original() -> None:
    kf = PlatformKalmanFilter()
    kf.update(PlatformMeasurement(0.0, (1.0, 2.0, 0.0), (3.0, 0.0, 0.0)))
    kf.update(PlatformMeasurement(0.1, (1.3, 2.0, 0.0), (3.0, 0.0, 0.0)))
    snap = kf.copy()
    before = snap.predict(0.5)
    assert kf.update(PlatformMeasurement(0.2, (1.62, 2.02, 0.0), (3.1, 0.1, 0.0))) is FusionStatus.FUSED
    assert snap.state_time_s == pytest.approx(0.1) and snap.stats.fused == kf.stats.fused - 1
    assert snap.predict(0.5) == before != kf.predict(0.5)
    snap.reset()
    assert kf.initialised and not snap.initialised


def test_the_many_horizon_constant_turn_prediction_is_the_single_one() -> None:
    """predict_constant_turn_many (what the planner calls once per candidate) equals predict_constant_turn
    at every horizon: turning, straight, slow, and with the turn rate clamped."""
    from companion.estimation.platform_kf import predict_constant_turn, predict_constant_turn_many
    hs = np.linspace(-0.5, 12.0, 40)
    for p, v, a, w_max in [((1.0, 2.0, 3.0), (4.0, 1.0, 0.1), (0.3, -1.2, 0.05), 1.5),
                           ((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.5),
                           ((0.0, 0.0, 1.0), (0.2, 0.1, 0.0), (1.0, 0.5, 0.0), 1.5),
                           ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 5.0, 0.0), 1.0)]:
        pm, vm = predict_constant_turn_many(p, v, a, hs, max_turn_rate_rad_s=w_max)
        for k, h in enumerate(hs):
            ps, vs = predict_constant_turn(p, v, a, max(0.0, float(h)), max_turn_rate_rad_s=w_max)
            np.testing.assert_allclose(pm[k], ps, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(vm[k], vs, rtol=1e-9, atol=1e-9)
