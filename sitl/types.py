"""Value objects that cross module boundaries inside the SITL.

Conventions: world frame NED (x north, y east, z down), body frame FRD, quaternions (w, x, y, z)
rotating body -> world, SI units named in every field. Frozen, slotted, tuples of floats (the hot
loop builds thousands per simulated second, tuples are the cheapest immutable vector in CPython).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.common.frames import Quat, Vec3

GRAVITY_M_S2 = 9.80665
NAN3: Vec3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True, slots=True)
class QuadrotorParams:
    """Physical parameters of the '+' quadrotor.

    Rotor layout (body FRD, '+'): rotor 0 front (+x), 1 right (+y), 2 back (-x), 3 left (-y).
    Thrust T_i = k_f w_i^2 along body -z. Moments (FRD): Mx = l (T3 - T1), My = l (T0 - T2),
    Mz = k_m (w0^2 + w2^2 - w1^2 - w3^2): rotors 0 and 2 spin counter-clockwise seen from above,
    so their reaction torque turns the body clockwise (+z in FRD); rotors 1 and 3 the opposite.
    Gyroscopic moment of the rotors: -Omega x h_r with h_r = -J_r (sum_i s_i w_i) e_z (FRD), s = (+1, -1,
    +1, -1) each rotor's spin sign about body -z (``sitl.dynamics.quadrotor.ROTOR_SPIN_SIGN``).
    """

    mass_kg: float = 0.96
    inertia_kg_m2: Vec3 = (0.039, 0.034, 0.071)
    arm_length_m: float = 0.16
    thrust_coeff_n_s2: float = 9.4e-6          # k_f: N per (rad/s)^2; hover ~500 rad/s at 0.96 kg
    drag_torque_coeff_nm_s2: float = 9.4e-6 * 0.0242   # k_m: N m per (rad/s)^2 (sigma = 0.0242 m)
    motor_time_constant_s: float = 0.02       # first-order lag of rotor speed
    rotor_speed_min_rad_s: float = 100.0
    rotor_speed_max_rad_s: float = 1000.0
    rotor_inertia_kg_m2: float = 2.0e-5       # for gyroscopic moments
    drag_coeff_n_s2_m2: Vec3 = (0.02, 0.02, 0.04)   # quadratic body drag per axis (body FRD)

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        return math.sqrt(self.mass_kg * GRAVITY_M_S2 / (4.0 * self.thrust_coeff_n_s2))

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust of all four rotors at their maximum speed, N."""
        return 4.0 * self.thrust_coeff_n_s2 * self.rotor_speed_max_rad_s ** 2

    @property
    def thrust_to_weight(self) -> float:
        """``max_thrust_n`` over the weight (the reference vehicle: 3.99)."""
        return self.max_thrust_n / (self.mass_kg * GRAVITY_M_S2)


@dataclass(frozen=True, slots=True)
class RigidBodyState:
    """True state of the vehicle."""

    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    attitude_q: Quat
    angular_velocity_frd_rad_s: Vec3
    rotor_speed_rad_s: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class ImuSample:
    time_s: float
    specific_force_frd_m_s2: Vec3    # accelerometer: (a - g) in body, reads (0, 0, -9.8) at rest
    angular_velocity_frd_rad_s: Vec3  # gyro


@dataclass(frozen=True, slots=True)
class GpsSample:
    time_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    fix_type: int = 3                 # GPS_FIX_TYPE_3D_FIX
    eph_m: float = 0.5
    epv_m: float = 0.8
    satellites: int = 14


@dataclass(frozen=True, slots=True)
class BaroSample:
    time_s: float
    altitude_m: float                 # above home (positive up)
    pressure_hpa: float
    temperature_c: float = 20.0


@dataclass(frozen=True, slots=True)
class MagSample:
    time_s: float
    field_frd_gauss: Vec3


@dataclass(frozen=True, slots=True)
class RangeSample:
    """Downward millimetre-wave radar: distance to whatever is below (roof or ground)."""

    time_s: float
    distance_m: float
    min_distance_m: float = 0.05
    max_distance_m: float = 50.0


@dataclass(frozen=True, slots=True)
class EstimatedState:
    """The autopilot's state estimate, from sensors only."""

    time_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    attitude_q: Quat
    angular_velocity_frd_rad_s: Vec3
    acceleration_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)   # kinematic acceleration estimate (a, not a - g)
    height_above_surface_m: float = math.nan        # from the radar, NaN when out of range


@dataclass(frozen=True, slots=True)
class TrajectorySetpoint:
    """PX4 trajectory_setpoint: NaN in a component means 'not set'.

    Position, velocity and acceleration in local NED; velocity and acceleration act as feed-forward
    when a position is given; yaw in rad (NaN: keep current).
    """

    position_ned_m: Vec3 = NAN3
    velocity_ned_m_s: Vec3 = NAN3
    acceleration_ned_m_s2: Vec3 = NAN3
    yaw_rad: float = math.nan


@dataclass(frozen=True, slots=True)
class AttitudeThrustSetpoint:
    """Output of the outer loop: desired attitude and collective thrust."""

    attitude_q: Quat
    thrust_n: float
    yaw_rate_ff_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class RotorCommand:
    rotor_speed_rad_s: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class PlatformState:
    """True state of the moving platform (roof centre), NED."""

    time_s: float
    position_ned_m: Vec3          # roof centre; z = -roof height
    velocity_ned_m_s: Vec3
    acceleration_ned_m_s2: Vec3
    heading_rad: float            # direction of travel, from north towards east


@dataclass(frozen=True, slots=True)
class ContactEvent:
    """What the contact model saw at first touch."""

    time_s: float
    kind: str                     # "roof" | "ground" | "platform_side"
    relative_position_ned_m: Vec3   # vehicle - roof centre
    relative_velocity_ned_m_s: Vec3
    attitude_q: Quat
    extra: dict[str, float] = field(default_factory=dict)
