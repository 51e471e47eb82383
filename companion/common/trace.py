"""The trace row: the vehicle and the platform at one instant (scenario frame, ENU)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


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

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TraceRow:
        """A row from its JSON form (``dataclasses.asdict``: vectors as lists)."""
        def v3(key: str) -> tuple[float, float, float]:
            x = d[key]
            return float(x[0]), float(x[1]), float(x[2])
        return cls(float(d["t_s"]), v3("vehicle_position_m"), v3("vehicle_velocity_m_s"),
                   float(d["roll_deg"]), float(d["pitch_deg"]), float(d["yaw_deg"]),
                   v3("platform_position_m"), v3("platform_velocity_m_s"), str(d["mode"]))
