"""PX4-style PID cascade: the fair baseline for the INDI controller.

Same structure and the same loop bandwidths as ``sitl.autopilot.indi`` (same position/velocity and
attitude/rate proportional gains, taken from ``IndiGains``), plus what a PX4 user has:

* outer: vel_sp = V_d + POS_KP (P_d - P); a_sp = a_ff + VEL_KP (vel_sp - V) + VEL_I int(vel_sp - V)
  (PX4 MPC_XY_VEL_I_ACC / MPC_Z_VEL_I_ACC, clamped anti-windup); thrust vector from the nominal hover
  model: f = a_sp - g e_z, body z along -f, T = m |f| (= m (g - a_z) / cos(tilt)), tilt limited by
  reducing the horizontal part (vertical priority, as PX4), a thrust beyond the maximum resolved
  vertical first with PX4's horizontal margin (``indi.thrust_vector_to_attitude``).
* inner: rate_sp = ATT_KP * attitude error; angular acceleration command
  = RATE_KP e + RATE_I int(e) + RATE_D d(-Omega_f)/dt (PX4 MC_*RATE_P/I/D), moment = I * that,
  rotor speeds by the inverse mixer (sqrt of A^-1 [T, M]), yaw desaturated first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.common.frames import Quat, Vec3, quat_to_euler
from sitl.autopilot.filters import Butterworth2
from sitl.autopilot.indi import (
    IndiGains,
    attitude_with_yaw,
    clamp_thrust,
    desired_acceleration_ned,
    inverse_mixer,
    max_command_thrust_n,
    resolve_yaw,
    thrust_vector_to_attitude,
    tilt_prioritized_error_frd,
)
from sitl.types import (
    GRAVITY_M_S2,
    AttitudeThrustSetpoint,
    EstimatedState,
    QuadrotorParams,
    TrajectorySetpoint,
)


@dataclass(frozen=True, slots=True)
class PidGains:
    """The PID-specific terms (the proportional gains come from ``IndiGains``).

    vel_i_xy, vel_i_z: velocity-error integral gains, 1/s^2 (PX4 MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC).
    vel_i_max: clamp of the integral term, m/s^2.
    rate_i, yaw_rate_i: rate-error integral gains, 1/s^2 (PX4 MC_ROLLRATE_I, ...).
    rate_i_max: clamp of the rate integral term, rad/s^2.
    rate_d: rate derivative gain, dimensionless (angular accel per angular accel), on -Omega_f.
    d_filt_hz: low-pass on the gyro for the D term, Hz.

    The defaults are tuned, not detuned: the best of a sweep on the noise-free eq. 19 hover + 3 m/s
    track, subject to a rate-loop phase margin of about 30 deg (linear model: (RATE_KP + rate_i/s)
    (1 + ATT_KP/s) e^(-1.5 ms s) / (s (1 + 20 ms s))). The rate integrator is what rejects eq. 19 in
    the PID, and more of it keeps helping the noise-free numbers until the loop is nearly unstable,
    so the phase margin bounds rate_i.
    """

    vel_i_xy: float = 3.0
    vel_i_z: float = 2.0
    vel_i_max: float = 4.0
    rate_i: float = 200.0
    yaw_rate_i: float = 10.0
    rate_i_max: float = 10.0
    rate_d: float = 0.0
    d_filt_hz: float = 30.0


class PidOuterLoop:
    """Position/velocity PID with acceleration feed-forward -> attitude/thrust (hover model)."""

    def __init__(self, params: QuadrotorParams, gains: IndiGains, pid: PidGains | None = None,
                 rate_hz: float = 200.0) -> None:
        self.params = params
        self.gains = gains
        self.pid = pid or PidGains()
        self.dt_s = 1.0 / rate_hz
        self.reset()

    def reset(self) -> None:
        self._ix = self._iy = self._iz = 0.0
        self._yaw_hold: float | None = None
        self.last_setpoint: AttitudeThrustSetpoint | None = None

    def update(self, est: EstimatedState, sp: TrajectorySetpoint) -> AttitudeThrustSetpoint:
        g, k = self.gains, self.pid
        roll, pitch, yaw = quat_to_euler(est.attitude_q)
        # PD part (shared with INDI); the velocity error follows from it: (a - a_ff) / VEL_KP
        ax, ay, az = desired_acceleration_ned(sp, est, g.pos_kp, g.vel_kp)
        if g.vel_kp > 0.0:
            ad = sp.acceleration_ned_m_s2
            evx = (ax - (ad[0] if ad[0] == ad[0] else 0.0)) / g.vel_kp
            evy = (ay - (ad[1] if ad[1] == ad[1] else 0.0)) / g.vel_kp
            evz = (az - (ad[2] if ad[2] == ad[2] else 0.0)) / g.vel_kp
            dt = self.dt_s
            lim = k.vel_i_max
            self._ix = max(-lim, min(lim, self._ix + k.vel_i_xy * evx * dt))
            self._iy = max(-lim, min(lim, self._iy + k.vel_i_xy * evy * dt))
            self._iz = max(-lim, min(lim, self._iz + k.vel_i_z * evz * dt))
        f = (ax + self._ix, ay + self._iy, az + self._iz - GRAVITY_M_S2)
        t_max = max_command_thrust_n(self.params)
        r_d, p_d, t_d = thrust_vector_to_attitude(f, yaw, self.params.mass_kg, math.radians(g.tilt_max_deg),
                                                  t_max, g.thr_xy_marg * self.params.max_thrust_n)
        t_d = clamp_thrust(t_d, self.params)
        yaw_d, self._yaw_hold = resolve_yaw(sp.yaw_rad, yaw, self._yaw_hold)
        out = AttitudeThrustSetpoint(attitude_with_yaw(r_d, p_d, yaw, yaw_d), t_d)
        self.last_setpoint = out
        return out


class PidInnerLoop:
    """Attitude P -> rate PID -> moments (I * angular accel) -> inverse mixer -> rotor speeds."""

    def __init__(self, params: QuadrotorParams, gains: IndiGains, pid: PidGains | None = None,
                 rate_hz: float = 1000.0) -> None:
        self.params = params
        self.gains = gains
        self.pid = pid or PidGains()
        self.rate_hz = float(rate_hz)
        self._ainv = inverse_mixer(params)
        self._gyro_f = Butterworth2(self.pid.d_filt_hz, rate_hz, 3)
        self.reset()

    def reset(self, angular_velocity_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)) -> None:
        self._i0 = self._i1 = self._i2 = 0.0
        self._gyro_f.reset(angular_velocity_frd_rad_s)
        self._prev_gf = tuple(float(v) for v in angular_velocity_frd_rad_s)

    def update(self, attitude_q: Quat, angular_velocity_frd_rad_s: Vec3,
               sp: AttitudeThrustSetpoint) -> tuple[float, float, float, float]:
        g, k, p = self.gains, self.pid, self.params
        dt = 1.0 / self.rate_hz
        ox, oy, oz = angular_velocity_frd_rad_s
        e0, e1, e2 = tilt_prioritized_error_frd(attitude_q, sp.attitude_q)
        rmax = math.radians(g.rate_max_dps)
        rs0, rs1, rs2 = g.att_kp * e0, g.att_kp * e1, g.yaw_kp * e2 + sp.yaw_rate_ff_rad_s
        rs0 = rmax if rs0 > rmax else (-rmax if rs0 < -rmax else rs0)
        rs1 = rmax if rs1 > rmax else (-rmax if rs1 < -rmax else rs1)
        rs2 = rmax if rs2 > rmax else (-rmax if rs2 < -rmax else rs2)
        r0, r1, r2 = rs0 - ox, rs1 - oy, rs2 - oz
        lim = k.rate_i_max
        self._i0 = max(-lim, min(lim, self._i0 + k.rate_i * r0 * dt))
        self._i1 = max(-lim, min(lim, self._i1 + k.rate_i * r1 * dt))
        self._i2 = max(-lim, min(lim, self._i2 + k.yaw_rate_i * r2 * dt))
        gfx, gfy, gfz = self._gyro_f.update3(ox, oy, oz)
        pf = self._prev_gf
        self._prev_gf = (gfx, gfy, gfz)
        kd = k.rate_d * self.rate_hz
        al0 = g.rate_kp * r0 + self._i0 - kd * (gfx - pf[0])
        al1 = g.rate_kp * r1 + self._i1 - kd * (gfy - pf[1])
        al2 = g.yaw_rate_kp * r2 + self._i2 - kd * (gfz - pf[2])
        ix, iy, iz = p.inertia_kg_m2
        mx, my, mz = ix * al0, iy * al1, iz * al2
        t = sp.thrust_n
        ai = self._ainv
        wmin2 = p.rotor_speed_min_rad_s ** 2
        wmax2 = p.rotor_speed_max_rad_s ** 2
        base = [0.0] * 4
        yaw = [0.0] * 4
        for i in range(4):
            row = ai[i]
            base[i] = row[0] * t + row[1] * mx + row[2] * my
            yaw[i] = row[3] * mz
        # yaw desaturation in w^2, then sqrt
        s = 1.0
        for i in range(4):
            u, y = base[i], yaw[i]
            if y > 0.0 and u + y > wmax2:
                s = min(s, max(0.0, (wmax2 - u) / y))
            elif y < 0.0 and u + y < wmin2:
                s = min(s, max(0.0, (wmin2 - u) / y))
        out = [0.0] * 4
        for i in range(4):
            w2 = base[i] + s * yaw[i]
            w2 = wmin2 if w2 < wmin2 else (wmax2 if w2 > wmax2 else w2)
            out[i] = math.sqrt(w2)
        return out[0], out[1], out[2], out[3]
