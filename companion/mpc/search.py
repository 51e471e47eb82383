"""The T_A search: choose the time-to-go by ``J(T) + W_A T^2`` (docs/planner.md, "Choice of T_A").

Stages, in the order a replan that does not just track its committed touchdown runs them: the
bracket ``[T_lo, T_hi]`` (time-optimal bound and robust eq. 12), the committed time re-solved
(``keep``), slips to a little later if it became infeasible, then either a downhill ``shorten`` from
the committed time or a fresh golden-section search with a ladder up to ``N far_h_max``, and last the
relaxed initial acceleration. Every candidate is one :meth:`TimeGrid.solve`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.mpc.config import MpcConfig
from companion.mpc.core import Candidate
from companion.mpc.grid import TimeGrid
from companion.mpc.time_optimal import TimeOptimalError, time_optimal_bound
from companion.mpc.types import (
    FloatArray,
    PlannerMode,
    PlanStatus,
    PlatformPrediction,
    VehicleKinematics,
)

GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
SLIP_FACTORS = (1.05, 1.12, 1.25, 1.4)   # committed T infeasible: try these later touchdowns first
RELAX_FACTORS = (0.5, 0.0)               # no T feasible: scale the initial acceleration by these


def relative_state(vehicle: VehicleKinematics, platform: PlatformPrediction, t_s: float,
                   a_max: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Vehicle minus platform at ``t_s``: position m, velocity m/s, acceleration (vehicle's within a_max)."""
    pp, vp = platform.predict(t_s)
    acc = np.clip(vehicle.acceleration_m_s2, -a_max, a_max) - platform.acceleration_m_s2
    return vehicle.position_m - pp, vehicle.velocity_m_s - vp, acc


def eq12_time_to_go(rel_pos_m: FloatArray, rel_vel_m_s: FloatArray, config: MpcConfig) -> float:
    """Robust eq. 12: ``T = |P_r| / (V_r . e_r)``, s (``P_r``, ``V_r`` = vehicle minus platform).

    A closing speed below ``min_closing_speed_m_s`` (receding platform, zero relative velocity) is
    replaced by that speed; a distance below ``min_distance_m`` gives ``N h_min``. The result is
    clamped to ``[N h_min, t_go_max_s]``. Non-finite input gives NaN.
    """
    if not (np.all(np.isfinite(rel_pos_m)) and np.all(np.isfinite(rel_vel_m_s))):
        return math.nan
    dist = float(np.linalg.norm(rel_pos_m))
    if dist < config.min_distance_m:
        return config.t_go_min_s
    closing = -float(np.dot(rel_vel_m_s, rel_pos_m)) / dist
    t = dist / max(closing, config.min_closing_speed_m_s)
    return min(max(t, config.t_go_min_s), config.t_go_max_s)


def search_lower_bound(rel_p: FloatArray, rel_v: FloatArray, rel_a: FloatArray,
                       config: MpcConfig, platform_velocity_m_s: FloatArray | None = None
                       ) -> tuple[float, float]:
    """``(T*, T_lo)`` from the relative state: the jerk-limited time-optimal bound to the touchdown
    state (with the platform's velocity given: the vehicle's top speed per horizontal axis too) and the
    search's lower end ``T_lo = max((1 + t_go_margin) T*, N h_min)``.

    Raises ``TimeOptimalError`` if ruckig fails.
    """
    v_target = np.zeros(3)
    v_target[config.up_axis] = -config.touchdown_vertical_speed_m_s
    vel_range = None
    if platform_velocity_m_s is not None:
        v_lim = np.full(3, 1.0e4)
        v_lim[[ax for ax in range(3) if ax != config.up_axis]] = config.max_speed_m_s
        vp = np.asarray(platform_velocity_m_s, dtype=float)
        vel_range = (-v_lim - vp, v_lim - vp)
    t_star = time_optimal_bound(rel_p, rel_v, rel_a, config.a_max_m_s2, config.j_max_m_s3, v_target,
                                vel_range)
    return t_star, max(t_star * (1.0 + config.t_go_margin), config.t_go_min_s)


