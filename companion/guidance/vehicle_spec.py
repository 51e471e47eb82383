"""The vehicle the companion flies, described once (``[vehicle]`` in companion.toml), and every guidance
threshold that depends on it or on the touchdown attitude limit (``[limits] attitude_deg``), derived here
and nowhere else (``derive``; ``GuidanceConfig`` applies it when it is built).

From the vehicle: the top speed the plans and the reach checks use (the autopilot's ``MPC_XY_VEL_MAX``, or
less where the drag at the tilt limit caps the level speed), the ballistic coefficient of the wind's tilt
prediction, the setpoint sanity caps and the strain tilt of the reach watchdog. From the touchdown attitude
limit: the touchdown gate's and the flare's tilt thresholds and the missed approach's, as today's ratios to
the 6 deg limit (``TILT_RATIOS``; docs/guidance.md says why each; the flare's at most 2.5 deg below the
limit, ``TILT_MARGINS_DEG``), capped at the vehicle's tilt limit (a threshold above what the autopilot lets
the vehicle tilt could never act).

Pure: values in, values out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.mission.flare import AIR_DENSITY_KG_M3, GRAVITY_M_S2


class VehicleSpecError(ValueError):
    """A ``VehicleSpec`` field is out of range."""


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    """What the companion must know of the vehicle. Defaults: the SITL's reference vehicle (the paper's 0.96
    kg quadrotor, ``sitl/scenario.py`` [vehicle]; ``tests/test_vehicle_spec.py`` holds them equal).

    mass_kg: kg, [0.05, 50].
    drag_coefficient_n_s2_m2: quadratic drag per body axis (x forward, y right, z down), N s^2/m^2, each in
        [0, 5], x + y > 0 (the wind's tilt is predicted from the horizontal drag).
    max_tilt_deg: the autopilot's tilt limit (PX4 ``MPC_TILTMAX_AIR``), deg, [5, 60].
    max_speed_m_s: the autopilot's horizontal speed limit (PX4 ``MPC_XY_VEL_MAX``), m/s, [1, 40].
    """

    mass_kg: float = 0.96
    drag_coefficient_n_s2_m2: tuple[float, float, float] = (0.02, 0.02, 0.04)
    max_tilt_deg: float = 35.0
    max_speed_m_s: float = 12.0

    def __post_init__(self) -> None:
        c = tuple(float(x) for x in self.drag_coefficient_n_s2_m2)
        if len(c) != 3:
            raise VehicleSpecError(f"VehicleSpec.drag_coefficient_n_s2_m2: expected 3 values, got {len(c)}")
        object.__setattr__(self, "drag_coefficient_n_s2_m2", c)
        checks = (
            (0.05 <= self.mass_kg <= 50.0, "mass_kg in [0.05, 50] kg"),
            (all(math.isfinite(x) and 0.0 <= x <= 5.0 for x in c) and c[0] + c[1] > 0.0,
             "drag_coefficient_n_s2_m2 each in [0, 5] N s^2/m^2, x + y > 0"),
            (5.0 <= self.max_tilt_deg <= 60.0, "max_tilt_deg in [5, 60] deg"),
            (1.0 <= self.max_speed_m_s <= 40.0, "max_speed_m_s in [1, 40] m/s"),
        )
        for ok, what in checks:
            if not ok:
                raise VehicleSpecError(f"VehicleSpec: expected {what}")

    @property
    def horizontal_drag_coefficient_n_s2_m2(self) -> float:
        """The mean of the body x and y coefficients (the '+' vehicle's drag off its axes lies between)."""
        return 0.5 * (self.drag_coefficient_n_s2_m2[0] + self.drag_coefficient_n_s2_m2[1])

    @property
    def ballistic_coefficient_kg_m2(self) -> float:
        """PX4's ``EKF2_BCOEF_XY``: the drag's acceleration is ``rho v^2 / (2 BC)``, so ``BC = rho m / (2 c)``
        (29.4 kg/m^2 for the reference vehicle)."""
        return AIR_DENSITY_KG_M3 * self.mass_kg / (2.0 * self.horizontal_drag_coefficient_n_s2_m2)

    @property
    def max_level_speed_m_s(self) -> float:
        """The fastest steady level flight at the tilt limit in still air, along a body axis: the drag along
        body x, ``c v^2 cos^2(t)``, balances the weight's component ``m g sin(t)`` (sitl/dynamics/trim.py)."""
        t = math.radians(self.max_tilt_deg)
        c = max(self.drag_coefficient_n_s2_m2[0], self.drag_coefficient_n_s2_m2[1])
        return math.sqrt(self.mass_kg * GRAVITY_M_S2 * math.sin(t) / (c * math.cos(t) ** 2))

    @property
    def top_speed_m_s(self) -> float:
        """The horizontal speed the vehicle can hold: the autopilot's limit, or less where the drag at the
        tilt limit allows less (the reference vehicle: 12 m/s of its 20 m/s)."""
        return min(self.max_speed_m_s, self.max_level_speed_m_s)

    def top_speed_with_reserve_m_s(self, reserve_accel_m_s2: float) -> float:
        """The top speed at which the tilt limit still leaves ``reserve_accel_m_s2`` of horizontal
        acceleration beyond the drag, holding height: ``c v^2 / m + reserve = g tan(max_tilt)`` (``c`` the
        larger body x / y coefficient), capped at ``top_speed_m_s``; 0 reserve: ``top_speed_m_s``. Faster, a
        plan's acceleration needs more tilt than the autopilot gives, and its height control goes with it."""
        r = float(reserve_accel_m_s2)
        if r <= 0.0:
            return self.top_speed_m_s
        c = max(self.drag_coefficient_n_s2_m2[0], self.drag_coefficient_n_s2_m2[1])
        return min(self.top_speed_m_s, math.sqrt(self.mass_kg * (self.tilt_limited_accel_m_s2 - r) / c))

    @property
    def tilt_limited_accel_m_s2(self) -> float:
        """Horizontal acceleration at the tilt limit, holding height, without drag: ``g tan(max_tilt)``."""
        return GRAVITY_M_S2 * math.tan(math.radians(self.max_tilt_deg))


# The touchdown tilt thresholds as ratios (numerator, denominator) to the touchdown attitude limit: today's
# values over the 6 deg limit, exact for it (4.5 = 6 * 3 / 4). Why each: docs/guidance.md#the-vehicle.
TILT_RATIOS: dict[str, tuple[float, float]] = {
    "touchdown_gate.max_tilt_deg": (3.0, 4.0),            # 4.5 deg
    "touchdown_gate.flared_max_tilt_deg": (3.0, 2.0),     # 9 deg
    "touchdown_gate.timeout_max_tilt_deg": (2.0, 1.0),    # 12 deg
    "touchdown_gate.hold_in_wind_deg": (3.0, 2.0),        # 9 deg: what the flare takes off
    "touchdown_flare.max_tilt_deg": (7.0, 12.0),          # 3.5 deg
    "mission.missed_approach_tilt_deg": (10.0, 3.0),      # 20 deg
}
# ... or the limit less a margin, where that is higher: the flare's margin covers the attitude loop's error
# and the drag estimate's, which do not grow with the limit (2.5 deg: what 7/12 leaves below 6 deg).
TILT_MARGINS_DEG: dict[str, float] = {"touchdown_flare.max_tilt_deg": 2.5}
MIN_TOUCHDOWN_ATTITUDE_DEG = 2.0   # below it the flare's cap (7/12 of it) falls under its 1 deg floor


@dataclass(frozen=True, slots=True)
class DerivedLimits:
    """The vehicle-dependent guidance thresholds (``derive``); units in the names."""

    max_speed_m_s: float                   # plans and the reach checks (MpcConfig.max_speed_m_s), m/s
    ballistic_coefficient_kg_m2: float     # the gate's wind-tilt prediction
    max_setpoint_speed_m_s: float          # a setpoint faster than this is not sent
    max_setpoint_accel_m_s2: float         # ... nor one asking for more acceleration on an axis
    strain_tilt_deg: float                 # the reach watchdog's "at the tilt limit"
    tilts_deg: tuple[tuple[str, float], ...]   # (TILT_RATIOS' key, deg), in its order

    def tilt_deg(self, key: str) -> float:
        """The derived tilt of ``key`` (one of ``TILT_RATIOS``), deg."""
        return next(v for k, v in self.tilts_deg if k == key)


def speed_reserve_refused(vehicle: VehicleSpec, reserve_accel_m_s2: float) -> str | None:
    """What a speed reserve must be for ``vehicle`` if ``reserve_accel_m_s2`` is not it (None: it is): at
    least 0 and less than all the tilt limit gives, ``g tan(max_tilt)``."""
    r, a_tilt = float(reserve_accel_m_s2), vehicle.tilt_limited_accel_m_s2
    if math.isfinite(r) and 0.0 <= r < a_tilt:
        return None
    return (f"a number < {a_tilt:.4g} m/s^2 (g tan of vehicle.max_tilt_deg, {vehicle.max_tilt_deg:g} deg: "
            f"all the tilt limit gives) and >= 0")


def derive(vehicle: VehicleSpec, touchdown_attitude_deg: float, setpoint_speed_factor: float,
           setpoint_accel_factor: float, strain_tilt_fraction: float,
           speed_reserve_accel_m_s2: float = 0.0) -> DerivedLimits:
    """Every vehicle-dependent threshold. ``touchdown_attitude_deg``: the touchdown's roll and pitch limit
    (``[limits] attitude_deg``), deg, [2, 90]. The factors: the setpoint caps over the top speed and over the
    tilt-limited acceleration (>= 1), the strain tilt over the tilt limit ((0, 1]).
    ``speed_reserve_accel_m_s2``: the acceleration the plans' top speed must leave
    (``VehicleSpec.top_speed_with_reserve_m_s``), m/s^2, in [0, g tan(max_tilt))."""
    a = float(touchdown_attitude_deg)
    if not (math.isfinite(a) and MIN_TOUCHDOWN_ATTITUDE_DEG <= a <= 90.0):
        raise VehicleSpecError(f"touchdown attitude limit: expected a number in "
                               f"[{MIN_TOUCHDOWN_ATTITUDE_DEG:g}, 90] deg, got {touchdown_attitude_deg!r}")
    for name, f, lo, hi in (("setpoint_speed_factor", setpoint_speed_factor, 1.0, 5.0),
                            ("setpoint_accel_factor", setpoint_accel_factor, 1.0, 5.0),
                            ("strain_tilt_fraction", strain_tilt_fraction, 0.1, 1.0)):
        if not (math.isfinite(f) and lo <= f <= hi):
            raise VehicleSpecError(f"{name}: expected a number in [{lo:g}, {hi:g}], got {f!r}")
    r = float(speed_reserve_accel_m_s2)
    why = speed_reserve_refused(vehicle, r)
    if why is not None:
        raise VehicleSpecError(f"speed_reserve_accel_m_s2: expected {why}, got {speed_reserve_accel_m_s2!r}")
    cap = vehicle.max_tilt_deg
    return DerivedLimits(
        max_speed_m_s=vehicle.top_speed_with_reserve_m_s(r),
        ballistic_coefficient_kg_m2=vehicle.ballistic_coefficient_kg_m2,
        max_setpoint_speed_m_s=setpoint_speed_factor * vehicle.max_speed_m_s,
        max_setpoint_accel_m_s2=setpoint_accel_factor * vehicle.tilt_limited_accel_m_s2,
        strain_tilt_deg=vehicle.max_tilt_deg * strain_tilt_fraction,
        tilts_deg=tuple((k, min(max(a * num / den, a - TILT_MARGINS_DEG.get(k, math.inf)), cap))
                        for k, (num, den) in TILT_RATIOS.items()),
    )


def describe(vehicle: VehicleSpec, touchdown_attitude_deg: float, d: DerivedLimits) -> list[str]:
    """The derived values in two lines (``companion config check``)."""
    c = vehicle.drag_coefficient_n_s2_m2
    return [
        f"vehicle: {vehicle.mass_kg:g} kg, drag [{c[0]:g}, {c[1]:g}, {c[2]:g}] N s^2/m^2, tilt "
        f"{vehicle.max_tilt_deg:g} deg, speed {vehicle.max_speed_m_s:g} m/s -> plan speed "
        f"(mpc.max_speed_m_s) {d.max_speed_m_s:.4g} m/s, ballistic coefficient "
        f"{d.ballistic_coefficient_kg_m2:.4g} kg/m^2, setpoint caps {d.max_setpoint_speed_m_s:.4g} m/s and "
        f"{d.max_setpoint_accel_m_s2:.4g} m/s^2, strain tilt {d.strain_tilt_deg:.4g} deg",
        f"touchdown attitude limit {touchdown_attitude_deg:g} deg -> " + ", ".join(
            f"{k} {v:.4g}" for k, v in d.tilts_deg) + " deg",
    ]


__all__ = ["TILT_MARGINS_DEG", "TILT_RATIOS", "DerivedLimits", "VehicleSpec", "VehicleSpecError", "derive",
           "describe", "speed_reserve_refused"]
