"""Steady level flight of this SITL's quadrotor (``sitl.dynamics.quadrotor``): trim attitude and thrust.

The drag is quadratic per *body* axis, ``F_i = -c_i u_i |u_i|`` on the body-axis air speed ``u = R^T v_air``,
so it turns with the vehicle. Flying along body x at air speed ``v`` with the thrust axis tilted forward by
``theta``: ``u_x = v cos(theta)``, ``u_z = -v sin(theta)``. Along body x the drag ``c_x v^2 cos^2(theta)``
balances the weight's component ``m g sin(theta)``; along body z the thrust carries the rest:

    sin(theta) / cos^2(theta) = c_x v^2 / (m g)          T = m g cos(theta) + c_z v^2 sin^2(theta)

(the body-z drag lies along the thrust axis: it costs thrust, not tilt). It gives less tilt than
``tan(theta) = c v^2 / (m g)`` (drag fixed to the horizontal): 21.2 instead of 22.6 deg for the reference
vehicle at 14 m/s. Along body y the same holds with ``c_y``. Off a body axis the drag is not parallel to the
air speed (0.71 c at 45 deg for ``c_x = c_y``, with a side force off the diagonal): ``trim`` solves the
general case. Pure functions of values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.common.frames import Vec3, euler_to_quat, quat_rotate, quat_rotate_inverse
from sitl.types import GRAVITY_M_S2, QuadrotorParams


def axis_trim_tilt_rad(drag_axis_n_s2_m2: float, mass_kg: float, airspeed_m_s: float) -> float:
    """Trim tilt (rad) flying level along one body axis with that axis's drag coefficient (exact)."""
    k = drag_axis_n_s2_m2 * airspeed_m_s * airspeed_m_s / (mass_kg * GRAVITY_M_S2)
    if k <= 0.0:
        return 0.0
    # k s^2 + s - k = 0 for s = sin(theta), the root in [0, 1)
    return math.asin(2.0 * k / (1.0 + math.sqrt(1.0 + 4.0 * k * k)))


def axis_trim_thrust_n(params: QuadrotorParams, airspeed_m_s: float, axis: int = 0) -> float:
    """Collective thrust (N) of the trim along body axis ``axis`` (0: x, 1: y)."""
    c = params.drag_coeff_n_s2_m2
    th = axis_trim_tilt_rad(c[axis], params.mass_kg, airspeed_m_s)
    return params.mass_kg * GRAVITY_M_S2 * math.cos(th) + c[2] * (airspeed_m_s * math.sin(th)) ** 2


def max_level_speed_m_s(params: QuadrotorParams, tilt_max_rad: float, thrust_max_n: float,
                        axis: int = 0) -> float:
    """Fastest steady level flight along body ``axis`` within the tilt limit and ``thrust_max_n``, m/s."""
    c, m = params.drag_coeff_n_s2_m2, params.mass_kg
    if c[axis] <= 0.0:
        return math.inf

    def speed(th: float) -> float:
        return math.sqrt(m * GRAVITY_M_S2 * math.sin(th) / (c[axis] * math.cos(th) ** 2))

    def thrust(th: float) -> float:
        return m * GRAVITY_M_S2 * math.cos(th) + c[2] * (speed(th) * math.sin(th)) ** 2

    th = tilt_max_rad
    if thrust(th) > thrust_max_n:
        # T(theta) grows with theta past the small-angle dip: the largest tilt the thrust can hold
        lo, hi = 0.0, tilt_max_rad
        if thrust(lo) > thrust_max_n:
            return 0.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if thrust(mid) <= thrust_max_n else (lo, mid)
        th = lo
    return speed(th)


@dataclass(frozen=True, slots=True)
class Trim:
    """Steady level flight: ZYX roll and pitch (rad) at the given yaw, collective thrust (N)."""

    roll_rad: float
    pitch_rad: float
    thrust_n: float

    @property
    def tilt_rad(self) -> float:
        return math.acos(max(-1.0, min(1.0, math.cos(self.roll_rad) * math.cos(self.pitch_rad))))


def net_force_ned_n(params: QuadrotorParams, air_velocity_ned_m_s: Vec3, roll_rad: float, pitch_rad: float,
                    yaw_rad: float, thrust_n: float) -> Vec3:
    """Thrust + body-axis drag + weight (NED, N) at that attitude, as ``quadrotor.advance`` sums them."""
    q = euler_to_quat(roll_rad, pitch_rad, yaw_rad)
    u = quat_rotate_inverse(q, air_velocity_ned_m_s)
    c = params.drag_coeff_n_s2_m2
    f_body = (-c[0] * u[0] * abs(u[0]), -c[1] * u[1] * abs(u[1]), -c[2] * u[2] * abs(u[2]) - thrust_n)
    f = quat_rotate(q, f_body)
    return f[0], f[1], f[2] + params.mass_kg * GRAVITY_M_S2


def trim(params: QuadrotorParams, air_velocity_ned_m_s: Vec3, yaw_rad: float) -> Trim:
    """The attitude and thrust with zero net force at ``air_velocity_ned_m_s`` (still air: the ground
    velocity) holding ``yaw_rad`` (Newton's method on roll, pitch, thrust; ValueError if it fails)."""
    vn, ve, _ = air_velocity_ned_m_s
    m, w = params.mass_kg, params.mass_kg * GRAVITY_M_S2
    # start: tilted into the air speed by the along-axis trim of the mean horizontal coefficient
    v = math.hypot(vn, ve)
    th0 = axis_trim_tilt_rad(0.5 * (params.drag_coeff_n_s2_m2[0] + params.drag_coeff_n_s2_m2[1]), m, v)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    fwd = (vn * cy + ve * sy) / v if v > 0.0 else 0.0
    right = (-vn * sy + ve * cy) / v if v > 0.0 else 0.0
    x = [th0 * right, -th0 * fwd, w / math.cos(th0)]    # roll right, pitch nose down into the air speed
    for _ in range(200):
        f = net_force_ned_n(params, air_velocity_ned_m_s, x[0], x[1], yaw_rad, x[2])
        if max(abs(f[0]), abs(f[1]), abs(f[2])) < 1e-10 * w:
            t = Trim(x[0], x[1], x[2])
            if t.thrust_n > 0.0 and t.tilt_rad < 0.5 * math.pi:
                return t
            break
        jac = []
        for j, h in enumerate((1e-7, 1e-7, 1e-7 * w)):
            xp, xm = list(x), list(x)
            xp[j] += h
            xm[j] -= h
            fp = net_force_ned_n(params, air_velocity_ned_m_s, xp[0], xp[1], yaw_rad, xp[2])
            fm = net_force_ned_n(params, air_velocity_ned_m_s, xm[0], xm[1], yaw_rad, xm[2])
            jac.append([(fp[i] - fm[i]) / (2.0 * h) for i in range(3)])
        dx = np.linalg.solve(np.array(jac).T, -np.array(f))   # jac[j] is the column d f / d x_j
        # damped: at most 0.1 rad of attitude a step, so it stays on the upright branch
        k = min(1.0, 0.1 / max(abs(float(dx[0])), abs(float(dx[1])), 1e-12))
        x = [x[0] + k * float(dx[0]), x[1] + k * float(dx[1]), x[2] + k * float(dx[2])]
    raise ValueError(f"no level trim at air velocity {air_velocity_ned_m_s} m/s (yaw {yaw_rad:.3f} rad)")
