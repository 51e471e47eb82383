"""The landing report of a SITL run (truth), judged against the scenario's touchdown limits. Scenario frame
(ENU). The blocks are ``companion.reporting.report``'s, shared with ``companion report``."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.common.frames import ned_to_enu, quat_to_euler
from companion.guidance import Guidance
from companion.guidance.vehicle import tilt_deg
from companion.mission.modes import MissionMode
from companion.reporting.report import (
    Limits,
    TouchdownState,
    modes_block,
    mpc_block,
    pct,
    plan_extremes_block,
    r,
    time_optimal_bound_s,
    touchdown_block,
    within_limits,
)
from companion.runloop import FlightEnd
from sitl.dynamics.contact import GEAR_HEIGHT_M
from sitl.harness.lockstep import LandingRun
from sitl.types import ContactEvent

OUTCOMES = ("landed", "missed", "crashed", "timeout", "aborted")


def _pct(values: list[float], q: float) -> float:
    return pct(values, q)


def _r(x: float, nd: int = 4) -> float | None:
    return r(x, nd)


def initial_time_optimal_bound(run: LandingRun, a_max: float, j_max: float) -> float:
    """Ruckig's jerk-limited minimum time from the initial relative state (gear to roof)."""
    tr0 = run.trace[0]
    rp = np.subtract(tr0.vehicle_position_m, tr0.platform_position_m)
    rp[2] -= GEAR_HEIGHT_M
    rv = np.subtract(tr0.vehicle_velocity_m_s, tr0.platform_velocity_m_s)
    return time_optimal_bound_s(rp, rv, a_max, j_max)


def truth_touchdown(ev: ContactEvent) -> TouchdownState:
    """The first roof contact as the SITL measured it (truth), scenario frame."""
    roll, pitch, _ = quat_to_euler(ev.attitude_q)
    return TouchdownState(ev.time_s, ned_to_enu(ev.relative_position_ned_m),
                          ned_to_enu(ev.relative_velocity_ned_m_s), roll, pitch)


def touchdown_gate_block(g: Guidance) -> dict[str, Any]:
    """The touchdown gate's part of the landing: holds, time held above the roof, its events."""
    gate = g.touchdown.gate
    held = gate.held_s
    if gate.hold_since_s is not None and g.log.setpoints:
        held += max(0.0, g.log.setpoints[-1].t_s - gate.hold_since_s)
    return {"enabled": bool(gate.config.enabled), "holds": int(gate.holds), "held_s": _r(held, 2),
            "state": gate.state.value,
            "events": [{"t_s": _r(t, 2), "event": e} for t, e in g.log.events
                       if e.startswith("touchdown gate")]}


def stages_block(g: Guidance, t_touchdown_s: float, gate: dict[str, Any]) -> dict[str, float | None]:
    """Where the landing's time went, s: BEGINNING until SEARCHING (offboard entry), SEARCHING, LANDING until
    touchdown, and within LANDING the touchdown gate's hold and the final approach (the last plan flown out
    after the planner's FINAL_APPROACH)."""
    hist = g.history
    begin = next((tr.t_s for tr in hist if tr.mode is MissionMode.BEGINNING), math.nan)
    search = next((tr.t_s for tr in hist if tr.mode is MissionMode.SEARCHING), math.nan)
    landing = next((tr.t_s for tr in hist if tr.mode is MissionMode.LANDING), math.nan)
    final = next((p.t_s for p in g.log.plans if p.status == "final_approach"), math.nan)
    return {
        "offboard_entry_s": _r(search - begin, 3),
        "searching_s": _r(landing - search, 3),
        "landing_s": _r(t_touchdown_s - landing, 3),
        "gate_hold_s": gate.get("held_s"),
        "final_approach_s": _r(t_touchdown_s - final, 3) if final <= t_touchdown_s else None,
    }


def build_report(run: LandingRun) -> dict[str, Any]:
    """The report of a SITL run, touchdown from the SITL's truth (``companion report`` builds the same
    blocks from a flight's own logs)."""
    sc = run.scenario
    lim = Limits(sc.limits.horizontal_error_m, sc.limits.horizontal_speed_m_s, sc.limits.attitude_deg,
                 sc.limits.vertical_speed_m_s)
    g = run.guidance
    ev = run.first_roof_event
    events = run.contact_events
    crash = next((e for e in events if e.kind != "roof" or e.extra.get("crashed")), None)
    touchdown: dict[str, Any] | None = None
    success = False
    if run.end is FlightEnd.CRASHED:
        outcome = "crashed"
    elif ev is not None:
        outcome = "landed"
    elif run.end is FlightEnd.LANDED_OFF_ROOF:
        outcome = "missed"
    elif run.end is FlightEnd.ABORTED:
        outcome = "aborted"
    else:
        outcome = "timeout"
    t_td = math.nan
    if ev is not None:
        t_td = ev.time_s
        td = truth_touchdown(ev)
        touchdown = touchdown_block(td)
        success = outcome == "landed" and within_limits(td, lim)
    plans = g.log.plans
    accels, jerks = [], []
    for p in plans:
        if p.status == "solved" and p.plan is not None:
            accels.append(float(np.max(np.abs(p.plan.acceleration_m_s2))))
            jerks.append(float(np.max(np.abs(p.plan.jerk_m_s3))))
    cfg = g.config.mpc
    bound = initial_time_optimal_bound(run, cfg.a_max_m_s2, cfg.j_max_m_s3)
    rep: dict[str, Any] = {
        "scenario": sc.name,
        "seed": run.seed,
        "guidance": g.config.kind.value,
        "controller": run.controller_kind,
        "outcome": outcome,
        "success": bool(success),
        "end_reason": run.end.value if run.end is not None else "",
        "crash": None if crash is None or outcome != "crashed" else {
            "kind": crash.kind, "t_s": _r(crash.time_s, 3),
            "relative_position_m": [_r(c) for c in ned_to_enu(crash.relative_position_ned_m)]},
        "time_to_touchdown_s": _r(t_td, 3),
        "time_optimal_bound_s": _r(bound, 3),
        "touchdown": touchdown,
        "limits_checked": lim.as_dict(),
        "modes": modes_block(g.history),
        "mpc": mpc_block(plans),
        "limits": plan_extremes_block(accels, jerks),
        "touchdown_gate": (gate := touchdown_gate_block(g)),
        "stages": stages_block(g, t_td, gate),
        "max_tilt_deg": _r(max((t for tr in run.trace if (t := tilt_deg(math.radians(tr.roll_deg),
                                                                          math.radians(tr.pitch_deg)))
                                is not None), default=math.nan), 1),   # the vehicle's, in flight
        "setpoints_sent": len(g.log.setpoints),
        "setpoints_filled": sum(r.filled for r in g.log.setpoints),    # real time: by the stream's thread
        "setpoints_by_velocity": sum(r.by_velocity for r in g.log.setpoints),
        "platform_updates": len(g.log.platform_updates_s),
        "sim_time_s": _r(run.end_t_s, 3),
        "wall_time_s": _r(run.wall_time_s, 3),
        "realtime_factor": _r(run.end_t_s / run.wall_time_s, 2) if run.wall_time_s > 0 else None,
    }
    vision = g.source.vision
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
