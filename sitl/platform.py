"""The moving ground vehicle carrying the landing roof: paths (pure functions of time) and its DGPS.

Paths are defined in the scenario frame (ENU, x east, y north, z up) exactly as the scenario file
states them, and handed out in NED through ``companion.common.frames.enu_to_ned``. The state is that of the
roof centre; roof height h_p = the scenario's initial z, so NED z = -h_p.
"""

from __future__ import annotations

import bisect
import math
import random
from dataclasses import dataclass

import numpy as np

from companion.common.frames import Vec3, enu_to_ned
from sitl.scenario import PATHS, PlatformSpec
from sitl.types import PlatformState

FIGURE_EIGHT_TABLE_POINTS = 8193     # arc-length lookup table resolution (one closed loop)


class PlatformError(ValueError):
    """Unknown path or inconsistent platform specification."""


def _ned(v2: tuple[float, float], z: float = 0.0) -> Vec3:
    return enu_to_ned((v2[0], v2[1], z))


class PlatformPath:
    """Roof-centre trajectory of the platform: ``state(t_s)`` is a pure function of time.

    * straight: constant velocity ``speed_m_s`` along the heading;
    * circle: radius ``size_m``, starting at the initial position tangentially along the heading,
      turning left (counter-clockwise seen from above in the scenario frame);
    * figure_eight: Gerono lemniscate X = A sin(phi), Y = (A/2) sin(2 phi) (X along the heading, Y
      to its left, A = size_m), entered at phi = pi/4 where its tangent is along X, shifted so that
      this point is the initial position; constant speed along the curve via an arc-length table;
    * stationary: at the initial position (speed ignored).
    """

    def __init__(self, spec: PlatformSpec) -> None:
        if spec.path not in PATHS:
            raise PlatformError(f"unknown platform path {spec.path!r}; expected one of {PATHS}")
        if spec.path in ("circle", "figure_eight") and spec.size_m <= 0.0:
            raise PlatformError(f"size_m must be > 0 for {spec.path}, got {spec.size_m}")
        self.spec = spec
        self.path = spec.path
        self.speed_m_s = float(spec.speed_m_s) if spec.path != "stationary" else 0.0
        self.roof_height_m = float(spec.roof_height_m)
        self._p0 = (float(spec.initial_position_m[0]), float(spec.initial_position_m[1]))
        hd = math.radians(spec.heading_deg)      # scenario frame: from +x towards +y
        self._u = (math.cos(hd), math.sin(hd))   # unit along heading
        self._n = (-self._u[1], self._u[0])      # unit to the left
        ned_dir = _ned(self._u)
        self.initial_heading_rad = math.atan2(ned_dir[1], ned_dir[0])
        if self.path == "figure_eight":
            self._build_figure_eight_table(float(spec.size_m))

    # -- figure eight ------------------------------------------------------------------------
    def _build_figure_eight_table(self, a: float) -> None:
        self._a = a
        self._phi0 = math.pi / 4.0
        phi = np.linspace(self._phi0, self._phi0 + 2.0 * math.pi, FIGURE_EIGHT_TABLE_POINTS)
        dx = a * np.cos(phi)
        dy = a * np.cos(2.0 * phi)
        speed = np.hypot(dx, dy)
        # cumulative arc length, Simpson's rule per cell
        mid = 0.5 * (phi[1:] + phi[:-1])
        smid = np.hypot(a * np.cos(mid), a * np.cos(2.0 * mid))
        seg = (phi[1:] - phi[:-1]) * (speed[1:] + 4.0 * smid + speed[:-1]) / 6.0
        s = np.concatenate(([0.0], np.cumsum(seg)))
        self.loop_length_m = float(s[-1])
        self._s_table: list[float] = s.tolist()
        self._phi_table: list[float] = phi.tolist()

    def _phi_at_arc(self, s_m: float) -> float:
        s = s_m % self.loop_length_m
        st, pt = self._s_table, self._phi_table
        i = bisect.bisect_right(st, s) - 1
        i = min(max(i, 0), len(st) - 2)
        s0, s1 = st[i], st[i + 1]
        # linear interpolation: the table is fine enough (< 1e-7 rad) that no refinement pays off
        return pt[i] + (pt[i + 1] - pt[i]) * (s - s0) / (s1 - s0)

    # -- state ------------------------------------------------------------------------------
    def state(self, t_s: float) -> PlatformState:
        """Roof centre at time ``t_s`` (s since start): NED position (m), velocity, acceleration, heading."""
        v = self.speed_m_s
        (x0, y0), (ux, uy), (nx, ny) = self._p0, self._u, self._n
        if self.path == "stationary" or v == 0.0:
            p, vel, acc, tangent = (x0, y0), (0.0, 0.0), (0.0, 0.0), (ux, uy)
        elif self.path == "straight":
            d = v * t_s
            p, vel, acc, tangent = (x0 + d * ux, y0 + d * uy), (v * ux, v * uy), (0.0, 0.0), (ux, uy)
        elif self.path == "circle":
            radius = self.spec.size_m
            th = v * t_s / radius              # turned angle, left
            c, s = math.cos(th), math.sin(th)
            # tangent rotates left by th; position = centre + R * (rotated outward radial)
            tx, ty = c * ux - s * uy, s * ux + c * uy
            along, left = radius * s, radius * (1.0 - c)
            p = (x0 + along * ux + left * nx, y0 + along * uy + left * ny)
            vel = (v * tx, v * ty)
            k = v * v / radius                 # centripetal, towards the left of the tangent
            acc = (-k * ty, k * tx)
            tangent = (tx, ty)
        else:  # figure_eight
            a = self._a
            phi = self._phi_at_arc(v * t_s)
            sp, cp, s2, c2 = math.sin(phi), math.cos(phi), math.sin(2.0 * phi), math.cos(2.0 * phi)
            big_x = a * (sp - math.sin(self._phi0))
            big_y = 0.5 * a * (s2 - math.sin(2.0 * self._phi0))
            d1x, d1y = a * cp, a * c2                      # dr/dphi
            d2x, d2y = -a * sp, -2.0 * a * s2              # d2r/dphi2
            n1 = math.hypot(d1x, d1y)
            tx_l, ty_l = d1x / n1, d1y / n1
            # d2r/ds2 = (r'' - T (T . r'')) / |r'|^2
            dot = tx_l * d2x + ty_l * d2y
            ax_l, ay_l = (d2x - tx_l * dot) / (n1 * n1), (d2y - ty_l * dot) / (n1 * n1)
            p = (x0 + big_x * ux + big_y * nx, y0 + big_x * uy + big_y * ny)
            tangent = (tx_l * ux + ty_l * nx, tx_l * uy + ty_l * ny)
            vel = (v * tangent[0], v * tangent[1])
            acc = (v * v * (ax_l * ux + ay_l * nx), v * v * (ax_l * uy + ay_l * ny))
        tn = _ned(tangent)
        return PlatformState(
            time_s=t_s,
            position_ned_m=_ned(p, self.roof_height_m),
            velocity_ned_m_s=_ned(vel),
            acceleration_ned_m_s2=_ned(acc),
            heading_rad=math.atan2(tn[1], tn[0]),
        )


