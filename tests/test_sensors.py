"""Simulated sensors: exact values without noise, configured statistics with it, determinism, latency."""

from __future__ import annotations

import math
import statistics

import pytest

from companion.common.frames import euler_to_quat
from sitl import sensors as sn
from sitl.dynamics.quadrotor import initial_state, step
from sitl.sensors import SensorSuite, isa_pressure_hpa
from sitl.types import GRAVITY_M_S2, QuadrotorParams, RigidBodyState, RotorCommand

P = QuadrotorParams()


def hover_state(z: float = -10.0) -> RigidBodyState:
    return initial_state((0.0, 0.0, z), (0.0, 0.0, 0.0), 0.0, P, airborne=True)


def test_accelerometer_reads_minus_g_in_hover_exactly_without_noise():
    s = hover_state()
    cmd = RotorCommand((P.hover_rotor_speed_rad_s,) * 4)
    suite = SensorSuite(P, seed=1, noise=False)
    for k in range(100):
        s, sf = step(s, cmd, 0.001, P)
        imu = suite.imu(k * 0.001, s, sf)
    assert imu.specific_force_frd_m_s2 == pytest.approx((0.0, 0.0, -GRAVITY_M_S2), abs=1e-12)
    assert imu.angular_velocity_frd_rad_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_imu_noise_statistics():
    s = hover_state()
    sf = (0.0, 0.0, -GRAVITY_M_S2)
    suite = SensorSuite(P, seed=5, noise=True)
    samples = [suite.imu(k * 0.001, s, sf) for k in range(20000)]
    ax = [x.specific_force_frd_m_s2[0] for x in samples]
    gz = [x.angular_velocity_frd_rad_s[2] for x in samples]
    # white noise dominates over 20 s (the bias random walk adds ~0.002 * sqrt(20) = 0.009)
    assert statistics.pstdev(ax) == pytest.approx(sn.ACCEL_NOISE_M_S2, rel=0.25)
    assert statistics.pstdev(gz) == pytest.approx(sn.GYRO_NOISE_RAD_S, rel=0.25)
    # the mean carries the bias: small, of the configured order
    assert abs(statistics.fmean(gz)) < 5 * sn.GYRO_BIAS_INITIAL_RAD_S
    assert abs(statistics.fmean(ax)) < 5 * sn.ACCEL_BIAS_INITIAL_M_S2
    # the bias estimated from the first and the last second differ (random walk), but only slightly
    b0 = statistics.fmean(ax[:1000])
    b1 = statistics.fmean(ax[-1000:])
    assert abs(b1 - b0) < 0.05


def test_biases_differ_across_seeds_and_determinism():
    s = hover_state()
    sf = (0.0, 0.0, -GRAVITY_M_S2)
    seq = [(k * 0.001) for k in range(500)]
    a = SensorSuite(P, seed=11, noise=True)
    b = SensorSuite(P, seed=11, noise=True)
    c = SensorSuite(P, seed=12, noise=True)
    ra = [a.imu(t, s, sf) for t in seq] + [a.gps(0.5, s), a.baro(0.5, s), a.mag(0.5, s), a.radar(0.5, s, 0)]
    rb = [b.imu(t, s, sf) for t in seq] + [b.gps(0.5, s), b.baro(0.5, s), b.mag(0.5, s), b.radar(0.5, s, 0)]
    rc = [c.imu(t, s, sf) for t in seq]
    assert ra == rb
    assert ra[:500] != rc
    # sensors draw from independent streams: calling the baro does not change the IMU noise
    d = SensorSuite(P, seed=11, noise=True)
    d.baro(0.0, s)
    assert [d.imu(t, s, sf) for t in seq] == ra[:500]


