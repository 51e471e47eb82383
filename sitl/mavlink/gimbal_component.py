"""The gimbal as a MAVLink component (sysid of the vehicle, compid 154) behind the autopilot's link.

It shares the endpoint's transport: heartbeats (MAV_TYPE_GIMBAL) at 1 Hz, GIMBAL_DEVICE_ATTITUDE_STATUS
at ``status_rate_hz`` (the companion pairs each camera frame with the gimbal attitude at its exposure,
so this runs faster than PX4's 5 Hz default), and commands in through the endpoint's extra handlers.
"""

from __future__ import annotations

import logging

from sitl.gimbal import GimbalDevice, GimbalError, GimbalState
from sitl.mavlink.codec import MavCodec, MAVLinkMessage
from sitl.mavlink.codec import mavlink as M
from sitl.mavlink.endpoint import Px4Endpoint
from sitl.mavlink.gimbal_messages import (
    attitude_status_message,
    command_from_message,
    device_information_message,
    manager_information_message,
)

log = logging.getLogger(__name__)
GIMBAL_COMPID = 154
ACCEPTED_DEVICE_IDS = (0, 1, GIMBAL_COMPID)


class GimbalComponent:
    def __init__(self, endpoint: Px4Endpoint, device: GimbalDevice, *, status_rate_hz: float = 50.0) -> None:
        self.endpoint = endpoint
        self.device = device
        self.codec = MavCodec(endpoint.sysid, GIMBAL_COMPID)
        self.status_period_s = 1.0 / status_rate_hz
        self._next_status_s = 0.0
        self._next_hb_s = 0.0
        self._info_sent = False
        self.commands = 0
        self.rejected = 0
        for t in ("GIMBAL_MANAGER_SET_PITCHYAW", "GIMBAL_DEVICE_SET_ATTITUDE"):
            endpoint.extra_handlers[t] = self._on_command

    def _send(self, msg: MAVLinkMessage) -> None:
        self.endpoint.transport.send(self.codec.encode(msg))

    def _on_command(self, msg: MAVLinkMessage) -> None:
        dev_id = int(getattr(msg, "gimbal_device_id", 0))
        if dev_id not in ACCEPTED_DEVICE_IDS:
            self.rejected += 1
            return
        try:
            self.device.command(command_from_message(msg))
            self.commands += 1
        except (GimbalError, ValueError, TypeError):
            self.rejected += 1

    def poll(self, now_s: float, state: GimbalState | None, vehicle_q: tuple[float, float, float, float],
             vehicle_omega: tuple[float, float, float]) -> None:
        if now_s >= self._next_hb_s:
            self._next_hb_s = now_s + 1.0
            self._send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GIMBAL, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                   M.MAV_STATE_ACTIVE, 3))
            if not self._info_sent:
                self._info_sent = True
                p = self.device.params
                self._send(manager_information_message(p, now_s))
                self._send(device_information_message(p, now_s))
        if state is not None and now_s >= self._next_status_s:
            self._next_status_s = now_s + self.status_period_s
            self._send(attitude_status_message(state, vehicle_q, vehicle_omega))
