"""The vehicle's state as the guidance uses it, from the autopilot's telemetry (pure functions)."""

from __future__ import annotations

import math

from companion.common.frames import Vec3, ned_to_enu
from companion.estimation.platform_kf import PlatformKalmanFilter
from companion.guidance.config import GuidanceConfig
from companion.link.protocol import VehicleSnapshot

MAV_LANDED_STATE_ON_GROUND = 1

VehicleState = tuple[Vec3, Vec3]      # position (m) and velocity (m/s), ENU


def tilt_deg(roll_rad: float, pitch_rad: float) -> float | None:
    """Angle between the body z axis and the vertical (deg); None when the attitude is unknown."""
    if not (math.isfinite(roll_rad) and math.isfinite(pitch_rad)):
        return None
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll_rad) * math.cos(pitch_rad)))))


def vehicle_enu(snap: VehicleSnapshot, kf: PlatformKalmanFilter,
                config: GuidanceConfig) -> VehicleState | None:
    """The vehicle's position and velocity (ENU); None until the autopilot reports them.

    Over the roof, the height comes from the millimetre-wave radar (DISTANCE_SENSOR, 0.01 m) on top of the
    platform's roof estimate: the autopilot's own height (baro + GPS) is centimetres off, which makes
    touchdown come early or late (the paper feeds the radar to the altitude loop for the same reason)."""
    if not all(math.isfinite(c) for c in snap.position_ned_m + snap.velocity_ned_m_s):
        return None
    p = ned_to_enu(snap.position_ned_m)
    d = snap.distance_bottom_m
    c = config
    if (c.radar_height and math.isfinite(d) and 0.0 < d < c.radar_max_height_m and kf.initialised
            and math.isfinite(snap.roll_rad) and math.isfinite(snap.position_rx_s)):
        est = kf.predict(snap.position_rx_s)
        near = math.hypot(p[0] - est.position_m[0], p[1] - est.position_m[1]) < c.radar_footprint_m
        if est.valid and near:
            h = d * math.cos(snap.roll_rad) * math.cos(snap.pitch_rad)
            roof = est.position_m[2]
            if abs((p[2] - roof) - h) < c.radar_gate_m:
                p = (p[0], p[1], roof + h)
    return p, ned_to_enu(snap.velocity_ned_m_s)
