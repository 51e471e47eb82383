"""Landing MPC with variable sampling time (paper §4.3, eq. 6-15), solved with OSQP.

Frame and state
---------------
The planner works in whatever right-handed frame the caller uses (the companion uses scenario/ENU,
z up; ``MpcConfig.up_axis`` names the up index). It plans the vehicle's **absolute** triple
integrator (per axis ``[p, v, a]``, jerk input, exact ZOH, eq. 9-10), but the QP variables are the
vehicle's position and velocity **relative to the platform's predicted trajectory** sampled at the
knots (plus the vehicle's own acceleration and jerk). The prediction comes from
``PlatformPrediction.predict(t_s)``: a caller-supplied callback (e.g. a turning platform's
estimator) or, by default, the constant-acceleration model. Any mismatch between the predicted
trajectory and a triple integrator enters only as known "defects" on the right-hand side of the
dynamics rows, so the dynamics stay exact for any prediction and the objectives of eq. 11/13 become
diagonal with zero linear term. Terminal condition: relative position 0 and relative velocity
``(0, 0, -touchdown_vertical_speed_m_s)`` (up axis) at T_A; the terminal acceleration is free
(penalised horizontally by W_L in LANDING) unless ``terminal_acceleration_free=False``, in which
case it equals the platform's current acceleration estimate.

Constraints (eq. 14): ``|a(k)| <= a_max`` for k = 1..N, ``|j(k)| <= j_max`` for k = 0..N-1 per axis;
altitude floor at k = 1..N-1 in both modes, relative to the *predicted* touchdown point:
``z(k) - z_platform(t_k) >= min(c_max, v_d tau_k)`` with ``tau_k`` the time-to-go at knot k (descent
corridor, ``MpcConfig.descent_corridor_*``; the paper's ``z(k+1) > h_p`` is the special case
``c_max = 0``), lowered to the vehicle's current height where it is already below the corridor. The
terminal knot sits on the roof by the terminal equality. The initial acceleration is clipped to
``a_max`` (a noisy estimate above the limit would otherwise make every QP infeasible).
Acceleration is piecewise linear under ZOH jerk, so node limits hold between nodes; position is
cubic, so the altitude floor may be dipped between nodes by at most ``j_max h^3 / 72``-order amounts.

Numerics
--------
Horizon-normalised, per-axis length-scaled units: time unit ``theta = N h`` (= T_A; the
fixed-step baseline uses its own ``theta = k_f h`` = T_A, see below), so ``tau = t/theta`` and the
QP's ``Ad, Bd = discretize(1/N)`` are constants: the constraint matrix never changes. Per axis a length unit
``L_ax`` = the size of that axis' manoeuvre (``max(|e_p0|, T|e_v0|, T^2(|a0|+|a_p|)/2, T|v_td|)``,
floored) gives ``p^ = e_p/L``, ``v^ = e_v T/L``, ``a^ = a T^2/L``, ``j^ = j T^3/L``: every row of
the QP is O(1) over the whole approach, so one absolute/relative OSQP tolerance (1e-3) means the
same thing at T = 8 s and at T = 0.2 s, and the warm start of the previous replan stays good.
The objectives are homogeneous of degree 2 in L and the axes are decoupled, so the per-axis L does
not change the minimiser.

**Constant P.** In these units the eq. 11 weights are h-free (Q_A on ``p^``, the jerk
regularisation ``r_a`` on ``j^``). For eq. 13 the QP uses *time-scaled* weights: Q_L,pos,
``Q_L,vel (h/h_ref)^2``, ``R_L (h/h_ref)^6``, ``W_L (h/h_ref)^4`` with ``h_ref =
weight_reference_h_s``; in horizon units they are the constants ``Q_L,vel/T_ref^2``,
``R_L/T_ref^6``, ``W_L/T_ref^4`` (``T_ref = N h_ref``), so ``P`` is set once per mode and never
refactorised. Equivalence: at ``h = h_ref`` the QP is exactly eq. 13 with the configured weights; at
other h it is eq. 13 of the trajectory *shape* (the cost of a time-scaled trajectory is
scale-invariant), so a replan with a shorter T_A keeps the character of the previous plan. The T_A
criterion (below) still evaluates eq. 13 with the configured physical weights on each candidate.

**No polish.** OSQP runs without polishing (tolerance 1e-3). The returned plan is the exact ZOH
integration of the QP jerk from the true initial state after (i) a minimum slack-weighted-norm jerk
correction that puts the terminal position/velocity (and pinned acceleration) exactly on target
without moving saturated intervals, alternated with (ii) an acceleration repair (knot accelerations
clipped, jerk re-derived), then clipped to j_max and checked cheaply (finite, |a| <= a_max, floor,
terminal error). Limits are tightened by ``bound_margin`` (0.3 %) inside the QP to absorb the ADMM
tolerance. Only if this check fails is the QP re-solved once at ``eps_retry`` with polish.
Per replan only the preallocated ``l``/``u`` arrays are rewritten in place and handed to the
compiled OSQP model (no per-replan allocation of the big arrays, no wrapper checks).

Choice of T_A (the interpretation of W_A T_A^2)
-----------------------------------------------
With N fixed the QP cost ``J(T)`` of eq. 11 (a sum over the N+1 knots) *decreases* as the time-to-go
T grows (a longer horizon lets the relative position shrink within fewer knots), while
``W_A T^2`` grows: T_A is chosen by a **golden-section search** of ``J(T) + W_A T^2`` over
``T in [T_lo, T_hi]``, one QP solve (3 axes) per candidate, infeasible T costing +inf.
``T_lo = max((1 + t_go_margin) ruckig T*, N h_min)`` (the physical jerk/acceleration-limited bound) and
``T_hi = min(N h_max, search_upper_factor * max(T_12, T_lo))`` where ``T_12`` is the paper's
eq. 12 estimate ``|P_r| / (V_r . e_r)`` made robust: ``|P_r| < min_distance_m`` gives ``N h_min``,
a closing speed below ``min_closing_speed_m_s`` (platform receding, zero relative velocity) uses
that speed instead. The same criterion is used in LANDING mode with eq. 13's J (eq. 13 itself has
no time term and would otherwise push T to N h_max).

Budget: the search solves run on their own OSQP instances (so the tracking solve keeps its warm
start). A fresh search (first plan, mode change, or the committed time became infeasible) is a
golden-section search of at most ``search_evaluations`` solves on ``[T_lo, T_hi]``. A periodic
re-search (every ``search_every_n_replans`` replans) starts at the committed, tracked time
``T_A = t_end_prev - t`` and only looks *shorter*: one downhill probe at ``T (1 - search_step)``;
if it does not beat the tracked T by ``search_hysteresis`` the committed time stays (2 solves, the
common case), otherwise the step grows by the golden ratio until the criterion rises, then one
parabolic step. Re-optimising a free final time with this time-inconsistent knot-sum cost would
otherwise tend to procrastinate; hence h decreases monotonically during an approach. The
committed touchdown time survives a SEARCHING -> LANDING switch (the first LANDING replan tracks it;
no re-search at the switch). When the tracked T falls below ``max(N h_min, final_approach_t_go_s)``
the planner stops replanning (status ``FINAL_APPROACH``) and the caller flies out the last plan (the
paper's "no new trajectory below a threshold"): replanning a fraction of a second before touchdown
from a noisy/lagged state mostly finds the committed time infeasible and restarts the search with a
longer T (the vehicle then hovers above the roof, T_go stuck near 1 s).

Interpolation (eq. 15)
----------------------
``Plan.sample`` defaults to the **exact** ZOH polynomial (cubic position, quadratic velocity,
linear acceleration inside an interval), which is smooth and keeps pos/vel/acc mutually
consistent; ``InterpolationMethod.LINEAR`` is the paper's eq. 15 (knot-to-knot linear
interpolation of each of p, v, a). After the end of the plan ``sample`` extrapolates at the
terminal velocity with zero acceleration; before ``t0_s`` it returns the first knot.

Fixed sampling time (baseline)
------------------------------
:class:`FixedStepPlanner` is the benchmark baseline of issue 3: the same planner with h held
constant. Same model (exact-ZOH triple integrator relative to the same prediction), constraints
(a/j limits, descent corridor, speed limit), terminal conditions (relative position 0, touchdown
speed, LANDING's pinned terminal acceleration), objectives (eq. 11 with r_a, eq. 13 with W_L and
the settling knots) and T_A criterion and search (:meth:`LandingPlanner.plan` itself: golden
section, tracking of the committed touchdown, re-search, slips, final approach). The only
difference is the grid: knots every ``h`` and the touchdown on a knot, ``T_A = k_f h`` with
``k_f = round(T/h) <= n_knots`` (shrinking horizon; knots after ``k_f`` carry no cost and no jerk).

Choice of h and horizon (``GuidanceConfig.fixed_h_s``/``fixed_h_knots``): **h = 0.1 s and
200 knots.** h is the replan period (DGPS fixes at 10 Hz trigger the replans), so a committed
touchdown stays on the grid from one replan to the next; 200 knots make ``n_knots h = 20 s =
N h_max``, the whole T_A range the variable-h planner searches (Sim A's first T_A is 13.4 s), so
the fixed-h horizon never has to drop the rendezvous. The variable-h planner covers the same
range with N = 20 knots, h = 0.67 s at Sim A's first plan down to 0.02 s near touchdown; a fixed h
cannot be both, so its QP has up to 10x the knots (that is the comparison). A coarser fixed h
with 20 knots (h = 1 s) would leave a single knot for the last second.

Numerics, the same as the variable-h planner's: the QP time unit is the time-to-go of each
solve, ``theta = k_f h`` (so ``step = 1/k_f``; the values of ``A`` change with ``k_f``, its
sparsity does not: one OSQP ``update(Px, Ax)`` per new ``k_f``, and ``k_f`` changes every replan
on a shrinking horizon anyway); the horizon-unit weights are the variable-h planner's
(``T_ref = N h_ref``), i.e. the same eq. 11/13 of the trajectory *shape*; the T_A criterion's
knot sums are normalised to N knots (x ``N/k_f``, both are Riemann sums of the same integral),
so that J(T) + W_A T^2 trades the same quantities at every T. Each solve runs on the smallest of
QPs of ``n_knots, n_knots/2, ...`` (down to N) knots that holds ``k_f``.

Why the earlier fixed-h baseline aborted in closed loop (measured, Sim A seed 1): it had no T_A
choice and committed to ``max(T_12, T*)`` = 20 s (eq. 12 clamped at N h_max) beyond its 15 s
horizon, so it flew the terminal-cost fallback, which planned 19.6 m/s (INFEASIBLE: above
``max_speed_m_s``); and its QP time unit was ``10 h`` = 1 s instead of T_A, which made the
SEARCHING jerk regularisation ``(T/1 s)^6`` = 10^6-10^7 times weaker (T = 10-20 s) than the variable-h one: a
nearly bang-bang, degenerate QP that ADMM solved only to centimetres (polish failed), so after the
terminal correction its plans dipped 1-10 mm under the descent corridor (the validation allows
1 mm) and came back INACCURATE; it also had the terminal acceleration unpinned and W_L capped at 1.
Five failed replans in a row: ABORT at t = 2.4 s.

``plan(..., t_go_s=T)`` (benchmarks) forces one solve with the touchdown at knot ``ceil(T/h)``;
beyond ``n_knots`` the terminal equality is replaced by a terminal cost on relative position and
velocity (``fixed_terminal_weight``), a receding-horizon approach that cannot see touchdown.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.mpc.discretize import zoh_state
from companion.mpc.qp import LandingQp, OsqpSettings, QpStatus
from companion.mpc.time_optimal import TimeOptimalError, time_optimal_bound

FloatArray = NDArray[np.float64]
_INF = math.inf
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
SLIP_FACTORS = (1.05, 1.12, 1.25, 1.4)   # committed T infeasible: try these later touchdowns first


class MpcError(Exception):
    """Base of the planner's exceptions."""


