"""PX4's MAVLink forwarding in the SITL (MAV_0_FORWARD / MAV_1_FORWARD / MAV_HB_FORW_EN), over real UDP.

The SITL node runs in this process on its real UDP transports (``make_udp_node`` on free loopback ports);
a fake companion (pymavlink, 1/191) sits on the API link's remote port and a fake ground station
(pymavlink, 255/190) on the GCS link's, each with its own socket, as QGroundControl and the companion would.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Iterator

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl.autopilot.params import ParamStore, int_to_wire  # noqa: E402
from sitl.harness.processes import free_udp_port  # noqa: E402
from sitl.mavlink.forwarding import MAX_REMOTE_COMPONENTS, LinkForwarding, SeenComponents, target_of  # noqa: E402
from sitl.node import SitlNode  # noqa: E402
from sitl.runtime import UdpPorts, make_udp_node  # noqa: E402
from sitl.scenario import load_scenario  # noqa: E402
from sitl.simulation import Simulation  # noqa: E402

M = mavlink


def onboard_heartbeat(custom_mode: int = 0) -> M.MAVLink_message:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, custom_mode,
                                       M.MAV_STATE_ACTIVE, 3)


class Peer:
    """A MAVLink peer on its own UDP socket: ``bind_port`` (where the SITL sends) -> the SITL's port."""

    def __init__(self, bind_port: int, sitl_port: int, sysid: int, compid: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", bind_port))
        self.sock.setblocking(False)
        self.sitl = ("127.0.0.1", sitl_port)
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = M.MAVLink(None)
        self.rx.robust_parsing = True
        self.inbox: list[M.MAVLink_message] = []

    def send(self, msg: M.MAVLink_message) -> bytes:
        frame = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(frame, self.sitl)
        return frame

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            self.inbox.extend(m for m in self.rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")

    def from_(self, sysid: int, compid: int, mtype: str) -> list[M.MAVLink_message]:
        return [m for m in self.inbox if m.get_type() == mtype and m.get_srcSystem() == sysid
                and m.get_srcComponent() == compid]

    def close(self) -> None:
        self.sock.close()


class Rig:
    def __init__(self) -> None:
        ports = UdpPorts(api_bind_port=free_udp_port(), api_port=free_udp_port(),
                         gcs_bind_port=free_udp_port(), gcs_port=free_udp_port())
        self.node: SitlNode = make_udp_node(Simulation(load_scenario("hover"), seed=0), ports)
        self.companion = Peer(ports.api_port, ports.api_bind_port, 1, 191)
        self.gcs = Peer(ports.gcs_port, ports.gcs_bind_port, 255, 190)

    def pump(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Service the SITL's links and drain both peers for up to ``seconds`` (or until ``until()``)."""
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.node.poll()
            self.companion.drain()
            self.gcs.drain()
            if until is not None and until():
                return True
            time.sleep(0.002)
        return until is None

    def hello(self) -> None:
        """Both peers introduce themselves with a HEARTBEAT, as QGC and the companion do at 1 Hz."""
        self.gcs.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
        self.pump(0.1)
        self.companion.send(onboard_heartbeat())
        self.pump(0.3)

    def param_set(self, name: str, value: int) -> None:
        self.gcs.send(M.MAVLink_param_set_message(1, 1, name.encode(), int_to_wire(value),
                                                  M.MAV_PARAM_TYPE_INT32))
        assert self.pump(2.0, lambda: self.node.sim.param_store.get_int(name) == value), name

    def close(self) -> None:
        self.node.close()
        self.companion.close()
        self.gcs.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    try:
        yield r
    finally:
        r.close()


def companion_text(r: Rig, text: str) -> bytes:
    return r.companion.send(M.MAVLink_statustext_message(M.MAV_SEVERITY_NOTICE, text.encode(), 0, 0))


def gcs_has_text(r: Rig, text: str) -> Callable[[], bool]:
    return lambda: any(m.text == text for m in r.gcs.from_(1, 191, "STATUSTEXT"))


# ---------------------------------------------------------------------------------------------- over UDP
def test_the_gcs_gets_the_companions_heartbeat_and_statustext_as_sent(rig: Rig) -> None:
    rig.hello()
    hb = rig.companion.send(onboard_heartbeat(custom_mode=3))
    txt = companion_text(rig, "LANDING: platform in range")
    assert rig.pump(3.0, gcs_has_text(rig, "LANDING: platform in range"))
    hbs = rig.gcs.from_(1, 191, "HEARTBEAT")
    assert hbs and hbs[-1].type == M.MAV_TYPE_ONBOARD_CONTROLLER and hbs[-1].custom_mode == 3
    st = rig.gcs.from_(1, 191, "STATUSTEXT")[-1]
    # forwarded, not re-sent: the companion's own header (sysid, compid, sequence) and bytes
    assert bytes(hbs[-1].get_msgbuf()) == hb and bytes(st.get_msgbuf()) == txt
    assert st.get_seq() == rig.companion.mav.seq - 1
    # the autopilot's own traffic still reaches the GCS as its own
    assert rig.gcs.from_(1, 1, "HEARTBEAT")
    ep_gcs = next(e for e in rig.node.endpoints if e.link == "gcs")
    assert ep_gcs.stats.tx_forwarded >= 3      # the two heartbeats and the text


def test_what_is_addressed_to_the_autopilot_stays_there(rig: Rig) -> None:
    rig.hello()
    # a command to 1/1 is the autopilot's (it answers the companion); one to a system nobody has seen on the
    # API link goes nowhere; SETUP_SIGNING is never forwarded, whatever its target
    version = float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    rig.companion.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, version, 0, 0, 0, 0,
                                                      0, 0))
    rig.companion.send(M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 2552, 0, 0, -3, 0, 0, 0,
                                                                       0, 0, 0, 0, 0))
    rig.companion.send(M.MAVLink_setup_signing_message(255, 190, bytes(32), 0))
    rig.gcs.send(M.MAVLink_command_long_message(7, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
    companion_text(rig, "marker")
    assert rig.pump(3.0, gcs_has_text(rig, "marker"))
    rig.pump(0.2)
    assert rig.companion.from_(1, 1, "AUTOPILOT_VERSION")           # the autopilot did answer
    for t in ("COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED", "SETUP_SIGNING"):
        assert not rig.gcs.from_(1, 191, t), t
    assert not rig.companion.from_(255, 190, "COMMAND_LONG")
    assert rig.node.forwarding.kept >= 3


def test_a_ground_station_command_to_the_companion_reaches_it_and_the_ack_comes_back(rig: Rig) -> None:
    rig.hello()
    rig.gcs.send(M.MAVLink_command_long_message(1, 191, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
    assert rig.pump(3.0, lambda: bool(rig.companion.from_(255, 190, "COMMAND_LONG")))
    assert rig.companion.from_(255, 190, "COMMAND_LONG")[0].target_component == 191
    rig.companion.send(M.MAVLink_command_ack_message(M.MAV_CMD_NAV_LAND, 0, 0, 0, 255, 190))
    assert rig.pump(3.0, lambda: bool(rig.gcs.from_(1, 191, "COMMAND_ACK")))
    # the autopilot did not take the companion's command for itself
    assert not [a for a in rig.gcs.from_(1, 1, "COMMAND_ACK") if a.command == M.MAV_CMD_NAV_LAND]


@pytest.mark.parametrize("param", ["MAV_1_FORWARD", "MAV_0_FORWARD"])
def test_forwarding_off_on_either_link_and_the_gcs_hears_nothing_of_the_companion(rig: Rig, param: str) \
        -> None:
    rig.hello()
    rig.param_set(param, 0)
    n_hb = len(rig.gcs.from_(1, 191, "HEARTBEAT"))
    rig.companion.send(onboard_heartbeat())
    companion_text(rig, "not forwarded")
    rig.pump(1.0)
    assert not gcs_has_text(rig, "not forwarded")() and len(rig.gcs.from_(1, 191, "HEARTBEAT")) == n_hb
    assert rig.gcs.from_(1, 1, "PARAM_VALUE")                        # the link itself is up
    rig.param_set(param, 1)
    companion_text(rig, "forwarded again")
    assert rig.pump(3.0, gcs_has_text(rig, "forwarded again"))


def test_heartbeat_forwarding_has_its_own_switch(rig: Rig) -> None:
    rig.hello()
    rig.param_set("MAV_HB_FORW_EN", 0)
    n_hb = len(rig.gcs.from_(1, 191, "HEARTBEAT"))
    rig.companion.send(onboard_heartbeat())
    companion_text(rig, "text still")
    assert rig.pump(3.0, gcs_has_text(rig, "text still"))
    assert len(rig.gcs.from_(1, 191, "HEARTBEAT")) == n_hb


def test_a_gcs_that_never_spoke_is_sent_nothing_forwarded(rig: Rig) -> None:
    # PX4 passes a broadcast on only to a link where some component was seen (QGC heartbeats at 1 Hz)
    rig.companion.send(onboard_heartbeat())
    companion_text(rig, "unheard")
    rig.pump(1.0)
    assert rig.gcs.from_(1, 1, "HEARTBEAT") and not rig.gcs.from_(1, 191, "STATUSTEXT")


# ---------------------------------------------------------------------------------------------- the rules
def test_seen_components_follow_px4s_component_was_seen() -> None:
    s = SeenComponents()
    assert not s.was_seen(0, 0)
    s.add(1, 191)
    assert s.was_seen(0, 0) and s.was_seen(1, 0) and s.was_seen(1, 191)
    assert not s.was_seen(1, 1) and not s.was_seen(2, 0)
    for c in range(100, 100 + MAX_REMOTE_COMPONENTS):
        s.add(9, c)
    assert len(s) == MAX_REMOTE_COMPONENTS and s.full_refused == 1      # first come, the table is full
    assert not s.was_seen(9, 100 + MAX_REMOTE_COMPONENTS - 1)


def test_target_of_reads_only_real_target_fields() -> None:
    assert target_of(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)) == (0, 0)
    assert target_of(M.MAVLink_command_long_message(1, 191, 21, 0, 0, 0, 0, 0, 0, 0, 0)) == (1, 191)
    assert target_of(M.MAVLink_set_mode_message(1, 1, 0)) == (1, 0)            # target_system only


def test_the_parameters_have_px4s_names_and_the_sitl_defaults() -> None:
    p = ParamStore()
    assert (p.get_int("MAV_0_FORWARD"), p.get_int("MAV_1_FORWARD"), p.get_int("MAV_HB_FORW_EN")) == (1, 1, 1)
    with pytest.raises(ValueError):
        p.set("MAV_1_FORWARD", 2)
    fw = LinkForwarding(p, [])
    p.set("MAV_1_FORWARD", 0)
    assert fw.forwarding_on("gcs") and not fw.forwarding_on("onboard") and fw.hook() is None
