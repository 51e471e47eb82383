"""One run loop for every way the companion runs, and the one typed outcome of a flight.

``run_loop(pacer, tasks, end)`` steps ``tasks`` on the pacer's ticks until ``end`` returns a value. The pacer
is what differs: ``WallPacer`` sleeps to a fixed period on the wall clock (``sitl fly --realtime``, the
service, the demo); lockstep's pacer steps the simulation one physics tick and reads its clock
(``sitl.harness.lockstep``). The tasks and the end condition are the same code in all of them.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, TypeVar

from companion.common.clock import Clock
from companion.guidance.procedures import ABORT_LOITER_AFTER_S
from companion.mission.modes import MissionMode

E = TypeVar("E")


class FlightEnd(enum.Enum):
    """How a flight ended (the strings are those of reports and flight logs)."""

    TOUCHDOWN = "touchdown"                  # on the roof (settled, or the mission's ENDING)
    LANDED_OFF_ROOF = "landed_on_ground"     # on the ground beside the platform
    CRASHED = "crashed"
    ABORTED = "aborted"                      # ABORT: climbed clear, holding
    TIMEOUT = "timeout"                      # the scenario's duration ran out
    SITL_EXITED = "sitl_exited"              # real time: the SITL process stopped
    HELD = "held"                            # service: the operator's hold (PX4 Hold)
    RESET = "reset"                          # service: the mission was reset
    INTERRUPTED = "interrupted"              # service: stopped during a flight


def mission_end(mode: MissionMode, time_in_mode_s: float) -> FlightEnd | None:
    """The end the mission itself declares: ENDING (on the roof), or ABORT once the vehicle has climbed
    clear (``ABORT_LOITER_AFTER_S``, when the guidance hands it to PX4's Hold)."""
    if mode is MissionMode.ENDING:
        return FlightEnd.TOUCHDOWN
    if mode is MissionMode.ABORT and time_in_mode_s > ABORT_LOITER_AFTER_S:
        return FlightEnd.ABORTED
    return None


@dataclass(frozen=True, slots=True)
class Tick:
    index: int          # 1, 2, ... (the first tick is 1)
    now_s: float


class Pacer(Protocol):
    def next_tick(self) -> Tick: ...


class WallPacer:
    """Ticks every ``period_s`` of ``clock`` (the first at once); after a stall longer than ``max_lag_s``
    (a suspended process) it does not try to catch up."""

    def __init__(self, clock: Clock, period_s: float, max_lag_s: float = 0.5) -> None:
        self.clock, self.period_s, self.max_lag_s = clock, period_s, max_lag_s
        self._index = 0
        self._next_s: float | None = None

    def next_tick(self) -> Tick:
        if self._next_s is None:
            self._next_s = self.clock.now()
        else:
            self._next_s += self.period_s
            now = self.clock.now()
            if self._next_s < now - self.max_lag_s:
                self._next_s = now
            self.clock.sleep_until(self._next_s)
        self._index += 1
        return Tick(self._index, self.clock.now())


@dataclass(frozen=True)
class Every:
    """A task stepped on every ``n``-th tick (n = 1: every tick), with the tick's time."""

    n: int
    step: Callable[[float], object]


def run_loop(pacer: Pacer, tasks: Sequence[Every], end: Callable[[Tick], E | None]) -> E:
    """Step ``tasks`` in order on each tick, then ask ``end``; return its first non-None answer."""
    while True:
        tick = pacer.next_tick()
        for t in tasks:
            if tick.index % t.n == 0:
                t.step(tick.now_s)
        out = end(tick)
        if out is not None:
            return out
