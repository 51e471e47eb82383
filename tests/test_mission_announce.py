"""The companion tells the ground station about its mission: the state in its HEARTBEAT, each mode change
and its reason as STATUSTEXT (``companion.guidance.announce`` -> ``MavlinkLink.report_mission``)."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.common.statustext import STATUSTEXT_CHUNK, statustext_chunks  # noqa: E402
from companion.guidance.announce import (  # noqa: E402
    MODE_NUMBERS,
    MODE_STATES,
    hold_status,
    mission_status,
    severity,
    transition_text,
)
from companion.link.mavlink_link import MavlinkLink  # noqa: E402
from companion.link.protocol import MissionStatus  # noqa: E402
from companion.mission.modes import MissionMode, Reason, Transition  # noqa: E402
from sitl.mavlink.telemetry import statustext_messages  # noqa: E402

from helpers import Bench  # noqa: E402

M = mavlink
NOTICE, WARNING, CRITICAL = M.MAV_SEVERITY_NOTICE, M.MAV_SEVERITY_WARNING, M.MAV_SEVERITY_CRITICAL


class Loop:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)

    def recv(self) -> list[bytes]:
        return []

    def close(self) -> None:
        pass


def decoded(datagrams: list[bytes]) -> list[M.MAVLink_message]:
    rx = M.MAVLink(None)
    return [m for d in datagrams for m in rx.parse_buffer(d) or []]


# ---------------------------------------------------------------------------------------------- the rule
def test_every_mode_change_has_a_short_text_and_a_severity_that_says_how_bad() -> None:
    for mode in MissionMode:
        for reason in Reason:
            text = transition_text(Transition(mode, 0.0, reason))
            assert len(text) <= STATUSTEXT_CHUNK and text.startswith(mode.name + ": "), text
    assert transition_text(Transition(MissionMode.LANDING, 1.0, Reason.PLATFORM_IN_RANGE)) == \
        "LANDING: platform in range"
    normal = [Reason.LAND_COMMANDED, Reason.MODULES_READY, Reason.PLATFORM_IN_RANGE, Reason.MARKER_VERIFIED,
              Reason.TOUCHDOWN, Reason.RESET]
    assert all(severity(r) == NOTICE for r in normal)
    assert severity(Reason.ABORT_COMMANDED) == WARNING and severity(Reason.MARKER_LOST) == WARNING
    failures = set(Reason) - set(normal) - {Reason.ABORT_COMMANDED, Reason.MARKER_LOST,
                                           Reason.PLATFORM_OUT_OF_RANGE}
    assert failures and all(severity(r) == CRITICAL for r in failures)


def test_the_heartbeat_state_is_standard_mav_state_and_the_mode_number() -> None:
    assert set(MODE_NUMBERS) == set(MissionMode) == set(MODE_STATES)
    assert len(set(MODE_NUMBERS.values())) == len(MissionMode)
    assert MODE_STATES[MissionMode.IDLE] == M.MAV_STATE_STANDBY
    assert MODE_STATES[MissionMode.LANDING] == M.MAV_STATE_ACTIVE
    assert MODE_STATES[MissionMode.ABORT] == M.MAV_STATE_CRITICAL
    assert mission_status(MissionMode.SEARCHING) == MissionStatus(M.MAV_STATE_ACTIVE, 2)      # nothing to say
    tr = Transition(MissionMode.ABORT, 3.0, Reason.TELEMETRY_TIMEOUT, MissionMode.LANDING)
    assert mission_status(MissionMode.ABORT, tr) == MissionStatus(M.MAV_STATE_CRITICAL, 5,
                                                                  "ABORT: telemetry timeout", CRITICAL)
    assert hold_status("commanded", commanded=True).severity == NOTICE
    assert hold_status("service stopping", commanded=False) == MissionStatus(
        M.MAV_STATE_STANDBY, 0, "HOLD: service stopping", WARNING)


# ---------------------------------------------------------------------------------------------- the link
def test_the_link_heartbeat_carries_the_reported_state_and_sends_the_text_at_once() -> None:
    t = Loop()
    link = MavlinkLink(t)
    link.poll(0.0)
    hb = decoded(t.sent)[-1]
    assert hb.get_type() == "HEARTBEAT" and (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
    assert (hb.type, hb.autopilot, hb.system_status, hb.custom_mode) == (
        M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, M.MAV_STATE_STANDBY, 0)
    t.sent.clear()
    link.report_mission(MissionStatus(M.MAV_STATE_ACTIVE, 3, "LANDING: platform in range", NOTICE))
    (txt,) = decoded(t.sent)
    assert (txt.get_type(), txt.text, txt.severity, txt.id) == ("STATUSTEXT", "LANDING: platform in range",
                                                                NOTICE, 0)
    link.report_mission(MissionStatus(M.MAV_STATE_ACTIVE, 3))         # the same state: nothing sent
    link.poll(0.5)
    assert len(t.sent) == 1
    link.poll(1.0)
    hb = decoded(t.sent[1:])[-1]
    assert (hb.system_status, hb.custom_mode) == (M.MAV_STATE_ACTIVE, 3)


def test_a_long_text_goes_in_chunks_as_the_autopilot_sends_them() -> None:
    t = Loop()
    link = MavlinkLink(t)
    text = "HOLD: vehicle in OFFBOARD without a landing (service restarted), twice over to be long"
    link.send_statustext(text, WARNING)
    link.send_statustext(text, WARNING)
    msgs = decoded(t.sent)
    assert all(len(m.text) <= STATUSTEXT_CHUNK for m in msgs) and len(msgs) == 4
    first, second = msgs[:2], msgs[2:]
    assert [m.chunk_seq for m in first] == [0, 1] and first[0].id == first[1].id == 1 and second[0].id == 2
    assert "".join(m.text for m in first) == text
    # one rule for both ends: the SITL's endpoint splits it the same way
    sitl, _ = statustext_messages(WARNING, text, 0)
    assert [(m.text, m.id, m.chunk_seq) for m in sitl] == [(m.text, m.id, m.chunk_seq) for m in first]
    assert statustext_chunks("x" * 50, 7) == ([(b"x" * 50, 0, 0)], 7)


# ---------------------------------------------------------------------------------------------- the service
def _companion_messages(tlog: Path) -> list[M.MAVLink_message]:
    conn = mavutil.mavlink_connection(str(tlog))
    out = []
    while (m := conn.recv_match()) is not None:
        if m.get_srcSystem() == 1 and m.get_srcComponent() == 191:
            out.append(m)
    return out


def test_a_service_landing_reports_each_mode_change_and_its_state(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    assert b.run(3.0, lambda b: b.svc.link_up(b.clock.now()))
    assert b.cmd("land")["ok"]
    flight = b.svc.flight
    assert b.run(40.0, lambda b: b.svc.guidance.mode is MissionMode.ENDING)
    b.run(1.5)                                    # a heartbeat or more in ENDING
    assert b.svc.tlog is not None
    b.svc.tlog.flush()
    msgs = _companion_messages(b.cfg.service.log_dir / f"{flight}.tlog")
    texts = [(m.text, m.severity) for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts == [("BEGINNING: land commanded", NOTICE), ("SEARCHING: modules ready", NOTICE),
                     ("LANDING: platform in range", NOTICE), ("ENDING: touchdown", NOTICE)]
    states = [(m.system_status, m.custom_mode) for m in msgs if m.get_type() == "HEARTBEAT"]
    assert (M.MAV_STATE_ACTIVE, MODE_NUMBERS[MissionMode.LANDING]) in states
    assert states[-1] == (M.MAV_STATE_ACTIVE, MODE_NUMBERS[MissionMode.ENDING])


def test_a_hold_is_reported_too(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    assert b.run(3.0, lambda b: b.svc.link_up(b.clock.now()))
    assert b.cmd("land")["ok"]
    flight = b.svc.flight
    assert b.run(10.0, lambda b: b.svc.guidance.mode is MissionMode.SEARCHING)
    assert b.cmd("hold")["ok"]
    assert b.svc.tlog is not None
    b.svc.tlog.flush()
    msgs = _companion_messages(b.cfg.service.log_dir / f"{flight}.tlog")
    assert [(m.text, m.severity) for m in msgs if m.get_type() == "STATUSTEXT"][-1] == ("HOLD: commanded",
                                                                                      NOTICE)



def test_the_ground_station_endpoint_heartbeat_tells_the_state_but_not_the_texts(tmp_path: Path) -> None:
    b = Bench(tmp_path)
    gcs = Loop()
    b.svc.gcs = MavlinkLink(gcs)          # what `[link] gcs_url` opens
    assert b.run(3.0, lambda b: b.svc.link_up(b.clock.now()))
    assert b.cmd("land")["ok"]
    assert b.run(10.0, lambda b: b.svc.guidance.mode is MissionMode.SEARCHING)
    b.run(1.1)
    msgs = decoded(gcs.sent)
    hbs = [(m.system_status, m.custom_mode) for m in msgs if m.get_type() == "HEARTBEAT"]
    assert hbs[0] == (M.MAV_STATE_STANDBY, 0) and hbs[-1] == (M.MAV_STATE_ACTIVE, 2)
    assert not [m for m in msgs if m.get_type() == "STATUSTEXT"]
