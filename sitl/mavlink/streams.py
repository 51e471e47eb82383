"""The telemetry streams of one link: which messages, PX4's default rates, and when each is due.

``StreamSchedule`` is pure bookkeeping on sim time (no sockets, no messages): the endpoint asks it what
is due at ``now_s`` and sends that. A stream keeps its phase: its next time is the previous due time plus
its interval, unless that is already past (after a stall), then ``now_s`` plus the interval.
"""

from __future__ import annotations

from sitl.mavlink.codec import mavlink
from sitl.mavlink.fields import finite

M = mavlink
MSG_HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
HEARTBEAT_INTERVAL_S = 1.0
STREAM_IDS: dict[str, int] = {
    "SYS_STATUS": M.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "HOME_POSITION": M.MAVLINK_MSG_ID_HOME_POSITION,
    "GPS_RAW_INT": M.MAVLINK_MSG_ID_GPS_RAW_INT,
    "HIGHRES_IMU": M.MAVLINK_MSG_ID_HIGHRES_IMU,
    "DISTANCE_SENSOR": M.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    "BATTERY_STATUS": M.MAVLINK_MSG_ID_BATTERY_STATUS,
    "POSITION_TARGET_LOCAL_NED": M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "TIMESYNC": M.MAVLINK_MSG_ID_TIMESYNC,
    "VFR_HUD": M.MAVLINK_MSG_ID_VFR_HUD,
}

# PX4 default rates in Hz (conventions §2.4); 0 = not streamed by default (but can be requested).
DEFAULT_RATES_HZ: dict[str, dict[str, float]] = {
    "onboard": {
        "TIMESYNC": 10,
        "ATTITUDE": 100,
        "ATTITUDE_QUATERNION": 50,
        "LOCAL_POSITION_NED": 30,
        "GLOBAL_POSITION_INT": 50,
        "SYS_STATUS": 5,
        "EXTENDED_SYS_STATE": 5,
        "HOME_POSITION": 0.5,
        "POSITION_TARGET_LOCAL_NED": 10,
        "GPS_RAW_INT": 5,
        "HIGHRES_IMU": 50,
        "DISTANCE_SENSOR": 10,
        "BATTERY_STATUS": 1,
        "VFR_HUD": 10,
    },
    "gcs": {
        "TIMESYNC": 1,
        "ATTITUDE": 50,
        "ATTITUDE_QUATERNION": 0,
        "LOCAL_POSITION_NED": 50,
        "GLOBAL_POSITION_INT": 50,
        "SYS_STATUS": 1,
        "EXTENDED_SYS_STATE": 1,
        "HOME_POSITION": 0.5,
        "POSITION_TARGET_LOCAL_NED": 50,
        "GPS_RAW_INT": 1,
        "HIGHRES_IMU": 0,
        "DISTANCE_SENSOR": 1,
        "BATTERY_STATUS": 0.5,
        "VFR_HUD": 4,
    },
}
MAX_RATE_HZ = 1000.0
MAX_INTERVAL_US = 1e8          # 100 s between two messages: slower than any use of a stream


class StreamSchedule:
    """Stream intervals (PX4's defaults for ``link``, changed by SET_MESSAGE_INTERVAL) and due times."""

    def __init__(self, link: str) -> None:
        """link: a key of ``DEFAULT_RATES_HZ``."""
        self._default_interval_s: dict[int, float | None] = {}
        for name, msg_id in STREAM_IDS.items():
            hz = DEFAULT_RATES_HZ[link].get(name, 0.0)
            self._default_interval_s[msg_id] = 1.0 / hz if hz > 0 else None
        self._interval_s: dict[int, float | None] = dict(self._default_interval_s)
        self._next_due: dict[int, float] = {}
        self._next_heartbeat_s: float | None = None

    def knows(self, msg_id: int) -> bool:
        """``msg_id`` is one of the streams (the heartbeat is not: it always runs at 1 Hz)."""
        return msg_id in self._interval_s

    def interval_s(self, msg_id: int) -> float | None:
        """Current stream interval (None = off, or not a stream)."""
        if msg_id == MSG_HEARTBEAT:
            return HEARTBEAT_INTERVAL_S
        return self._interval_s.get(msg_id)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, > 0 interval in µs (at most
        MAX_INTERVAL_US); any other value is refused (a stray -1e30 must not switch a stream off)."""
        if msg_id not in self._interval_s or not finite(interval_us):
            return False
        if interval_us > MAX_INTERVAL_US or (interval_us < 0 and round(interval_us) != -1):
            return False
        if interval_us < 0:
            self._interval_s[msg_id] = None
        elif interval_us == 0:
            self._interval_s[msg_id] = self._default_interval_s[msg_id]
        else:
            self._interval_s[msg_id] = max(float(interval_us) * 1e-6, 1.0 / MAX_RATE_HZ)
        self._next_due.pop(msg_id, None)
        return True

    def restart_timing(self) -> None:
        """Every stream (and the heartbeat) due at the next call, at the intervals set."""
        self._next_due.clear()
        self._next_heartbeat_s = None

    def reset(self) -> None:
        """Back to the defaults (SET_MESSAGE_INTERVAL requests forgotten), everything due at once."""
        self._interval_s = dict(self._default_interval_s)
        self.restart_timing()

    def heartbeat_due(self, now_s: float) -> bool:
        """Whether the heartbeat is due at ``now_s``; if so, its next time is scheduled."""
        if self._next_heartbeat_s is not None and now_s < self._next_heartbeat_s:
            return False
        nxt = (self._next_heartbeat_s or now_s) + HEARTBEAT_INTERVAL_S
        self._next_heartbeat_s = nxt if nxt > now_s else now_s + HEARTBEAT_INTERVAL_S
        return True

    def due(self, now_s: float) -> list[int]:
        """The streams due at ``now_s`` (in ``STREAM_IDS`` order); their next times are scheduled."""
        out: list[int] = []
        for msg_id, interval in self._interval_s.items():
            if interval is None:
                continue
            due = self._next_due.get(msg_id)
            if due is not None and now_s < due:
                continue
            out.append(msg_id)
            nxt = (due if due is not None else now_s) + interval
            self._next_due[msg_id] = nxt if nxt > now_s else now_s + interval
        return out
