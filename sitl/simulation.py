"""The SITL world stepped on a fixed 500 Hz grid: physics, contact, sensors, estimator, commander,
flight controller, moving platform and its DGPS.

``Simulation.step()`` advances exactly one physics step. It knows nothing about clocks or sockets:
the real-time runner (``sitl.runtime``) and the lockstep harness call it as fast as they like and
talk MAVLink through ``sitl.node.SitlNode``. Everything random is seeded from the one ``seed``.
"""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass

from companion.common.frames import Vec3, enu_to_ned, quat_to_euler
from sitl.autopilot.commander import Commander, Health
from sitl.autopilot.estimator import StateEstimator
from sitl.autopilot.flight_controller import FlightController
from sitl.autopilot.indi import INDI_PARAM_FIELDS
from sitl.autopilot.params import DEFAULT_PARAMS, ParamStore, gains_from_params, with_defaults
from sitl.dynamics.contact import GEAR_HEIGHT_M, ContactModel, ContactStatus
from sitl.dynamics.disturbance import WindModel, moment_model
from sitl.dynamics.quadrotor import advance, initial_state
from sitl.gimbal import GimbalDevice, GimbalState
from sitl.platform import BrakingPath, DgpsModel, DgpsSample, PlatformPath
from sitl.scenario import Scenario, in_window
from sitl.sensors import EARTH_FIELD_NED_GAUSS, SensorSuite
from sitl.types import (
    BaroSample,
    GpsSample,
    ImuSample,
    PlatformState,
    QuadrotorParams,
    RangeSample,
    RigidBodyState,
    RotorCommand,
    TrajectorySetpoint,
)

# 500 Hz: the rate of the Crazyflie's and Paparazzi's INDI loops, and twice PX4's own Gazebo SITL
# (4 ms physics steps, IMU and rate loop in lockstep with them); the rotor lag (20 ms) and the body's
# dynamics are resolved tens of times over, with half the steps of a 1 kHz grid
PHYSICS_RATE_HZ = 500
DT_S = 1.0 / PHYSICS_RATE_HZ
GPS_EVERY = PHYSICS_RATE_HZ // 10         # 10 Hz
SLOW_EVERY = PHYSICS_RATE_HZ // 50        # baro, mag, radar at 50 Hz
COMMANDER_EVERY = PHYSICS_RATE_HZ // 100  # commander / mode logic at 100 Hz
GIMBAL_EVERY = 2                          # gimbal device at 250 Hz
OUTER_DECIMATION = 2                      # INDI outer loop (eq. 16-17) at 250 Hz, the rate loop at 500 Hz
CONTACT_CHECK_HEIGHT_M = 1.0   # within this of the ground or the roof the contact model runs every step;
                               # higher, no contact is possible and the platform state is refreshed at 50 Hz
BATTERY_CAPACITY_WH = 60.0
GYRO_BIAS_RESIDUAL_RAD_S = 2.0e-4   # bias left after the pre-arm calibration, 1-sigma per axis
BATTERY_FULL_V = 16.8
BATTERY_EMPTY_V = 13.2
_ZERO3 = (0.0, 0.0, 0.0)
_AIRBORNE = ContactStatus.AIRBORNE


def vehicle_params(scenario: Scenario) -> QuadrotorParams:
    """QuadrotorParams for the scenario's vehicle: rotor coefficients scaled with the mass (the hover rotor
    speed stays the reference vehicle's), the rotors' maximum speed set by ``thrust_to_weight``
    (T_max = 4 k_f w_max^2), the body-axis drag coefficients as given."""
    v = scenario.vehicle
    base = QuadrotorParams()
    scale = v.mass_kg / base.mass_kg
    # exactly the reference rotors at the reference thrust-to-weight (sqrt(1.0) == 1.0)
    w_max = base.rotor_speed_max_rad_s * math.sqrt(v.thrust_to_weight / base.thrust_to_weight)
    return QuadrotorParams(mass_kg=v.mass_kg, inertia_kg_m2=v.inertia_kg_m2, arm_length_m=v.arm_length_m,
                           thrust_coeff_n_s2=base.thrust_coeff_n_s2 * scale,
                           drag_torque_coeff_nm_s2=base.drag_torque_coeff_nm_s2 * scale,
                           rotor_speed_max_rad_s=w_max,
                           drag_coeff_n_s2_m2=v.drag_coefficient_n_s2_m2)


