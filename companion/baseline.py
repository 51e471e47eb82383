"""Baseline precision-landing controller (the peer a user would pick instead of the MPC).

In the style of PX4's ``precland`` / ArduPilot's ``PLND``: align horizontally over the estimated
target with velocity feed-forward, then descend at a constant rate, slowing down for the final
approach. Pure: time and states in, a setpoint out; no clocks, sockets or files.

Control law (all vectors 3-D in the caller's frame, scenario/ENU, z up):

* horizontal: ``v_xy = v_platform_xy + k_p * (p_platform_xy - p_vehicle_xy)``, norm-limited to
  ``max_horizontal_speed_m_s`` and slew-limited to ``max_horizontal_accel_m_s2``;
* vertical, by phase:

  - HOLD (no valid platform estimate): hold the altitude at which the estimate was lost;
  - ALIGNING: hold altitude, but not below ``roof + safe_height_above_roof_m`` (climb back there);
  - DESCENDING (horizontal error <= ``align_radius_m`` and relative speed <= ``align_speed_m_s``;
    left again beyond ``unalign_radius_m``): ``v_z = v_platform_z - descent_speed_m_s``;
  - FINAL_APPROACH (height above roof <= ``final_approach_height_m``): ``final_descent_speed_m_s``;
  - TOUCHDOWN (height <= ``touchdown_height_m``, latched): keep pressing down at the final rate;

  the vertical velocity is slew-limited to ``max_vertical_accel_m_s2``.

The setpoint is a consistent kinematic reference: ``velocity_m_s`` is the command above,
``acceleration_m_s2`` its rate of change, and ``position_m`` its integral, started at the vehicle
and kept within ``leash_m`` of it. A consumer tracking position + velocity feed-forward therefore
gets no doubled correction, and a velocity-only consumer can ignore ``position_m``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from companion.estimation.platform_kf import PlatformEstimate

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]


class BaselineError(ValueError):
    """Invalid baseline configuration or call (e.g. time going backwards)."""


class BaselinePhase(Enum):
    """What the baseline controller is doing."""

    HOLD = "hold"                        # no valid platform estimate (or non-finite vehicle state)
    ALIGNING = "aligning"
    DESCENDING = "descending"
    FINAL_APPROACH = "final_approach"
    TOUCHDOWN = "touchdown"


@dataclass(frozen=True, slots=True)
class SetpointCommand:
    """Trajectory setpoint: finite 3-vectors in the caller's frame (scenario/ENU, z up).

    position_m (m), velocity_m_s (m/s), acceleration_m_s2 (m/s^2): a consistent reference
    (velocity is the derivative of position, acceleration of velocity).
    """

    position_m: Vec3
    velocity_m_s: Vec3
    acceleration_m_s2: Vec3


@dataclass(frozen=True, slots=True)
class PrecisionLandingConfig:
    """Gains and limits of the baseline. Every field: unit, valid range.

    position_gain_1_s: horizontal P gain (m/s per m), in (0, 10].
    max_horizontal_speed_m_s: norm limit of the horizontal velocity command (m/s), in (0, 30].
    max_horizontal_accel_m_s2: slew limit of the horizontal velocity command (m/s^2), in (0, 20];
        5 m/s^2 is the paper's acceleration bound.
    align_radius_m: horizontal error to start descending (m), in (0, 10].
    align_speed_m_s: horizontal relative speed to start descending (m/s), in (0, 10].
    unalign_radius_m: horizontal error that stops the descent again (m), >= align_radius_m, <= 20.
    descent_speed_m_s: descent rate relative to the roof (m/s), in (0, 5]; the paper lands at 1 m/s.
    final_approach_height_m: height above roof where the final slow-down starts (m), in [0, 10].
    final_descent_speed_m_s: descent rate of the final approach (m/s), in (0, descent_speed_m_s].
    touchdown_height_m: height above roof taken as touched down (m), in [0, 1].
    safe_height_above_roof_m: minimum height above roof while not aligned (m), in (0, 50].
    altitude_gain_1_s: P gain of the altitude hold (m/s per m), in (0, 10].
    max_climb_speed_m_s: climb rate limit of the altitude hold (m/s), in (0, 10].
    max_vertical_accel_m_s2: slew limit of the vertical velocity command (m/s^2), in (0, 20].
    roof_offset_m: roof height above the platform estimate's z (m), in [-10, 10]; 0 when the
        estimate is of the roof centre.
    leash_m: maximum distance of the position reference from the vehicle (m), in (0, 50].
    """

    position_gain_1_s: float = 1.0
    max_horizontal_speed_m_s: float = 10.0
    max_horizontal_accel_m_s2: float = 5.0
    align_radius_m: float = 0.3
    align_speed_m_s: float = 0.5
    unalign_radius_m: float = 0.8
    descent_speed_m_s: float = 1.0
    final_approach_height_m: float = 1.0
    final_descent_speed_m_s: float = 0.4
    touchdown_height_m: float = 0.05
    safe_height_above_roof_m: float = 2.0
    altitude_gain_1_s: float = 1.0
    max_climb_speed_m_s: float = 2.0
    max_vertical_accel_m_s2: float = 3.0
    roof_offset_m: float = 0.0
    leash_m: float = 2.0

    def __post_init__(self) -> None:
        open_ranges = {   # lo < v <= hi
            "position_gain_1_s": (0.0, 10.0), "max_horizontal_speed_m_s": (0.0, 30.0),
            "max_horizontal_accel_m_s2": (0.0, 20.0), "align_radius_m": (0.0, 10.0),
            "align_speed_m_s": (0.0, 10.0), "descent_speed_m_s": (0.0, 5.0),
            "safe_height_above_roof_m": (0.0, 50.0), "altitude_gain_1_s": (0.0, 10.0),
            "max_climb_speed_m_s": (0.0, 10.0), "max_vertical_accel_m_s2": (0.0, 20.0),
            "leash_m": (0.0, 50.0),
            "unalign_radius_m": (0.0, 20.0), "final_descent_speed_m_s": (0.0, 5.0),
        }
        closed_ranges = {"final_approach_height_m": (0.0, 10.0), "touchdown_height_m": (0.0, 1.0),
                         "roof_offset_m": (-10.0, 10.0)}
        for name, (lo, hi) in open_ranges.items():
            v = float(getattr(self, name))
            if not (math.isfinite(v) and lo < v <= hi):
                raise BaselineError(f"PrecisionLandingConfig.{name} must be in ({lo:g}, {hi:g}], got {v!r}")
        for name, (lo, hi) in closed_ranges.items():
            v = float(getattr(self, name))
            if not (math.isfinite(v) and lo <= v <= hi):
                raise BaselineError(f"PrecisionLandingConfig.{name} must be in [{lo:g}, {hi:g}], got {v!r}")
        if self.unalign_radius_m < self.align_radius_m:
            raise BaselineError("PrecisionLandingConfig.unalign_radius_m must be >= align_radius_m")
        if self.final_descent_speed_m_s > self.descent_speed_m_s:
            raise BaselineError("PrecisionLandingConfig.final_descent_speed_m_s must be <= descent_speed_m_s")


def _vec(a: FloatArray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


def _finite3(v: Sequence[float]) -> bool:
    return len(v) == 3 and all(math.isfinite(float(x)) for x in v)


def _limit_norm(v: FloatArray, max_norm: float) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v * (max_norm / n) if n > max_norm else v


class PrecisionLandingBaseline:
    """Align-then-descend precision landing on a moving platform (PX4 precland / ArduPilot PLND style).

    Holds only the previous command, the reference position, the phase and the held altitude.
    ``update`` is deterministic in its arguments.
    """

    def __init__(self, config: PrecisionLandingConfig | None = None) -> None:
        self.config = config if config is not None else PrecisionLandingConfig()
        self._t_s: float | None = None
        self._v_cmd = np.zeros(3)
        self._p_ref = np.zeros(3)
        self._phase = BaselinePhase.HOLD
        self._z_hold_m = 0.0

    @property
    def phase(self) -> BaselinePhase:
        return self._phase

    def reset(self) -> None:
        """Forget the previous command: the next ``update`` starts bumpless from the vehicle state."""
        self._t_s = None
        self._phase = BaselinePhase.HOLD

    def update(self, t_s: float, vehicle_position_m: Sequence[float], vehicle_velocity_m_s: Sequence[float],
               platform: PlatformEstimate) -> SetpointCommand:
        """Setpoint at ``t_s`` (s) from the vehicle state (m, m/s) and the platform estimate at ``t_s``.

        Raises ``BaselineError`` if ``t_s`` is non-finite or earlier than the previous call. A
        non-finite vehicle state holds the previous reference with zero velocity; an invalid or
        non-finite platform estimate gives HOLD.
        """
        if not math.isfinite(t_s) or (self._t_s is not None and t_s < self._t_s):
            raise BaselineError(f"t_s must be finite and non-decreasing, got {t_s!r} after {self._t_s!r}")
        c = self.config
        if not (_finite3(vehicle_position_m) and _finite3(vehicle_velocity_m_s)):
            self._phase = BaselinePhase.HOLD
            if self._t_s is None:
                raise BaselineError("the first update needs a finite vehicle state")
            self._t_s = t_s
            self._v_cmd = np.zeros(3)
            return SetpointCommand(_vec(self._p_ref), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        p = np.asarray(vehicle_position_m, dtype=float)
        v = np.asarray(vehicle_velocity_m_s, dtype=float)
        if self._t_s is None:      # bumpless start
            self._v_cmd = v.copy()
            self._p_ref = p.copy()
            self._z_hold_m = float(p[2])
            dt = 0.0
        else:
            dt = t_s - self._t_s
        self._t_s = t_s

        platform_ok = (platform.valid and _finite3(platform.position_m) and _finite3(platform.velocity_m_s))
        v_des = np.zeros(3)
        if not platform_ok:
            if self._phase is not BaselinePhase.HOLD:
                self._z_hold_m = float(p[2])
            self._phase = BaselinePhase.HOLD
            v_des[2] = self._altitude_hold_speed(self._z_hold_m, float(p[2]), 0.0)
        else:
            pp = np.asarray(platform.position_m, dtype=float)
            pv = np.asarray(platform.velocity_m_s, dtype=float)
            roof_z = float(pp[2]) + c.roof_offset_m
            height = float(p[2]) - roof_z
            err_xy = pp[:2] - p[:2]
            rel_speed = float(np.linalg.norm(pv[:2] - v[:2]))
            self._phase = self._next_phase(float(np.linalg.norm(err_xy)), rel_speed, height, float(p[2]))
            v_des[:2] = _limit_norm(pv[:2] + c.position_gain_1_s * err_xy, c.max_horizontal_speed_m_s)
            if self._phase is BaselinePhase.ALIGNING:
                z_target = max(self._z_hold_m, roof_z + c.safe_height_above_roof_m)
                v_des[2] = self._altitude_hold_speed(z_target, float(p[2]), float(pv[2]))
            elif self._phase is BaselinePhase.DESCENDING:
                v_des[2] = float(pv[2]) - c.descent_speed_m_s
            else:   # FINAL_APPROACH, TOUCHDOWN
                v_des[2] = float(pv[2]) - c.final_descent_speed_m_s

        # slew limits
        dv = v_des - self._v_cmd
        dv[:2] = _limit_norm(dv[:2], c.max_horizontal_accel_m_s2 * dt)
        dv[2] = max(-c.max_vertical_accel_m_s2 * dt, min(c.max_vertical_accel_m_s2 * dt, float(dv[2])))
        v_cmd = self._v_cmd + dv
        v_cmd[:2] = _limit_norm(v_cmd[:2], c.max_horizontal_speed_m_s)
        acc = dv / dt if dt > 0.0 else np.zeros(3)
        # reference position: integral of the command, kept on a leash around the vehicle
        p_ref = self._p_ref + 0.5 * (self._v_cmd + v_cmd) * dt
        off = p_ref - p
        p_ref = p + _limit_norm(off, c.leash_m)
        self._v_cmd, self._p_ref = v_cmd, p_ref
        return SetpointCommand(_vec(p_ref), _vec(v_cmd), _vec(acc))

    def _altitude_hold_speed(self, z_target_m: float, z_m: float, vz_ff_m_s: float) -> float:
        c = self.config
        return vz_ff_m_s + max(-c.descent_speed_m_s,
                               min(c.max_climb_speed_m_s, c.altitude_gain_1_s * (z_target_m - z_m)))

    def _next_phase(self, err_m: float, rel_speed_m_s: float, height_m: float, z_m: float) -> BaselinePhase:
        c = self.config
        ph = self._phase
        if ph is BaselinePhase.TOUCHDOWN:
            return ph
        if ph is BaselinePhase.HOLD:
            ph = BaselinePhase.ALIGNING
        if ph is BaselinePhase.ALIGNING:
            if err_m <= c.align_radius_m and rel_speed_m_s <= c.align_speed_m_s:
                ph = BaselinePhase.DESCENDING
        elif err_m > c.unalign_radius_m:      # DESCENDING / FINAL_APPROACH lost alignment
            self._z_hold_m = z_m
            return BaselinePhase.ALIGNING
        if ph is BaselinePhase.DESCENDING and height_m <= c.final_approach_height_m:
            ph = BaselinePhase.FINAL_APPROACH
        if ph is BaselinePhase.FINAL_APPROACH and height_m <= c.touchdown_height_m:
            ph = BaselinePhase.TOUCHDOWN
        return ph