class Evaluator:
    """Search objective ``T -> J(T) + W_A T^2`` (loose-tolerance search QPs), remembering the best.

    A shorter touchdown needs a faster plan: once a T's per-axis plan was too fast for the speed disc
    (solved again in the track frame, ``Candidate.track``), shorter T of this search go to the track frame
    at once (``PlannerCore.solve``'s ``track_first``: one QP each instead of two)."""

    def __init__(self, grid: TimeGrid, t_s: float, vehicle: VehicleKinematics,
                 platform: PlatformPrediction, mode: PlannerMode, wide: bool = False) -> None:
        self.grid, self.t_s, self.vehicle, self.platform = grid, t_s, vehicle, platform
        self.mode, self.wide = mode, wide
        self.best: Candidate | None = None
        self.n_eval = 0
        self._too_fast_up_to_s = -math.inf     # the longest T whose per-axis plan was too fast

    def __call__(self, t_go: float) -> float:
        c = self.grid.solve(self.t_s, t_go, self.vehicle, self.platform, self.mode, True, wide=self.wide,
                            track_first=t_go <= self._too_fast_up_to_s)
        if c.track is not None and not self.wide:
            self._too_fast_up_to_s = max(self._too_fast_up_to_s, t_go)
        self.n_eval += 1
        if c.status is PlanStatus.SOLVED and (self.best is None or c.objective < self.best.objective):
            self.best = c
        return c.objective


def golden_section(ev: Evaluator, lo: float, hi: float, max_evaluations: int) -> Candidate | None:
    """Golden-section search of J(T) + W_A T^2 on [lo, hi]; infeasible T cost +inf."""
    a, b = lo, hi
    if b - a < 1e-6:
        ev(a)
        return ev.best
    c, d = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
    fc, fd = ev(c), ev(d)
    while ev.n_eval < max_evaluations:
        # ties (both infeasible) move up: infeasibility lives at short T.
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - GOLDEN * (b - a)
            fc = ev(c)
        else:
            a, c, fc = c, d, fd
            d = a + GOLDEN * (b - a)
            fd = ev(d)
    return ev.best


LADDER_BISECTIONS = 3     # the ladder's first feasible T brought to within 1/8 of its last step


def golden_then_ladder(ev: Evaluator, lo: float, hi: float, t_far_max_s: float,
                       max_evaluations: int) -> Candidate | None:
    """A fresh search: golden section on ``[lo, max(hi, lo)]``, then, if nothing there is feasible,
    the last-resort ladder (doubling T) up to ``t_far_max_s``."""
    best = golden_section(ev, lo, max(hi, lo), max_evaluations)
    t_try = max(hi, lo)
    while best is None and t_try < t_far_max_s:
        t_prev, t_try = t_try, min(2.0 * t_try, t_far_max_s)
        ev(t_try)
        best = ev.best
        if best is not None:
            # the doubling overshoots the earliest feasible T by up to 2x, and a plan given all that time
            # uses it (accelerating lazily, it falls back and stays at the ladder's top): bisect back
            a, b = t_prev, t_try
            for _ in range(LADDER_BISECTIONS):
                m = 0.5 * (a + b)
                if math.isfinite(ev(m)):
                    b = m
                else:
                    a = m
            best = ev.best
    return best


