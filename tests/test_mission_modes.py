"""Mission state machine: the full (mode, event) transition table, priorities, watchdogs, history."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import pytest

from companion.mission.modes import (
    RULES,
    MissionConfig,
    MissionInputs,
    MissionMode,
    MissionModeError,
    MissionStateMachine,
    Reason,
    Transition,
    input_age_s,
    next_mode,
)

M = MissionMode
R = Reason
CFG = MissionConfig()                       # DGPS only: start 5 m, exit 10 m, timeouts as defaults
VISION = MissionConfig(use_vision=True)
ENTERED_S = 100.0                           # the current mode was entered at 100 s
STARTED_S = 90.0                            # the land command was accepted at 90 s
NOW_S = 100.5


def healthy(mode: MissionMode, now_s: float = NOW_S) -> MissionInputs:
    """Inputs under which ``mode`` stays put (DGPS-only config)."""
    base = MissionInputs(
        now_s=now_s, modules_ready=True, last_platform_update_s=now_s, last_telemetry_s=now_s,
        distance_to_platform_m=50.0, height_above_roof_m=15.0, offboard_active=True,
    )
    if mode is M.IDLE:
        return MissionInputs(now_s=now_s)
    if mode is M.BEGINNING:
        return dataclasses.replace(base, modules_ready=False, offboard_active=False)
    if mode is M.SEARCHING:
        return base
    if mode is M.LANDING:
        return dataclasses.replace(base, distance_to_platform_m=3.0, height_above_roof_m=2.0)
    # ENDING / ABORT
    return dataclasses.replace(base, distance_to_platform_m=0.1, height_above_roof_m=0.0)


Event = Callable[[MissionInputs], MissionInputs]


def at_time(now_s: float) -> Event:
    """Shift 'now' and keep the streams fresh (isolates the mode/mission clocks)."""
    def f(i: MissionInputs) -> MissionInputs:
        return dataclasses.replace(i, now_s=now_s, last_platform_update_s=now_s, last_telemetry_s=now_s)
    return f


def set_(**kw: object) -> Event:
    def f(i: MissionInputs) -> MissionInputs:
        return dataclasses.replace(i, **kw)  # type: ignore[arg-type]
    return f


EVENTS: dict[str, Event] = {
    "nothing": set_(),
    "land": set_(land_requested=True),
    "abort": set_(abort_requested=True),
    "reset": set_(reset_requested=True),
    "modules_ready": set_(modules_ready=True),
    "modules_ready_no_platform": set_(modules_ready=True, last_platform_update_s=None),
    "in_range": set_(distance_to_platform_m=4.0),
    "hysteresis_band": set_(distance_to_platform_m=7.0),
    "out_of_range": set_(distance_to_platform_m=12.0),
    "no_estimate": set_(distance_to_platform_m=None),
    "touchdown": set_(touchdown_detected=True, height_above_roof_m=0.05),
    "touchdown_height_unknown": set_(touchdown_detected=True, height_above_roof_m=None),
    "touchdown_too_high": set_(touchdown_detected=True, height_above_roof_m=2.0),
    "telemetry_stale": set_(last_telemetry_s=NOW_S - 0.6),
    "platform_stale": set_(last_platform_update_s=NOW_S - 1.1),
    "offboard_lost": set_(offboard_active=False),
    "planner_failures_below_limit": set_(consecutive_planner_failures=4),
    "planner_failed": set_(consecutive_planner_failures=5),
    "unreachable": set_(platform_reachable=False),
    "gate_expired": set_(touchdown_gate_expired=True),
    "beginning_timeout": at_time(ENTERED_S + 30.1),
    "mission_timeout": at_time(STARTED_S + 300.1),
    "marker_verified": set_(marker_verified=True),
    "landed_off_platform": set_(landed_off_platform=True),
    "missed_approach": set_(height_above_roof_m=0.3, distance_to_platform_m=2.0),
    "steep_final": set_(height_above_roof_m=0.15, distance_to_platform_m=0.3, tilt_deg=30.0),
}

ABORT_ON_WATCHDOGS = {
    "abort": R.ABORT_COMMANDED, "telemetry_stale": R.TELEMETRY_TIMEOUT,
    "platform_stale": R.PLATFORM_DATA_TIMEOUT, "offboard_lost": R.OFFBOARD_LOST,
    "planner_failed": R.PLANNER_FAILED, "unreachable": R.PLATFORM_UNREACHABLE,
    "mission_timeout": R.MISSION_TIMEOUT,
}

# Expected outcome for every (mode, event); absent from a mode's dict means "no transition".
EXPECTED: dict[MissionMode, dict[str, tuple[MissionMode, Reason]]] = {
    M.IDLE: {"land": (M.BEGINNING, R.LAND_COMMANDED)},
    M.BEGINNING: {
        "abort": (M.ABORT, R.ABORT_COMMANDED),
        "telemetry_stale": (M.ABORT, R.TELEMETRY_TIMEOUT),
        "modules_ready": (M.SEARCHING, R.MODULES_READY),
        "beginning_timeout": (M.ABORT, R.MODULES_TIMEOUT),
        "mission_timeout": (M.ABORT, R.MISSION_TIMEOUT),
    },
    M.SEARCHING: {
        **{e: (M.ABORT, r) for e, r in ABORT_ON_WATCHDOGS.items()},
        "in_range": (M.LANDING, R.PLATFORM_IN_RANGE),
        "landed_off_platform": (M.ENDING, R.LANDED_OFF_PLATFORM),
        "missed_approach": (M.LANDING, R.PLATFORM_IN_RANGE),     # 2 m away: within the start distance
        "steep_final": (M.LANDING, R.PLATFORM_IN_RANGE),
    },
    M.LANDING: {
        **{e: (M.ABORT, r) for e, r in ABORT_ON_WATCHDOGS.items()},
        "out_of_range": (M.SEARCHING, R.PLATFORM_OUT_OF_RANGE),
        "no_estimate": (M.SEARCHING, R.PLATFORM_OUT_OF_RANGE),
        "touchdown": (M.ENDING, R.TOUCHDOWN),
        "touchdown_height_unknown": (M.ENDING, R.TOUCHDOWN),
        "landed_off_platform": (M.ENDING, R.LANDED_OFF_PLATFORM),
        "missed_approach": (M.ABORT, R.MISSED_APPROACH),
        "steep_final": (M.ABORT, R.MISSED_APPROACH),
        "gate_expired": (M.ABORT, R.TOUCHDOWN_GATE_EXPIRED),
    },
    M.ENDING: {"reset": (M.IDLE, R.RESET)},
    M.ABORT: {"reset": (M.IDLE, R.RESET)},
}

TABLE = [(mode, event) for mode in MissionMode for event in EVENTS]


@pytest.mark.parametrize("mode", list(MissionMode))
def test_healthy_inputs_keep_every_mode(mode: MissionMode) -> None:
    assert next_mode(mode, healthy(mode), CFG, ENTERED_S, STARTED_S) is None


@pytest.mark.parametrize("mode,event", TABLE, ids=[f"{m.name}-{e}" for m, e in TABLE])
def test_transition_table_dgps_only(mode: MissionMode, event: str) -> None:
    # Given a mode with healthy inputs; When one event happens
    inputs = EVENTS[event](healthy(mode))
    tr = next_mode(mode, inputs, CFG, ENTERED_S, STARTED_S)
    # Then exactly the expected transition (or none) results
    expected = EXPECTED[mode].get(event)
    if expected is None:
        assert tr is None, f"{mode.name} + {event} must not transition, got {tr}"
    else:
        assert tr == Transition(expected[0], inputs.now_s, expected[1], mode)


def test_expected_table_only_names_known_events() -> None:
    for mode, per_mode in EXPECTED.items():
        assert set(per_mode) <= set(EVENTS), mode
    assert set(RULES) == set(MissionMode)


# -- vision mode -------------------------------------------------------------------------------------
def healthy_vision(mode: MissionMode) -> MissionInputs:
    i = healthy(mode)
    if mode is M.LANDING:
        return dataclasses.replace(i, marker_verified=True, marker_last_seen_s=NOW_S)
    return i


VISION_EVENTS: dict[str, Event] = {
    "nothing": set_(),
    "marker_verified": set_(marker_verified=True),
    "marker_lost": set_(marker_verified=False, marker_last_seen_s=NOW_S - 1.1),
    "marker_briefly_unseen": set_(marker_verified=False, marker_last_seen_s=NOW_S - 0.9),
    "in_range": set_(distance_to_platform_m=4.0),          # distance rules are off with vision
    "out_of_range": set_(distance_to_platform_m=12.0),
    "touchdown": set_(touchdown_detected=True, height_above_roof_m=0.05),
}
VISION_EXPECTED: dict[MissionMode, dict[str, tuple[MissionMode, Reason]]] = {
    M.SEARCHING: {"marker_verified": (M.LANDING, R.MARKER_VERIFIED)},
    M.LANDING: {"marker_lost": (M.SEARCHING, R.MARKER_LOST), "touchdown": (M.ENDING, R.TOUCHDOWN)},
}
VISION_TABLE = [(m, e) for m in (M.SEARCHING, M.LANDING) for e in VISION_EVENTS]


@pytest.mark.parametrize("mode,event", VISION_TABLE, ids=[f"{m.name}-{e}" for m, e in VISION_TABLE])
def test_transition_table_vision(mode: MissionMode, event: str) -> None:
    inputs = VISION_EVENTS[event](healthy_vision(mode))
    tr = next_mode(mode, inputs, VISION, ENTERED_S, STARTED_S)
    expected = VISION_EXPECTED[mode].get(event)
    if expected is None:
        assert tr is None, f"{mode.name} + {event} must not transition, got {tr}"
    else:
        assert tr is not None and (tr.mode, tr.reason) == expected


def test_vision_marker_never_seen_in_landing_counts_from_mode_entry() -> None:
    i = dataclasses.replace(healthy(M.LANDING), marker_last_seen_s=None)
    assert next_mode(M.LANDING, i, VISION, ENTERED_S, STARTED_S) is None           # 0.5 s in mode
    late = at_time(ENTERED_S + 1.1)(i)
    tr = next_mode(M.LANDING, late, VISION, ENTERED_S, STARTED_S)
    assert tr is not None and tr.reason is R.MARKER_LOST


# -- priorities ---------------------------------------------------------------------------------------
PRIORITY_CASES = [
    # (mode, events combined, expected reason)
    (M.LANDING, ("abort", "touchdown"), R.ABORT_COMMANDED),
    (M.LANDING, ("telemetry_stale", "touchdown"), R.TELEMETRY_TIMEOUT),
    (M.LANDING, ("touchdown", "offboard_lost"), R.TOUCHDOWN),
    (M.LANDING, ("touchdown", "platform_stale", "planner_failed", "unreachable"), R.TOUCHDOWN),
    (M.LANDING, ("offboard_lost", "platform_stale"), R.OFFBOARD_LOST),
    (M.LANDING, ("platform_stale", "planner_failed"), R.PLATFORM_DATA_TIMEOUT),
    (M.LANDING, ("planner_failed", "unreachable"), R.PLANNER_FAILED),
    (M.LANDING, ("unreachable", "out_of_range"), R.PLATFORM_UNREACHABLE),
    (M.LANDING, ("touchdown", "gate_expired"), R.TOUCHDOWN),
    (M.LANDING, ("gate_expired", "out_of_range"), R.TOUCHDOWN_GATE_EXPIRED),
    (M.SEARCHING, ("abort", "telemetry_stale", "in_range"), R.ABORT_COMMANDED),
    (M.SEARCHING, ("telemetry_stale", "offboard_lost"), R.TELEMETRY_TIMEOUT),
    (M.SEARCHING, ("unreachable", "in_range"), R.PLATFORM_UNREACHABLE),
    (M.BEGINNING, ("abort", "modules_ready"), R.ABORT_COMMANDED),
    (M.BEGINNING, ("modules_ready", "mission_timeout"), R.MISSION_TIMEOUT),
]


@pytest.mark.parametrize("mode,events,reason", PRIORITY_CASES)
def test_priorities(mode: MissionMode, events: tuple[str, ...], reason: Reason) -> None:
    inputs = healthy(mode)
    for e in events:
        inputs = EVENTS[e](inputs)
    tr = next_mode(mode, inputs, CFG, ENTERED_S, STARTED_S)
    assert tr is not None and tr.reason is reason


# -- watchdog thresholds ------------------------------------------------------------------------------
WATCHDOGS = [
    # (mode, field set to now - age, timeout, reason)
    (M.SEARCHING, "last_telemetry_s", CFG.telemetry_timeout_s, R.TELEMETRY_TIMEOUT),
    (M.LANDING, "last_telemetry_s", CFG.telemetry_timeout_s, R.TELEMETRY_TIMEOUT),
    (M.BEGINNING, "last_telemetry_s", CFG.telemetry_timeout_s, R.TELEMETRY_TIMEOUT),
    (M.SEARCHING, "last_platform_update_s", CFG.platform_timeout_s, R.PLATFORM_DATA_TIMEOUT),
    (M.LANDING, "last_platform_update_s", CFG.platform_timeout_s, R.PLATFORM_DATA_TIMEOUT),
]


@pytest.mark.parametrize("mode,field,timeout_s,reason", WATCHDOGS)
def test_watchdog_fires_just_after_its_timeout(mode: MissionMode, field: str, timeout_s: float,
                                               reason: Reason) -> None:
    now = ENTERED_S + 10.0          # inside the BEGINNING and mission windows
    base = healthy(mode, now_s=now)
    just_before = dataclasses.replace(base, **{field: now - timeout_s + 1e-3})  # type: ignore[arg-type]
    just_after = dataclasses.replace(base, **{field: now - timeout_s - 1e-3})   # type: ignore[arg-type]
    assert next_mode(mode, just_before, CFG, ENTERED_S, STARTED_S) is None
    tr = next_mode(mode, just_after, CFG, ENTERED_S, STARTED_S)
    assert tr is not None and tr.reason is reason and tr.mode is M.ABORT


@pytest.mark.parametrize("mode,field,timeout_s,reason", [
    (M.SEARCHING, "last_telemetry_s", CFG.telemetry_timeout_s, R.TELEMETRY_TIMEOUT),
    (M.LANDING, "last_platform_update_s", CFG.platform_timeout_s, R.PLATFORM_DATA_TIMEOUT),
])
def test_never_received_input_times_out_from_mode_entry(mode: MissionMode, field: str, timeout_s: float,
                                                        reason: Reason) -> None:
    other = "last_platform_update_s" if field == "last_telemetry_s" else "last_telemetry_s"

    def at(now_s: float) -> MissionInputs:   # the watched input never received, the other one fresh
        return dataclasses.replace(healthy(mode), now_s=now_s, **{field: None, other: now_s})  # type: ignore[arg-type]

    early, late = at(ENTERED_S + timeout_s - 1e-3), at(ENTERED_S + timeout_s + 1e-3)
    assert next_mode(mode, early, CFG, ENTERED_S, STARTED_S) is None
    tr = next_mode(mode, late, CFG, ENTERED_S, STARTED_S)
    assert tr is not None and tr.reason is reason


def test_beginning_waits_for_first_telemetry_until_modules_timeout() -> None:
    i = dataclasses.replace(healthy(M.BEGINNING), last_telemetry_s=None)
    for now in (ENTERED_S + 1.0, ENTERED_S + 29.9):
        assert next_mode(M.BEGINNING, dataclasses.replace(i, now_s=now), CFG, ENTERED_S, STARTED_S) is None
    tr = next_mode(M.BEGINNING, dataclasses.replace(i, now_s=ENTERED_S + 30.1), CFG, ENTERED_S, STARTED_S)
    assert tr is not None and tr.reason is R.MODULES_TIMEOUT


def test_input_age() -> None:
    assert input_age_s(None, 10.0, 4.0) == 6.0
    assert input_age_s(9.5, 10.0, 4.0) == 0.5


# -- state machine ------------------------------------------------------------------------------------
def test_scripted_mission_records_history() -> None:
    sm = MissionStateMachine(CFG, t0_s=0.0)
    assert sm.mode is M.IDLE and sm.mission_started_at_s is None
    script: list[tuple[MissionInputs, tuple[MissionMode, Reason] | None]] = [
        (MissionInputs(now_s=1.0), None),
        (MissionInputs(now_s=2.0, land_requested=True), (M.BEGINNING, R.LAND_COMMANDED)),
        (dataclasses.replace(healthy(M.BEGINNING, 3.0)), None),
        (dataclasses.replace(healthy(M.BEGINNING, 4.0), modules_ready=True), (M.SEARCHING, R.MODULES_READY)),
        (healthy(M.SEARCHING, 10.0), None),
        (dataclasses.replace(healthy(M.SEARCHING, 20.0), distance_to_platform_m=4.9),
         (M.LANDING, R.PLATFORM_IN_RANGE)),
        (healthy(M.LANDING, 21.0), None),
        (dataclasses.replace(healthy(M.LANDING, 25.0), touchdown_detected=True, height_above_roof_m=0.02),
         (M.ENDING, R.TOUCHDOWN)),
        (healthy(M.ENDING, 26.0), None),
        (dataclasses.replace(healthy(M.ENDING, 30.0), reset_requested=True), (M.IDLE, R.RESET)),
    ]
    for inputs, expected in script:
        tr = sm.step(inputs)
        if expected is None:
            assert tr is None, inputs
        else:
            assert tr is not None and (tr.mode, tr.reason) == expected
            assert sm.mode is expected[0] and sm.entered_at_s == inputs.now_s
        if inputs.now_s == 20.0:
            assert sm.mission_started_at_s == 2.0
    assert [(t.mode, t.t_s, t.reason) for t in sm.history] == [
        (M.BEGINNING, 2.0, R.LAND_COMMANDED),
        (M.SEARCHING, 4.0, R.MODULES_READY),
        (M.LANDING, 20.0, R.PLATFORM_IN_RANGE),
        (M.ENDING, 25.0, R.TOUCHDOWN),
        (M.IDLE, 30.0, R.RESET),
    ]
    assert [t.from_mode for t in sm.history] == [M.IDLE, M.BEGINNING, M.SEARCHING, M.LANDING, M.ENDING]
    assert sm.mission_started_at_s is None


def test_mission_timeout_counts_from_the_land_command_across_modes() -> None:
    sm = MissionStateMachine(CFG, t0_s=0.0)
    sm.step(MissionInputs(now_s=10.0, land_requested=True))
    sm.step(dataclasses.replace(healthy(M.BEGINNING, 11.0), modules_ready=True))
    assert sm.mode is M.SEARCHING
    # 300 s after the land command, though only 299 s in SEARCHING
    assert sm.step(healthy(M.SEARCHING, 309.9)) is None
    tr = sm.step(healthy(M.SEARCHING, 310.1))
    assert tr is not None and tr.reason is R.MISSION_TIMEOUT and sm.mode is M.ABORT


def test_one_transition_per_step_and_abort_latches_until_reset() -> None:
    sm = MissionStateMachine(CFG, t0_s=0.0)
    # land + everything ready in the same step: only IDLE -> BEGINNING
    ready = dataclasses.replace(healthy(M.SEARCHING, 1.0), land_requested=True, distance_to_platform_m=1.0)
    tr = sm.step(ready)
    assert tr is not None and tr.mode is M.BEGINNING
    sm.step(dataclasses.replace(healthy(M.SEARCHING, 2.0)))
    assert sm.mode is M.SEARCHING
    sm.step(dataclasses.replace(healthy(M.SEARCHING, 3.0), abort_requested=True))
    assert sm.mode is M.ABORT
    # ABORT ignores a new land command and healthy inputs
    assert sm.step(dataclasses.replace(healthy(M.SEARCHING, 4.0), land_requested=True)) is None
    assert sm.step(MissionInputs(now_s=5.0, reset_requested=True)) is not None
    assert sm.mode is M.IDLE
    assert [t.reason for t in sm.history] == [R.LAND_COMMANDED, R.MODULES_READY, R.ABORT_COMMANDED, R.RESET]


@pytest.mark.parametrize("now_s", [float("nan"), -1.0])
def test_time_must_not_go_backwards(now_s: float) -> None:
    sm = MissionStateMachine(CFG, t0_s=0.0)
    sm.step(MissionInputs(now_s=1.0))
    with pytest.raises(MissionModeError):
        sm.step(MissionInputs(now_s=now_s))


@pytest.mark.parametrize("kwargs", [
    {"landing_start_distance_m": 0.0},
    {"landing_start_distance_m": 20.0},          # > exit distance 10 m
    {"platform_timeout_s": float("nan")},
    {"telemetry_timeout_s": -0.1},
    {"max_planner_failures": 0},
    {"mission_timeout_s": float("inf")},
    {"touchdown_max_height_m": 11.0},
])
def test_invalid_config_raises(kwargs: dict[str, float]) -> None:
    with pytest.raises(MissionModeError):
        MissionConfig(**kwargs)  # type: ignore[arg-type]


def _landing_step(distance_m: float, height_m: float, closing_m_s: float | None,
                  descent_m_s: float | None) -> Transition | None:
    """One LANDING step of the default mission low beside the roof, fresh inputs, 2 deg of tilt."""
    i = MissionInputs(now_s=10.0, modules_ready=True, last_platform_update_s=10.0, last_telemetry_s=10.0,
                      distance_to_platform_m=distance_m, height_above_roof_m=height_m,
                      closing_speed_m_s=closing_m_s, descent_rate_m_s=descent_m_s, tilt_deg=2.0,
                      offboard_active=True)
    return next_mode(MissionMode.LANDING, i, MissionConfig(), 5.0, 0.0)


def test_a_low_fast_approach_closing_on_the_roof_is_no_missed_approach() -> None:
    """Low (0.4 m) and 2 m from the roof centre: closing at 2 m/s while descending 0.4 m/s it is over the
    roof (within 1 m) in 0.5 s, before the roof's level (1 s): a landing; receding, or closing too slowly, a
    miss."""

    def step(closing: float | None, descent: float | None) -> object:
        return _landing_step(2.0, 0.4, closing, descent)
    assert step(2.0, 0.4) is None
    missed = (MissionMode.ABORT, Reason.MISSED_APPROACH)
    for closing, descent in ((-1.0, 0.4), (0.5, 0.4), (None, None), (2.0, 2.0)):
        tr = step(closing, descent)
        assert isinstance(tr, Transition) and (tr.mode, tr.reason) == missed, (closing, descent, tr)


def test_receding_from_the_roof_centre_on_the_descent_is_a_missed_approach_before_it_is_off() -> None:
    """0.3 m above the roof and 0.4 m from its centre (within the 1 m): receding at 2 m/s while descending
    0.5 m/s it is 1.6 m off at the roof's level: a miss, called now rather than 0.3 s later; receding slowly
    (0.2 m/s: 0.52 m off), or not descending (a hold), still a landing."""

    def step(closing: float, descent: float, height_m: float = 0.3) -> object:
        return _landing_step(0.4, height_m, closing, descent)
    tr = step(-2.0, 0.5)
    assert isinstance(tr, Transition) and (tr.mode, tr.reason) == (MissionMode.ABORT, Reason.MISSED_APPROACH)
    assert step(-0.2, 0.5) is None
    assert step(-2.0, 0.0) is None and step(-2.0, -0.3) is None
    assert step(-2.0, 0.5, height_m=0.6) is None        # above missed_approach_height_m: the planner's to fix
