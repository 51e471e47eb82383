"""MAVLink 2 encode/decode around pymavlink, robust to garbage (datagram at a time).

Only ``sitl/mavlink/*`` imports pymavlink. ``MAVLINK20`` is set before the import so pymavlink speaks
MAVLink 2. Decoding never raises: bad prefix, bad CRC, truncated frames and undecodable payloads are
counted as malformed, messages with an id unknown to the dialect as unknown.

Signing (``MavCodec(..., signing=SigningConfig)`` or ``enable_signing``): PX4's behaviour
(docs.px4.io, "MAVLink Message Signing"): every outgoing packet is signed; an incoming packet needs a
valid signature with a timestamp newer than the last one of its (link id, sysid, compid) stream, except
PX4's unsigned allow-list (HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION). Unsigned, wrongly signed
and replayed packets are counted (``CodecStats``) and dropped. The signature is checked before the
stream's timestamp is recorded (pymavlink's own check records it first, so one forged far-future
packet would lock the real sender out), and the stream table is bounded. This is the autopilot's own
implementation; the companion has its own (``companion.link.signing``), as PX4 and a companion would.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import struct

os.environ.setdefault("MAVLINK20", "1")

from dataclasses import dataclass, field  # noqa: E402
from typing import Any, TypeAlias  # noqa: E402

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

import companion.common.fastcodec as fastcodec  # noqa: E402  (shared wire-format fast path)
from companion.common.clock import unix_time_s  # noqa: E402

MAVLinkMessage: TypeAlias = mavlink.MAVLink_message


class _NullFile:
    def write(self, data: bytes) -> None:  # pymavlink's MAVLink wants a file; we pack ourselves
        pass


SIGNING_EPOCH_UNIX_S = 1420070400.0            # 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000                          # signing timestamps count 10 µs
NEW_STREAM_TOLERANCE_TICKS = 60 * TICKS_PER_S  # a new stream may start up to 1 min behind our clock
MAX_SIGNING_STREAMS = 1024
# PX4's unsigned allow-list: HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION
PX4_ALLOW_UNSIGNED = frozenset({0, 109, 246, 247})
INVALID_SIGNATURE = "Invalid signature"        # pymavlink's BAD_DATA reason for a refused packet


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """key: 32-byte secret; link_id: this link's id in outgoing signatures; allow_unsigned: message ids
    taken without a valid signature."""

    key: bytes = field(repr=False)
    link_id: int = 0
    allow_unsigned: frozenset[int] = PX4_ALLOW_UNSIGNED

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes) or len(self.key) != 32:
            raise ValueError("signing key must be 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id must be in [0, 255], got {self.link_id}")


@dataclass(slots=True)
class CodecStats:
    datagrams: int = 0
    ok: int = 0
    malformed: int = 0
    unknown: int = 0
    signed_ok: int = 0
    unsigned_rejected: int = 0
    bad_signature: int = 0
    replay_rejected: int = 0

    @property
    def signing_rejected(self) -> int:
        return self.unsigned_rejected + self.bad_signature + self.replay_rejected


def _signing_ticks(unix_s: float) -> int:
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)) & 0xFFFFFFFFFFFF


class MavCodec:
    """Packs messages as (sysid, compid); decodes whole datagrams."""

    def __init__(self, sysid: int, compid: int, signing: SigningConfig | None = None) -> None:
        self.mav = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self._rx = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self._rx.robust_parsing = True
        self.stats = CodecStats()
        self.signing: SigningConfig | None = None
        self._streams: dict[tuple[int, int, int], int] = {}
        self._failed_signed = False
        if signing is not None:
            self.enable_signing(signing)

    def enable_signing(self, config: SigningConfig) -> None:
        """Sign everything sent from now on; refuse unsigned/wrongly signed/replayed input."""
        self.signing = config
        s = self.mav.signing
        s.secret_key, s.link_id, s.sign_outgoing = config.key, config.link_id, True
        s.timestamp = _signing_ticks(unix_time_s())
        s.allow_unsigned_callback = self._allow_unsigned
        self._rx.signing = s                       # one timestamp for rx and tx, as one MAVLink channel
        self._rx.check_signature = self._check_signature   # shadows pymavlink's method

    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        assert self.signing is not None
        sig = hashlib.sha256(self.signing.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(sig, bytes(msgbuf[-6:])):
            self.stats.bad_signature += 1
            self._failed_signed = True
            return False
        lo, hi = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        ts = lo + (hi << 32)
        key = (int(msgbuf[-13]), int(src_system), int(src_component))
        last = self._streams.get(key)
        s = self.mav.signing
        stale_new = last is None and ts + NEW_STREAM_TOLERANCE_TICKS < s.timestamp
        if (last is not None and ts <= last) or stale_new:
            self.stats.replay_rejected += 1
            self._failed_signed = True
            return False
        if last is None and len(self._streams) >= MAX_SIGNING_STREAMS:
            self._streams.pop(next(iter(self._streams)))
        self._streams[key] = ts
        s.timestamp = max(s.timestamp, ts)
        self.stats.signed_ok += 1
        return True

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        if self._failed_signed:           # signed but failed: counted above, never taken as unsigned
            self._failed_signed = False
            return False
        assert self.signing is not None
        if int(msg_id) in self.signing.allow_unsigned:
            return True
        self.stats.unsigned_rejected += 1
        return False

    @property
    def sysid(self) -> int:
        return self.mav.srcSystem

    @sysid.setter
    def sysid(self, value: int) -> None:
        self.mav.srcSystem = int(value)

    def encode(self, msg: MAVLinkMessage) -> bytes:
        if self.signing is not None:      # keep the signing timestamp at least at calendar time
            s = self.mav.signing
            s.timestamp = max(s.timestamp, _signing_ticks(unix_time_s()))
        buf = fastcodec.pack(self.mav, msg)      # = bytes(msg.pack(self.mav)), faster when unsigned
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
        fast = fastcodec.decode_datagram(self._rx, datagram)   # whole valid unsigned frames only
        if fast is not None:
            self.stats.ok += len(fast)
            return fast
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
                    if getattr(m, "reason", "") != INVALID_SIGNATURE:   # signing counts its own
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