def shorten(ev: Evaluator, keep: Candidate, lo: float, config: MpcConfig) -> Candidate:
    """Downhill search from the committed T towards ``lo`` (loose-tolerance solves).

    One probe ``T_keep (1 - search_step)``; if it does not beat ``T_keep`` by the hysteresis
    the committed time stays (2 solves in all, the common case). Otherwise the step grows by the
    golden ratio until the criterion rises (or ``lo``), then one parabolic step refines the
    bracket; at most ``search_evaluations`` solves.
    """
    cfg = config
    f_keep = keep.objective
    t_keep = keep.t_go_s
    if t_keep - lo < 1e-6:
        return keep
    step = max(cfg.search_step * t_keep, 1e-4)
    pts = [(t_keep, f_keep)]
    t1 = max(lo, t_keep - step)
    f1 = ev(t1)
    if not f1 < f_keep * (1.0 - cfg.search_hysteresis):
        return keep
    pts.append((t1, f1))
    while ev.n_eval < cfg.search_evaluations and pts[-1][0] > lo + 1e-9:
        (ta, _), (tb, fb) = pts[-2], pts[-1]
        tn = max(lo, tb - (1.0 + 1.0 / GOLDEN) * (ta - tb))
        fn = ev(tn)
        pts.append((tn, fn))
        if not fn < fb:
            break
    if ev.n_eval < cfg.search_evaluations and len(pts) >= 3:
        (t0, f0), (t1_, f1_), (t2, f2) = pts[-3], pts[-2], pts[-1]
        if math.isfinite(f0) and math.isfinite(f1_) and math.isfinite(f2) and f1_ <= min(f0, f2):
            num = (t1_ - t0) ** 2 * (f1_ - f2) - (t1_ - t2) ** 2 * (f1_ - f0)
            den = (t1_ - t0) * (f1_ - f2) - (t1_ - t2) * (f1_ - f0)
            if abs(den) > 1e-300:
                tp = t1_ - 0.5 * num / den
                if min(t0, t2) < tp < max(t0, t2) and abs(tp - t1_) > 1e-6:
                    ev(tp)
    best = ev.best
    if best is None or not best.objective < f_keep * (1.0 - cfg.search_hysteresis):
        return keep
    return best


@dataclass(frozen=True)
class SearchOutcome:
    """Result of one T_A search.

    Attributes
    ----------
    best : Candidate or None
        The chosen (solved) candidate, None if no T was feasible.
    n_solves : int
        QP solves the search made.
    searched : bool
        False if there was no bracket to search (the time-optimal bound failed or lies beyond
        ``t_far_max_s``): nothing was solved.
    status : PlanStatus
        SOLVED with ``best``, otherwise the failure to report.
    t_go_s : float
        The time-to-go to report: ``best``'s; on failure ``T_lo`` (``T*`` if that is beyond reach, NaN
        without a bound).
    """

    best: Candidate | None
    n_solves: int
    searched: bool
    status: PlanStatus
    t_go_s: float


