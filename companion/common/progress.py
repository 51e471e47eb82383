"""One self-overwriting progress line on a terminal (``\\r``), silent when the stream is not a TTY (logs,
pipes, CI). Pure formatting in ``progress_text``; ``ProgressLine`` is the thin writer."""

from __future__ import annotations

import sys
from typing import TextIO


def _f(x: float | None, unit: str, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f} {unit}"


def progress_text(
    t_s: float, mode: str, distance_m: float | None, height_m: float | None, autopilot_mode: str | None = None
) -> str:
    """'[  12.3 s] searching   distance 23.4 m  height 18.0 m  autopilot OFFBOARD'."""
    text = f"[{t_s:6.1f} s] {mode:<10s} distance {_f(distance_m, 'm'):>8s}  height {_f(height_m, 'm'):>7s}"
    if autopilot_mode:
        text += f"  autopilot {autopilot_mode}"
    return text


class ProgressLine:
    def __init__(self, stream: TextIO | None = None, min_period_s: float = 0.2) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_period_s = min_period_s
        self._last_t = -1e9
        self._width = 0

    def update(self, now_s: float, text: str) -> None:
        if not self.enabled or now_s - self._last_t < self.min_period_s:
            return
        self._last_t = now_s
        pad = max(0, self._width - len(text))
        self._width = len(text)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()

    def done(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
