"""Land detector from the state estimate only.

The radar measures the distance to whatever is below: the roof of a moving platform or the ground.
So horizontal speed is NOT a criterion (a vehicle latched to a moving roof moves with it). Landed means:
small height above the surface, that height not changing (vehicle and surface move together vertically)
and no climb intended (the commander passes ``climb_intended``), all held for ``hold_s``.

When the radar is out of range (NaN height) the detector falls back on the estimated altitude above home
(``-z``), i.e. it can only detect a landing on the ground at home level.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from sitl.types import EstimatedState


@dataclass(frozen=True, slots=True)
class LandDetectorConfig:
    max_height_m: float = 0.12          # height above surface below which we may be landed
    takeoff_height_m: float = 0.20      # hysteresis: above this we are airborne at once
    max_height_rate_m_s: float = 0.25   # |d height / dt| must stay below this
    hold_s: float = 0.3                 # all conditions true this long -> landed
    rate_window_s: float = 0.25         # height rate: least-squares slope over this window (radar noise
    #                                     0.01 m at 50 Hz gives a slope noise of ~0.03 m/s)


class LandDetector:
    """``update(now_s, est, climb_intended=False) -> landed``. Starts landed (on the ground)."""

    def __init__(self, config: LandDetectorConfig | None = None, *, landed: bool = True) -> None:
        self.config = config or LandDetectorConfig()
        self._landed = landed
        self._since_s: float | None = None
        self._window: deque[tuple[float, float]] = deque()
        self._rate_m_s = 0.0

    @property
    def landed(self) -> bool:
        return self._landed

    @property
    def height_rate_m_s(self) -> float:
        return self._rate_m_s

    def reset(self, landed: bool) -> None:
        self._landed = landed
        self._since_s = None
        self._window.clear()
        self._rate_m_s = 0.0

    @staticmethod
    def height_m(est: EstimatedState) -> float:
        h = est.height_above_surface_m
        if h is not None and math.isfinite(h):
            return float(h)
        return -float(est.position_ned_m[2])   # fallback: altitude above home

    def update(self, now_s: float, est: EstimatedState, climb_intended: bool = False) -> bool:
        c = self.config
        h = self.height_m(est)
        if not math.isfinite(h):
            return self._landed
        w = self._window
        if w and now_s < w[-1][0]:
            w.clear()
        w.append((now_s, h))
        while w and now_s - w[0][0] > c.rate_window_s:
            w.popleft()
        self._rate_m_s = self._slope()
        window_full = now_s - w[0][0] >= 0.8 * c.rate_window_s

        if self._landed:
            if h > c.takeoff_height_m:
                self._landed = False
                self._since_s = None
            return self._landed

        ok = (window_full and h < c.max_height_m and abs(self._rate_m_s) < c.max_height_rate_m_s
              and not climb_intended)
        if not ok:
            self._since_s = None
        elif self._since_s is None:
            self._since_s = now_s
        elif now_s - self._since_s >= c.hold_s:
            self._landed = True
            self._since_s = None
        return self._landed

    def _slope(self) -> float:
        w = self._window
        n = len(w)
        if n < 2:
            return 0.0
        mt = sum(t for t, _ in w) / n
        mh = sum(h for _, h in w) / n
        stt = sum((t - mt) ** 2 for t, _ in w)
        if stt <= 0.0:
            return 0.0
        return sum((t - mt) * (h - mh) for t, h in w) / stt
