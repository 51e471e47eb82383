"""The one clock abstraction.

Every core takes time as an argument; whoever drives the loop owns a ``Clock``. ``WallClock`` is used
in real time (``sitl run``, ``companion run``), ``SimClock`` in lockstep, where the simulator advances
time explicitly. ``time.monotonic`` is read here and nowhere else.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Monotonic seconds since the clock's epoch."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Block (wall clock) or advance (sim clock) until ``now() >= t_s``."""
        ...


class WallClock:
    """Monotonic wall time, in seconds since construction."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t_s: float) -> None:
        dt = t_s - self.now()
        if dt > 0:
            time.sleep(dt)


class SimClock:
    """Simulated time; only ``advance``/``set``/``sleep_until`` move it."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t = float(t0_s)

    def now(self) -> float:
        return self._t

    def set(self, t_s: float) -> None:
        if t_s < self._t:
            raise ValueError(f"SimClock cannot go backwards: {t_s} < {self._t}")
        self._t = float(t_s)

    def advance(self, dt_s: float) -> None:
        self.set(self._t + dt_s)

    def sleep_until(self, t_s: float) -> None:
        if t_s > self._t:
            self._t = float(t_s)


def unix_time_s() -> float:
    """Calendar time for MAVLink signing timestamps and log names only (never for control)."""
    return time.time()
