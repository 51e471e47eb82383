"""Commands in, commander actions and COMMAND_ACK out: COMMAND_LONG/INT, SET_MODE, offboard setpoints.

Every command addressed to us gets exactly one COMMAND_ACK; a refusal with a reason (DENIED,
TEMPORARILY_REJECTED, FAILED) also goes out as a STATUSTEXT warning, as PX4's commander reports it.
``parse_position_target`` is the pure check of a SET_POSITION_TARGET_LOCAL_NED: NaN or type_mask-ignored
components are "not set" (NaN); absurd values and force setpoints are refused with a reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from companion.common.frames import DEFAULT_HOME_ALT_M, wrap_pi
from sitl.autopilot.commander import Commander, FlightMode, MavResult
from sitl.mavlink.codec import MAVLinkMessage, mavlink
from sitl.mavlink.context import LinkContext
from sitl.mavlink.fields import TM_FORCE_SET, TM_YAW, finite
from sitl.mavlink.streams import MSG_HEARTBEAT, StreamSchedule
from sitl.mavlink.telemetry import autopilot_version_message
from sitl.types import TrajectorySetpoint

M = mavlink
FORCE_MAGIC = 21196            # COMPONENT_ARM_DISARM param2: arm/disarm regardless of the checks
# REQUEST_MESSAGE ids QGC asks for on connecting, answered UNSUPPORTED: PROTOCOL_VERSION,
# COMPONENT_INFORMATION, COMPONENT_METADATA, AVAILABLE_MODES (not in pymavlink's common dialect)
UNSUPPORTED_REQUESTS = frozenset({300, 395, 397, 435})
BROADCAST_COMMANDS = frozenset({M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION})

MAX_POSITION_M = 10_000.0
MAX_VELOCITY_M_S = 100.0
MAX_ACCELERATION_M_S2 = 100.0
MAX_YAW_RAD = 100.0            # beyond any sensible unwrapped yaw: garbage, not a direction


def takeoff_altitude_m(p7: float, home_alt_m: float) -> float:
    """NAV_TAKEOFF param7: PX4 reads it as AMSL; a value below home altitude is taken as relative."""
    if not finite(p7):      # NaN: "use the default"; ±inf is no altitude (the commander denies it)
        return math.nan if isinstance(p7, float | int) and math.isnan(p7) else math.inf
    return p7 - home_alt_m if p7 > home_alt_m else p7


def parse_position_target(m: MAVLinkMessage) -> TrajectorySetpoint | str:
    """The setpoint a SET_POSITION_TARGET_LOCAL_NED asks for, or why it is refused."""
    if int(m.coordinate_frame) != M.MAV_FRAME_LOCAL_NED:
        return "frame"
    mask = int(m.type_mask)
    raw = [m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz]
    vals = []
    for i, v in enumerate(raw):
        vals.append(float(v) if not (mask & (1 << i)) and finite(v) else math.nan)
    pos, vel, acc = vals[0:3], vals[3:6], vals[6:9]
    if (mask & TM_FORCE_SET) and any(math.isfinite(a) for a in acc):
        return "force_set"
    if any(math.isfinite(x) and abs(x) > MAX_POSITION_M for x in pos):
        return "absurd_position"
    if any(math.isfinite(x) and abs(x) > MAX_VELOCITY_M_S for x in vel):
        return "absurd_velocity"
    if any(math.isfinite(x) and abs(x) > MAX_ACCELERATION_M_S2 for x in acc):
        return "absurd_acceleration"
    yaw = math.nan
    if not (mask & TM_YAW) and finite(m.yaw):
        if abs(m.yaw) > MAX_YAW_RAD:
            return "absurd_yaw"
        yaw = wrap_pi(float(m.yaw))
    return TrajectorySetpoint(tuple(pos), tuple(vel), tuple(acc), yaw)  # type: ignore[arg-type]


class CommandHandler:
    """COMMAND_LONG, COMMAND_INT, SET_MODE and SET_POSITION_TARGET_LOCAL_NED for one link."""

    def __init__(self, link: LinkContext, commander: Commander, streams: StreamSchedule) -> None:
        self.link = link
        self.commander = commander
        self.streams = streams

    def handlers(self) -> dict[str, Callable[[MAVLinkMessage], None]]:
        return {
            "COMMAND_LONG": self.on_command_long,
            "COMMAND_INT": self.on_command_int,
            "SET_MODE": self.on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self.on_set_position_target,
        }

    def on_command_long(self, m: MAVLinkMessage) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        self._command(m, int(m.command), p)

    def on_command_int(self, m: MAVLinkMessage) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z]
        self._command(m, int(m.command), p)

    def on_set_mode(self, m: MAVLinkMessage) -> None:
        link = self.link
        if int(m.target_system) != link.sysid:
            link.stats.rx_not_for_us += 1
            return
        link.stats.commands += 1
        cm = int(m.custom_mode)
        result, reason = self._do_set_mode(
            float(m.base_mode), float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF)
        )
        self._ack(m, M.MAV_CMD_DO_SET_MODE, result, reason)

    def on_set_position_target(self, m: MAVLinkMessage) -> None:
        link = self.link
        if int(m.target_system) not in (link.sysid, 0) or int(m.target_component) not in (link.compid, 0):
            link.stats.rx_not_for_us += 1
            return
        sp = parse_position_target(m)
        if isinstance(sp, str):
            link.stats.setpoints_rejected += 1
            link.stats.reject_reasons[sp] = link.stats.reject_reasons.get(sp, 0) + 1
            return
        if self.commander.offboard_setpoint(link.now_s, sp):
            link.stats.setpoints_accepted += 1
        else:
            link.stats.setpoints_empty += 1

    # -- internals ----------------------------------------------------------------------------------
    def _ack(self, m: MAVLinkMessage, command: int, result: int, reason: str = "") -> None:
        self.link.send(
            M.MAVLink_command_ack_message(command, int(result), 0, 0, m.get_srcSystem(), m.get_srcComponent())
        )
        if result in (MavResult.DENIED, MavResult.TEMPORARILY_REJECTED, MavResult.FAILED) and reason:
            self.link.send_statustext(reason, M.MAV_SEVERITY_WARNING)

    def _command(self, m: MAVLinkMessage, cmd: int, p: list[float]) -> None:
        link = self.link
        if not link.for_us(int(m.target_system), int(m.target_component), cmd in BROADCAST_COMMANDS):
            return
        link.stats.commands += 1
        now, c = link.now_s, self.commander
        result: int
        reason = ""
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = finite(p[1]) and int(round(p[1])) == FORCE_MAGIC
            if not finite(p[0]) or int(round(p[0])) not in (0, 1):
                result, reason = MavResult.DENIED, "arm/disarm: param1 must be 0 or 1"
            elif int(round(p[0])) == 1:
                result, reason = c.arm(now, force)
            else:
                result, reason = c.disarm(now, force)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            result, reason = self._do_set_mode(p[0], p[1], p[2])
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            tel = link.telemetry
            home_alt_m = tel.home_alt_m if tel is not None else DEFAULT_HOME_ALT_M
            result, reason = c.takeoff(now, takeoff_altitude_m(p[6], home_alt_m))
        elif cmd == M.MAV_CMD_NAV_LAND:
            result, reason = c.land(now)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result, reason = c.set_mode(now, FlightMode.AUTO_RTL)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = finite(p[0]) and self.streams.set_interval(int(p[0]), p[1])
            result = MavResult.ACCEPTED if ok else MavResult.FAILED
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._get_message_interval(p[0])
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(p[0])
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            link.send(autopilot_version_message(link.sysid))
            result = MavResult.ACCEPTED
        else:
            link.stats.commands_unsupported += 1
            result = MavResult.UNSUPPORTED
        self._ack(m, cmd, result, reason)

    def _do_set_mode(self, base: float, main: float, sub: float) -> tuple[MavResult, str]:
        if not finite(base) or not (int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return MavResult.UNSUPPORTED, "set mode: only custom (PX4) modes are supported"
        main_i = int(main) if finite(main) else 0
        sub_i = int(sub) if finite(sub) else 0
        mode = FlightMode.from_main_sub(main_i, sub_i)
        if mode is None:
            return MavResult.UNSUPPORTED, f"set mode: mode {main_i}/{sub_i} not supported"
        return self.commander.set_mode(self.link.now_s, mode)

    def _get_message_interval(self, p1: float) -> MavResult:
        if not finite(p1):
            return MavResult.FAILED
        msg_id = int(p1)
        if msg_id != MSG_HEARTBEAT and not self.streams.knows(msg_id):
            return MavResult.FAILED
        iv = self.streams.interval_s(msg_id)
        self.link.send(M.MAVLink_message_interval_message(msg_id, -1 if iv is None else int(round(iv * 1e6))))
        return MavResult.ACCEPTED

    def _request_message(self, p1: float) -> MavResult:
        if not finite(p1):
            return MavResult.DENIED
        msg_id = int(p1)
        if msg_id in UNSUPPORTED_REQUESTS:
            return MavResult.UNSUPPORTED
        return MavResult.ACCEPTED if self.link.send_message_now(msg_id) else MavResult.DENIED
