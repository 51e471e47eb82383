"""The autopilot restarting mid-landing: scenario ``[faults] autopilot_link_restart_s = [start, end]``.

What "the autopilot restarting" means here: not a reboot of the flight controller in the air (the vehicle
would fall; the SITL process started again is a new vehicle at its initial state, nothing to recover) but
its MAVLink side restarting while the flight control keeps flying: every link goes silent for the window
(no heartbeat, input lost) and comes back as after a reboot: sequence numbers from 0, a fresh boot clock
(time_boot_ms from 0), stream rates back to PX4's defaults. The commander's offboard-loss failsafe sees
no setpoints and holds (COM_OF_LOSS_T).

Checked in lockstep (the same SitlNode / endpoint / commander runs in ``sitl run``, the same companion
code in ``companion run``): the endpoint's reset on the wire; ``sitl fly``'s guidance aborting on its
telemetry watchdog while the autopilot holds; the service (``CompanionService``) noticing the link loss,
the failsafe holding, the service re-acquiring the link, staying idle without re-entering OFFBOARD, and a
new land command ending safely.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.common.configio import ConfigError, load_toml
from companion.link.mavlink_link import MavlinkLink
from companion.mission.modes import MissionMode
from companion.runloop import FlightEnd
from companion.service.core import ServiceState
from sitl.dynamics.contact import ContactStatus
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.mavlink.transport import MemoryTransport
from sitl.node import SitlNode
from sitl.scenario import scenario_from_dict
from sitl.simulation import PHYSICS_RATE_HZ, Simulation

from helpers import Bench, nominal_sim_a

ROOT = Path(__file__).resolve().parent.parent
SIM_A = ROOT / "config/scenarios/sim_a_straight.toml"
HOVER = ROOT / "config/scenarios/hover.toml"


def _scenario(path: Path, window: list[float], vision: bool | None = None) -> Any:
    d = load_toml(path)
    if vision is not None:
        d["mission"]["vision"] = vision
    d["faults"] = {"autopilot_link_restart_s": window}
    return scenario_from_dict(d, "restart-test")


class _Tap:
    """Records (sim time, datagram) of what the autopilot's API endpoint sends."""

    def __init__(self, inner: MemoryTransport, now: Any) -> None:
        self.inner, self.now = inner, now
        self.sent: list[tuple[float, bytes]] = []

    def send(self, data: bytes) -> None:
        self.sent.append((self.now(), bytes(data)))
        self.inner.send(data)

    def recv(self) -> list[bytes]:
        return self.inner.recv()

    def close(self) -> None:
        self.inner.close()


def _decode(data: bytes) -> list[Any]:
    return mavlink.MAVLink(None).parse_buffer(data) or []


def test_the_window_is_validated_naming_the_key() -> None:
    with pytest.raises(ConfigError) as e:
        _scenario(SIM_A, [5.0, 2.0])
    assert "faults.autopilot_link_restart_s" in str(e.value)
    assert _scenario(SIM_A, [1.0, 2.0]).faults.autopilot_link_restart_s == (1.0, 2.0)
    assert not _scenario(SIM_A, [1.0, 2.0]).faults.link_faulty      # no UDP proxy for this fault


def test_endpoint_goes_silent_then_restarts_with_fresh_sequence_clock_and_streams() -> None:
    sim = Simulation(_scenario(HOVER, [2.0, 3.0]), seed=0)
    ap, comp = MemoryTransport.pair()
    tap = _Tap(ap, lambda: sim.t_s)
    node = SitlNode(sim, api=tap)  # type: ignore[arg-type]
    link = MavlinkLink(comp)
    ack_at: list[float] = []
    while sim.t_s < 5.0:
        node.step()
        if sim.tick % (PHYSICS_RATE_HZ // 100) == 0:
            link.poll(sim.t_s)
            if abs(sim.t_s - 0.5) < 1e-9:
                link.configure_streams()            # LOCAL_POSITION_NED 50 Hz (PX4 default 30 Hz)
            if abs(sim.t_s - 2.5) < 1e-9:
                link.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)   # while the link is down
            ack_at += [t for t, c, _ in link.acks if c == mavlink.MAV_CMD_REQUEST_MESSAGE]
            link.acks.clear()
    silent = [t for t, _ in tap.sent if 2.0 + 1e-9 < t < 3.0 - 1e-9]
    assert not silent, silent[:5]
    assert node.link_restarts == 1 and node.link_down_discarded >= 1
    assert ack_at and all(t < 2.0 or t > 3.0 for t in ack_at)
    assert not [t for t in ack_at if 2.5 < t < 3.2]      # the command sent while down was lost, not late
    after = [(t, m) for t, d in tap.sent if t >= 3.0 for m in _decode(d)]
    first_t, first = after[0]
    assert first.get_type() == "HEARTBEAT" and first.get_seq() == 0
    assert first_t == pytest.approx(3.0, abs=0.01)
    before = [(t, m) for t, d in tap.sent if 1.0 <= t < 2.0 for m in _decode(d)]
    assert max(m.get_seq() for _, m in before) > 0
    pos_before = [m for _, m in before if m.get_type() == "LOCAL_POSITION_NED"]
    pos_after = [(t, m) for t, m in after if m.get_type() == "LOCAL_POSITION_NED"]
    assert pos_before[-1].time_boot_ms > 1900                     # the old boot clock ...
    assert pos_after[0][1].time_boot_ms < 50                      # ... restarted at 0
    # streams: the companion's 50 Hz request is forgotten, back to PX4's default 30 Hz
    assert 45 <= len(pos_before) <= 55
    n_after = sum(1 for t, _ in pos_after if 3.5 <= t < 4.5)
    assert 25 <= n_after <= 35, n_after


