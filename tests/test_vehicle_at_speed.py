"""The vehicle described once (scenario ``[vehicle]``) and the SITL's physics checked at speed (issue 16):
trim tilt against the body-axis drag equation, the INDI loops and the mixer at 35-40 deg and beyond the
thrust, contact on a 30 m/s roof."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest

from companion.common.configio import ConfigError
from companion.common.frames import euler_to_quat, quat_to_euler
from sitl.autopilot.commander import FlightMode, MavResult
from sitl.autopilot.indi import IndiGains, IndiInnerLoop, clamp_thrust
from sitl.dynamics.contact import GEAR_HEIGHT_M, ContactModel, ContactStatus, tilt_rad
from sitl.dynamics.trim import (
    axis_trim_thrust_n,
    axis_trim_tilt_rad,
    max_level_speed_m_s,
    net_force_ned_n,
    trim,
)
from sitl.scenario import Scenario, load_scenario, scenario_from_dict
from sitl.simulation import PHYSICS_RATE_HZ, Simulation, vehicle_params
from sitl.types import (
    GRAVITY_M_S2,
    AttitudeThrustSetpoint,
    PlatformState,
    QuadrotorParams,
    RigidBodyState,
    TrajectorySetpoint,
)

REF = QuadrotorParams()
LOW_DRAG: dict[str, Any] = {"drag_coefficient_n_s2_m2": [0.005, 0.005, 0.01], "thrust_to_weight": 2.0,
                            "max_tilt_deg": 40.0, "max_speed_m_s": 35.0}
# the reference vehicle with room to tilt: the trim test is about the physics, not the tilt limit
REF_WIDE: dict[str, Any] = {"max_tilt_deg": 60.0, "max_speed_m_s": 40.0}
NAN = math.nan


def scenario(vehicle: dict[str, Any], speed_m_s: float = 0.0, yaw_deg: float = 0.0, height_m: float = 60.0,
             noise: bool = False) -> Scenario:
    """Still air, no eq. 19 moments, the platform parked far below: free flight along scenario +x."""
    return scenario_from_dict({
        "name": "speed", "duration_s": 120.0,
        "vehicle": {"initial_position_m": [0.0, 0.0, height_m], "initial_velocity_m_s": [speed_m_s, 0.0, 0.0],
                    "initial_yaw_deg": yaw_deg, **vehicle},
        "disturbance": {"moments": "none"}, "sensors": {"noise": noise}, "mission": {"vision": False}})


def tilt_deg(sim: Simulation) -> float:
    return math.degrees(tilt_rad(sim.state.attitude_q))


# ---------------------------------------------------------------------------------------- [vehicle]
def test_default_vehicle_is_the_reference_vehicle() -> None:
    """No [vehicle] capability keys: the physics and the autopilot of before (bit for bit)."""
    sim = Simulation(load_scenario("sim_a_straight"), seed=1)
    assert vehicle_params(sim.scenario) == REF
    assert sim.fc.gains == IndiGains()
    assert sim.param_store.get("MPC_TILTMAX_AIR") == 35.0 and sim.param_store.get("MPC_XY_VEL_MAX") == 12.0
    assert REF.thrust_to_weight == pytest.approx(3.9939, abs=1e-4)


def test_vehicle_keys_set_the_rotors_the_drag_and_the_autopilot_limits() -> None:
    sim = Simulation(load_scenario("road_30"), seed=1)
    p = sim.params
    assert p.drag_coeff_n_s2_m2 == (0.005, 0.005, 0.01)
    assert p.thrust_to_weight == pytest.approx(2.0, rel=1e-12)
    assert p.hover_rotor_speed_rad_s == pytest.approx(REF.hover_rotor_speed_rad_s)   # same rotors, lower top
    # the autopilot commands at most 90 % of it, and knows the lower maximum
    assert clamp_thrust(1e3, p) == pytest.approx(0.9 * 2.0 * p.mass_kg * GRAVITY_M_S2)
    assert sim.fc.gains.tilt_max_deg == 40.0
    assert sim.param_store.get("MPC_XY_VEL_MAX") == 35.0
    # PARAM_SET retunes the running controller; a reset returns to the vehicle's value, not the firmware's
    sim.param_store.set("MPC_TILTMAX_AIR", 30.0)
    assert sim.fc.gains.tilt_max_deg == 30.0
    sim.param_store.reset("MPC_TILTMAX_AIR")
    assert sim.fc.gains.tilt_max_deg == 40.0


@pytest.mark.parametrize("line, key, expected", [
    ("drag_coefficient_n_s2_m2 = [0.02, -0.01, 0.04]", "vehicle.drag_coefficient_n_s2_m2",
     "in [0, 5] N s^2/m^2"),
    ("drag_coefficient_n_s2_m2 = [0.02, 0.02]", "vehicle.drag_coefficient_n_s2_m2", "3 numbers"),
    ("thrust_to_weight = 1.0", "vehicle.thrust_to_weight", "in [1.2, 10]"),
    ("max_tilt_deg = 75", "vehicle.max_tilt_deg", "in [5, 60] deg"),
    ("max_speed_m_s = 50", "vehicle.max_speed_m_s", "in [1, 40] m/s"),
    ('max_speed_m_s = "fast"', "vehicle.max_speed_m_s", "a number"),
])
def test_bad_vehicle_keys_name_file_key_and_expectation(tmp_path: Path, line: str, key: str,
                                                        expected: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(f'name = "x"\n[vehicle]\n{line}\n')
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    assert ei.value.key == key and expected in str(ei.value) and str(p) in str(ei.value)


# ---------------------------------------------------------------------------------------- (a) trim
def test_body_axis_trim_equation() -> None:
    """The closed form solves the force balance of quadrotor.advance's drag model exactly; the body-z drag
    costs thrust, not tilt; tan(theta) = c v^2 / (m g) overstates the tilt."""
    for v in (10.0, 20.0, 30.0):
        th = axis_trim_tilt_rad(0.02, REF.mass_kg, v)
        assert math.sin(th) / math.cos(th) ** 2 == pytest.approx(0.02 * v * v / (REF.mass_kg * GRAVITY_M_S2))
        f = net_force_ned_n(REF, (v, 0.0, 0.0), 0.0, -th, 0.0, axis_trim_thrust_n(REF, v))
        assert max(map(abs, f)) < 1e-9
        assert math.degrees(th) < math.degrees(math.atan(0.02 * v * v / (REF.mass_kg * GRAVITY_M_S2))) - 0.2
        no_z = dataclasses.replace(REF, drag_coeff_n_s2_m2=(0.02, 0.02, 0.0))
        assert trim(no_z, (v, 0.0, 0.0), 0.0).tilt_rad == pytest.approx(th, abs=1e-9)
        assert trim(REF, (v, 0.0, 0.0), 0.0).tilt_rad == pytest.approx(th, abs=1e-9)
    # 14 m/s, the figure: 21.2 deg by the body-axis model (22.6 with the drag held horizontal)
    assert math.degrees(axis_trim_tilt_rad(0.02, REF.mass_kg, 14.0)) == pytest.approx(21.21, abs=0.01)


@pytest.mark.parametrize("vehicle, speed", [(REF_WIDE, 10.0), (REF_WIDE, 20.0), (REF_WIDE, 30.0),
                                            (LOW_DRAG, 10.0), (LOW_DRAG, 20.0), (LOW_DRAG, 30.0)])
def test_sitl_trim_tilt_in_still_air_matches_the_body_axis_drag(vehicle: dict[str, Any],
                                                                  speed: float) -> None:
    """The whole SITL (estimator, INDI, rotors, physics) holding a velocity along the heading settles at
    the trim tilt of sin(theta) / cos^2(theta) = c_x v^2 / (m g) (body x leads) within 0.05 deg (the
    horizontal-drag reading tan(theta) = c v^2 / (m g) is 0.25 deg off at 10 m/s and 12 deg at 30 m/s
    for the reference vehicle)."""
    sim = Simulation(scenario(vehicle, speed), seed=1)
    c = sim.params.drag_coeff_n_s2_m2[0]
    expected = math.degrees(axis_trim_tilt_rad(c, sim.params.mass_kg, speed))
    sim.run_until(8.0)
    tilts, speeds = [], []
    while sim.t_s < 10.0:
        sim.run_until(sim.t_s + 0.1)
        tilts.append(tilt_deg(sim))
        speeds.append(sim.state.velocity_ned_m_s[1])      # scenario +x = east
    assert max(abs(s - speed) for s in speeds) < 0.01
    assert max(tilts) - min(tilts) < 0.02                 # steady
    assert sum(tilts) / len(tilts) == pytest.approx(expected, abs=0.05)
    assert sim.fc.saturation is not None and not sim.fc.saturation.tilt_limited


def test_sitl_trim_off_the_body_axes() -> None:
    """Heading 45 deg off the track: the drag is not along the air speed; the SITL settles at the
    general trim (``trim``), far from the along-axis one."""
    speed = 20.0
    sim = Simulation(scenario(LOW_DRAG, speed, yaw_deg=45.0), seed=1)
    expected = trim(sim.params, (0.0, speed, 0.0), math.radians(90.0 - 45.0))
    sim.run_until(10.0)
    roll, pitch, _ = quat_to_euler(sim.state.attitude_q)
    assert roll == pytest.approx(expected.roll_rad, abs=math.radians(0.05))
    assert pitch == pytest.approx(expected.pitch_rad, abs=math.radians(0.05))
    along = axis_trim_tilt_rad(0.005, sim.params.mass_kg, speed)
    assert abs(tilt_rad(sim.state.attitude_q) - along) > math.radians(1.0)


def test_max_level_speed_of_the_shipped_profiles() -> None:
    """What docs/sitl.md#the-vehicle reports."""
    ref = vehicle_params(load_scenario("road_10"))
    low = vehicle_params(load_scenario("road_30"))
    v_ref = max_level_speed_m_s(ref, math.radians(35.0), 0.9 * ref.max_thrust_n)
    v_low = max_level_speed_m_s(low, math.radians(40.0), 0.9 * low.max_thrust_n)
    assert v_ref == pytest.approx(20.06, abs=0.01) and v_low == pytest.approx(45.41, abs=0.01)
    # thrust-bound: with 1.3 x its weight the low-drag vehicle cannot hold 40 deg level
    weak = dataclasses.replace(low, rotor_speed_max_rad_s=low.rotor_speed_max_rad_s * math.sqrt(1.3 / 2.0))
    v_weak = max_level_speed_m_s(weak, math.radians(40.0), 0.9 * weak.max_thrust_n)
    assert v_weak < 0.8 * v_low
    assert axis_trim_thrust_n(weak, v_weak) == pytest.approx(0.9 * weak.max_thrust_n, rel=1e-6)


