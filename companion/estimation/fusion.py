"""Platform estimate from vision AND DGPS, with outlier gating and out-of-order arrival (pure core).

Built on ``PlatformKalmanFilter`` (constant-acceleration model, latency-compensated): DGPS fixes
(position + velocity, ~10 Hz) go through its ``update`` (6-dof gate, re-initialisation after repeated
rejections), vision fixes (position only, ~30 Hz, per-fix std) through ``update_position`` (3-dof gate,
never re-initialises: a decoy seen for many frames must not reset the state).

Frame: the caller's (scenario/ENU). The estimate is referenced to the vehicle's own local frame,
which is what the planner needs: a vision fix is ``vehicle position + relative``, so it carries the
vehicle's GPS error *coherently with the vehicle*; the DGPS fix is absolute, so relative to the vehicle it
is off by that error. ``dgps_position_std_m`` is therefore "2 cm + the vehicle GPS error" (default
0.3 m per axis), and vision dominates at close range.

Out of order: the two sources have different latencies (vision one frame, DGPS ~50 ms + radio), so a
fix may arrive measured *before* the state time. Every fused fix is kept for ``replay_window_s`` with a
snapshot of the filter before it; a late fix rewinds to the snapshot at its time and the later fixes are
replayed in time order. A fix older than the window is rejected (``rejected_too_old``).

Statistics per source are final outcomes (a replay can change an earlier verdict); they are committed
when a fix leaves the replay window and reported as committed + in-window.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

from companion.estimation.platform_kf import (
    CHI2_3DOF_P9999,
    FusionStatus,
    PlatformEstimate,
    PlatformKalmanFilter,
    PlatformKfConfig,
    PlatformMeasurement,
)


class FusionError(ValueError):
    """Invalid fusion configuration."""


class Source(Enum):
    VISION = "vision"
    DGPS = "dgps"


@dataclass(frozen=True, slots=True)
class FusionConfig:
    """dgps_position_std_m: DGPS position 1-sigma per axis as seen from the vehicle (m): the platform's 2 cm
    plus the vehicle's own GPS error; dgps_velocity_std_m_s: DGPS velocity 1-sigma (m/s);
    kf: the underlying filter's tuning (its position/velocity noise are overridden by the two above);
    vision_gate_chi2: 3-dof gate of vision fixes; vision_min_std_m: floor of a vision fix's std (m): what
    the geometry cannot see, the pairing with the vehicle pose (5 ms at 3 m/s is 1.5 cm) and its attitude;
    vision_initial_velocity_std_m_s: velocity prior when vision initialises the filter (m/s);
    replay_window_s: how far back a late fix can still be fused (s);
    vision_timeout_s: vision counts as "active" this long after its last accepted fix (s)."""

    dgps_position_std_m: float = 0.3
    dgps_velocity_std_m_s: float = 0.05
    kf: PlatformKfConfig = field(default_factory=PlatformKfConfig)
    vision_gate_chi2: float = CHI2_3DOF_P9999
    vision_min_std_m: float = 0.03
    vision_initial_velocity_std_m_s: float = 3.0
    replay_window_s: float = 0.5
    vision_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("dgps_position_std_m", "dgps_velocity_std_m_s", "vision_gate_chi2", "vision_min_std_m",
                     "vision_initial_velocity_std_m_s", "vision_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise FusionError(f"FusionConfig.{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.replay_window_s) and self.replay_window_s >= 0.0):
            raise FusionError(f"FusionConfig.replay_window_s must be >= 0, got {self.replay_window_s!r}")


@dataclass(frozen=True, slots=True)
class SourceStats:
    """Per-source outcome counts since construction; ``last_*_s``: measurement time (s) of the newest
    received / accepted fix (NaN: none). ``rejected_out_of_order``: refused by the filter (e.g. a DGPS fix
    at exactly the state time); ``rejected_too_old``: older than the replay window."""

    received: int
    fused: int
    rejected_outlier: int
    rejected_nonfinite: int
    rejected_out_of_order: int
    rejected_too_old: int
    reinitialisations: int
    last_received_s: float
    last_fused_s: float

    @property
    def rejected(self) -> int:
        return (self.rejected_outlier + self.rejected_nonfinite + self.rejected_out_of_order
                + self.rejected_too_old)


@dataclass(frozen=True, slots=True)
class FusionStats:
    vision: SourceStats
    dgps: SourceStats
    replays: int

    @property
    def vision_fixes(self) -> int:
        return self.vision.fused

    @property
    def dgps_fixes(self) -> int:
        return self.dgps.fused

    @property
    def vision_rejected(self) -> int:
        return self.vision.rejected

    @property
    def dgps_rejected(self) -> int:
        return self.dgps.rejected


@dataclass(slots=True)
class _Entry:
    t_s: float
    seq: int
    source: Source
    position_m: tuple[float, float, float]
    payload: tuple[float, float, float]      # DGPS velocity (m/s) or vision std (m)
    before: PlatformKalmanFilter             # filter state before this entry was applied
    status: FusionStatus = FusionStatus.REJECTED_NONFINITE


_FUSED_LIKE = (FusionStatus.FUSED, FusionStatus.INITIALISED, FusionStatus.REINITIALISED)


class _Counter:
    def __init__(self) -> None:
        self.received = 0
        self.by_status: dict[FusionStatus, int] = {}
        self.too_old = 0
        self.last_received_s = math.nan
        self.last_fused_s = math.nan


class PlatformFusion:
    """Vision + DGPS platform filter. Pure: every call takes its times; nothing reads a clock."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = c = config if config is not None else FusionConfig()
        kfc = c.kf
        self._kf_config = PlatformKfConfig(
            jerk_psd_m2_s5=kfc.jerk_psd_m2_s5, vertical_jerk_psd_m2_s5=kfc.vertical_jerk_psd_m2_s5,
            position_noise_std_m=c.dgps_position_std_m, velocity_noise_std_m_s=c.dgps_velocity_std_m_s,
            initial_acceleration_std_m_s2=kfc.initial_acceleration_std_m_s2, gate_chi2=kfc.gate_chi2,
            max_consecutive_rejections=kfc.max_consecutive_rejections,
            max_extrapolation_s=kfc.max_extrapolation_s, min_turn_speed_m_s=kfc.min_turn_speed_m_s,
            max_turn_rate_rad_s=kfc.max_turn_rate_rad_s,
            turn_uses_tangential_acceleration=kfc.turn_uses_tangential_acceleration)
        self.kf = PlatformKalmanFilter(self._kf_config)
        self._window: list[_Entry] = []
        self._keys: list[tuple[float, int, int]] = []
        self._seq = 0
        self._replays = 0
        self._committed = {Source.VISION: _Counter(), Source.DGPS: _Counter()}

    # ------------------------------------------------------------------ inputs
    def add_dgps(self, measured_at_s: float, position_m: Sequence[float],
                 velocity_m_s: Sequence[float]) -> FusionStatus:
        """A platform DGPS fix (position m, velocity m/s, caller's frame) measured at ``measured_at_s``."""
        return self._add(Source.DGPS, measured_at_s, position_m, velocity_m_s)

    def add_vision(self, measured_at_s: float, position_m: Sequence[float],
                   std_m: Sequence[float]) -> FusionStatus:
        """A vision fix of the platform (marker) position (m) with per-axis 1-sigma (m), at the exposure."""
        floor = self.config.vision_min_std_m
        std = tuple(max(floor, float(s)) if math.isfinite(float(s)) else math.nan for s in std_m)
        return self._add(Source.VISION, measured_at_s, position_m, std)

    def _add(self, source: Source, t_s: float, pos: Sequence[float],
             payload: Sequence[float]) -> FusionStatus:
        cnt = self._committed[source]
        cnt.received += 1
        p3 = _t3(pos)
        q3 = _t3(payload)
        if not (math.isfinite(t_s) and p3 is not None and q3 is not None):
            nf = FusionStatus.REJECTED_NONFINITE
            cnt.by_status[nf] = cnt.by_status.get(nf, 0) + 1
            return FusionStatus.REJECTED_NONFINITE
        if not math.isfinite(cnt.last_received_s) or t_s > cnt.last_received_s:
            cnt.last_received_s = float(t_s)
        self._seq += 1
        # at equal times DGPS goes first: the filter refuses a DGPS fix at the state time, while a
        # position-only fix at the state time is fused (lockstep clocks make such ties common)
        key = (float(t_s), 0 if source is Source.DGPS else 1, self._seq)
        state_t = self.kf.state_time_s
        if not self._window or key > self._keys[-1]:
            if state_t is not None and t_s < state_t:   # only when the window is empty
                cnt.too_old += 1
                return FusionStatus.REJECTED_OUT_OF_ORDER
            entry = _Entry(key[0], key[2], source, p3, q3, self.kf.copy())
            entry.status = self._apply(entry)
            self._window.append(entry)
            self._keys.append(key)
            self._expire(t_s)
            return entry.status
        if t_s < self._window[0].t_s:
            cnt.too_old += 1
            return FusionStatus.REJECTED_OUT_OF_ORDER
        # late fix inside the window: rewind and replay
        i = bisect.bisect_right(self._keys, key)
        self.kf = self._window[i].before.copy()
        entry = _Entry(key[0], key[2], source, p3, q3, self.kf.copy())
        self._window.insert(i, entry)
        self._keys.insert(i, key)
        self._replays += 1
        for j in range(i, len(self._window)):
            e = self._window[j]
            if j > i:
                e.before = self.kf.copy()
            e.status = self._apply(e)
        return entry.status

    def _apply(self, e: _Entry) -> FusionStatus:
        if e.source is Source.DGPS:
            return self.kf.update(PlatformMeasurement(e.t_s, e.position_m, e.payload))
        c = self.config
        return self.kf.update_position(e.t_s, e.position_m, e.payload, gate_chi2=c.vision_gate_chi2,
                                       initial_velocity_std_m_s=c.vision_initial_velocity_std_m_s)

    def _expire(self, newest_s: float) -> None:
        horizon = newest_s - self.config.replay_window_s
        n = 0
        while n < len(self._window) - 1 and self._window[n].t_s < horizon:
            self._commit(self._window[n])
            n += 1
        if n:
            del self._window[:n], self._keys[:n]

    def _commit(self, e: _Entry) -> None:
        cnt = self._committed[e.source]
        cnt.by_status[e.status] = cnt.by_status.get(e.status, 0) + 1
        if e.status in _FUSED_LIKE and not (math.isfinite(cnt.last_fused_s) and cnt.last_fused_s >= e.t_s):
            cnt.last_fused_s = e.t_s

    # ------------------------------------------------------------------ outputs
    def estimate(self, t_s: float) -> PlatformEstimate:
        """Platform estimate at ``t_s`` (s); the filter is not modified (``PlatformKalmanFilter.predict``)."""
        return self.kf.predict(t_s)

    def vision_active(self, t_s: float) -> bool:
        """True while the newest accepted vision fix is at most ``vision_timeout_s`` old at ``t_s``."""
        last = self._last_fused_s(Source.VISION)
        return math.isfinite(last) and t_s - last <= self.config.vision_timeout_s

    def _last_fused_s(self, source: Source) -> float:
        """``stats``' last_fused_s of one source, without building the stats (called every loop step)."""
        last = self._committed[source].last_fused_s
        for e in self._window:
            if e.source is source and e.status in _FUSED_LIKE and not (math.isfinite(last) and last >= e.t_s):
                last = e.t_s
        return last

    @property
    def stats(self) -> FusionStats:
        return FusionStats(self._source_stats(Source.VISION), self._source_stats(Source.DGPS), self._replays)

    def _source_stats(self, source: Source) -> SourceStats:
        cnt = self._committed[source]
        by = dict(cnt.by_status)
        for e in self._window:
            if e.source is source:
                by[e.status] = by.get(e.status, 0) + 1
        last_fused = self._last_fused_s(source)
        g = by.get
        return SourceStats(
            received=cnt.received,
            fused=g(FusionStatus.FUSED, 0) + g(FusionStatus.INITIALISED, 0),
            rejected_outlier=g(FusionStatus.REJECTED_OUTLIER, 0),
            rejected_nonfinite=g(FusionStatus.REJECTED_NONFINITE, 0),
            rejected_out_of_order=g(FusionStatus.REJECTED_OUT_OF_ORDER, 0),
            rejected_too_old=cnt.too_old,
            reinitialisations=g(FusionStatus.REINITIALISED, 0),
            last_received_s=cnt.last_received_s,
            last_fused_s=last_fused,
        )


def _t3(v: Sequence[float]) -> tuple[float, float, float] | None:
    try:
        if len(v) != 3:
            return None
        out = (float(v[0]), float(v[1]), float(v[2]))
    except (TypeError, ValueError):
        return None
    return out if all(math.isfinite(x) for x in out) else None
