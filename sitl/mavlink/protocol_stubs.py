"""The protocols this SITL does not implement, answered as PX4 answers them so clients move on at once.

Mission: an empty mission (MISSION_COUNT 0), clearing succeeds, uploads are refused. MAVLink FTP: every
request gets a NAK "file does not exist" (QGC then falls back to PARAM_REQUEST_LIST). TIMESYNC requests
are answered with our boot time (replies to our own requests are ignored: we never steer our clock);
PING requests are echoed. HEARTBEATs from others are counted, SYSTEM_TIME ignored.
"""

from __future__ import annotations

from collections.abc import Callable

from sitl.mavlink.codec import MAVLinkMessage, mavlink
from sitl.mavlink.context import LinkContext

M = mavlink
FTP_PAYLOAD_LEN = 251
FTP_OPCODE_NAK = 129
FTP_ERR_FILE_NOT_FOUND = 10
FTP_HEADER_LEN = 12


class ProtocolStubs:
    def __init__(self, link: LinkContext) -> None:
        self.link = link

    def handlers(self) -> dict[str, Callable[[MAVLinkMessage], None]]:
        return {
            "HEARTBEAT": self.on_heartbeat,
            "MISSION_REQUEST_LIST": self.on_mission_request_list,
            "MISSION_CLEAR_ALL": self.on_mission_clear_all,
            "MISSION_COUNT": self.on_mission_count,
            "FILE_TRANSFER_PROTOCOL": self.on_ftp,
            "TIMESYNC": self.on_timesync,
            "PING": self.on_ping,
            "SYSTEM_TIME": lambda m: None,
        }

    def on_heartbeat(self, m: MAVLinkMessage) -> None:
        self.link.stats.rx_heartbeats += 1

    # -- mission --------------------------------------------------------------------------------------
    def on_mission_request_list(self, m: MAVLinkMessage) -> None:
        if not self.link.for_us(int(m.target_system), int(m.target_component)):
            return
        self.link.send(
            M.MAVLink_mission_count_message(
                m.get_srcSystem(), m.get_srcComponent(), 0, int(getattr(m, "mission_type", 0))
            )
        )

    def _mission_ack(self, m: MAVLinkMessage, result: int) -> None:
        if not self.link.for_us(int(m.target_system), int(m.target_component)):
            return
        self.link.send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result,
                                                     int(getattr(m, "mission_type", 0))))

    def on_mission_clear_all(self, m: MAVLinkMessage) -> None:
        self._mission_ack(m, M.MAV_MISSION_ACCEPTED)      # nothing stored, so clearing always succeeds

    def on_mission_count(self, m: MAVLinkMessage) -> None:
        self._mission_ack(m, M.MAV_MISSION_UNSUPPORTED)   # no mission upload in this SITL

    # -- FTP, timesync, ping ------------------------------------------------------------------------
    def on_ftp(self, m: MAVLinkMessage) -> None:
        if int(m.target_system) not in (self.link.sysid, 0):
            self.link.stats.rx_not_for_us += 1
            return
        req = bytes(bytearray(m.payload))
        if len(req) < FTP_HEADER_LEN:
            return
        seq = req[0] | (req[1] << 8)
        session, opcode = req[2], req[3]
        nseq = (seq + 1) & 0xFFFF
        payload = bytearray(FTP_PAYLOAD_LEN)
        payload[0], payload[1] = nseq & 0xFF, nseq >> 8
        payload[2], payload[3], payload[4], payload[5] = session, FTP_OPCODE_NAK, 1, opcode
        payload[FTP_HEADER_LEN] = FTP_ERR_FILE_NOT_FOUND
        self.link.stats.ftp_naks += 1
        self.link.send(
            M.MAVLink_file_transfer_protocol_message(
                0, m.get_srcSystem(), m.get_srcComponent(), list(payload)
            )
        )

    def on_timesync(self, m: MAVLinkMessage) -> None:
        if int(m.tc1) != 0:
            return  # a reply to our request; we don't steer our clock
        self.link.stats.timesync_replies += 1
        self.link.send(M.MAVLink_timesync_message(self.link.link_time.boot_us * 1000, int(m.ts1)))

    def on_ping(self, m: MAVLinkMessage) -> None:
        if int(m.target_system) != 0 or int(m.target_component) != 0:
            return  # a reply to someone's ping, not a request
        self.link.stats.pings += 1
        self.link.send(
            M.MAVLink_ping_message(int(m.time_usec), int(m.seq), m.get_srcSystem(), m.get_srcComponent())
        )