class BrakingPath:
    """A path whose platform brakes to a stop from ``brake_at_s`` at ``decel_m_s2`` (a fault: an emergency
    stop under the landing vehicle). A time warp of the base path: ``P(t) = B(tau(t))`` with
    ``tau' = v(t) / v0``, so ``P' = B' tau'`` and ``P'' = B'' tau'^2 + B' tau''`` (exact for every path)."""

    def __init__(self, base: PlatformPath, brake_at_s: float, decel_m_s2: float) -> None:
        if decel_m_s2 <= 0.0:
            raise PlatformError(f"braking deceleration must be > 0, got {decel_m_s2}")
        self.base = base
        self.spec = base.spec
        self.path = base.path
        self.roof_height_m = base.roof_height_m
        self.initial_heading_rad = base.initial_heading_rad
        self.speed_m_s = base.speed_m_s
        self.brake_at_s = float(brake_at_s)
        self.decel_m_s2 = float(decel_m_s2)

    def state(self, t_s: float) -> PlatformState:
        v0, tb, a = self.speed_m_s, self.brake_at_s, self.decel_m_s2
        if v0 <= 0.0 or t_s <= tb:
            return self.base.state(t_s)
        dt = min(t_s - tb, v0 / a)                  # braking time so far (stopped after v0 / a)
        tau = tb + (v0 * dt - 0.5 * a * dt * dt) / v0
        r = max(0.0, 1.0 - a * dt / v0)             # tau'
        r2 = -a / v0 if t_s - tb < v0 / a else 0.0  # tau''
        st = self.base.state(tau)
        v, acc = st.velocity_ned_m_s, st.acceleration_ned_m_s2
        return PlatformState(
            time_s=t_s,
            position_ned_m=st.position_ned_m,
            velocity_ned_m_s=(v[0] * r, v[1] * r, v[2] * r),
            acceleration_ned_m_s2=tuple(acc[i] * r * r + v[i] * r2 for i in range(3)),  # type: ignore[arg-type]
            heading_rad=st.heading_rad,
        )


