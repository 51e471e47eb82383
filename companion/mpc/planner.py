"""The landing planner: replans from the current state, tracking a committed touchdown time.

``LandingPlanner`` composes a time grid (the QP cores, :mod:`companion.mpc.grid`) and the T_A search
(:mod:`companion.mpc.search`) and keeps the state between replans: the last valid plan, whose end is
the committed touchdown, its mode and the re-search counter. Behaviour: docs/planner.md.
"""

from __future__ import annotations

import dataclasses
import math
import time

from companion.mpc.config import MpcConfig
from companion.mpc.core import Candidate
from companion.mpc.grid import TimeGrid, VariableStepGrid
from companion.mpc.search import TouchdownSearch
from companion.mpc.track_frame import TrackFrame
from companion.mpc.types import (
    Plan,
    PlannerMode,
    PlanResult,
    PlanStatus,
    PlatformPrediction,
    VehicleKinematics,
)


def inputs_finite(t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction) -> bool:
    """True if the time, the vehicle state and the platform estimate are all finite."""
    return math.isfinite(t_s) and vehicle.is_finite() and platform.is_finite()


class LandingPlanner:
    """Landing MPC with the T_A choice; by default the paper's variable sampling time (h = T_A / N).

    Parameters
    ----------
    config : MpcConfig
    grid : TimeGrid, optional
        How a time-to-go becomes a QP; default ``VariableStepGrid(config)``. The fixed-h baseline
        passes a ``FixedStepGrid`` (see :class:`companion.mpc.fixed_h.FixedStepPlanner`).
    """

    def __init__(self, config: MpcConfig, grid: TimeGrid | None = None) -> None:
        self.config = config
        self._grid: TimeGrid = grid if grid is not None else VariableStepGrid(config)
        # ``plan(cautious=True)``: the same planner with track_frame_candidates "fallback" (its own QP cores;
        # the committed touchdown, kept here, carries over)
        self._normal = (self._grid, TouchdownSearch(config, self._grid))
        self._cautious = self._normal
        if grid is None and config.track_frame_candidates != "fallback":
            careful = dataclasses.replace(config, track_frame_candidates="fallback")
            g = VariableStepGrid(careful)
            self._cautious = (g, TouchdownSearch(careful, g))
        self._last_plan: Plan | None = None
        self._last_mode: PlannerMode | None = None
        self._replans_since_search = 0
        self._track: TrackFrame | None = None     # the frame the committed plan was solved in
        self._wide = False      # this landing's searches: eq. 14's boxes in the track frame (core.solve)

    @property
    def last_valid_plan(self) -> Plan | None:
        """The most recent plan that passed validation (None before the first)."""
        return self._last_plan

    @property
    def committed_track(self) -> TrackFrame | None:
        """The track frame the committed plan was solved in (None: the planner's own frame)."""
        return self._track

    def commit(self, plan: Plan) -> None:
        """Make ``plan`` the last valid plan (its end the committed touchdown) without a replan's mode
        bookkeeping: for a plan solved outside :meth:`plan` (the fixed-h baseline's forced solves)."""
        self._last_plan = plan
        self._track = None

    def reset(self) -> None:
        """Forget the last plan and the committed touchdown time."""
        self._last_plan = None
        self._last_mode = None
        self._track = None
        self._wide = False

    def solve_at(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
                 mode: PlannerMode, t_go_s: float) -> PlanResult:
        """One QP at a given time-to-go (no T_A choice); updates ``last_valid_plan`` if solved.

        Parameters
        ----------
        t_s : float
            Absolute time of the current state, s.
        vehicle, platform, mode
            As in :meth:`plan`.
        t_go_s : float
            Time-to-go, s; on the default grid h = t_go_s / N (no clamping to [h_min, h_max]).
        """
        t_start = time.perf_counter()
        if not inputs_finite(t_s, vehicle, platform) or not (math.isfinite(t_go_s) and t_go_s > 0):
            return self._fail(PlanStatus.INVALID_INPUT, t_start, 0, math.nan)
        cand = self._grid.solve(t_s, t_go_s, vehicle, platform, mode)
        return self._finish(cand, t_start, searched=False, n_solves=1)

    def plan(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
             mode: PlannerMode, cautious: bool = False) -> PlanResult:
        """Replan from the current state (never raises on bad numbers: see ``PlanStatus``).

        Tracks the committed touchdown time between re-searches (every ``search_every_n_replans``, or
        when it became infeasible) and stops replanning close to touchdown (``FINAL_APPROACH``).
        ``cautious``: this replan with ``track_frame_candidates = "fallback"`` whatever the config says
        (the guidance asks it while the setpoint link is irregular: a plan at the acceleration limits leaves
        a vehicle flying stale setpoints no tilt to catch up with).

        Parameters
        ----------
        t_s : float
            Absolute time of ``vehicle``'s state, s.
        vehicle : VehicleKinematics
            Current vehicle position/velocity/acceleration, caller's frame.
        platform : PlatformPrediction
            Platform estimate and prediction.
        mode : PlannerMode

        Returns
        -------
        PlanResult
        """
        t_start = time.perf_counter()
        cfg = self.config
        grid, search = self._cautious if cautious else self._normal
        if not inputs_finite(t_s, vehicle, platform):
            return self._fail(PlanStatus.INVALID_INPUT, t_start, 0, math.nan)
        last = self._last_plan
        tracked: float | None = None
        if last is not None:
            # the committed touchdown time survives a mode switch (SEARCHING -> LANDING)
            tracked = last.t_end_s - t_s
            if tracked < cfg.t_go_final_s:
                return PlanResult(PlanStatus.FINAL_APPROACH, last, time.perf_counter() - t_start, 0,
                                  tracked, self._grid.h_of(tracked))
        n_solves = 0
        tracking: Candidate | None = None
        if self._last_mode is not mode:
            # mode switch: keep flying the committed touchdown time with the new objective (a re-search
            # here would re-choose T_A under a different J and jump the plan)
            self._replans_since_search = 0
        due = tracked is None or self._replans_since_search + 1 >= cfg.search_every_n_replans
        if tracked is not None and not due:
            # a committed track-frame plan's next one is too fast for the per-axis box as well
            tracking = grid.solve(t_s, tracked, vehicle, platform, mode, wide=self._wide,
                                  track_first=self._track is not None)
            n_solves = 1
            if tracking.status is PlanStatus.SOLVED:
                self._replans_since_search += 1
                return self._finish(tracking, t_start, searched=False, n_solves=n_solves)
        wide = self._wide
        found = search.run(t_s, vehicle, platform, mode, tracked, tracking, wide)
        if found.searched and not wide and (found.best is None or found.best.t_go_s > grid.t_max_s):
            # nothing in the search's bracket (at most the last-resort ladder's long plans) within the
            # per-axis speed box (track_frame_candidates "all": or the track frame's boxes inside their
            # discs): the too-fast candidates in the track frame with eq. 14's boxes turned too, the better
            # of the two; those for this landing from then on if chosen (its committed plans would be too
            # fast for the box; a chase near the top speed needs all the along-track acceleration)
            alt = search.run(t_s, vehicle, platform, mode, tracked, tracking, True)
            total = found.n_solves + alt.n_solves
            if found.best is None or (alt.best is not None and alt.best.objective < found.best.objective):
                found, self._wide = alt, alt.best is not None
            found = dataclasses.replace(found, n_solves=total)
        if not found.searched:      # no bracket to search: nothing solved, nothing counted
            return self._fail(found.status, t_start, 0, found.t_go_s)
        self._replans_since_search = 0
        n_solves += found.n_solves
        if found.best is not None:
            return self._finish(found.best, t_start, searched=True, n_solves=n_solves)
        if last is not None and tracked is not None and tracked < cfg.late_fallback_t_go_s:
            # a second or two before touchdown: fly the committed plan out rather than fail
            return PlanResult(PlanStatus.FINAL_APPROACH, last, time.perf_counter() - t_start, 0,
                              tracked, self._grid.h_of(tracked), True, n_solves)
        return self._fail(found.status, t_start, 0, found.t_go_s, searched=True, n_solves=n_solves)

    def _finish(self, cand: Candidate, t_start: float, searched: bool, n_solves: int) -> PlanResult:
        if cand.status is PlanStatus.SOLVED and cand.plan is not None:
            self._last_plan = cand.plan
            self._last_mode = cand.plan.mode
            self._track = cand.track
            return PlanResult(PlanStatus.SOLVED, cand.plan, time.perf_counter() - t_start, cand.iterations,
                              cand.t_go_s, self._grid.h_of(cand.t_go_s), searched, n_solves)
        return self._fail(cand.status, t_start, cand.iterations, cand.t_go_s, searched, n_solves)

    def _fail(self, status: PlanStatus, t_start: float, iterations: int, t_go: float,
              searched: bool = False, n_solves: int = 0) -> PlanResult:
        h = self._grid.h_of(t_go) if math.isfinite(t_go) else math.nan
        return PlanResult(status, self._last_plan, time.perf_counter() - t_start, iterations,
                          t_go, h, searched, n_solves)
