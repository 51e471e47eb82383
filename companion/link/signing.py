"""MAVLink 2 message signing for the companion's links: a hardened receive check.

The key file format is ``companion.common.signing_key``'s (shared with the SITL).

``SigningGuard.install(mav)`` arms a pymavlink ``MAVLink`` object: outgoing packets are signed (the
48-bit timestamp is 10 µs units since 2015-01-01, kept at least at calendar time), incoming packets
must carry a valid signature with a timestamp newer than the last one of their (link id, sysid,
compid) stream, except the message ids in ``allow_unsigned``. It replaces pymavlink's
``check_signature``, which records a stream's timestamp *before* comparing the signature: one forged
packet with a far-future timestamp would lock the real sender out. Here the signature is checked
first (constant time), so only key holders can move a stream's timestamp, and the stream table is
bounded.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.common.clock import unix_time_s
from companion.common.signing_key import KEY_BYTES, load_key

SIGNING_EPOCH_UNIX_S = 1420070400.0        # 2015-01-01T00:00:00Z, the MAVLink signing epoch
TICKS_PER_S = 100_000                      # signing timestamp unit: 10 µs
NEW_STREAM_TOLERANCE_TICKS = 60 * TICKS_PER_S   # a new stream may be up to 1 min behind our clock
MAX_STREAMS = 1024
RADIO_STATUS_ID = 109


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp (10 µs ticks since 2015-01-01) of a calendar time in seconds."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)) & 0xFFFFFFFFFFFF


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """key: the 32-byte secret; link_id: our link's id in outgoing signatures (0..255);
    allow_unsigned: message ids accepted without a valid signature (companion: RADIO_STATUS only)."""

    key: bytes = field(repr=False)
    link_id: int = 0
    allow_unsigned: frozenset[int] = frozenset({RADIO_STATUS_ID})

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes) or len(self.key) != KEY_BYTES:
            raise ValueError(f"signing key must be {KEY_BYTES} bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id must be in [0, 255], got {self.link_id}")

    @classmethod
    def from_file(cls, path: str | Path, link_id: int = 0) -> SigningConfig:
        return cls(load_key(path), link_id)


@dataclass(slots=True)
class SigningStats:
    signed_ok: int = 0
    unsigned_rejected: int = 0
    bad_signature: int = 0
    replay_rejected: int = 0
    unsigned_allowed: int = 0

    @property
    def rejected(self) -> int:
        return self.unsigned_rejected + self.bad_signature + self.replay_rejected


class SigningGuard:
    """Signing state of one pymavlink ``MAVLink`` object (rx and tx may share it: ``install`` twice)."""

    def __init__(self, config: SigningConfig, now_unix: Callable[[], float] = unix_time_s) -> None:
        self.config = config
        self.stats = SigningStats()
        self._now_unix = now_unix
        self._streams: dict[tuple[int, int, int], int] = {}
        self._signing: Any = None
        self._failed_signed = False

    def install(self, mav: Any) -> None:
        if self._signing is None:
            s = mav.signing
            s.secret_key = self.config.key
            s.link_id = self.config.link_id
            s.sign_outgoing = True
            s.timestamp = signing_timestamp(self._now_unix())
            s.allow_unsigned_callback = self._allow_unsigned
            self._signing = s
        mav.signing = self._signing
        mav.check_signature = self._check       # instance attribute shadows pymavlink's method

    def before_send(self) -> None:
        """Keep the outgoing timestamp at least at calendar time (pymavlink only adds 1 per packet)."""
        s = self._signing
        s.timestamp = max(s.timestamp, signing_timestamp(self._now_unix()))

    def _check(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        expected = hashlib.sha256(self.config.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            self.stats.bad_signature += 1
            self._failed_signed = True
            return False
        link_id = msgbuf[-13]
        lo, hi = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        ts = lo + (hi << 32)
        key = (int(link_id), int(src_system), int(src_component))
        last = self._streams.get(key)
        if (last is not None and ts <= last) or \
                (last is None and ts + NEW_STREAM_TOLERANCE_TICKS < self._signing.timestamp):
            self.stats.replay_rejected += 1
            self._failed_signed = True
            return False
        if last is None and len(self._streams) >= MAX_STREAMS:
            self._streams.pop(next(iter(self._streams)))      # oldest stream first (key holders only)
        self._streams[key] = ts
        self._signing.timestamp = max(self._signing.timestamp, ts)
        self.stats.signed_ok += 1
        return True

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        if self._failed_signed:        # a signed packet that failed the check: already counted, refused
            self._failed_signed = False
            return False
        if int(msg_id) in self.config.allow_unsigned:
            self.stats.unsigned_allowed += 1
            return True
        self.stats.unsigned_rejected += 1
        return False


__all__ = ["SigningConfig", "SigningGuard", "SigningStats", "signing_timestamp"]
