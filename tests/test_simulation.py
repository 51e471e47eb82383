"""The SITL world loop: airborne and ground starts, a full takeoff/land cycle in process, determinism."""

from __future__ import annotations

import math

from sitl.autopilot.commander import FlightMode, MavResult
from sitl.dynamics.contact import ContactStatus
from sitl.scenario import load_scenario
from sitl.simulation import Simulation


def test_airborne_start_is_armed_and_holds_its_velocity() -> None:
    sim = Simulation(load_scenario("sim_a_straight"), seed=1)
    assert sim.commander.armed
    sim.run_until(5.0)
    v = sim.state.velocity_ned_m_s           # scenario +x = east = NED y
    assert abs(v[1] - 2.0) < 0.15 and abs(v[0]) < 0.15 and abs(v[2]) < 0.15
    assert abs(sim.state.position_ned_m[2] + 20.0) < 0.5
    assert sim.contact_status is ContactStatus.AIRBORNE


def test_ground_start_rests_disarmed() -> None:
    sim = Simulation(load_scenario("hover"), seed=0)
    sim.run_until(2.0)
    assert not sim.commander.armed
    assert sim.contact_status is ContactStatus.ON_GROUND
    assert sim.state.velocity_ned_m_s == (0.0, 0.0, 0.0)


def test_takeoff_hold_land_disarm_in_process() -> None:
    sim = Simulation(load_scenario("hover"), seed=2)
    sim.run_until(1.0)
    assert sim.commander.arm(sim.t_s)[0] is MavResult.ACCEPTED
    assert sim.commander.takeoff(sim.t_s, 4.0)[0] is MavResult.ACCEPTED
    sim.run_until(9.0)
    assert sim.commander.mode is FlightMode.AUTO_LOITER
    assert abs(-sim.state.position_ned_m[2] - 4.0) < 0.3
    sim.commander.land(sim.t_s)
    while sim.commander.armed and sim.t_s < 25.0:
        sim.run_until(sim.t_s + 0.5)
    assert not sim.commander.armed
    assert sim.contact_status is ContactStatus.ON_GROUND
    assert math.hypot(*sim.state.position_ned_m[:2]) < 0.5


def test_same_seed_same_flight_different_seed_different_noise() -> None:
    def run(seed: int) -> tuple[float, ...]:
        sim = Simulation(load_scenario("sim_b_figure_eight"), seed=seed)
        sim.run_until(1.0)
        return sim.state.position_ned_m + sim.state.velocity_ned_m_s
    assert run(7) == run(7)
    assert run(7) != run(8)
