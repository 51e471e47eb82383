"""MAVLink 2 encode/decode around pymavlink, robust to garbage (datagram at a time).

Only ``sitl/mavlink/*`` imports pymavlink. ``MAVLINK20`` is set before the import so pymavlink speaks
MAVLink 2. Decoding never raises: bad prefix, bad CRC, truncated frames and undecodable payloads are
counted as malformed, messages with an id unknown to the dialect as unknown.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from dataclasses import dataclass  # noqa: E402

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

MAVLinkMessage = mavlink.MAVLink_message


class _NullFile:
    def write(self, data: bytes) -> None:  # pymavlink's MAVLink wants a file; we pack ourselves
        pass


@dataclass(slots=True)
class CodecStats:
    datagrams: int = 0
    ok: int = 0
    malformed: int = 0
    unknown: int = 0


class MavCodec:
    """Packs messages as (sysid, compid); decodes whole datagrams."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.mav = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self._rx = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self._rx.robust_parsing = True
        self.stats = CodecStats()

    @property
    def sysid(self) -> int:
        return self.mav.srcSystem

    @sysid.setter
    def sysid(self, value: int) -> None:
        self.mav.srcSystem = int(value)

    def encode(self, msg: MAVLinkMessage) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def _reset_rx(self) -> None:
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False

    def decode(self, datagram: bytes) -> list[MAVLinkMessage]:
        """All valid messages in one datagram; everything else is counted and dropped."""
        self.stats.datagrams += 1
        out: list[MAVLinkMessage] = []
        self._reset_rx()
        chunk: bytes = bytes(datagram)
        try:
            for _ in range(len(chunk) + 1):
                m = self._rx.parse_char(chunk)
                chunk = b""
                if m is None:
                    break
                t = m.get_type()
                if t == "BAD_DATA":
                    self.stats.malformed += 1
                elif t.startswith("UNKNOWN_"):
                    self.stats.unknown += 1
                else:
                    self.stats.ok += 1
                    out.append(m)
            if self._rx.buf_len() > 0:          # truncated trailing frame
                self.stats.malformed += 1
        except Exception:  # noqa: BLE001 - pymavlink raises many types on garbage
            self.stats.malformed += 1
        self._reset_rx()
        return out
