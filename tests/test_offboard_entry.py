"""Issue 15 item 1: the companion enters OFFBOARD as soon as PX4 would let it (one recent setpoint)."""

from __future__ import annotations

import pytest

from sitl.autopilot.commander import FlightMode
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import load_scenario

DO_SET_MODE = 176


@pytest.mark.slow
def test_an_airborne_start_is_searching_within_0_3_s_of_the_land_command() -> None:
    run = LockstepLanding(load_scenario("sim_a_straight"), seed=1, vision=False).run()
    rep = build_report(run)
    modes = rep["modes"]
    assert [m["mode"] for m in modes[:2]] == ["beginning", "searching"], modes
    # LockstepLanding gives the land command at t = 0, before the first step
    assert modes[1]["t_s"] <= 0.3, modes
    # the autopilot's side: OFFBOARD on the companion's first request, none refused
    offboard = [ch for ch in run.sim.commander.mode_changes if ch.mode is FlightMode.OFFBOARD]
    assert len(offboard) == 1 and offboard[0].t_s < 0.05, offboard
    mode_acks = [res for _, cmd, res in run.guidance.link.acks if cmd == DO_SET_MODE]
    assert mode_acks == [0], mode_acks                   # one DO_SET_MODE, MAV_RESULT_ACCEPTED
    assert rep["success"], rep["touchdown"]
