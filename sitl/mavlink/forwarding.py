"""MAVLink forwarding between the autopilot's links, as PX4's mavlink module does it (``-f`` / MAV_x_FORWARD).

PX4 (``mavlink_main.cpp`` ``Mavlink::forward_message``, called from ``Mavlink::handle_message`` for every
message a link with forwarding on receives):

* nothing is forwarded from or to a link whose forwarding is off;
* SETUP_SIGNING is never forwarded;
* a message addressed to the autopilot itself (target system *and* component ours) stays here;
* HEARTBEATs of other components are forwarded unless MAV_HB_FORW_EN is 0;
* every other link with forwarding on passes the message on if the target was seen on it: for a
  broadcast (target system 0, or a message without target fields) if anything was seen there, else
  that system (target component 0) or that exact component (``MavlinkReceiver::component_was_seen``;
  a link remembers its first 16 senders, ``MAX_REMOTE_COMPONENTS``);
* the frame goes out as received (``resend_message``): the sender's system and component id, its sequence
  number, CRC and signature; the autopilot never re-packs it.

The links are the SITL's PX4 instances in PX4 SITL's start order (``px4-rc.mavlink``): instance 0 the GCS
link (UDP 18570), instance 1 the API/offboard link (UDP 14580), hence MAV_0_FORWARD and MAV_1_FORWARD.
The platform radio is not one of them: it is the ground vehicle's own radio (system 200) talking to the
companion on the API port from its own socket, and none of its traffic passes through the autopilot, so
there is nothing of it to forward (as with PX4, whose forwarding only links its own MAVLink instances).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

from sitl.autopilot.params import ParamStore
from sitl.mavlink.codec import MAVLinkMessage, mavlink

M = mavlink
MAX_REMOTE_COMPONENTS = 16           # PX4 MavlinkReceiver: a link's table of senders seen
FORWARD_PARAMS = {"gcs": "MAV_0_FORWARD", "onboard": "MAV_1_FORWARD"}
HEARTBEAT_PARAM = "MAV_HB_FORW_EN"
_NEVER_FORWARDED = frozenset({M.MAVLINK_MSG_ID_SETUP_SIGNING})


class SeenComponents:
    """The (system, component) ids one link has received from: its first MAX_REMOTE_COMPONENTS only."""

    def __init__(self, capacity: int = MAX_REMOTE_COMPONENTS) -> None:
        self.capacity = capacity
        self._seen: set[tuple[int, int]] = set()
        self._systems: set[int] = set()
        self.full_refused = 0              # senders not recorded: the table was full

    def add(self, sysid: int, compid: int) -> None:
        key = (sysid, compid)
        if key in self._seen:
            return
        if len(self._seen) >= self.capacity:
            self.full_refused += 1
            return
        self._seen.add(key)
        self._systems.add(sysid)

    def was_seen(self, target_system: int, target_component: int) -> bool:
        """PX4's ``component_was_seen``: system 0 = anyone seen; component 0 = any of that system."""
        if target_system == 0:
            return bool(self._seen)
        if target_component == 0:
            return target_system in self._systems
        return (target_system, target_component) in self._seen

    def __len__(self) -> int:
        return len(self._seen)


def target_of(msg: MAVLinkMessage) -> tuple[int, int]:
    """(target system, target component) of a message; 0 for a field the message does not have."""
    return int(getattr(msg, "target_system", 0) or 0), int(getattr(msg, "target_component", 0) or 0)


class ForwardingLink(Protocol):
    """What forwarding needs of a link (``Px4Endpoint``)."""

    link: str
    sysid: int
    compid: int
    seen: SeenComponents

    def pass_message(self, frame: bytes) -> None:
        """Send another sender's frame unchanged."""
        ...


class LinkForwarding:
    """Forwards between ``links`` as PX4 does; the switches are the parameters, read when they change."""

    def __init__(self, params: ParamStore, links: Sequence[ForwardingLink]) -> None:
        self.links = list(links)
        self.params = params
        self.forwarded = 0                 # messages passed on (one per receiving link)
        self.kept = 0                      # addressed to the autopilot itself, or never forwarded
        self._on: dict[str, bool] = {}
        self._heartbeats = True
        self._read()
        for name in (*FORWARD_PARAMS.values(), HEARTBEAT_PARAM):
            params.on_change(lambda _n, _v: self._read(), name)

    def _read(self) -> None:
        # PX4 reads MAV_x_FORWARD at `mavlink start` (reboot_required); `sitl run` has no reboot, so a
        # PARAM_SET takes effect at once
        p = self.params
        self._on = {link: bool(p.get_int(name)) for link, name in FORWARD_PARAMS.items()}
        self._heartbeats = bool(p.get_int(HEARTBEAT_PARAM))

    def forwarding_on(self, link: str) -> bool:
        return self._on.get(link, False)

    def hook(self) -> Callable[[ForwardingLink, MAVLinkMessage], None] | None:
        """The per-message callback for the endpoints, None when there is nothing to forward to."""
        return self.forward if len(self.links) > 1 else None

    def forward(self, source: ForwardingLink, msg: MAVLinkMessage) -> None:
        """``msg`` arrived on ``source`` (and was recorded in its ``seen``): pass it to the other links."""
        on = self._on
        if not on.get(source.link, False):
            return
        msg_id = msg.get_msgId()
        if msg_id in _NEVER_FORWARDED:
            self.kept += 1
            return
        ts, tc = target_of(msg)
        if ts == source.sysid and tc == source.compid:
            self.kept += 1
            return
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT and not self._heartbeats:
            return
        frame = bytes(msg.get_msgbuf())
        for link in self.links:
            if link is not source and on.get(link.link, False) and link.seen.was_seen(ts, tc):
                link.pass_message(frame)
                self.forwarded += 1


__all__ = ["FORWARD_PARAMS", "HEARTBEAT_PARAM", "MAX_REMOTE_COMPONENTS", "LinkForwarding", "SeenComponents",
           "target_of"]
