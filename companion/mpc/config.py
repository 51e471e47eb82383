"""Landing-MPC parameters (``MpcConfig``, the ``[mpc]`` table) and the planner's exceptions.

See docs/planner.md for the formulation these parameters enter and why the defaults are what they are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from companion.mpc.qp import OsqpSettings


class MpcError(Exception):
    """Base of the planner's exceptions."""


class MpcConfigError(MpcError, ValueError):
    """An ``MpcConfig`` field is out of range."""


def _vec3(name: str, v: Sequence[float]) -> tuple[float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != 3:
        raise MpcConfigError(f"{name}: expected 3 values, got {len(t)}")
    return (t[0], t[1], t[2])


@dataclass(frozen=True)
class MpcConfig:
    """Landing-MPC parameters (SI units; frames are the caller's), see docs/planner.md.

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
        W_A, the weight of T_A^2 in the T_A criterion ``W_A T^2 + E(T)``, 1/s^2, >= 0: the knob that trades
        time against effort (E, the plan's acceleration effort, falls with T). Larger: sooner, harder
        touchdowns. With ``time_criterion = "paper"`` it is eq. 11's W_A (criterion ``J(T) + W_A T^2``).
    time_criterion : str
        How T_A is chosen: ``"effort"`` (default) minimises ``W_A T^2 + E(T)``; ``"paper"`` minimises eq.
        11's (or eq. 13's) ``J(T) + W_A T^2`` — J, a knot sum of the relative position, grows with T on
        every approach flown, so that minimum sits at the shortest feasible T whatever W_A is.
    r_a_normalised : float
        SEARCHING only: regularisation weight on the horizon-normalised jerk ``(j T^3 / L)^2``
        (dimensionless, relative to Q_A on ``(e_p / L)^2``; [0, 10]). Not in eq. 11: it makes the
        otherwise bang-bang eq. 11 QP well-posed for OSQP and keeps SEARCHING plans off the limits.
    q_l_pos_1_m2, q_l_vel_s2_m2 : 3-tuple of float
        Diagonal of Q_L (eq. 13) on relative position (1/m^2) and velocity (s^2/m^2), >= 0.
    r_l_s6_m2 : 3-tuple of float
        Diagonal of R_L (eq. 13) on jerk, s^6/m^2, > 0.
    w_l_s4_m2 : 2-tuple of float
        Diagonal of W_L (eq. 13) on the terminal horizontal acceleration, s^4/m^2, >= 0.
    touchdown_vertical_speed_m_s : float
        Terminal relative vertical speed, downward, m/s, [0, 2].
    h_min_s, h_max_s : float
        Sampling-time range, s, 0 < h_min < h_max <= 2; the T_A search's time-to-go range is
        ``[N h_min, min(N, weight_reference_knots) h_max]`` (``t_go_max_s``).
    track_frame_candidates : str
        Which T_A candidates whose plan is too fast for the per-axis speed box are solved again in the
        platform's track frame (``companion.mpc.track_frame``, docs/planner.md): ``"all"`` (default, since
        2026-12-21) every such candidate, with the acceleration and jerk boxes inside their discs, and eq.
        14's turned when that finds nothing (Sim A 1.44-1.48x the bound); ``"fallback"`` only when a search
        finds nothing else in its bracket, with eq. 14's boxes turned (1.64-1.68x; 22 deg of tilt on Sim A
        against 28-30). ``LandingPlanner.plan(cautious=True)`` flies "fallback" whatever this says (the
        guidance asks it while the setpoint link is irregular).
    terminal_acceleration_free : bool
        Leave the terminal acceleration free (True) or pin it to the platform's in both modes (False,
        default): a SEARCHING plan free to arrive still braking commits to a touchdown time the LANDING
        plan, which pins it, cannot fly, and the mode switch slips it (docs/planner.md).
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
        Search lower bound ``T_lo = (1 + t_go_margin) T*``, [0, 2]. The bound ``T*`` is ruckig's with the
        vehicle's limits, so T_lo only keeps the search off the exact edge (where the QP is degenerate);
        what keeps the chosen T away from the feasibility edge is the effort in the criterion.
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
        LANDING: sampling time at which Q_L, R_L, W_L are the physical eq. 13 weights on a grid of
        ``weight_reference_knots`` knots, s, (0, 2]. At other h the QP uses the time-scaled weights
        ``Q_L,vel (h/h_ref)^2``, ``R_L (h/h_ref)^6``, ``W_L (h/h_ref)^4`` (h-free in horizon-normalised
        units, so P never changes; docs/planner.md).
    weight_reference_knots : int
        The knot count the per-knot weights (eq. 11, 13) and ``landing_final_knots`` are given for (the
        paper's N = 20), [4, 200]. A QP of N knots is the same continuous problem: its knot sums are
        normalised to this many knots, its time reference is ``weight_reference_knots * h_ref`` (not
        ``N h_ref``, which would weaken the jerk weight as N^6 and leave OSQP a degenerate QP at large N)
        and its settling window spans ``landing_final_knots N / weight_reference_knots`` knots.
    final_approach_t_go_s : float
        Once the committed (tracked) time-to-go falls below ``max(N h_min, final_approach_t_go_s)`` the
        planner stops replanning (``FINAL_APPROACH``) and the caller flies out the last plan, s, [0, 5].
    descent_corridor_speed_m_s, descent_corridor_height_m : float
        Descent corridor: at knot k the height above the *predicted* touchdown point must be at least
        ``min(descent_corridor_height_m, v_d * tau_k)``, ``v_d = min(descent_corridor_speed_m_s,
        touchdown_vertical_speed_m_s)`` (a steeper corridor would be infeasible at the end), ``tau_k`` =
        time-to-go at the knot (both modes), so the vehicle comes down onto the roof from above in the last
        second(s), never from the side. The default sits below the touchdown speed on purpose: a corridor
        as steep as the touchdown speed is tangent to every plan's end, a degenerate vertex for OSQP. If
        the vehicle is already lower, the floor is its current height less the slack (it may not descend
        further before the corridor allows). 0 disables.
    max_speed_m_s : float
        A plan whose horizontal speed exceeds this anywhere is infeasible, m/s, (0, 100] (the vehicle's
        top speed, PX4's MPC_XY_VEL_MAX).
    far_h_max_s : float
        When no T_A up to ``t_go_max_s`` is feasible (a receding platform that needs longer at
        ``max_speed_m_s``), the last-resort ladder goes on up to ``N far_h_max_s``, s, [h_max, 10]; such a
        long committed T is then tracked, not re-searched, until it is back under ``t_go_max_s``.
    rendezvous_max_s : float
        The rendezvous test (``companion.guidance.feasibility``) calls a platform unreachable when even the
        time-optimal touchdown is later than ``min(rendezvous_max_s, N far_h_max_s)``, s, [1, 600]. Below the
        ladder's top, it leaves the QP room: with 2-3 s steps the QP's touchdown comes 1.3-1.9x later
        than the jerk-limited bound where the closing speed is small (a chase near the top speed).
    descent_corridor_slack_m : float
        Where the vehicle is on or below the corridor, the floor sits this far (plus half a second of
        its current descent) below it, m, [0, 5] (see ``PlannerCore``'s altitude floor).
    landing_terminal_accel_max_m_s2 : float
        LANDING with the pinned terminal acceleration: the pin is the platform's acceleration *predicted
        at touchdown* (the predictor's, not the current estimate), its horizontal norm capped at this
        value, m/s^2, >= 0. The cap is a tilt budget: a vehicle matching a platform in a tight turn
        touches down tilted by the turn's acceleration; 0.2 m/s^2 is ~1.2 deg, which leaves room for the
        autopilot's roll-out transient on top. The relative acceleration left over only matters through
        the touchdown-timing error.
    landing_final_knots : int
        LANDING: the last this many knots (before the terminal one) also carry the horizontal weights
        below, 0..N-1 (0: off). In knots, not seconds, so P stays constant (time-scaled like Q_L).
    landing_settle_s : float
        LANDING: also every knot within this time-to-go of touchdown (s, [0, 5], 0: off) carries those
        weights (the larger of the two windows): horizontally settled over the roof for the last
        fraction of a second, so a touchdown that comes early (a height bias) does not catch the vehicle
        mid-manoeuvre. In seconds, so P changes with h (an OSQP ``update(Px)`` whenever the window's
        knot count changes).
    q_l_final_vel_s2_m2, q_l_final_acc_s4_m2 : float
        Horizontal relative-velocity (s^2/m^2) and vehicle-acceleration (s^4/m^2) weights on those
        knots, physical at ``weight_reference_h_s``, >= 0: arrive over the roof settled (small relative
        velocity, small tilt) rather than still manoeuvring at touchdown.
    solver : str
        The QP solver: ``"daqp"`` (default: DAQP's dual active set on the QP condensed onto the jerk; exact,
        tells infeasibility at once) or ``"osqp"`` (ADMM on the sparse QP). The fixed-h baseline always uses
        OSQP (its constraint matrix changes with every terminal knot). Why: docs/planner.md, "Solver".
    stack_axes : bool
        Solve the 3 axes as one stacked QP (True) or 3 separate QPs (False).
    osqp : OsqpSettings
    """

    horizon_steps: int = 20
    up_axis: int = 2
    a_max_m_s2: float = 5.0
    j_max_m_s3: float = 10.0
    q_a_1_m2: tuple[float, float, float] = (1.0, 1.0, 1.0)
    w_a_1_s2: float = 0.3
    time_criterion: str = "effort"
    r_a_normalised: float = 1e-2
    q_l_pos_1_m2: tuple[float, float, float] = (1.0, 1.0, 1.0)
    q_l_vel_s2_m2: tuple[float, float, float] = (0.1, 0.1, 0.1)
    r_l_s6_m2: tuple[float, float, float] = (0.01, 0.01, 0.01)
    w_l_s4_m2: tuple[float, float] = (100.0, 100.0)
    touchdown_vertical_speed_m_s: float = 0.4
    h_min_s: float = 0.005
    h_max_s: float = 1.0
    track_frame_candidates: str = "all"
    terminal_acceleration_free: bool = False
    landing_terminal_acceleration_pinned: bool = True
    late_fallback_t_go_s: float = 2.0
    min_closing_speed_m_s: float = 1.0
    min_distance_m: float = 0.01
    t_go_margin: float = 0.05
    search_evaluations: int = 6
    search_every_n_replans: int = 10
    search_upper_factor: float = 2.0
    search_hysteresis: float = 0.01
    search_step: float = 0.03
    bound_margin: float = 3e-3
    terminal_tolerance_m: float = 1e-3
    fixed_terminal_weight: float = 100.0
    weight_reference_h_s: float = 0.05
    weight_reference_knots: int = 20
    final_approach_t_go_s: float = 0.4
    descent_corridor_speed_m_s: float = 0.3
    descent_corridor_height_m: float = 1.0
    descent_corridor_slack_m: float = 0.1
    max_speed_m_s: float = 15.0
    far_h_max_s: float = 2.0
    rendezvous_max_s: float = 40.0
    landing_terminal_accel_max_m_s2: float = 0.2
    landing_final_knots: int = 3
    landing_settle_s: float = 0.0
    q_l_final_vel_s2_m2: float = 100.0
    q_l_final_acc_s4_m2: float = 3.0
    solver: str = "daqp"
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
            (self.time_criterion in ("effort", "paper"), "time_criterion in {effort, paper}"),
            (self.solver in ("daqp", "osqp"), "solver in {daqp, osqp}"),
            (self.track_frame_candidates in ("fallback", "all"), "track_frame_candidates in {fallback, all}"),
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
            (4 <= self.weight_reference_knots <= 200, "weight_reference_knots in [4, 200]"),
            (0 <= self.final_approach_t_go_s <= 5, "final_approach_t_go_s in [0, 5]"),
            (0 <= self.late_fallback_t_go_s <= 10, "late_fallback_t_go_s in [0, 10]"),
            (0 <= self.descent_corridor_speed_m_s <= 10, "descent_corridor_speed_m_s in [0, 10]"),
            (0 <= self.descent_corridor_height_m <= 20, "descent_corridor_height_m in [0, 20]"),
            (0 <= self.descent_corridor_slack_m <= 5, "descent_corridor_slack_m in [0, 5]"),
            (0 < self.max_speed_m_s <= 100, "max_speed_m_s in (0, 100]"),
            (self.h_max_s <= self.far_h_max_s <= 10, "far_h_max_s in [h_max_s, 10]"),
            (1 <= self.rendezvous_max_s <= 600, "rendezvous_max_s in [1, 600]"),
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
        """Longest time-to-go of the T_A search, ``min(N, N_ref) h_max``, s (``N_ref`` =
        ``weight_reference_knots``). Above the reference grid a longer horizon refines the plan but does
        not widen the search: the golden section's few solves would spread over a wider bracket and land
        later; longer plans are the ladder's (``t_go_far_max_s``)."""
        return min(self.horizon_steps, self.weight_reference_knots) * self.h_max_s

    @property
    def rendezvous_limit_s(self) -> float:
        """The latest time-optimal touchdown the rendezvous test accepts, ``min(rendezvous_max_s, N
        far_h_max)``, s."""
        return min(self.rendezvous_max_s, self.t_go_far_max_s)

    @property
    def t_go_far_max_s(self) -> float:
        """Longest time-to-go at all, ``N max(h_max, far_h_max)``: the last-resort ladder's, s."""
        return self.horizon_steps * max(self.h_max_s, self.far_h_max_s)