def test_gps_latency_returns_the_state_100_ms_ago():
    suite = SensorSuite(P, seed=0, noise=False)
    v = 2.0

    def state_at(t: float) -> RigidBodyState:
        return RigidBodyState((v * t, 0.0, -10.0), (v, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                              (0.0,) * 4)

    fixes = []
    for k in range(2001):
        t = k * 0.001
        suite.imu(t, state_at(t), (0.0, 0.0, -GRAVITY_M_S2))
        if k % 100 == 0:
            fixes.append(suite.gps(t, state_at(t)))
    for fx in fixes[2:]:
        assert fx.position_ned_m[0] == pytest.approx(v * (fx.time_s - sn.GPS_LATENCY_S), abs=1e-9)
        assert fx.velocity_ned_m_s == pytest.approx((v, 0.0, 0.0))
    # with only 10 Hz calls the latency still holds
    only_gps = SensorSuite(P, seed=0, noise=False)
    fx = [only_gps.gps(k * 0.1, state_at(k * 0.1)) for k in range(10)][-1]
    assert fx.position_ned_m[0] == pytest.approx(v * 0.8, abs=1e-9)


def test_gps_noise_statistics():
    suite = SensorSuite(P, seed=2, noise=True)
    s = hover_state()
    fixes = [suite.gps(k * 0.1, s) for k in range(6000)]       # 600 s at 10 Hz
    dn = [f.position_ned_m[0] for f in fixes]
    dd = [f.position_ned_m[2] + 10.0 for f in fixes]
    dv = [f.velocity_ned_m_s[1] for f in fixes]
    exp_h = math.hypot(sn.GPS_NOISE_HORIZONTAL_M, sn.GPS_DRIFT_HORIZONTAL_M)
    exp_v = math.hypot(sn.GPS_NOISE_VERTICAL_M, sn.GPS_DRIFT_VERTICAL_M)
    assert statistics.pstdev(dn) == pytest.approx(exp_h, rel=0.3)
    assert statistics.pstdev(dd) == pytest.approx(exp_v, rel=0.3)
    assert statistics.pstdev(dv) == pytest.approx(sn.GPS_VELOCITY_NOISE_M_S, rel=0.1)


def test_baro_altitude_pressure_and_noise():
    exact = SensorSuite(P, seed=0, noise=False, home_alt_m=488.0)
    b = exact.baro(1.0, hover_state(-20.0))
    assert b.altitude_m == pytest.approx(20.0)
    assert b.pressure_hpa == pytest.approx(isa_pressure_hpa(508.0))
    # ~12 Pa per metre near the ground (hydrostatics: rho g = 1.2 * 9.81)
    dp = isa_pressure_hpa(488.0) - isa_pressure_hpa(489.0)
    assert 0.10 < dp < 0.13
    assert isa_pressure_hpa(0.0) == pytest.approx(1013.25)
    noisy = SensorSuite(P, seed=9, noise=True)
    alts = [noisy.baro(k * 0.02, hover_state(-20.0)).altitude_m for k in range(3000)]
    diffs = [b - a for a, b in zip(alts, alts[1:], strict=False)]
    # sample-to-sample differences see the white noise only (sqrt(2) * sigma)
    assert statistics.pstdev(diffs) == pytest.approx(math.sqrt(2) * sn.BARO_NOISE_M, rel=0.15)


def test_mag_rotates_earth_field_into_body():
    suite = SensorSuite(P, seed=0, noise=False)
    s = RigidBodyState((0.0, 0.0, -5.0), (0.0, 0.0, 0.0), euler_to_quat(0.0, 0.0, math.pi / 2),
                       (0.0, 0.0, 0.0), (0.0,) * 4)
    bx, by, bz = suite.mag(0.0, s).field_frd_gauss
    n, e, d = sn.EARTH_FIELD_NED_GAUSS
    # facing east: north lies to the vehicle's left (-y), east ahead (+x)
    assert (bx, by, bz) == pytest.approx((e, -n, d), abs=1e-12)


def test_radar_over_roof_ground_and_tilted():
    suite = SensorSuite(P, seed=0, noise=False)
    s = hover_state(-12.0)
    assert suite.radar(0.0, s, 0.0).distance_m == pytest.approx(12.0)
    assert suite.radar(0.0, s, 2.0).distance_m == pytest.approx(10.0)      # over a 2 m roof
    tilt = math.radians(20.0)
    st = RigidBodyState((0.0, 0.0, -12.0), (0.0, 0.0, 0.0), euler_to_quat(tilt, 0.0, 0.3), (0.0, 0.0, 0.0),
                        (0.0,) * 4)
    assert suite.radar(0.0, st, 2.0).distance_m == pytest.approx(10.0 / math.cos(tilt))
    assert math.isnan(suite.radar(0.0, hover_state(-80.0), 0.0).distance_m)   # beyond 50 m
    assert math.isnan(suite.radar(0.0, hover_state(-2.02), 2.0).distance_m)   # closer than 5 cm
    noisy = SensorSuite(P, seed=3, noise=True)
    d = [noisy.radar(k * 0.02, s, 2.0).distance_m for k in range(4000)]
    assert statistics.pstdev(d) == pytest.approx(sn.RADAR_NOISE_M, rel=0.1)
    assert statistics.fmean(d) == pytest.approx(10.0, abs=0.002)
