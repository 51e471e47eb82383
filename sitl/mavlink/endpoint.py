"""PX4-style MAVLink endpoint of the SITL autopilot (one per link: "onboard" API link or "gcs" link).

``Px4Endpoint.poll(now_s, tel)`` parses every pending datagram (malformed/unknown input is counted and
ignored), dispatches each message to its handler, then sends the telemetry that is due. The endpoint
only wires the parts: commands and offboard setpoints (``commands``), the parameter protocol
(``param_protocol``), the protocols answered like PX4 without implementing them (``protocol_stubs``),
the stream schedule (``streams``) and the message builders (``telemetry``, pure); what it receives is then
offered to ``forward`` (PX4's forwarding to the other links, ``forwarding``). Every timestamp comes
from ``now_s`` (sim time) relative to ``boot_time_s``; the wall clock is never read. Behaviour follows
/work/shared/reference/mavlink-px4-conventions.md.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from sitl.autopilot.commander import ArmingChange, Commander, ModeChange
from sitl.autopilot.params import ParamStore
from sitl.mavlink import telemetry as tm
from sitl.mavlink.codec import MavCodec, MAVLinkMessage, SigningConfig, mavlink
from sitl.mavlink.commands import CommandHandler
from sitl.mavlink.context import EndpointStats
from sitl.mavlink.forwarding import SeenComponents
from sitl.mavlink.param_protocol import ParamProtocol
from sitl.mavlink.protocol_stubs import ProtocolStubs
from sitl.mavlink.streams import DEFAULT_RATES_HZ, MSG_HEARTBEAT, STREAM_IDS, StreamSchedule
from sitl.mavlink.telemetry import LinkTime, VehicleTelemetry
from sitl.mavlink.transport import Transport

log = logging.getLogger(__name__)

M = mavlink


class EndpointConfigError(ValueError):
    pass


class Px4Endpoint:
    """One MAVLink link of the SITL autopilot. Not thread-safe; drive it from one loop."""

    def __init__(
        self,
        transport: Transport,
        commander: Commander,
        params: ParamStore,
        *,
        sysid: int = 1,
        compid: int = 1,
        link: str = "onboard",
        boot_time_s: float = 0.0,
        signing: SigningConfig | None = None,
    ) -> None:
        """signing: MAVLink 2 signing of this link (PX4 with a key on its SD card); None: off."""
        if link not in DEFAULT_RATES_HZ:
            raise EndpointConfigError(f"link must be one of {sorted(DEFAULT_RATES_HZ)}, got {link!r}")
        self.transport = transport
        self.commander = commander
        self.params = params
        self.sysid, self.compid, self.link = int(sysid), int(compid), link
        self.boot_time_s = float(boot_time_s)
        self.codec = MavCodec(self.sysid, self.compid, signing=signing)
        self.stats = EndpointStats()
        self.streams = StreamSchedule(link)
        self._signing_warned = False
        self._now_s = 0.0
        self._time = LinkTime(self._now_s, self.boot_time_s)
        self._tel: VehicleTelemetry | None = None
        self._pending_text: list[tuple[int, str]] = []
        self._text_id = 0
        c = commander
        self._builders: dict[int, Callable[[VehicleTelemetry], MAVLinkMessage | None]] = {
            STREAM_IDS["SYS_STATUS"]: lambda tel: tm.sys_status_message(
                tel, tel.sensors_healthy and c.can_arm(self._now_s)[0]),
            STREAM_IDS["EXTENDED_SYS_STATE"]: lambda tel: tm.extended_sys_state_message(c.landed_state),
            STREAM_IDS["ATTITUDE"]: lambda tel: tm.attitude_message(tel, self._time),
            STREAM_IDS["ATTITUDE_QUATERNION"]: lambda tel: tm.attitude_quaternion_message(tel, self._time),
            STREAM_IDS["LOCAL_POSITION_NED"]: lambda tel: tm.local_position_message(tel, self._time),
            STREAM_IDS["GLOBAL_POSITION_INT"]: lambda tel: tm.global_position_message(tel, self._time),
            STREAM_IDS["HOME_POSITION"]: lambda tel: tm.home_position_message(tel, self._time),
            STREAM_IDS["GPS_RAW_INT"]: lambda tel: tm.gps_raw_message(tel, self._time),
            STREAM_IDS["HIGHRES_IMU"]: lambda tel: tm.highres_imu_message(tel, self._time),
            STREAM_IDS["DISTANCE_SENSOR"]: lambda tel: tm.distance_sensor_message(tel, self._time),
            STREAM_IDS["BATTERY_STATUS"]: tm.battery_status_message,
            STREAM_IDS["POSITION_TARGET_LOCAL_NED"]: lambda tel: tm.position_target_message(
                tel, c.current_setpoint, self._time),
            STREAM_IDS["TIMESYNC"]: lambda tel: tm.timesync_request_message(self._time),
            STREAM_IDS["VFR_HUD"]: tm.vfr_hud_message,
        }
        self.commands = CommandHandler(self, commander, self.streams)
        self.param_protocol = ParamProtocol(self, params)
        self._handlers: dict[str, Callable[[MAVLinkMessage], None]] = {
            **ProtocolStubs(self).handlers(),
            **self.commands.handlers(),
            **self.param_protocol.handlers(),
        }
        # other components behind this link (the gimbal) register here: message type -> handler
        self.extra_handlers: dict[str, Callable[[MAVLinkMessage], None]] = {}
        # who has sent on this link, and the forwarding to the other links (``sitl.mavlink.forwarding``)
        self.seen = SeenComponents()
        self.forward: Callable[[Px4Endpoint, MAVLinkMessage], None] | None = None
        commander.add_mode_listener(self._on_mode_change)
        commander.add_arming_listener(self._on_arming_change)

    # -- public -------------------------------------------------------------------------------
    def poll(self, now_s: float, tel: VehicleTelemetry) -> None:
        """Parse and dispatch all pending input, then send the telemetry that is due at ``now_s``."""
        if now_s < self._now_s - 1.0:  # time jumped backwards (new run): restart schedules
            self.streams.restart_timing()
        self._now_s, self._tel = float(now_s), tel
        self._time = LinkTime(self._now_s, self.boot_time_s)
        for datagram in self.transport.recv():
            self.stats.rx_datagrams += 1
            for msg in self.codec.decode(datagram):
                self._dispatch(msg)
        c = self.codec.stats
        self.stats.rx_ok, self.stats.rx_malformed, self.stats.rx_unknown = c.ok, c.malformed, c.unknown
        self.stats.rx_unsigned_rejected, self.stats.rx_bad_signature = c.unsigned_rejected, c.bad_signature
        self.stats.rx_replay_rejected = c.replay_rejected
        if c.signing_rejected and not self._signing_warned:   # once: a flood must not flood the link
            self._signing_warned = True
            self.send_statustext(f"Signing: rejected {c.unsigned_rejected} unsigned, {c.bad_signature} "
                                 f"bad, {c.replay_rejected} replayed", M.MAV_SEVERITY_WARNING)
        self._flush_text()
        self._send_due(now_s, tel)

    def message_interval_s(self, msg_id: int) -> float | None:
        """Current stream interval (None = off)."""
        return self.streams.interval_s(msg_id)

    def set_message_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics (``StreamSchedule.set_interval``)."""
        return self.streams.set_interval(msg_id, interval_us)

    def send_statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        """Queued; sent (in chunks when long) at the next poll."""
        self._pending_text.append((severity, text))

    def discard_input(self) -> int:
        """Drop everything pending on the transport unread (a link that is down hears nothing)."""
        return len(self.transport.recv())

    def restart_link(self, now_s: float) -> None:
        """Fault injection: this link's MAVLink side comes back as after a reboot: boot clock from
        ``now_s`` (time_boot_ms restarts at 0), sequence numbers from 0, stream rates back to the defaults
        (SET_MESSAGE_INTERVAL requests forgotten), nothing queued. The commander behind it keeps flying."""
        self.discard_input()
        self.boot_time_s = float(now_s)
        self.codec.mav.seq = 0
        self.streams.reset()
        self._pending_text.clear()
        self.seen = SeenComponents()

    def close(self) -> None:
        self.transport.close()

    # -- the link the handlers answer through (``LinkContext``) -----------------------------------
    @property
    def now_s(self) -> float:
        return self._now_s

    @property
    def link_time(self) -> LinkTime:
        return self._time

    @property
    def telemetry(self) -> VehicleTelemetry | None:
        return self._tel

    def send(self, msg: MAVLinkMessage) -> None:
        self.transport.send(self.codec.encode(msg))
        self.stats.tx_messages += 1

    def pass_message(self, frame: bytes) -> None:
        """Another link's message, forwarded as received (its sender's header, sequence and signature)."""
        self.transport.send(frame)
        self.stats.tx_forwarded += 1

    def for_us(
        self, target_system: int, target_component: int, allow_broadcast_system: bool = False
    ) -> bool:
        if target_system == self.sysid or (allow_broadcast_system and target_system == 0):
            if target_component in (self.compid, 0) or allow_broadcast_system:
                return True
        self.stats.rx_not_for_us += 1
        return False

    def send_message_now(self, msg_id: int) -> bool:
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.send(tm.autopilot_version_message(self.sysid))
            return True
        if msg_id == MSG_HEARTBEAT:
            self.send(self._heartbeat())
            return True
        return msg_id in self._builders and self._tel is not None and self._emit(msg_id, self._tel)

    # -- sending ----------------------------------------------------------------------------
    def _heartbeat(self) -> MAVLinkMessage:
        c = self.commander
        return tm.heartbeat_message(c.mode, c.armed, c.system_status)

    def _flush_text(self) -> None:
        pending, self._pending_text = self._pending_text, []
        for severity, text in pending:
            msgs, self._text_id = tm.statustext_messages(severity, text, self._text_id)
            for msg in msgs:
                self.send(msg)

    def _send_due(self, now_s: float, tel: VehicleTelemetry) -> None:
        if self.streams.heartbeat_due(now_s):
            self.send(self._heartbeat())
        for msg_id in self.streams.due(now_s):
            self._emit(msg_id, tel)

    def _emit(self, msg_id: int, tel: VehicleTelemetry) -> bool:
        builder = self._builders.get(msg_id)
        if builder is None:
            return False
        try:
            msg = builder(tel)
        except Exception:  # noqa: BLE001 - a telemetry bug must not kill the link
            self.stats.handler_errors += 1
            log.exception("building message %d failed", msg_id)
            return False
        if msg is None:
            return False
        self.send(msg)
        return True

    # -- dispatch ---------------------------------------------------------------------------------
    def _dispatch(self, msg: MAVLinkMessage) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src == self.sysid and comp == self.compid:
            self.stats.rx_own_echo += 1
            return
        self.seen.add(src, comp)
        handler = self._handlers.get(msg.get_type()) or self.extra_handlers.get(msg.get_type())
        if handler is None:
            self.stats.rx_unhandled += 1
        else:
            try:
                handler(msg)
            except Exception:  # noqa: BLE001 - malformed input must never be fatal
                self.stats.handler_errors += 1
                log.exception("handling %s failed", msg.get_type())
        if self.forward is not None:      # as PX4: handled here first, then passed to the other links
            self.forward(self, msg)

    def _on_mode_change(self, ch: ModeChange) -> None:
        sev = M.MAV_SEVERITY_CRITICAL if ch.failsafe else M.MAV_SEVERITY_INFO
        self.send_statustext(f"{ch.mode.px4_name}: {ch.reason}", sev)

    def _on_arming_change(self, ch: ArmingChange) -> None:
        self.send_statustext(f"{'Armed' if ch.armed else 'Disarmed'}: {ch.reason}", M.MAV_SEVERITY_INFO)


__all__ = ["EndpointConfigError", "Px4Endpoint"]