def heading_rate_rad_s(platform: PlatformState) -> float:
    """Rate of change of the direction of travel (rad/s, NED yaw sense), from velocity and acceleration."""
    vn, ve, _ = platform.velocity_ned_m_s
    an, ae, _ = platform.acceleration_ned_m_s2
    v2 = vn * vn + ve * ve
    return (vn * ae - ve * an) / v2 if v2 > 1e-9 else 0.0


@dataclass(frozen=True, slots=True)
class DgpsSample:
    """A platform DGPS fix: measured at ``measured_at_s`` (s), roof centre NED (m) and velocity (m/s)."""

    measured_at_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3


class DgpsModel:
    """The platform's differential GPS, as received by the companion over the platform radio.

    Measurements are taken at k / dgps_rate_hz (k = 0, 1, ...) with gaussian noise (dgps_noise_m
    per axis on position, dgps_velocity_noise_m_s on velocity; none if ``noise`` is False) and
    delivered dgps_latency_s later. ``sample(t_s)`` returns the newest measurement that became
    deliverable since the previous call, or None; older undelivered ones are superseded (dropped).
    """

    def __init__(self, spec: PlatformSpec, seed: int, noise: bool,
                 path: PlatformPath | BrakingPath | None = None) -> None:
        self.spec = spec
        self.path = path if path is not None else PlatformPath(spec)
        self.period_s = 1.0 / spec.dgps_rate_hz
        self.latency_s = float(spec.dgps_latency_s)
        self.noise = bool(noise)
        self._rng = random.Random(f"{seed}:dgps")
        self._next_k = 0     # index of the next measurement not yet delivered

    def sample(self, t_s: float) -> DgpsSample | None:
        k_due = math.floor((t_s - self.latency_s) / self.period_s + 1e-9)
        if k_due < self._next_k:
            return None
        self._next_k = k_due + 1
        t_meas = k_due * self.period_s
        st = self.path.state(t_meas)
        p, v = st.position_ned_m, st.velocity_ned_m_s
        if self.noise:
            g, sp, sv = self._rng.gauss, self.spec.dgps_noise_m, self.spec.dgps_velocity_noise_m_s
            p = (p[0] + g(0.0, sp), p[1] + g(0.0, sp), p[2] + g(0.0, sp))
            v = (v[0] + g(0.0, sv), v[1] + g(0.0, sv), v[2] + g(0.0, sv))
        return DgpsSample(t_meas, p, v)
