"""StateEstimator (sensors only) and the cheap filters it and the INDI loops use."""

from __future__ import annotations

import math
import time

import pytest

from sitl.autopilot.estimator import StateEstimator
from sitl.autopilot.filters import Butterworth2, FirstOrderLag, RateLimiter, butterworth2_coefficients
from sitl.sensors import SensorSuite
from sitl.types import QuadrotorParams, RigidBodyState

P = QuadrotorParams()


# ---------------------------------------------------------------------------- filters
def test_butterworth_dc_gain_and_cutoff_attenuation():
    b0, b1, b2, a1, a2 = butterworth2_coefficients(10.0, 1000.0)
    assert (b0 + b1 + b2) / (1.0 + a1 + a2) == pytest.approx(1.0, abs=1e-12)
    f = Butterworth2(10.0, 1000.0, 1)
    amp = 0.0
    for k in range(4000):
        y = f.update((math.sin(2 * math.pi * 10.0 * k / 1000.0),))[0]
        if k > 2000:
            amp = max(amp, abs(y))
    assert amp == pytest.approx(1.0 / math.sqrt(2.0), abs=0.01)      # -3 dB at the cutoff


def test_butterworth_reset_is_steady_state_and_update3_matches_update():
    f = Butterworth2(5.0, 1000.0, 3, (1.0, -2.0, 3.0))
    assert f.update3(1.0, -2.0, 3.0) == pytest.approx((1.0, -2.0, 3.0), abs=1e-12)
    g1, g2 = Butterworth2(5.0, 1000.0, 3), Butterworth2(5.0, 1000.0, 3)
    for k in range(50):
        x = (math.sin(k), math.cos(k), k * 0.1)
        assert g1.update3(*x) == pytest.approx(g2.update(x), abs=1e-15)
    with pytest.raises(ValueError):
        Butterworth2(600.0, 1000.0)


def test_first_order_lag_step_and_rate_limiter():
    lag = FirstOrderLag(0.02, 0.001, 2)
    for _ in range(20):
        y = lag.update((1.0, -1.0))
    assert y[0] == pytest.approx(1.0 - math.exp(-1.0), rel=1e-9)
    assert y[1] == pytest.approx(-(1.0 - math.exp(-1.0)), rel=1e-9)
    rl = RateLimiter(2.0, 1)
    assert rl.update((10.0,), 0.5)[0] == pytest.approx(1.0)
    assert rl.update((1.2,), 0.5)[0] == pytest.approx(1.2)


# ---------------------------------------------------------------------------- estimator
def _run_kinematic(velocity_ned_m_s, seed, seconds=15.0, noise=True, gps_delay_s=0.1,
                   accel_ned_m_s2=(0.0, 0.0, 0.0)):
    """Estimator on an analytic trajectory (level, constant acceleration); returns (pos_rms, att_rms_deg)."""
    sensors = SensorSuite(P, seed, noise)
    est = StateEstimator(gps_delay_s=gps_delay_s)
    q = (1.0, 0.0, 0.0, 0.0)
    p0 = (0.0, 0.0, -20.0)
    est.reset(0.0, p0, velocity_ned_m_s, q)
    se = sa = 0.0
    n = int(seconds * 1000)
    ax, ay, az = accel_ned_m_s2
    sf = (ax, ay, az - 9.80665)
    for k in range(n):
        t = k * 0.001
        pos = tuple(p0[i] + velocity_ned_m_s[i] * t + 0.5 * accel_ned_m_s2[i] * t * t for i in range(3))
        vel = tuple(velocity_ned_m_s[i] + accel_ned_m_s2[i] * t for i in range(3))
        st = RigidBodyState(pos, vel, q, (0.0, 0.0, 0.0), (500.0,) * 4)
        est.update_imu(sensors.imu(t, st, sf))
        if k % 100 == 0:
            est.update_gps(sensors.gps(t, st))
        if k % 20 == 0:
            est.update_baro(sensors.baro(t, st))
            est.update_mag(sensors.mag(t, st))
        elif k % 20 == 10:
            est.update_range(sensors.radar(t, st, 0.0))
        e = est.estimate()
        se += sum((e.position_ned_m[i] - pos[i]) ** 2 for i in range(3))
        d = abs(sum(a * b for a, b in zip(q, e.attitude_q)))
        sa += math.degrees(2.0 * math.acos(min(1.0, d))) ** 2
    return math.sqrt(se / n), math.sqrt(sa / n)


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("velocity", [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0)])
def test_noisy_sensors_hover_and_3m_s_flight(seed, velocity):
    pos_rms, att_rms = _run_kinematic(velocity, seed)
    assert pos_rms < 0.2
    assert att_rms < 1.0


def test_exact_without_noise_even_with_gps_latency():
    pos_rms, att_rms = _run_kinematic((3.0, 1.0, 0.0), 1, seconds=5.0, noise=False,
                                      accel_ned_m_s2=(0.5, 0.0, 0.0))
    # the only error left: the tilt correction's kinematic acceleration comes from the (delayed,
    # low-passed) GPS velocity derivative, so an acceleration onset tilts the estimate a little
    assert pos_rms < 0.03
    assert att_rms < 0.6


def test_gps_latency_compensation_matters():
    """Fusing the 100 ms-old fix as if it were current biases the estimate of an accelerating vehicle."""
    ok, _ = _run_kinematic((1.0, 0.0, 0.0), 1, seconds=6.0, noise=False, accel_ned_m_s2=(1.0, 0.0, 0.0))
    bad, _ = _run_kinematic((1.0, 0.0, 0.0), 1, seconds=6.0, noise=False, gps_delay_s=0.0,
                            accel_ned_m_s2=(1.0, 0.0, 0.0))
    assert ok < 0.03
    assert bad > 3.0 * ok


def test_radar_height_above_surface_and_cost():
    sensors = SensorSuite(P, 4, True)
    est = StateEstimator()
    st = RigidBodyState((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                        (500.0,) * 4)
    est.reset(0.0, st.position_ned_m, st.velocity_ned_m_s, st.attitude_q)
    assert math.isnan(est.estimate().height_above_surface_m)
    imu = sensors.imu(0.001, st, (0.0, 0.0, -9.80665))
    est.update_imu(imu)
    est.update_range(sensors.radar(0.001, st, 1.0))           # over a 1 m roof
    assert est.estimate().height_above_surface_m == pytest.approx(2.0, abs=0.05)
    # cheap: a few microseconds per IMU update
    samples = [sensors.imu(0.002 + k * 0.001, st, (0.0, 0.0, -9.80665)) for k in range(5000)]
    t0 = time.perf_counter()
    for s in samples:
        est.update_imu(s)
    per_us = (time.perf_counter() - t0) / len(samples) * 1e6
    assert per_us < 40.0
