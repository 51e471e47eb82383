"""The moving platform's own radio: DGPS of the ground vehicle as FOLLOW_TARGET, plus a heartbeat.

The radio identifies as a ground rover with MAV_AUTOPILOT_INVALID so MAVSDK and QGC do not take it for
an autopilot. FOLLOW_TARGET.timestamp is the *measurement* time in ms on the simulation's time base (the
same base as the autopilot's time_boot_ms when ``boot_time_s`` matches), so the receiver can compensate
the DGPS latency. Unknown fields are NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.common.frames import Vec3, ned_to_geodetic
from sitl.mavlink.codec import MavCodec, mavlink
from sitl.mavlink.transport import Transport

M = mavlink
EST_CAP_POS = 1 << 0
EST_CAP_VEL = 1 << 1
NAN3 = [math.nan] * 3


@dataclass(slots=True)
class RadioStats:
    heartbeats: int = 0
    follow_targets: int = 0
    rx_datagrams: int = 0
    rejected: int = 0


class PlatformRadio:
    def __init__(self, transport: Transport, *, sysid: int = 200, compid: int = 158,
                 boot_time_s: float = 0.0) -> None:
        self.transport = transport
        self.codec = MavCodec(sysid, compid)
        self.boot_time_s = float(boot_time_s)
        self.stats = RadioStats()
        self._next_heartbeat_s: float | None = None

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        self.transport.send(self.codec.encode(msg))

    def poll(self, now_s: float) -> None:
        """Drain (and ignore) input; send the 1 Hz heartbeat when due."""
        for data in self.transport.recv():
            self.stats.rx_datagrams += 1
            self.codec.decode(data)
        if self._next_heartbeat_s is None or now_s >= self._next_heartbeat_s:
            self._send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                   M.MAV_STATE_ACTIVE, 3))
            self.stats.heartbeats += 1
            nxt = (self._next_heartbeat_s or now_s) + 1.0
            self._next_heartbeat_s = nxt if nxt > now_s else now_s + 1.0

    def send_dgps(self, now_s: float, measured_at_s: float, position_ned_m: Vec3, velocity_ned_m_s: Vec3,
                  home: tuple[float, float, float]) -> bool:
        """One DGPS sample as FOLLOW_TARGET; returns False (nothing sent) for non-finite input."""
        vals = list(position_ned_m) + list(velocity_ned_m_s) + [measured_at_s]
        if not all(math.isfinite(float(v)) for v in vals):
            self.stats.rejected += 1
            return False
        self.poll(now_s)
        lat, lon, alt = ned_to_geodetic(position_ned_m, home[0], home[1], home[2])
        t_ms = max(0, int(round((measured_at_s - self.boot_time_s) * 1000.0)))
        msg = M.MAVLink_follow_target_message(
            t_ms, EST_CAP_POS | EST_CAP_VEL, int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt),
            [float(v) for v in velocity_ned_m_s], NAN3, [math.nan] * 4, NAN3, NAN3, 0)
        self._send(msg)
        self.stats.follow_targets += 1
        return True

    def close(self) -> None:
        self.transport.close()
