"""The service's status report (``companion mission status``), built from the guidance and the link.

Pure: reads the objects it is given, takes time as ``now_s`` (s, service clock), returns plain JSON-able
values (NaN and inf become None). Positions/velocities are in the scenario/ENU frame (x east, y north,
z up), like the rest of the guidance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from companion.common.frames import ned_to_enu

if TYPE_CHECKING:
    from companion.guidance import Guidance


@dataclass(frozen=True, slots=True)
class ServiceInfo:
    """What the service itself knows. state: idle | flying | holding | stopping; reason: why the mission
    is in its mode (the last transition's, or the service's own, e.g. hold_commanded)."""

    state: str
    started_s: float
    pid: int
    config: str
    link_url: str
    link_connected: bool
    reconnects: int
    flight: str | None = None
    reason: str | None = None
    log_dir: str = ""
    last_event: str | None = None


def _num(x: Any, nd: int = 3) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return round(v, nd) if math.isfinite(v) else None


def _vec(v: Any, nd: int = 3) -> list[float | None] | None:
    if v is None:
        return None
    out = [_num(c, nd) for c in v]
    return None if all(c is None for c in out) else out


def _age(now_s: float, t: float | None) -> float | None:
    return None if t is None or not math.isfinite(t) else _num(now_s - t, 2)


def link_block(now_s: float, info: ServiceInfo, link: Any) -> dict[str, Any]:
    """``link``: the MAVLink link (None before the first connection)."""
    snap = getattr(link, "snapshot", None)
    stats = getattr(link, "stats", None)
    return {
        "connected": info.link_connected,
        "url": info.link_url,
        "heartbeat_age_s": _age(now_s, getattr(snap, "heartbeat_rx_s", None)),
        "autopilot_mode": getattr(snap, "flight_mode", None),
        "armed": bool(getattr(snap, "armed", False)),
        "landed_state": getattr(snap, "landed_state", None),
        "position_m": _vec(ned_to_enu(snap.position_ned_m)) if snap is not None else None,
        "rx_messages": getattr(stats, "rx_messages", 0),
        "rx_bad": getattr(stats, "rx_bad", 0),
        "setpoints_sent": getattr(stats, "setpoints_sent", 0),
        "reconnects": info.reconnects,
    }


def estimator_block(now_s: float, guidance: Guidance | None) -> dict[str, Any]:
    kf = guidance.kf if guidance is not None else None
    out: dict[str, Any] = {
        "initialised": bool(getattr(kf, "initialised", False)),
        "valid": False,
        "platform_position_m": None,
        "platform_velocity_m_s": None,
        "last_update_age_s": None,
        "distance_to_platform_m": None,
        "height_above_roof_m": None,
    }
    if guidance is None or kf is None or not out["initialised"]:
        return out
    est = kf.predict(now_s)
    out["valid"] = bool(est.valid)
    out["platform_position_m"] = _vec(est.position_m)
    out["platform_velocity_m_s"] = _vec(est.velocity_m_s)
    ups = guidance.log.platform_updates_s
    out["last_update_age_s"] = _age(now_s, ups[-1] if ups else None)
    veh = guidance.vehicle_enu()
    if veh is not None and est.valid:
        p = veh[0]
        out["distance_to_platform_m"] = _num(
            math.hypot(p[0] - est.position_m[0], p[1] - est.position_m[1]), 2
        )
        out["height_above_roof_m"] = _num(p[2] - est.position_m[2], 2)
    return out


def plan_block(now_s: float, guidance: Guidance | None) -> dict[str, Any] | None:
    plans = guidance.log.plans if guidance is not None else []
    if guidance is None or not plans:
        return None
    p = plans[-1]
    return {
        "t_s": _num(p.t_s, 3),
        "age_s": _age(now_s, p.t_s),
        "status": p.status,
        "mode": p.mode,
        "h_s": _num(p.h_s, 4),
        "t_go_s": _num(p.t_go_s, 3),
        "solve_time_ms": _num(1e3 * p.solve_time_s, 2),
        "final_approach": guidance.replanner.final_approach,
        "replans": len(plans),
    }


def vision_block(guidance: Guidance | None, camera_enabled: bool) -> str | dict[str, Any]:
    vision = guidance.source.vision if guidance is not None else None
    if not camera_enabled or vision is None:
        return "disabled"
    st = vision.stats
    return {
        "verified": bool(vision.verified),
        "frames": st.frames,
        "detections_far": st.detections_far,
        "detections_near": st.detections_near,
        "marker_last_seen_s": _num(st.marker_last_seen_s, 2),
        "first_marker_detection_range_m": _num(st.first_marker_detection_range_m, 2),
    }


def build_status(
    now_s: float, info: ServiceInfo, guidance: Guidance | None, camera_enabled: bool = False
) -> dict[str, Any]:
    """The whole status object (see ``companion.service.protocol.format_status`` for the text form)."""
    history = guidance.history if guidance is not None else []
    mode = guidance.mode.value if guidance is not None else "idle"
    reason = info.reason or (history[-1].reason.value if history else None)
    entered = guidance.fsm.entered_at_s if guidance is not None else None
    return {
        "mode": mode,
        "reason": reason,
        "mode_age_s": _age(now_s, entered),
        "service": {
            "state": info.state,
            "flight": info.flight,
            "uptime_s": _num(now_s - info.started_s, 1),
            "pid": info.pid,
            "config": info.config,
            "log_dir": info.log_dir,
            "last_event": info.last_event,
        },
        "link": link_block(now_s, info, guidance.link if guidance is not None else None),
        "estimator": estimator_block(now_s, guidance),
        "plan": plan_block(now_s, guidance),
        "vision": vision_block(guidance, camera_enabled),
    }
