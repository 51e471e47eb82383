"""Cheap discrete filters for the IMU-rate autopilot loops (plain Python floats, no numpy).

* ``Butterworth2``: 2nd-order Butterworth low-pass on ``n`` channels (bilinear transform with
  pre-warping, direct form II transposed). Paparazzi/Crazyflie INDI filter the gyro, the NED
  accelerometer and the actuator model with this same filter so that the signals stay in sync.
* ``FirstOrderLag``: discrete first-order actuator model ``y += alpha (u - y)`` with
  ``alpha = 1 - exp(-dt / tau)`` (exact for a zero-order-held input).
* ``RateLimiter``: slew-rate limit per channel.

All of them keep their state in Python lists of floats and return tuples; ``update`` takes a
sequence with exactly ``n`` values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

_SQRT2 = math.sqrt(2.0)


def butterworth2_coefficients(cutoff_hz: float, sample_rate_hz: float) -> tuple[float, float, float,
                                                                                 float, float]:
    """(b0, b1, b2, a1, a2) of a 2nd-order Butterworth low-pass (a0 = 1), unity DC gain.

    Raises ValueError unless 0 < cutoff_hz < sample_rate_hz / 2.
    """
    if not (0.0 < cutoff_hz < 0.5 * sample_rate_hz):
        raise ValueError(f"Butterworth cutoff {cutoff_hz} Hz must be in (0, {0.5 * sample_rate_hz}) Hz")
    k = math.tan(math.pi * cutoff_hz / sample_rate_hz)
    kk = k * k
    norm = 1.0 / (1.0 + _SQRT2 * k + kk)
    b0 = kk * norm
    return b0, 2.0 * b0, b0, 2.0 * (kk - 1.0) * norm, (1.0 - _SQRT2 * k + kk) * norm



def channel_values(value: Sequence[float] | float, n: int) -> list[float]:
    """A scalar broadcast to ``n`` channels, or ``n`` values checked for length."""
    vals = [float(value)] * n if isinstance(value, (int, float)) else [float(v) for v in value]
    if len(vals) != n:
        raise ValueError(f"expected {n} values, got {len(vals)}")
    return vals

class Butterworth2:
    """2nd-order Butterworth low-pass on ``n`` channels.

    cutoff_hz: -3 dB frequency in Hz; sample_rate_hz: rate at which ``update`` is called, in Hz.
    The output has the units of the input.
    """

    __slots__ = ("cutoff_hz", "sample_rate_hz", "n", "_b0", "_b1", "_b2", "_a1", "_a2", "_z1", "_z2",
                 "_y")

    def __init__(self, cutoff_hz: float, sample_rate_hz: float, n: int = 1,
                 initial: Sequence[float] | float = 0.0) -> None:
        self.cutoff_hz = float(cutoff_hz)
        self.sample_rate_hz = float(sample_rate_hz)
        self.n = int(n)
        self._b0, self._b1, self._b2, self._a1, self._a2 = butterworth2_coefficients(cutoff_hz,
                                                                                      sample_rate_hz)
        self._z1 = [0.0] * self.n
        self._z2 = [0.0] * self.n
        self._y = [0.0] * self.n
        self.reset(initial)

    def reset(self, value: Sequence[float] | float = 0.0) -> None:
        """Set the filter to the steady state of a constant input ``value`` (scalar: all channels)."""
        for i, v in enumerate(channel_values(value, self.n)):
            self._z2[i] = (self._b2 - self._a2) * v
            self._z1[i] = (self._b1 - self._a1) * v + self._z2[i]
            self._y[i] = v

    def update(self, x: Sequence[float]) -> tuple[float, ...]:
        """Filter one sample per channel; returns the new outputs."""
        b0, b1, b2, a1, a2 = self._b0, self._b1, self._b2, self._a1, self._a2
        z1, z2, yv = self._z1, self._z2, self._y
        for i in range(self.n):
            xi = x[i]
            y = b0 * xi + z1[i]
            z1[i] = b1 * xi - a1 * y + z2[i]
            z2[i] = b2 * xi - a2 * y
            yv[i] = y
        return tuple(yv)

    def update3(self, x0: float, x1: float, x2: float) -> tuple[float, float, float]:
        """Unrolled ``update`` for a 3-channel filter (the hot path: gyro, accelerometer)."""
        b0, b1, b2, a1, a2 = self._b0, self._b1, self._b2, self._a1, self._a2
        z1, z2 = self._z1, self._z2
        y0 = b0 * x0 + z1[0]
        z1[0] = b1 * x0 - a1 * y0 + z2[0]
        z2[0] = b2 * x0 - a2 * y0
        y1 = b0 * x1 + z1[1]
        z1[1] = b1 * x1 - a1 * y1 + z2[1]
        z2[1] = b2 * x1 - a2 * y1
        y2 = b0 * x2 + z1[2]
        z1[2] = b1 * x2 - a1 * y2 + z2[2]
        z2[2] = b2 * x2 - a2 * y2
        yv = self._y
        yv[0] = y0
        yv[1] = y1
        yv[2] = y2
        return y0, y1, y2

    def update4(self, x0: float, x1: float, x2: float, x3: float) -> tuple[float, float, float, float]:
        """Unrolled ``update`` for a 4-channel filter (the hot path: the INDI actuator model)."""
        b0, b1, b2, a1, a2 = self._b0, self._b1, self._b2, self._a1, self._a2
        z1, z2 = self._z1, self._z2
        y0 = b0 * x0 + z1[0]
        z1[0] = b1 * x0 - a1 * y0 + z2[0]
        z2[0] = b2 * x0 - a2 * y0
        y1 = b0 * x1 + z1[1]
        z1[1] = b1 * x1 - a1 * y1 + z2[1]
        z2[1] = b2 * x1 - a2 * y1
        y2 = b0 * x2 + z1[2]
        z1[2] = b1 * x2 - a1 * y2 + z2[2]
        z2[2] = b2 * x2 - a2 * y2
        y3 = b0 * x3 + z1[3]
        z1[3] = b1 * x3 - a1 * y3 + z2[3]
        z2[3] = b2 * x3 - a2 * y3
        yv = self._y
        yv[0] = y0
        yv[1] = y1
        yv[2] = y2
        yv[3] = y3
        return y0, y1, y2, y3

    @property
    def output(self) -> tuple[float, ...]:
        return tuple(self._y)


class FirstOrderLag:
    """First-order lag ``y' = (u - y) / tau`` discretised exactly for a held input.

    time_constant_s: tau in s; sample_time_s: dt in s between ``update`` calls.
    """

    __slots__ = ("alpha", "n", "_y")

    def __init__(self, time_constant_s: float, sample_time_s: float, n: int = 1,
                 initial: Sequence[float] | float = 0.0) -> None:
        if time_constant_s < 0.0 or sample_time_s <= 0.0:
            raise ValueError("time constant must be >= 0 and sample time > 0")
        self.alpha = 1.0 if time_constant_s == 0.0 else 1.0 - math.exp(-sample_time_s / time_constant_s)
        self.n = int(n)
        self._y = [0.0] * self.n
        self.reset(initial)

    def reset(self, value: Sequence[float] | float = 0.0) -> None:
        self._y[:] = channel_values(value, self.n)

    def update(self, u: Sequence[float]) -> tuple[float, ...]:
        a = self.alpha
        y = self._y
        for i in range(self.n):
            y[i] += a * (u[i] - y[i])
        return tuple(y)

    @property
    def output(self) -> tuple[float, ...]:
        return tuple(self._y)


class RateLimiter:
    """Limit the rate of change of each channel to ``max_rate_per_s`` (units of the input per s)."""

    __slots__ = ("max_rate_per_s", "n", "_y")

    def __init__(self, max_rate_per_s: float, n: int = 1, initial: Sequence[float] | float = 0.0) -> None:
        if max_rate_per_s <= 0.0:
            raise ValueError("max_rate_per_s must be > 0")
        self.max_rate_per_s = float(max_rate_per_s)
        self.n = int(n)
        self._y = [0.0] * self.n
        self.reset(initial)

    def reset(self, value: Sequence[float] | float = 0.0) -> None:
        self._y[:] = channel_values(value, self.n)

    def update(self, target: Sequence[float], dt_s: float) -> tuple[float, ...]:
        step = self.max_rate_per_s * dt_s
        y = self._y
        for i in range(self.n):
            d = target[i] - y[i]
            y[i] += step if d > step else (-step if d < -step else d)
        return tuple(y)

    @property
    def output(self) -> tuple[float, ...]:
        return tuple(self._y)
