"""The autopilot's state estimator: from sensor samples only (never the true state).

* Attitude: Mahony-style complementary filter at IMU rate. The gyro is integrated; the
  accelerometer pulls roll/pitch towards the measured specific force, compensated by the kinematic
  acceleration estimated from the GPS velocity derivative (low-passed), with a low gain; the
  magnetometer pulls the heading towards a reference field (learnt at ``reset`` or given); both
  feed a gyro-bias integrator.
* Position / velocity: constant-gain observer per NED axis at IMU rate, driven by the accelerometer
  rotated to NED (+ gravity, - estimated NED accelerometer bias). GPS (10 Hz, ~100 ms latency) is
  fused against the *delayed* state from a ring buffer of past predictions (plus the corrections
  applied since), so the latency does not bias the estimate. Baro (with an estimated offset, slow)
  and radar (only near a flat ground at ``ground_z_ned_m`` and when consistent with it) correct z.
* Radar gives ``height_above_surface_m`` (slant range times the cosine of the tilt).

Plain floats, no numpy: ``update_imu`` runs once per IMU sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.common.frames import Quat, Vec3
from sitl.dynamics.frozen import fast_constructor
from sitl.types import (
    GRAVITY_M_S2,
    BaroSample,
    EstimatedState,
    GpsSample,
    ImuSample,
    MagSample,
    RangeSample,
)

_make_estimate = fast_constructor(EstimatedState)   # every physics step, and for telemetry
MAG_LEARN_SAMPLES = 50      # mag samples averaged to learn the reference heading (1 s at 50 Hz)


@dataclass(frozen=True, slots=True)
class EstimatorGains:
    """Tuning of the constant-gain estimator (rates are the nominal sensor rates).

    Complementary filter (continuous-time gains, applied per IMU sample times dt):
      acc_tilt_gain_rad_s: roll/pitch correction from the accelerometer, 1/s (time constant 1/k).
      mag_yaw_gain_rad_s: heading correction from the magnetometer, 1/s.
      gyro_bias_gain: bias integrator gain, 1/s^2.
      kin_acc_cutoff_s: time constant of the low-pass on the GPS velocity derivative, s.
      acc_gate_m_s2: the tilt correction fades to zero as | |f| - g | or the GPS-derived acceleration
        approach this, m/s^2 (manoeuvring: trust the gyro).
    Position observer (per-sample gains, dimensionless or as noted):
      gps_pos_gain / gps_vel_from_pos_gain_1_s: position innovation -> position / velocity (1/s).
      gps_vel_gain: velocity innovation -> velocity.
      acc_bias_gain_1_s: velocity innovation -> NED accelerometer bias (1/s).
      gps_vel_tilt_gain_1_s: horizontal velocity innovation / g -> tilt correction rate (1/s): a tilt
        error psi makes the NED-rotated accelerometer wrong by g x psi, which the GPS velocity sees; this
        corrects roll/pitch through manoeuvres, when the accelerometer's direction is gated off (what
        EKF2's velocity-tilt cross-covariance does). 0: off.
      gps_z_pos_gain, baro_gain, baro_offset_gain: vertical channel (per sample).
      radar_gain, radar_vel_gain_1_s: radar z correction near the ground (per sample; 1/s).
      radar_max_use_m: radar used for z only below this height; radar_gate_m: and only when it agrees
        with the ground within this; radar_step_m: a jump of the radar's residual by more than this
        from one sample to the next is the surface below stepping (the edge of the platform's roof),
        not the estimate drifting: it is taken into a terrain offset instead of into z (PX4's EKF2
        likewise keeps the terrain apart from the height). Without it a roof lower than radar_gate_m
        would pull z by the roof's height while the vehicle holds above it.
    """

    acc_tilt_gain_rad_s: float = 0.5
    acc_gate_m_s2: float = 1.0
    mag_yaw_gain_rad_s: float = 0.3
    gyro_bias_gain: float = 0.05
    kin_acc_cutoff_s: float = 0.1
    gps_pos_gain: float = 0.12
    gps_vel_from_pos_gain_1_s: float = 0.25
    gps_vel_gain: float = 0.25
    acc_bias_gain_1_s: float = 0.05
    gps_vel_tilt_gain_1_s: float = 1.0
    gps_z_pos_gain: float = 0.04
    baro_gain: float = 0.005
    baro_offset_gain: float = 0.03
    radar_gain: float = 0.1
    radar_vel_gain_1_s: float = 0.5
    radar_max_use_m: float = 10.0
    radar_gate_m: float = 0.5
    radar_step_m: float = 0.1


class StateEstimator:
    """Complementary attitude filter + constant-gain delayed-GPS position observer.

    imu_rate_hz: nominal IMU rate (sizes the history buffer); gps_delay_s: latency of the GPS
    samples relative to their ``time_s`` stamp (0 when ``time_s`` already is the time of
    measurement); history_s: length of the delayed-state buffer, s; ground_z_ned_m: NED z of the
    flat ground around home (0: home is on the ground).
    """

    def __init__(self, imu_rate_hz: float = 1000.0, gps_delay_s: float = 0.1,
                 gains: EstimatorGains | None = None, ground_z_ned_m: float = 0.0,
                 history_s: float = 0.4) -> None:
        self.gains = gains or EstimatorGains()
        self.imu_rate_hz = float(imu_rate_hz)
        self.gps_delay_s = float(gps_delay_s)
        self.ground_z_ned_m = float(ground_z_ned_m)
        self._hist_n = max(2, int(round(history_s * imu_rate_hz)))
        self.reset()

    # ------------------------------------------------------------------ init
    def reset(self, time_s: float = 0.0, position_ned_m: Vec3 = (0.0, 0.0, 0.0),
              velocity_ned_m_s: Vec3 = (0.0, 0.0, 0.0), attitude_q: Quat = (1.0, 0.0, 0.0, 0.0),
              gyro_bias_frd_rad_s: Vec3 = (0.0, 0.0, 0.0),
              mag_reference_ned_gauss: Vec3 | None = None) -> None:
        """Initialise at a known pose (like PX4 after EKF convergence).

        mag_reference_ned_gauss: the earth field in NED; None learns its heading as the mean of the
        first MAG_LEARN_SAMPLES samples rotated to NED with the attitude estimate (no yaw correction
        meanwhile).
        """
        self._t = float(time_s)
        self._px, self._py, self._pz = (float(v) for v in position_ned_m)
        self._vx, self._vy, self._vz = (float(v) for v in velocity_ned_m_s)
        w, x, y, z = attitude_q
        n = math.sqrt(w * w + x * x + y * y + z * z)
        self._qw, self._qx, self._qy, self._qz = w / n, x / n, y / n, z / n
        self._bgx, self._bgy, self._bgz = (float(v) for v in gyro_bias_frd_rad_s)
        self._bax = self._bay = self._baz = 0.0      # NED accelerometer bias, m/s^2
        self._wx = self._wy = self._wz = 0.0          # bias-corrected rate, rad/s
        self._ax = self._ay = self._az = 0.0          # kinematic acceleration (IMU), m/s^2
        # kinematic acceleration from the GPS velocity derivative (for the tilt correction)
        self._kax = self._kay = self._kaz = 0.0
        self._last_gps_t: float | None = None
        self._last_gps_v: Vec3 = (0.0, 0.0, 0.0)
        # cumulative observer corrections (for the delayed-state innovation)
        self._cpx = self._cpy = self._cpz = 0.0
        self._cvx = self._cvy = self._cvz = 0.0
        nh = self._hist_n
        entry = (self._t, self._px, self._py, self._pz, self._vx, self._vy, self._vz,
                 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._hist: list[tuple[float, ...]] = [entry] * nh
        self._hi = 0
        self._mag_ref_h: tuple[float, float] | None = None
        self._mag_learn = 0
        self._mag_sum_n = self._mag_sum_e = 0.0
        if mag_reference_ned_gauss is not None:
            self._set_mag_ref(mag_reference_ned_gauss)
            self._mag_learn = MAG_LEARN_SAMPLES
        self._yaw_err = 0.0
        self._tilt_ned_x = self._tilt_ned_y = 0.0    # tilt correction rate from the GPS velocity, rad/s
        self._baro_offset_m: float | None = None
        self._last_baro_alt = 0.0
        self._height_m = math.nan
        self._height_t = -math.inf
        self._terrain_offset_m = 0.0                 # surface below above the ground plane (radar steps)
        self._rng_res_prev: tuple[float, float] | None = None     # (time, residual) of the last sample
        self.imu_count = 0

    def _set_mag_ref(self, m_ned: Vec3) -> None:
        hn, he = m_ned[0], m_ned[1]
        norm = math.hypot(hn, he)
        self._mag_ref_h = (hn / norm, he / norm) if norm > 1e-9 else None

    # ------------------------------------------------------------------ IMU
    def update_imu(self, imu: ImuSample) -> None:
        """Propagate attitude and position/velocity by one IMU sample."""
        t = imu.time_s
        dt = t - self._t
        if dt <= 0.0:
            return
        if dt > 0.05:
            dt = 0.05
        self._t = t
        g = self.gains
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        fx, fy, fz = imu.specific_force_frd_m_s2
        gx, gy, gz = imu.angular_velocity_frd_rad_s
        # rotation matrix body -> NED
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - qw * qz)
        r02 = 2.0 * (qx * qz + qw * qy)
        r10 = 2.0 * (qx * qy + qw * qz)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r12 = 2.0 * (qy * qz - qw * qx)
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        # ---- tilt correction: measured vs predicted specific force (body)
        ex = ey = ez = 0.0
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        if fn > 2.0:
            ux, uy, uz = self._kax, self._kay, self._kaz - GRAVITY_M_S2   # a - g (NED)
            px = r00 * ux + r10 * uy + r20 * uz
            py = r01 * ux + r11 * uy + r21 * uz
            pz = r02 * ux + r12 * uy + r22 * uz
            pn = math.sqrt(px * px + py * py + pz * pz)
            if pn > 2.0:
                k = 1.0 / (fn * pn)
                ex = (fy * pz - fz * py) * k
                ey = (fz * px - fx * pz) * k
                ez = (fx * py - fy * px) * k
        # trust the accelerometer's direction less the further its norm is from g: under sustained
        # manoeuvring acceleration the (delayed, GPS-derived) compensation lags and would tilt us wrong
        # (and while the GPS says we are accelerating): the gyro alone holds the attitude through a
        # manoeuvre of a few seconds (bias 0.002 rad/s -> 0.3 deg over 3 s)
        kin = math.sqrt(self._kax * self._kax + self._kay * self._kay + self._kaz * self._kaz)
        gate = g.acc_gate_m_s2
        k1 = 1.0 - abs(fn - GRAVITY_M_S2) / gate
        k2 = 1.0 - kin / gate
        # max(0.0, k) as a comparison (the same result, NaN included)
        ka = g.acc_tilt_gain_rad_s * (k1 if k1 > 0.0 else 0.0) * (k2 if k2 > 0.0 else 0.0)
        ex *= ka
        ey *= ka
        ez *= ka
        # ---- heading correction (computed at mag rate, applied as a world-z rate)
        # ---- GPS-velocity tilt correction (an NED rotation rate, set at GPS rate) mapped to body
        tnx, tny = self._tilt_ned_x, self._tilt_ned_y
        if tnx != 0.0 or tny != 0.0:
            ex += r00 * tnx + r10 * tny
            ey += r01 * tnx + r11 * tny
            ez += r02 * tnx + r12 * tny
        ye = self._yaw_err
        if ye != 0.0:
            km = g.mag_yaw_gain_rad_s * ye
            ex += r20 * km
            ey += r21 * km
            ez += r22 * km
        kb = g.gyro_bias_gain * dt
        self._bgx -= kb * ex
        self._bgy -= kb * ey
        self._bgz -= kb * ez
        wx = gx - self._bgx
        wy = gy - self._bgy
        wz = gz - self._bgz
        self._wx, self._wy, self._wz = wx, wy, wz
        ox = wx + ex
        oy = wy + ey
        oz = wz + ez
        h = 0.5 * dt
        nw = qw - h * (qx * ox + qy * oy + qz * oz)
        nx = qx + h * (qw * ox + qy * oz - qz * oy)
        ny = qy + h * (qw * oy - qx * oz + qz * ox)
        nz = qz + h * (qw * oz + qx * oy - qy * ox)
        inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        self._qw, self._qx, self._qy, self._qz = nw * inv, nx * inv, ny * inv, nz * inv
        # ---- translational prediction with the NED accelerometer
        ax = r00 * fx + r01 * fy + r02 * fz - self._bax
        ay = r10 * fx + r11 * fy + r12 * fz - self._bay
        az = r20 * fx + r21 * fy + r22 * fz + GRAVITY_M_S2 - self._baz
        self._ax, self._ay, self._az = ax, ay, az
        hdt = 0.5 * dt * dt
        self._px += self._vx * dt + ax * hdt
        self._py += self._vy * dt + ay * hdt
        self._pz += self._vz * dt + az * hdt
        self._vx += ax * dt
        self._vy += ay * dt
        self._vz += az * dt
        hi = self._hi + 1
        if hi == self._hist_n:
            hi = 0
        self._hi = hi
        self._hist[hi] = (t, self._px, self._py, self._pz, self._vx, self._vy, self._vz,
                          self._cpx, self._cpy, self._cpz, self._cvx, self._cvy, self._cvz)
        self.imu_count += 1

    def _delayed(self, t_meas: float) -> tuple[float, ...]:
        """State at ``t_meas`` from the buffer, with the corrections applied since then added."""
        back = int(round((self._t - t_meas) * self.imu_rate_hz))
        if back < 0:
            back = 0
        elif back >= self._hist_n:
            back = self._hist_n - 1
        e = self._hist[(self._hi - back) % self._hist_n]
        return (e[1] + self._cpx - e[7], e[2] + self._cpy - e[8], e[3] + self._cpz - e[9],
                e[4] + self._cvx - e[10], e[5] + self._cvy - e[11], e[6] + self._cvz - e[12])

    def _correct(self, dpx: float, dpy: float, dpz: float, dvx: float, dvy: float, dvz: float) -> None:
        self._px += dpx
        self._py += dpy
        self._pz += dpz
        self._vx += dvx
        self._vy += dvy
        self._vz += dvz
        self._cpx += dpx
        self._cpy += dpy
        self._cpz += dpz
        self._cvx += dvx
        self._cvy += dvy
        self._cvz += dvz

    # ------------------------------------------------------------------ aiding
    def update_gps(self, gps: GpsSample) -> None:
        """Fuse a GPS fix against the delayed state (needs fix_type >= 3)."""
        if gps.fix_type < 3:
            return
        g = self.gains
        t_meas = gps.time_s - self.gps_delay_s
        dpx, dpy, dpz, dvx_, dvy_, dvz_ = self._delayed(t_meas)
        gp, gv = gps.position_ned_m, gps.velocity_ned_m_s
        rpx, rpy, rpz = gp[0] - dpx, gp[1] - dpy, gp[2] - dpz
        rvx, rvy, rvz = gv[0] - dvx_, gv[1] - dvy_, gv[2] - dvz_
        # kinematic acceleration from the GPS velocity derivative (for the tilt correction)
        if self._last_gps_t is not None:
            dtg = gps.time_s - self._last_gps_t
            if 1e-3 < dtg < 1.0:
                lv = self._last_gps_v
                a = dtg / (dtg + g.kin_acc_cutoff_s)
                self._kax += a * ((gv[0] - lv[0]) / dtg - self._kax)
                self._kay += a * ((gv[1] - lv[1]) / dtg - self._kay)
                self._kaz += a * ((gv[2] - lv[2]) / dtg - self._kaz)
        self._last_gps_t = gps.time_s
        self._last_gps_v = (gv[0], gv[1], gv[2])
        dtg = 0.1
        kp, kvp, kv = g.gps_pos_gain, g.gps_vel_from_pos_gain_1_s * dtg, g.gps_vel_gain
        kpz = g.gps_z_pos_gain
        self._correct(kp * rpx, kp * rpy, kpz * rpz,
                      kv * rvx + kvp * rpx, kv * rvy + kvp * rpy, kv * rvz + kvp * rpz * (kpz / kp))
        # est tilted by psi (NED) => est NED accel off by (-g psi_y, g psi_x): rotate back, -k psi
        kt = g.gps_vel_tilt_gain_1_s / GRAVITY_M_S2
        self._tilt_ned_x, self._tilt_ned_y = kt * rvy, -kt * rvx
        kb = g.acc_bias_gain_1_s
        self._bax -= kb * rvx
        self._bay -= kb * rvy
        self._baz -= kb * rvz
        # baro offset follows GPS altitude very slowly
        if self._baro_offset_m is not None:
            target = self._last_baro_alt + gp[2]      # baro alt - GPS alt
            self._baro_offset_m += g.baro_offset_gain * (target - self._baro_offset_m)

    def update_baro(self, b: BaroSample) -> None:
        """Fuse a barometric altitude (above home, positive up) with an estimated offset."""
        alt = b.altitude_m
        self._last_baro_alt = alt
        if self._baro_offset_m is None:
            self._baro_offset_m = alt + self._pz       # alt - (-z)
            return
        r = -(alt - self._baro_offset_m) - self._pz
        k = self.gains.baro_gain
        self._correct(0.0, 0.0, k * r, 0.0, 0.0, 0.0)

    def update_mag(self, m: MagSample) -> None:
        """Heading error from the magnetometer (used by the next IMU updates)."""
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        bx, by, bz = m.field_frd_gauss
        # rotate to NED (horizontal components only)
        mn = (1.0 - 2.0 * (qy * qy + qz * qz)) * bx + 2.0 * (qx * qy - qw * qz) * by \
            + 2.0 * (qx * qz + qw * qy) * bz
        me = 2.0 * (qx * qy + qw * qz) * bx + (1.0 - 2.0 * (qx * qx + qz * qz)) * by \
            + 2.0 * (qy * qz - qw * qx) * bz
        if self._mag_learn < MAG_LEARN_SAMPLES:
            # learn the reference heading as the mean of the first samples (no correction meanwhile)
            self._mag_learn += 1
            self._mag_sum_n += mn
            self._mag_sum_e += me
            self._set_mag_ref((self._mag_sum_n, self._mag_sum_e, 0.0))
            self._yaw_err = 0.0
            return
        if self._mag_ref_h is None:
            return
        rn, re = self._mag_ref_h
        # signed angle from measured heading to the reference heading
        self._yaw_err = math.atan2(mn * re - me * rn, mn * rn + me * re)

    def update_range(self, r: RangeSample) -> None:
        """Radar: height above the surface below; z correction only near a flat ground."""
        d = r.distance_m
        if not (r.min_distance_m < d < r.max_distance_m) or not math.isfinite(d):
            self._height_m = math.nan
            self._rng_res_prev = None
            return
        qx, qy = self._qx, self._qy
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        h = d * r22
        self._height_m = h
        self._height_t = r.time_s
        g = self.gains
        if h < g.radar_max_use_m:
            z_meas = self.ground_z_ned_m - h
            res = z_meas - self._pz
            prev = self._rng_res_prev
            if prev is not None and r.time_s - prev[0] <= 0.1:
                if abs(res - prev[1]) > g.radar_step_m:
                    self._terrain_offset_m += res - prev[1]      # the surface below stepped
            else:
                # (re)start after a gap: the ground if the radar agrees with it, else an unknown surface
                self._terrain_offset_m = 0.0 if abs(res) < g.radar_step_m else res
            self._rng_res_prev = (r.time_s, res)
            res -= self._terrain_offset_m
            if abs(res) < g.radar_gate_m and abs(self._terrain_offset_m) < g.radar_step_m:
                k = g.radar_gain
                self._correct(0.0, 0.0, k * res, 0.0, 0.0, g.radar_vel_gain_1_s * 0.02 * res)

    # ------------------------------------------------------------------ output
    def estimate(self) -> EstimatedState:
        h = self._height_m if self._t - self._height_t < 0.2 else math.nan
        return _make_estimate(self._t, (self._px, self._py, self._pz), (self._vx, self._vy, self._vz),
                              (self._qw, self._qx, self._qy, self._qz), (self._wx, self._wy, self._wz),
                              (self._ax, self._ay, self._az), h)

    @property
    def gyro_bias_frd_rad_s(self) -> Vec3:
        return (self._bgx, self._bgy, self._bgz)
