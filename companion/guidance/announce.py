"""What the ground station is told about the mission: its state in the companion's HEARTBEAT and each mode
change, with its reason, as a STATUSTEXT ("LANDING: platform in range").

Pure: a mode (and the transition into it, if one just happened) in, a ``MissionStatus`` out; the link sends
it. MAVLink has no message for a companion's mission, so the state goes where the standard HEARTBEAT lets a
component report its own: ``system_status`` (MAV_STATE: STANDBY idle, ACTIVE flying a landing, CRITICAL in
ABORT) and ``custom_mode``, which MAVLink leaves to the component (here the mission mode's number,
``MODE_NUMBERS``). Severity: NOTICE for the normal course of a landing, WARNING for a fallback or a
commanded abort, CRITICAL for an abort or an end a failure forced (QGroundControl reads NOTICE and worse
aloud and shows CRITICAL in red).
"""

from __future__ import annotations

from companion.link.protocol import MissionStatus
from companion.mission.modes import MissionMode, Reason, Transition

MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
MAV_SEVERITY_CRITICAL, MAV_SEVERITY_WARNING, MAV_SEVERITY_NOTICE = 2, 4, 5

# HEARTBEAT.custom_mode of the companion's component (documented in docs/operator.md)
MODE_NUMBERS: dict[MissionMode, int] = {
    MissionMode.IDLE: 0, MissionMode.BEGINNING: 1, MissionMode.SEARCHING: 2, MissionMode.LANDING: 3,
    MissionMode.ENDING: 4, MissionMode.ABORT: 5,
}
MODE_STATES: dict[MissionMode, int] = {
    MissionMode.IDLE: MAV_STATE_STANDBY, MissionMode.BEGINNING: MAV_STATE_ACTIVE,
    MissionMode.SEARCHING: MAV_STATE_ACTIVE, MissionMode.LANDING: MAV_STATE_ACTIVE,
    MissionMode.ENDING: MAV_STATE_ACTIVE, MissionMode.ABORT: MAV_STATE_CRITICAL,
}
_NORMAL = frozenset({Reason.LAND_COMMANDED, Reason.MODULES_READY, Reason.PLATFORM_IN_RANGE,
                     Reason.MARKER_VERIFIED, Reason.TOUCHDOWN, Reason.RESET})
_FALLBACK = frozenset({Reason.MARKER_LOST, Reason.PLATFORM_OUT_OF_RANGE, Reason.ABORT_COMMANDED})
_STEADY = {mode: MissionStatus(MODE_STATES[mode], MODE_NUMBERS[mode]) for mode in MissionMode}


def severity(reason: Reason) -> int:
    """The MAV_SEVERITY of a transition for ``reason``."""
    if reason in _NORMAL:
        return MAV_SEVERITY_NOTICE
    if reason in _FALLBACK:
        return MAV_SEVERITY_WARNING
    return MAV_SEVERITY_CRITICAL


def transition_text(tr: Transition) -> str:
    """'LANDING: platform in range' (at most 50 characters: one STATUSTEXT)."""
    return f"{tr.mode.name}: {tr.reason.value.replace('_', ' ')}"


def mission_status(mode: MissionMode, tr: Transition | None = None) -> MissionStatus:
    """The state of ``mode`` for the HEARTBEAT, with the STATUSTEXT of ``tr`` when it just happened."""
    if tr is None:
        return _STEADY[mode]
    return MissionStatus(MODE_STATES[mode], MODE_NUMBERS[mode], transition_text(tr), severity(tr.reason))


def hold_status(why: str, commanded: bool) -> MissionStatus:
    """The service's hold (PX4 Hold, mission idle): 'HOLD: commanded'; NOTICE when the operator asked for
    it, WARNING when the service holds on its own (stopping, or the vehicle left in OFFBOARD)."""
    return MissionStatus(MAV_STATE_STANDBY, MODE_NUMBERS[MissionMode.IDLE], f"HOLD: {why}",
                         MAV_SEVERITY_NOTICE if commanded else MAV_SEVERITY_WARNING)
