"""Cascaded INDI (paper §4.4, eq. 16-18; Smeur et al. 2018), plain floats for the IMU-rate loop.

Outer loop (eq. 16-17), ``IndiOuterLoop.update`` at the caller's outer rate (``FlightController``: every
``outer_decimation`` IMU samples, 250 Hz in the SITL); its filters are fed at the IMU rate::

    vel_sp = V_d + INDI_POS_KP (P_d - P)            (PX4-style P on position, V_d feed-forward)
    v_t    = a_ff + INDI_VEL_KP (vel_sp - V)         (= a_ff + K_p (P_d - P) + K_d (V_d - V))
    u_t    = u_f + G1^-1(Theta_f, T_f) clip(v_t - Pdd_f)

(a thrust in u_t beyond the 90 % of full thrust the autopilot commands is resolved in thrust-vector form,
vertical first with a horizontal margin MPC_THR_XY_MARG, as PX4's PositionControl does:
``thrust_vector_to_attitude``)

with ``u = [phi, theta, T]`` (ZYX roll and pitch, collective thrust in N), ``Pdd_f`` the NED
accelerometer (+ gravity) and ``u_f`` passed through the *same* 2nd-order Butterworth at the IMU
rate (delay matching). By default ``u_f`` is the filtered *measured* attitude and, for T, the
first-order motor-lag model of the *commanded* thrust (Paparazzi ``guidance_indi_filter_thrust``):
the thrust channel then integrates out any bias between the commanded and the delivered thrust (the
inner loop's linearisation delivers a few mN more than asked while it rejects eq. 19; the inner actuator
model's thrust would leave a steady altitude offset). ``uf_source="command"`` filters the previous
roll/pitch command too (an integrator at the IMU rate: diverges on this vehicle, kept for experiments
only).
G1 = d a / d[phi, theta, T] of ``a = g e_z - (T/m) R(phi, theta, psi) e_z`` (includes 1/m).

Inner loop (eq. 18), at the IMU rate::

    rate_sp = INDI_ATT_KP e                    (yaw: INDI_YAW_KP e_z + yaw-rate feed-forward)
    v_r     = INDI_RATE_KP (rate_sp - Omega)   (yaw: INDI_YAWR_KP)
    u_r^2   = (w^2)_f + A^-1 [T_d - T_f ; I (v_r - dOmega_f)]

with ``e`` the tilt-prioritised attitude error (``tilt_prioritized_error_frd``: the thrust direction
first, ``YAW_WEIGHT`` of the yaw) and ``rate_sp`` clipped to INDI_RATE_MAX. ``(w^2)_f`` is the square of
the rotor command through the first-order actuator model (tau = the motor's 20 ms), then the same
Butterworth as the gyro, ``T_f = k_f sum (w^2)_f``, ``dOmega_f`` the finite difference of the filtered
gyro and ``A = mixer_matrix`` (``[T, M] = A w^2``; the inertia is applied on the left). The increment is
taken in w^2, where the mixer is linear, so filtering w^2 keeps the gyro and actuator paths exactly
delay-matched and the increment has no linearisation error (the w-domain form ``G2 = A diag(2 w_f)``
has both). When rotors would saturate, the increment is mixed in PX4's order without airmode (thrust
reduced, roll/pitch scaled, yaw gets what is left; see ``IndiInnerLoop.update``). No G2 rotor spin-up
term: the physics (sitl/dynamics/quadrotor.py) models rotor gyroscopics but no spin-up reaction
torque, so it would be model error here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from companion.common.frames import Quat, Vec3, euler_to_quat, quat_rotate, quat_to_euler
from sitl.autopilot.filters import Butterworth2, FirstOrderLag
from sitl.types import (
    GRAVITY_M_S2,
    AttitudeThrustSetpoint,
    EstimatedState,
    QuadrotorParams,
    TrajectorySetpoint,
)


@dataclass(frozen=True, slots=True)
class IndiGains:
    """INDI tuning; each field is one PX4-style parameter (name, unit, allowed range).

    pos_kp        INDI_POS_KP    1/s    [0, 10]    position error -> velocity setpoint.
    vel_kp        INDI_VEL_KP    1/s    [0, 20]    velocity error -> virtual acceleration v_t.
    att_kp        INDI_ATT_KP    1/s    [0, 30]    roll/pitch attitude error (rad) -> rate setpoint.
    rate_kp       INDI_RATE_KP   1/s    [0, 100]   roll/pitch rate error -> virtual angular accel v_r.
    filt_hz       INDI_FILT_HZ   Hz     [0.5, 100] Butterworth cutoff, gyro and actuator model.
    tilt_max_deg  MPC_TILTMAX_AIR deg   [5, 60]    maximum tilt of the attitude setpoint (PX4's name; the
                                                   scenario's ``[vehicle] max_tilt_deg`` sets it).
    yaw_kp        INDI_YAW_KP    1/s    [0, 20]    yaw attitude error -> yaw rate setpoint.
    yaw_rate_kp   INDI_YAWR_KP   1/s    [0, 50]    yaw rate error -> virtual yaw accel.
    acc_filt_hz   INDI_AFILT_HZ  Hz     [0.5, 100] Butterworth cutoff, NED accel and u_f (outer loop).
    acc_err_xy    INDI_AERR_XY   m/s^2  [0.5, 20]  clip of the horizontal acceleration error.
    acc_err_z     INDI_AERR_Z    m/s^2  [0.5, 20]  clip of the vertical acceleration error.
    rate_max_dps  INDI_RATE_MAX  deg/s  [10, 720]  limit of the roll/pitch/yaw rate setpoint.
    thr_xy_marg   MPC_THR_XY_MARG -     [0, 0.5]   horizontal thrust kept (fraction of full thrust) when
                                                   the thrust saturates and the vertical comes first
                                                   (PX4's name and default; ``thrust_vector_to_attitude``).
    """

    # bandwidths: position loop s^2 + VEL_KP s + VEL_KP POS_KP (wn ~3.5 rad/s, zeta ~0.58), attitude
    # ~10 rad/s, rate ~40 rad/s: the planner's 5 m/s^2 / 10 m/s^3 plans are tracked within a few cm, and
    # faster attitude/rate gains go unstable on a large position step combined with a yaw step; both INDI
    # and PID share them.
    pos_kp: float = 3.0
    vel_kp: float = 4.0
    att_kp: float = 10.0
    rate_kp: float = 40.0
    filt_hz: float = 20.0
    tilt_max_deg: float = 35.0
    yaw_kp: float = 3.0
    yaw_rate_kp: float = 12.0
    acc_filt_hz: float = 20.0
    acc_err_xy: float = 6.0
    acc_err_z: float = 9.0
    rate_max_dps: float = 220.0
    thr_xy_marg: float = 0.3


#: PX4 parameter name -> IndiGains field, for the MAVLink parameter protocol.
INDI_PARAM_FIELDS: dict[str, str] = {
    "INDI_POS_KP": "pos_kp", "INDI_VEL_KP": "vel_kp", "INDI_ATT_KP": "att_kp",
    "INDI_RATE_KP": "rate_kp", "INDI_FILT_HZ": "filt_hz", "MPC_TILTMAX_AIR": "tilt_max_deg",
    "INDI_YAW_KP": "yaw_kp", "INDI_YAWR_KP": "yaw_rate_kp", "INDI_AFILT_HZ": "acc_filt_hz",
    "INDI_AERR_XY": "acc_err_xy", "INDI_AERR_Z": "acc_err_z", "INDI_RATE_MAX": "rate_max_dps",
    "MPC_THR_XY_MARG": "thr_xy_marg",
}
#: PX4 parameter name -> (min, max) allowed.
INDI_PARAM_RANGES: dict[str, tuple[float, float]] = {
    "INDI_POS_KP": (0.0, 10.0), "INDI_VEL_KP": (0.0, 20.0), "INDI_ATT_KP": (0.0, 30.0),
    "INDI_RATE_KP": (0.0, 100.0), "INDI_FILT_HZ": (0.5, 100.0), "MPC_TILTMAX_AIR": (5.0, 60.0),
    "INDI_YAW_KP": (0.0, 20.0), "INDI_YAWR_KP": (0.0, 50.0), "INDI_AFILT_HZ": (0.5, 100.0),
    "INDI_AERR_XY": (0.5, 20.0), "INDI_AERR_Z": (0.5, 20.0), "INDI_RATE_MAX": (10.0, 720.0),
    "MPC_THR_XY_MARG": (0.0, 0.5),
}
assert set(INDI_PARAM_FIELDS.values()) == {f.name for f in fields(IndiGains)}


def validate_gains(gains: IndiGains) -> None:
    """Raise ValueError naming the PX4 parameter when a gain is outside its range."""
    for name, attr in INDI_PARAM_FIELDS.items():
        lo, hi = INDI_PARAM_RANGES[name]
        v = getattr(gains, attr)
        if not (lo <= v <= hi) or not math.isfinite(v):
            raise ValueError(f"{name} = {v} outside [{lo}, {hi}]")


# ---------------------------------------------------------------------------- shared helpers
def _axis_velocity_sp(p_d: float, v_d: float, p: float, kp: float) -> float:
    """Velocity setpoint of one axis; NaN when neither position nor velocity is set."""
    if p_d == p_d:            # finite (not NaN)
        return (v_d if v_d == v_d else 0.0) + kp * (p_d - p)
    return v_d


def desired_acceleration_ned(sp: TrajectorySetpoint, est: EstimatedState, pos_kp: float,
                             vel_kp: float) -> Vec3:
    """Virtual acceleration v_t (NED, m/s^2) of eq. 17 from a PX4 trajectory setpoint.

    Per axis: position set -> position + velocity feed-forward control; velocity only -> velocity
    control; neither -> acceleration feed-forward only, or braking (velocity 0) if that is NaN too.
    """
    out = [0.0, 0.0, 0.0]
    pd_, vd_, ad_ = sp.position_ned_m, sp.velocity_ned_m_s, sp.acceleration_ned_m_s2
    p, v = est.position_ned_m, est.velocity_ned_m_s
    for i in range(3):
        a_ff = ad_[i]
        vs = _axis_velocity_sp(pd_[i], vd_[i], p[i], pos_kp)
        if vs == vs:
            out[i] = (a_ff if a_ff == a_ff else 0.0) + vel_kp * (vs - v[i])
        elif a_ff == a_ff:
            out[i] = a_ff
        else:
            out[i] = -vel_kp * v[i]
    return out[0], out[1], out[2]


def attitude_error_frd(q: Quat, q_d: Quat) -> Vec3:
    """Rotation vector (rad, body FRD, small-angle 2 vec(q^-1 q_d)) from q to q_d."""
    w, x, y, z = q
    dw, dx, dy, dz = q_d
    # q^-1 (x) q_d
    ew = w * dw + x * dx + y * dy + z * dz
    ex = w * dx - x * dw - y * dz + z * dy
    ey = w * dy + x * dz - y * dw - z * dx
    ez = w * dz - x * dy + y * dx - z * dw
    s = 2.0 if ew >= 0.0 else -2.0
    return ex * s, ey * s, ez * s


def attitude_with_yaw(roll: float, pitch: float, yaw_now: float, yaw_d: float) -> Quat:
    """The attitude whose thrust axis is that of (roll, pitch, yaw_now) and whose heading is yaw_d.

    The outer loops compute roll and pitch for the current heading; applying them with a different
    heading would point the thrust the wrong way (PX4's bodyzToAttitude does the same)."""
    bz = quat_rotate(euler_to_quat(roll, pitch, yaw_now), (0.0, 0.0, 1.0))     # body z in NED
    yc = (-math.sin(yaw_d), math.cos(yaw_d), 0.0)
    bx = (yc[1] * bz[2] - yc[2] * bz[1], yc[2] * bz[0] - yc[0] * bz[2], yc[0] * bz[1] - yc[1] * bz[0])
    n = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
    if n < 1e-6:
        return euler_to_quat(roll, pitch, yaw_d)
    bx = (bx[0] / n, bx[1] / n, bx[2] / n)
    by = (bz[1] * bx[2] - bz[2] * bx[1], bz[2] * bx[0] - bz[0] * bx[2], bz[0] * bx[1] - bz[1] * bx[0])
    # rotation matrix [bx by bz] -> quaternion
    m00, m11, m22 = bx[0], by[1], bz[2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s4 = 2.0 * math.sqrt(tr + 1.0)
        return (0.25 * s4, (by[2] - bz[1]) / s4, (bz[0] - bx[2]) / s4, (bx[1] - by[0]) / s4)
    if m00 > m11 and m00 > m22:
        s4 = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return ((by[2] - bz[1]) / s4, 0.25 * s4, (by[0] + bx[1]) / s4, (bz[0] + bx[2]) / s4)
    if m11 > m22:
        s4 = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return ((bz[0] - bx[2]) / s4, (by[0] + bx[1]) / s4, 0.25 * s4, (bz[1] + by[2]) / s4)
    s4 = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return ((bx[1] - by[0]) / s4, (bz[0] + bx[2]) / s4, (bz[1] + by[2]) / s4, 0.25 * s4)


def clamp_thrust(t_n: float, p: QuadrotorParams) -> float:
    """Collective thrust (N) between what the rotors give at their minimum speed and 90 % of their maximum
    thrust."""
    t_min = 4.0 * p.thrust_coeff_n_s2 * p.rotor_speed_min_rad_s ** 2
    t_max = max_command_thrust_n(p)
    return t_min if t_n < t_min else (t_max if t_n > t_max else t_n)


def max_command_thrust_n(p: QuadrotorParams) -> float:
    """The most collective thrust the autopilot commands: 90 % of full (headroom for the attitude)."""
    return 0.9 * 4.0 * p.thrust_coeff_n_s2 * p.rotor_speed_max_rad_s ** 2


def thrust_vector_to_attitude(f_ned: Vec3, yaw_rad: float, mass_kg: float, tilt_max_rad: float,
                              thrust_max_n: float = math.inf, xy_margin_n: float = 0.0
                              ) -> tuple[float, float, float]:
    """(roll, pitch, thrust_n) so that -T R e_z / m = f (specific force wanted, NED, m/s^2).

    As PX4's PositionControl: the horizontal part of f is shortened (vertical kept) when the tilt would
    exceed the limit; then a thrust above ``thrust_max_n`` is resolved vertical first, except a horizontal
    margin of ``xy_margin_n`` (MPC_THR_XY_MARG), the horizontal getting what is left.
    """
    fx, fy, fz = f_ned
    if fz > -0.1 * GRAVITY_M_S2:
        fz = -0.1 * GRAVITY_M_S2              # never ask for a downward thrust
    h = math.hypot(fx, fy)
    hmax = -fz * math.tan(tilt_max_rad)
    if h > hmax:
        fx, fy = fx * hmax / h, fy * hmax / h
        h = hmax
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    if mass_kg * n > thrust_max_n:
        a_max = thrust_max_n / mass_kg
        allocated = min(h, xy_margin_n / mass_kg)
        fz = max(fz, -math.sqrt(max(0.0, a_max * a_max - allocated * allocated)))
        h_max = math.sqrt(max(0.0, a_max * a_max - fz * fz))
        if h > h_max:
            fx, fy = fx * h_max / h, fy * h_max / h
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
    # desired body z axis = -f / |f|, expressed in the yaw frame
    zx, zy, zz = -fx / n, -fy / n, -fz / n
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    bx = c * zx + s * zy
    by = -s * zx + c * zy
    roll = math.asin(max(-1.0, min(1.0, -by)))
    pitch = math.atan2(bx, zz)
    return roll, pitch, mass_kg * n


def resolve_yaw(yaw_sp: float, yaw_now: float, hold: float | None) -> tuple[float, float | None]:
    """(yaw to command, new hold): a NaN setpoint holds the yaw it was first seen at."""
    if yaw_sp != yaw_sp:
        if hold is None:
            hold = yaw_now
        return hold, hold
    return yaw_sp, None


_HALF_PI = 0.5 * math.pi
YAW_WEIGHT = 0.4     # PX4 MC_YAW_WEIGHT: how much of the yaw error the attitude loop takes at once


def _qmul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def tilt_prioritized_error_frd(q: Quat, q_d: Quat, yaw_weight: float = YAW_WEIGHT) -> Vec3:
    """Attitude error (rad, body FRD) that corrects the thrust direction first and only a fraction of
    the yaw error (PX4's AttitudeControl, after Brescianini & D'Andrea): with a full quaternion error a
    large yaw step would rotate the tilt error through the body axes and destabilise the attitude."""
    # IMU-rate hot path: the quaternion products (_qmul) and attitude_error_frd are written out inline,
    # term for term in the same order, so the result is bit-identical to the composed form
    w, x, y, z = q
    # body z axes (world) of q and q_d
    ez0, ez1, ez2 = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
    dw, dx, dy, dz = q_d
    ed0, ed1, ed2 = 2.0 * (dx * dz + dw * dy), 2.0 * (dy * dz - dw * dx), 1.0 - 2.0 * (dx * dx + dy * dy)
    # shortest rotation taking ez to ezd (world frame)
    c = ez0 * ed0 + ez1 * ed1 + ez2 * ed2
    a0, a1, a2 = ez1 * ed2 - ez2 * ed1, ez2 * ed0 - ez0 * ed2, ez0 * ed1 - ez1 * ed0
    qw_ = 1.0 + c
    if qw_ < 1e-6:                      # opposite axes: rotate about body x
        rw, rx, ry, rz = _qmul(q, (0.0, 1.0, 0.0, 0.0))
    else:
        n = math.sqrt(qw_ * qw_ + a0 ** 2 + a1 ** 2 + a2 ** 2)
        aw, ax, ay, az = qw_ / n, a0 / n, a1 / n, a2 / n
        rw = aw * w - ax * x - ay * y - az * z
        rx = aw * x + ax * w + ay * z - az * y
        ry = aw * y - ax * z + ay * w + az * x
        rz = aw * z + ax * y - ay * x + az * w
    # remaining (yaw) rotation from q_red to q_d, scaled by the yaw weight
    aw, ax, ay, az = rw, -rx, -ry, -rz
    mw = aw * dw - ax * dx - ay * dy - az * dz
    mz = aw * dz + ax * dy - ay * dx + az * dw
    if mw < 0.0:
        mw, mz = -mw, -mz
    # max(-1, min(1, .)) as comparisons (the same result, NaN included, without two builtin calls)
    mw = mw if mw < 1.0 else 1.0
    mw = mw if mw > -1.0 else -1.0
    mz = mz if mz < 1.0 else 1.0
    mz = mz if mz > -1.0 else -1.0
    bw, bz = math.cos(yaw_weight * math.acos(mw)), math.sin(yaw_weight * math.asin(mz))
    # q_e = q_red (x) q_mix with q_mix = (bw, 0, 0, bz)
    qw = rw * bw - rx * 0.0 - ry * 0.0 - rz * bz
    qx = rw * 0.0 + rx * bw + ry * bz - rz * 0.0
    qy = rw * 0.0 - rx * bz + ry * bw + rz * 0.0
    qz = rw * bz + rx * 0.0 - ry * 0.0 + rz * bw
    # attitude_error_frd(q, q_e)
    ew = w * qw + x * qx + y * qy + z * qz
    ex = w * qx - x * qw - y * qz + z * qy
    ey = w * qy + x * qz - y * qw - z * qx
    ez = w * qz - x * qy + y * qx - z * qw
    s = 2.0 if ew >= 0.0 else -2.0
    return ex * s, ey * s, ez * s


def solve3(m: list[list[float]], b: Vec3) -> Vec3:
    """Solve the 3x3 system m x = b by Cramer's rule (raises ZeroDivisionError if singular)."""
    (a, b_, c), (d, e, f), (g, h, i) = m
    co0 = e * i - f * h
    co1 = f * g - d * i
    co2 = d * h - e * g
    det = a * co0 + b_ * co1 + c * co2
    inv = 1.0 / det
    r0, r1, r2 = b
    x0 = (r0 * co0 + r1 * (c * h - b_ * i) + r2 * (b_ * f - c * e)) * inv
    x1 = (r0 * co1 + r1 * (a * i - c * g) + r2 * (c * d - a * f)) * inv
    x2 = (r0 * co2 + r1 * (b_ * g - a * h) + r2 * (a * e - b_ * d)) * inv
    return x0, x1, x2


def limit_tilt(roll: float, pitch: float, tilt_max_rad: float) -> tuple[float, float]:
    """Scale roll and pitch so that the tilt angle acos(cos r cos p) stays <= tilt_max_rad."""
    c = math.cos(roll) * math.cos(pitch)
    if c >= math.cos(tilt_max_rad):
        return roll, pitch
    k = 1.0
    for _ in range(12):                 # fixed-point iterations on the common scale factor
        tilt = math.acos(max(-1.0, min(1.0, math.cos(roll * k) * math.cos(pitch * k))))
        if tilt <= tilt_max_rad:
            break
        k *= tilt_max_rad / tilt
        if tilt - tilt_max_rad < 1e-9:
            break
    k *= 1.0 - 1e-9                     # land on the inside of the limit, never just outside
    return roll * k, pitch * k


def inverse_mixer(params: QuadrotorParams) -> list[list[float]]:
    """A^-1 for the '+' layout: [w0^2..w3^2] = A^-1 [T, Mx, My, Mz] (closed form of mixer_matrix)."""
    kf, km, lk = params.thrust_coeff_n_s2, params.drag_torque_coeff_nm_s2, \
        params.arm_length_m * params.thrust_coeff_n_s2
    t, r, y = 1.0 / (4.0 * kf), 1.0 / (2.0 * lk), 1.0 / (4.0 * km)
    return [[t, 0.0, r, y],
            [t, -r, 0.0, -y],
            [t, 0.0, -r, y],
            [t, r, 0.0, -y]]


def _pair_scale(c_a: float, t: float, c_b: float, lo: float, hi: float) -> float:
    """Largest k in [0, 1] with c_a + k t and c_b - k t both in [lo, hi] (one axis of the '+' layout:
    the rotor pair that makes its torque, in w^2); 0 when even k = 0 is outside (clipping decides)."""
    k = 1.0
    if t > 0.0:
        if c_a + t > hi:
            k = min(k, (hi - c_a) / t)
        if c_b - t < lo:
            k = min(k, (c_b - lo) / t)
    elif t < 0.0:
        if c_a + t < lo:
            k = min(k, (lo - c_a) / t)
        if c_b - t > hi:
            k = min(k, (c_b - hi) / t)
    return k if k > 0.0 else 0.0


def _butter3(f: Butterworth2, x0: float, x1: float, x2: float) -> None:
    """``f.update3(x0, x1, x2)`` without building the returned tuple (the IMU-rate sample path)."""
    b0, b1, b2, a1, a2 = f._b0, f._b1, f._b2, f._a1, f._a2
    z1, z2, yv = f._z1, f._z2, f._y
    y = b0 * x0 + z1[0]
    z1[0] = b1 * x0 - a1 * y + z2[0]
    z2[0] = b2 * x0 - a2 * y
    yv[0] = y
    y = b0 * x1 + z1[1]
    z1[1] = b1 * x1 - a1 * y + z2[1]
    z2[1] = b2 * x1 - a2 * y
    yv[1] = y
    y = b0 * x2 + z1[2]
    z1[2] = b1 * x2 - a1 * y + z2[2]
    z2[2] = b2 * x2 - a2 * y
    yv[2] = y


# ---------------------------------------------------------------------------- outer loop
class IndiOuterLoop:
    """Eq. 16-17: virtual acceleration -> [roll, pitch, thrust] increment around the filtered state.

    ``sample`` runs at the IMU rate (``imu_rate_hz``) and feeds the delay-matched filters;
    ``update`` runs at the outer-loop rate and returns the attitude/thrust setpoint.
    """

    def __init__(self, params: QuadrotorParams, gains: IndiGains, imu_rate_hz: float = 1000.0,
                 uf_source: str = "measured") -> None:
        if uf_source not in ("measured", "command"):
            raise ValueError(f"uf_source must be 'measured' or 'command', got {uf_source!r}")
        self.params = params
        self.imu_rate_hz = float(imu_rate_hz)
        self.uf_source = uf_source
        self.gains = gains
        self._acc_f = Butterworth2(gains.acc_filt_hz, imu_rate_hz, 3)
        self._u_f = Butterworth2(gains.acc_filt_hz, imu_rate_hz, 3)
        self.reset()

    def set_gains(self, gains: IndiGains) -> None:
        validate_gains(gains)
        if gains.acc_filt_hz != self.gains.acc_filt_hz:
            acc, uf = self._acc_f.output, self._u_f.output
            self._acc_f = Butterworth2(gains.acc_filt_hz, self.imu_rate_hz, 3, acc)
            self._u_f = Butterworth2(gains.acc_filt_hz, self.imu_rate_hz, 3, uf)
        self.gains = gains

    def reset(self, roll_rad: float = 0.0, pitch_rad: float = 0.0, thrust_n: float | None = None,
              acceleration_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)) -> None:
        t = self.params.mass_kg * GRAVITY_M_S2 if thrust_n is None else float(thrust_n)
        self._acc_f.reset(acceleration_ned_m_s2)
        self._u_f.reset((roll_rad, pitch_rad, t))
        self._cmd = (roll_rad, pitch_rad, t)
        # first-order motor-lag model of the commanded thrust (the motors' tau, at the IMU rate)
        self._thrust_act = t
        tau = self.params.motor_time_constant_s
        self._thrust_alpha = 1.0 if tau <= 0.0 else 1.0 - math.exp(-1.0 / (self.imu_rate_hz * tau))
        self._yaw_hold: float | None = None
        self.last_setpoint: AttitudeThrustSetpoint | None = None
        self.tilt_limited = False        # the last setpoint's tilt was cut to MPC_TILTMAX_AIR
        self.thrust_limited = False      # ... its thrust to the rotors' range (clamp_thrust)

    def sample(self, acceleration_ned_m_s2: Vec3, roll_rad: float, pitch_rad: float,
               actuator_thrust_n: float | None = None) -> None:
        """Feed one IMU-rate sample of the measured NED acceleration (a, not a - g) and of u.

        ``actuator_thrust_n`` is accepted for compatibility and ignored: the thrust channel uses this
        loop's own motor-lag model of its thrust command (see the module docstring).
        """
        a = acceleration_ned_m_s2
        self._acc_f.update3(a[0], a[1], a[2])
        th = self._thrust_act + self._thrust_alpha * (self._cmd[2] - self._thrust_act)
        self._thrust_act = th
        if self.uf_source == "measured":
            self._u_f.update3(roll_rad, pitch_rad, th)
        else:
            c = self._cmd
            self._u_f.update3(c[0], c[1], c[2])

    def sample3(self, an: float, ae: float, ad: float, roll_rad: float, pitch_rad: float) -> None:
        """``sample`` with the acceleration as three floats (the IMU-rate call, no tuple to build)."""
        _butter3(self._acc_f, an, ae, ad)
        th = self._thrust_act + self._thrust_alpha * (self._cmd[2] - self._thrust_act)
        self._thrust_act = th
        if self.uf_source == "measured":
            _butter3(self._u_f, roll_rad, pitch_rad, th)
        else:
            c = self._cmd
            _butter3(self._u_f, c[0], c[1], c[2])

    def update(self, est: EstimatedState, sp: TrajectorySetpoint,
               allocated_thrust_n: float | None = None) -> AttitudeThrustSetpoint:
        """One outer-loop step: returns the attitude (quaternion) and thrust (N) setpoint.

        ``allocated_thrust_n``: what the mixer last gave (``IndiInnerLoop.actuator_thrust_n``), used only
        when the demand exceeds the rotors (None: this loop's own thrust model)."""
        g = self.gains
        p = self.params
        roll, pitch, yaw = quat_to_euler(est.attitude_q)
        vx, vy, vz = desired_acceleration_ned(sp, est, g.pos_kp, g.vel_kp)
        afx, afy, afz = self._acc_f.output
        ex, ey, ez = vx - afx, vy - afy, vz - afz
        lxy, lz = g.acc_err_xy, g.acc_err_z
        ex = lxy if ex > lxy else (-lxy if ex < -lxy else ex)
        ey = lxy if ey > lxy else (-lxy if ey < -lxy else ey)
        ez = lz if ez > lz else (-lz if ez < -lz else ez)
        uf_r, uf_p, uf_t = self._u_f.output
        # G1 around the filtered attitude (measured yaw) and thrust
        t0 = max(uf_t, 0.1 * p.mass_kg * GRAVITY_M_S2)
        k = -t0 / p.mass_kg
        sr, cr = math.sin(uf_r), math.cos(uf_r)
        sp_, cp = math.sin(uf_p), math.cos(uf_p)
        sy, cy = math.sin(yaw), math.cos(yaw)
        re3 = (cr * sp_ * cy + sr * sy, cr * sp_ * sy - sr * cy, cr * cp)
        dphi = (-sr * sp_ * cy + cr * sy, -sr * sp_ * sy - cr * cy, -sr * cp)
        dth = (cr * cp * cy, cr * cp * sy, -cr * sp_)
        im = -1.0 / p.mass_kg
        g1 = [[k * dphi[0], k * dth[0], im * re3[0]],
              [k * dphi[1], k * dth[1], im * re3[1]],
              [k * dphi[2], k * dth[2], im * re3[2]]]
        du_r, du_p, du_t = solve3(g1, (ex, ey, ez))
        tilt_max = math.radians(g.tilt_max_deg)
        r_raw, p_raw, t_raw = uf_r + du_r, uf_p + du_p, uf_t + du_t
        t_max = max_command_thrust_n(p)
        if t_raw > t_max or abs(r_raw) > _HALF_PI or abs(p_raw) > _HALF_PI:
            # more than the rotors give, or a linearisation gone wild (G1 scales with the thrust: near idle
            # a clipped error asks for radians of roll or pitch, which no tilt limit of angles can mend):
            # the increment in thrust-vector form (the filtered specific force plus the acceleration
            # error, no linearisation), saturated as PX4's PositionControl does. The filtered thrust is the
            # one the mixer gave: a large attitude step near full thrust makes it cut the collective to
            # keep the torque, and the commanded-thrust model would overstate the lift
            t_f = uf_t if allocated_thrust_n is None else allocated_thrust_n
            k = -t_f / p.mass_kg
            f = (k * re3[0] + ex, k * re3[1] + ey, k * re3[2] + ez)
            r_d, p_d, t_d = thrust_vector_to_attitude(f, yaw, p.mass_kg, tilt_max, t_max,
                                                      g.thr_xy_marg * p.max_thrust_n)
            t_d = clamp_thrust(t_d, p)
        else:
            r_d, p_d = limit_tilt(r_raw, p_raw, tilt_max)
            t_d = clamp_thrust(t_raw, p)
        self.tilt_limited = r_d != r_raw or p_d != p_raw
        self.thrust_limited = t_d != t_raw
        self._cmd = (r_d, p_d, t_d)
        yaw_d, self._yaw_hold = resolve_yaw(sp.yaw_rad, yaw, self._yaw_hold)
        out = AttitudeThrustSetpoint(attitude_with_yaw(r_d, p_d, yaw, yaw_d), t_d)
        self.last_setpoint = out
        return out


# ---------------------------------------------------------------------------- inner loop
class IndiInnerLoop:
    """Eq. 18: attitude PD -> virtual angular acceleration -> rotor-speed increment, at ``rate_hz``."""

    def __init__(self, params: QuadrotorParams, gains: IndiGains, rate_hz: float = 1000.0) -> None:
        self.params = params
        self.rate_hz = float(rate_hz)
        self.gains = gains
        self._ainv = inverse_mixer(params)
        self._act = FirstOrderLag(params.motor_time_constant_s, 1.0 / rate_hz, 4)
        self._w_f = Butterworth2(gains.filt_hz, rate_hz, 4)
        self._gyro_f = Butterworth2(gains.filt_hz, rate_hz, 3)
        self.reset()

    def set_gains(self, gains: IndiGains) -> None:
        validate_gains(gains)
        if gains.filt_hz != self.gains.filt_hz:     # _w_f filters w^2 (rad^2/s^2)
            self._w_f = Butterworth2(gains.filt_hz, self.rate_hz, 4, self._w_f.output)
            self._gyro_f = Butterworth2(gains.filt_hz, self.rate_hz, 3, self._gyro_f.output)
        self.gains = gains

    def reset(self, rotor_speed_rad_s: float | None = None,
              angular_velocity_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Initialise the actuator model at ``rotor_speed_rad_s`` (None: hover) and the gyro filter."""
        w = self.params.hover_rotor_speed_rad_s if rotor_speed_rad_s is None else float(rotor_speed_rad_s)
        self._cmd: tuple[float, float, float, float] = (w, w, w, w)
        self._act.reset(w)
        self._w_f.reset(w * w)
        self._gyro_f.reset(angular_velocity_frd_rad_s)
        self._prev_gf = tuple(float(v) for v in angular_velocity_frd_rad_s)
        self.actuator_thrust_n = 4.0 * self.params.thrust_coeff_n_s2 * w * w
        self.saturated = False           # the last mix gave up thrust, roll/pitch or yaw (PX4's order)

    def update(self, attitude_q: Quat, angular_velocity_frd_rad_s: Vec3,
               sp: AttitudeThrustSetpoint) -> tuple[float, float, float, float]:
        """One inner-loop step: rotor speed commands, rad/s (already clamped to the rotor limits)."""
        # IMU-rate hot path: the 4-channel actuator lag and Butterworth are unrolled here (same arithmetic,
        # same order as FirstOrderLag.update / Butterworth2.update, so the results are bit-identical)
        g = self.gains
        p = self.params
        # actuator model: rotor speeds now, given the previous command; then the delay-matched filter
        c0, c1, c2, c3 = self._cmd
        al = self._act.alpha
        ya = self._act._y
        a0 = ya[0] + al * (c0 - ya[0])
        a1 = ya[1] + al * (c1 - ya[1])
        a2 = ya[2] + al * (c2 - ya[2])
        a3 = ya[3] + al * (c3 - ya[3])
        ya[0], ya[1], ya[2], ya[3] = a0, a1, a2, a3
        kf = p.thrust_coeff_n_s2
        s0, s1, s2, s3 = a0 * a0, a1 * a1, a2 * a2, a3 * a3
        self.actuator_thrust_n = kf * (s0 + s1 + s2 + s3)
        f0, f1, f2, f3 = self._w_f.update4(s0, s1, s2, s3)     # (w^2)_f, delay-matched with the gyro
        ox, oy, oz = angular_velocity_frd_rad_s
        gfx, gfy, gfz = self._gyro_f.update3(ox, oy, oz)
        px_, py_, pz_ = self._prev_gf
        fs = self.rate_hz
        dox, doy, doz = (gfx - px_) * fs, (gfy - py_) * fs, (gfz - pz_) * fs
        self._prev_gf = (gfx, gfy, gfz)
        # attitude P -> rate setpoint -> virtual angular acceleration
        e0, e1, e2 = tilt_prioritized_error_frd(attitude_q, sp.attitude_q)
        rmax = math.radians(g.rate_max_dps)
        att_kp = g.att_kp
        rs0, rs1, rs2 = att_kp * e0, att_kp * e1, g.yaw_kp * e2 + sp.yaw_rate_ff_rad_s
        rs0 = rmax if rs0 > rmax else (-rmax if rs0 < -rmax else rs0)
        rs1 = rmax if rs1 > rmax else (-rmax if rs1 < -rmax else rs1)
        rs2 = rmax if rs2 > rmax else (-rmax if rs2 < -rmax else rs2)
        rate_kp = g.rate_kp
        nu0 = rate_kp * (rs0 - ox)
        nu1 = rate_kp * (rs1 - oy)
        nu2 = g.yaw_rate_kp * (rs2 - oz)
        ix, iy, iz = p.inertia_kg_m2
        dmx, dmy, dmz = ix * (nu0 - dox), iy * (nu1 - doy), iz * (nu2 - doz)
        dt_ = sp.thrust_n - kf * (f0 + f1 + f2 + f3)
        # increment in w^2 (A^-1 exact), yaw column kept apart for desaturation, then sqrt
        r0, r1, r2, r3 = self._ainv
        wmin, wmax = p.rotor_speed_min_rad_s, p.rotor_speed_max_rad_s
        wmin2, wmax2 = wmin * wmin, wmax * wmax
        b0 = f0 + r0[0] * dt_ + r0[2] * dmy
        b1 = f1 + r1[0] * dt_ + r1[1] * dmx
        b2 = f2 + r2[0] * dt_ + r2[2] * dmy
        b3 = f3 + r3[0] * dt_ + r3[1] * dmx
        # Attitude first, PX4's mixer order without airmode (MultirotorMixer::mix_airmode_disabled):
        # (1) thrust is only ever reduced, by what the rotor furthest above its maximum needs, and when
        # rotors are out at both ends by just enough to share the excess between the ends (thrust is
        # never raised to lift a rotor off its minimum: that would stop a descent); (2) roll/pitch
        # increments still out of range are scaled down per axis; (3) yaw gets what is left. Clipping
        # rotors one by one would lose the roll/pitch torque at full thrust (a hold at the tilt limit in a
        # hard turn diverges).
        hi = b0 if b0 > b1 else b1
        hi = hi if hi > b2 else b2
        hi = hi if hi > b3 else b3
        saturated = hi > wmax2
        if saturated:
            lo = b0 if b0 < b1 else b1
            lo = lo if lo < b2 else b2
            lo = lo if lo < b3 else b3
            over = hi - wmax2
            under = wmin2 - lo if lo < wmin2 else 0.0
            if under < over:
                d = over - under if under == 0.0 else 0.5 * (over - under)
                b0 -= d
                b1 -= d
                b2 -= d
                b3 -= d
        if b0 < wmin2 or b1 < wmin2 or b2 < wmin2 or b3 < wmin2 or b0 > wmax2 or b2 > wmax2 \
                or b1 > wmax2 or b3 > wmax2:
            saturated = True
            tp = r0[2] * dmy                              # pitch: rotor 0 +tp, rotor 2 -tp
            tr = r3[1] * dmx                              # roll: rotor 3 +tr, rotor 1 -tr
            kp_ = _pair_scale(b0 - tp, tp, b2 + tp, wmin2, wmax2)
            kr_ = _pair_scale(b3 - tr, tr, b1 + tr, wmin2, wmax2)
            b0, b2 = b0 - (1.0 - kp_) * tp, b2 + (1.0 - kp_) * tp
            b3, b1 = b3 - (1.0 - kr_) * tr, b1 + (1.0 - kr_) * tr
        y0 = r0[3] * dmz                                  # '+' layout: yaw +, -, +, -
        y1 = -y0
        s = 1.0
        # desaturation, rotors 0..3 in order (rotors 0/2 take +y0, 1/3 take y1 = -y0)
        if y0 > 0.0:
            if b0 + y0 > wmax2:
                s = min(s, max(0.0, (wmax2 - b0) / y0))
            if b1 + y1 < wmin2:
                s = min(s, max(0.0, (wmin2 - b1) / y1))
            if b2 + y0 > wmax2:
                s = min(s, max(0.0, (wmax2 - b2) / y0))
            if b3 + y1 < wmin2:
                s = min(s, max(0.0, (wmin2 - b3) / y1))
        elif y0 < 0.0:
            if b0 + y0 < wmin2:
                s = min(s, max(0.0, (wmin2 - b0) / y0))
            if b1 + y1 > wmax2:
                s = min(s, max(0.0, (wmax2 - b1) / y1))
            if b2 + y0 < wmin2:
                s = min(s, max(0.0, (wmin2 - b2) / y0))
            if b3 + y1 > wmax2:
                s = min(s, max(0.0, (wmax2 - b3) / y1))
        y0 *= s
        y1 *= s
        self.saturated = saturated or s < 1.0
        q0, q1, q2, q3 = b0 + y0, b1 + y1, b2 + y0, b3 + y1
        sqrt = math.sqrt
        cmd = (wmin if q0 < wmin2 else (wmax if q0 > wmax2 else sqrt(q0)),
               wmin if q1 < wmin2 else (wmax if q1 > wmax2 else sqrt(q1)),
               wmin if q2 < wmin2 else (wmax if q2 > wmax2 else sqrt(q2)),
               wmin if q3 < wmin2 else (wmax if q3 > wmax2 else sqrt(q3)))
        self._cmd = cmd
        return cmd
