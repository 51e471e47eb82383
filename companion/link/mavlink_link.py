"""The companion's MAVLink adapter (pymavlink): heartbeat as an onboard computer, telemetry in,
commands and SET_POSITION_TARGET_LOCAL_NED out, the mission's state and its changes for the ground station.

The HEARTBEAT (1 Hz, component 191, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) carries the
mission state last reported (``report_mission``: system_status and custom_mode, see
``companion.guidance.announce``); its STATUSTEXTs go out at once, chunked by ``companion.common.statustext``.
The autopilot forwards both to its other links (PX4's MAV_x_FORWARD), so QGroundControl sees them.

Non-blocking: ``poll(now_s)`` drains the transport, updates the typed snapshot and sends the 1 Hz
heartbeat. Everything in and out of here is in the autopilot's local NED frame; conversions to the
scenario/ENU frame are ``companion.common.frames``'. Garbage input is counted, never raised: each datagram is
parsed on its own (a truncated frame never swallows the next datagram), and values no autopilot or
platform radio can send (positions beyond 10 km, speeds beyond 100 m/s, latitudes beyond ±90°, remote
clocks jumping ahead, undefined PX4 modes) are dropped and counted as ``rx_implausible``.

With ``signing`` (``companion.link.signing.SigningConfig``) every packet sent is signed and every packet
received must be validly signed by the same key, newer than the last of its stream: unsigned, wrongly
signed and replayed packets are dropped and counted (``rx_unsigned_rejected``, ``rx_bad_signature``,
``rx_replay_rejected``).
"""

from __future__ import annotations

import enum
import math
import os
import threading
from collections import deque
from dataclasses import dataclass, field, fields
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.common import fastcodec
from companion.common.frames import Vec3, geodetic_to_ned  # noqa: E402
from companion.common.statustext import statustext_chunks
from companion.link import gimbal, px4  # noqa: E402
from companion.link.loss import StreamLossMeter
from companion.link.protocol import MissionStatus, PlatformFix, VehicleSnapshot  # noqa: E402
from companion.link.signing import SigningConfig, SigningGuard  # noqa: E402
from companion.link.transport import DatagramTransport  # noqa: E402

MAV_COMP_ID_ONBOARD_COMPUTER = 191
# what the HEARTBEAT says before the guidance reports: the idle mission (companion.guidance.announce)
IDLE_MISSION = MissionStatus(mavlink.MAV_STATE_STANDBY, 0)

MAX_SETPOINT_ABS_M = 10_000.0
MAX_SETPOINT_ABS_M_S = 100.0
MAX_SETPOINT_ABS_M_S2 = 100.0
TM_POSITION_IGNORED = 0b111        # SET_POSITION_TARGET_LOCAL_NED type_mask: x, y, z ignored

# plausibility of what we receive (beyond these it is garbage or an attack, never a vehicle state)
MAX_POSITION_ABS_M = 10_000.0          # local NED position from home
MAX_SPEED_ABS_M_S = 100.0
MAX_ANGLE_ABS_RAD = 2.0 * math.pi
MAX_REMOTE_TIME_S = 2.0**32 / 1000.0   # time_boot_ms is a uint32 of ms
MAX_CLOCK_STEP_S = 1.0                 # a remote time implying the clock offset drops by more: refused
MAX_LATENCY_STEP_S = 0.05              # a sample this much earlier than the mapping: taken only when ...
LATENCY_CONFIRM_SAMPLES = 5            # ... this many in a row are
OFFSET_RECOVERY_SAMPLES = 100          # this many in a row above offset + step: adopt their minimum
OTHER_CLOCK_RECOVERY_SAMPLES = 10      # platform fixes in a row ahead of the autopilot's clock: own mapping
MAX_FIX_AGE_S = 2.0                    # a platform fix measured longer ago than this is useless
MAX_SAMPLE_AGE_S = 0.5                 # an attitude sample older than this is not the autopilot's latest
INVALID_SIGNATURE = "Invalid signature"   # pymavlink's BAD_DATA reason for a packet signing refused


