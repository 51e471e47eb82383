"""The landing report: what happened, judged against the touchdown limits. Scenario frame (ENU)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.frames import ned_to_enu, quat_to_euler
from companion.mpc import time_optimal_bound
from sitl.dynamics.contact import GEAR_HEIGHT_M
from sitl.harness.lockstep import LandingRun

OUTCOMES = ("landed", "missed", "crashed", "timeout", "aborted")


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def _r(x: float, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def initial_time_optimal_bound(run: LandingRun, a_max: float, j_max: float) -> float:
    """Ruckig's jerk-limited minimum time from the initial relative state (gear to roof)."""
    tr0 = run.trace[0]
    rp = np.subtract(tr0.vehicle_position_m, tr0.platform_position_m)
    rp[2] -= GEAR_HEIGHT_M
    rv = np.subtract(tr0.vehicle_velocity_m_s, tr0.platform_velocity_m_s)
    try:
        return float(time_optimal_bound(rp, rv, np.zeros(3), a_max, j_max))
    except Exception:
        return math.nan


def build_report(run: LandingRun) -> dict[str, Any]:
    sc = run.scenario
    lim = sc.limits
    g = run.guidance
    ev = run.first_roof_event
    events = run.contact_events
    crash = next((e for e in events if e.kind != "roof" or e.extra.get("crashed")), None)
    touchdown: dict[str, Any] | None = None
    success = False
    if run.end_reason == "crashed":
        outcome = "crashed"
    elif ev is not None:
        outcome = "landed"
    elif run.end_reason == "landed_on_ground":
        outcome = "missed"
    elif run.end_reason == "aborted":
        outcome = "aborted"
    else:
        outcome = "timeout"
    t_td = math.nan
    if ev is not None:
        t_td = ev.time_s
        rp = ned_to_enu(ev.relative_position_ned_m)
        rv = ned_to_enu(ev.relative_velocity_ned_m_s)
        roll, pitch, _ = quat_to_euler(ev.attitude_q)
        herr = math.hypot(rp[0], rp[1])
        hspd = math.hypot(rv[0], rv[1])
        touchdown = {
            "t_s": _r(ev.time_s, 3),
            "horizontal_error_m": _r(herr),
            "relative_position_m": [_r(c) for c in rp],
            "relative_velocity_m_s": [_r(c) for c in rv],
            "horizontal_relative_speed_m_s": _r(hspd),
            "vertical_speed_m_s": _r(rv[2]),
            "roll_deg": _r(math.degrees(roll), 3),
            "pitch_deg": _r(math.degrees(pitch), 3),
        }
        success = (outcome == "landed" and herr <= lim.horizontal_error_m
                   and hspd <= lim.horizontal_speed_m_s
                   and abs(math.degrees(roll)) <= lim.attitude_deg
                   and abs(math.degrees(pitch)) <= lim.attitude_deg
                   and abs(rv[2]) <= lim.vertical_speed_m_s)
    plans = g.log.plans
    solved = [p for p in plans if p.status == "solved"]
    times_ms = [p.solve_time_s * 1e3 for p in plans if math.isfinite(p.solve_time_s)]
    hs = [p.h_s for p in solved if math.isfinite(p.h_s)]
    failed = [p for p in plans if p.status not in ("solved", "final_approach")]
    amax = jmax = 0.0
    for p in solved:
        if p.plan is not None:
            amax = max(amax, float(np.max(np.abs(p.plan.acceleration_m_s2))))
            jmax = max(jmax, float(np.max(np.abs(p.plan.jerk_m_s3))))
    cfg = g.config.mpc
    bound = initial_time_optimal_bound(run, cfg.a_max_m_s2, cfg.j_max_m_s3)
    mode_list = [{"mode": tr.mode.name.lower(), "t_s": _r(tr.t_s, 3), "reason": tr.reason.name.lower()}
                 for tr in g.history]
    rep: dict[str, Any] = {
        "scenario": sc.name,
        "seed": run.seed,
        "guidance": g.config.kind.value,
        "controller": run.controller_kind,
        "outcome": outcome,
        "success": bool(success),
        "end_reason": run.end_reason,
        "crash": None if crash is None or outcome != "crashed" else {
            "kind": crash.kind, "t_s": _r(crash.time_s, 3),
            "relative_position_m": [_r(c) for c in ned_to_enu(crash.relative_position_ned_m)]},
        "time_to_touchdown_s": _r(t_td, 3),
        "time_optimal_bound_s": _r(bound, 3),
        "touchdown": touchdown,
        "limits_checked": {"horizontal_error_m": lim.horizontal_error_m,
                           "horizontal_speed_m_s": lim.horizontal_speed_m_s,
                           "attitude_deg": lim.attitude_deg, "vertical_speed_m_s": lim.vertical_speed_m_s},
        "modes": mode_list,
        "mpc": {
            "solves": len(plans),
            "failed": len(failed),
            "statuses": {st: sum(1 for p in plans if p.status == st)
                         for st in sorted({p.status for p in plans})},
            "solve_time_ms": {"median": _r(_pct(times_ms, 50), 3), "p99": _r(_pct(times_ms, 99), 3),
                              "max": _r(max(times_ms), 3) if times_ms else None},
            "sampling_time_s": {"first": _r(hs[0]) if hs else None, "last": _r(hs[-1]) if hs else None,
                                "min": _r(min(hs)) if hs else None, "max": _r(max(hs)) if hs else None},
        },
        "limits": {"max_abs_accel_m_s2": _r(amax), "max_abs_jerk_m_s3": _r(jmax)},
        "setpoints_sent": len(g.log.setpoints),
        "platform_updates": len(g.log.platform_updates_s),
        "sim_time_s": _r(run.end_t_s, 3),
        "wall_time_s": _r(run.wall_time_s, 3),
        "realtime_factor": _r(run.end_t_s / run.wall_time_s, 2) if run.wall_time_s > 0 else None,
    }
    vision = getattr(g, "vision", None)
    if vision is not None:
        rep["vision"] = vision_block(run, vision.stats)
    return rep


def vision_block(run: LandingRun, stats: Any) -> dict[str, Any]:
    """The vision layer's figures; the estimate error is against truth while in LANDING (lockstep)."""
    landing = [(tr.t_s, tr.platform_position_m) for tr in run.trace if tr.mode == "LANDING"]
    errs: list[float] = []
    if landing:
        truth = dict((round(t, 2), p) for t, p in landing)
        for t, p_est, _ in run.guidance.log.platform_estimates:
            p_true = truth.get(round(round(t / 0.02) * 0.02, 2))
            if p_true is not None:
                errs.append(math.dist(p_est, p_true) ** 2)
    return {
        "frames": stats.frames,
        "detections_far": stats.detections_far,
        "detections_near": stats.detections_near,
        "first_marker_detection_range_m": _r(stats.first_marker_detection_range_m, 2),
        "estimate_error_rms_m": _r(math.sqrt(sum(errs) / len(errs)), 4) if errs else None,
        "marker_lost_s": _r(stats.marker_lost_s, 2),
    }