def test_sitl_fly_guidance_aborts_on_its_watchdog_while_the_autopilot_holds() -> None:
    """``sitl fly`` (lockstep Guidance): the restart mid-LANDING is noticed within the telemetry timeout
    (ABORT), the autopilot's failsafe holds, the guidance never asks for OFFBOARD again, the vehicle
    stays in the air and the companion hears the restarted autopilot (its fresh boot clock)."""
    w0 = nominal_sim_a(False).landing_s + 1.12
    w1 = w0 + 3.5
    lock = LockstepLanding(_scenario(SIM_A, [w0, w1], vision=False), seed=1)
    run = lock.run()
    rep = build_report(run)
    modes = [(m["mode"], m["t_s"], m["reason"]) for m in rep["modes"]]
    landing_t = next(t for m, t, _ in modes if m == "landing")
    assert landing_t < w0, modes                                   # the fault hits mid-LANDING
    abort = [(t, r) for m, t, r in modes if m == "abort"]
    assert abort and abort[0][1] == "telemetry_timeout", modes
    timeout = lock.config.mission.telemetry_timeout_s
    assert w0 < abort[0][0] <= w0 + timeout + 0.05
    loss_t = lock.sim.param_store.get_float("COM_OF_LOSS_T")
    changes = lock.sim.commander.mode_changes
    hold = [m for m in changes if m.t_s > w0]
    assert hold and hold[0].mode.px4_name == "AUTO.LOITER" and hold[0].failsafe
    assert w0 + loss_t - 0.01 <= hold[0].t_s <= w0 + loss_t + 0.05
    assert all(m.mode.px4_name != "OFFBOARD" for m in changes if m.t_s > w0)
    assert rep["outcome"] == "aborted" and run.end is FlightEnd.ABORTED
    assert lock.sim.contact_status is ContactStatus.AIRBORNE
    roof = lock.sim.scenario.platform.roof_height_m
    assert min(r.vehicle_position_m[2] for r in run.trace if r.t_s >= w0) > roof + 1.0
    assert all(math.isfinite(c) for r in run.trace for c in r.vehicle_position_m)
    snap = lock.link.snapshot
    assert snap.heartbeat_rx_s > w1 and snap.flight_mode == "AUTO.LOITER"
    assert snap.time_boot_ms < (run.end_t_s - w1) * 1000.0 + 50     # the fresh boot clock
    assert not [e for _, e in run.guidance.log.events if e.startswith("setpoint refused")]


# ------------------------------------------------------------------------- the service (companion run)
W_LEN = 5.0         # longer than heartbeat_timeout_s (3 s)


def _w0() -> float:
    """The restart, mid-LANDING: 1.37 s before the fault-free touchdown (the service's DGPS flight is the
    lockstep one, its land command at 0.01 s)."""
    return nominal_sim_a(False).touchdown_s - 1.37