# message id -> rate (Hz) the guidance asks for; 0 switches the stream off
STREAMS_HZ = {
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 10.0,
    mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 0.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 0.0,
}


class LinkError(RuntimeError):
    pass


@dataclass(frozen=True, slots=True)
class IncomingCommand:
    """A COMMAND_LONG addressed to this component (e.g. a ground station's MAV_CMD_NAV_LAND)."""

    received_s: float
    source_sysid: int
    source_compid: int
    command: int
    params: tuple[float, ...]
    confirmation: int = 0


@dataclass
class LinkStats:
    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad: int = 0
    tx_messages: int = 0
    setpoints_sent: int = 0
    setpoints_refused: int = 0
    statustexts_sent: int = 0
    rx_implausible: int = 0
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    rx_replay_rejected: int = 0
    acks: dict[int, int] = field(default_factory=dict)



class _Track(enum.Enum):
    TRACKED = "tracked"
    RECOVERED = "recovered"      # the remote clock restarted: the mapping now follows it
    REJECTED = "rejected"        # more than MAX_CLOCK_STEP_S ahead of the mapping


class _ClockMap:
    """One remote clock mapped onto the local one: ``offset_s`` = local - remote, the minimum seen (the
    least-latency sample); a run of samples later than it by more than MAX_CLOCK_STEP_S means the
    remote clock restarted, and the mapping follows their minimum."""

    def __init__(self) -> None:
        self.offset_s: float | None = None
        self._off_run = 0
        self._off_min = math.inf
        self._early_run = 0
        self._early_max = -math.inf

    def reset_count(self) -> None:
        self._off_run, self._off_min = 0, math.inf

    def count_off(self, off: float, samples: int) -> bool:
        """Count a sample off the mapping; after ``samples`` in a row adopt their minimum (True)."""
        self._off_run += 1
        self._off_min = min(self._off_min, off)
        if self._off_run >= samples:
            self.offset_s = self._off_min
            self.reset_count()
            return True
        return False

    def track(self, off: float, samples: int) -> _Track:
        """One sample's offset against the established mapping."""
        cur = self.offset_s
        assert cur is not None
        if off < cur - MAX_CLOCK_STEP_S:
            return _Track.REJECTED
        if off < cur - MAX_LATENCY_STEP_S:
            # much less latency than ever seen: one such sample is a corrupted or replayed frame (taking
            # it would shift every later timestamp for good); a run of them is a real change, and the
            # mapping takes the least of their improvements
            self._early_run += 1
            self._early_max = max(self._early_max, off)
            if self._early_run < LATENCY_CONFIRM_SAMPLES:
                return _Track.REJECTED
            off = self._early_max
        self._early_run, self._early_max = 0, -math.inf
        if off < cur:
            self.offset_s = off
            self.reset_count()
        elif off > cur + MAX_CLOCK_STEP_S:
            # consistently later than the mapping: the remote clock restarted (or a bogus first sample
            # set the mapping): after enough samples in a row, follow the remote clock again
            if self.count_off(off, samples):
                return _Track.RECOVERED
        else:
            self.reset_count()
        return _Track.TRACKED


