"""Simulated sensors from the true state: IMU, GPS, barometer, magnetometer, downward radar.

Seeded and deterministic: each sensor draws from its own ``random.Random`` (seeded from the suite
seed and the sensor's name), so the samples depend only on the seed and that sensor's call sequence.
With ``noise=False`` every sensor returns the exact value (no noise, zero biases, zero drift); GPS
latency is physical and kept in both modes.

The caller decides when to call each sensor (rates below). Nothing here reads a clock.
"""

from __future__ import annotations

import dataclasses
import math
import random
from collections import deque
from dataclasses import dataclass

from companion.common.frames import Vec3, quat_rotate_inverse
from sitl.dynamics.frozen import fast_constructor
from sitl.types import (
    BaroSample,
    GpsSample,
    ImuSample,
    MagSample,
    QuadrotorParams,
    RangeSample,
    RigidBodyState,
)

# the rates sitl.simulation calls the sensors at (the caller decides; nothing here reads them)
IMU_RATE_HZ = 500.0
GPS_RATE_HZ = 10.0
BARO_RATE_HZ = 50.0
MAG_RATE_HZ = 50.0
RADAR_RATE_HZ = 50.0

# IMU (1-sigma)
ACCEL_NOISE_M_S2 = 0.02
ACCEL_BIAS_INITIAL_M_S2 = 0.02
ACCEL_BIAS_RANDOM_WALK_M_S2_SQRT_S = 0.002
GYRO_NOISE_RAD_S = 0.003
GYRO_BIAS_INITIAL_RAD_S = 0.002
GYRO_BIAS_RANDOM_WALK_RAD_S_SQRT_S = 5.0e-5
IMU_BIAS_UPDATE_PERIOD_S = 0.1      # biases random-walk at 10 Hz: cheap at the IMU call rate

# GPS
GPS_LATENCY_S = 0.1
GPS_NOISE_HORIZONTAL_M = 0.1
GPS_NOISE_VERTICAL_M = 0.15
GPS_DRIFT_HORIZONTAL_M = 0.05       # stationary 1-sigma of the slow Gauss-Markov drift
GPS_DRIFT_VERTICAL_M = 0.08
GPS_DRIFT_TIME_CONSTANT_S = 30.0
GPS_VELOCITY_NOISE_M_S = 0.05


@dataclass(frozen=True, slots=True)
class GpsProfile:
    """Receiver error model: white noise and a slow Gauss-Markov drift (1-sigma, m and m/s)."""

    noise_horizontal_m: float
    noise_vertical_m: float
    drift_horizontal_m: float
    drift_vertical_m: float
    velocity_noise_m_s: float


# A standard single-frequency receiver, and an RTK/differential one: the paper's vehicle flies with a
# differential GPS base on the platform, so RTK-class errors are the default (scenario [sensors] gps).
GPS_PROFILES = {
    "standard": GpsProfile(GPS_NOISE_HORIZONTAL_M, GPS_NOISE_VERTICAL_M, GPS_DRIFT_HORIZONTAL_M,
                           GPS_DRIFT_VERTICAL_M, GPS_VELOCITY_NOISE_M_S),
    "rtk": GpsProfile(0.02, 0.03, 0.01, 0.015, 0.02),
}
STATE_HISTORY_PERIOD_S = 0.005      # true-state history for the GPS latency, sampled at 200 Hz
STATE_HISTORY_LENGTH = 64           # 0.32 s of history

# barometer
BARO_NOISE_M = 0.1
BARO_DRIFT_M = 0.2
BARO_DRIFT_TIME_CONSTANT_S = 60.0

# magnetometer: earth field at the default home (Zurich), NED, gauss (WMM: ~0.48 G, dip ~63 deg)
EARTH_FIELD_NED_GAUSS: Vec3 = (0.216, 0.0125, 0.423)
MAG_NOISE_GAUSS = 0.005

# radar
RADAR_NOISE_M = 0.01
RADAR_MIN_M = 0.05
RADAR_MAX_M = 50.0
RADAR_MAX_TILT_RAD = math.radians(60.0)   # beyond this the beam misses the surface below

_make_imu = fast_constructor(ImuSample)
_TWOPI, _sqrt, _log, _cos, _sin = math.tau, math.sqrt, math.log, math.cos, math.sin


