"""Time grids: how a candidate time-to-go becomes one QP (its sampling time, terminal knot and core).

The variable-h planner and the fixed-h baseline differ only here (docs/planner.md, "Fixed sampling
time"): ``VariableStepGrid`` stretches N knots over any T (``h = T/N``); ``FixedStepGrid`` keeps ``h``
and puts the touchdown on the nearest knot (``T = k_f h``, shrinking horizon).
"""

from __future__ import annotations

import math
from typing import Protocol

from companion.mpc.config import MpcConfig, MpcConfigError
from companion.mpc.core import Candidate, PlannerCore
from companion.mpc.types import PlannerMode, PlatformPrediction, VehicleKinematics


class TimeGrid(Protocol):
    """What the T_A search and the planner need from a grid."""

    t_max_s: float          # the T_A search's upper end, s
    t_far_max_s: float      # the last-resort ladder's, s

    def solve(self, t_s: float, t_go_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
              mode: PlannerMode, search: bool = False, wide: bool = False,
              track_first: bool = False) -> Candidate:
        """One QP (3 axes) at time-to-go ``t_go_s`` (``wide``, ``track_first``: ``PlannerCore.solve``'s)."""
        ...

    def h_of(self, t_go_s: float) -> float:
        """The sampling time a plan with time-to-go ``t_go_s`` has, s."""
        ...


class VariableStepGrid:
    """The paper's grid: N knots, ``h = T/N`` (one core of N knots)."""

    def __init__(self, config: MpcConfig) -> None:
        self.config = config
        self.core = PlannerCore(config, config.horizon_steps, velocity_rows_every_knot=True,
                                weight_h_ref_s=config.weight_reference_h_s)
        self.core.build_search_instances()
        self.t_max_s = config.t_go_max_s
        self.t_far_max_s = config.t_go_far_max_s

    def solve(self, t_s: float, t_go_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
              mode: PlannerMode, search: bool = False, wide: bool = False,
              track_first: bool = False) -> Candidate:
        """One QP (3 axes) at time-to-go ``t_go_s``: ``h = T/N``, N knots."""
        n = self.config.horizon_steps
        return self.core.solve(t_s, t_go_s / n, n, vehicle, platform, mode, search=search, wide=wide,
                               track_first=track_first)

    def h_of(self, t_go_s: float) -> float:
        """``T/N``, s."""
        return t_go_s / self.config.horizon_steps


class FixedStepGrid:
    """Constant ``h_s``, touchdown on a knot ``k_f = round(T/h) <= n_knots``.

    Each solve runs on the smallest of the cores of ``n_knots, n_knots/2, ...`` (down to N) knots that
    holds ``k_f``: a 200-knot QP with 190 idle knots would cost the baseline for nothing. Solves are
    memoised per replan (the search's candidates are rounded to the grid, a knot already solved is not
    solved again); the owner clears the memo at every replan.
    """

    def __init__(self, config: MpcConfig, h_s: float, n_knots: int) -> None:
        if not (math.isfinite(h_s) and h_s > 0 and n_knots >= 2):
            raise MpcConfigError("FixedStepPlanner: h_s > 0 and n_knots >= 2 required")
        self.config = config
        self.h_s = float(h_s)
        self.n_knots = int(n_knots)
        sizes = [self.n_knots]
        while (sizes[-1] + 1) // 2 >= max(config.horizon_steps, 2):
            sizes.append((sizes[-1] + 1) // 2)
        self._cores = [PlannerCore(config, m, velocity_rows_every_knot=True,
                                   weight_h_ref_s=config.weight_reference_h_s, fixed_h_s=self.h_s)
                       for m in sorted(sizes)]
        for core in self._cores:
            core.build_search_instances()
        horizon = self.n_knots * self.h_s
        self.t_max_s = min(config.t_go_max_s, horizon)
        self.t_far_max_s = min(config.t_go_far_max_s, horizon)
        self._memo: dict[tuple[object, ...], Candidate] = {}

    def clear_memo(self) -> None:
        """Forget this replan's solves (the state and prediction change between replans)."""
        self._memo = {}

    def knot_of(self, t_go_s: float) -> int:
        """The terminal knot of time-to-go ``t_go_s``: the nearest grid point, 1..n_knots."""
        return min(max(1, int(round(t_go_s / self.h_s))), self.n_knots)

    def solve(self, t_s: float, t_go_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
              mode: PlannerMode, search: bool = False, wide: bool = False,
              track_first: bool = False) -> Candidate:
        """One QP (3 axes) with the touchdown at the grid point nearest ``t_go_s`` (memoised)."""
        k = self.knot_of(t_go_s)
        key = (k, mode, search, wide, track_first, vehicle.position_m.tobytes(),
               vehicle.velocity_m_s.tobytes(), vehicle.acceleration_m_s2.tobytes())
        hit = self._memo.get(key)
        if hit is None:
            core = next(c for c in self._cores if c.n_knots >= k)
            hit = core.solve(t_s, self.h_s, k, vehicle, platform, mode, search=search, wide=wide,
                             track_first=track_first)
            self._memo[key] = hit
        return hit

    def solve_knot(self, t_s: float, k_term: int, vehicle: VehicleKinematics, platform: PlatformPrediction,
                   mode: PlannerMode) -> Candidate:
        """One QP with the touchdown at knot ``k_term`` >= 1; beyond ``n_knots``: the terminal cost."""
        core = next((c for c in self._cores if c.n_knots >= k_term), self._cores[-1])
        return core.solve(t_s, self.h_s, k_term, vehicle, platform, mode)

    def h_of(self, t_go_s: float) -> float:
        """``h_s`` whatever the time-to-go, s."""
        return self.h_s
