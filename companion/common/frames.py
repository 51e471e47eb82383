"""All frame conversions, in one place.

Frames used in this project:

* **scenario** (= ENU): x east, y north, z up, metres. Scenario files and reports use it.
* **NED** local: x north, y east, z down, metres, origin at home. The autopilot, MAVLink
  LOCAL_POSITION_NED and SET_POSITION_TARGET_LOCAL_NED use it.
* **FRD** body: x forward, y right, z down. Attitude quaternions are body FRD -> NED, (w, x, y, z).
* **geodetic** WGS-84 lat/lon in degrees, altitude in metres MSL, via a flat-earth tangent plane at
  the home position (accurate to millimetres over the few hundred metres a landing spans).
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

EARTH_RADIUS_M = 6_378_137.0
# PX4 SITL's default home (Zurich), used unless a scenario says otherwise.
DEFAULT_HOME_LAT_DEG = 47.397742
DEFAULT_HOME_LON_DEG = 8.545594
DEFAULT_HOME_ALT_M = 488.0


def enu_to_ned(v: Vec3) -> Vec3:
    """Scenario/ENU vector -> NED vector (also NED -> ENU: the map is its own inverse)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


ned_to_enu = enu_to_ned


def ned_to_geodetic(position_ned_m: Vec3, home_lat_deg: float, home_lon_deg: float,
                    home_alt_m: float) -> tuple[float, float, float]:
    """Local NED position -> (lat_deg, lon_deg, alt_m_msl), flat earth at home."""
    n, e, d = position_ned_m
    lat = home_lat_deg + math.degrees(n / EARTH_RADIUS_M)
    lon = home_lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(home_lat_deg))))
    return lat, lon, home_alt_m - d


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, home_lat_deg: float,
                    home_lon_deg: float, home_alt_m: float) -> Vec3:
    """(lat_deg, lon_deg, alt_m_msl) -> local NED position, flat earth at home."""
    n = math.radians(lat_deg - home_lat_deg) * EARTH_RADIUS_M
    e = math.radians(lon_deg - home_lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(home_lat_deg))
    return (n, e, home_alt_m - alt_m)


def quat_to_euler(q: Quat) -> Vec3:
    """Quaternion (w, x, y, z), body FRD -> NED, to (roll, pitch, yaw) in rad (ZYX)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def euler_to_quat(roll: float, pitch: float, yaw: float) -> Quat:
    """(roll, pitch, yaw) in rad (ZYX) -> quaternion (w, x, y, z), body FRD -> NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate body vector v into the world frame with q (w, x, y, z)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_vec x v ; v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def quat_rotate_inverse(q: Quat, v: Vec3) -> Vec3:
    """Rotate world vector v into the body frame with q (w, x, y, z)."""
    w, x, y, z = q
    return quat_rotate((w, -x, -y, -z), v)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
