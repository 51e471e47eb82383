"""The CPU budget's degraded mode: the companion sheds loop, vision and planning work by itself when it falls
behind, and takes it back when it has headroom again (issue 17 item 4: a Jetson-class board has 3-4x less
CPU per core than the development machine).

Pure: ``BudgetGovernor`` takes the loop's tick times, the setpoints' send times and the detections' start
and finish times (seconds on the guidance's clock) and returns the level. Level 0 is normal. From level 1
the guidance steps at the setpoint rate instead of the loop rate (``shed_tick``: every tick in between is
given up, 50 of the 100 Hz steps), the vision pipeline looks at the tracker's ROI only (no periodic
full-frame look while it tracks the marker), and the planner re-searches T_A every
``search_every_n_replans`` replans instead of its configured period. From level 2 a detection starts at
most every ``level`` frames and keeps the detector busy at most ``1 / level`` of the time
(``next_detection_s``). The 50 Hz setpoint stream itself is never shed: it is what the rest gives way to.
A slot the loop is still late for ``fill_after_periods`` after the last setpoint is filled by the stream's
own thread (``companion.guidance.shaping.SetpointShaper.fill``, ``StreamFiller``, at ``stream_nice``): the
autopilot holds the last position setpoint, which a vehicle at 11 m/s overflies by 0.8 m in a 70 ms gap.
And a stream that is irregular all the same (a gap over ``irregular_gap_periods``), or a link that loses
more than ``irregular_loss_fraction`` of the autopilot's position stream (``companion.link.loss``: the
setpoints are lost on the way too), turns velocity setpoints on (``velocity_setpoints``,
``shaping.VelocitySetpoints``): a held velocity stays right.

Behind (judged over each ``window_s``): more loop overruns (a tick later than ``overrun_periods`` loop
periods after the previous one) than ``max_overrun_fraction`` of the window's ticks, more missed setpoint
slots than ``max_missed_slots``, or a detection median (frame taken to its result) over
``max_detection_latency_s``. Behind: one level up (``settle_s`` after the last raise at the earliest).
Headroom: a window with no overrun, no missed slot, and a detection duty (busy time over the window) that
would stay under ``max_detection_duty`` one level down; after ``recover_s`` of such windows, one level
down. A level left that way and entered again within its wait doubles the next wait (up to 8x): the mode
does not flap.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any

from companion.common.configio import Field


@dataclass(frozen=True)
class BudgetConfig:
    """The degraded mode's settings (SI units; ranges in ``BUDGET_SCHEMA``). Real time only
    (``plan_in_thread``): lockstep's inline detections take no time on its clock."""

    enabled: bool = True
    window_s: float = 1.0
    overrun_periods: float = 2.0
    max_overrun_fraction: float = 0.05
    max_missed_slots: int = 2
    max_detection_latency_s: float = 0.1
    max_detection_duty: float = 0.6
    settle_s: float = 1.0
    recover_s: float = 4.0
    max_level: int = 4
    search_every_n_replans: int = 30
    gil_switch_interval_s: float = 0.001
    fill_after_periods: float = 1.25
    fill_max_s: float = 0.25
    stream_nice: int = -10
    velocity_setpoints: str = "irregular"
    irregular_gap_periods: float = 1.5
    irregular_hold_s: float = 5.0
    irregular_loss_fraction: float = 0.02
    velocity_gain_1_s: float = 2.0

    def __post_init__(self) -> None:
        for name, f in BUDGET_SCHEMA.items():
            v = getattr(self, name)
            if f.kind == "bool":
                ok = isinstance(v, bool)
            elif f.kind == "str":
                ok = v in (f.choices or ())
            else:
                ok = (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                      and (f.lo is None or v >= f.lo) and (f.hi is None or v <= f.hi))
            if not ok:
                raise ValueError(f"BudgetConfig.{name} = {v!r}: expected {f.describe()}")


def _f(kind: str, name: str, lo: float | None, hi: float | None, unit: str, doc: str) -> Field:
    return Field(kind, BudgetConfig.__dataclass_fields__[name].default, lo=lo, hi=hi, unit=unit,
                 doc=doc)


