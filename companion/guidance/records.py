"""What a flight's guidance records for reports, plots and the flight log (scenario frame, ENU)."""

from __future__ import annotations

from dataclasses import dataclass, field

from companion.common.frames import Vec3
from companion.mpc import Plan


@dataclass(frozen=True, slots=True)
class PlanRecord:
    """One replan."""

    t_s: float
    status: str
    solve_time_s: float
    h_s: float
    t_go_s: float
    mode: str
    plan: Plan | None


@dataclass(frozen=True, slots=True)
class SetpointRecord:
    t_s: float
    position_m: Vec3
    velocity_m_s: Vec3
    acceleration_m_s2: Vec3
    filled: bool = False        # sent by the stream's thread for a slot the loop was late for (real time)
    by_velocity: bool = False   # sent as a velocity setpoint (``VelocitySetpoints.setpoint``)


Setpoint = tuple[Vec3, Vec3, Vec3]     # position (m), velocity (m/s), acceleration (m/s^2), ENU


@dataclass
class GuidanceLog:
    """Appended to by the guidance's parts in the order things happen (the events' order is part of it)."""

    plans: list[PlanRecord] = field(default_factory=list)
    setpoints: list[SetpointRecord] = field(default_factory=list)
    platform_updates_s: list[float] = field(default_factory=list)
    platform_estimates: list[tuple[float, Vec3, Vec3]] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)

    def event(self, t_s: float, text: str) -> None:
        self.events.append((t_s, text))