class MpcConfigError(MpcError, ValueError):
    """An ``MpcConfig`` field is out of range."""


class PlanValidationError(MpcError, ValueError):
    """A ``Plan`` was constructed with wrong shapes or non-finite values."""


class PlannerMode(enum.Enum):
    """SEARCHING: eq. 11 objective (approach). LANDING: eq. 13 objective (smooth rendezvous)."""

    SEARCHING = "searching"
    LANDING = "landing"


class PlanStatus(enum.Enum):
    """Outcome of one replan. Anything but ``SOLVED`` means ``PlanResult.plan`` is the last valid plan."""

    SOLVED = "solved"
    FINAL_APPROACH = "final_approach"   # T_go < N h_min: not replanning, fly the last plan out
    INFEASIBLE = "infeasible"           # no T in [T_lo, N h_max] is feasible (or T* > N h_max)
    INACCURATE = "inaccurate"           # OSQP "solved inaccurate" or the plan failed validation
    MAX_ITER = "max_iter"
    SOLVER_ERROR = "solver_error"
    INVALID_INPUT = "invalid_input"     # NaN/inf in the inputs


class InterpolationMethod(enum.Enum):
    """How ``Plan.sample`` evaluates between knots."""

    EXACT = "exact"     # ZOH-jerk polynomial (default)
    LINEAR = "linear"   # paper eq. 15


