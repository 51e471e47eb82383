"""The service's logic (``CompanionService``) in lockstep against the in-process SITL: fast, deterministic.

The same core runs in ``companion run``; here its clock is the simulation's and its link an in-memory
pair, so land / hold / abort / shutdown / restart / MAVLink commands / reconnects are checked in seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companion.link.mavlink_link import mavlink
from companion.mission.modes import MissionMode
from companion.service.core import (
    MAV_CMD_DO_GO_AROUND,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_LOITER_UNLIM,
    ServiceState,
)

from helpers import Bench


@pytest.fixture
def bench(tmp_path: Path) -> Bench:
    b = Bench(tmp_path)
    assert b.run(3.0, lambda b: b.svc.link_up(b.clock.now()))
    return b


def test_idle_service_only_listens(bench: Bench) -> None:
    bench.run(2.0)
    st = bench.cmd("status")["status"]
    assert st["mode"] == "idle" and st["service"]["state"] == "idle"
    assert st["link"]["connected"] and st["link"]["autopilot_mode"] == "POSCTL"
    assert st["estimator"]["valid"] and st["estimator"]["distance_to_platform_m"] > 10
    assert st["plan"] is None and st["vision"] == "disabled"
    assert bench.svc.link.stats.setpoints_sent == 0  # never streams (nor commands) on its own
    assert bench.ap_mode == "POSCTL"
    assert not bench.cmd("abort")["ok"]  # nothing to abort
    assert "no" in bench.cmd("abort")["error"]


def test_land_to_touchdown_then_idle_again_with_logs(bench: Bench) -> None:
    r = bench.cmd("land")
    assert r["ok"], r
    assert not bench.cmd("land")["ok"]  # already landing
    flight = bench.svc.flight
    assert bench.run(40.0, lambda b: b.svc.guidance.mode is MissionMode.ENDING)
    assert bench.run(10.0, lambda b: b.svc.state is ServiceState.IDLE and b.svc.flight is None)
    assert bench.svc.guidance.mode is MissionMode.IDLE
    assert any(e.kind == "roof" for e in bench.sim.contact.events)
    logs = bench.cfg.service.log_dir
    assert (logs / f"{flight}.jsonl").stat().st_size > 10_000
    assert (logs / f"{flight}.tlog").stat().st_size > 10_000
    assert any("mission ending: touchdown" in line for line in bench.lines)
    assert any("mission idle" in line for line in bench.lines)
    # can be told to land again (refused only for a reason that is not the service's state)
    r = bench.cmd("land")
    assert r["ok"] or "autopilot" in r.get("error", ""), r


def _to_searching(b: Bench) -> None:
    assert b.cmd("land")["ok"]
    assert b.run(10.0, lambda b: b.svc.guidance.mode is MissionMode.SEARCHING)
    assert b.ap_mode == "OFFBOARD"


def test_hold_puts_the_vehicle_in_loiter_and_the_mission_idle(bench: Bench) -> None:
    _to_searching(bench)
    bench.run(1.0)
    sent = bench.svc.link.stats.setpoints_sent
    r = bench.cmd("hold")
    assert r["ok"] and bench.svc.state is ServiceState.HOLDING
    assert bench.run(3.0, lambda b: b.svc.state is ServiceState.IDLE)
    assert bench.ap_mode == "AUTO.LOITER"
    assert not bench.sim.commander.failsafe  # commanded, not the offboard-loss failsafe
    st = bench.cmd("status")["status"]
    assert st["mode"] == "idle" and st["reason"] == "hold_commanded"
    bench.run(3.0)
    assert bench.ap_mode == "AUTO.LOITER"  # stays: nobody re-enters OFFBOARD
    assert bench.svc.link.stats.setpoints_sent >= sent  # streamed until LOITER, then stopped
    ends = [line for line in bench.lines if "ended: held" in line]
    assert ends, bench.lines[-10:]


def test_abort_climbs_then_returns_to_idle(bench: Bench) -> None:
    _to_searching(bench)
    z0 = -bench.sim.state.position_ned_m[2]
    assert bench.cmd("abort")["ok"]
    assert bench.run(15.0, lambda b: b.svc.state is ServiceState.IDLE)
    assert -bench.sim.state.position_ned_m[2] > z0 + 2.0  # climbed (abort_climb_m = 5 m)
    assert bench.ap_mode == "AUTO.LOITER" and not bench.sim.commander.failsafe


def test_shutdown_holds_first_and_never_leaves_offboard_without_setpoints(bench: Bench) -> None:
    _to_searching(bench)
    bench.svc.request_shutdown(bench.clock.now())
    assert bench.svc.state is ServiceState.STOPPING
    assert bench.run(5.0, lambda b: b.svc.finished)
    assert bench.ap_mode == "AUTO.LOITER" and not bench.sim.commander.failsafe
    bench.svc.close(bench.clock.now())
    assert not bench.cmd("land")["ok"]  # shutting down


def test_shutdown_when_idle_is_immediate(bench: Bench) -> None:
    bench.svc.request_shutdown(bench.clock.now())
    assert bench.svc.finished
    assert bench.ap_mode == "POSCTL"


def test_restart_with_vehicle_in_offboard_holds_instead_of_flying_on(bench: Bench) -> None:
    _to_searching(bench)
    # the service dies (no shutdown, no more steps); a new one starts at once, within COM_OF_LOSS_T
    bench.svc = bench.start_service()
    assert bench.run(3.0, lambda b: b.ap_mode == "AUTO.LOITER")
    assert bench.svc.guidance.mode is MissionMode.IDLE
    assert any("vehicle in OFFBOARD without a landing" in line for line in bench.lines)
    bench.run(2.0)
    assert bench.ap_mode == "AUTO.LOITER"


def test_mavlink_commands_from_a_ground_station(bench: Bench) -> None:
    link = bench.svc.link
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(cmd: int) -> None:
        msg = gcs.command_long_encode(1, 191, cmd, 0, 0, 0, 0, 0, 0, 0, 0)
        for d in [msg.pack(gcs)]:
            link.transport.inner.api._deliver(d)  # as if the autopilot forwarded it to us

    send(MAV_CMD_NAV_LAND)
    assert bench.run(1.0, lambda b: b.svc.state is ServiceState.FLYING)
    assert any("MAVLink command land" in line for line in bench.lines)
    assert bench.run(10.0, lambda b: b.svc.guidance.mode is MissionMode.SEARCHING)
    send(MAV_CMD_DO_GO_AROUND)
    assert bench.run(1.0, lambda b: b.svc.guidance.mode is MissionMode.ABORT)
    send(MAV_CMD_NAV_LOITER_UNLIM)
    assert bench.run(3.0, lambda b: b.svc.state is ServiceState.IDLE and b.ap_mode == "AUTO.LOITER")
    send(4242)  # unsupported: acknowledged as such, ignored
    bench.run(0.2)
    assert bench.svc.state is ServiceState.IDLE


def test_link_loss_reconnects(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    assert b.run(3.0, lambda b: b.svc.link_up(b.clock.now()))
    assert b.links == 1
    b.node.endpoints[0].transport.close()  # the autopilot goes silent
    b.factory_fails = 1  # and the first reopen fails
    assert b.run(12.0, lambda b: b.links >= 2 and b.svc.link_up(b.clock.now()))
    assert b.svc.reconnects >= 2
    assert any("autopilot link lost" in line for line in b.lines)
    assert any("cannot open" in line for line in b.lines)
    st = b.cmd("status")["status"]
    assert st["link"]["connected"] and st["link"]["reconnects"] >= 2


def test_land_refused_without_autopilot(tmp_path: Path) -> None:
    b = Bench(tmp_path)  # no step yet: no heartbeat
    r = b.cmd("land")
    assert not r["ok"] and "heartbeat" in r["error"]
    assert not b.cmd("hold")["ok"]
    assert math.isnan(b.svc.link.snapshot.heartbeat_rx_s)
