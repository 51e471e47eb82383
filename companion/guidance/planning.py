"""Planner calls and their schedule: when to replan, from which state, inline or on a worker thread, and
what a finished solve means for the flight (accepted, final approach, a failure that counts).

Lockstep solves inline (deterministic); real time (``plan_in_thread``) solves on one worker thread while the
loop keeps streaming the current plan, and applies the result on a later step.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from companion.guidance.config import GuidanceConfig, GuidanceKind
from companion.guidance.records import GuidanceLog, PlanRecord, Setpoint
from companion.guidance.vehicle import VehicleState
from companion.mpc import (
    FixedStepPlanner,
    LandingPlanner,
    Plan,
    PlannerMode,
    PlanResult,
    PlanStatus,
    PlatformPrediction,
    VehicleKinematics,
)

_Pending = tuple[float, PlatformPrediction, PlannerMode, int, "Future[tuple[PlanResult, float]]"]
MAX_TELEMETRY_AGE_S = 0.2      # the vehicle's state is propagated over at most this much telemetry age


@dataclass(frozen=True, slots=True)
class Solve:
    """A finished planner call: when it was started, with which prediction and objective, and its result."""

    t_s: float
    prediction: PlatformPrediction
    mode: PlannerMode
    result: PlanResult
    wall_s: float


def replan_start(veh: VehicleState, plan: Plan | None, now_s: float, age_s: float, tol_m: float
                 ) -> VehicleKinematics:
    """The state a replan starts from. The telemetry describes the vehicle ``age_s`` in the past: compare and
    propagate at its own time. While the vehicle tracks the flown plan within ``tol_m`` (and 2 tol_m in m/s)
    the plan's own state is used (no noise-driven jumps); the acceleration is the plan's (continuity of the
    jerk-limited plan)."""
    pos, vel, acc = np.array(veh[0]), np.array(veh[1]), np.zeros(3)
    if plan is not None:
        p_pl, v_pl, a_pl = plan.sample(now_s)
        p_then, v_then, _ = plan.sample(now_s - age_s)
        acc = np.asarray(a_pl, dtype=float)
        if tol_m > 0 and np.linalg.norm(pos - p_then) <= tol_m and \
                np.linalg.norm(vel - v_then) <= 2.0 * tol_m:
            pos, vel = np.asarray(p_pl, dtype=float), np.asarray(v_pl, dtype=float)
        else:
            pos = pos + vel * age_s + 0.5 * acc * age_s * age_s
            vel = vel + acc * age_s
    else:
        pos = pos + vel * age_s
    return VehicleKinematics(pos, vel, acc)


def outruns(plan: Plan, pred: PlatformPrediction, vmax_m_s: float, h: list[int]) -> bool:
    """The rendezvous needs more horizontal speed than the vehicle has (or the platform is faster)."""
    v_h = np.hypot(plan.velocity_m_s[:, h[0]], plan.velocity_m_s[:, h[1]])
    p_speed = math.hypot(pred.velocity_m_s[h[0]], pred.velocity_m_s[h[1]])
    return float(np.max(v_h)) > vmax_m_s or p_speed > vmax_m_s


class Replanner:
    """The current plan and the planner behind it.

    ``wanted``: new platform information arrived (a replan is due). ``final_approach``: the planner said no
    more replans. ``failures`` / ``reachable``: what the mission logic reads (consecutive failures; a
    rendezvous found within ``max_planner_failures`` infeasible solves)."""

    def __init__(self, config: GuidanceConfig, log: GuidanceLog) -> None:
        self.config = config
        self.log = log
        if config.kind is GuidanceKind.MPC_FIXED_H:
            self.planner: LandingPlanner | FixedStepPlanner = FixedStepPlanner(
                config.mpc, config.fixed_h_s, config.fixed_h_knots)
        else:
            self.planner = LandingPlanner(config.mpc)
        self._executor = (ThreadPoolExecutor(1, thread_name_prefix="planner") if config.plan_in_thread
                          else None)
        self._pending: _Pending | None = None
        self._generation = 0
        self._h = config.horizontal_axes
        self.plan: Plan | None = None
        self.plan_prediction: PlatformPrediction | None = None     # the prediction ``plan`` was made with
        self.final_approach = False
        self.wanted = False
        self.failures = 0
        self.reachable = True
        self._infeasible_in_a_row = 0
        self.cautious_replans = 0          # replans started with ``cautious`` (the link irregular)

    @property
    def busy(self) -> bool:
        """A solve is running on the planner thread."""
        return self._pending is not None

    # ------------------------------------------------------------------ solving
    def start(self, now_s: float, veh: VehicleState, pred: PlatformPrediction, landing: bool,
              position_time_s: float, cautious: bool = False) -> Solve | None:
        """Start a replan from the vehicle's state now (not while ``busy``). Inline: the finished solve.
        ``cautious``: ``LandingPlanner.plan``'s (the setpoint link is irregular); counted in
        ``cautious_replans``."""
        age = now_s - position_time_s if math.isfinite(position_time_s) else 0.0
        age = min(max(age, 0.0), MAX_TELEMETRY_AGE_S)
        tol = self.config.replan_from_plan_landing_m if landing else self.config.replan_from_plan_m
        vk = replan_start(veh, self.plan, now_s, age, tol)
        self.cautious_replans += cautious
        pmode = PlannerMode.LANDING if landing else PlannerMode.SEARCHING
        if self._executor is None:
            res, dt = self._timed_plan(now_s, vk, pred, pmode, cautious)
            return Solve(now_s, pred, pmode, res, dt)
        # real time: the solve runs beside the loop, which keeps streaming the current plan (PX4 drops
        # OFFBOARD after COM_OF_LOSS_T without setpoints)
        self._pending = (now_s, pred, pmode, self._generation,
                         self._executor.submit(self._timed_plan, now_s, vk, pred, pmode, cautious))
        return None

    def _timed_plan(self, now_s: float, vk: VehicleKinematics, pred: PlatformPrediction,
                    pmode: PlannerMode, cautious: bool) -> tuple[PlanResult, float]:
        t0 = time.perf_counter()
        res = self.planner.plan(now_s, vk, pred, pmode, cautious=cautious)
        return res, time.perf_counter() - t0

    def collect(self) -> Solve | None:
        """A solve the planner thread has finished (real time), unless it belongs to a reset mission."""
        if self._pending is None or not self._pending[4].done():
            return None
        t_plan, pred, pmode, gen, fut = self._pending
        self._pending = None
        if gen != self._generation:
            return None
        try:
            res, dt = fut.result()
        except Exception as e:           # the planner never raises on bad numbers; anything else is a bug
            self.log.event(t_plan, f"planner thread error: {e!r}")
            self.failures += 1
            return None
        return Solve(t_plan, pred, pmode, res, dt)

    def apply(self, solve: Solve, excuse: Callable[[PlatformPrediction, PlanStatus], bool]) -> bool:
        """Take a finished solve; True if its plan is now flown. A failure counts towards ABORT unless
        ``excuse(prediction, status)`` handles it (the touchdown gate holds instead)."""
        res, pred = solve.result, solve.prediction
        status = res.status
        if status is PlanStatus.SOLVED and res.plan is not None and \
                outruns(res.plan, pred, self.config.max_vehicle_speed_m_s, self._h):
            # infeasible for the mission logic, which aborts (climb and hold) instead of chasing
            status = PlanStatus.INFEASIBLE
            res = dataclasses.replace(res, status=status, plan=None)
        accepted = False
        if status is PlanStatus.SOLVED and res.plan is not None:
            self.plan = res.plan
            self.plan_prediction = pred
            self.failures = 0
            self.reachable = True
            accepted = True
        elif status is PlanStatus.FINAL_APPROACH:
            self.final_approach = True
        elif excuse(pred, status):
            pass
        else:
            self.failures += 1
            if status is PlanStatus.INFEASIBLE:
                self._infeasible_in_a_row += 1
            # unreachable: no feasible rendezvous for a while (not one bad replan)
            self.reachable = self._infeasible_in_a_row < self.config.mission.max_planner_failures
        if status is not PlanStatus.INFEASIBLE:
            self._infeasible_in_a_row = 0
        self.log.plans.append(PlanRecord(solve.t_s, status.value, res.solve_time_s or solve.wall_s, res.h_s,
                                         res.t_go_s, solve.mode.value,
                                         res.plan if status is PlanStatus.SOLVED else None))
        return accepted

    def spent(self, t_s: float) -> bool:
        """No plan to fly on at ``t_s``: none, the final approach flown out, or past its end."""
        return self.final_approach or self.plan is None or t_s >= self.plan.t_end_s

    def _wait_pending(self) -> None:
        if self._pending is not None:
            self._pending[4].result()  # let it finish before the planner is reset under it
            self._pending = None

    def reset(self) -> None:
        """A new mission: a plan still being solved belongs to the previous one."""
        self._generation += 1
        self._wait_pending()
        self.plan = None
        self.plan_prediction = None
        self.final_approach = False
        self.failures = 0
        self.planner.reset()

    def drop(self) -> None:
        """Forget the plan and the planner's committed touchdown time; replan at once."""
        self._wait_pending()
        self.plan = None
        self.plan_prediction = None
        self.final_approach = False
        self.wanted = True
        self.planner.reset()

    def close(self) -> None:
        """Stop the planner thread (real time); idempotent."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
            self._pending = None

    # ------------------------------------------------------------------ reference
    def reference(self, now_s: float, latest: Callable[[], PlatformPrediction | None]) -> Setpoint:
        """The plan's setpoint for now (``plan`` must be set): sampled ``setpoint_lead_s`` ahead (a setpoint
        is used until the next one replaces it, a transport and a control tick later), the acceleration
        ``accel_lead_s`` further; in the final approach moved with the platform's latest prediction."""
        assert self.plan is not None
        c = self.config
        t_sp = now_s + c.setpoint_lead_s
        p, v, a = self.plan.sample(t_sp)
        if c.accel_lead_s > 0.0:
            a = self.plan.sample(t_sp + c.accel_lead_s)[2]
        if self.final_approach and c.reanchor_final_approach:
            p, v, a = self._reanchored(t_sp, p, v, a, latest)
        return (tuple(map(float, p)), tuple(map(float, v)), tuple(map(float, a)))  # type: ignore[return-value]

    def _reanchored(self, t_sp: float, p: np.ndarray, v: np.ndarray, a: np.ndarray,
                    latest: Callable[[], PlatformPrediction | None]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The plan's setpoint at ``t_sp`` moved (horizontally) with the platform's current prediction.

        The plan is a trajectory relative to the platform's prediction at plan time; flying it relative to
        the latest prediction instead closes the loop on the platform (not on the vehicle) during the final
        approach. Vertical: unchanged (the roof height estimate's noise would enter the descent)."""
        old = self.plan_prediction
        if old is None:
            return p, v, a
        new = latest()
        if new is None:
            return p, v, a
        # after the plan's end: hold its terminal state *relative to the platform* (velocity-matched descent
        # at the touchdown speed), not the absolute extrapolation at the old terminal velocity
        t_q = min(t_sp, self.plan.t_end_s) if self.plan is not None else t_sp
        d = 0.01
        pn, vn = new.predict_many(np.array([t_sp - d, t_sp, t_sp + d]))
        po, vo = old.predict_many(np.array([t_q - d, t_q, t_q + d]))
        an = (vn[2] - vn[0]) / (2.0 * d)
        ao = (vo[2] - vo[0]) / (2.0 * d)
        if not (np.all(np.isfinite(pn)) and np.all(np.isfinite(vn)) and np.all(np.isfinite(po))
                and np.all(np.isfinite(vo))):
            return p, v, a
        h = self._h
        p, v, a = np.array(p, dtype=float), np.array(v, dtype=float), np.array(a, dtype=float)
        if t_sp > t_q and self.plan is not None:
            # past the plan's end (touchdown late, e.g. a height bias): follow the platform at the plan's
            # terminal relative state, with the horizontal acceleration capped at the touchdown tilt budget;
            # the relative drift this leaves is planned (p, v, a consistent): the autopilot doesn't fight it
            p_e, v_e, a_e = self.plan.sample(t_q)
            rel_p, rel_v = p_e - po[1], v_e - vo[1]
            dt = t_sp - t_q
            a_h = an[h]
            cap = self.config.mpc.landing_terminal_accel_max_m_s2
            norm = float(np.hypot(a_h[0], a_h[1]))
            a_v = a_h * (cap / norm) if norm > cap else a_h
            p[h] = pn[1, h] + rel_p[h] + rel_v[h] * dt + 0.5 * (a_v - a_h) * dt * dt
            v[h] = vn[1, h] + rel_v[h] + (a_v - a_h) * dt
            a[h] = a_v
        else:
            p[h] += pn[1, h] - po[1, h]
            v[h] += vn[1, h] - vo[1, h]
            # the acceleration correction may not tilt the vehicle beyond the plan's own tilt or the
            # touchdown tilt budget, whichever is larger (the plan ramps down to the budget)
            lim = max(float(np.hypot(a[h[0]], a[h[1]])), self.config.mpc.landing_terminal_accel_max_m_s2)
            a_new = a[h] + an[h] - ao[h]
            norm = float(np.hypot(a_new[0], a_new[1]))
            a[h] = a_new * (lim / norm) if norm > lim else a_new
        return p, v, a
