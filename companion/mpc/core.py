"""The landing QP core: OSQP instances per mode, the per-solve bounds, the exact plan reconstruction.

One :meth:`PlannerCore.solve` is one candidate time-to-go: the QP of eq. 14 with the eq. 11/13 objective
at a given sampling time and terminal knot, rebuilt into an exact ZOH plan and scored with the T_A
criterion. Formulation, units and why no polish: docs/planner.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from companion.mpc.config import MpcConfig
from companion.mpc.dense_qp import CondensedAxes, CondensedQp
from companion.mpc.qp import OSQP_INFTY, LandingQp, QpStatus, QpTag, gather_axes
from companion.mpc.rebuild import PlanRebuilder
from companion.mpc.track_frame import TrackFrame, inscribed_speed_box
from companion.mpc.types import (
    FloatArray,
    Plan,
    PlannerMode,
    PlanStatus,
    PlatformPrediction,
    VehicleKinematics,
)

_INF = math.inf
_A_TERM_DT_S = 1e-2     # the backward difference of the predicted velocity at touchdown, s
AnyQp = LandingQp | CondensedQp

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
class Candidate:
    """One solved (or failed) candidate time-to-go: its status, plan and T_A criterion."""

    t_go_s: float
    status: PlanStatus
    plan: Plan | None
    objective: float      # J(T) + W_A T^2 in physical units, inf if infeasible
    iterations: int
    track: TrackFrame | None = None     # the frame the plan was solved in (None: the planner's own)


class PlannerCore:
    """The landing QP of one knot count: OSQP instances per mode, bound templates, plan reconstruction.

    Per solve only the bound arrays ``l``/``u`` are rewritten in place, ``P`` is constant per (mode,
    terminal knot) (h-free weights) and the returned plan is rebuilt exactly from the QP jerk after a
    minimum-norm terminal correction, so no OSQP polish is needed for exact terminal conditions
    (docs/planner.md, "Numerics").

    Parameters
    ----------
    config : MpcConfig
    n_knots : int
        Number of intervals of the QP (the variable-h planner: N).
    velocity_rows_every_knot : bool
        Relative-velocity rows at every knot (the fixed-h grid, whose touchdown knot moves) or only at N.
    weight_h_ref_s : float
        Sampling time at which the eq. 13 weights are physical, s.
    fixed_h_s : float, optional
        The fixed-step baseline's sampling time, s: the QP time unit is then the time-to-go of each
        solve, ``theta = k_f h`` (one ``update(Px, Ax)`` whenever ``k_f`` changes), the horizon-unit
        weights are the variable-h planner's (``T_ref = N h_ref``) and the T_A criterion's knot sums are
        normalised to N knots (x N/k_f).
    """

    def __init__(self, config: MpcConfig, n_knots: int, velocity_rows_every_knot: bool,
                 weight_h_ref_s: float, fixed_h_s: float | None = None) -> None:
        self.config = config
        self.n_knots = n = int(n_knots)
        # QP time unit theta = m h (m = n: horizon-normalised, tau = t / T); fixed h: m = k_f per solve
        self._m = float(n)
        self._h_ref = float(weight_h_ref_s)
        self._fixed_h = fixed_h_s
        # horizon-unit weights' time reference: T_ref = N_ref h_ref, whatever the knot count
        self._t_ref = config.weight_reference_knots * self._h_ref
        # the variable-h grid's knot sums over N knots, normalised to N_ref (the weights' reference grid)
        self._knot_norm = 1.0 if fixed_h_s is not None else config.weight_reference_knots / float(n)
        self._stack = config.stack_axes
        self._vel_every = velocity_rows_every_knot
        self._qps: dict[tuple[PlannerMode, bool], list[AnyQp]] = {}
        self._joint: dict[tuple[PlannerMode, bool], CondensedAxes] = {}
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
        self._rebuild = PlanRebuilder(config)
        self._v_target = np.zeros(3)
        self._v_target[config.up_axis] = -config.touchdown_vertical_speed_m_s
        self._v_target_l = self._v_target.tolist()
        self._up = config.up_axis
        self._horiz = [ax for ax in range(3) if ax != config.up_axis]
        self._horiz_slice = slice(self._horiz[0], self._horiz[1] + 1, self._horiz[1] - self._horiz[0])
        self._aj_row = np.empty(self.n_con - self._off[4])     # the acceleration and jerk rows' limits

    def build_search_instances(self) -> None:
        """Build the T_A search's OSQP instances of every mode now, not inside the first search."""
        for mode in PlannerMode:
            self._qp_set(mode, True)

    def _qp_set(self, mode: PlannerMode, search: bool) -> list[AnyQp]:
        """The QP instances of a mode: DAQP on the condensed QP (``[mpc] solver = "daqp"``, the variable-h
        grid) or OSQP; ``search`` instances keep their own warm starts (OSQP: the loose ``eps_search``)."""
        key = (mode, search)
        qps = self._qps.get(key)
        if qps is None and self.config.solver == "daqp" and self._fixed_h is None and not self._stack:
            dense: list[AnyQp] = [CondensedQp(self.n_knots, self._vel_every, 1.0 / self._m,
                                              tag=QpTag(mode.value, search, ax)) for ax in range(3)]
            self._qps[key] = qps = dense
            self._joint[key] = CondensedAxes(dense)      # type: ignore[arg-type]
        if qps is None:
            s = self.config.osqp
            if search:
                # ADMM's iterations grow with the knots: the cap is per reference grid of knots
                cap = int(s.max_iter_search * max(1.0, self.n_knots / self.config.weight_reference_knots))
                s = dataclasses.replace(s, eps_abs=s.eps_search, eps_rel=s.eps_search, max_iter=cap)
            step = 1.0 / self._m      # tau = t / theta, theta = m h
            if self._stack:
                qps = [LandingQp(self.n_knots, 3, self._vel_every, s, step, QpTag(mode.value, search, -1))]
            else:
                qps = [LandingQp(self.n_knots, 1, self._vel_every, s, step, QpTag(mode.value, search, ax))
                       for ax in range(3)]
            self._qps[key] = qps
        return qps

    # ------------------------------------------------------------------ problem assembly
    def solve(self, t_s: float, h_s: float, k_term: int, vehicle: VehicleKinematics,
              platform: PlatformPrediction, mode: PlannerMode, search: bool = False,
              wide: bool = False, track_first: bool = False) -> Candidate:
        """One candidate: the QP at sampling time ``h_s`` with the touchdown at knot ``k_term``.

        ``k_term`` in 1..n_knots; beyond ``n_knots`` the terminal equality becomes a terminal cost.
        ``search`` uses the loose-tolerance search instances (their own warm starts, a low iteration cap,
        no retry: a candidate that does not converge is a bad candidate). Otherwise an inaccurate or
        unvalidated result is retried once at ``eps = osqp.eps_retry`` (warm). A plan of the per-axis
        speed box that is faster than the top speed is refused, or solved again in the platform's track
        frame with a box inside the speed disc (``companion.mpc.track_frame``): with ``wide``, with eq. 14's
        acceleration and jerk boxes turned; else, with ``MpcConfig.track_frame_candidates = "all"``, with
        the squares inside their discs (``TrackFrame.box_scale``); ``Candidate.track`` says which.
        ``track_first`` (with "all", not ``wide``): the caller expects the per-axis plan to be too fast (a
        longer T of this search was, or the committed plan is a track-frame one): solve in the track frame
        at once. Its QP is a restriction of the per-axis one (its boxes lie inside eq. 14's), so a wrong
        guess costs optimality, never feasibility.
        """
        track = None
        if track_first and not wide and self._resolves_too_fast(wide):
            track = inscribed_speed_box(vehicle, platform, t_s, k_term * float(h_s), self.config)
        cand = self._solve_once(t_s, h_s, k_term, vehicle, platform, mode, tight=False, search=search,
                                track=track, wide=wide)
        if not search and cand.status in (PlanStatus.INACCURATE, PlanStatus.MAX_ITER):
            retry = self._solve_once(t_s, h_s, k_term, vehicle, platform, mode, tight=True, search=search,
                                     track=track, wide=wide)
            return dataclasses.replace(retry, iterations=cand.iterations + retry.iterations)
        return cand

    def _solve_once(self, t_s: float, h_s: float, k_term: int, vehicle: VehicleKinematics,
                    platform: PlatformPrediction, mode: PlannerMode, tight: bool, search: bool,
                    track: TrackFrame | None = None, wide: bool = False) -> Candidate:
        """Solve the QP with sampling time ``h_s``, terminal conditions at knot ``k_term``.

        ``k_term`` in 1..n; ``k_term > n`` means "beyond the horizon": terminal cost instead. Per-axis
        quantities are Python floats (a numpy call on a 3-vector costs more than its arithmetic).
        ``track``: solve in the platform's track frame with its speed box (the plan comes back in the
        planner's frame); without, a plan of the planner's own box that is faster than the top speed is
        refused or solved again that way, as ``solve`` says (``wide``).
        """
        cfg, n, up = self.config, self.n_knots, self._up
        if track is not None:
            vehicle, platform = track.vehicle(vehicle), track.platform(platform)
        h = float(h_s)
        beyond = k_term > n
        kf = min(k_term, n)
        t_go = k_term * h
        a_pin = not beyond and (not cfg.terminal_acceleration_free or (
            mode is PlannerMode.LANDING and cfg.landing_terminal_acceleration_pinned))
        pred = self._predict(platform, t_s, h, kf, a_pin)
        if pred is None:
            return Candidate(t_go, PlanStatus.INVALID_INPUT, None, _INF, 0, track)
        pp, vp, v_before = pred
        a_max = cfg.a_max_m_s2
        a0l = [min(max(a, -a_max), a_max) for a in vehicle.acceleration_m_s2.tolist()]
        a0 = np.array(a0l)
        pp0, vp0 = pp[0].tolist(), vp[0].tolist()
        ep0 = [x - y for x, y in zip(vehicle.position_m.tolist(), pp0)]
        ev0 = [x - y for x, y in zip(vehicle.velocity_m_s.tolist(), vp0)]
        # time unit theta of the QP: the horizon length (fixed h: the time-to-go k_f h)
        big_t = (float(kf) if self._fixed_h is not None else self._m) * h
        t2, t3 = big_t * big_t, big_t ** 3
        # per-axis length unit: the size of this axis' manoeuvre (P is homogeneous in it)
        half_t2, floor_l, vt = 0.5 * t2, 1e-4 * a_max * t2, self._v_target_l
        ap = platform.acceleration_m_s2.tolist()
        length = [max(abs(ep0[i]), big_t * abs(ev0[i]), half_t2 * (abs(a0l[i]) + abs(ap[i])),
                      big_t * abs(vt[i]), floor_l) for i in range(3)]
        inv_l = [1.0 / x for x in length]
        inv_a = np.array(inv_l)
        lo, hi = self._lo, self._hi
        o_init, o_dyn, o_pos, o_vel, o_acc, o_jerk = self._off
        # init + dynamics rows (equalities); the acceleration defects stay 0 (set at construction)
        for ax in range(3):
            lo[ax, o_init] = ep0[ax] * inv_l[ax]
            lo[ax, o_init + 1] = ev0[ax] * (big_t * inv_l[ax])
            lo[ax, o_init + 2] = a0l[ax] * (t2 * inv_l[ax])
        lo[:, o_dyn:o_pos:3] = ((pp[:-1] + h * vp[:-1] - pp[1:]) * inv_a).T
        lo[:, o_dyn + 1:o_pos:3] = ((vp[:-1] - vp[1:]) * big_t).T * inv_a[:, None]
        hi[:, :o_pos] = lo[:, :o_pos]
        # position rows: altitude floor at k = 1..kf-1, terminal equality at kf
        lo[:, o_pos:o_vel] = -OSQP_INFTY
        hi[:, o_pos:o_vel] = OSQP_INFTY
        floor_rel = self._floor(h, kf, k_term, ep0[up], ev0[up])
        lo[up, o_pos:o_pos + kf - 1] = floor_rel * inv_l[up]
        lo[:, o_vel:o_acc] = -OSQP_INFTY
        hi[:, o_vel:o_acc] = OSQP_INFTY
        if self.n_vel == n:
            # the vehicle's top speed, per horizontal axis, at knots 1..kf-1 (relative to the platform's);
            # both horizontal axes at once (they are a slice: 0:2, 1:3 or 0:3:2)
            hs = self._horiz_slice
            if track is None:
                v_lim: float | FloatArray = cfg.max_speed_m_s * (1.0 - cfg.bound_margin)
            else:
                v_lim = np.array([track.speed_limits_m_s[ax] for ax in self._horiz])[:, None] * (
                    1.0 - cfg.bound_margin)
            s_v = (big_t * inv_a[hs])[:, None]
            v_rel = vp[1:kf, hs].T
            np.multiply(-v_lim - v_rel, s_v, out=lo[hs, o_vel:o_vel + kf - 1])
            np.multiply(v_lim - v_rel, s_v, out=hi[hs, o_vel:o_vel + kf - 1])
        if not beyond:
            lo[:, o_pos + kf - 1] = 0.0
            hi[:, o_pos + kf - 1] = 0.0
            vi = o_vel + (kf - 1 if self.n_vel == n else 0)
            for ax in range(3):
                lo[ax, vi] = hi[ax, vi] = vt[ax] * (big_t * inv_l[ax])
        a_c = cfg.a_max_m_s2 * (1.0 - cfg.bound_margin) * t2
        j_c = cfg.j_max_m_s3 * (1.0 - cfg.bound_margin) * t3
        a_lim = [a_c * x for x in inv_l]
        # acceleration and jerk boxes of the three axes: the limits row times each axis' 1/L
        aj = self._aj_row
        aj[:o_jerk - o_acc] = a_c
        aj[o_jerk - o_acc:] = j_c
        np.multiply(inv_a[:, None], aj, out=hi[:, o_acc:])
        if track is not None:
            # the track frame's horizontal boxes: eq. 14's, or the squares inside their discs (box_scale)
            k = track.box_scale
            hi[self._horiz_slice, o_acc:] *= k
            for ax in self._horiz:
                a_lim[ax] *= k
        np.negative(hi[:, o_acc:], out=lo[:, o_acc:])
        a_term = (self._terminal_acceleration(platform, vp[kf], v_before, mode)
                  if a_pin and v_before is not None else None)
        if a_term is not None:
            for ax in range(3):
                lo[ax, o_acc + kf - 1] = hi[ax, o_acc + kf - 1] = min(max(
                    a_term[ax] * (t2 * inv_l[ax]), -a_lim[ax]), a_lim[ax])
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
                if isinstance(qp, LandingQp) and self._fixed_h is not None:  # time unit k_f h: step 1/k_f
                    qp.set_step_and_cost(1.0 / kf, w if self._stack else w[i])
                else:
                    qp.set_cost_diag(w if self._stack else w[i])
            self._cost_key[key] = ckey
        joint = self._joint.get(key)
        if joint is not None:
            status, jerk_s, iters = joint.solve(lo, hi, kf, tight)
        else:
            status, jerk_s, iters = self._run_qps(qps, lo, hi, kf, tight)
        pstatus = _QP_TO_PLAN[status]
        if pstatus is not PlanStatus.SOLVED or jerk_s is None:
            return Candidate(t_go, pstatus, None, _INF, iters, track)
        plan = self._rebuild.build(t_s, h, kf, beyond, a_term, vehicle, a0, a0l, pp, vp,
                                   jerk_s.T * (np.array(length) / t3), mode, floor_rel,
                                   exact=joint is not None)
        if plan is None:
            return Candidate(t_go, PlanStatus.INACCURATE, None, _INF, iters, track)
        if self._too_fast(plan):
            if track is not None or not self._resolves_too_fast(wide):
                return Candidate(t_go, PlanStatus.INFEASIBLE, None, _INF, iters, track)
            # the per-axis boxes let a diagonal exceed the top speed: the box inside the speed disc
            box = inscribed_speed_box(vehicle, platform, t_s, t_go, cfg)
            again = self._solve_once(t_s, h_s, k_term, vehicle, platform, mode, tight, search,
                                     box.full_box() if wide else box)
            return dataclasses.replace(again, iterations=iters + again.iterations)
        if cfg.time_criterion == "paper":
            objective = self._objective(plan, pp, vp, h, kf, beyond, mode, m_f) + cfg.w_a_1_s2 * t_go * t_go
        else:
            objective = self._effort(plan, kf) + cfg.w_a_1_s2 * t_go * t_go
        if track is not None:
            plan = track.plan_back(plan)
        return Candidate(t_go, PlanStatus.SOLVED, plan, objective, iters, track)

    def _predict(self, platform: PlatformPrediction, t_s: float, h: float, kf: int, a_pin: bool
                 ) -> tuple[FloatArray, FloatArray, FloatArray | None] | None:
        """The platform at the n+1 knots (positions, velocities; None if not finite) and, for a pinned
        terminal acceleration, its velocity ``_A_TERM_DT_S`` before the terminal knot: one predictor call.

        Fixed h: the knots after the terminal one carry no cost and no jerk; the prediction is extrapolated
        at constant velocity there (zero defects) instead of evaluating the predictor.
        """
        n = self.n_knots
        times = np.empty(kf + 2 if a_pin else kf + 1)
        np.multiply(self._steps[:kf + 1], h, out=times[:kf + 1])
        times[:kf + 1] += t_s
        if a_pin:
            times[kf + 1] = t_s + kf * h - _A_TERM_DT_S
        pe, ve = platform.predict_many(times)
        pk, vk = pe[:kf + 1], ve[:kf + 1]
        v_before = ve[kf + 1] if a_pin else None
        if kf < n:
            dt = h * (self._steps[kf + 1:] - kf)
            pp = np.vstack([pk, pk[-1] + vk[-1] * dt[:, None]])
            vp = np.vstack([vk, np.repeat(vk[-1:], n - kf, axis=0)])
        else:
            pp, vp = pk, vk
        if not (np.isfinite(pp).all() and np.isfinite(vp).all()):
            return None
        return pp, vp, v_before

    def _run_qps(self, qps: list[AnyQp], lo: FloatArray, hi: FloatArray, kf: int, tight: bool
                 ) -> tuple[QpStatus, FloatArray | None, int]:
        """Solve the axes' QPs (or the stacked one): ``(status, scaled jerk (3, kf), iterations)``, as
        ``gather_axes``."""
        if self._stack:
            j0 = 3 * (self.n_knots + 1)
            status, x, iters = qps[0].solve_lu(lo.reshape(-1), hi.reshape(-1), tight)
            return status, None if x is None else x.reshape(3, self.n_var)[:, j0:j0 + kf], iters
        return gather_axes((qps[ax].solve_jerk(lo[ax], hi[ax], tight) for ax in range(3)), kf)

    def _resolves_too_fast(self, wide: bool) -> bool:
        """A per-axis plan faster than the top speed is solved again in the track frame (else refused): with
        the speed rows at every knot, for ``wide`` or with ``track_frame_candidates = "all"``."""
        return self.n_vel == self.n_knots and (wide or self.config.track_frame_candidates == "all")

    def _too_fast(self, plan: Plan) -> bool:
        hz = self._horiz
        v2 = plan.velocity_m_s[:, hz[0]] ** 2 + plan.velocity_m_s[:, hz[1]] ** 2
        return bool(v2.max() > self.config.max_speed_m_s ** 2)

    def _floor(self, h: float, kf: int, k_term: int, height0: float, vz0: float = 0.0) -> FloatArray:
        """Altitude floor (height above the predicted touchdown point) at knots 1..kf-1, m.

        Descent corridor ``min(c_max, v_d tau_k)`` with ``tau_k = (k_term - k) h``; where the vehicle
        is already near or below it, its current height less ``descent_corridor_slack_m`` and half a
        second of its descent ``vz0`` (m/s, up positive), never below 0 (the roof level). Without
        the slack a vehicle on or just below the corridor (holding above the roof, a late replan)
        makes the floor active at knot 1 with zero margin: nearly degenerate or infeasible QPs that
        run OSQP into its iteration cap.
        """
        cfg = self.config
        if k_term > self.n_knots:     # FixedStepPlanner beyond the horizon: touchdown not in view, floor 0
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
        if self._fixed_h is None and self.n_knots != cfg.weight_reference_knots:
            # the same share of the horizon on a finer or coarser grid
            m = int(round(m * self.n_knots / cfg.weight_reference_knots))
        if cfg.landing_settle_s > 0.0 and (cfg.q_l_final_vel_s2_m2 > 0 or cfg.q_l_final_acc_s4_m2 > 0):
            m = max(m, int(math.floor(cfg.landing_settle_s / h + 1e-9)))
        return max(0, min(m, kf - 1))

    def _weights(self, mode: PlannerMode, kf: int, beyond: bool, m_f: int = 0) -> FloatArray:
        """h-free diagonal weights (3, n_var) of the scaled QP, normalised to max 1 (cached)."""
        key = (mode, kf, beyond, m_f)
        w = self._w_cache.get(key)
        if w is not None:
            return w
        cfg, n = self.config, self.n_knots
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
            # which makes them T-free in these units (docs/planner.md, "Constant P").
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

    def _terminal_acceleration(self, platform: PlatformPrediction, v_end: FloatArray, v_before: FloatArray,
                               mode: PlannerMode) -> list[float]:
        """Pinned terminal acceleration: the platform's predicted at the terminal knot (backward difference
        of the predicted velocities ``v_before`` and ``v_end``, ``_A_TERM_DT_S`` apart), within a_max; in
        LANDING its horizontal norm capped at ``landing_terminal_accel_max_m_s2``."""
        cfg = self.config
        d = _A_TERM_DT_S
        acc = [(x - y) / d for x, y in zip(v_end.tolist(), v_before.tolist())]
        if not all(math.isfinite(x) for x in acc):
            acc = platform.acceleration_m_s2.tolist()
        a_max = cfg.a_max_m_s2
        acc = [min(max(x, -a_max), a_max) for x in acc]
        if mode is PlannerMode.LANDING:
            h0, h1 = self._horiz
            norm = float(np.hypot(acc[h0], acc[h1]))
            cap = cfg.landing_terminal_accel_max_m_s2
            if norm > cap:
                scale = cap / norm
                acc[h0] *= scale
                acc[h1] *= scale
        return acc

    def _effort(self, plan: Plan, kf: int) -> float:
        """E(T): the plan's acceleration effort, ``sum_k |a_k / a_max|^2`` over its knots, normalised to the
        reference grid's ``weight_reference_knots`` knots (a Riemann sum of ``(N_ref / T) int |a / a_max|^2
        dt``, so every grid and every T measures the same thing). It falls with T (~1/T^4 for a given
        manoeuvre): the T_A criterion ``W_A T^2 + E(T)`` has an interior minimum that W_A moves."""
        a = plan.acceleration_m_s2[:kf + 1] / self.config.a_max_m_s2
        return float((a * a).sum()) * self.config.weight_reference_knots / float(kf)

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
            # a knot sum over k_f + 1 knots is ~k_f/N_ref times the variable-h planner's over N_ref + 1 knots
            # of the same trajectory (both are Riemann sums of one integral): normalise, so that
            # J(T) + W_A T^2 trades the same quantities at every T
            val *= cfg.weight_reference_knots / kf
        elif self._knot_norm != 1.0:
            val *= self._knot_norm       # N knots: the same criterion as on the reference grid
        return val