@pytest.fixture(scope="module")
def service_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One service flight through the restart, then a new land command; the figures the tests check."""
    w0 = _w0()
    w1 = w0 + W_LEN
    sim = Simulation(_scenario(SIM_A, [w0, w1]), seed=1)
    b = Bench(tmp_path_factory.mktemp("restart"), sim=sim)
    assert b.run(3.0, lambda b: b.svc.link_up(b.clock.now()))
    assert b.cmd("land")["ok"]
    b.run(w0 - b.clock.now())
    out: dict[str, Any] = {"bench": b, "w0": w0, "w1": w1, "mode_at_w0": b.svc.guidance.mode,
                           "ap_at_w0": b.ap_mode}
    b.run(w1 - b.clock.now())
    out["state_at_w1"] = b.svc.state
    out["lines_at_w1"] = len(b.lines)
    b.run(0.5)                                              # the first heartbeat after the restart
    out["sp_sent_after_return"] = b.svc.link.stats.setpoints_sent
    b.run(3.5)
    out["sp_sent_later"] = b.svc.link.stats.setpoints_sent
    out["ap_after_return"] = b.ap_mode
    out["clock_error_s"] = b.svc.link.position_time_s() - b.clock.now()
    out["reland"] = b.cmd("land")
    t_reland = b.clock.now()
    out["t_reland"] = t_reland
    b.run(60.0, lambda b: b.svc.guidance.mode in (MissionMode.ABORT, MissionMode.ENDING)
          or b.sim.contact_status is not ContactStatus.AIRBORNE)
    out["second_end_mode"] = b.svc.guidance.mode
    out["z_at_second_end"] = -sim.state.position_ned_m[2]
    b.run(30.0, lambda b: b.svc.state is ServiceState.IDLE and b.svc.flight is None)
    out["z_final"] = -sim.state.position_ned_m[2]
    return out


def test_service_notices_the_restart_the_failsafe_holds_and_it_reacquires(service_run: dict[str, Any]
                                                                           ) -> None:
    r = service_run
    b: Bench = r["bench"]
    sim = b.sim
    assert r["mode_at_w0"] is MissionMode.LANDING and r["ap_at_w0"] == "OFFBOARD"
    assert b.cfg.link.heartbeat_timeout_s + 1.0 < W_LEN         # or "link lost" could never be seen
    during = b.lines[: r["lines_at_w1"]]
    assert "mission abort: telemetry_timeout" in during, during
    assert any(line.startswith("autopilot link lost") for line in during)
    assert any("ended: aborted" in line for line in during)        # the flight ended while the link was down
    assert r["state_at_w1"] is ServiceState.IDLE
    loss_t = sim.param_store.get_float("COM_OF_LOSS_T")
    w0 = r["w0"]
    hold = [m for m in sim.commander.mode_changes if m.t_s > w0]
    assert hold[0].mode.px4_name == "AUTO.LOITER" and hold[0].failsafe
    assert hold[0].t_s == pytest.approx(w0 + loss_t, abs=0.05)
    # back: the link re-acquired (reopened while it was down), the autopilot left in Hold, nothing streamed
    after = b.lines[r["lines_at_w1"]:]
    assert any(line.startswith("autopilot link up: mode AUTO.LOITER") for line in after), after
    assert b.svc.reconnects >= 1
    assert r["ap_after_return"] == "AUTO.LOITER"
    assert r["sp_sent_later"] == r["sp_sent_after_return"]          # idle: it never streams on its own
    assert all(m.mode.px4_name != "OFFBOARD" for m in sim.commander.mode_changes
               if w0 < m.t_s < r["t_reland"])
    assert abs(r["clock_error_s"]) < 0.2                            # it follows the fresh boot clock


def test_service_lands_again_safely_after_the_restart(service_run: dict[str, Any]) -> None:
    """A new land command after the restart ends safely: on the roof, or aborted with a climb; never a
    crash, never on the ground."""
    r = service_run
    b: Bench = r["bench"]
    sim = b.sim
    assert r["reland"]["ok"], r["reland"]
    assert sim.contact_status in (ContactStatus.AIRBORNE, ContactStatus.ON_ROOF), sim.contact_status
    assert all(e.kind == "roof" for e in sim.contact.events)
    assert b.svc.state is ServiceState.IDLE and b.svc.flight is None
    if not any(e.kind == "roof" for e in sim.contact.events):
        assert r["second_end_mode"] is MissionMode.ABORT
        assert r["z_final"] > r["z_at_second_end"] + 2.0            # abort_climb_m = 5 m
        assert b.ap_mode == "AUTO.LOITER"


def test_service_relands_on_the_roof_after_the_restart(service_run: dict[str, Any]) -> None:
    b: Bench = service_run["bench"]
    assert any(e.kind == "roof" for e in b.sim.contact.events), "\n".join(b.lines[-30:])


def test_platform_fixes_survive_the_autopilot_clock_restart(service_run: dict[str, Any]) -> None:
    """The autopilot's boot clock restarts, the platform radio's does not: the companion keeps mapping
    the radio's FOLLOW_TARGET timestamps (its own clock mapping) and the new landing gets past
    BEGINNING (it used to drop every fix as 'from the future' and time out)."""
    b: Bench = service_run["bench"]
    after = b.lines[b.lines.index(next(ln for ln in b.lines if ln.startswith("mission idle"))):]
    assert any(ln.startswith("mission searching: modules_ready") for ln in after), after
    assert not any("modules_timeout" in ln for ln in after), after
