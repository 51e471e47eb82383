"""6-DOF '+' quadrotor rigid body with rotor lag, rotor gyroscopics, quadratic drag (paper §2, eq. 1-5).

Frames: world NED (gravity +z), body FRD, attitude quaternion (w, x, y, z) body -> world.

The hot path (``advance``, the body of ``step``) runs every physics step (500 Hz in ``sitl.simulation``),
so it is written with plain floats and the ``math`` module only: numpy's per-call overhead alone would
exceed the budget of one step.

Integration per step (fixed ``dt_s``):

* rotors: exact discretisation of the first-order lag ``w' = (w_cmd - w) / tau``; forces and
  moments of the step use the rotor speeds at the start of the step;
* translation: ``v+ = v + a dt``, ``x+ = x + (v + v+) dt / 2`` (exact for a constant acceleration);
* rotation: explicit midpoint for Euler's equation (the gyroscopic ``-Omega x I Omega`` term needs a
  second-order scheme to conserve angular momentum and energy to 1e-4 over seconds at 1 ms), and the
  attitude is advanced with the exact exponential map of the midpoint body rate, then renormalised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.common.frames import Vec3, euler_to_quat
from sitl.dynamics.frozen import fast_constructor
from sitl.types import GRAVITY_M_S2, QuadrotorParams, RigidBodyState, RotorCommand

# Spin sign of each rotor about body -z (up): rotors 0 and 2 counter-clockwise seen from above.
ROTOR_SPIN_SIGN = (1.0, -1.0, 1.0, -1.0)


class DynamicsError(ValueError):
    """Invalid input to the dynamics (non-positive time step, non-finite state)."""


@dataclass(frozen=True, slots=True)
class Environment:
    """External influences for one step.

    disturbance_moment_frd_nm: moment on the body, FRD, N m (e.g. paper eq. 19).
    wind_ned_m_s: air velocity relative to the ground, NED, m/s (drag acts on v - wind).
    external_force_ned_n: any other force on the body, NED, N (contact reactions).
    """

    disturbance_moment_frd_nm: Vec3 = (0.0, 0.0, 0.0)
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    external_force_ned_n: Vec3 = (0.0, 0.0, 0.0)


CALM = Environment()

_exp_cache: dict[tuple[float, float], float] = {}


def _lag_factor(dt_s: float, tau_s: float) -> float:
    key = (dt_s, tau_s)
    f = _exp_cache.get(key)
    if f is None:
        f = math.exp(-dt_s / tau_s) if tau_s > 0.0 else 0.0
        if len(_exp_cache) < 64:
            _exp_cache[key] = f
    return f


def clamp_rotor_command(w_cmd_rad_s: float, params: QuadrotorParams) -> float:
    """Commanded rotor speed the motor actually tracks, rad/s.

    A command <= 0 means the motor is stopped (disarmed: the ESC outputs nothing); any positive
    command is clamped to [rotor_speed_min_rad_s, rotor_speed_max_rad_s] (armed idle .. full).
    """
    if w_cmd_rad_s <= 0.0:
        return 0.0
    lo, hi = params.rotor_speed_min_rad_s, params.rotor_speed_max_rad_s
    return lo if w_cmd_rad_s < lo else (hi if w_cmd_rad_s > hi else w_cmd_rad_s)


def step(state: RigidBodyState, cmd: RotorCommand, dt_s: float, params: QuadrotorParams,
         env: Environment = CALM) -> tuple[RigidBodyState, Vec3]:
    """Advance the vehicle by ``dt_s`` seconds.

    Returns (new state, specific force FRD in m/s^2): the non-gravitational acceleration at the
    start of the step in body axes, i.e. what an ideal accelerometer reads ((0, 0, -g) hovering).
    """
    if not dt_s > 0.0:
        raise DynamicsError(f"dt_s must be > 0, got {dt_s!r}")
    return advance(state, cmd.rotor_speed_rad_s, dt_s, params, env.disturbance_moment_frd_nm,
                   env.wind_ned_m_s, env.external_force_ned_n)


_make_state = fast_constructor(RigidBodyState)


def advance(state: RigidBodyState, rotor_cmd_rad_s: tuple[float, float, float, float], dt_s: float,
            params: QuadrotorParams, disturbance_moment_frd_nm: Vec3, wind_ned_m_s: Vec3,
            external_force_ned_n: Vec3) -> tuple[RigidBodyState, Vec3]:
    """``step`` without the checks and the ``Environment``/``RotorCommand`` wrappers (``dt_s`` must be
    > 0): what ``sitl.simulation`` calls every physics step, so that it builds no value objects it does not
    need."""
    m = params.mass_kg
    ix, iy, iz = params.inertia_kg_m2
    kf = params.thrust_coeff_n_s2
    km = params.drag_torque_coeff_nm_s2
    arm = params.arm_length_m
    jr = params.rotor_inertia_kg_m2

    # --- rotors: forces from the current speeds, then the exact first-order lag update
    w0, w1, w2, w3 = state.rotor_speed_rad_s
    s0, s1, s2, s3 = w0 * w0, w1 * w1, w2 * w2, w3 * w3
    thrust = kf * (s0 + s1 + s2 + s3)
    mx = arm * kf * (s3 - s1)
    my = arm * kf * (s0 - s2)
    mz = km * (s0 + s2 - s1 - s3)
    # rotor angular momentum along body z (FRD): CCW-from-above rotors spin about -z
    hrz = -jr * (w0 - w1 + w2 - w3)

    f = _lag_factor(dt_s, params.motor_time_constant_s)
    g = 1.0 - f
    c0, c1, c2, c3 = rotor_cmd_rad_s
    lo, hi = params.rotor_speed_min_rad_s, params.rotor_speed_max_rad_s
    c0 = 0.0 if c0 <= 0.0 else (lo if c0 < lo else (hi if c0 > hi else c0))
    c1 = 0.0 if c1 <= 0.0 else (lo if c1 < lo else (hi if c1 > hi else c1))
    c2 = 0.0 if c2 <= 0.0 else (lo if c2 < lo else (hi if c2 > hi else c2))
    c3 = 0.0 if c3 <= 0.0 else (lo if c3 < lo else (hi if c3 > hi else c3))
    rotors = (f * w0 + g * c0, f * w1 + g * c1, f * w2 + g * c2, f * w3 + g * c3)

    # --- attitude: rotation matrix body -> world from q
    qw, qx, qy, qz = state.attitude_q
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    r00 = 1.0 - 2.0 * (yy + zz)
    r01 = 2.0 * (xy - wz)
    r02 = 2.0 * (xz + wy)
    r10 = 2.0 * (xy + wz)
    r11 = 1.0 - 2.0 * (xx + zz)
    r12 = 2.0 * (yz - wx)
    r20 = 2.0 * (xz - wy)
    r21 = 2.0 * (yz + wx)
    r22 = 1.0 - 2.0 * (xx + yy)

    # --- forces in body axes: thrust (-z), quadratic drag on the airspeed, external (contact)
    vn, ve, vd = state.velocity_ned_m_s
    wn, we, wd = wind_ned_m_s
    an, ae, ad = vn - wn, ve - we, vd - wd
    ub = r00 * an + r10 * ae + r20 * ad
    vb = r01 * an + r11 * ae + r21 * ad
    wb = r02 * an + r12 * ae + r22 * ad
    cdx, cdy, cdz = params.drag_coeff_n_s2_m2
    fx = -cdx * ub * abs(ub)
    fy = -cdy * vb * abs(vb)
    fz = -cdz * wb * abs(wb) - thrust
    en, ee, ed = external_force_ned_n
    if en or ee or ed:
        fx += r00 * en + r10 * ee + r20 * ed
        fy += r01 * en + r11 * ee + r21 * ed
        fz += r02 * en + r12 * ee + r22 * ed
    inv_m = 1.0 / m
    sfx, sfy, sfz = fx * inv_m, fy * inv_m, fz * inv_m

    # --- translation (NED): a = R f/m + g e_z; trapezoidal position update
    acc_n = r00 * sfx + r01 * sfy + r02 * sfz
    acc_e = r10 * sfx + r11 * sfy + r12 * sfz
    acc_d = r20 * sfx + r21 * sfy + r22 * sfz + GRAVITY_M_S2
    vn1 = vn + acc_n * dt_s
    ve1 = ve + acc_e * dt_s
    vd1 = vd + acc_d * dt_s
    pn, pe, pd = state.position_ned_m
    h = 0.5 * dt_s
    position = (pn + (vn + vn1) * h, pe + (ve + ve1) * h, pd + (vd + vd1) * h)

    # --- rotation (FRD): I W' = M - W x (I W + h_r), explicit midpoint
    dmx, dmy, dmz = disturbance_moment_frd_nm
    mx += dmx
    my += dmy
    mz += dmz
    p, q, r = state.angular_velocity_frd_rad_s
    # h_r = (0, 0, hrz): -W x h_r = (-q hrz, p hrz, 0)
    pd_ = (mx - (q * (iz * r + hrz) - r * iy * q)) / ix
    qd_ = (my - (r * ix * p - p * (iz * r + hrz))) / iy
    rd_ = (mz - (p * iy * q - q * ix * p)) / iz
    pm, qm, rm = p + pd_ * h, q + qd_ * h, r + rd_ * h
    pd_ = (mx - (qm * (iz * rm + hrz) - rm * iy * qm)) / ix
    qd_ = (my - (rm * ix * pm - pm * (iz * rm + hrz))) / iy
    rd_ = (mz - (pm * iy * qm - qm * ix * pm)) / iz
    p1, q1, r1 = p + pd_ * dt_s, q + qd_ * dt_s, r + rd_ * dt_s

    # --- attitude: q+ = q (x) exp(W_mid dt / 2), W_mid = (W + W+) / 2 (second order)
    op, oq, orr = (p + p1) * 0.5, (q + q1) * 0.5, (r + r1) * 0.5
    rate = math.sqrt(op * op + oq * oq + orr * orr)
    half = rate * h
    if half > 1e-12:
        dw = math.cos(half)
        sk = math.sin(half) / rate
    else:
        dw = 1.0 - 0.5 * half * half
        sk = h
    dx, dy, dz = op * sk, oq * sk, orr * sk
    nw = qw * dw - qx * dx - qy * dy - qz * dz
    nx = qw * dx + qx * dw + qy * dz - qz * dy
    ny = qw * dy - qx * dz + qy * dw + qz * dx
    nz = qw * dz + qx * dy - qy * dx + qz * dw
    inv_n = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    quat = (nw * inv_n, nx * inv_n, ny * inv_n, nz * inv_n)

    new = _make_state(position, (vn1, ve1, vd1), quat, (p1, q1, r1), rotors)
    return new, (sfx, sfy, sfz)


def rotor_wrench(params: QuadrotorParams, rotor_speed_rad_s: tuple[float, float, float, float]
                 ) -> tuple[float, Vec3]:
    """Total thrust (N, along body -z) and rotor moment (FRD, N m) for the given rotor speeds."""
    w0, w1, w2, w3 = rotor_speed_rad_s
    s0, s1, s2, s3 = w0 * w0, w1 * w1, w2 * w2, w3 * w3
    kf, km, arm = params.thrust_coeff_n_s2, params.drag_torque_coeff_nm_s2, params.arm_length_m
    return (kf * (s0 + s1 + s2 + s3),
            (arm * kf * (s3 - s1), arm * kf * (s0 - s2), km * (s0 + s2 - s1 - s3)))


def mixer_matrix(params: QuadrotorParams) -> list[list[float]]:
    """4x4 matrix A with [T, Mx, My, Mz] = A @ [w0^2, w1^2, w2^2, w3^2] (N, N m; w in rad/s)."""
    kf, km, arm = params.thrust_coeff_n_s2, params.drag_torque_coeff_nm_s2, params.arm_length_m
    lk = arm * kf
    return [[kf, kf, kf, kf],
            [0.0, -lk, 0.0, lk],
            [lk, 0.0, -lk, 0.0],
            [km, -km, km, -km]]


def initial_state(position_ned_m: Vec3, velocity_ned_m_s: Vec3, yaw_rad: float,
                  params: QuadrotorParams, airborne: bool) -> RigidBodyState:
    """Level vehicle at rest in rotation with the given yaw; rotors at hover speed if airborne, else 0."""
    w = params.hover_rotor_speed_rad_s if airborne else 0.0
    return RigidBodyState(
        position_ned_m=(float(position_ned_m[0]), float(position_ned_m[1]), float(position_ned_m[2])),
        velocity_ned_m_s=(float(velocity_ned_m_s[0]), float(velocity_ned_m_s[1]),
                          float(velocity_ned_m_s[2])),
        attitude_q=euler_to_quat(0.0, 0.0, yaw_rad),
        angular_velocity_frd_rad_s=(0.0, 0.0, 0.0),
        rotor_speed_rad_s=(w, w, w, w),
    )
