"""Touchdown flare: level the thrust for the last fraction of a second before the gear meets the roof.

Why: the touchdown limits ask for |roll|, |pitch| <= 6 deg, but moving with the platform through the
air takes a tilt: the thrust's horizontal part balances the drag on the airspeed
``v_platform - wind``. On the SITL's 0.96 kg vehicle (quadratic drag 0.02 N s^2/m^2) 7 m/s of
airspeed already needs 6 deg, 8.7 m/s needs 9 deg; a platform at 5 m/s into 5 m/s of wind needs
12 deg. Velocity-matched, such a touchdown cannot be level. For the last ``duration_s`` before
contact the flare caps the tilt of the thrust the setpoint asks for at ``max_tilt_deg`` and lets the
air slow the vehicle down relative to the roof meanwhile. The deficit is small and bounded: at
``max_deficit_m_s2`` = 0.6 m/s^2 over 0.35 s the vehicle arrives 0.21 m/s slower and 0.04 m short of
the velocity-matched touchdown, well inside 0.3 m/s and 0.15 m, with up to 3.5 deg less tilt.

Two parts, both pure (time and measurements are arguments, no I/O):

* :class:`DisturbanceObserver` estimates the horizontal acceleration that is not thrust (drag, wind):
  ``d = a_measured - f_thrust``; ``a_measured`` from successive velocity samples, ``f_thrust`` from
  the attitude with the thrust magnitude that balances the measured vertical acceleration
  ``(g + a_up) / (cos roll cos pitch)``. Low-passed (``time_constant_s``): the airspeed and so the
  drag change over seconds (gust correlation ~10 s) while the samples are noisy.
* :class:`TouchdownFlare` transforms the streamed setpoint ``(p, v, a)``: with ``f_req = a_h - d``
  the thrust's horizontal part the autopilot will produce to follow ``a`` (an INDI loop's steady
  state), and ``L = (g + a_up) tan(max_tilt)``, when ``|f_req| > L`` the acceleration becomes
  ``a_h + delta`` with ``delta = f_req (L/|f_req| - 1)`` (norm at most ``max_deficit_m_s2``), and
  position and velocity setpoints carry the integrated drift of ``delta``, so the autopilot's
  position loop sees the setpoint it is actually on and does not tilt back.

Frames: any right-handed frame with ``up_axis`` up (the companion uses ENU, index 2); horizontal
vectors are the two other axes in order. Units: s, m, m/s, m/s^2, deg, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

GRAVITY_M_S2 = 9.80665
AIR_DENSITY_KG_M3 = 1.225


def predicted_drag_tilt_deg(disturbance_m_s2: tuple[float, float], vehicle_velocity_m_s: tuple[float, float],
                            target_velocity_m_s: tuple[float, float], ballistic_coefficient_kg_m2: float
                            ) -> float:
    """The tilt (deg) that moving at ``target_velocity_m_s`` (horizontal) will take, from the drag
    ``disturbance_m_s2`` measured now at ``vehicle_velocity_m_s``: the drag model PX4's EKF2 uses for its
    wind estimate (``EKF2_BCOEF_XY``), ``a = -rho |v_air| v_air / (2 BC)``, gives the airspeed now, hence
    the wind ``w = v - v_air``, hence the airspeed ``v_target - w`` and its drag at the target speed."""
    dn = math.hypot(disturbance_m_s2[0], disturbance_m_s2[1])
    k = AIR_DENSITY_KG_M3 / (2.0 * ballistic_coefficient_kg_m2)
    air = math.sqrt(dn / k) if dn > 0.0 else 0.0
    ux, uy = (-disturbance_m_s2[0] / dn, -disturbance_m_s2[1] / dn) if dn > 0.0 else (0.0, 0.0)
    wx, wy = vehicle_velocity_m_s[0] - air * ux, vehicle_velocity_m_s[1] - air * uy
    ax, ay = target_velocity_m_s[0] - wx, target_velocity_m_s[1] - wy
    return math.degrees(math.atan2(k * (ax * ax + ay * ay), GRAVITY_M_S2))


class FlareConfigError(ValueError):
    """A ``FlareConfig`` field is out of range."""


@dataclass(frozen=True, slots=True)
class FlareConfig:
    """Touchdown flare settings. Every field: unit, range.

    enabled: False: setpoints pass unchanged.
    max_tilt_deg: tilt of the commanded thrust during the flare, deg, [1, 60] (below the 6 deg limit
        by the attitude loop's error and the disturbance estimate's; the guidance sets it from the touchdown
        attitude limit, 7/12 of it and at most 2.5 deg below it: companion.guidance.vehicle_spec).
    duration_s: the flare starts at this predicted time to contact, s, [0.1, 1.5].
    max_height_m: ... and only this close above the touchdown point, m, [0.05, 3].
    max_deficit_m_s2: largest horizontal acceleration given up to the drag, m/s^2, [0, 3]: it bounds
        the relative speed (deficit x duration) and offset (deficit x duration^2 / 2) at contact.
    min_descent_speed_m_s: the time to contact is height / descent speed, the speed floored here, m/s,
        (0, 2].
    observer_time_constant_s: low-pass time constant of the disturbance estimate, s, [0.02, 5].
    max_sample_gap_s: velocity samples further apart than this restart the observer's differencing, s,
        (0, 1].
    """

    enabled: bool = True
    max_tilt_deg: float = 3.5
    duration_s: float = 0.35
    max_height_m: float = 0.6
    max_deficit_m_s2: float = 0.6
    min_descent_speed_m_s: float = 0.2
    observer_time_constant_s: float = 0.3
    max_sample_gap_s: float = 0.2

    def __post_init__(self) -> None:
        checks = (
            (1.0 <= self.max_tilt_deg <= 60.0, "max_tilt_deg in [1, 60] deg"),
            (0.1 <= self.duration_s <= 1.5, "duration_s in [0.1, 1.5] s"),
            (0.05 <= self.max_height_m <= 3.0, "max_height_m in [0.05, 3] m"),
            (0.0 <= self.max_deficit_m_s2 <= 3.0, "max_deficit_m_s2 in [0, 3] m/s^2"),
            (0.0 < self.min_descent_speed_m_s <= 2.0, "min_descent_speed_m_s in (0, 2] m/s"),
            (0.02 <= self.observer_time_constant_s <= 5.0, "observer_time_constant_s in [0.02, 5] s"),
            (0.0 < self.max_sample_gap_s <= 1.0, "max_sample_gap_s in (0, 1] s"),
        )
        for ok, what in checks:
            if not ok:
                raise FlareConfigError(f"touchdown flare: {what}")


def thrust_axis_up(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float]:
    """Unit thrust direction (the body's -z axis) in the local ENU frame, from PX4's NED/FRD Euler
    angles (ZYX): the NED vector is ``-(R e_z)``, mapped to ENU as (east, north, up)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    # third column of R_ned<-frd (ZYX): body z in NED
    zn = cy * sp * cr + sy * sr
    ze = sy * sp * cr - cy * sr
    zd = cp * cr
    return (-ze, -zn, zd)            # thrust (-z body) in ENU: east, north, up


class DisturbanceObserver:
    """Horizontal non-thrust acceleration (drag, wind) from velocity and attitude samples."""

    def __init__(self, time_constant_s: float = 0.3, max_sample_gap_s: float = 0.2,
                 up_axis: int = 2) -> None:
        if up_axis != 2:
            raise ValueError(f"DisturbanceObserver works in ENU (up_axis 2), got up_axis={up_axis!r}")
        self.tau_s = float(time_constant_s)
        self.max_gap_s = float(max_sample_gap_s)
        self.up = int(up_axis)
        self.h = tuple(ax for ax in range(3) if ax != self.up)
        self.reset()

    def reset(self) -> None:
        self._prev: tuple[float, tuple[float, float, float]] | None = None
        self._d: tuple[float, float] | None = None
        self.samples = 0

    @property
    def estimate_m_s2(self) -> tuple[float, float] | None:
        """The low-passed horizontal disturbance acceleration (m/s^2), None before two samples."""
        return self._d

    def update(self, t_s: float, velocity_m_s: tuple[float, float, float], roll_rad: float,
               pitch_rad: float, yaw_rad: float) -> tuple[float, float] | None:
        """One velocity sample (at ``t_s``) with the attitude at about the same time. Non-finite
        input is ignored; a gap longer than ``max_sample_gap_s`` restarts the differencing."""
        vals = (t_s, *velocity_m_s, roll_rad, pitch_rad, yaw_rad)
        if not all(math.isfinite(x) for x in vals):
            return self._d
        prev = self._prev
        self._prev = (t_s, velocity_m_s)
        if prev is None:
            return self._d
        dt = t_s - prev[0]
        if dt <= 0.0:
            self._prev = prev               # the same sample again: nothing new
            return self._d
        if dt > self.max_gap_s:
            return self._d
        acc = [(velocity_m_s[i] - prev[1][i]) / dt for i in range(3)]
        c = math.cos(roll_rad) * math.cos(pitch_rad)
        if c < 0.5:                          # beyond 60 deg: no useful thrust estimate
            return self._d
        axis = thrust_axis_up(roll_rad, pitch_rad, yaw_rad)
        f = (GRAVITY_M_S2 + acc[self.up]) / c
        d = (acc[self.h[0]] - f * axis[self.h[0]], acc[self.h[1]] - f * axis[self.h[1]])
        self.samples += 1
        if self._d is None:
            self._d = d
        else:
            k = 1.0 - math.exp(-dt / self.tau_s)
            self._d = (self._d[0] + k * (d[0] - self._d[0]), self._d[1] + k * (d[1] - self._d[1]))
        return self._d


@dataclass(frozen=True, slots=True)
class FlareStep:
    """What ``TouchdownFlare.apply`` did: the setpoint streamed, and whether the flare was flying."""

    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    acceleration_m_s2: tuple[float, float, float]
    active: bool
    deficit_m_s2: float          # norm of the acceleration given up this step
    commanded_tilt_deg: float    # tilt of the thrust the (flared) setpoint asks for, with the estimate


class TouchdownFlare:
    """The setpoint transform of the last ``duration_s`` before contact (see the module docstring)."""

    def __init__(self, config: FlareConfig | None = None, up_axis: int = 2) -> None:
        self.config = config or FlareConfig()
        self.up = int(up_axis)
        self.h = tuple(ax for ax in range(3) if ax != self.up)
        self.reset()

    def reset(self) -> None:
        self.started_s: float | None = None
        self._last_t: float | None = None
        self._dp = [0.0, 0.0]
        self._dv = [0.0, 0.0]
        self.max_deficit_seen_m_s2 = 0.0

    @property
    def active(self) -> bool:
        return self.started_s is not None

    def should_start(self, height_m: float, descent_speed_m_s: float) -> bool:
        """Height above the touchdown point (m) and descent speed relative to the roof (m/s, > 0 down)."""
        c = self.config
        if not (c.enabled and math.isfinite(height_m) and math.isfinite(descent_speed_m_s)):
            return False
        if height_m > c.max_height_m or descent_speed_m_s <= 0.0:
            return False
        return height_m / max(descent_speed_m_s, c.min_descent_speed_m_s) <= c.duration_s

    def apply(self, t_s: float, p: tuple[float, float, float], v: tuple[float, float, float],
              a: tuple[float, float, float], disturbance_m_s2: tuple[float, float] | None,
              height_m: float, descent_speed_m_s: float) -> FlareStep:
        """The setpoint to stream at ``t_s``. Starts the flare when ``should_start``; once started it
        stays on (until ``reset``) so that its drift stays continuous; without a disturbance estimate
        it passes the setpoint through (and does not start)."""
        c = self.config
        if self.started_s is None:
            if disturbance_m_s2 is None or not self.should_start(height_m, descent_speed_m_s):
                return FlareStep(p, v, a, False, 0.0, math.nan)
            self.started_s = t_s
            self._last_t = t_s
        dt = max(0.0, t_s - (self._last_t if self._last_t is not None else t_s))
        self._last_t = t_s
        h0, h1 = self.h
        d = disturbance_m_s2 if disturbance_m_s2 is not None else (0.0, 0.0)
        f0, f1 = a[h0] - d[0], a[h1] - d[1]
        f_up = max(0.1, GRAVITY_M_S2 + a[self.up])
        limit = f_up * math.tan(math.radians(c.max_tilt_deg))
        norm = math.hypot(f0, f1)
        dx = dy = 0.0
        if norm > limit and norm > 0.0:
            scale = limit / norm - 1.0              # in (-1, 0): shrink the thrust's horizontal part
            dx, dy = f0 * scale, f1 * scale
            dn = math.hypot(dx, dy)
            if dn > c.max_deficit_m_s2:
                k = c.max_deficit_m_s2 / dn
                dx, dy = dx * k, dy * k
        # drift of the setpoint: semi-implicit, so position follows the velocity just updated
        self._dv[0] += dx * dt
        self._dv[1] += dy * dt
        self._dp[0] += self._dv[0] * dt
        self._dp[1] += self._dv[1] * dt
        deficit = math.hypot(dx, dy)
        self.max_deficit_seen_m_s2 = max(self.max_deficit_seen_m_s2, deficit)
        po, vo, ao = list(p), list(v), list(a)
        po[h0] += self._dp[0]
        po[h1] += self._dp[1]
        vo[h0] += self._dv[0]
        vo[h1] += self._dv[1]
        ao[h0] += dx
        ao[h1] += dy
        tilt = math.degrees(math.atan2(math.hypot(f0 + dx, f1 + dy), f_up))
        return FlareStep((po[0], po[1], po[2]), (vo[0], vo[1], vo[2]), (ao[0], ao[1], ao[2]), True,
                         deficit, tilt)