class MavlinkLink:
    """One MAVLink connection from the companion to the autopilot (and the platform's radio).

    target: (sysid, compid) of the autopilot; platform_sysid: the ground vehicle's radio.
    """

    def __init__(self, transport: DatagramTransport, *, sysid: int = 1,
                 compid: int = MAV_COMP_ID_ONBOARD_COMPUTER, target: tuple[int, int] = (1, 1),
                 platform_sysid: int = 200, signing: SigningConfig | None = None) -> None:
        """signing: MAVLink 2 signing on this link (None: off, everything accepted unsigned)."""
        self.transport = transport
        self._out = _Sink()
        self.mav = mavlink.MAVLink(self._out, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        fastcodec.install_fast_send(self.mav)     # the same bytes as pymavlink's MAVLink.send, faster
        # real time, the setpoint stream's thread sends too (``StreamFiller``): encoding (sequence numbers,
        # signing timestamps), parsing and the socket's writes take this lock
        self.lock = threading.RLock()
        _send = self.mav.send

        def locked_send(msg: Any, force_mavlink1: bool = False) -> None:
            with self.lock:
                _send(msg, force_mavlink1=force_mavlink1)
        self.mav.send = locked_send
        self.signing: SigningGuard | None = None
        if signing is not None:
            self.enable_signing(signing)
        self.target_sysid, self.target_compid = target
        self.platform_sysid = platform_sysid
        self.snapshot = VehicleSnapshot()
        self.platform_fixes: deque[PlatformFix] = deque(maxlen=256)
        self.acks: deque[tuple[float, int, int]] = deque(maxlen=64)   # (rx time, command, result)
        self.statustexts: deque[tuple[float, str]] = deque(maxlen=64)
        # (local time of the sample, decoded status) from GIMBAL_DEVICE_ATTITUDE_STATUS of our system
        self.gimbal_status: deque[tuple[float, gimbal.GimbalStatus]] = deque(maxlen=64)
        self.stats = LinkStats()
        self.position_loss = StreamLossMeter()          # gaps in the accepted LOCAL_POSITION_NED stream
        # COMMAND_LONGs addressed to our (sysid, compid), for the service to act on and acknowledge
        self.incoming_commands: deque[IncomingCommand] = deque(maxlen=32)
        self._last_hb_s = -math.inf
        self.mission = IDLE_MISSION
        self._text_id = 0                               # the last chunked STATUSTEXT's id
        self._clock = _ClockMap()                       # the autopilot's boot clock
        # the platform radio's clock shares the autopilot's mapping (both GPS-disciplined here, so the
        # DGPS latency survives it) until the autopilot's boot clock restarts: then the radio keeps the
        # old mapping and is tracked on its own (its clock did not restart)
        self._platform_clock = _ClockMap()
        self._boot_t0_s: float | None = None

    def enable_signing(self, config: SigningConfig) -> None:
        """Sign everything sent from now on; refuse unsigned, wrongly signed and replayed input."""
        self.signing = SigningGuard(config)
        self.signing.install(self.mav)

    # ------------------------------------------------------------------ io
    def _flush(self) -> None:
        with self.lock:
            for pkt in self._out.take():
                self.transport.send(pkt)
                self.stats.tx_messages += 1

    def poll(self, now_s: float) -> None:
        """Drain incoming datagrams, update the snapshot, send the heartbeat when due."""
        with self.lock:
            self._poll(now_s)

    def _poll(self, now_s: float) -> None:
        if self.signing is not None:
            self.signing.before_send()
        for data in self.transport.recv():
            self.stats.rx_datagrams += 1
            # whole valid unsigned frames: the fast path (the same messages); anything else: pymavlink
            msgs = fastcodec.decode_datagram(self.mav, data)
            if msgs is None:
                self._reset_parser()      # a datagram is whole: leftovers of a truncated one must not stay
                try:
                    msgs = self.mav.parse_buffer(data) or []
                except Exception:   # pymavlink raises on many kinds of garbage
                    self.stats.rx_bad += 1
                    continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    if getattr(m, "reason", "") != INVALID_SIGNATURE:   # signing counts those itself
                        self.stats.rx_bad += 1
                    continue
                self.stats.rx_messages += 1
                try:
                    self._handle(now_s, m)
                except (ValueError, TypeError, OverflowError, ArithmeticError, IndexError, KeyError):
                    self.stats.rx_bad += 1
            if self.mav.buf_len() > 0:     # a truncated frame at the end of the datagram
                self.stats.rx_bad += 1
        self._reset_parser()
        if self.signing is not None:
            st = self.signing.stats
            self.stats.rx_unsigned_rejected = st.unsigned_rejected
            self.stats.rx_bad_signature = st.bad_signature
            self.stats.rx_replay_rejected = st.replay_rejected
        if now_s - self._last_hb_s >= 1.0:
            self._last_hb_s = now_s
            self.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                    0, self.mission.custom_mode, self.mission.system_status)
        self._flush()

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def position_time_s(self) -> float:
        """Local-clock time at which the last LOCAL_POSITION_NED was valid (the autopilot's time_boot_ms
        mapped with the smallest observed latency); its receive time if no mapping yet."""
        s = self.snapshot
        if self._clock.offset_s is None or not s.time_boot_ms:
            return s.position_rx_s
        return s.time_boot_ms / 1000.0 + self._clock.offset_s

    def _remote_time_to_local(self, now_s: float, remote_s: float, establish: bool = False,
                              platform: bool = False) -> float | None:
        """Map a remote time (s on the autopilot's boot clock) to the local clock with the smallest
        latency seen; None (counted, the message is dropped) for a time no clock of ours can produce:
        beyond the uint32 ms range, or more than MAX_CLOCK_STEP_S ahead of the established mapping (one
        such sample would otherwise shift every later timestamp for good). Only the autopilot's own
        position stream (``establish``) starts the mapping; other sources are dropped until then.
        ``platform``: the platform radio's clock, which shares the autopilot's mapping until it has one
        of its own (see ``_platform_clock``)."""
        if not (math.isfinite(remote_s) and 0.0 <= remote_s <= MAX_REMOTE_TIME_S):
            self.stats.rx_implausible += 1
            return None
        off = now_s - remote_s
        ap, pf = self._clock, self._platform_clock
        if platform and pf.offset_s is not None:
            return self._mapped(remote_s, pf.track(off, OFFSET_RECOVERY_SAMPLES), pf)
        if ap.offset_s is None:
            if not establish:
                return None
            ap.offset_s = off
            return remote_s + off
        if platform:
            if off < ap.offset_s - MAX_CLOCK_STEP_S:
                # a second clock consistently "ahead" of the autopilot's mapping is not the same clock
                # (the link restarted with the autopilot, not with the radio): track it on its own from
                # its freshest samples (the mapping then puts its latency at zero)
                if pf.count_off(off, OTHER_CLOCK_RECOVERY_SAMPLES):
                    return self._mapped(remote_s, pf.track(off, OFFSET_RECOVERY_SAMPLES), pf)
                self.stats.rx_implausible += 1
                return None
            pf.reset_count()
        before = ap.offset_s
        status = ap.track(off, OFFSET_RECOVERY_SAMPLES)
        if status is _Track.RECOVERED and establish and pf.offset_s is None:
            pf.offset_s = before        # the autopilot restarted, not the platform radio
        return self._mapped(remote_s, status, ap)

    def _stale(self, now_s: float, remote_s: float) -> bool:
        """A sample on the autopilot's boot clock measured more than MAX_SAMPLE_AGE_S ago (or ahead of
        now by more than MAX_CLOCK_STEP_S) on the established mapping: a replayed or corrupted frame, not
        the autopilot's latest. Without a mapping yet nothing is stale. Looks only: the mapping is the
        position stream's to move (after an autopilot reboot it recovers there, and until then the
        rebooted clock's samples read as stale)."""
        off = self._clock.offset_s
        if off is None:
            return False
        age = now_s - (remote_s + off)
        return not (-MAX_CLOCK_STEP_S <= age <= MAX_SAMPLE_AGE_S)

    def _mapped(self, remote_s: float, status: _Track, clock: _ClockMap) -> float | None:
        if status is _Track.REJECTED:
            self.stats.rx_implausible += 1
            return None
        assert clock.offset_s is not None
        return remote_s + clock.offset_s

    def _handle(self, now_s: float, m: mavlink.MAVLink_message) -> None:
        src = m.get_srcSystem()
        comp = m.get_srcComponent()
        t = m.get_type()
        s = self.snapshot
        if t == "COMMAND_LONG" and m.target_system == self.mav.srcSystem \
                and m.target_component == self.mav.srcComponent:
            params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            self.incoming_commands.append(IncomingCommand(now_s, src, comp, int(m.command), params,
                                                          int(m.confirmation)))
            return
        if src == self.platform_sysid:
            if t == "FOLLOW_TARGET" and s.home is not None:
                self._platform_fix(now_s, m)
            return
        if t == "GIMBAL_DEVICE_ATTITUDE_STATUS" and src == self.target_sysid:   # any component (154)
            try:
                g = gimbal.parse_gimbal_device_attitude_status(m, s.yaw_rad)
            except gimbal.GimbalMessageError:
                self.stats.rx_bad += 1
                return
            t_local = self._remote_time_to_local(now_s, g.time_boot_ms / 1000.0)
            if t_local is not None:
                self.gimbal_status.append((t_local, g))
            return
        if src != self.target_sysid or comp != self.target_compid:
            return
        if t == "HEARTBEAT":
            mode = px4.decode(m.custom_mode)
            if "UNKNOWN" in mode or not (m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                self.stats.rx_implausible += 1      # PX4 always reports one of its custom modes
                return
            self.snapshot = _replace(s, heartbeat_rx_s=now_s, armed=bool(m.base_mode & 128),
                                     flight_mode=mode, system_status=m.system_status)
        elif t == "LOCAL_POSITION_NED":
            p, v = (m.x, m.y, m.z), (m.vx, m.vy, m.vz)
            if not (_bounded(p, MAX_POSITION_ABS_M) and _bounded(v, MAX_SPEED_ABS_M_S)):
                self.stats.rx_implausible += 1
                return
            if self._remote_time_to_local(now_s, m.time_boot_ms / 1000.0, establish=True) is not None:
                self.position_loss.note(m.time_boot_ms / 1000.0)
                self.snapshot = _replace(s, position_ned_m=p, velocity_ned_m_s=v, position_rx_s=now_s,
                                         time_boot_ms=m.time_boot_ms,
                                         position_loss_fraction=self.position_loss.fraction)
        elif t == "ATTITUDE":
            if self._stale(now_s, m.time_boot_ms / 1000.0):
                self.stats.rx_implausible += 1
            elif _bounded((m.roll, m.pitch, m.yaw), MAX_ANGLE_ABS_RAD):
                self.snapshot = _replace(s, roll_rad=m.roll, pitch_rad=m.pitch, yaw_rad=m.yaw,
                                         attitude_rx_s=now_s)
            else:
                self.stats.rx_implausible += 1
        elif t == "EXTENDED_SYS_STATE":
            if 0 <= m.landed_state <= mavlink.MAV_LANDED_STATE_LANDING:
                self.snapshot = _replace(s, landed_state=m.landed_state)
            else:
                self.stats.rx_implausible += 1
        elif t == "DISTANCE_SENSOR":
            self.snapshot = _replace(s, distance_bottom_m=m.current_distance / 100.0)
        elif t == "HOME_POSITION":
            lat, lon, alt = m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0
            if abs(lat) <= 90.0 and abs(lon) <= 180.0 and abs(alt) <= MAX_POSITION_ABS_M:
                self.snapshot = _replace(s, home=(lat, lon, alt))
            else:
                self.stats.rx_implausible += 1
        elif t == "COMMAND_ACK":
            self.acks.append((now_s, m.command, m.result))
            self.stats.acks[m.result] = self.stats.acks.get(m.result, 0) + 1
        elif t == "STATUSTEXT":
            self.statustexts.append((now_s, str(m.text).rstrip("\x00")))

    def _platform_fix(self, now_s: float, m: mavlink.MAVLink_message) -> None:
        home = self.snapshot.home
        assert home is not None
        lat, lon, alt = m.lat / 1e7, m.lon / 1e7, float(m.alt)
        vel = tuple(float(c) for c in m.vel)
        if not all(math.isfinite(c) for c in (lat, lon, alt, *vel)):
            self.stats.rx_bad += 1
            return
        if abs(lat) > 90.0 or abs(lon) > 180.0 or not _bounded(vel, MAX_SPEED_ABS_M_S):
            self.stats.rx_implausible += 1
            return
        pos = geodetic_to_ned(lat, lon, alt, *home)
        if not _bounded(pos, MAX_POSITION_ABS_M):
            self.stats.rx_implausible += 1
            return
        measured = self._remote_time_to_local(now_s, m.timestamp / 1000.0, platform=True)
        if measured is None:
            return
        if now_s - measured > MAX_FIX_AGE_S:
            self.stats.rx_implausible += 1
            return
        self.platform_fixes.append(PlatformFix(min(measured, now_s), now_s, pos, (vel[0], vel[1], vel[2])))

    # ------------------------------------------------------------------ mission state
    def report_mission(self, status: MissionStatus) -> None:
        """``status`` in every HEARTBEAT from now on; its text (if any) as STATUSTEXT now."""
        self.mission = status
        if status.text:
            self.send_statustext(status.text, status.severity)

    def send_statustext(self, text: str, severity: int) -> None:
        """STATUSTEXT (MAV_SEVERITY ``severity``), in 50-character chunks when longer."""
        chunks, self._text_id = statustext_chunks(text, self._text_id)
        for data, text_id, seq in chunks:
            self.mav.statustext_send(severity, data, text_id, seq)
        self.stats.statustexts_sent += 1
        self._flush()

    # ------------------------------------------------------------------ commands
    def command_long(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target_sysid, self.target_compid, command, 0, *p[:7])
        self._flush()

    def send_command_ack(self, command: int, result: int, target: tuple[int, int]) -> None:
        """COMMAND_ACK for a command someone sent us (``target``: its sender's sysid, compid)."""
        self.mav.command_ack_send(command, result, 0, 0, target[0], target[1])
        self._flush()

    def request_message_interval(self, msg_id: int, rate_hz: float) -> None:
        self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / rate_hz)

    def disable_message(self, msg_id: int) -> None:
        self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), -1.0)

    def configure_streams(self) -> None:
        """Ask for what guidance uses at the rate it needs; switch off what it never reads (saves the
        autopilot's link bandwidth and our parsing time on a Jetson-class CPU)."""
        for msg_id, hz in STREAMS_HZ.items():
            if hz > 0:
                self.request_message_interval(msg_id, hz)
            else:
                self.disable_message(msg_id)
        self.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)

    def request_message(self, msg_id: int) -> None:
        self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, float(msg_id))

    def request_heartbeat(self) -> None:
        """PX4 answers REQUEST_MESSAGE for any of its streams, the heartbeat too
        (MavlinkReceiver::handle_request_message_command)."""
        self.request_message(mavlink.MAVLINK_MSG_ID_HEARTBEAT)

    def arm(self, force: bool = False) -> None:
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196.0 if force else 0.0)

    def disarm(self, force: bool = False) -> None:
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0 if force else 0.0)

    def set_mode(self, name: str) -> None:
        """PX4 mode by name ('OFFBOARD', 'AUTO.LOITER', ...) via DO_SET_MODE (main, sub as integers)."""
        main, sub = px4.encode(name)
        self.command_long(mavlink.MAV_CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                          float(main), float(sub))

    def takeoff(self, altitude_m: float = math.nan) -> None:
        self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, math.nan, math.nan, math.nan, math.nan, math.nan,
                          math.nan, altitude_m)

    def land(self) -> None:
        self.command_long(mavlink.MAV_CMD_NAV_LAND, math.nan, math.nan, math.nan, math.nan, math.nan,
                          math.nan, math.nan)

    def send_setpoint(self, time_boot_ms: int, position_ned_m: Vec3 | None, velocity_ned_m_s: Vec3,
                      acceleration_ned_m_s2: Vec3, yaw_rad: float = math.nan) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration (type_mask 2048, or 3072
        without yaw); position None: a velocity setpoint (the position bits ignored too, PX4's velocity
        and acceleration offboard control). A non-finite or absurd value is never sent: returns False and
        counts it. Thread-safe (the stream's thread, real time)."""
        with self.lock:
            return self._send_setpoint(time_boot_ms, position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2,
                                       yaw_rad)

    def _send_setpoint(self, time_boot_ms: int, position_ned_m: Vec3 | None, velocity_ned_m_s: Vec3,
                       acceleration_ned_m_s2: Vec3, yaw_rad: float) -> bool:
        pos = (0.0, 0.0, 0.0) if position_ned_m is None else position_ned_m
        vals = (*pos, *velocity_ned_m_s, *acceleration_ned_m_s2)
        if not all(map(math.isfinite, vals)) or \
                max(map(abs, pos)) > MAX_SETPOINT_ABS_M or \
                max(map(abs, velocity_ned_m_s)) > MAX_SETPOINT_ABS_M_S or \
                max(map(abs, acceleration_ned_m_s2)) > MAX_SETPOINT_ABS_M_S2:
            self.stats.setpoints_refused += 1
            return False
        mask = 2048 if math.isfinite(yaw_rad) else 2048 | 1024
        if position_ned_m is None:
            mask |= TM_POSITION_IGNORED
        self.mav.set_position_target_local_ned_send(
            time_boot_ms & 0xFFFFFFFF, self.target_sysid, self.target_compid, mavlink.MAV_FRAME_LOCAL_NED,
            mask, *pos, *velocity_ned_m_s, *acceleration_ned_m_s2,
            yaw_rad if math.isfinite(yaw_rad) else 0.0, 0.0)
        self.stats.setpoints_sent += 1
        self._flush()
        return True

    def send_gimbal_pitchyaw(self, pitch_rad: float, yaw_rad: float, pitch_rate_rad_s: float = math.nan,
                             yaw_rate_rad_s: float = math.nan) -> None:
        """GIMBAL_MANAGER_SET_PITCHYAW (earth-frame yaw, rad, NaN = ignore) to the autopilot's manager."""
        self.mav.send(gimbal.gimbal_manager_set_pitchyaw(pitch_rad, yaw_rad, pitch_rate_rad_s, yaw_rate_rad_s,
                                                         target=(self.target_sysid, self.target_compid)))
        self._flush()

    def send_landing_target(self, time_usec: int, target_position_ned_m: Vec3, *, angle_x_rad: float = 0.0,
                            angle_y_rad: float = 0.0, distance_m: float = 0.0) -> bool:
        """LANDING_TARGET (PX4: LOCAL_NED absolute position, position_valid=1); False if not finite."""
        try:
            msg = gimbal.landing_target(time_usec, target_position_ned_m, angle_x_rad=angle_x_rad,
                                        angle_y_rad=angle_y_rad, distance_m=distance_m)
        except gimbal.GimbalMessageError:
            return False
        self.mav.send(msg)
        self._flush()
        return True

    def take_platform_fixes(self) -> list[PlatformFix]:
        out = list(self.platform_fixes)
        self.platform_fixes.clear()
        return out

    def last_ack(self, command: int) -> int | None:
        for _, c, r in reversed(self.acks):
            if c == command:
                return r
        return None


class _Sink:
    """File-like object pymavlink writes encoded packets to."""

    def __init__(self) -> None:
        self._pkts: list[bytes] = []

    def write(self, data: bytes) -> None:
        self._pkts.append(bytes(data))

    def take(self) -> list[bytes]:
        out, self._pkts = self._pkts, []
        return out


def _bounded(values: tuple[float, ...], limit: float) -> bool:
    """All finite and within ±limit."""
    isfinite = math.isfinite
    for v in values:          # a plain loop: several calls per received message
        if not (isfinite(v) and abs(v) <= limit):
            return False
    return True


_SNAPSHOT_SLOTS = [(f.name, getattr(VehicleSnapshot, f.name)) for f in fields(VehicleSnapshot)]
_SNAPSHOT_NAMES = frozenset(n for n, _ in _SNAPSHOT_SLOTS)


def _replace(s: VehicleSnapshot, **kw: object) -> VehicleSnapshot:
    """``dataclasses.replace(s, **kw)`` for the snapshot, slot by slot (several times per 10 ms poll:
    ``replace`` goes through the frozen ``__init__`` and costs several times more)."""
    if not kw.keys() <= _SNAPSHOT_NAMES:
        raise TypeError(f"VehicleSnapshot has no field(s) {sorted(kw.keys() - _SNAPSHOT_NAMES)}")
    o = object.__new__(VehicleSnapshot)
    for name, slot in _SNAPSHOT_SLOTS:
        slot.__set__(o, kw[name] if name in kw else slot.__get__(s))
    return o