def _vec3(name: str, v: Sequence[float]) -> tuple[float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != 3:
        raise MpcConfigError(f"{name}: expected 3 values, got {len(t)}")
    return (t[0], t[1], t[2])


@dataclass(frozen=True)
class MpcConfig:
    """Landing-MPC parameters (SI units; frames are the caller's).

    Attributes
    ----------
    horizon_steps : int
        N, number of sampling intervals, 4..200 (paper: 20).
    up_axis : int
        Index (0..2) of the up axis in the caller's frame (ENU/scenario: 2).
    a_max_m_s2 : float
        Per-axis acceleration limit, m/s^2, (0, 50] (paper: 5).
    j_max_m_s3 : float
        Per-axis jerk limit, m/s^3, (0, 500] (paper: 10).
    q_a_1_m2 : 3-tuple of float
        Diagonal of Q_A (eq. 11) on the relative position, 1/m^2, >= 0, not all 0.
    w_a_1_s2 : float
        W_A (eq. 11), weight of T_A^2, 1/s^2, >= 0.
    r_a_normalised : float
        SEARCHING only: regularisation weight on the horizon-normalised jerk ``(j T^3 / L)^2``
        (dimensionless, relative to Q_A on ``(e_p / L)^2``; [0, 10]). Not in eq. 11: it makes the
        otherwise bang-bang eq. 11 QP well-posed for OSQP and keeps SEARCHING plans off the limits
        (1e-4 was fast too but the plans then hug a_max/j_max and re-gridded replans turn infeasible).
    q_l_pos_1_m2, q_l_vel_s2_m2 : 3-tuple of float
        Diagonal of Q_L (eq. 13) on relative position (1/m^2) and velocity (s^2/m^2), >= 0.
    r_l_s6_m2 : 3-tuple of float
        Diagonal of R_L (eq. 13) on jerk, s^6/m^2, > 0.
    w_l_s4_m2 : 2-tuple of float
        Diagonal of W_L (eq. 13) on the terminal horizontal acceleration, s^4/m^2, >= 0.
    touchdown_vertical_speed_m_s : float
        Terminal relative vertical speed, downward, m/s, [0, 2].
    h_min_s, h_max_s : float
        Sampling-time range, s, 0 < h_min < h_max <= 2; the time-to-go range is N h.
    terminal_acceleration_free : bool
        Leave the terminal acceleration free (True, default) or pin it to the platform's (both modes).
    landing_terminal_acceleration_pinned : bool
        LANDING: pin the terminal acceleration to the platform's (horizontal: its estimate; vertical:
        the platform's, 0 for a road vehicle) whatever ``terminal_acceleration_free`` says: the vehicle
        arrives in the platform's (nearly unaccelerated) motion, so its attitude at touchdown is small.
    late_fallback_t_go_s : float
        If no feasible plan is found while the committed time-to-go is below this (s, >= 0), the
        replan reports ``FINAL_APPROACH`` and the last plan is flown out instead of failing (a noisy
        state a second before touchdown is not an unreachable platform).
    min_closing_speed_m_s : float
        Eq. 12 robustness: closing speed used when the actual one is lower, m/s, > 0.
    min_distance_m : float
        Eq. 12 robustness: below this relative distance T_12 = N h_min, m, > 0.
    t_go_margin : float
        Search lower bound ``T_lo = (1 + t_go_margin) T*``, [0, 2]: keeps the committed time away
        from the feasibility edge, where re-gridded replans turn infeasible.
    search_evaluations : int
        Max solves per T_A search (golden section on a fresh search; downhill + parabolic step
        from the committed T on a re-search), 2..40.
    search_every_n_replans : int
        Re-search period in replans, >= 1 (1: every replan).
    search_upper_factor : float
        Upper end of the search bracket relative to max(T_12, T_lo), > 1.
    search_hysteresis : float
        Relative improvement a re-searched T must bring over the tracked T, [0, 1).
    search_step : float
        Re-search: first downhill probe at ``T_tracked (1 - search_step)``, (0, 0.5).
    bound_margin : float
        Relative tightening of a_max/j_max inside the QP, [0, 0.01].
    terminal_tolerance_m : float
        Max terminal position error of a valid plan, m (velocity: the same number in m/s).
    fixed_terminal_weight : float
        FixedStepPlanner: terminal cost weight (1/m^2, s^2/m^2) when touchdown is beyond the horizon.
    weight_reference_h_s : float
        LANDING: sampling time at which Q_L, R_L, W_L are the physical eq. 13 weights, s, (0, 2]. At
        other h the QP uses the time-scaled weights ``Q_L,vel (h/h_ref)^2``, ``R_L (h/h_ref)^6``,
        ``W_L (h/h_ref)^4`` (h-free in step-normalised units, so P never changes; module docstring).
    final_approach_t_go_s : float
        Once the committed (tracked) time-to-go falls below ``max(N h_min, final_approach_t_go_s)`` the
        planner stops replanning (``FINAL_APPROACH``) and the caller flies out the last plan, s, [0, 5].
    descent_corridor_speed_m_s, descent_corridor_height_m : float
        Descent corridor: at knot k the height above the *predicted* touchdown point must be at least
        ``min(descent_corridor_height_m, v_d * tau_k)``, ``v_d = min(descent_corridor_speed_m_s,
        touchdown_vertical_speed_m_s)`` (a steeper corridor would be infeasible at the end), ``tau_k`` =
        time-to-go at the knot (both modes), so the vehicle comes down onto the roof from above in the last
        second(s), never from the side. The default 0.3 m/s sits below the 0.4 m/s touchdown speed on
        purpose: a corridor as steep as the touchdown speed is tangent to every plan's end (height
        ``v_td tau`` exactly), a degenerate vertex at which OSQP ran into its iteration cap or reported
        infeasible from a vehicle low above the roof (1.4 m, 32 m behind: every T; from 5 m: T >= 15 s);
        with 0.3 the same QPs solve in 50-210 iterations and Sim A/B fly bit-identical plans. If the
        vehicle is already lower, the floor is its current
        height less the slack (it may not descend further before the corridor allows). 0 disables.
    max_speed_m_s : float
        A plan whose horizontal speed exceeds this anywhere is infeasible, m/s, (0, 100] (the vehicle's
        top speed, PX4's MPC_XY_VEL_MAX).
    far_h_max_s : float
        When no T_A up to ``N h_max`` is feasible (a receding platform that needs more than N h_max at
        ``max_speed_m_s``), the last-resort ladder goes on up to ``N far_h_max_s``, s, [h_max, 10]; such a
        long committed T is then tracked, not re-searched, until it is back under ``N h_max``.
    descent_corridor_slack_m : float
        Where the vehicle is on or below the corridor, the floor sits this far (plus half a second of
        its current descent) below it, m, [0, 5] (see ``_PlannerCore._floor``).
    landing_terminal_accel_max_m_s2 : float
        LANDING with the pinned terminal acceleration: the pin is the platform's acceleration *predicted
        at touchdown* (the predictor's, not the current estimate), its horizontal norm capped at this
        value, m/s^2, >= 0. The cap is a tilt budget: a vehicle matching a platform in a tight turn
        (figure eight: 2.2 m/s^2) touches down tilted ~12 deg; 0.2 m/s^2 is ~1.2 deg, which leaves room
        for the autopilot's roll-out transient on top (Sim B seeds 1-6: |roll| at touchdown 2.2-5.4 deg
        and error 0.03-0.10 m with 0.2; with 0.8, 4.9-9.2 deg). The relative acceleration left over only
        matters through the touchdown-timing error (0: roll <= 5.0 deg but errors up to 0.103 m).
    landing_final_knots : int
        LANDING: the last this many knots (before the terminal one) also carry the horizontal weights
        below, 0..N-1 (0: off). In knots, not seconds, so P stays constant (time-scaled like Q_L).
    landing_settle_s : float
        LANDING: also every knot within this time-to-go of touchdown (s, [0, 5], 0: off) carries those
        weights (the larger of the two windows): horizontally settled over the roof for the last
        fraction of a second, so a touchdown that comes early (height bias: ~6 cm at 0.4 m/s is
        0.15 s) does not catch the vehicle mid-manoeuvre. In seconds, so P changes with h (an OSQP
        ``update(Px)`` whenever the window's knot count changes).
    q_l_final_vel_s2_m2, q_l_final_acc_s4_m2 : float
        Horizontal relative-velocity (s^2/m^2) and vehicle-acceleration (s^4/m^2) weights on those
        knots, physical at ``weight_reference_h_s``, >= 0: arrive over the roof settled (small relative
        velocity, small tilt) rather than still manoeuvring at touchdown.
    stack_axes : bool
        Solve the 3 axes as one stacked QP (True) or 3 separate QPs (False).
    osqp : OsqpSettings
    """

    horizon_steps: int = 20
    up_axis: int = 2
    a_max_m_s2: float = 5.0
    j_max_m_s3: float = 10.0
    q_a_1_m2: tuple[float, float, float] = (1.0, 1.0, 1.0)
    w_a_1_s2: float = 20.0
    r_a_normalised: float = 1e-2
    q_l_pos_1_m2: tuple[float, float, float] = (1.0, 1.0, 1.0)
    q_l_vel_s2_m2: tuple[float, float, float] = (0.1, 0.1, 0.1)
    r_l_s6_m2: tuple[float, float, float] = (0.01, 0.01, 0.01)
    w_l_s4_m2: tuple[float, float] = (100.0, 100.0)
    touchdown_vertical_speed_m_s: float = 0.4
    h_min_s: float = 0.005
    h_max_s: float = 1.0
    terminal_acceleration_free: bool = True
    landing_terminal_acceleration_pinned: bool = True
    late_fallback_t_go_s: float = 2.0
    min_closing_speed_m_s: float = 1.0
    min_distance_m: float = 0.01
    t_go_margin: float = 0.8
    search_evaluations: int = 6
    search_every_n_replans: int = 10
    search_upper_factor: float = 2.0
    search_hysteresis: float = 0.01
    search_step: float = 0.03
    bound_margin: float = 3e-3
    terminal_tolerance_m: float = 1e-3
    fixed_terminal_weight: float = 100.0
    weight_reference_h_s: float = 0.05
    final_approach_t_go_s: float = 0.4
    descent_corridor_speed_m_s: float = 0.3
    descent_corridor_height_m: float = 1.0
    descent_corridor_slack_m: float = 0.1
    max_speed_m_s: float = 15.0
    far_h_max_s: float = 2.0
    landing_terminal_accel_max_m_s2: float = 0.2
    landing_final_knots: int = 3
    landing_settle_s: float = 0.0
    q_l_final_vel_s2_m2: float = 100.0
    q_l_final_acc_s4_m2: float = 3.0
    stack_axes: bool = False
    osqp: OsqpSettings = field(default_factory=OsqpSettings)

    def __post_init__(self) -> None:
        for name in ("q_a_1_m2", "q_l_pos_1_m2", "q_l_vel_s2_m2", "r_l_s6_m2"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name)))
        wl = tuple(float(x) for x in self.w_l_s4_m2)
        if len(wl) != 2:
            raise MpcConfigError("w_l_s4_m2: expected 2 values")
        object.__setattr__(self, "w_l_s4_m2", wl)
        checks = [
            (4 <= self.horizon_steps <= 200, "horizon_steps in [4, 200]"),
            (self.up_axis in (0, 1, 2), "up_axis in {0, 1, 2}"),
            (0 < self.a_max_m_s2 <= 50, "a_max_m_s2 in (0, 50]"),
            (0 < self.j_max_m_s3 <= 500, "j_max_m_s3 in (0, 500]"),
            (all(q >= 0 for q in self.q_a_1_m2) and sum(self.q_a_1_m2) > 0, "q_a_1_m2 >= 0, not all 0"),
            (self.w_a_1_s2 >= 0, "w_a_1_s2 >= 0"),
            (0 <= self.r_a_normalised <= 10, "r_a_normalised in [0, 10]"),
            (all(q >= 0 for q in self.q_l_pos_1_m2 + self.q_l_vel_s2_m2), "q_l_* >= 0"),
            (all(r > 0 for r in self.r_l_s6_m2), "r_l_s6_m2 > 0"),
            (all(w >= 0 for w in self.w_l_s4_m2), "w_l_s4_m2 >= 0"),
            (0 <= self.touchdown_vertical_speed_m_s <= 2, "touchdown_vertical_speed_m_s in [0, 2]"),
            (0 < self.h_min_s < self.h_max_s <= 2, "0 < h_min_s < h_max_s <= 2"),
            (self.min_closing_speed_m_s > 0, "min_closing_speed_m_s > 0"),
            (self.min_distance_m > 0, "min_distance_m > 0"),
            (0 <= self.t_go_margin <= 2, "t_go_margin in [0, 2]"),
            (2 <= self.search_evaluations <= 40, "search_evaluations in [2, 40]"),
            (self.search_every_n_replans >= 1, "search_every_n_replans >= 1"),
            (self.search_upper_factor > 1, "search_upper_factor > 1"),
            (0 <= self.search_hysteresis < 1, "search_hysteresis in [0, 1)"),
            (0 < self.search_step < 0.5, "search_step in (0, 0.5)"),
            (0 <= self.bound_margin <= 0.01, "bound_margin in [0, 0.01]"),
            (self.terminal_tolerance_m > 0, "terminal_tolerance_m > 0"),
            (self.fixed_terminal_weight > 0, "fixed_terminal_weight > 0"),
            (0 < self.weight_reference_h_s <= 2, "weight_reference_h_s in (0, 2]"),
            (0 <= self.final_approach_t_go_s <= 5, "final_approach_t_go_s in [0, 5]"),
            (0 <= self.late_fallback_t_go_s <= 10, "late_fallback_t_go_s in [0, 10]"),
            (0 <= self.descent_corridor_speed_m_s <= 10, "descent_corridor_speed_m_s in [0, 10]"),
            (0 <= self.descent_corridor_height_m <= 20, "descent_corridor_height_m in [0, 20]"),
            (0 <= self.descent_corridor_slack_m <= 5, "descent_corridor_slack_m in [0, 5]"),
            (0 < self.max_speed_m_s <= 100, "max_speed_m_s in (0, 100]"),
            (self.h_max_s <= self.far_h_max_s <= 10, "far_h_max_s in [h_max_s, 10]"),
            (self.landing_terminal_accel_max_m_s2 >= 0, "landing_terminal_accel_max_m_s2 >= 0"),
            (0 <= self.landing_final_knots < self.horizon_steps, "landing_final_knots in [0, N-1]"),
            (0 <= self.landing_settle_s <= 5, "landing_settle_s in [0, 5]"),
            (self.q_l_final_vel_s2_m2 >= 0 and self.q_l_final_acc_s4_m2 >= 0, "q_l_final_* >= 0"),
        ]
        for ok, what in checks:
            if not ok:
                raise MpcConfigError(f"MpcConfig: expected {what}")
        vals = [float(getattr(self, k)) for k in ("a_max_m_s2", "j_max_m_s3", "w_a_1_s2", "h_min_s",
                                                    "h_max_s", "touchdown_vertical_speed_m_s")]
        if not all(math.isfinite(v) for v in vals):
            raise MpcConfigError("MpcConfig: non-finite value")

    @property
    def t_go_min_s(self) -> float:
        """Shortest time-to-go the planner replans at, ``N h_min``, s."""
        return self.horizon_steps * self.h_min_s

    @property
    def t_go_final_s(self) -> float:
        """Committed time-to-go below which the planner stops replanning (FINAL_APPROACH), s."""
        return max(self.t_go_min_s, self.final_approach_t_go_s)

    @property
    def t_go_max_s(self) -> float:
        """Longest time-to-go of the T_A search, ``N h_max``, s."""
        return self.horizon_steps * self.h_max_s

    @property
    def t_go_far_max_s(self) -> float:
        """Longest time-to-go at all, ``N max(h_max, far_h_max)``: the last-resort ladder's, s."""
        return self.horizon_steps * max(self.h_max_s, self.far_h_max_s)


