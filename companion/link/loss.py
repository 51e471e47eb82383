"""How much of a telemetry stream the link loses, read from the stream's own timeline.

A link that loses the autopilot's telemetry loses the companion's setpoints too (a radio, a Wi-Fi or a
congested UDP link loses both ways), and a position setpoint lost is one the autopilot holds while the
vehicle flies past it. The companion cannot see its own setpoints lost; it can see the gaps in the
samples the autopilot stamps at a steady rate. Only samples the link has *accepted* (plausible values, a
timestamp on the autopilot's clock) are counted, and only those newer than the newest so far: garbage,
duplicates, late and replayed frames move nothing (a count of MAVLink sequence-number gaps moved with
every frame merely claiming the autopilot's ids).

Pure: ``StreamLossMeter.note`` takes the sample's remote timestamp; ``fraction`` is the estimated share
of the stream's samples lost over the last ``window_s`` of the remote clock.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from itertools import pairwise

# a gap longer than this is the stream stopped and started again (a reconfigured stream, the autopilot's
# link restarted), not samples lost on the way
MAX_GAP_S = 1.0


class StreamLossMeter:
    """Samples of one stream, by their remote timestamps: the nominal interval is the median interval of
    the window (right while under about half the samples are lost: beyond that the estimate is low but
    still large), and a gap of ``k`` nominal intervals lost ``k - 1`` samples."""

    def __init__(self, window_s: float = 2.0, min_intervals: int = 10, restart_samples: int = 5) -> None:
        """min_intervals: fewer in the window estimate nothing (0.0); restart_samples: this many samples in a
        row older than the newest are the remote clock restarted (the autopilot rebooted), and the meter
        starts again from them."""
        self.window_s = window_s
        self.min_intervals = min_intervals
        self.restart_samples = restart_samples
        self._t: deque[float] = deque()
        self._older = 0
        self.fraction = 0.0

    def reset(self) -> None:
        self._t.clear()
        self._older = 0
        self.fraction = 0.0

    def note(self, remote_s: float) -> None:
        """One accepted sample's timestamp (s on the remote clock)."""
        if not math.isfinite(remote_s):
            return
        t = self._t
        if t and remote_s <= t[-1]:
            self._older += 1
            if self._older < self.restart_samples:
                return                       # a duplicate, a late or a replayed sample
            self.reset()
        self._older = 0
        t.append(remote_s)
        while remote_s - t[0] > self.window_s:
            t.popleft()
        self.fraction = self._estimate()

    def _estimate(self) -> float:
        t = self._t
        dts = [b - a for a, b in pairwise(t) if b - a <= MAX_GAP_S]
        if len(dts) < self.min_intervals:
            return 0.0
        nominal = statistics.median(dts)
        lost = sum(max(0, round(dt / nominal) - 1) for dt in dts)
        return lost / (lost + len(dts))