def autopilot_defaults(scenario: Scenario) -> dict[str, float]:
    """The parameters the scenario's vehicle sets, as a PX4 airframe file sets its defaults."""
    v = scenario.vehicle
    return {"MPC_TILTMAX_AIR": v.max_tilt_deg, "MPC_XY_VEL_MAX": v.max_speed_m_s,
            "INDI_POS_KP": scenario.autopilot.position_gain_1_s}


@dataclass(frozen=True, slots=True)
class TruthSample:
    """Ground truth at one instant, for reports and tests (never fed to the autopilot)."""

    time_s: float
    vehicle: RigidBodyState
    platform: PlatformState
    contact: ContactStatus


class Simulation:
    """One vehicle, one platform, one scenario, one seed."""

    def __init__(self, scenario: Scenario, seed: int = 0, controller: str | None = None) -> None:
        self.scenario = scenario
        self.seed = int(seed)
        self.params = vehicle_params(scenario)
        noise = scenario.sensors.noise
        self.param_store = ParamStore(with_defaults(DEFAULT_PARAMS, autopilot_defaults(scenario)))
        self.commander = Commander(self.param_store)
        self.commander.set_health(Health(estimator_ok=True, gps_ok=False, detail="waiting for GPS"))
        self.controller_kind = controller or scenario.autopilot.controller
        self.fc = FlightController(self.params, kind=self.controller_kind,
                                   gains=gains_from_params(self.param_store), rate_hz=PHYSICS_RATE_HZ,
                                   outer_decimation=OUTER_DECIMATION)
        # INDI_* and the MPC_ limits set over MAVLink retune the running controller
        self.param_store.on_change(self._on_param)
        self.sensors = SensorSuite(self.params, self.seed, noise, gps_profile=scenario.sensors.gps,
                                   noise_scale=scenario.sensors.noise_scale)
        self.estimator = StateEstimator(imu_rate_hz=PHYSICS_RATE_HZ)
        self.platform_path: PlatformPath | BrakingPath = PlatformPath(scenario.platform)
        fl = scenario.faults
        self.faults = fl
        if fl.platform_brake_at_s >= 0.0:
            self.platform_path = BrakingPath(self.platform_path, fl.platform_brake_at_s,
                                             fl.platform_brake_m_s2)
        # DGPS position jump (fault): a seeded horizontal direction
        jd = random.Random(f"dgps-jump:{self.seed}").uniform(0.0, 2.0 * math.pi)
        self._dgps_jump_ned_m = (fl.dgps_jump_m * math.cos(jd), fl.dgps_jump_m * math.sin(jd), 0.0)
        self.dgps = DgpsModel(scenario.platform, self.seed, noise, path=self.platform_path)
        self.contact = ContactModel(self.params, scenario.platform.roof_size_m)
        self.wind = WindModel.from_spec(scenario.disturbance, self.seed)
        self._moment = moment_model(scenario.disturbance.moments)
        self.roof_height_m = scenario.platform.roof_height_m

        v = scenario.vehicle
        pos = enu_to_ned(v.initial_position_m)
        vel = enu_to_ned(v.initial_velocity_m_s)
        yaw = math.radians(90.0 - v.initial_yaw_deg)   # scenario heading from +x(east) to NED yaw from north
        airborne = v.airborne_start
        if not airborne:
            pos = (pos[0], pos[1], -GEAR_HEIGHT_M)
            vel = (0.0, 0.0, 0.0)
        self.state: RigidBodyState = initial_state(pos, vel, yaw, self.params, airborne)
        # PX4 learns the gyro bias while still before it arms (EKF2 converged): the estimator starts with
        # the IMU's bias up to a residual of GYRO_BIAS_RESIDUAL_RAD_S (1-sigma, seeded), not with zero
        rng = random.Random(f"gyro-bias-residual:{self.seed}")
        bias = tuple(b + rng.gauss(0.0, GYRO_BIAS_RESIDUAL_RAD_S) if noise else 0.0
                     for b in self.sensors.gyro_bias_frd_rad_s)
        self.estimator.reset(0.0, pos, vel, self.state.attitude_q, gyro_bias_frd_rad_s=bias,  # type: ignore[arg-type]
                             mag_reference_ned_gauss=EARTH_FIELD_NED_GAUSS)
        self.tick = 0
        self.t_s = 0.0
        self.rotor_cmd = RotorCommand((0.0, 0.0, 0.0, 0.0))
        self.setpoint: TrajectorySetpoint | None = None
        self.imu: ImuSample | None = None
        self.gps: GpsSample | None = None
        self.baro: BaroSample | None = None
        self.range: RangeSample | None = None
        self.platform_state: PlatformState = self.platform_path.state(0.0)
        self.contact_status = ContactStatus.ON_GROUND if not airborne else ContactStatus.AIRBORNE
        self._specific_force = (0.0, 0.0, -9.80665)
        self.energy_used_wh = 0.0
        self._pending_dgps: list[DgpsSample] = []
        # the gimbaled camera pod (stepped only when the scenario carries the vision payload)
        self.has_camera = scenario.mission.vision
        self.gimbal = GimbalDevice(seed=self.seed)
        self.gimbal_state: GimbalState | None = None
        if airborne:
            self.commander.start_airborne(0.0, self.estimator.estimate(), vel)

    def _on_param(self, name: str, value: float) -> None:
        attr = INDI_PARAM_FIELDS.get(name)
        if attr is not None:
            self.fc.set_gains(dataclasses.replace(self.fc.gains, **{attr: float(value)}))

    # ------------------------------------------------------------------ stepping
    @property
    def sensors_healthy(self) -> bool:
        return self.gps is not None

    def step(self) -> None:
        """Advance one physics step (``DT_S``, 2 ms)."""
        t = self.t_s
        k = self.tick
        estimator, sensors, commander = self.estimator, self.sensors, self.commander
        est = estimator.estimate()
        if k % COMMANDER_EVERY == 0:
            self.setpoint = commander.update(t, est)
        imu = self.imu
        if imu is not None:
            self.rotor_cmd = self.fc.update(t, est, imu, self.setpoint, commander.armed,
                                            commander.ground_idle)

        status = self.contact_status
        params = self.params
        # quadrotor.advance = quadrotor.step without building an Environment every step
        state, sf = advance(self.state, self.rotor_cmd.rotor_speed_rad_s, DT_S, params,
                            self._moment(t, params.inertia_kg_m2) if status is _AIRBORNE else _ZERO3,
                            self.wind.wind_ned_m_s(t), _ZERO3)
        t_next = t + DT_S
        slow = k % SLOW_EVERY == 0
        # contact needs the platform every step only near a surface; far above it 50 Hz is plenty
        height = -state.position_ned_m[2]
        near = (height < CONTACT_CHECK_HEIGHT_M or height - self.roof_height_m < CONTACT_CHECK_HEIGHT_M
                or status is not _AIRBORNE)
        if near or slow:
            self.platform_state = self.platform_path.state(t_next)
        plat = self.platform_state
        if near:
            res = self.contact.update(t_next, state, plat)
            self.contact_status = res.status
            if res.forced_state is not None:
                state = res.forced_state
                if res.status is not _AIRBORNE:
                    # resting or latched: the accelerometer feels the support, not free fall
                    sf = self._support_specific_force(state, plat)
        self.state = state
        self._specific_force = sf

        # sensors -> estimator
        imu = sensors.imu(t_next, state, sf)
        self.imu = imu
        estimator.update_imu(imu)
        if k % GPS_EVERY == 0:
            if self.gps is None:
                commander.set_health(Health(estimator_ok=True, gps_ok=True))
            self.gps = sensors.gps(t_next, state)
            estimator.update_gps(self.gps)
        if slow:
            self.baro = sensors.baro(t_next, state)
            estimator.update_baro(self.baro)
            estimator.update_mag(sensors.mag(t_next, state))
            self.range = sensors.radar(t_next, state, self._surface_height_below(state, plat))
            estimator.update_range(self.range)
        d = self.dgps.sample(t_next)
        if d is not None:
            fl = self.faults
            if in_window(fl.dgps_dropout_s, t_next):
                d = None                                   # fault: the radio link is down
            elif in_window(fl.dgps_jump_s, d.measured_at_s):
                j, p = self._dgps_jump_ned_m, d.position_ned_m
                d = DgpsSample(d.measured_at_s, (p[0] + j[0], p[1] + j[1], p[2]), d.velocity_ned_m_s)
        if d is not None:
            self._pending_dgps.append(d)
        if self.has_camera and k % GIMBAL_EVERY == 0:
            self.gimbal_state = self.gimbal.step(t_next, GIMBAL_EVERY * DT_S, state.attitude_q,
                                                 state.angular_velocity_frd_rad_s)
        if slow:
            self._battery(state, SLOW_EVERY * DT_S)
        self.tick = k + 1
        self.t_s = self.tick * DT_S

    def run_until(self, t_end_s: float) -> None:
        while self.t_s < t_end_s - 1e-9:
            self.step()

    # ------------------------------------------------------------------ outputs
    def take_dgps(self) -> list[DgpsSample]:
        """DGPS samples produced since the last call (the platform radio sends them)."""
        out, self._pending_dgps = self._pending_dgps, []
        return out

    def truth(self) -> TruthSample:
        return TruthSample(self.t_s, self.state, self.platform_state, self.contact_status)

    @property
    def battery_remaining(self) -> float:
        return max(0.0, 1.0 - self.energy_used_wh / BATTERY_CAPACITY_WH)

    @property
    def battery_voltage_v(self) -> float:
        return BATTERY_EMPTY_V + (BATTERY_FULL_V - BATTERY_EMPTY_V) * self.battery_remaining

    # ------------------------------------------------------------------ helpers
    def _surface_height_below(self, state: RigidBodyState, plat: PlatformState) -> float:
        """Height (m, up) of what the downward radar sees: the roof when over its footprint, else 0."""
        dn = state.position_ned_m[0] - plat.position_ned_m[0]
        de = state.position_ned_m[1] - plat.position_ned_m[1]
        h = plat.heading_rad
        along = dn * math.cos(h) + de * math.sin(h)
        across = -dn * math.sin(h) + de * math.cos(h)
        l, w = self.scenario.platform.roof_size_m
        if abs(along) <= 0.5 * l and abs(across) <= 0.5 * w:
            return self.roof_height_m
        return 0.0

    def _support_specific_force(self, state: RigidBodyState, plat: PlatformState) -> Vec3:
        from companion.common.frames import quat_rotate_inverse
        g = 9.80665
        on_roof = self.contact_status is ContactStatus.ON_ROOF
        a = plat.acceleration_ned_m_s2 if on_roof else (0.0, 0.0, 0.0)
        return quat_rotate_inverse(state.attitude_q, (a[0], a[1], a[2] - g))

    def _battery(self, state: RigidBodyState, dt_s: float) -> None:
        # induced power of an ideal rotor ~ T^1.5; coarse, only for BATTERY_STATUS realism
        kf = self.params.thrust_coeff_n_s2
        p_w = 0.0
        for w in state.rotor_speed_rad_s:
            thrust = kf * w * w
            p_w += 12.0 * thrust ** 1.5 / 1.0 if thrust > 0 else 0.0
        self.energy_used_wh += p_w * dt_s / 3600.0

    def euler_deg(self) -> tuple[float, float, float]:
        r, p, y = quat_to_euler(self.state.attitude_q)
        return math.degrees(r), math.degrees(p), math.degrees(y)