def _inline_gauss_matches() -> bool:
    """True if ``SensorSuite.imu``'s written-out Box-Muller pairs reproduce ``random.gauss`` here (the
    algorithm of CPython 3.x's ``random`` module); otherwise the IMU calls ``gauss`` itself."""
    a, b = random.Random(12345), random.Random(12345)
    for _ in range(8):
        x2pi = b.random() * _TWOPI
        g2rad = _sqrt(-2.0 * _log(1.0 - b.random()))
        if (a.gauss(0.0, 0.5), a.gauss(0.0, 0.5)) != (0.0 + _cos(x2pi) * g2rad * 0.5,
                                                      0.0 + _sin(x2pi) * g2rad * 0.5):
            return False
    return True


_INLINE_GAUSS = _inline_gauss_matches()

# ISA troposphere
ISA_P0_HPA = 1013.25
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_EXPONENT = 5.25588


def isa_pressure_hpa(altitude_msl_m: float) -> float:
    """ISA static pressure (hPa) at a geometric altitude (m MSL), troposphere."""
    return ISA_P0_HPA * (1.0 - ISA_LAPSE_K_M * altitude_msl_m / ISA_T0_K) ** ISA_EXPONENT


def isa_temperature_c(altitude_msl_m: float) -> float:
    """ISA temperature (deg C) at a geometric altitude (m MSL), troposphere."""
    return ISA_T0_K - ISA_LAPSE_K_M * altitude_msl_m - 273.15


class _GaussMarkov:
    """Scalar first-order Gauss-Markov process, exact discretisation for any time step."""

    __slots__ = ("sigma", "tau", "value", "_t", "_rng")

    def __init__(self, sigma: float, tau_s: float, rng: random.Random) -> None:
        self.sigma, self.tau, self._rng = sigma, tau_s, rng
        self.value = rng.gauss(0.0, sigma) if sigma > 0.0 else 0.0
        self._t: float | None = None

    def at(self, t_s: float) -> float:
        if self.sigma <= 0.0:
            return 0.0
        if self._t is not None and t_s > self._t:
            a = math.exp(-(t_s - self._t) / self.tau)
            self.value = a * self.value + self.sigma * math.sqrt(1.0 - a * a) * self._rng.gauss(0.0, 1.0)
        if self._t is None or t_s > self._t:
            self._t = t_s
        return self.value


