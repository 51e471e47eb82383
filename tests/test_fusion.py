"""Vision + DGPS platform fusion: accuracy gain, outlier/decoy rejection, out-of-order, marker loss."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation.fusion import FusionConfig, FusionError, PlatformFusion
from companion.estimation.platform_kf import FusionStatus, PlatformKalmanFilter

BIAS = np.array([0.4, -0.3, 0.05])     # vehicle GPS error: vision fixes carry it, DGPS does not


def _truth(t: float) -> np.ndarray:
    return np.array([2.0 * t, 5.0 + 0.5 * t, 1.5])


V_TRUE = np.array([2.0, 0.5, 0.0])


def _events(seed: int, t_end: float, vision_until: float = math.inf, outliers: bool = True
            ) -> tuple[list[tuple[float, str, float, np.ndarray, np.ndarray]], int]:
    """(arrival, kind, measured_at, position, payload) by arrival; and the number of bad vision fixes."""
    rng = np.random.default_rng(seed)
    ev = []
    n_bad = 0
    for k in range(int(t_end * 10)):
        t = 0.1 * k
        pos = _truth(t) + rng.normal(0, 0.02, 3)
        vel = V_TRUE + rng.normal(0, 0.02, 3)
        ev.append((t + 0.05 + rng.uniform(0, 0.03), "dgps", t, pos, vel))
    for k in range(int(t_end * 30)):
        t = k / 30.0
        if t >= vision_until or t < 1.0:
            continue
        std = np.array([0.05, 0.05, 0.08])
        pos = _truth(t) + BIAS + rng.normal(0, 1, 3) * std
        if outliers and rng.uniform() < 0.03:
            pos = pos + rng.choice([-1, 1], 3) * rng.uniform(1.0, 3.0, 3)
            n_bad += 1
        elif outliers and 8.0 <= t < 8.4:              # a decoy: consistent 2 m jump for 12 frames
            pos = pos + np.array([2.0, 0.0, 0.0])
            n_bad += 1
        ev.append((t + 1 / 30 + rng.uniform(0, 0.01), "vision", t, pos, std))
    ev.sort(key=lambda e: e[0])
    return ev, n_bad


def _run(fusion: PlatformFusion, events: list, use_vision: bool = True
         ) -> tuple[list[float], list[np.ndarray], list[str]]:
    times, ests, statuses = [], [], []
    for arrival, kind, t, pos, pay in events:
        if kind == "dgps":
            statuses.append(fusion.add_dgps(t, pos, pay).value)
        elif use_vision:
            statuses.append(fusion.add_vision(t, pos, pay).value)
        e = fusion.estimate(arrival)
        times.append(arrival)
        ests.append(np.asarray(e.position_m))
    return times, ests, statuses


def test_vision_improves_relative_accuracy_and_rejects_outliers() -> None:
    events, n_bad = _events(1, 15.0)
    fused = PlatformFusion()
    t, est, _ = _run(fused, events)
    dg = PlatformFusion()
    t2, est2, _ = _run(dg, events, use_vision=False)
    sel = [i for i, x in enumerate(t) if x > 3.0]
    ref = [_truth(t[i]) + BIAS for i in sel]     # what the landing needs: platform in the vehicle's frame
    err_f = np.array([np.linalg.norm(est[i] - r) for i, r in zip(sel, ref)])
    err_d = np.array([np.linalg.norm(est2[i] - r) for i, r in zip(sel, ref)])
    assert np.sqrt(np.mean(err_f ** 2)) < 0.1 < 0.3 * np.sqrt(np.mean(err_d ** 2))
    assert err_f.max() < 0.35                          # outliers and the decoy did not pull the estimate
    st = fused.stats
    assert st.vision.received == sum(1 for e in events if e[1] == "vision")
    assert st.vision_rejected >= 0.9 * n_bad and st.vision.rejected_outlier <= n_bad + 5
    assert st.vision_fixes > 300 and st.dgps_fixes > 100
    assert st.replays > 0                              # out-of-order arrivals were replayed, not dropped
    assert st.vision.rejected_too_old == 0 and st.dgps.rejected_too_old == 0
    assert st.dgps.last_fused_s == pytest.approx(14.9) and st.vision.last_fused_s <= 15.0
    assert fused.vision_active(15.0) and not dg.vision_active(15.0)


def test_marker_loss_dgps_continues_smoothly() -> None:
    events, _ = _events(2, 20.0, vision_until=10.0, outliers=False)
    fusion = PlatformFusion()
    t, est, _ = _run(fusion, events)
    arr = np.asarray(est)
    tt = np.asarray(t)
    after = tt > 10.0
    # continuity: steps of the estimate minus the platform motion stay small across the loss
    steps = np.linalg.norm(np.diff(arr, axis=0) - np.diff(tt)[:, None] * V_TRUE, axis=1)
    window = (tt[1:] > 9.5) & (tt[1:] < 14.0)
    assert steps[window].max() < 0.05
    # ... and it drifts gradually (no jump) towards the DGPS (absolute) position afterwards
    def dgps_offset(lo: float, hi: float) -> float:
        sel = (tt > lo) & (tt < hi)
        return float(np.linalg.norm(arr[sel] - np.array([_truth(x) for x in tt[sel]]), axis=1).mean())
    assert dgps_offset(9.0, 10.0) == pytest.approx(float(np.linalg.norm(BIAS)), abs=0.08)   # vision frame
    assert dgps_offset(18.0, 20.0) < 0.6 * float(np.linalg.norm(BIAS))
    assert not fusion.vision_active(12.0) and fusion.estimate(20.0).valid
    assert after.any()


def test_late_fix_is_replayed_in_time_order() -> None:
    a, b = PlatformFusion(), PlatformFusion()
    fixes = [(0.0, "d"), (0.1, "d"), (0.133, "v"), (0.2, "d"), (0.166, "v"), (0.3, "d"), (0.233, "v")]
    for f, order in ((a, fixes), (b, sorted(fixes))):
        for t, kind in order:
            p = _truth(t)
            if kind == "d":
                f.add_dgps(t, p, V_TRUE)
            else:
                f.add_vision(t, p + 0.01, (0.05, 0.05, 0.05))
    ea, eb = a.estimate(0.35), b.estimate(0.35)
    assert ea.position_m == pytest.approx(eb.position_m, abs=1e-12)
    assert a.stats.replays == 2 and b.stats.replays == 0
    assert a.stats.vision_fixes == b.stats.vision_fixes == 3
    # older than the replay window -> refused, counted
    assert a.add_vision(-1.0, _truth(0.0), (0.05, 0.05, 0.05)) is FusionStatus.REJECTED_OUT_OF_ORDER
    assert a.stats.vision.rejected_too_old == 1


def test_bad_inputs_counted_not_raised() -> None:
    f = PlatformFusion()
    assert f.add_vision(math.nan, (0, 0, 0), (0.1, 0.1, 0.1)) is FusionStatus.REJECTED_NONFINITE
    assert f.add_dgps(0.0, (0, math.inf, 0), (0, 0, 0)) is FusionStatus.REJECTED_NONFINITE
    assert f.add_vision(0.0, (0, 0), (0.1, 0.1, 0.1)) is FusionStatus.REJECTED_NONFINITE
    assert not f.estimate(0.0).valid
    assert f.add_vision(0.0, (1.0, 2.0, 3.0), (0.05, 0.05, 0.05)) is FusionStatus.INITIALISED
    assert f.estimate(0.0).position_m == pytest.approx((1.0, 2.0, 3.0))
    st = f.stats
    assert st.vision.rejected_nonfinite == 2 and st.dgps.rejected_nonfinite == 1 and st.vision_fixes == 1
    with pytest.raises(FusionError):
        FusionConfig(dgps_position_std_m=0.0)


def test_kf_update_position_gate_and_equal_time() -> None:
    kf = PlatformKalmanFilter()
    assert kf.update_position(1.0, (0, 0, 0), (0.05, 0.05, 0.05)) is FusionStatus.INITIALISED
    assert kf.update_position(1.0, (0.01, 0, 0), (0.05, 0.05, 0.05)) is FusionStatus.FUSED     # same instant
    assert kf.update_position(0.9, (0, 0, 0), (0.05, 0.05, 0.05)) is FusionStatus.REJECTED_OUT_OF_ORDER
    for _ in range(10):   # a decoy never re-initialises by default
        assert kf.update_position(1.05, (3, 0, 0), (0.05, 0.05, 0.05)) is FusionStatus.REJECTED_OUTLIER
    assert kf.stats.reinitialisations == 0 and kf.stats.consecutive_rejections == 0
    statuses = [kf.update_position(1.1 + 0.01 * i, (3, 0, 0), (0.05, 0.05, 0.05),
                                   count_towards_reinitialisation=True) for i in range(5)]
    assert statuses[-1] is FusionStatus.REINITIALISED
    assert kf.predict(1.14).position_m[0] == pytest.approx(3.0, abs=1e-6)
    assert kf.update_position(2.0, (0, 0, 0), (0.0, 0.1, 0.1)) is FusionStatus.REJECTED_NONFINITE
