"""The one run loop (companion/runloop.py): task order and rates, the end condition, the wall pacer's period
and its no-catch-up rule, and the mission's own end."""

from __future__ import annotations

import math

from companion.common.clock import SimClock
from companion.guidance.procedures import ABORT_LOITER_AFTER_S
from companion.mission.modes import MissionMode
from companion.runloop import Every, FlightEnd, Tick, WallPacer, mission_end, run_loop


class ListPacer:
    def __init__(self, n: int) -> None:
        self.n, self.i = n, 0

    def next_tick(self) -> Tick:
        self.i += 1
        return Tick(self.i, 0.1 * self.i)


def test_tasks_run_in_order_at_their_rates_until_the_end_answers() -> None:
    seen: list[tuple[str, float]] = []
    pacer = ListPacer(100)
    tasks = [Every(1, lambda t: seen.append(("a", t))), Every(3, lambda t: seen.append(("b", t)))]
    out = run_loop(pacer, tasks, lambda tick: FlightEnd.TIMEOUT if tick.index == 6 else None)
    assert out is FlightEnd.TIMEOUT and pacer.i == 6
    assert [k for k, _ in seen] == ["a", "a", "a", "b", "a", "a", "a", "b"]
    assert [t for k, t in seen if k == "b"] == [0.30000000000000004, 0.6000000000000001]


class StepClock(SimClock):
    """A sim clock whose sleep advances it (what a wall clock does), and counts the sleeps."""

    def __init__(self) -> None:
        super().__init__()
        self.sleeps = 0

    def sleep_until(self, t_s: float) -> None:
        self.sleeps += 1
        if t_s > self.now():
            self.set(t_s)


def test_the_wall_pacer_ticks_at_its_period_and_does_not_catch_up_after_a_stall() -> None:
    clock = StepClock()
    pacer = WallPacer(clock, 0.01, max_lag_s=0.5)
    ticks = [pacer.next_tick() for _ in range(3)]
    assert [t.index for t in ticks] == [1, 2, 3]
    assert [round(t.now_s, 9) for t in ticks] == [0.0, 0.01, 0.02]
    clock.set(5.0)                                  # a stall (suspended process)
    t = pacer.next_tick()
    assert t.now_s == 5.0
    assert round(pacer.next_tick().now_s, 9) == 5.01   # from the stall on, not 0.04, 0.05, ...


def test_the_mission_ends_in_ending_and_after_the_abort_climb() -> None:
    assert mission_end(MissionMode.ENDING, 0.0) is FlightEnd.TOUCHDOWN
    assert mission_end(MissionMode.ABORT, ABORT_LOITER_AFTER_S) is None
    assert mission_end(MissionMode.ABORT, ABORT_LOITER_AFTER_S + 0.01) is FlightEnd.ABORTED
    assert mission_end(MissionMode.LANDING, math.inf) is None
    assert {e.value for e in FlightEnd} >= {"touchdown", "landed_on_ground", "crashed", "aborted", "timeout"}