# ---------------------------------------------------------------------------------------- (b) high tilt
def fly_offboard(sim: Simulation, setpoint: Any, t_end_s: float, sample: Any = None) -> None:
    """Stream ``setpoint(sim)`` at 50 Hz (OFFBOARD after 1.2 s of stream) until ``t_end_s``; ``sample(sim)``
    every 10 ms."""
    t_mode = sim.t_s + 1.2
    while sim.t_s < t_end_s - 1e-9:
        if sim.tick % (PHYSICS_RATE_HZ // 50) == 0:
            sim.commander.offboard_setpoint(sim.t_s, setpoint(sim))
        if sim.commander.mode is not FlightMode.OFFBOARD and sim.t_s >= t_mode:
            assert sim.commander.set_mode(sim.t_s, FlightMode.OFFBOARD)[0] is MavResult.ACCEPTED
        sim.step()
        if sample is not None and sim.tick % (PHYSICS_RATE_HZ // 100) == 0:
            sample(sim)


def attitude_error_deg(sim: Simulation) -> float:
    sp = sim.fc.last_attitude_setpoint
    assert sp is not None
    a, b = sim.state.attitude_q, sp.attitude_q
    return math.degrees(2.0 * math.acos(min(1.0, abs(sum(x * y for x, y in zip(a, b, strict=True))))))


def test_indi_tracks_accelerations_needing_35_to_40_deg() -> None:
    """From a hover, 6.9 m/s^2 along the heading at a held altitude for 2.5 s, the low-drag vehicle: 35 deg
    of tilt at rest, 39 deg with the drag at 17 m/s. Tracked, no divergence, inside the 40 deg limit."""
    sim = Simulation(scenario(LOW_DRAG, 0.0, noise=True), seed=3)
    z0 = sim.state.position_ned_m[2]
    a_cmd = GRAVITY_M_S2 * math.tan(math.radians(35.0))
    t_go = 3.0
    hold = TrajectorySetpoint((NAN, NAN, z0), (0.0, 0.0, 0.0), (NAN, NAN, NAN), math.radians(90.0))
    push = TrajectorySetpoint((NAN, NAN, z0), (NAN, NAN, 0.0), (0.0, a_cmd, NAN), math.radians(90.0))
    log: list[tuple[float, float, float, float, float]] = []

    def sample(s: Simulation) -> None:           # along the heading (east)
        log.append((s.t_s, s.state.velocity_ned_m_s[1], tilt_deg(s), s.state.position_ned_m[2] - z0,
                    attitude_error_deg(s)))
    fly_offboard(sim, lambda s: push if s.t_s >= t_go else hold, t_go + 2.5, sample)
    burst = [r for r in log if r[0] >= t_go + 0.7]                 # after the step's transient
    for (t0, v0, *_), (t1, v1, *_) in zip(burst[::10], burst[10::10], strict=False):
        assert (v1 - v0) / (t1 - t0) == pytest.approx(a_cmd, abs=0.2)
    tilts = [r[2] for r in burst]
    assert 34.0 < min(tilts) and 38.0 < max(tilts) < 40.05
    assert max(abs(r[3]) for r in burst) < 0.2                     # altitude held
    assert max(r[4] for r in burst) < 2.5                          # attitude follows its setpoint
    assert max(map(abs, sim.state.angular_velocity_frd_rad_s)) < 0.5


def test_demand_beyond_the_thrust_puts_the_vertical_first_and_keeps_the_attitude() -> None:
    """Thrust-to-weight 1.3: 40 deg at a held altitude needs 1.31 g, the autopilot has 0.9 x 1.3 = 1.17 g.
    As PX4's PositionControl: the vertical comes first, the horizontal keeps MPC_THR_XY_MARG (0.3 of full
    thrust); the altitude sags a little and recovers, the attitude follows its setpoint (before: the
    attitude swung to 46 deg past the 40 deg limit and the vehicle fell 30 m in 4 s). After the demand
    ends it hovers back at its altitude."""
    sim = Simulation(scenario({**LOW_DRAG, "thrust_to_weight": 1.3}, 0.0, noise=True), seed=4)
    p = sim.params
    z0 = sim.state.position_ned_m[2]
    a_cmd = GRAVITY_M_S2 * math.tan(math.radians(40.0))
    t_go, t_stop = 3.0, 6.0
    hold = TrajectorySetpoint((NAN, NAN, z0), (0.0, 0.0, 0.0), (NAN, NAN, NAN), math.radians(90.0))
    push = TrajectorySetpoint((NAN, NAN, z0), (NAN, NAN, 0.0), (0.0, a_cmd, NAN), math.radians(90.0))
    log: list[tuple[float, float, float, float, bool, float]] = []

    def sample(s: Simulation) -> None:
        sat = s.fc.saturation
        assert sat is not None
        log.append((s.t_s, tilt_deg(s), s.state.position_ned_m[2] - z0, attitude_error_deg(s),
                    sat.thrust_limited, s.state.velocity_ned_m_s[1]))

    def setpoint(s: Simulation) -> TrajectorySetpoint:
        return hold if s.t_s < t_go or s.t_s >= t_stop else push
    fly_offboard(sim, setpoint, t_stop, sample)
    burst = [r for r in log if r[0] >= t_go + 0.5]
    assert all(r[4] for r in burst)                                # thrust at its limit, reported
    assert max(r[1] for r in burst) < 25.0                         # the tilt gave way, not the altitude
    assert max(r[3] for r in burst) < 1.0                          # attitude controlled
    sags = [r[2] for r in burst]
    assert 0.3 < max(sags) < 2.0 and sags[-1] < 0.5 * max(sags)    # a sag, recovering (NED z: down)
    # the horizontal gets the margin: 0.3 of full thrust, less the drag
    (t0, *_, v0), (t1, *_, v1) = burst[0], burst[-1]
    v_mid = 0.5 * (v0 + v1)
    drag = p.drag_coeff_n_s2_m2[0] * v_mid * v_mid
    assert (v1 - v0) / (t1 - t0) == pytest.approx((0.3 * p.max_thrust_n - drag) / p.mass_kg, abs=0.3)
    for w in sim.state.rotor_speed_rad_s:
        assert p.rotor_speed_min_rad_s <= w <= p.rotor_speed_max_rad_s * (1.0 + 1e-9)
    # the demand ends: it brakes to a hover at the altitude, saturated again while braking from 10 m/s; the
    # 39 deg swing of the attitude setpoint takes up to half the thrust for 0.6 s (the mixer keeps the
    # torque: attitude first), it sinks 3.4 m, then climbs back
    log.clear()
    fly_offboard(sim, lambda s: hold, t_stop + 8.0, sample)
    assert max(abs(r[2]) for r in log) < 4.0
    assert max(r[1] for r in log) < 40.1
    assert abs(log[-1][2]) < 0.3 and log[-1][1] < 3.0 and abs(log[-1][5]) < 0.2


def test_mixer_gives_up_thrust_before_attitude_at_high_tilt() -> None:
    """At 38 deg and a full-thrust demand, a roll correction keeps its torque; the thrust gives way and
    the mix reports the saturation."""
    low = vehicle_params(scenario(LOW_DRAG))
    q = euler_to_quat(0.0, math.radians(-38.0), 0.0)
    sp_q = euler_to_quat(math.radians(0.3), math.radians(-38.0), 0.0)

    def mix(thrust_n: float) -> tuple[tuple[float, ...], bool]:
        inner = IndiInnerLoop(low, IndiGains(), rate_hz=PHYSICS_RATE_HZ)
        cmd = inner.update(q, (0.0, 0.0, 0.0), AttitudeThrustSetpoint(sp_q, thrust_n))
        return cmd, inner.saturated
    easy, easy_sat = mix(low.mass_kg * GRAVITY_M_S2 / math.cos(math.radians(38.0)))
    full, full_sat = mix(low.max_thrust_n)
    assert not easy_sat and full_sat
    assert max(full) == pytest.approx(low.rotor_speed_max_rad_s)
    roll = lambda c: c[3] ** 2 - c[1] ** 2          # noqa: E731 - '+' layout: rotors 3 and 1 roll it
    assert roll(full) == pytest.approx(roll(easy), rel=1e-9)
    assert low.thrust_coeff_n_s2 * sum(w * w for w in full) < low.max_thrust_n


# ---------------------------------------------------------------------------------------- (c) contact
ROOF_Z = -1.5
ROOF = (2.0, 1.5)


def road(t: float, speed: float = 30.0) -> PlatformState:
    return PlatformState(t, (speed * t, 0.0, ROOF_Z), (speed, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)


def touch(cm: ContactModel, v_ned: tuple[float, float, float], speed: float = 30.0,
          q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)) -> ContactStatus:
    """Gear 1 cm above the roof, then 0.2 mm into it 0.4 ms later, over the roof centre."""
    z = ROOF_Z - GEAR_HEIGHT_M
    for t, dz in ((0.0, -0.01), (4e-4, 2e-4)):
        p = road(t, speed).position_ned_m
        res = cm.update(t, RigidBodyState((p[0] + 0.1, 0.05, z + dz), v_ned, q, (0.0, 0.0, 0.0),
                                          (500.0,) * 4), road(t, speed))
    return res.status


def test_touchdown_on_a_30_m_s_roof_counts_the_relative_velocity() -> None:
    cm = ContactModel(REF, ROOF)
    tilted = euler_to_quat(0.0, math.radians(-24.0), 0.0)        # a low-drag vehicle's trim at 30 m/s
    assert touch(cm, (30.2, 0.1, 0.4), q=tilted) is ContactStatus.ON_ROOF
    ev = cm.first_roof_event
    assert ev is not None and not ev.extra["crashed"]
    assert ev.extra["horizontal_speed_m_s"] == pytest.approx(math.hypot(0.2, 0.1), abs=1e-9)
    assert ev.extra["tilt_deg"] == pytest.approx(24.0)


@pytest.mark.parametrize("v_ned, speed", [
    ((26.0, 0.0, 0.4), 30.0),        # 4 m/s slower than the roof: tips over the leading feet
    ((30.0, 0.0, 3.5), 30.0),        # 3.5 m/s down onto it
    ((30.0, 0.0, 0.4), 0.0),         # a 30 m/s vehicle onto a parked roof
])
def test_fast_relative_impact_on_the_roof_is_a_crash(v_ned: tuple[float, float, float], speed: float) -> None:
    cm = ContactModel(REF, ROOF)
    assert touch(cm, v_ned, speed) is ContactStatus.CRASHED
    assert cm.first_roof_event is not None and cm.first_roof_event.extra["crashed"] == 1.0


def test_vehicle_stays_on_a_30_m_s_roof_after_touchdown_and_disarm() -> None:
    """road_30's vehicle descends onto the roof (offboard setpoints on the true platform): a roof landing
    at small relative speed, tilted by its trim; latched, disarmed, it rides the 30 m/s roof."""
    sc = load_scenario("road_30")
    plat0 = sc.platform.initial_position_m
    sc = dataclasses.replace(sc, vehicle=dataclasses.replace(
        sc.vehicle, initial_position_m=(plat0[0], plat0[1], plat0[2] + 3.0)))
    sim = Simulation(sc, seed=2)
    t_down = 2.0

    def setpoint(s: Simulation) -> TrajectorySetpoint:
        p, v = s.platform_state.position_ned_m, s.platform_state.velocity_ned_m_s
        h = max(-0.3, 3.0 - 0.5 * max(0.0, s.t_s - t_down))        # gear height above the roof wanted
        vd = 0.5 if h > -0.3 else 0.0
        return TrajectorySetpoint((p[0], p[1], p[2] - GEAR_HEIGHT_M - h), (v[0], v[1], vd), (0.0, 0.0, 0.0),
                                  s.platform_state.heading_rad)
    fly_offboard(sim, setpoint, 14.0)
    ev = sim.contact.first_roof_event
    assert ev is not None and sim.contact_status is ContactStatus.ON_ROOF
    assert ev.extra["horizontal_speed_m_s"] < 0.5 and 0.0 < ev.extra["vertical_speed_m_s"] < 1.0
    assert ev.extra["footprint_margin_m"] > 0.0
    assert ev.extra["tilt_deg"] > 15.0                               # it touched down tilted (trim ~24 deg)
    t_end = sim.t_s + 10.0
    while sim.commander.armed and sim.t_s < t_end:
        sim.commander.offboard_setpoint(sim.t_s, setpoint(sim))
        sim.run_until(sim.t_s + 0.02)
    assert not sim.commander.armed                                   # auto-disarm after landing
    rel0 = [a - b for a, b in zip(sim.state.position_ned_m, sim.platform_state.position_ned_m, strict=True)]
    sim.run_until(sim.t_s + 8.0)                                     # 240 m of road, rotors stopped
    rel = [a - b for a, b in zip(sim.state.position_ned_m, sim.platform_state.position_ned_m, strict=True)]
    assert sim.contact_status is ContactStatus.ON_ROOF
    assert rel == pytest.approx(rel0, abs=1e-9)
    assert sim.state.velocity_ned_m_s == pytest.approx(sim.platform_state.velocity_ned_m_s, abs=1e-9)
    assert sim.state.rotor_speed_rad_s == pytest.approx((0.0,) * 4, abs=1e-6)
