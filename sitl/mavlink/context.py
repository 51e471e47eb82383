"""What the endpoint's protocol handlers share: the link's counters and the link they answer through.

Handlers (``commands``, ``param_protocol``, ``protocol_stubs``) get a ``LinkContext`` (the endpoint)
instead of reaching into the endpoint's internals, so each can be driven alone by a fake link.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from sitl.mavlink.codec import MAVLinkMessage
from sitl.mavlink.telemetry import LinkTime, VehicleTelemetry


@dataclass(slots=True)
class EndpointStats:
    rx_datagrams: int = 0
    rx_ok: int = 0
    rx_malformed: int = 0
    rx_unknown: int = 0
    rx_unhandled: int = 0
    rx_not_for_us: int = 0
    rx_own_echo: int = 0
    rx_heartbeats: int = 0
    handler_errors: int = 0
    tx_messages: int = 0
    tx_forwarded: int = 0          # other links' messages passed on unchanged (MAV_x_FORWARD)
    commands: int = 0
    commands_unsupported: int = 0
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    setpoints_empty: int = 0
    params_sent: int = 0
    params_rejected: int = 0
    ftp_naks: int = 0
    timesync_replies: int = 0
    pings: int = 0
    # MAVLink signing (only with a key): refused input, never dispatched
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    rx_replay_rejected: int = 0
    reject_reasons: dict[str, int] = field(default_factory=dict)


class LinkContext(Protocol):
    """The link a handler answers through (``Px4Endpoint``); valid while it dispatches a message."""

    sysid: int
    compid: int
    stats: EndpointStats

    @property
    def now_s(self) -> float:
        """Sim time of the current poll."""
        ...

    @property
    def link_time(self) -> LinkTime:
        ...

    @property
    def telemetry(self) -> VehicleTelemetry | None:
        """The vehicle state of the current poll (None before the first)."""
        ...

    def send(self, msg: MAVLinkMessage) -> None:
        ...

    def send_statustext(self, text: str, severity: int = ...) -> None:
        ...

    def for_us(self, target_system: int, target_component: int,
               allow_broadcast_system: bool = False) -> bool:
        """Addressed to this autopilot (counted as ``rx_not_for_us`` when not)."""
        ...

    def send_message_now(self, msg_id: int) -> bool:
        """Send message ``msg_id`` once, now (MAV_CMD_REQUEST_MESSAGE); False: cannot be built."""
        ...
