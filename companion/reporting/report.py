"""The landing report: what happened, judged against the touchdown limits. Scenario/ENU frame.

The blocks (touchdown figures, limits check, modes, MPC statistics) are shared: ``sitl fly`` fills them
from the SITL's ground truth (``sitl.harness.report``), ``companion report`` from a flight's own logs
(``build_log_report``), so both print the same keys.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.mpc import time_optimal_bound


@dataclass(frozen=True, slots=True)
class TouchdownState:
    """The vehicle relative to the platform's roof centre at first contact (ENU, m, m/s; rad)."""

    t_s: float
    relative_position_m: tuple[float, float, float]
    relative_velocity_m_s: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float


@dataclass(frozen=True, slots=True)
class Limits:
    horizontal_error_m: float = 0.15
    horizontal_speed_m_s: float = 0.3
    attitude_deg: float = 6.0
    vertical_speed_m_s: float = 1.0

    def as_dict(self) -> dict[str, float]:
        return {
            "horizontal_error_m": self.horizontal_error_m,
            "horizontal_speed_m_s": self.horizontal_speed_m_s,
            "attitude_deg": self.attitude_deg,
            "vertical_speed_m_s": self.vertical_speed_m_s,
        }


def pct(values: Sequence[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def touchdown_block(td: TouchdownState) -> dict[str, Any]:
    rp, rv = td.relative_position_m, td.relative_velocity_m_s
    return {
        "t_s": r(td.t_s, 3),
        "horizontal_error_m": r(math.hypot(rp[0], rp[1])),
        "relative_position_m": [r(c) for c in rp],
        "relative_velocity_m_s": [r(c) for c in rv],
        "horizontal_relative_speed_m_s": r(math.hypot(rv[0], rv[1])),
        "vertical_speed_m_s": r(rv[2]),
        "roll_deg": r(math.degrees(td.roll_rad), 3),
        "pitch_deg": r(math.degrees(td.pitch_rad), 3),
    }


def within_limits(td: TouchdownState, lim: Limits) -> bool:
    rp, rv = td.relative_position_m, td.relative_velocity_m_s
    return (
        math.hypot(rp[0], rp[1]) <= lim.horizontal_error_m
        and math.hypot(rv[0], rv[1]) <= lim.horizontal_speed_m_s
        and abs(math.degrees(td.roll_rad)) <= lim.attitude_deg
        and abs(math.degrees(td.pitch_rad)) <= lim.attitude_deg
        and abs(rv[2]) <= lim.vertical_speed_m_s
    )


def modes_block(history: Iterable[Any]) -> list[dict[str, Any]]:
    return [
        {"mode": tr.mode.name.lower(), "t_s": r(tr.t_s, 3), "reason": tr.reason.name.lower()}
        for tr in history
    ]


def mpc_block(plans: Sequence[Any]) -> dict[str, Any]:
    """Replan statistics from PlanRecord-like objects (status, solve_time_s, h_s)."""
    solved = [p for p in plans if p.status == "solved"]
    times_ms = [p.solve_time_s * 1e3 for p in plans if math.isfinite(p.solve_time_s)]
    hs = [p.h_s for p in solved if math.isfinite(p.h_s)]
    failed = [p for p in plans if p.status not in ("solved", "final_approach")]
    return {
        "solves": len(plans),
        "failed": len(failed),
        "statuses": {st: sum(1 for p in plans if p.status == st) for st in sorted({p.status for p in plans})},
        "solve_time_ms": {
            "median": r(pct(times_ms, 50), 3),
            "p99": r(pct(times_ms, 99), 3),
            "max": r(max(times_ms), 3) if times_ms else None,
        },
        "sampling_time_s": {
            "first": r(hs[0]) if hs else None,
            "last": r(hs[-1]) if hs else None,
            "min": r(min(hs)) if hs else None,
            "max": r(max(hs)) if hs else None,
        },
    }


def plan_extremes_block(max_accels: Iterable[float], max_jerks: Iterable[float]) -> dict[str, Any]:
    return {"max_abs_accel_m_s2": r(max([0.0, *max_accels])), "max_abs_jerk_m_s3": r(max([0.0, *max_jerks]))}


def time_optimal_bound_s(
    relative_position_m: Sequence[float] | np.ndarray,
    relative_velocity_m_s: Sequence[float] | np.ndarray,
    a_max: float,
    j_max: float,
) -> float:
    """Ruckig's jerk-limited minimum time from a relative state (gear to roof), s; NaN if it fails."""
    try:
        return float(
            time_optimal_bound(
                np.asarray(relative_position_m, dtype=float),
                np.asarray(relative_velocity_m_s, dtype=float),
                np.zeros(3),
                a_max,
                j_max,
            )
        )
    except Exception:
        return math.nan


# ------------------------------------------------------------------------------------ from the logs
def build_log_report(flight: Any) -> dict[str, Any]:
    """The report of one flight rebuilt from its logs (``companion.reporting.logs.FlightData``)."""
    h = flight.header
    lim = Limits(**h.get("limits", {}))
    td = flight.touchdown()
    history = flight.history
    modes = [tr.mode.name for tr in history]
    end = flight.end or {}
    if td is not None and "ENDING" in modes:
        outcome = "landed"
    elif td is not None:
        outcome = "landed_unconfirmed"  # contact seen in the telemetry, the mission never saw it
    elif "ABORT" in modes:
        outcome = "aborted"
    elif end.get("outcome") == "held":
        outcome = "held"
    elif not end:
        outcome = "interrupted"  # the log ends without an end record: the service was killed
    else:
        outcome = "timeout"
    mpc = h.get("mpc", {})
    t0 = flight.land_t_s
    bound = math.nan
    init = flight.initial_relative_state()
    if init is not None:
        bound = time_optimal_bound_s(
            init[0], init[1], mpc.get("a_max_m_s2", 5.0), mpc.get("j_max_m_s3", 10.0)
        )
    log = flight.log
    rep: dict[str, Any] = {
        "flight": flight.name,
        "source": "companion logs (.tlog telemetry + .jsonl guidance log)",
        "guidance": h.get("guidance"),
        "outcome": outcome,
        "success": bool(td is not None and outcome == "landed" and within_limits(td, lim)),
        "end_reason": end.get("reason") or end.get("outcome") or "log ended (service killed?)",
        "time_to_touchdown_s": r(td.t_s - t0, 3) if td is not None else None,
        "time_optimal_bound_s": r(bound, 3),
        "touchdown": None,
        "limits_checked": lim.as_dict(),
        "modes": [
            m | {"t_s": r(m["t_s"] - t0, 3) if m["t_s"] is not None else None} for m in modes_block(history)
        ],
        "mpc": mpc_block(log.plans),
        "limits": plan_extremes_block(flight.plan_max_accels, flight.plan_max_jerks),
        "setpoints_sent": len(log.setpoints),
        "platform_updates": len(log.platform_updates_s),
        "flight_time_s": r(flight.last_t_s - t0, 3),
        "telemetry": flight.telemetry_summary(),
        "vision": flight.vision_summary(),
        "logs": {
            "jsonl": str(flight.jsonl_path),
            "tlog": str(flight.tlog_path) if flight.tlog_path else None,
        },
    }
    if td is not None:
        block = touchdown_block(td)
        block["t_s"] = r(td.t_s - t0, 3)
        block["autopilot_time_s"] = r(flight.clock_to_boot(td.t_s), 3)
        block["detected_by"] = flight.touchdown_method
        rep["touchdown"] = block
    return rep


def print_summary(rep: dict[str, Any]) -> None:
    td = rep.get("touchdown") or {}
    print(f"landing report: flight {rep.get('flight')} ({rep.get('source')})")
    for k in (
        "outcome",
        "success",
        "end_reason",
        "time_to_touchdown_s",
        "time_optimal_bound_s",
        "flight_time_s",
    ):
        print(f"  {k:32s} {rep.get(k)}")
    for k in (
        "horizontal_error_m",
        "horizontal_relative_speed_m_s",
        "vertical_speed_m_s",
        "roll_deg",
        "pitch_deg",
        "detected_by",
    ):
        print(f"  touchdown.{k:22s} {td.get(k)}")
    print(f"  {'modes':32s} {' -> '.join(m['mode'] for m in rep.get('modes', []))}")
    mpc = rep.get("mpc", {})
    print(f"  {'mpc solves (failed)':32s} {mpc.get('solves')} ({mpc.get('failed')})")
    print(
        f"  {'setpoints / platform updates':32s} {rep.get('setpoints_sent')} / {rep.get('platform_updates')}"
    )
    print(f"  {'vision':32s} {rep.get('vision')}")
