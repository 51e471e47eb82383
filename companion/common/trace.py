"""The trace row: the vehicle and the platform at one instant (scenario frame, ENU)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TraceRow:
    """The vehicle and the platform at one instant, scenario frame: the companion's view from its logs
    (``companion.reporting.logs``) or the SITL's truth (``sitl.truth``); reports and plots take either."""

    t_s: float
    vehicle_position_m: tuple[float, float, float]
    vehicle_velocity_m_s: tuple[float, float, float]
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    platform_position_m: tuple[float, float, float]
    platform_velocity_m_s: tuple[float, float, float]
    mode: str