def _as3(name: str, v: ArrayLike) -> FloatArray:
    a = np.array(v, dtype=float).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected a 3-vector, got shape {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class VehicleKinematics:
    """Current vehicle state in the caller's frame: position m, velocity m/s, acceleration m/s^2."""

    position_m: FloatArray
    velocity_m_s: FloatArray
    acceleration_m_s2: FloatArray

    def __post_init__(self) -> None:
        for name in ("position_m", "velocity_m_s", "acceleration_m_s2"):
            object.__setattr__(self, name, _as3(name, getattr(self, name)))


Predictor = Callable[[float], tuple[ArrayLike, ArrayLike]]


@dataclass(frozen=True, eq=False)
class PlatformPrediction:
    """Platform (roof centre) estimate at ``t_s`` and its prediction.

    Attributes
    ----------
    t_s : float
        Absolute time of the estimate, s.
    position_m, velocity_m_s, acceleration_m_s2 : ndarray, shape (3,)
        Roof-centre state at ``t_s`` (touchdown point), caller's frame.
    roof_height_m : float
        h_p: up-coordinate of the roof, m (the SEARCHING altitude floor).
    predictor : callable, optional
        ``predictor(t_s) -> (position_m, velocity_m_s)`` at absolute time ``t_s``; default:
        constant acceleration from the estimate.
    """

    t_s: float
    position_m: FloatArray
    velocity_m_s: FloatArray
    acceleration_m_s2: FloatArray
    roof_height_m: float
    predictor: Predictor | None = None

    def __post_init__(self) -> None:
        for name in ("position_m", "velocity_m_s", "acceleration_m_s2"):
            object.__setattr__(self, name, _as3(name, getattr(self, name)))
        object.__setattr__(self, "t_s", float(self.t_s))
        object.__setattr__(self, "roof_height_m", float(self.roof_height_m))

    def predict(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Predicted (position m, velocity m/s) at absolute time ``t_s``."""
        p, v = self.predict_many(np.array([float(t_s)]))
        return p[0], v[0]

    def predict_many(self, times_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Predicted positions and velocities, shape (K, 3) each, at absolute times (K,)."""
        if self.predictor is None:
            dt = (np.asarray(times_s, dtype=float) - self.t_s)[:, None]
            return (self.position_m + self.velocity_m_s * dt + 0.5 * self.acceleration_m_s2 * dt * dt,
                    self.velocity_m_s + self.acceleration_m_s2 * dt)
        ps, vs = [], []
        for t in np.asarray(times_s, dtype=float):
            p, v = self.predictor(float(t))
            ps.append(np.asarray(p, dtype=float).reshape(3))
            vs.append(np.asarray(v, dtype=float).reshape(3))
        return np.array(ps), np.array(vs)

    def is_finite(self) -> bool:
        """True if every numeric field is finite."""
        return bool(np.all(np.isfinite(self.position_m)) and np.all(np.isfinite(self.velocity_m_s))
                    and np.all(np.isfinite(self.acceleration_m_s2)) and math.isfinite(self.t_s)
                    and math.isfinite(self.roof_height_m))


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned trajectory: knots every ``h_s`` from ``t0_s``, ZOH jerk between knots.

    Attributes
    ----------
    t0_s : float
        Absolute time of knot 0, s.
    h_s : float
        Sampling time, s.
    position_m, velocity_m_s, acceleration_m_s2 : ndarray, shape (K+1, 3)
        Knots (K = N for the variable-h planner).
    jerk_m_s3 : ndarray, shape (K, 3)
        Jerk held over each interval.
    mode : PlannerMode
    """

    t0_s: float
    h_s: float
    position_m: FloatArray
    velocity_m_s: FloatArray
    acceleration_m_s2: FloatArray
    jerk_m_s3: FloatArray
    mode: PlannerMode = PlannerMode.SEARCHING

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t0_s) and math.isfinite(self.h_s) and self.h_s > 0):
            raise PlanValidationError("t0_s must be finite and h_s finite and > 0")
        arrays = {}
        for name in ("position_m", "velocity_m_s", "acceleration_m_s2", "jerk_m_s3"):
            a = np.array(getattr(self, name), dtype=float)
            if a.ndim != 2 or a.shape[1] != 3 or not np.all(np.isfinite(a)):
                raise PlanValidationError(f"{name}: expected finite (K, 3) array")
            a.setflags(write=False)
            arrays[name] = a
            object.__setattr__(self, name, a)
        k = arrays["jerk_m_s3"].shape[0]
        if k < 1 or any(arrays[n].shape[0] != k + 1 for n in ("position_m", "velocity_m_s",
                                                             "acceleration_m_s2")):
            raise PlanValidationError("knots must have K+1 rows and jerk K rows, K >= 1")

    @property
    def n_intervals(self) -> int:
        """Number of intervals K."""
        return int(self.jerk_m_s3.shape[0])

    @property
    def t_end_s(self) -> float:
        """Absolute time of the last knot (planned touchdown), s."""
        return self.t0_s + self.n_intervals * self.h_s

    @property
    def knot_times_s(self) -> FloatArray:
        """Absolute knot times, shape (K+1,)."""
        return np.asarray(self.t0_s + self.h_s * np.arange(self.n_intervals + 1), dtype=np.float64)

    def sample(self, t_s: float, method: InterpolationMethod = InterpolationMethod.EXACT
               ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position m, velocity m/s, acceleration m/s^2 (each shape (3,)) at absolute ``t_s``.

        Parameters
        ----------
        t_s : float
            Absolute time, s.
        method : InterpolationMethod
            ``EXACT`` (default): the ZOH-jerk polynomial. ``LINEAR``: paper eq. 15.
        """
        dt = float(t_s) - self.t0_s
        if dt <= 0.0:
            return self.position_m[0].copy(), self.velocity_m_s[0].copy(), self.acceleration_m_s2[0].copy()
        k_n = self.n_intervals
        if dt > k_n * self.h_s:
            extra = dt - k_n * self.h_s
            return (self.position_m[k_n] + self.velocity_m_s[k_n] * extra, self.velocity_m_s[k_n].copy(),
                    np.zeros(3))
        k = min(int(dt / self.h_s), k_n - 1)
        tau = dt - k * self.h_s
        if method is InterpolationMethod.LINEAR:
            s = tau / self.h_s
            pos, vel, acc = (arr[k] + s * (arr[k + 1] - arr[k])
                             for arr in (self.position_m, self.velocity_m_s, self.acceleration_m_s2))
            return pos, vel, acc
        return zoh_state(self.position_m[k], self.velocity_m_s[k], self.acceleration_m_s2[k],
                         self.jerk_m_s3[k], tau)


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one replan.

    Attributes
    ----------
    status : PlanStatus
    plan : Plan or None
        The new plan if ``status`` is SOLVED, else the last valid plan (None if there is none).
    solve_time_s : float
        CPU wall time of the whole replan (all QP solves and the T_A choice), s.
    iterations : int
        OSQP iterations of the final solve (summed over separately solved axes).
    t_go_s : float
        Time-to-go T_A used (NaN if none could be chosen), s.
    h_s : float
        Sampling time T_A / N (NaN if none), s.
    searched : bool
        Whether this replan ran the T_A search.
    n_solves : int
        QP solves in this replan (one per candidate T; 3 separate axes count as one).
    """

    status: PlanStatus
    plan: Plan | None
    solve_time_s: float
    iterations: int
    t_go_s: float
    h_s: float
    searched: bool = False
    n_solves: int = 0


_QP_TO_PLAN = {
    QpStatus.SOLVED: PlanStatus.SOLVED,
    QpStatus.SOLVED_INACCURATE: PlanStatus.INACCURATE,
    QpStatus.MAX_ITER: PlanStatus.MAX_ITER,
    QpStatus.PRIMAL_INFEASIBLE: PlanStatus.INFEASIBLE,
    QpStatus.DUAL_INFEASIBLE: PlanStatus.SOLVER_ERROR,
    QpStatus.TIME_LIMIT: PlanStatus.MAX_ITER,
    QpStatus.NON_CONVEX: PlanStatus.SOLVER_ERROR,
    QpStatus.UNSOLVED: PlanStatus.SOLVER_ERROR,
    QpStatus.ERROR: PlanStatus.SOLVER_ERROR,
}


@dataclass(frozen=True)
class _Candidate:
    """One evaluated time-to-go."""

    t_go_s: float
    status: PlanStatus
    plan: Plan | None
    objective: float      # J(T) + W_A T^2 in physical units, inf if infeasible
    iterations: int


def _length_scale(cfg: MpcConfig, h_s: float) -> float:
    """QP length unit L(h) = sqrt(a_max h^2 * j_max h^3), m."""
    return math.sqrt(cfg.a_max_m_s2 * cfg.j_max_m_s3 * h_s ** 5)


_QP_INF = 1e30      # OSQP's infinity


class _PlannerCore:
    """QP instances (per mode), preallocated bound templates and the plan reconstruction.

    Per solve only the bound arrays ``l``/``u`` are rewritten in place (no allocation of the big
    arrays), ``P`` is constant per (mode, terminal knot) (h-free weights, see the module docstring),
    and the returned plan is rebuilt exactly from the QP jerk after a minimum-norm terminal
    correction, so no OSQP polish is needed for exact terminal conditions.

    ``fixed_h_s`` (the fixed-step baseline): the QP time unit is the time-to-go of each solve,
    ``theta = k_f h`` (horizon-normalised like the variable-h planner's, so ``step = 1/k_f`` and the
    dynamics values of ``A`` follow ``k_f``: one ``update(Px, Ax)`` whenever ``k_f`` changes), the
    horizon-unit weights are the variable-h planner's (``T_ref = N h_ref``) and the T_A criterion's
    knot sums are normalised to N knots (x N/k_f).
    """

    def __init__(self, config: MpcConfig, n_knots: int, velocity_rows_every_knot: bool,
                 weight_h_ref_s: float, fixed_h_s: float | None = None) -> None:
        self.config = config
        self.n = n = int(n_knots)
        # QP time unit theta = m h (m = n: horizon-normalised, tau = t / T); fixed h: m = k_f per solve
        self._m = float(n)
        self._h_ref = float(weight_h_ref_s)
        self._fixed_h = fixed_h_s
        # horizon-unit weights' time reference (the variable-h planner's T_ref = N h_ref in both cases)
        self._t_ref = (config.horizon_steps * self._h_ref if fixed_h_s is not None
                       else self._m * self._h_ref)
        self._stack = config.stack_axes
        self._vel_every = velocity_rows_every_knot
        self._qps: dict[tuple[PlannerMode, bool], list[LandingQp]] = {}
        self._cost_key: dict[tuple[PlannerMode, bool], tuple[int, bool, int]] = {}
        q0 = self._qp_set(PlannerMode.SEARCHING, False)[0]
        self.n_vel = q0.n_vel
        self.n_var = q0.n_var
        self.n_con = q0.n_con
        self._off = (q0.off_init, q0.off_dyn, q0.off_pos, q0.off_vel, q0.off_acc, q0.off_jerk)
        self._lo = np.zeros((3, self.n_con))
        self._hi = np.zeros((3, self.n_con))
        self._steps = np.arange(n + 1, dtype=float)
        self._w_cache: dict[tuple[PlannerMode, int, bool, int], FloatArray] = {}
        self._proj_cache: dict[tuple[int, bool], FloatArray] = {}
        self._v_target = np.zeros(3)
        self._v_target[config.up_axis] = -config.touchdown_vertical_speed_m_s
        self._up = config.up_axis
        self._horiz = [ax for ax in range(3) if ax != config.up_axis]
        self.last_valid_plan: Plan | None = None

    def _qp_set(self, mode: PlannerMode, search: bool) -> list[LandingQp]:
        """The OSQP instances of a mode; ``search`` instances use the loose ``eps_search``."""
        key = (mode, search)
        qps = self._qps.get(key)
        if qps is None:
            s = self.config.osqp
            if search:
                s = dataclasses.replace(s, eps_abs=s.eps_search, eps_rel=s.eps_search)
            step = 1.0 / self._m      # tau = t / theta, theta = m h
            if self._stack:
                qps = [LandingQp(self.n, 3, self._vel_every, s, step)]
            else:
                qps = [LandingQp(self.n, 1, self._vel_every, s, step) for _ in range(3)]
            self._qps[key] = qps
        return qps

    # ------------------------------------------------------------------ problem assembly
    def solve(self, t_s: float, h_s: float, k_term: int, vehicle: VehicleKinematics,
              platform: PlatformPrediction, mode: PlannerMode, search: bool = False) -> _Candidate:
        """Solve; on an inaccurate/unvalidated result retry once with ``eps = osqp.eps_retry`` (warm)."""
        cand = self._solve_once(t_s, h_s, k_term, vehicle, platform, mode, tight=False, search=search)
        if cand.status in (PlanStatus.INACCURATE, PlanStatus.MAX_ITER):
            retry = self._solve_once(t_s, h_s, k_term, vehicle, platform, mode, tight=True, search=search)
            return _Candidate(retry.t_go_s, retry.status, retry.plan, retry.objective,
                              cand.iterations + retry.iterations)
        return cand

    def _solve_once(self, t_s: float, h_s: float, k_term: int, vehicle: VehicleKinematics,
                    platform: PlatformPrediction, mode: PlannerMode, tight: bool, search: bool) -> _Candidate:
        """Solve the QP with sampling time ``h_s``, terminal conditions at knot ``k_term``.

        ``k_term`` in 1..n; ``k_term > n`` means "beyond the horizon": terminal cost instead.
        """
        cfg, n, up = self.config, self.n, self._up
        h = float(h_s)
        beyond = k_term > n
        kf = min(k_term, n)
        t_go = k_term * h
        if kf < n:
            # fixed h: the knots after the terminal one carry no cost and no jerk; extrapolate the
            # prediction at constant velocity there (zero defects) instead of evaluating the predictor
            pk, vk = platform.predict_many(t_s + h * self._steps[:kf + 1])
            dt = h * (self._steps[kf + 1:] - kf)
            pp = np.vstack([pk, pk[-1] + vk[-1] * dt[:, None]])
            vp = np.vstack([vk, np.repeat(vk[-1:], n - kf, axis=0)])
        else:
            pp, vp = platform.predict_many(t_s + h * self._steps)
        if not (np.all(np.isfinite(pp)) and np.all(np.isfinite(vp))):
            return _Candidate(t_go, PlanStatus.INVALID_INPUT, None, _INF, 0)
        a0 = np.clip(vehicle.acceleration_m_s2, -cfg.a_max_m_s2, cfg.a_max_m_s2)
        ep0 = vehicle.position_m - pp[0]
        ev0 = vehicle.velocity_m_s - vp[0]
        # time unit theta of the QP: the horizon length (fixed h: the time-to-go k_f h)
        big_t = (float(kf) if self._fixed_h is not None else self._m) * h
        t2, t3 = big_t * big_t, big_t ** 3
        # per-axis length unit: the size of this axis' manoeuvre (P is homogeneous in it)
        length = np.maximum.reduce([np.abs(ep0), big_t * np.abs(ev0),
                                    0.5 * t2 * (np.abs(a0) + np.abs(platform.acceleration_m_s2)),
                                    big_t * np.abs(self._v_target), np.full(3, 1e-4 * cfg.a_max_m_s2 * t2)])
        inv_l = 1.0 / length
        lo, hi = self._lo, self._hi
        o_init, o_dyn, o_pos, o_vel, o_acc, o_jerk = self._off
        # init + dynamics rows (equalities)
        lo[:, o_init] = ep0 * inv_l
        lo[:, o_init + 1] = ev0 * (big_t * inv_l)
        lo[:, o_init + 2] = a0 * (t2 * inv_l)
        lo[:, o_dyn:o_pos:3] = ((pp[:-1] + h * vp[:-1] - pp[1:]) * inv_l).T
        lo[:, o_dyn + 1:o_pos:3] = ((vp[:-1] - vp[1:]) * big_t).T * inv_l[:, None]
        lo[:, o_dyn + 2:o_pos:3] = 0.0
        hi[:, :o_pos] = lo[:, :o_pos]
        # position rows: altitude floor at k = 1..kf-1, terminal equality at kf
        lo[:, o_pos:o_vel] = -_QP_INF
        hi[:, o_pos:o_vel] = _QP_INF
        floor_rel = self._floor(h, kf, k_term, float(ep0[up]), float(ev0[up]))
        lo[up, o_pos:o_pos + kf - 1] = floor_rel * inv_l[up]
        lo[:, o_vel:o_acc] = -_QP_INF
        hi[:, o_vel:o_acc] = _QP_INF
        if not beyond:
            lo[:, o_pos + kf - 1] = 0.0
            hi[:, o_pos + kf - 1] = 0.0
            vi = o_vel + (kf - 1 if self.n_vel == n else 0)
            lo[:, vi] = self._v_target * (big_t * inv_l)
            hi[:, vi] = lo[:, vi]
        a_lim = (cfg.a_max_m_s2 * (1.0 - cfg.bound_margin) * t2) * inv_l
        j_lim = (cfg.j_max_m_s3 * (1.0 - cfg.bound_margin) * t3) * inv_l
        lo[:, o_acc:o_jerk] = -a_lim[:, None]
        hi[:, o_acc:o_jerk] = a_lim[:, None]
        a_pin = not beyond and (not cfg.terminal_acceleration_free or (
            mode is PlannerMode.LANDING and cfg.landing_terminal_acceleration_pinned))
        a_term = self._terminal_acceleration(platform, t_s + kf * h, vp[kf], mode) if a_pin else None
        if a_term is not None:
            lo[:, o_acc + kf - 1] = np.clip(a_term * (t2 * inv_l), -a_lim, a_lim)
            hi[:, o_acc + kf - 1] = lo[:, o_acc + kf - 1]
        lo[:, o_jerk:] = -j_lim[:, None]
        hi[:, o_jerk:] = j_lim[:, None]
        if kf < n:
            lo[:, o_jerk + kf:] = 0.0
            hi[:, o_jerk + kf:] = 0.0
        # solve (P constant per (mode, kf, beyond): update(Px) only when that changes)
        qps = self._qp_set(mode, search)
        key = (mode, search)
        m_f = self._final_knots(mode, h, kf, beyond)
        ckey = (kf, beyond, m_f)
        if self._cost_key.get(key) != ckey:
            w = self._weights(mode, kf, beyond, m_f)
            for i, qp in enumerate(qps):
                if self._fixed_h is not None:     # time unit k_f h: step 1/k_f
                    qp.set_step_and_cost(1.0 / kf, w if self._stack else w[i])
                else:
                    qp.set_cost_diag(w if self._stack else w[i])
            self._cost_key[key] = ckey
        j0 = 3 * (n + 1)
        if self._stack:
            status, x, iters = qps[0].solve_lu(lo.reshape(-1), hi.reshape(-1), tight)
            jerk_s = None if x is None else x.reshape(3, self.n_var)[:, j0:j0 + kf]
        else:
            status, iters = QpStatus.SOLVED, 0
            jerk_s = np.empty((3, kf))
            for ax in range(3):
                st, x, it = qps[ax].solve_lu(lo[ax], hi[ax], tight)
                iters += it
                if st is not QpStatus.SOLVED and status is QpStatus.SOLVED:
                    status = st
                if x is None:
                    jerk_s = None
                    break
                jerk_s[ax] = x[j0:j0 + kf]
        pstatus = _QP_TO_PLAN[status]
        if pstatus is not PlanStatus.SOLVED or jerk_s is None:
            return _Candidate(t_go, pstatus, None, _INF, iters)
        plan = self._build_plan(t_s, h, kf, beyond, a_term, vehicle, a0, pp, vp,
                                jerk_s.T * (length / t3), mode, floor_rel)
        if plan is None:
            return _Candidate(t_go, PlanStatus.INACCURATE, None, _INF, iters)
        hz = self._horiz
        if float(np.max(plan.velocity_m_s[:, hz[0]] ** 2 + plan.velocity_m_s[:, hz[1]] ** 2)) > \
                cfg.max_speed_m_s ** 2:
            return _Candidate(t_go, PlanStatus.INFEASIBLE, None, _INF, iters)   # faster than the vehicle
        objective = self._objective(plan, pp, vp, h, kf, beyond, mode, m_f) + cfg.w_a_1_s2 * t_go * t_go
        return _Candidate(t_go, PlanStatus.SOLVED, plan, objective, iters)

    def _floor(self, h: float, kf: int, k_term: int, height0: float, vz0: float = 0.0) -> FloatArray:
        """Altitude floor (height above the predicted touchdown point) at knots 1..kf-1, m.

        Descent corridor ``min(c_max, v_d tau_k)`` with ``tau_k = (k_term - k) h``; where the vehicle
        is already near or below it, its current height less ``descent_corridor_slack_m`` and half a
        second of its descent ``vz0`` (m/s, up positive), never below 0 (the roof level). Without
        the slack a vehicle on or just below the corridor (holding above the roof, a late replan)
        makes the floor active at knot 1 with zero margin: nearly degenerate or infeasible QPs that
        run OSQP into its iteration cap (measured: from 1.03 m above the roof, every T >= 3 s
        INACCURATE or MAX_ITER; from 0.9 m, every T infeasible).
        """
        cfg = self.config
        if k_term > self.n:     # FixedStepPlanner beyond the horizon: touchdown not in view, floor 0
            return np.zeros(max(kf - 1, 0))
        tau = (k_term - self._steps[1:kf]) * h
        slope = min(cfg.descent_corridor_speed_m_s, cfg.touchdown_vertical_speed_m_s)
        corridor = np.minimum(cfg.descent_corridor_height_m, slope * tau)
        slack = cfg.descent_corridor_slack_m + 0.5 * max(0.0, -vz0)
        return np.minimum(corridor, max(height0 - slack, 0.0))

    def _final_knots(self, mode: PlannerMode, h: float, kf: int, beyond: bool) -> int:
        """LANDING: number of knots before the terminal one that carry the settling weights."""
        cfg = self.config
        if mode is not PlannerMode.LANDING or beyond:
            return 0
        m = cfg.landing_final_knots
        if cfg.landing_settle_s > 0.0 and (cfg.q_l_final_vel_s2_m2 > 0 or cfg.q_l_final_acc_s4_m2 > 0):
            m = max(m, int(math.floor(cfg.landing_settle_s / h + 1e-9)))
        return max(0, min(m, kf - 1))

    def _weights(self, mode: PlannerMode, kf: int, beyond: bool, m_f: int = 0) -> FloatArray:
        """h-free diagonal weights (3, n_var) of the scaled QP, normalised to max 1 (cached)."""
        key = (mode, kf, beyond, m_f)
        w = self._w_cache.get(key)
        if w is not None:
            return w
        cfg, n = self.config, self.n
        w = np.zeros((3, self.n_var))
        pos_idx = np.arange(0, 3 * (kf + 1), 3)
        vel_idx = pos_idx + 1
        jerk_idx = 3 * (n + 1) + np.arange(kf)
        # horizon-normalised units (x L^-2): e_p = L p^, e_v = L v^/T, a = L a^/T^2, j = L j^/T^3
        if mode is PlannerMode.SEARCHING:
            w[:, pos_idx] = np.array(cfg.q_a_1_m2)[:, None]
            w[:, jerk_idx] = cfg.r_a_normalised       # r_a (j T^3)^2 = r_a L^2 j^^2
        else:
            # eq. 13 weights, physical at h = h_ref (T_ref = n h_ref); time-scaled with h otherwise,
            # which makes them T-free in these units (see the module docstring).
            t_ref = self._t_ref
            w[:, pos_idx] = np.array(cfg.q_l_pos_1_m2)[:, None]
            w[:, vel_idx] = np.array(cfg.q_l_vel_s2_m2)[:, None] / t_ref ** 2
            w[:, jerk_idx] = np.array(cfg.r_l_s6_m2)[:, None] / t_ref ** 6
            horiz = [ax for ax in range(3) if ax != cfg.up_axis]
            pinned = not beyond and (not cfg.terminal_acceleration_free
                                     or cfg.landing_terminal_acceleration_pinned)
            # a pinned a(N) is a constant (its weight would only skew the scaling); beyond the horizon
            # the last knot is no touchdown, so W_L does not apply either
            if not pinned and not beyond:
                for i, ax in enumerate(horiz):
                    w[ax, 3 * kf + 2] += cfg.w_l_s4_m2[i] / t_ref ** 4
            if m_f > 0 and not beyond:
                ks = np.arange(kf - m_f, kf)
                for ax in horiz:
                    w[ax, 3 * ks + 1] += cfg.q_l_final_vel_s2_m2 / t_ref ** 2
                    w[ax, 3 * ks + 2] += cfg.q_l_final_acc_s4_m2 / t_ref ** 4
        if beyond:
            # FixedStepPlanner terminal cost F (|e_p|^2 + 1 s^2 |e_v|^2); its time unit n h is constant.
            theta = n * (self._fixed_h if self._fixed_h is not None else self._h_ref)
            w[:, 3 * kf] += cfg.fixed_terminal_weight
            w[:, 3 * kf + 1] += cfg.fixed_terminal_weight / theta ** 2
        w /= float(np.max(w))
        w.setflags(write=False)
        self._w_cache[key] = w
        return w

    def _projector(self, kf: int, a_pin: bool) -> FloatArray:
        """Terminal sensitivities G (r, kf) of ``[p/h^3, v/h^2(, a/h)]`` at knot kf to the jerk (cached)."""
        key = (kf, a_pin)
        hit = self._proj_cache.get(key)
        if hit is not None:
            return hit
        m = (kf - 1 - np.arange(kf)).astype(float)       # steps from interval k to knot kf
        rows = [1.0 / 6.0 + m / 2.0 + m * m / 2.0, 0.5 + m]
        if a_pin:
            rows.append(np.ones(kf))
        g = np.array(rows)
        g.setflags(write=False)
        self._proj_cache[key] = g
        return g

    def _terminal_acceleration(self, platform: PlatformPrediction, t_end_s: float, v_end: FloatArray,
                               mode: PlannerMode) -> FloatArray:
        """Pinned terminal acceleration: the platform's predicted at ``t_end_s`` (backward difference
        of the prediction), within a_max; in LANDING its horizontal norm capped at
        ``landing_terminal_accel_max_m_s2``."""
        cfg = self.config
        d = 1e-2
        _, v_before = platform.predict(t_end_s - d)
        acc = (np.asarray(v_end, dtype=float) - v_before) / d
        if not np.all(np.isfinite(acc)):
            acc = np.array(platform.acceleration_m_s2, dtype=float)
        acc = np.clip(acc, -cfg.a_max_m_s2, cfg.a_max_m_s2)
        if mode is PlannerMode.LANDING:
            horiz = [ax for ax in range(3) if ax != cfg.up_axis]
            norm = float(np.hypot(acc[horiz[0]], acc[horiz[1]]))
            cap = cfg.landing_terminal_accel_max_m_s2
            if norm > cap:
                acc[horiz] *= cap / norm
        return acc

    def _build_plan(self, t_s: float, h: float, kf: int, beyond: bool, a_term: FloatArray | None,
                    vehicle: VehicleKinematics, a0: FloatArray,
                    pp: FloatArray, vp: FloatArray, jerk: FloatArray, mode: PlannerMode,
                    floor_rel: FloatArray) -> Plan | None:
        """Exact ZOH plan (knots 0..kf) from the true initial state and the QP jerk (kf, 3).

        The terminal residual of the (tolerance-limited) QP solution is removed by the minimum-norm
        jerk correction, then the jerk is clipped to j_max and the result validated cheaply.
        """
        cfg = self.config
        if not np.all(np.isfinite(jerk)):
            return None
        p0, v0 = vehicle.position_m, vehicle.velocity_m_s
        j_max = cfg.j_max_m_s3
        g = target = np.zeros((0, 0))
        if not beyond:
            g = self._projector(kf, a_term is not None)
            tt = kf * h
            # terminal targets minus the jerk-free part, in units of the sensitivities g
            tgt = [(pp[kf] - p0 - tt * v0 - (0.5 * tt * tt) * a0) / h ** 3,
                   (vp[kf] + self._v_target - v0 - tt * a0) / (h * h)]
            if a_term is not None:
                tgt.append((a_term - a0) / h)
            target = np.array(tgt)                      # (r, 3)
        a_cap = cfg.a_max_m_s2 * (1.0 - 0.5 * cfg.bound_margin)
        jerk = np.clip(jerk, -j_max, j_max)
        for _ in range(8):      # alternating projections: terminal set (jerk box) / acceleration box
            if not beyond:
                corrected = self._terminal_correction(jerk, g, target, j_max, kf)
                if corrected is None:
                    return None
                jerk = corrected
            # acceleration repair (ADMM tolerance): clip the knot accelerations, re-derive the jerk
            acc_k = a0 + h * np.cumsum(jerk, axis=0)
            if np.max(np.abs(acc_k)) <= cfg.a_max_m_s2 * (1.0 + 1e-9):
                break
            acc_k = np.clip(acc_k, -a_cap, a_cap)
            jerk = np.clip(np.diff(np.vstack([a0, acc_k]), axis=0) / h, -j_max, j_max)
        j = np.clip(jerk, -j_max, j_max)
        acc = np.empty((kf + 1, 3))
        vel = np.empty((kf + 1, 3))
        pos = np.empty((kf + 1, 3))
        acc[0], vel[0], pos[0] = a0, v0, p0
        np.cumsum(h * j, axis=0, out=acc[1:])
        acc[1:] += a0
        np.cumsum(h * acc[:-1] + (0.5 * h * h) * j, axis=0, out=vel[1:])
        vel[1:] += v0
        np.cumsum(h * vel[:-1] + (0.5 * h * h) * acc[:-1] + (h ** 3 / 6.0) * j, axis=0, out=pos[1:])
        pos[1:] += p0
        # cheap validation (finite, limits, floor, terminal)
        if not (np.isfinite(pos[kf]).all() and np.isfinite(vel[kf]).all()):
            return None
        if np.max(np.abs(acc[1:])) > cfg.a_max_m_s2 * (1.0 + 1e-6):
            return None
        up, tol = self._up, cfg.terminal_tolerance_m
        if kf > 1 and np.min(pos[1:kf, up] - pp[1:kf, up] - floor_rel) < -tol:
            return None
        if not beyond and (np.max(np.abs(pos[kf] - pp[kf])) > tol
                           or np.max(np.abs(vel[kf] - vp[kf] - self._v_target)) > tol):
            return None
        try:
            return Plan(t_s, h, pos, vel, acc, j, mode)
        except PlanValidationError:
            return None

    @staticmethod
    def _terminal_correction(jerk: FloatArray, g: FloatArray, target: FloatArray, j_max: float,
                             kf: int) -> FloatArray | None:
        """Minimum slack-weighted-norm jerk change reaching ``g @ jerk = target`` (saturated
        intervals do not move), iterated with clipping to ``j_max``."""
        for _ in range(3):
            res = target - g @ jerk                 # (r, 3)
            if np.max(np.abs(res)) < 1e-9 * j_max * kf:
                break
            s_w = np.maximum(j_max - np.abs(jerk), 0.0) + 1e-12 * j_max   # (kf, 3)
            gram = np.einsum("ik,jk,ka->aij", g, g, s_w)                   # (3, r, r)
            try:
                lam = np.linalg.solve(gram, res.T[:, :, None])[:, :, 0]    # (3, r)
            except np.linalg.LinAlgError:
                return None
            jerk = np.clip(jerk + s_w * (g.T @ lam.T), -j_max, j_max)
        return jerk

    def _objective(self, plan: Plan, pp: FloatArray, vp: FloatArray, h: float, kf: int, beyond: bool,
                   mode: PlannerMode, m_f: int = 0) -> float:
        """J(T) of the plan in physical units: eq. 11 (SEARCHING) or eq. 13 at the configured weights."""
        cfg = self.config
        ep = plan.position_m - pp[:kf + 1]
        j = plan.jerk_m_s3
        if mode is PlannerMode.SEARCHING:
            theta = (float(kf) if self._fixed_h is not None else self._m) * h     # the QP's time unit
            val = float(np.sum(ep * ep @ np.array(cfg.q_a_1_m2)))
            val += cfg.r_a_normalised * theta ** 6 * float(np.sum(j * j))
        else:
            ev = plan.velocity_m_s - vp[:kf + 1]
            val = float(np.sum(ep * ep @ np.array(cfg.q_l_pos_1_m2))
                        + np.sum(ev * ev @ np.array(cfg.q_l_vel_s2_m2))
                        + np.sum(j * j @ np.array(cfg.r_l_s6_m2)))
            a_end = plan.acceleration_m_s2[kf]
            horiz = [ax for ax in range(3) if ax != cfg.up_axis]
            val += sum(cfg.w_l_s4_m2[i] * float(a_end[ax]) ** 2 for i, ax in enumerate(horiz))
            if m_f > 0 and not beyond:
                ev_f = ev[kf - m_f:kf][:, horiz]
                a_f = plan.acceleration_m_s2[kf - m_f:kf][:, horiz]
                val += (cfg.q_l_final_vel_s2_m2 * float(np.sum(ev_f * ev_f))
                        + cfg.q_l_final_acc_s4_m2 * float(np.sum(a_f * a_f)))
        if beyond:
            e_p, e_v = ep[kf], plan.velocity_m_s[kf] - vp[kf]
            val += cfg.fixed_terminal_weight * float(e_p @ e_p + e_v @ e_v)
        if self._fixed_h is not None:
            # a knot sum over k_f + 1 knots is ~k_f/N times the variable-h planner's over N + 1 knots of the
            # same trajectory (both are Riemann sums of one integral): normalise, so that J(T) + W_A T^2
            # trades the same quantities at every T
            val *= cfg.horizon_steps / kf
        return val


def _relative_state(vehicle: VehicleKinematics, platform: PlatformPrediction, t_s: float,
                    a_max: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    pp, vp = platform.predict(t_s)
    acc = np.clip(vehicle.acceleration_m_s2, -a_max, a_max) - platform.acceleration_m_s2
    return vehicle.position_m - pp, vehicle.velocity_m_s - vp, acc


def eq12_time_to_go(rel_pos_m: FloatArray, rel_vel_m_s: FloatArray, config: MpcConfig) -> float:
    """Robust eq. 12: ``T = |P_r| / (V_r . e_r)``, s (``P_r``, ``V_r`` = vehicle minus platform).

    A closing speed below ``min_closing_speed_m_s`` (receding platform, zero relative velocity) is
    replaced by that speed; a distance below ``min_distance_m`` gives ``N h_min``. The result is
    clamped to ``[N h_min, N h_max]``. Non-finite input gives NaN.
    """
    if not (np.all(np.isfinite(rel_pos_m)) and np.all(np.isfinite(rel_vel_m_s))):
        return math.nan
    dist = float(np.linalg.norm(rel_pos_m))
    if dist < config.min_distance_m:
        return config.t_go_min_s
    closing = -float(np.dot(rel_vel_m_s, rel_pos_m)) / dist
    t = dist / max(closing, config.min_closing_speed_m_s)
    return min(max(t, config.t_go_min_s), config.t_go_max_s)


_SolveT = Callable[[float, float, VehicleKinematics, PlatformPrediction, PlannerMode, bool], _Candidate]


class _Evaluator:
    """Search objective ``T -> J(T) + W_A T^2`` (loose-tolerance search QPs), remembering the best.

    ``solve(t_s, t_go, vehicle, platform, mode, search)`` is the planner's ``_solve_t`` (variable h:
    ``h = T/N``; fixed h: T on the grid).
    """

    def __init__(self, solve: _SolveT, t_s: float, vehicle: VehicleKinematics,
                 platform: PlatformPrediction, mode: PlannerMode) -> None:
        self.solve, self.t_s, self.vehicle, self.platform = solve, t_s, vehicle, platform
        self.mode = mode
        self.best: _Candidate | None = None
        self.n_eval = 0

    def __call__(self, t_go: float) -> float:
        c = self.solve(self.t_s, t_go, self.vehicle, self.platform, self.mode, True)
        self.n_eval += 1
        if c.status is PlanStatus.SOLVED and (self.best is None or c.objective < self.best.objective):
            self.best = c
        return c.objective


class LandingPlanner:
    """Variable-sampling-time landing MPC (h = T_A / N), see the module docstring.

    Parameters
    ----------
    config : MpcConfig
    """

    def __init__(self, config: MpcConfig) -> None:
        self.config = config
        self._core = _PlannerCore(config, config.horizon_steps, velocity_rows_every_knot=False,
                                  weight_h_ref_s=config.weight_reference_h_s)
        for mode in PlannerMode:        # build every OSQP instance now, not inside the first search
            self._core._qp_set(mode, True)
        self._last_mode: PlannerMode | None = None
        self._replans_since_search = 0
        self._t_max = config.t_go_max_s          # the T_A search's upper end, s
        self._t_far_max = config.t_go_far_max_s  # the last-resort ladder's, s

    @property
    def last_valid_plan(self) -> Plan | None:
        """The most recent plan that passed validation (None before the first)."""
        return self._core.last_valid_plan

    def reset(self) -> None:
        """Forget the last plan and the committed touchdown time."""
        self._core.last_valid_plan = None
        self._last_mode = None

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
            Time-to-go, s; h = t_go_s / N (no clamping to [h_min, h_max]).
        """
        t_start = time.perf_counter()
        if not self._inputs_ok(t_s, vehicle, platform) or not (math.isfinite(t_go_s) and t_go_s > 0):
            return self._fail(PlanStatus.INVALID_INPUT, t_start, 0, math.nan)
        cand = self._solve_t(t_s, t_go_s, vehicle, platform, mode)
        return self._finish(cand, t_start, searched=False, n_solves=1)

    def _solve_t(self, t_s: float, t_go_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
                 mode: PlannerMode, search: bool = False) -> _Candidate:
        """One QP (3 axes) at time-to-go ``t_go_s``: here ``h = T/N``, N knots."""
        n = self.config.horizon_steps
        return self._core.solve(t_s, t_go_s / n, n, vehicle, platform, mode, search=search)

    def _h_of(self, t_go_s: float) -> float:
        """The sampling time a plan with time-to-go ``t_go_s`` has, s."""
        return t_go_s / self.config.horizon_steps

    def plan(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
             mode: PlannerMode) -> PlanResult:
        """Replan from the current state (never raises on bad numbers: see ``PlanStatus``).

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
        if not self._inputs_ok(t_s, vehicle, platform):
            return self._fail(PlanStatus.INVALID_INPUT, t_start, 0, math.nan)
        last = self._core.last_valid_plan
        tracked: float | None = None
        if last is not None:
            # the committed touchdown time survives a mode switch (SEARCHING -> LANDING)
            tracked = last.t_end_s - t_s
            if tracked < cfg.t_go_final_s:
                return PlanResult(PlanStatus.FINAL_APPROACH, last, time.perf_counter() - t_start, 0,
                                  tracked, self._h_of(tracked))
        n_solves = 0
        cand: _Candidate | None = None
        if self._last_mode is not mode:
            # mode switch: keep flying the committed touchdown time with the new objective (a re-search
            # here would re-choose T_A under a different J and jump the plan)
            self._replans_since_search = 0
        due = tracked is None or self._replans_since_search + 1 >= cfg.search_every_n_replans
        if tracked is not None and not due:
            cand = self._solve_t(t_s, tracked, vehicle, platform, mode)
            n_solves = 1
            if cand.status is PlanStatus.SOLVED:
                self._replans_since_search += 1
                return self._finish(cand, t_start, searched=False, n_solves=n_solves)
        rel_p, rel_v, rel_a = _relative_state(vehicle, platform, t_s, cfg.a_max_m_s2)
        v_target = np.zeros(3)
        v_target[cfg.up_axis] = -cfg.touchdown_vertical_speed_m_s
        try:
            t_star = time_optimal_bound(rel_p, rel_v, rel_a, cfg.a_max_m_s2, cfg.j_max_m_s3, v_target)
        except TimeOptimalError:
            return self._fail(PlanStatus.SOLVER_ERROR, t_start, 0, math.nan)
        t_lo = max(t_star * (1.0 + cfg.t_go_margin), cfg.t_go_min_s)
        if t_lo > self._t_far_max:
            return self._fail(PlanStatus.INFEASIBLE, t_start, 0, t_star)
        t12 = eq12_time_to_go(rel_p, rel_v, cfg)
        t_hi = min(self._t_max, cfg.search_upper_factor * max(t12, t_lo))
        keep: _Candidate | None = None
        if tracked is not None and cand is None and tracked <= self._t_far_max:
            keep = self._solve_t(t_s, tracked, vehicle, platform, mode)
            n_solves += 1
            if keep.status is not PlanStatus.SOLVED:
                keep = None
        ev = _Evaluator(self._solve_t, t_s, vehicle, platform, mode)
        best: _Candidate | None
        if keep is None and tracked is not None and tracked <= self._t_far_max:
            # the committed touchdown became infeasible (a lagged state, a new prediction): move it a
            # little later rather than re-choosing T from scratch, which jumps the plan by seconds
            for factor in SLIP_FACTORS:
                t_slip = min(tracked * factor, self._t_far_max)
                c = self._solve_t(t_s, t_slip, vehicle, platform, mode)
                n_solves += 1
                if c.status is PlanStatus.SOLVED:
                    self._replans_since_search = 0
                    return self._finish(c, t_start, searched=True, n_solves=n_solves)
        if keep is not None:
            # the committed touchdown is feasible: only a shorter one may replace it
            best = self._shorten(ev, keep, t_lo)
        else:
            best = self._golden(ev, t_lo, max(t_hi, t_lo))
            t_try = max(t_hi, t_lo)
            while best is None and t_try < self._t_far_max:     # last resort: ladder up to N far_h_max
                t_try = min(2.0 * t_try, self._t_far_max)
                ev(t_try)
                best = ev.best
        n_solves += ev.n_eval
        self._replans_since_search = 0
        if best is None and np.any(vehicle.acceleration_m_s2 != 0.0):
            # relax the initial acceleration (a lagged/noisy plan acceleration can make every T
            # infeasible): halve it, then start from zero acceleration
            for factor in (0.5, 0.0):
                relaxed = VehicleKinematics(vehicle.position_m, vehicle.velocity_m_s,
                                            factor * vehicle.acceleration_m_s2)
                best, n = self._fresh_search(t_s, relaxed, platform, mode, t_hi)
                n_solves += n
                if best is not None:
                    break
        if best is None:
            if last is not None and tracked is not None and tracked < cfg.late_fallback_t_go_s:
                # a second or two before touchdown: fly the committed plan out rather than fail
                return PlanResult(PlanStatus.FINAL_APPROACH, last, time.perf_counter() - t_start, 0,
                                  tracked, self._h_of(tracked), True, n_solves)
            status = cand.status if cand is not None else PlanStatus.INFEASIBLE
            return self._fail(status, t_start, 0, t_lo, searched=True, n_solves=n_solves)
        return self._finish(best, t_start, searched=True, n_solves=n_solves)

    def _fresh_search(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
                      mode: PlannerMode, t_hi: float) -> tuple[_Candidate | None, int]:
        """Golden-section search on ``[T_lo(vehicle), t_hi]`` then a ladder up to ``N h_max``."""
        cfg = self.config
        rel_p, rel_v, rel_a = _relative_state(vehicle, platform, t_s, cfg.a_max_m_s2)
        v_target = np.zeros(3)
        v_target[cfg.up_axis] = -cfg.touchdown_vertical_speed_m_s
        try:
            t_star = time_optimal_bound(rel_p, rel_v, rel_a, cfg.a_max_m_s2, cfg.j_max_m_s3, v_target)
        except TimeOptimalError:
            return None, 0
        t_lo = max(t_star * (1.0 + cfg.t_go_margin), cfg.t_go_min_s)
        if t_lo > self._t_far_max:
            return None, 0
        ev = _Evaluator(self._solve_t, t_s, vehicle, platform, mode)
        best = self._golden(ev, t_lo, max(t_hi, t_lo))
        t_try = max(t_hi, t_lo)
        while best is None and t_try < self._t_far_max:
            t_try = min(2.0 * t_try, self._t_far_max)
            ev(t_try)
            best = ev.best
        return best, ev.n_eval

    # ------------------------------------------------------------------ helpers
    def _shorten(self, ev: _Evaluator, keep: _Candidate, lo: float) -> _Candidate:
        """Downhill search from the committed T towards ``lo`` (loose-tolerance solves).

        One probe ``T_keep (1 - search_step)``; if it does not beat ``T_keep`` by the hysteresis
        the committed time stays (2 solves in all, the common case). Otherwise the step grows by the
        golden ratio until the criterion rises (or ``lo``), then one parabolic step refines the
        bracket; at most ``search_evaluations`` solves.
        """
        cfg = self.config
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
            tn = max(lo, tb - (1.0 + 1.0 / _GOLDEN) * (ta - tb))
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

    def _golden(self, ev: _Evaluator, lo: float, hi: float) -> _Candidate | None:
        """Golden-section search of J(T) + W_A T^2 on [lo, hi]; infeasible T cost +inf."""
        a, b = lo, hi
        if b - a < 1e-6:
            ev(a)
            return ev.best
        c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
        fc, fd = ev(c), ev(d)
        while ev.n_eval < self.config.search_evaluations:
            # ties (both infeasible) move up: infeasibility lives at short T.
            if fc < fd:
                b, d, fd = d, c, fc
                c = b - _GOLDEN * (b - a)
                fc = ev(c)
            else:
                a, c, fc = c, d, fd
                d = a + _GOLDEN * (b - a)
                fd = ev(d)
        return ev.best

    def _inputs_ok(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction) -> bool:
        return bool(math.isfinite(t_s) and np.all(np.isfinite(vehicle.position_m))
                    and np.all(np.isfinite(vehicle.velocity_m_s))
                    and np.all(np.isfinite(vehicle.acceleration_m_s2)) and platform.is_finite())

    def _finish(self, cand: _Candidate, t_start: float, searched: bool, n_solves: int) -> PlanResult:
        if cand.status is PlanStatus.SOLVED and cand.plan is not None:
            self._core.last_valid_plan = cand.plan
            self._last_mode = cand.plan.mode
            return PlanResult(PlanStatus.SOLVED, cand.plan, time.perf_counter() - t_start, cand.iterations,
                              cand.t_go_s, self._h_of(cand.t_go_s), searched, n_solves)
        return self._fail(cand.status, t_start, cand.iterations, cand.t_go_s, searched, n_solves)

    def _fail(self, status: PlanStatus, t_start: float, iterations: int, t_go: float,
              searched: bool = False, n_solves: int = 0) -> PlanResult:
        h = self._h_of(t_go) if math.isfinite(t_go) else math.nan
        return PlanResult(status, self._core.last_valid_plan, time.perf_counter() - t_start, iterations,
                          t_go, h, searched, n_solves)


class FixedStepPlanner(LandingPlanner):
    """Baseline: the same planner with a constant sampling time (see the module docstring).

    Same model, constraints, terminal conditions, objective and T_A criterion/search as
    :class:`LandingPlanner`; only the grid differs: knots every ``h_s`` and the touchdown on a grid
    point, ``T_A = k_f h_s`` with ``k_f <= n_knots`` (shrinking horizon).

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
        if not (math.isfinite(h_s) and h_s > 0 and n_knots >= 2):
            raise MpcConfigError("FixedStepPlanner: h_s > 0 and n_knots >= 2 required")
        self.config = config
        self.h_s = float(h_s)
        self.n_knots = int(n_knots)
        # shrinking horizon: QPs of n_knots, n_knots/2, ... knots (down to N), each solve on the smallest
        # that holds its k_f knots (a 200-knot QP with 190 idle knots would cost the baseline for nothing);
        # the largest core also keeps the last valid plan
        sizes = [self.n_knots]
        while (sizes[-1] + 1) // 2 >= max(config.horizon_steps, 2):
            sizes.append((sizes[-1] + 1) // 2)
        self._cores = [_PlannerCore(config, m, velocity_rows_every_knot=True,
                                    weight_h_ref_s=config.weight_reference_h_s, fixed_h_s=self.h_s)
                       for m in sorted(sizes)]
        self._core = self._cores[-1]
        for core in self._cores:
            for mode in PlannerMode:
                core._qp_set(mode, True)
        self._last_mode = None
        self._replans_since_search = 0
        horizon = self.n_knots * self.h_s
        self._t_max = min(config.t_go_max_s, horizon)
        self._t_far_max = min(config.t_go_far_max_s, horizon)
        # solves of this replan by (terminal knot, mode, search, vehicle state): the T_A search's
        # candidates are rounded to the grid, and a knot already solved is not solved again
        self._memo: dict[tuple[object, ...], _Candidate] = {}

    def _knots(self, t_go_s: float) -> int:
        """The terminal knot of time-to-go ``t_go_s``: the nearest grid point, 1..n_knots."""
        return min(max(1, int(round(t_go_s / self.h_s))), self.n_knots)

    def _solve_t(self, t_s: float, t_go_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
                 mode: PlannerMode, search: bool = False) -> _Candidate:
        """One QP (3 axes) with the touchdown at the grid point nearest ``t_go_s``."""
        k = self._knots(t_go_s)
        key = (k, mode, search, vehicle.position_m.tobytes(), vehicle.velocity_m_s.tobytes(),
               vehicle.acceleration_m_s2.tobytes())
        hit = self._memo.get(key)
        if hit is None:
            core = next(c for c in self._cores if c.n >= k)
            hit = core.solve(t_s, self.h_s, k, vehicle, platform, mode, search=search)
            self._memo[key] = hit
        return hit

    def _h_of(self, t_go_s: float) -> float:
        return self.h_s

    def reset(self) -> None:
        """Forget the last plan and the committed touchdown time."""
        super().reset()
        self._memo = {}

    def plan(self, t_s: float, vehicle: VehicleKinematics, platform: PlatformPrediction,
             mode: PlannerMode, t_go_s: float | None = None) -> PlanResult:
        """Replan with fixed h (never raises on bad numbers).

        Without ``t_go_s``: exactly :meth:`LandingPlanner.plan` (T_A search, tracking of the committed
        touchdown, slips, final approach) with every candidate T on the grid. ``t_go_s`` (benchmarks)
        forces one solve with the touchdown at knot ``ceil(t_go_s / h)``; beyond ``n_knots`` the terminal
        equality is replaced by the terminal cost (``fixed_terminal_weight``).
        """
        self._memo = {}
        if t_go_s is None:
            return super().plan(t_s, vehicle, platform, mode)
        t_start = time.perf_counter()
        last = self._core.last_valid_plan
        if not (self._inputs_ok(t_s, vehicle, platform) and math.isfinite(t_go_s)):
            return PlanResult(PlanStatus.INVALID_INPUT, last, time.perf_counter() - t_start, 0, math.nan,
                              self.h_s)
        k_term = int(math.ceil(t_go_s / self.h_s - 1e-9))
        if k_term < 1:
            return PlanResult(PlanStatus.FINAL_APPROACH, last, time.perf_counter() - t_start, 0, t_go_s,
                              self.h_s)
        core = next((c for c in self._cores if c.n >= k_term), self._core)
        cand = core.solve(t_s, self.h_s, k_term, vehicle, platform, mode)
        if cand.status is PlanStatus.SOLVED and cand.plan is not None:
            self._core.last_valid_plan = cand.plan
            return PlanResult(PlanStatus.SOLVED, cand.plan, time.perf_counter() - t_start, cand.iterations,
                              t_go_s, self.h_s, False, 1)
        return PlanResult(cand.status, last, time.perf_counter() - t_start, cand.iterations, t_go_s,
                          self.h_s, False, 1)
