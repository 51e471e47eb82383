"""Mission state machine of the landing (paper §4.1): one mode enum and a pure transition function.

Modes: the paper's four (BEGINNING, SEARCHING, LANDING, ENDING) plus IDLE (service waiting for a land
command) and ABORT (climb and hold; the guidance layer produces the setpoint).

::

    IDLE --LAND_COMMANDED--> BEGINNING --MODULES_READY--> SEARCHING --PLATFORM_IN_RANGE /
                                                                     MARKER_VERIFIED--> LANDING
    LANDING --TOUCHDOWN--> ENDING (guidance disarms)
    SEARCHING, LANDING --LANDED_OFF_PLATFORM--> ENDING
    LANDING --MARKER_LOST / PLATFORM_OUT_OF_RANGE--> SEARCHING
    BEGINNING, SEARCHING, LANDING --(watchdog, abort command, missed approach)--> ABORT
    ABORT, ENDING --RESET--> IDLE

``next_mode`` evaluates, for the current mode, an ordered rule list; the first rule that fires gives
the transition. Rules, highest priority first (only those that apply to the mode):

1. ABORT_COMMANDED    operator abort (BEGINNING, SEARCHING, LANDING)
2. TELEMETRY_TIMEOUT  autopilot telemetry older than ``telemetry_timeout_s`` (SEARCHING, LANDING; in
                      BEGINNING only once telemetry has been received); it outranks touchdown
                      because touchdown is read from telemetry
3. TOUCHDOWN          touchdown detected and (if known) height above roof <= ``touchdown_max_height_m``
                      (LANDING)
4. LANDED_OFF_PLATFORM  the autopilot reports the vehicle landed away from the roof: ENDING
                      (SEARCHING, LANDING)
5. MISSED_APPROACH    low above the roof's level but not over the roof, or steeply tilted just above it
                      (``missed_approach_*``; LANDING)
6. OFFBOARD_LOST      the autopilot left OFFBOARD (SEARCHING, LANDING)
7. PLATFORM_DATA_TIMEOUT  platform state older than ``platform_timeout_s`` (SEARCHING, LANDING)
8. MISSION_TIMEOUT    time since the land command > ``mission_timeout_s`` (BEGINNING, SEARCHING, LANDING)
9. MODULES_TIMEOUT    BEGINNING lasted longer than ``beginning_timeout_s``
10. PLANNER_FAILED    ``consecutive_planner_failures >= max_planner_failures`` (SEARCHING, LANDING)
11. PLATFORM_UNREACHABLE  the planner reports no feasible rendezvous (SEARCHING, LANDING)
12. TOUCHDOWN_GATE_EXPIRED  the touchdown gate held above the roof without a calm moment (LANDING)
13. progress / fallback rules of the mode (MODULES_READY, PLATFORM_IN_RANGE or MARKER_VERIFIED,
    MARKER_LOST or PLATFORM_OUT_OF_RANGE, LAND_COMMANDED, RESET)

Each input has a named watchdog; an input never received (``None``) counts as received when the
current mode was entered, so a missing input fires its timeout after the same delay as a lost one.
SEARCHING is entered only with modules ready and fresh platform data (MODULES_READY).

Event inputs (``land_requested``, ``abort_requested``, ``reset_requested``) are levels evaluated at
each call; the caller normally sets them for one step. Pure: no clocks, time comes in ``now_s``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

# beyond this the vehicle's own correction outweighs a straight-line guess of where it reaches roof level
MISSED_APPROACH_LOOKAHEAD_S = 1.0


class MissionModeError(ValueError):
    """Invalid mission configuration or an invalid call (e.g. time going backwards)."""


class MissionMode(Enum):
    """The one mode enum of the mission."""

    IDLE = "idle"              # service up, waiting for a land command
    BEGINNING = "beginning"    # starting modules, arming, OFFBOARD; waits for all to be ready
    SEARCHING = "searching"    # approach on the DGPS estimate (MPC searching objective, eq. 11)
    LANDING = "landing"        # final rendezvous (MPC landing objective, eq. 13)
    ENDING = "ending"          # touched down: guidance disarms
    ABORT = "abort"            # climb and hold; only RESET leaves it


class Reason(Enum):
    """Why a transition happened."""

    LAND_COMMANDED = "land_commanded"
    MODULES_READY = "modules_ready"
    PLATFORM_IN_RANGE = "platform_in_range"          # DGPS-only: within landing_start_distance_m
    MARKER_VERIFIED = "marker_verified"              # vision: the guide marker is verified
    MARKER_LOST = "marker_lost"                      # vision: marker unseen for marker_loss_s
    PLATFORM_OUT_OF_RANGE = "platform_out_of_range"  # DGPS-only: beyond landing_exit_distance_m
    TOUCHDOWN = "touchdown"
    MISSED_APPROACH = "missed_approach"              # low over the roof level but not over the roof
    LANDED_OFF_PLATFORM = "landed_off_platform"      # on the ground but not on the roof (missed, knocked off)
    ABORT_COMMANDED = "abort_commanded"
    PLATFORM_DATA_TIMEOUT = "platform_data_timeout"
    TELEMETRY_TIMEOUT = "telemetry_timeout"
    PLANNER_FAILED = "planner_failed"
    PLATFORM_UNREACHABLE = "platform_unreachable"
    TOUCHDOWN_GATE_EXPIRED = "touchdown_gate_expired"  # held above the roof, never a calm moment
    OFFBOARD_LOST = "offboard_lost"
    MODULES_TIMEOUT = "modules_timeout"
    MISSION_TIMEOUT = "mission_timeout"
    RESET = "reset"


@dataclass(frozen=True, slots=True)
class MissionInputs:
    """Everything the mission logic looks at, sampled at ``now_s`` (s, companion clock).

    land_requested / abort_requested / reset_requested: operator commands (events).
    modules_ready: link up, telemetry flowing, vehicle armed and OFFBOARD accepted (BEGINNING done).
    last_platform_update_s: time (s) of the newest platform state (DGPS or vision); None if never.
    last_telemetry_s: time (s) of the newest autopilot telemetry; None if never.
    distance_to_platform_m: horizontal distance (m) from the vehicle to the platform estimate, >= 0;
        None if there is no estimate.
    height_above_roof_m: vehicle height above the roof (m); None if unknown.
    closing_speed_m_s: horizontal speed (m/s) at which the vehicle closes on the roof centre (relative
        velocity towards it; negative: moving away); None if unknown.
    descent_rate_m_s: speed (m/s) at which the height above the roof falls (negative: climbing); None if
        unknown.
    touchdown_detected: landed state from the autopilot or from the relative state.
    tilt_deg: the vehicle's tilt from the vertical (deg, >= 0); None if unknown.
    landed_off_platform: the autopilot has reported the vehicle landed for a while, away from the roof
        (it missed the platform or fell off it): the mission is over, the motors are stopped.
    consecutive_planner_failures: planner failures in a row (0 after a success), >= 0.
    platform_reachable: the planner says a feasible rendezvous exists.
    touchdown_gate_expired: the touchdown gate held above the roof and found no calm moment.
    offboard_active: the autopilot is in OFFBOARD.
    marker_verified: vision has verified the guide marker (vision mode only).
    marker_last_seen_s: time (s) the marker was last seen; None if never (vision mode only).
    """

    now_s: float
    land_requested: bool = False
    abort_requested: bool = False
    reset_requested: bool = False
    modules_ready: bool = False
    last_platform_update_s: float | None = None
    last_telemetry_s: float | None = None
    distance_to_platform_m: float | None = None
    height_above_roof_m: float | None = None
    closing_speed_m_s: float | None = None
    descent_rate_m_s: float | None = None
    touchdown_detected: bool = False
    landed_off_platform: bool = False
    tilt_deg: float | None = None
    consecutive_planner_failures: int = 0
    platform_reachable: bool = True
    touchdown_gate_expired: bool = False
    offboard_active: bool = False
    marker_verified: bool = False
    marker_last_seen_s: float | None = None


@dataclass(frozen=True, slots=True)
class MissionConfig:
    """Mission thresholds. Every field: unit, valid range.

    landing_start_distance_m: DGPS-only: SEARCHING -> LANDING when the horizontal distance to the
        platform estimate is <= this (m), in (0, 1000].
    landing_exit_distance_m: DGPS-only: LANDING -> SEARCHING when the distance grows beyond this (m);
        hysteresis, >= landing_start_distance_m.
    use_vision: True: LANDING starts on a verified marker and falls back on marker loss; False: the
        platform is known from its DGPS only and the distance rules above apply.
    marker_loss_s: vision: LANDING -> SEARCHING when the marker is unseen for longer (s), in (0, 60].
    platform_timeout_s: platform state watchdog (s), in (0, 60]; DGPS at 10 Hz -> 1 s = 10 missed fixes.
    telemetry_timeout_s: autopilot telemetry watchdog (s), in (0, 60].
    max_planner_failures: consecutive planner failures that abort, in [1, 1000].
    beginning_timeout_s: BEGINNING must finish within this (s), in (0, 600].
    mission_timeout_s: the whole mission (from the land command) must finish within this (s),
        in (0, 7200].
    touchdown_max_height_m: a touchdown report is accepted only if the height above the roof is
        known to be <= this (m) or is unknown, in (0, 10]; guards against disarming in the air.
    missed_approach_height_m, missed_approach_distance_m: LANDING -> ABORT (climb and hold) when the
        vehicle is below this height above the roof (m, (0, 10]) while still farther than this from the
        roof centre horizontally (m, (0, 100]) and, at its closing speed and descent rate, it would reach
        the roof's level before it is within that distance: the platform got away in the last second (a
        turn harder than the vehicle can follow), and going on means descending beside the roof into the
        ground. A vehicle closing on the roof fast enough to be over it first is a landing, not a miss.
    missed_approach_tilt_deg, missed_approach_tilt_height_m: ... or tilted more than this (deg, (0, 90])
        below this height (m, (0, 10]): a touchdown that steep is a crash into the roof's edge (the limits
        allow 6 deg; a tight turn flies 20+ deg at 0.5 m and rolls out in the last 0.2 s). The guidance sets
        the tilt from the touchdown attitude limit, 10/3 of it (companion.guidance.vehicle_spec.TILT_RATIOS).
    """

    landing_start_distance_m: float = 5.0
    landing_exit_distance_m: float = 10.0
    use_vision: bool = False
    marker_loss_s: float = 1.0
    platform_timeout_s: float = 1.0
    telemetry_timeout_s: float = 0.5
    max_planner_failures: int = 5
    beginning_timeout_s: float = 30.0
    mission_timeout_s: float = 300.0
    touchdown_max_height_m: float = 0.3
    missed_approach_height_m: float = 0.5
    missed_approach_distance_m: float = 1.0
    missed_approach_tilt_deg: float = 20.0
    missed_approach_tilt_height_m: float = 0.2

    def __post_init__(self) -> None:
        ranges: dict[str, tuple[float, float]] = {
            "landing_start_distance_m": (0.0, 1000.0),
            "landing_exit_distance_m": (0.0, 2000.0),
            "marker_loss_s": (0.0, 60.0),
            "platform_timeout_s": (0.0, 60.0),
            "telemetry_timeout_s": (0.0, 60.0),
            "beginning_timeout_s": (0.0, 600.0),
            "mission_timeout_s": (0.0, 7200.0),
            "touchdown_max_height_m": (0.0, 10.0),
            "missed_approach_height_m": (0.0, 10.0),
            "missed_approach_distance_m": (0.0, 100.0),
            "missed_approach_tilt_deg": (0.0, 90.0),
            "missed_approach_tilt_height_m": (0.0, 10.0),
        }
        for name, (lo, hi) in ranges.items():
            v = float(getattr(self, name))
            if not (math.isfinite(v) and lo < v <= hi):
                raise MissionModeError(f"MissionConfig.{name} must be in ({lo:g}, {hi:g}], got {v!r}")
        if self.landing_exit_distance_m < self.landing_start_distance_m:
            raise MissionModeError("MissionConfig.landing_exit_distance_m must be >= "
                                   f"landing_start_distance_m, got {self.landing_exit_distance_m} < "
                                   f"{self.landing_start_distance_m}")
        if isinstance(self.max_planner_failures, bool) or not 1 <= self.max_planner_failures <= 1000:
            raise MissionModeError(
                f"MissionConfig.max_planner_failures must be in [1, 1000], got {self.max_planner_failures!r}")
        if not isinstance(self.use_vision, bool):
            raise MissionModeError(f"MissionConfig.use_vision must be a bool, got {self.use_vision!r}")


@dataclass(frozen=True, slots=True)
class Transition:
    """A mode change: into ``mode`` at ``t_s`` (s) because of ``reason``, from ``from_mode``."""

    mode: MissionMode
    t_s: float
    reason: Reason
    from_mode: MissionMode | None = None


def input_age_s(last_s: float | None, now_s: float, since_s: float) -> float:
    """Age (s) of an input last received at ``last_s``; never received counts from ``since_s``."""
    return now_s - (since_s if last_s is None else last_s)


@dataclass(frozen=True, slots=True)
class _Ctx:
    inputs: MissionInputs
    config: MissionConfig
    entered_at_s: float
    mission_started_at_s: float


Predicate = Callable[[_Ctx], bool]


def _abort_commanded(c: _Ctx) -> bool:
    return c.inputs.abort_requested


def _telemetry_timeout(c: _Ctx) -> bool:
    i = c.inputs
    return input_age_s(i.last_telemetry_s, i.now_s, c.entered_at_s) > c.config.telemetry_timeout_s


def _telemetry_lost(c: _Ctx) -> bool:
    """BEGINNING: telemetry that was flowing went stale (never received is left to MODULES_TIMEOUT)."""
    return c.inputs.last_telemetry_s is not None and _telemetry_timeout(c)


def _touchdown(c: _Ctx) -> bool:
    h = c.inputs.height_above_roof_m
    return c.inputs.touchdown_detected and (h is None or h <= c.config.touchdown_max_height_m)


def _missed_approach(c: _Ctx) -> bool:
    i, cfg = c.inputs, c.config
    h = i.height_above_roof_m
    d = i.distance_to_platform_m
    if h is None:
        return False
    off = False
    if h < cfg.missed_approach_height_m and d is not None:
        off = d > cfg.missed_approach_distance_m
        closing, descent = i.closing_speed_m_s, i.descent_rate_m_s
        if closing is not None and descent is not None:
            # where it will be, in a straight line, when it reaches the roof's level: closing on the roof
            # fast enough is still a landing; receding past the distance while descending (the platform
            # braked or turned away under it) is a miss, seen before it is one
            t_level = max(h, 0.0) / descent if descent > 0.0 else math.inf
            if closing > 0.0:
                off = off and d - closing * t_level > cfg.missed_approach_distance_m
            elif descent > 0.0:
                t_level = min(t_level, MISSED_APPROACH_LOOKAHEAD_S)
                off = d - closing * t_level > cfg.missed_approach_distance_m
    steep = (h < cfg.missed_approach_tilt_height_m and i.tilt_deg is not None
             and i.tilt_deg > cfg.missed_approach_tilt_deg)
    return off or steep


def _landed_off_platform(c: _Ctx) -> bool:
    return c.inputs.landed_off_platform


def _offboard_lost(c: _Ctx) -> bool:
    return not c.inputs.offboard_active


def _platform_timeout(c: _Ctx) -> bool:
    i = c.inputs
    return input_age_s(i.last_platform_update_s, i.now_s, c.entered_at_s) > c.config.platform_timeout_s


def _mission_timeout(c: _Ctx) -> bool:
    return c.inputs.now_s - c.mission_started_at_s > c.config.mission_timeout_s


def _modules_timeout(c: _Ctx) -> bool:
    return c.inputs.now_s - c.entered_at_s > c.config.beginning_timeout_s


def _planner_failed(c: _Ctx) -> bool:
    return c.inputs.consecutive_planner_failures >= c.config.max_planner_failures


def _platform_unreachable(c: _Ctx) -> bool:
    return not c.inputs.platform_reachable


def _touchdown_gate_expired(c: _Ctx) -> bool:
    return c.inputs.touchdown_gate_expired


def _platform_fresh(c: _Ctx) -> bool:
    i = c.inputs
    return (i.last_platform_update_s is not None
            and i.now_s - i.last_platform_update_s <= c.config.platform_timeout_s)


def _modules_ready(c: _Ctx) -> bool:
    return c.inputs.modules_ready and _platform_fresh(c)


def _platform_in_range(c: _Ctx) -> bool:
    d = c.inputs.distance_to_platform_m
    return not c.config.use_vision and d is not None and d <= c.config.landing_start_distance_m


def _marker_verified(c: _Ctx) -> bool:
    return c.config.use_vision and c.inputs.marker_verified


def _marker_lost(c: _Ctx) -> bool:
    i = c.inputs
    age_s = input_age_s(i.marker_last_seen_s, i.now_s, c.entered_at_s)
    return c.config.use_vision and age_s > c.config.marker_loss_s


def _platform_out_of_range(c: _Ctx) -> bool:
    d = c.inputs.distance_to_platform_m
    return not c.config.use_vision and (d is None or d > c.config.landing_exit_distance_m)


def _land_commanded(c: _Ctx) -> bool:
    return c.inputs.land_requested


def _reset(c: _Ctx) -> bool:
    return c.inputs.reset_requested


_A = MissionMode.ABORT
_R = Reason

# Ordered rules per mode: (predicate, target mode, reason). First match wins.
RULES: dict[MissionMode, tuple[tuple[Predicate, MissionMode, Reason], ...]] = {
    MissionMode.IDLE: (
        (_land_commanded, MissionMode.BEGINNING, _R.LAND_COMMANDED),
    ),
    MissionMode.BEGINNING: (
        (_abort_commanded, _A, _R.ABORT_COMMANDED),
        (_telemetry_lost, _A, _R.TELEMETRY_TIMEOUT),
        (_mission_timeout, _A, _R.MISSION_TIMEOUT),
        (_modules_timeout, _A, _R.MODULES_TIMEOUT),
        (_modules_ready, MissionMode.SEARCHING, _R.MODULES_READY),
    ),
    MissionMode.SEARCHING: (
        (_abort_commanded, _A, _R.ABORT_COMMANDED),
        (_telemetry_timeout, _A, _R.TELEMETRY_TIMEOUT),
        (_landed_off_platform, MissionMode.ENDING, _R.LANDED_OFF_PLATFORM),
        (_offboard_lost, _A, _R.OFFBOARD_LOST),
        (_platform_timeout, _A, _R.PLATFORM_DATA_TIMEOUT),
        (_mission_timeout, _A, _R.MISSION_TIMEOUT),
        (_planner_failed, _A, _R.PLANNER_FAILED),
        (_platform_unreachable, _A, _R.PLATFORM_UNREACHABLE),
        (_marker_verified, MissionMode.LANDING, _R.MARKER_VERIFIED),
        (_platform_in_range, MissionMode.LANDING, _R.PLATFORM_IN_RANGE),
    ),
    MissionMode.LANDING: (
        (_abort_commanded, _A, _R.ABORT_COMMANDED),
        (_telemetry_timeout, _A, _R.TELEMETRY_TIMEOUT),
        (_touchdown, MissionMode.ENDING, _R.TOUCHDOWN),
        (_landed_off_platform, MissionMode.ENDING, _R.LANDED_OFF_PLATFORM),
        (_missed_approach, _A, _R.MISSED_APPROACH),
        (_offboard_lost, _A, _R.OFFBOARD_LOST),
        (_platform_timeout, _A, _R.PLATFORM_DATA_TIMEOUT),
        (_mission_timeout, _A, _R.MISSION_TIMEOUT),
        (_planner_failed, _A, _R.PLANNER_FAILED),
        (_platform_unreachable, _A, _R.PLATFORM_UNREACHABLE),
        (_touchdown_gate_expired, _A, _R.TOUCHDOWN_GATE_EXPIRED),
        (_marker_lost, MissionMode.SEARCHING, _R.MARKER_LOST),
        (_platform_out_of_range, MissionMode.SEARCHING, _R.PLATFORM_OUT_OF_RANGE),
    ),
    MissionMode.ENDING: (
        (_reset, MissionMode.IDLE, _R.RESET),
    ),
    MissionMode.ABORT: (
        (_reset, MissionMode.IDLE, _R.RESET),
    ),
}


def next_mode(mode: MissionMode, inputs: MissionInputs, config: MissionConfig, entered_at_s: float,
              mission_started_at_s: float | None = None) -> Transition | None:
    """The transition out of ``mode`` at ``inputs.now_s``, or None to stay. Pure.

    entered_at_s: when ``mode`` was entered (s); the reference for inputs never received and for the
        BEGINNING timeout.
    mission_started_at_s: when the land command was accepted (s), for ``mission_timeout_s``;
        defaults to ``entered_at_s``.
    """
    started_s = entered_at_s if mission_started_at_s is None else mission_started_at_s
    ctx = _Ctx(inputs, config, entered_at_s, started_s)
    for predicate, target, reason in RULES[mode]:
        if predicate(ctx):
            return Transition(target, inputs.now_s, reason, mode)
    return None


class MissionStateMachine:
    """Holds the current mode, when it was entered, and the history of transitions.

    Thin stateful wrapper around ``next_mode``: at most one transition per ``step``.
    """

    def __init__(self, config: MissionConfig, t0_s: float = 0.0,
                 mode: MissionMode = MissionMode.IDLE) -> None:
        if not math.isfinite(t0_s):
            raise MissionModeError(f"t0_s must be finite, got {t0_s!r}")
        self.config = config
        self._mode = mode
        self._entered_at_s = float(t0_s)
        self._mission_started_at_s: float | None = None if mode is MissionMode.IDLE else float(t0_s)
        self._last_now_s = float(t0_s)
        self._history: list[Transition] = []

    @property
    def mode(self) -> MissionMode:
        return self._mode

    @property
    def entered_at_s(self) -> float:
        """Time (s) the current mode was entered."""
        return self._entered_at_s

    @property
    def mission_started_at_s(self) -> float | None:
        """Time (s) the land command was accepted; None while IDLE."""
        return self._mission_started_at_s

    @property
    def history(self) -> tuple[Transition, ...]:
        """All transitions so far, oldest first."""
        return tuple(self._history)

    def time_in_mode_s(self, now_s: float) -> float:
        return now_s - self._entered_at_s

    def step(self, inputs: MissionInputs) -> Transition | None:
        """Evaluate the transition at ``inputs.now_s`` and apply it; returns it, or None."""
        if not math.isfinite(inputs.now_s) or inputs.now_s < self._last_now_s:
            raise MissionModeError(f"time must be finite and non-decreasing: {inputs.now_s!r} after "
                                   f"{self._last_now_s!r}")
        self._last_now_s = inputs.now_s
        tr = next_mode(self._mode, inputs, self.config, self._entered_at_s, self._mission_started_at_s)
        if tr is None:
            return None
        if tr.mode is MissionMode.IDLE:
            self._mission_started_at_s = None
        elif self._mode is MissionMode.IDLE:
            self._mission_started_at_s = tr.t_s
        self._mode = tr.mode
        self._entered_at_s = tr.t_s
        self._history.append(tr)
        return tr
