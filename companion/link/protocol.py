"""The link as the guidance sees it: what it reads from the autopilot and what it sends.

``companion.link.mavlink_link.MavlinkLink`` is the MAVLink implementation; the guidance depends on this
protocol only, so its parts can be stepped against any link (tests use small fakes).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from companion.common.frames import Vec3

if TYPE_CHECKING:
    from companion.link.gimbal import GimbalStatus


@dataclass(frozen=True, slots=True)
class VehicleSnapshot:
    """What the autopilot told us last (NED, SI). ``*_rx_s`` are local receive times (NaN: never)."""

    heartbeat_rx_s: float = math.nan
    armed: bool = False
    flight_mode: str = "UNKNOWN"
    system_status: int = 0
    landed_state: int = 0
    position_ned_m: Vec3 = (math.nan, math.nan, math.nan)
    velocity_ned_m_s: Vec3 = (math.nan, math.nan, math.nan)
    position_rx_s: float = math.nan
    roll_rad: float = math.nan
    pitch_rad: float = math.nan
    yaw_rad: float = math.nan
    attitude_rx_s: float = math.nan
    distance_bottom_m: float = math.nan
    home: tuple[float, float, float] | None = None
    time_boot_ms: int = 0
    # the share of the position stream's samples the link lost lately (``companion.link.loss``)
    position_loss_fraction: float = 0.0


@dataclass(frozen=True, slots=True)
class PlatformFix:
    """A platform DGPS fix from FOLLOW_TARGET, in the autopilot's local NED.

    measured_at_s: when it was measured, on the local clock (remote timestamp mapped with the
    estimated offset); received_s: when it arrived.
    """

    measured_at_s: float
    received_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3


@dataclass(frozen=True, slots=True)
class MissionStatus:
    """The companion's mission state as its link reports it (``companion.guidance.announce`` makes them).

    system_status: the MAV_STATE in each of the companion's HEARTBEATs from now on; custom_mode: its
    HEARTBEAT.custom_mode (the mission mode's number); text: a STATUSTEXT to send once now ("" = none),
    with MAV_SEVERITY ``severity``.
    """

    system_status: int
    custom_mode: int
    text: str = ""
    severity: int = 6


class GuidanceLink(Protocol):
    snapshot: VehicleSnapshot
    gimbal_status: deque[tuple[float, GimbalStatus]]

    def poll(self, now_s: float) -> None: ...

    def position_time_s(self) -> float:
        """When the newest position was valid, on the local clock (NaN: none yet)."""
        ...

    def take_platform_fixes(self) -> list[PlatformFix]: ...

    def configure_streams(self) -> None: ...

    def arm(self, force: bool = False) -> None: ...

    def disarm(self, force: bool = False) -> None: ...

    def set_mode(self, name: str) -> None: ...

    def request_heartbeat(self) -> None:
        """Ask the autopilot for a HEARTBEAT now (its mode, without waiting for the periodic one)."""
        ...

    def takeoff(self, altitude_m: float = ...) -> None: ...

    def send_setpoint(self, time_boot_ms: int, position_ned_m: Vec3 | None, velocity_ned_m_s: Vec3,
                      acceleration_ned_m_s2: Vec3, yaw_rad: float = ...) -> bool:
        """position None: a velocity setpoint. Thread-safe against the link's other calls: real time, the
        stream's thread sends too."""
        ...

    def send_gimbal_pitchyaw(self, pitch_rad: float, yaw_rad: float, pitch_rate_rad_s: float = ...,
                             yaw_rate_rad_s: float = ...) -> None: ...

    def send_landing_target(self, time_usec: int, target_position_ned_m: Vec3) -> bool: ...

    def report_mission(self, status: MissionStatus) -> None:
        """The mission's state for the HEARTBEAT, and its STATUSTEXT (if any) sent at once."""
        ...