# the one home of the ranges: ``companion.toml``'s [budget] table is validated against it at load, and
# ``BudgetConfig`` built in code too
BUDGET_SCHEMA: dict[str, Field] = {
    "enabled": _f("bool", "enabled", None, None, "",
                  "real time: shed loop, vision and planning work when the loop falls behind (the setpoint "
                  "stream is kept)"),
    "window_s": _f("float", "window_s", 0.1, 10.0, "s", "the figures are judged over this"),
    "overrun_periods": _f("float", "overrun_periods", 1.1, 10.0, "",
                          "a tick later than this many loop periods after the previous one overran"),
    "max_overrun_fraction": _f("float", "max_overrun_fraction", 0.0, 1.0, "",
                               "behind: more overrun ticks than this fraction of a window's"),
    "max_missed_slots": _f("int", "max_missed_slots", 0, 1000, "",
                           "behind: more missed setpoint slots than this in a window"),
    "max_detection_latency_s": _f("float", "max_detection_latency_s", 0.01, 5.0, "s",
                                  "behind: a window's median detection (frame taken to result) over this"),
    "max_detection_duty": _f("float", "max_detection_duty", 0.05, 1.0, "",
                             "headroom: the detection's busy fraction one level down stays under this"),
    "settle_s": _f("float", "settle_s", 0.0, 60.0, "s",
                   "at least this long at a level before the next one up"),
    "recover_s": _f("float", "recover_s", 0.1, 600.0, "s",
                    "this long with headroom before one level down (doubled after a flap)"),
    "max_level": _f("int", "max_level", 1, 10, "", "highest level: a detection every max_level frames at "
                                                   "most (level 1: the loop at the setpoint rate, ROI only, "
                                                   "fewer T_A searches)"),
    "search_every_n_replans": _f("int", "search_every_n_replans", 1, 1000, "",
                                 "degraded: the planner's T_A re-search period in replans (at least "
                                 "mpc.search_every_n_replans)"),
    "gil_switch_interval_s": _f("float", "gil_switch_interval_s", 0.0, 0.1, "s",
                                "real time: the interpreter's thread switch interval, so that the loop "
                                "waits at most this for a worker's Python code (0: Python's 5 ms)"),
    "fill_after_periods": _f("float", "fill_after_periods", 1.05, 5.0, "",
                             "real time: a setpoint slot the loop is this many setpoint periods late for is "
                             "filled by the stream's own thread (the loop's last setpoint carried forward "
                             "to the send time)"),
    "fill_max_s": _f("float", "fill_max_s", 0.0, 1.0, "s",
                     "real time: slots are filled only this long after the loop's last setpoint, then the "
                     "autopilot holds and its offboard failsafe follows (0: no filling)"),
    "stream_nice": _f("int", "stream_nice", -20, 19, "",
                      "real time, Linux: the stream thread's nice value (lower runs sooner; below the "
                      "process's own needs CAP_SYS_NICE, else it keeps the process's)"),
    "velocity_setpoints": Field("str", "irregular", choices=("irregular", "always", "never"),
                                doc="irregular: while the stream is irregular, velocity and "
                                    "acceleration setpoints (the position closed here at velocity_gain_1_s), "
                                    "which a gap holds harmlessly; always: every setpoint so; never: "
                                    "position setpoints only"),
    "irregular_gap_periods": _f("float", "irregular_gap_periods", 1.1, 10.0, "",
                                "irregular: a gap between setpoints longer than this many setpoint periods"),
    "irregular_hold_s": _f("float", "irregular_hold_s", 0.0, 600.0, "s",
                           "irregular: velocity setpoints until this long after the last such gap"),
    "irregular_loss_fraction": _f("float", "irregular_loss_fraction", 0.0, 1.0, "",
                                  "irregular: a link losing more than this share of the autopilot's position "
                                  "stream (over its last 2 s) is irregular too: it loses setpoints as well "
                                  "(1: never)"),
    "velocity_gain_1_s": _f("float", "velocity_gain_1_s", 0.1, 10.0, "1/s",
                            "velocity setpoints: the plan's velocity plus this times its position error"),
}


def budget_config(values: dict[str, Any]) -> BudgetConfig:
    """The validated [budget] table as a ``BudgetConfig``."""
    return BudgetConfig(**values)


@dataclass(frozen=True, slots=True)
class WindowFigures:
    """One judged window: steps, overruns, missed setpoint slots, detections, their median latency (s) and
    the detection's busy fraction."""

    ticks: int
    overruns: int
    missed_slots: int
    detections: int
    detection_latency_s: float
    detection_duty: float

    def describe(self) -> str:
        lat = f"{1e3 * self.detection_latency_s:.0f} ms" if math.isfinite(self.detection_latency_s) else "-"
        return (f"{self.overruns}/{self.ticks} ticks overran, {self.missed_slots} setpoint slots missed, "
                f"detection {lat} ({self.detections}, duty {self.detection_duty:.2f})")


@dataclass(frozen=True, slots=True)
class LevelChange:
    t_s: float
    level: int
    from_level: int
    why: str
    window: WindowFigures            # the window judged

    def event(self) -> str:
        """The guidance log's event line."""
        if self.level == 0:
            return f"degraded: left, normal again: {self.why}"
        shed = "loop at the setpoint rate, ROI only, fewer T_A searches"
        if self.level >= 2:
            shed += f", a detection every {detect_every(self.level)} frames at most"
        return f"degraded: level {self.level} ({shed}): {self.why}"


def detect_every(level: int) -> int:
    """At ``level``, a detection every this many frames at most."""
    return max(1, level)


def shed_tick(now_s: float, last_step_s: float, level: int, setpoint_period_s: float,
              loop_period_s: float) -> bool:
    """Degraded (level >= 1): the loop steps at the setpoint rate; a tick less than a setpoint period (less
    half a loop period: the tick that is due, not the one after) after the last step run is given up."""
    return level >= 1 and now_s - last_step_s < setpoint_period_s - 0.5 * loop_period_s