class SensorSuite:
    """All on-board sensors of the vehicle.

    params: the vehicle (kept for future use by sensors that depend on it, e.g. vibration).
    seed: determinism; noise: False gives exact values; home_alt_m: home altitude MSL for the baro;
    noise_scale: multiplies every 1-sigma above (white noise, initial biases, bias random walks, drifts),
    [0, 10] (the scenario's ``[sensors] noise_scale``: a worse IMU, GPS, baro, radar).
    """

    def __init__(self, params: QuadrotorParams, seed: int, noise: bool, home_alt_m: float = 488.0,
                 gps_profile: str = "standard", noise_scale: float = 1.0) -> None:
        self.params = params
        if gps_profile not in GPS_PROFILES:
            raise ValueError(f"gps_profile must be one of {sorted(GPS_PROFILES)}, got {gps_profile!r}")
        self.gps_profile = gp = GPS_PROFILES[gps_profile]
        if not (math.isfinite(noise_scale) and 0.0 <= noise_scale <= 10.0):
            raise ValueError(f"noise_scale must be in [0, 10], got {noise_scale!r}")
        self.noise = bool(noise)
        sc = self.noise_scale = float(noise_scale)
        # 1-sigmas scaled once (x * 1.0 is exact: the default flies bit-identically)
        self._accel_noise, self._gyro_noise = ACCEL_NOISE_M_S2 * sc, GYRO_NOISE_RAD_S * sc
        self._accel_rw = ACCEL_BIAS_RANDOM_WALK_M_S2_SQRT_S * sc
        self._gyro_rw = GYRO_BIAS_RANDOM_WALK_RAD_S_SQRT_S * sc
        self._baro_noise, self._mag_noise, self._radar_noise = BARO_NOISE_M * sc, MAG_NOISE_GAUSS * sc, \
            RADAR_NOISE_M * sc
        self.home_alt_m = float(home_alt_m)
        self._imu_rng = random.Random(f"{seed}:imu")
        self._gps_rng = random.Random(f"{seed}:gps")
        self._baro_rng = random.Random(f"{seed}:baro")
        self._mag_rng = random.Random(f"{seed}:mag")
        self._radar_rng = random.Random(f"{seed}:radar")
        n = sc if self.noise else 0.0
        g = self._imu_rng.gauss
        self.accel_bias_frd_m_s2 = [n * g(0.0, ACCEL_BIAS_INITIAL_M_S2) for _ in range(3)]
        self.gyro_bias_frd_rad_s = [n * g(0.0, GYRO_BIAS_INITIAL_RAD_S) for _ in range(3)]
        self._bias_t: float | None = None
        drift_rng = random.Random(f"{seed}:gps_drift")
        gp = dataclasses.replace(gp, noise_horizontal_m=gp.noise_horizontal_m * sc,
                                 noise_vertical_m=gp.noise_vertical_m * sc,
                                 drift_horizontal_m=gp.drift_horizontal_m * sc,
                                 drift_vertical_m=gp.drift_vertical_m * sc,
                                 velocity_noise_m_s=gp.velocity_noise_m_s * sc)
        self.gps_profile = gp
        on = 1.0 if self.noise else 0.0
        self._gps_drift = (_GaussMarkov(on * gp.drift_horizontal_m, GPS_DRIFT_TIME_CONSTANT_S, drift_rng),
                           _GaussMarkov(on * gp.drift_horizontal_m, GPS_DRIFT_TIME_CONSTANT_S, drift_rng),
                           _GaussMarkov(on * gp.drift_vertical_m, GPS_DRIFT_TIME_CONSTANT_S, drift_rng))
        self._baro_drift = _GaussMarkov(n * BARO_DRIFT_M, BARO_DRIFT_TIME_CONSTANT_S,
                                        random.Random(f"{seed}:baro_drift"))
        # (time, position, velocity) of the true state, for the GPS latency
        self._history: deque[tuple[float, Vec3, Vec3]] = deque(maxlen=STATE_HISTORY_LENGTH)

    # -- history -----------------------------------------------------------------------------
    def observe(self, t_s: float, state: RigidBodyState) -> None:
        """Record the true state for delayed sensors (called by ``imu``/``gps``; cheap, decimated)."""
        h = self._history
        if not h or t_s >= h[-1][0] + STATE_HISTORY_PERIOD_S - 1e-9:
            h.append((t_s, state.position_ned_m, state.velocity_ned_m_s))

    def _delayed(self, t_s: float) -> tuple[Vec3, Vec3]:
        """True position and velocity at t_s (linear interpolation in the history; oldest if earlier)."""
        h = self._history
        if t_s <= h[0][0]:
            return h[0][1], h[0][2]
        for i in range(len(h) - 1, 0, -1):
            t0 = h[i - 1][0]
            if t0 <= t_s:
                t1, p1, v1 = h[i]
                _, p0, v0 = h[i - 1]
                a = (t_s - t0) / (t1 - t0) if t1 > t0 else 1.0
                a = 1.0 if a > 1.0 else a
                return (tuple(p0[k] + a * (p1[k] - p0[k]) for k in range(3)),    # type: ignore[return-value]
                        tuple(v0[k] + a * (v1[k] - v0[k]) for k in range(3)))
        return h[-1][1], h[-1][2]

    # -- sensors -----------------------------------------------------------------------------
    def imu(self, t_s: float, state: RigidBodyState, specific_force_frd_m_s2: Vec3) -> ImuSample:
        """Accelerometer (specific force, FRD, m/s^2) and gyro (FRD, rad/s) at ``t_s``."""
        self.observe(t_s, state)
        p, q, r = state.angular_velocity_frd_rad_s
        fx, fy, fz = specific_force_frd_m_s2
        if not self.noise:
            return _make_imu(t_s, (fx, fy, fz), (p, q, r))
        ab, gb, g = self.accel_bias_frd_m_s2, self.gyro_bias_frd_rad_s, self._imu_rng.gauss
        if self._bias_t is None:
            self._bias_t = t_s
        elif t_s - self._bias_t >= IMU_BIAS_UPDATE_PERIOD_S:
            sq = math.sqrt(t_s - self._bias_t)
            sa, sg = self._accel_rw * sq, self._gyro_rw * sq
            for k in range(3):
                ab[k] += g(0.0, sa)
                gb[k] += g(0.0, sg)
            self._bias_t = t_s
        na, ng = self._accel_noise, self._gyro_noise
        rng = self._imu_rng
        if _INLINE_GAUSS and rng.gauss_next is None:  # type: ignore[attr-defined]
            # six rng.gauss draws in three Box-Muller pairs, written out (random.gauss's own algorithm
            # and operations, so the values are bit-identical; the IMU-rate loop saves the six calls)
            rnd = rng.random
            x2pi = rnd() * _TWOPI
            g2rad = _sqrt(-2.0 * _log(1.0 - rnd()))
            n0, n1 = 0.0 + _cos(x2pi) * g2rad * na, 0.0 + _sin(x2pi) * g2rad * na
            x2pi = rnd() * _TWOPI
            g2rad = _sqrt(-2.0 * _log(1.0 - rnd()))
            n2, n3 = 0.0 + _cos(x2pi) * g2rad * na, 0.0 + _sin(x2pi) * g2rad * ng
            x2pi = rnd() * _TWOPI
            g2rad = _sqrt(-2.0 * _log(1.0 - rnd()))
            n4, n5 = 0.0 + _cos(x2pi) * g2rad * ng, 0.0 + _sin(x2pi) * g2rad * ng
        else:
            n0, n1, n2 = g(0.0, na), g(0.0, na), g(0.0, na)
            n3, n4, n5 = g(0.0, ng), g(0.0, ng), g(0.0, ng)
        return _make_imu(t_s, (fx + ab[0] + n0, fy + ab[1] + n1, fz + ab[2] + n2),
                         (p + gb[0] + n3, q + gb[1] + n4, r + gb[2] + n5))

    def gps(self, t_s: float, state: RigidBodyState) -> GpsSample:
        """GPS fix delivered at ``t_s`` describing the vehicle at ``t_s - GPS_LATENCY_S`` (NED, m, m/s)."""
        self.observe(t_s, state)
        pos, vel = self._delayed(t_s - GPS_LATENCY_S)
        if not self.noise:
            return GpsSample(t_s, pos, vel, eph_m=0.01, epv_m=0.01)
        g, d = self._gps_rng.gauss, self._gps_drift
        gp = self.gps_profile
        sh, sv, svel = gp.noise_horizontal_m, gp.noise_vertical_m, gp.velocity_noise_m_s
        p = (pos[0] + d[0].at(t_s) + g(0.0, sh), pos[1] + d[1].at(t_s) + g(0.0, sh),
             pos[2] + d[2].at(t_s) + g(0.0, sv))
        v = (vel[0] + g(0.0, svel), vel[1] + g(0.0, svel), vel[2] + g(0.0, svel))
        eph = math.hypot(sh, gp.drift_horizontal_m)
        epv = math.hypot(sv, gp.drift_vertical_m)
        return GpsSample(t_s, p, v, eph_m=eph, epv_m=epv)

    def baro(self, t_s: float, state: RigidBodyState) -> BaroSample:
        """Barometric altitude above home (m, up), ISA pressure (hPa) and temperature (deg C)."""
        alt = -state.position_ned_m[2]
        if self.noise:
            alt += self._baro_drift.at(t_s) + self._baro_rng.gauss(0.0, self._baro_noise)
        msl = self.home_alt_m + alt
        return BaroSample(t_s, alt, isa_pressure_hpa(msl), isa_temperature_c(msl))

    def mag(self, t_s: float, state: RigidBodyState) -> MagSample:
        """Earth magnetic field in body FRD (gauss)."""
        bx, by, bz = quat_rotate_inverse(state.attitude_q, EARTH_FIELD_NED_GAUSS)
        if self.noise:
            g, sm = self._mag_rng.gauss, self._mag_noise
            bx, by, bz = bx + g(0.0, sm), by + g(0.0, sm), bz + g(0.0, sm)
        return MagSample(t_s, (bx, by, bz))

    def radar(self, t_s: float, state: RigidBodyState, surface_height_m: float) -> RangeSample:
        """Distance (m) along body +z (down) from the vehicle reference point to the surface below.

        ``surface_height_m``: height above ground of the surface below (roof height when over the
        roof, else 0). The beam length is height / cos(tilt). Out of range (closer than
        RADAR_MIN_M, farther than RADAR_MAX_M, tilt beyond RADAR_MAX_TILT_RAD, or below the surface)
        gives ``distance_m = NaN``; consumers check ``min_distance_m <= d <= max_distance_m``.
        """
        _, qx, qy, _ = state.attitude_q
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)    # body z . world z
        height = -state.position_ned_m[2] - surface_height_m
        if cos_tilt < math.cos(RADAR_MAX_TILT_RAD) or height <= 0.0:
            return RangeSample(t_s, math.nan, RADAR_MIN_M, RADAR_MAX_M)
        d = height / cos_tilt
        if self.noise:
            d += self._radar_rng.gauss(0.0, self._radar_noise)
        if not RADAR_MIN_M <= d <= RADAR_MAX_M:
            d = math.nan
        return RangeSample(t_s, d, RADAR_MIN_M, RADAR_MAX_M)
