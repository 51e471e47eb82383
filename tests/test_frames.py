"""Frame conversions (companion/common/frames.py) and the clock."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from companion.common.clock import SimClock, WallClock
from companion.common.frames import (
    enu_to_ned,
    euler_to_quat,
    geodetic_to_ned,
    ned_to_enu,
    ned_to_geodetic,
    quat_rotate,
    quat_rotate_inverse,
    quat_to_euler,
)


def test_enu_ned_axes() -> None:
    assert enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert ned_to_enu(enu_to_ned((1.0, 2.0, 3.0))) == (1.0, 2.0, 3.0)


def test_geodetic_round_trip_and_scale() -> None:
    home = (47.397742, 8.545594, 488.0)
    p = (123.4, -56.7, -20.0)
    lat, lon, alt = ned_to_geodetic(p, *home)
    assert alt == pytest.approx(508.0)
    assert lat > home[0] and lon < home[1]
    back = geodetic_to_ned(lat, lon, alt, *home)
    assert np.allclose(back, p, atol=1e-6)
    # one degree of latitude is ~111 km
    n = geodetic_to_ned(home[0] + 1e-3, home[1], home[2], *home)[0]
    assert n == pytest.approx(111.3, rel=2e-3)


def _rotmat(q: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_euler_quat_round_trip_and_rotation() -> None:
    rng = random.Random(3)
    for _ in range(200):
        r, p, y = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        q = euler_to_quat(r, p, y)
        assert np.allclose(quat_to_euler(q), (r, p, y), atol=1e-9)
        v = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
        assert np.allclose(quat_rotate(q, v), _rotmat(q) @ np.array(v), atol=1e-12)
        assert np.allclose(quat_rotate_inverse(q, quat_rotate(q, v)), v, atol=1e-12)


def test_yaw_is_heading_from_north() -> None:
    q = euler_to_quat(0.0, 0.0, math.pi / 2)   # nose east
    assert np.allclose(quat_rotate(q, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), atol=1e-12)


def test_sim_clock_is_monotonic() -> None:
    c = SimClock()
    c.advance(0.5)
    c.sleep_until(1.0)
    assert c.now() == 1.0
    c.sleep_until(0.2)            # never goes back
    assert c.now() == 1.0
    with pytest.raises(ValueError):
        c.set(0.5)


def test_wall_clock_sleeps() -> None:
    c = WallClock()
    t0 = c.now()
    c.sleep_until(t0 + 0.02)
    assert c.now() >= t0 + 0.02
