"""The mission state machine's inputs, from what the guidance observed this step (pure)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from companion.estimation.platform_kf import PlatformEstimate
from companion.guidance.vehicle import MAV_LANDED_STATE_ON_GROUND, VehicleState
from companion.link.protocol import VehicleSnapshot
from companion.mission.modes import MissionInputs, MissionMode


@dataclass
class OperatorRequests:
    """land / abort / reset, asked for between two steps; each is taken once."""

    land: bool = False
    abort: bool = False
    reset: bool = False

    def take(self) -> tuple[bool, bool, bool]:
        out = (self.land, self.abort, self.reset)
        self.land = self.abort = self.reset = False
        return out


def relative_geometry(veh: VehicleState | None, est: PlatformEstimate | None
                      ) -> tuple[float | None, float | None]:
    """Horizontal distance to the platform and height above its roof (m); None without both estimates."""
    if veh is None or est is None or not est.valid:
        return None, None
    return (math.hypot(veh[0][0] - est.position_m[0], veh[0][1] - est.position_m[1]),
            veh[0][2] - est.position_m[2])


def relative_rates(veh: VehicleState | None, est: PlatformEstimate | None
                   ) -> tuple[float | None, float | None]:
    """Closing speed on the roof centre (horizontal, m/s, positive: towards it) and descent rate relative to
    the roof (m/s, positive: down); None without both estimates."""
    if veh is None or est is None or not est.valid:
        return None, None
    dx, dy = est.position_m[0] - veh[0][0], est.position_m[1] - veh[0][1]
    dvx, dvy = veh[1][0] - est.velocity_m_s[0], veh[1][1] - est.velocity_m_s[1]
    d = math.hypot(dx, dy)
    closing = (dx * dvx + dy * dvy) / d if d > 1e-6 else 0.0
    return closing, est.velocity_m_s[2] - veh[1][2]


def mission_inputs(now_s: float, snap: VehicleSnapshot, mode: MissionMode, requests: tuple[bool, bool, bool],
                   *,
                   distance_m: float | None, height_m: float | None, tilt_deg: float | None,
                   closing_m_s: float | None = None, descent_m_s: float | None = None,
                   last_platform_update_s: float | None, landed_off_platform: bool, planner_failures: int,
                   platform_reachable: bool, gate_expired: bool, touchdown_max_offset_m: float,
                   extra: dict[str, Any]) -> MissionInputs:
    land, abort, reset = requests
    offboard = snap.flight_mode == "OFFBOARD"
    return MissionInputs(
        now_s=now_s, land_requested=land, abort_requested=abort, reset_requested=reset,
        modules_ready=snap.armed and offboard, last_platform_update_s=last_platform_update_s,
        last_telemetry_s=snap.position_rx_s if math.isfinite(snap.position_rx_s) else None,
        distance_to_platform_m=distance_m, height_above_roof_m=height_m, closing_speed_m_s=closing_m_s,
        descent_rate_m_s=descent_m_s,
        # the autopilot's land detector cannot tell a roof at ground level from the ground: accept its
        # "landed" only when our own relative estimate puts us over the roof
        touchdown_detected=(snap.landed_state == MAV_LANDED_STATE_ON_GROUND and mode is MissionMode.LANDING
                            and distance_m is not None and distance_m <= touchdown_max_offset_m),
        landed_off_platform=landed_off_platform, tilt_deg=tilt_deg,
        consecutive_planner_failures=planner_failures, platform_reachable=platform_reachable,
        touchdown_gate_expired=gate_expired, offboard_active=offboard, **extra)
