"""Brake-and-climb reference: the setpoint stream of an abort, or of a recovery without a plan.

Why not a step: one fixed point to stream (5 m above the vehicle, zero velocity) is, from a chase at
10-14 m/s, a position error of tens of metres: the autopilot's horizontal demand saturates its tilt
(35 deg) for seconds, and with the horizontal channel saturated its vertical control is gone too (it
overshoots the hold point upwards, then falls back through it; from a low start, into the ground).
This reference starts at the vehicle's own state and stays within what it can fly: horizontally it
brakes (deceleration ``brake_accel_m_s2`` at most, ``brake_rate_1_s`` times the speed near the end: no
step at rest); vertically it goes to ``target_height_m`` at up to ``climb_speed_m_s`` with
``climb_accel_m_s2`` (an initial descent is stopped first, at once: a missed approach aborts half a
metre above the roof's level, beside it); the acceleration is jerk-limited (``jerk_m_s3``
horizontally, ``climb_jerk_m_s3`` vertically). Position, velocity and acceleration are one integrated
trajectory (consistent), so the vehicle tracks it closely and keeps its thrust margin for the climb.

Pure: time comes in as an argument; the state is integrated in steps of at most ``max_step_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class SafeClimbConfig:
    """Limits of the reference (SI units, all > 0)."""

    brake_accel_m_s2: float = 3.0
    brake_rate_1_s: float = 1.0
    climb_speed_m_s: float = 2.0
    climb_accel_m_s2: float = 4.0
    climb_gain_1_s: float = 3.0
    jerk_m_s3: float = 10.0
    climb_jerk_m_s3: float = 40.0
    max_step_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("brake_accel_m_s2", "brake_rate_1_s", "climb_speed_m_s", "climb_accel_m_s2",
                     "climb_gain_1_s", "jerk_m_s3", "climb_jerk_m_s3", "max_step_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"SafeClimbConfig.{name} must be finite and > 0, got {v!r}")


class SafeClimb:
    """The reference from ``(t0_s, p0, v0, a0)`` (any right-handed frame, ``up_axis`` up)."""

    def __init__(self, t0_s: float, position_m: Vec3, velocity_m_s: Vec3, target_height_m: float,
                 acceleration_m_s2: Vec3 = (0.0, 0.0, 0.0), config: SafeClimbConfig | None = None,
                 up_axis: int = 2, max_accel_m_s2: float = 5.0) -> None:
        self.config = config or SafeClimbConfig()
        self.up = up_axis
        self.target_height_m = float(target_height_m)
        self.t_s = float(t0_s)
        self.p = [float(x) for x in position_m]
        self.v = [float(x) for x in velocity_m_s]
        lim = max_accel_m_s2
        self.a = [max(-lim, min(lim, float(x))) if math.isfinite(x) else 0.0 for x in acceleration_m_s2]

    def _desired_accel(self) -> list[float]:
        c, up = self.config, self.up
        h = [i for i in range(3) if i != up]
        out = [0.0, 0.0, 0.0]
        sp = math.hypot(self.v[h[0]], self.v[h[1]])
        if sp > 1e-9:
            k = min(c.brake_rate_1_s, c.brake_accel_m_s2 / sp)
            out[h[0]], out[h[1]] = -k * self.v[h[0]], -k * self.v[h[1]]
        e = self.target_height_m - self.p[up]
        # braking assumed at half the limit: the jerk limit and the gain lag the profile
        v_des = math.copysign(min(c.climb_speed_m_s, math.sqrt(c.climb_accel_m_s2 * abs(e))), e)
        az = c.climb_gain_1_s * (v_des - self.v[up])
        out[up] = max(-c.climb_accel_m_s2, min(c.climb_accel_m_s2, az))
        return out

    def sample(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Position, velocity and acceleration at ``t_s`` (integrated forward; an earlier time returns
        the current state)."""
        c = self.config
        while self.t_s < t_s - 1e-12:
            dt = min(c.max_step_s, t_s - self.t_s)
            want = self._desired_accel()
            for i in range(3):
                step = (c.climb_jerk_m_s3 if i == self.up else c.jerk_m_s3) * dt
                a0 = self.a[i]
                a1 = a0 + max(-step, min(step, want[i] - a0))
                self.p[i] += self.v[i] * dt + (2.0 * a0 + a1) * dt * dt / 6.0
                self.v[i] += 0.5 * (a0 + a1) * dt
                self.a[i] = a1
            self.t_s += dt
        return tuple(self.p), tuple(self.v), tuple(self.a)  # type: ignore[return-value]