def missed_slots(intervals_s: list[float], slot_s: float) -> int:
    """Setpoint slots missed by these send intervals (an interval of n slots misses n - 1)."""
    return sum(max(0, round(dt / slot_s) - 1) for dt in intervals_s)


def next_detection_s(started_s: float, finished_s: float, level: int, frame_period_s: float) -> float:
    """The earliest start of the next detection at ``level``: every ``detect_every(level)`` frames at most,
    and the detector busy at most ``1 / detect_every(level)`` of the time."""
    k = detect_every(level)
    if k <= 1:
        return -math.inf
    # half a frame early: the k-th frame after, not the one after that
    return started_s + k * max(finished_s - started_s, frame_period_s) - 0.5 * frame_period_s


@dataclass
class BudgetGovernor:
    """The level, from what the loop observes (see the module doc). Feed ``on_tick`` every loop tick
    (stepped or shed), ``on_setpoint`` per setpoint sent, ``on_detection`` per finished detection; ``update``
    returns a ``LevelChange`` when the level changes."""

    config: BudgetConfig
    loop_period_s: float
    setpoint_period_s: float
    level: int = 0
    changes: list[LevelChange] = field(default_factory=list)
    _window_start_s: float = math.nan
    _last_tick_s: float = math.nan
    _last_setpoint_s: float = math.nan
    _ticks: int = 0
    _overruns: int = 0
    _sp_intervals: list[float] = field(default_factory=list)
    _det: list[tuple[float, float]] = field(default_factory=list)
    _raised_s: float = -math.inf
    _headroom_since_s: float | None = None
    _recover_factor: float = 1.0
    _last_down_s: float = -math.inf
    last_window: WindowFigures | None = None

    def on_tick(self, now_s: float) -> None:
        if math.isfinite(self._last_tick_s) and \
                now_s - self._last_tick_s > self.config.overrun_periods * self.loop_period_s:
            self._overruns += 1
        self._last_tick_s = now_s
        self._ticks += 1
        if not math.isfinite(self._window_start_s):
            self._window_start_s = now_s

    def on_setpoint(self, t_s: float) -> None:
        if math.isfinite(self._last_setpoint_s):
            self._sp_intervals.append(t_s - self._last_setpoint_s)
        self._last_setpoint_s = t_s

    def on_detection(self, started_s: float, finished_s: float) -> None:
        self._det.append((started_s, finished_s))

    def _figures(self, now_s: float) -> WindowFigures:
        span = max(now_s - self._window_start_s, 1e-9)
        lat = [b - a for a, b in self._det]
        busy = sum(lat)
        missed = missed_slots(self._sp_intervals, self.setpoint_period_s)
        return WindowFigures(self._ticks, self._overruns, missed, len(lat),
                             statistics.median(lat) if lat else math.nan, busy / span)

    def update(self, now_s: float) -> LevelChange | None:
        """At the end of each window: judge it, maybe change the level."""
        c = self.config
        if not math.isfinite(self._window_start_s) or now_s - self._window_start_s < c.window_s:
            return None
        w = self._figures(now_s)
        self.last_window = w
        self._window_start_s, self._ticks, self._overruns = now_s, 0, 0
        self._sp_intervals, self._det = [], []
        behind = (w.overruns > c.max_overrun_fraction * w.ticks or w.missed_slots > c.max_missed_slots
                  or w.detection_latency_s > c.max_detection_latency_s)
        if behind:
            self._headroom_since_s = None
            # settle after a raise (its effect shows a window later); none after a step down: it failed
            if self.level < c.max_level and now_s - self._raised_s >= c.settle_s - 1e-9:
                if now_s - self._last_down_s < c.recover_s * self._recover_factor:
                    self._recover_factor = min(8.0, 2.0 * self._recover_factor)   # it flapped
                return self._change(now_s, self.level + 1, "behind: " + w.describe(), w)
            return None
        # one level down the detection would run this much more often
        duty_down = w.detection_duty * detect_every(self.level) / detect_every(self.level - 1)
        if self.level == 0 or w.overruns or w.missed_slots or duty_down > c.max_detection_duty:
            self._headroom_since_s = None
            return None
        if self._headroom_since_s is None:
            self._headroom_since_s = now_s - c.window_s
        if now_s - self._headroom_since_s >= c.recover_s * self._recover_factor - 1e-9:
            self._last_down_s = now_s
            return self._change(now_s, self.level - 1, "headroom: " + w.describe(), w)
        return None

    def _change(self, now_s: float, level: int, why: str, w: WindowFigures) -> LevelChange:
        ch = LevelChange(now_s, level, self.level, why, w)
        if level > self.level:
            self._raised_s = now_s
        self.level, self._headroom_since_s = level, None
        self.changes.append(ch)
        return ch

    @property
    def degraded_s(self) -> list[tuple[float, float]]:
        """The spans (start, end; end NaN: still degraded) spent above level 0."""
        spans: list[tuple[float, float]] = []
        start: float | None = None
        for ch in self.changes:
            if ch.from_level == 0 and ch.level > 0:
                start = ch.t_s
            elif ch.level == 0 and start is not None:
                spans.append((start, ch.t_s))
                start = None
        if start is not None:
            spans.append((start, math.nan))
        return spans
