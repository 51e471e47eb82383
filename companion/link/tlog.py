"""MAVLink telemetry logs (``.tlog``): every packet of the companion's link, both directions.

The format is QGroundControl's / MAVProxy's: for each packet an 8-byte big-endian timestamp (µs since
the Unix epoch) followed by the raw MAVLink packet, so ``mavlogdump.py``, MAVExplorer and
``pymavlink.mavutil.mavlink_connection(path)`` read it. ``TlogTransport`` wraps the datagram transport a
``MavlinkLink`` talks through: whatever is sent or received is appended, one record per MAVLink packet
(a datagram carrying several packets is split, or a reader would take the second packet's header for a
timestamp). ``start(path)`` / ``stop()`` switch the file (one per flight); unwritable files never break
the link (counted in ``write_errors``).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from companion.common.clock import unix_time_s
from companion.link.transport import DatagramTransport

MAVLINK_V1_STX = 0xFE
MAVLINK_V2_STX = 0xFD
MAVLINK_IFLAG_SIGNED = 0x01
FLUSH_EVERY = 200  # records; a SIGKILL loses at most this many


def split_packets(data: bytes) -> list[bytes]:
    """The MAVLink v1/v2 packets in one datagram, in order; trailing garbage is one last chunk."""
    out: list[bytes] = []
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == MAVLINK_V2_STX and i + 3 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & MAVLINK_IFLAG_SIGNED else 0)
        elif stx == MAVLINK_V1_STX and i + 2 <= n:
            size = 8 + data[i + 1]
        else:
            out.append(data[i:])
            break
        out.append(data[i : i + size])
        i += size
    return out


def tlog_record(packet: bytes, unix_s: float) -> bytes:
    return struct.pack(">Q", max(0, int(unix_s * 1e6))) + packet


class TlogTransport:
    """A ``DatagramTransport`` that records its traffic into a tlog file (when one is started)."""

    def __init__(
        self,
        inner: DatagramTransport,
        path: str | Path | None = None,
        clock: Callable[[], float] = unix_time_s,
    ) -> None:
        self.inner = inner
        self._clock = clock
        self._fh: IO[bytes] | None = None
        self.path: Path | None = None
        self.records = 0
        self.write_errors = 0
        self._unflushed = 0
        if path is not None:
            self.start(path)

    # -- file
    def start(self, path: str | Path) -> None:
        """Close the current file (if any) and record into ``path`` (parents created)."""
        self.stop()
        p = Path(path)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            self._fh = p.open("ab")
            self.path = p
        except OSError:
            self.write_errors += 1
            self._fh, self.path = None, None

    def stop(self) -> None:
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError:
                self.write_errors += 1
        self._fh = None

    @property
    def recording(self) -> bool:
        return self._fh is not None

    def _write(self, data: bytes) -> None:
        if self._fh is None:
            return
        t = self._clock()
        try:
            for pkt in split_packets(data):
                self._fh.write(tlog_record(pkt, t))
                self.records += 1
            self._unflushed += 1
            if self._unflushed >= FLUSH_EVERY:
                self._fh.flush()
                self._unflushed = 0
        except OSError:
            self.write_errors += 1

    def flush(self) -> None:
        if self._fh is not None:
            try:
                self._fh.flush()
            except OSError:
                self.write_errors += 1
            self._unflushed = 0

    # -- DatagramTransport
    def send(self, data: bytes) -> None:
        self._write(data)
        self.inner.send(data)

    def recv(self) -> list[bytes]:
        out = self.inner.recv()
        for d in out:
            self._write(d)
        return out

    def close(self) -> None:
        self.stop()
        self.inner.close()

    def __getattr__(self, name: str) -> Any:  # local_address, remote, ... of the wrapped transport
        return getattr(self.inner, name)


def read_tlog(path: str | Path) -> Iterator[tuple[float, Any]]:
    """(Unix time s, pymavlink message) for every decodable packet of a tlog, in file order."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    try:
        while True:
            m = conn.recv_msg()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                continue
            yield float(getattr(m, "_timestamp", 0.0)), m
    finally:
        conn.close()