class TouchdownSearch:
    """The T_A search stages over one time grid (no state between replans)."""

    def __init__(self, config: MpcConfig, grid: TimeGrid) -> None:
        self.config = config
        self._grid = grid

    def run(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction, mode: PlannerMode,
            tracked_t_go_s: float | None, failed_tracking: Candidate | None,
            wide: bool = False) -> SearchOutcome:
        """Search T_A for this replan (``wide``: every new candidate's, ``PlannerCore.solve``).

        Parameters
        ----------
        tracked_t_go_s : float or None
            The committed time-to-go (None: no plan yet).
        failed_tracking : Candidate or None
            This replan's tracking solve of the committed time if it was made (and failed); else None
            and the search re-solves the committed time itself.
        """
        cfg, grid = self.config, self._grid
        tracked = tracked_t_go_s
        rel_p, rel_v, rel_a = relative_state(vehicle, platform, t_s, cfg.a_max_m_s2)
        try:
            t_star, t_lo = search_lower_bound(rel_p, rel_v, rel_a, cfg, platform.predict(t_s)[1])
        except TimeOptimalError:
            return SearchOutcome(None, 0, False, PlanStatus.SOLVER_ERROR, math.nan)
        if t_lo > grid.t_far_max_s:
            return SearchOutcome(None, 0, False, PlanStatus.INFEASIBLE, t_star)
        t12 = eq12_time_to_go(rel_p, rel_v, cfg)
        t_hi = min(grid.t_max_s, cfg.search_upper_factor * max(t12, t_lo))
        n_solves = 0
        reachable = tracked is not None and tracked <= grid.t_far_max_s
        keep: Candidate | None = None
        if tracked is not None and failed_tracking is None and reachable:
            keep = grid.solve(t_s, tracked, vehicle, platform, mode, wide=wide)
            n_solves += 1
            if keep.status is not PlanStatus.SOLVED:
                keep = None
        ev = Evaluator(grid, t_s, vehicle, platform, mode, wide)
        if keep is None and tracked is not None and reachable:
            slipped, n = self._slip(t_s, tracked, vehicle, platform, mode, wide)
            n_solves += n
            if slipped is not None:
                return SearchOutcome(slipped, n_solves, True, PlanStatus.SOLVED, slipped.t_go_s)
        best: Candidate | None
        if keep is not None:
            # the committed touchdown is feasible: only a shorter one may replace it
            best = shorten(ev, keep, t_lo, cfg)
        else:
            best = golden_then_ladder(ev, t_lo, t_hi, grid.t_far_max_s, cfg.search_evaluations)
        n_solves += ev.n_eval
        if best is None and np.any(vehicle.acceleration_m_s2 != 0.0):
            best, n = self._relax(t_s, vehicle, platform, mode, t_hi, wide)
            n_solves += n
        if best is None:
            status = failed_tracking.status if failed_tracking is not None else PlanStatus.INFEASIBLE
            return SearchOutcome(None, n_solves, True, status, t_lo)
        return SearchOutcome(best, n_solves, True, PlanStatus.SOLVED, best.t_go_s)

    def _slip(self, t_s: float, tracked: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
              mode: PlannerMode, wide: bool) -> tuple[Candidate | None, int]:
        """The committed touchdown became infeasible (a lagged state, a new prediction): move it a
        little later rather than re-choosing T from scratch, which jumps the plan by seconds."""
        n_solves = 0
        for factor in SLIP_FACTORS:
            t_slip = min(tracked * factor, self._grid.t_far_max_s)
            c = self._grid.solve(t_s, t_slip, vehicle, platform, mode, wide=wide)
            n_solves += 1
            if c.status is PlanStatus.SOLVED:
                return c, n_solves
        return None, n_solves

    def _relax(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
               mode: PlannerMode, t_hi: float, wide: bool) -> tuple[Candidate | None, int]:
        """No T feasible: a lagged/noisy plan acceleration can make every T infeasible, so search
        again from half of it, then from zero acceleration."""
        n_solves = 0
        for factor in RELAX_FACTORS:
            relaxed = VehicleKinematics(vehicle.position_m, vehicle.velocity_m_s,
                                        factor * vehicle.acceleration_m_s2)
            best, n = self._fresh(t_s, relaxed, platform, mode, t_hi, wide)
            n_solves += n
            if best is not None:
                return best, n_solves
        return None, n_solves

    def _fresh(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
               mode: PlannerMode, t_hi: float, wide: bool) -> tuple[Candidate | None, int]:
        """Golden-section search on ``[T_lo(vehicle), t_hi]`` then the ladder up to ``t_far_max_s``."""
        rel_p, rel_v, rel_a = relative_state(vehicle, platform, t_s, self.config.a_max_m_s2)
        try:
            _, t_lo = search_lower_bound(rel_p, rel_v, rel_a, self.config, platform.predict(t_s)[1])
        except TimeOptimalError:
            return None, 0
        if t_lo > self._grid.t_far_max_s:
            return None, 0
        ev = Evaluator(self._grid, t_s, vehicle, platform, mode, wide)
        best = golden_then_ladder(ev, t_lo, t_hi, self._grid.t_far_max_s, self.config.search_evaluations)
        return best, ev.n_eval
