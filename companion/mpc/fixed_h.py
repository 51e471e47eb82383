"""The fixed-sampling-time baseline planner (docs/planner.md, "Fixed sampling time").

``FixedStepPlanner`` is a ``LandingPlanner`` over a ``FixedStepGrid`` (same model, constraints,
objectives, T_A criterion and search; only the grid differs), plus the benchmarks' forced solve at a
given time-to-go.
"""

from __future__ import annotations

import math
import time

from companion.mpc.config import MpcConfig
from companion.mpc.grid import FixedStepGrid
from companion.mpc.planner import LandingPlanner, inputs_finite
from companion.mpc.types import (
    Plan,
    PlannerMode,
    PlanResult,
    PlanStatus,
    PlatformPrediction,
    VehicleKinematics,
)


class FixedStepPlanner:
    """Baseline: the landing planner with a constant sampling time.

    Knots every ``h_s`` and the touchdown on a grid point, ``T_A = k_f h_s`` with ``k_f <= n_knots``
    (shrinking horizon).

    Parameters
    ----------
    config : MpcConfig
        Limits, weights, T_A range and OSQP settings, as for the variable-h planner
        (``horizon_steps`` only sets the weights' time reference and the knot-sum normalisation).
    h_s : float
        Fixed sampling time, s, > 0.
    n_knots : int
        Number of intervals; the horizon covers ``n_knots * h_s`` (the longest T_A it can choose).
    """

    def __init__(self, config: MpcConfig, h_s: float, n_knots: int) -> None:
        self._grid = FixedStepGrid(config, h_s, n_knots)
        self._planner = LandingPlanner(config, grid=self._grid)
        self.config = config
        self.h_s = self._grid.h_s
        self.n_knots = self._grid.n_knots

    @property
    def last_valid_plan(self) -> Plan | None:
        """The most recent plan that passed validation (None before the first)."""
        return self._planner.last_valid_plan

    def reset(self) -> None:
        """Forget the last plan and the committed touchdown time."""
        self._planner.reset()
        self._grid.clear_memo()

    def plan(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
             mode: PlannerMode, t_go_s: float | None = None, cautious: bool = False) -> PlanResult:
        """Replan with fixed h (never raises on bad numbers). ``cautious`` is accepted for the interface
        and changes nothing: the baseline keeps one set of cores and flies its config's
        ``track_frame_candidates`` throughout.

        Without ``t_go_s``: :meth:`LandingPlanner.plan` (T_A search, tracking of the committed
        touchdown, slips, final approach) with every candidate T on the grid. ``t_go_s`` (benchmarks)
        forces one solve with the touchdown at knot ``ceil(t_go_s / h)``; beyond ``n_knots`` the terminal
        equality is replaced by the terminal cost (``fixed_terminal_weight``).
        """
        self._grid.clear_memo()
        if t_go_s is None:
            return self._planner.plan(t_s, vehicle, platform, mode, cautious=cautious)
        t_start = time.perf_counter()
        last = self._planner.last_valid_plan
        if not (inputs_finite(t_s, vehicle, platform) and math.isfinite(t_go_s)):
            return PlanResult(PlanStatus.INVALID_INPUT, last, time.perf_counter() - t_start, 0, math.nan,
                              self.h_s)
        k_term = int(math.ceil(t_go_s / self.h_s - 1e-9))
        if k_term < 1:
            return PlanResult(PlanStatus.FINAL_APPROACH, last, time.perf_counter() - t_start, 0, t_go_s,
                              self.h_s)
        cand = self._grid.solve_knot(t_s, k_term, vehicle, platform, mode)
        if cand.status is PlanStatus.SOLVED and cand.plan is not None:
            self._planner.commit(cand.plan)
            return PlanResult(PlanStatus.SOLVED, cand.plan, time.perf_counter() - t_start, cand.iterations,
                              t_go_s, self.h_s, False, 1)
        return PlanResult(cand.status, last, time.perf_counter() - t_start, cand.iterations, t_go_s,
                          self.h_s, False, 1)
