"""Platform paths (speed, shape, closure, frames) and the platform DGPS (rate, latency, noise)."""

from __future__ import annotations

import math
import statistics
from dataclasses import replace

import pytest

from sitl.platform import DgpsModel, PlatformError, PlatformPath, heading_rate_rad_s
from sitl.scenario import PlatformSpec

BASE = PlatformSpec(path="straight", initial_position_m=(50.0, 7.0, 2.0), speed_m_s=3.0, heading_deg=0.0,
                    size_m=20.0, roof_size_m=(2.0, 1.5), dgps_rate_hz=10.0, dgps_latency_s=0.05,
                    dgps_noise_m=0.02, dgps_velocity_noise_m_s=0.02)


def spec(**kw) -> PlatformSpec:
    return replace(BASE, **kw)


def fd_speed(path: PlatformPath, t: float, h: float = 1e-3) -> float:
    a, b = path.state(t - h).position_ned_m, path.state(t + h).position_ned_m
    return math.dist(a, b) / (2 * h)


def test_straight_along_scenario_x_is_east_in_ned():
    p = PlatformPath(BASE)
    s0, s10 = p.state(0.0), p.state(10.0)
    assert s0.position_ned_m == pytest.approx((7.0, 50.0, -2.0))        # roof at NED z = -h
    assert s10.position_ned_m == pytest.approx((7.0, 80.0, -2.0))
    assert s10.velocity_ned_m_s == pytest.approx((0.0, 3.0, 0.0))
    assert s10.heading_rad == pytest.approx(math.pi / 2)                 # scenario +x = east
    assert fd_speed(p, 4.0) == pytest.approx(3.0, rel=1e-9)
    north = PlatformPath(spec(heading_deg=90.0)).state(2.0)              # scenario +y = north
    assert north.position_ned_m == pytest.approx((13.0, 50.0, -2.0))
    assert north.heading_rad == pytest.approx(0.0, abs=1e-12)


def test_circle_radius_speed_and_left_turn():
    radius = 15.0
    p = PlatformPath(spec(path="circle", size_m=radius, speed_m_s=5.0))
    # scenario heading +x (east); turning left (CCW from above): centre is north of the start
    centre_ned = (7.0 + radius, 50.0)
    period = 2 * math.pi * radius / 5.0
    for k in range(50):
        t = k * period / 50 + 0.1
        st = p.state(t)
        r = math.dist(st.position_ned_m[:2], centre_ned)
        assert r == pytest.approx(radius, rel=1e-9)
        assert math.hypot(*st.velocity_ned_m_s) == pytest.approx(5.0, rel=1e-9)
        assert fd_speed(p, t) == pytest.approx(5.0, rel=1e-5)
        assert math.hypot(*st.acceleration_ned_m_s2) == pytest.approx(25.0 / radius, rel=1e-9)
        assert st.position_ned_m[2] == -2.0
    # after a quarter turn the platform has moved east and north and heads north
    q = p.state(period / 4)
    assert q.position_ned_m[:2] == pytest.approx((7.0 + radius, 50.0 + radius))
    assert q.heading_rad == pytest.approx(0.0, abs=1e-9)
    # CCW in ENU is a negative (anticlockwise) heading rate in NED
    assert heading_rate_rad_s(q) == pytest.approx(-5.0 / radius)
    assert p.state(period).position_ned_m == pytest.approx(p.state(0.0).position_ned_m, abs=1e-9)


def test_figure_eight_constant_speed_closed_and_starts_along_heading():
    v = 4.0
    p = PlatformPath(spec(path="figure_eight", size_m=20.0, speed_m_s=v, heading_deg=30.0))
    lap = p.loop_length_m / v
    s0 = p.state(0.0)
    assert s0.position_ned_m == pytest.approx((7.0, 50.0, -2.0), abs=1e-9)
    heading_ned = math.pi / 2 - math.radians(30.0)
    assert s0.heading_rad == pytest.approx(heading_ned, abs=1e-9)
    speeds, extents = [], []
    for k in range(400):
        t = 0.01 + k * lap / 400
        speeds.append(fd_speed(p, t))
        st = p.state(t)
        assert math.hypot(*st.velocity_ned_m_s) == pytest.approx(v, rel=1e-9)
        extents.append(st.position_ned_m[:2])
    assert max(abs(s / v - 1.0) for s in speeds) < 0.01
    assert p.state(lap).position_ned_m == pytest.approx(s0.position_ned_m, abs=1e-6)
    assert p.state(2.5 * lap).position_ned_m == pytest.approx(p.state(0.5 * lap).position_ned_m, abs=1e-6)
    span = max(math.dist(a, b) for a in extents[::10] for b in extents[::10])
    assert 35.0 < span < 45.0                         # extent 2 * size_m along the heading
    # acceleration matches the finite difference of the velocity
    t, h = 3.3, 1e-4
    a_fd = [(x - y) / (2 * h) for x, y in zip(p.state(t + h).velocity_ned_m_s,
                                               p.state(t - h).velocity_ned_m_s, strict=True)]
    assert p.state(t).acceleration_ned_m_s2 == pytest.approx(a_fd, abs=1e-4)


def test_stationary_and_bad_path():
    p = PlatformPath(spec(path="stationary", speed_m_s=3.0))
    assert p.state(100.0).position_ned_m == p.state(0.0).position_ned_m
    assert p.state(100.0).velocity_ned_m_s == (0.0, 0.0, 0.0)
    with pytest.raises(PlatformError):
        PlatformPath(spec(path="zigzag"))


def test_dgps_rate_and_latency_without_noise():
    d = DgpsModel(BASE, seed=1, noise=False)
    truth = PlatformPath(BASE)
    got = []
    for k in range(3001):                     # 3 s at 1 kHz
        t = k * 0.001
        s = d.sample(t)
        if s is not None:
            got.append((t, s))
    assert len(got) == 30                     # 10 Hz; the first delivered at t = latency
    assert got[0][0] == pytest.approx(0.05) and got[0][1].measured_at_s == pytest.approx(0.0)
    for t, s in got:
        assert t - s.measured_at_s == pytest.approx(0.05, abs=1.5e-3)
        assert s.position_ned_m == pytest.approx(truth.state(s.measured_at_s).position_ned_m, abs=1e-12)
    gaps = [b[1].measured_at_s - a[1].measured_at_s for a, b in zip(got, got[1:], strict=False)]
    assert gaps == pytest.approx([0.1] * len(gaps))


def test_dgps_noise_statistics_and_determinism():
    sp = spec(dgps_noise_m=0.1, dgps_velocity_noise_m_s=0.05, dgps_latency_s=0.0, dgps_rate_hz=100.0)
    truth = PlatformPath(sp)
    d1, d2 = DgpsModel(sp, seed=3, noise=True), DgpsModel(sp, seed=3, noise=True)
    errs, verrs = [], []
    for k in range(5000):
        t = k * 0.01
        s1, s2 = d1.sample(t), d2.sample(t)
        assert s1 == s2
        ts = truth.state(s1.measured_at_s)
        errs.append(s1.position_ned_m[0] - ts.position_ned_m[0])
        verrs.append(s1.velocity_ned_m_s[1] - ts.velocity_ned_m_s[1])
    assert statistics.pstdev(errs) == pytest.approx(0.1, rel=0.1)
    assert statistics.pstdev(verrs) == pytest.approx(0.05, rel=0.1)
    assert abs(statistics.fmean(errs)) < 0.01
    d3 = DgpsModel(sp, seed=4, noise=True)
    assert d3.sample(0.0) != DgpsModel(sp, seed=3, noise=True).sample(0.0)
