"""Datagram transports for the MAVLink endpoints: real UDP (PX4 partner latching) and in-memory pairs.

``UdpTransport`` follows PX4's UDP link rules (conventions §1): it binds, sends to the configured remote
at once (PX4 sends first), and latches the first datagram's source as its partner — immediately if the
current partner is 127.0.0.1, otherwise only once the link is 3 s old; datagrams that arrive before a
partner is latched are ignored. After latching it replies only to the partner. Socket errors (e.g.
ECONNREFUSED from an ICMP port-unreachable on loopback) are counted, never raised.
"""

from __future__ import annotations

import errno
import socket
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from companion.common.clock import Clock, WallClock

LATCH_DELAY_S = 3.0
MAX_DATAGRAM = 65535


class Transport(Protocol):
    def send(self, data: bytes) -> None:
        """Send one datagram (never raises on network errors)."""
        ...

    def recv(self) -> list[bytes]:
        """All pending datagrams, non-blocking."""
        ...

    def close(self) -> None:
        ...


@dataclass(slots=True)
class TransportStats:
    tx_datagrams: int = 0
    rx_datagrams: int = 0
    tx_errors: int = 0
    rx_errors: int = 0
    rx_ignored_unlatched: int = 0
    rx_from_other: int = 0
    dropped: int = 0


class UdpTransport:
    """UDP socket bound to (bind_host, bind_port) talking to a latched partner."""

    def __init__(self, bind_host: str, bind_port: int, remote_host: str, remote_port: int, *,
                 clock: Clock | None = None, max_rx_per_call: int = 2000) -> None:
        self.stats = TransportStats()
        self._clock = clock or WallClock()
        self._t0 = self._clock.now()
        self._max_rx = max_rx_per_call
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        self._sock.bind((bind_host, int(bind_port)))
        self._sock.setblocking(False)
        self.partner: tuple[str, int] = (remote_host, int(remote_port))
        self.latched = False

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def send(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self.partner)
            self.stats.tx_datagrams += 1
        except BlockingIOError:
            self.stats.dropped += 1
        except OSError:
            self.stats.tx_errors += 1

    def _maybe_latch(self, src: tuple[str, int]) -> bool:
        if self.latched:
            return True
        if self.partner[0] == "127.0.0.1" or self._clock.now() - self._t0 > LATCH_DELAY_S:
            self.partner = (src[0], int(src[1]))
            self.latched = True
            return True
        return False

    def recv(self) -> list[bytes]:
        out: list[bytes] = []
        for _ in range(self._max_rx):
            try:
                data, src = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                self.stats.rx_errors += 1
                if e.errno in (errno.ECONNREFUSED, errno.ECONNRESET, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    continue
                break
            self.stats.rx_datagrams += 1
            if not self._maybe_latch(src):
                self.stats.rx_ignored_unlatched += 1
                continue
            if (src[0], int(src[1])) != self.partner:
                self.stats.rx_from_other += 1
            out.append(data)
        return out

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass


class MemoryTransport:
    """One end of an in-memory datagram pipe (bounded, drop-oldest)."""

    def __init__(self, maxlen: int = 10000) -> None:
        self._inbox: deque[bytes] = deque()
        self._maxlen = maxlen
        self.peer: MemoryTransport | None = None
        self.stats = TransportStats()
        self.closed = False

    @classmethod
    def pair(cls, maxlen: int = 10000) -> tuple[MemoryTransport, MemoryTransport]:
        a, b = cls(maxlen), cls(maxlen)
        a.peer, b.peer = b, a
        return a, b

    def _deliver(self, data: bytes) -> None:
        if self.closed:
            return
        if len(self._inbox) >= self._maxlen:
            self._inbox.popleft()
            self.stats.dropped += 1
        self._inbox.append(bytes(data))

    def send(self, data: bytes) -> None:
        if self.closed or self.peer is None:
            self.stats.tx_errors += 1
            return
        self.stats.tx_datagrams += 1
        self.peer._deliver(data)

    def recv(self) -> list[bytes]:
        out = list(self._inbox)
        self._inbox.clear()
        self.stats.rx_datagrams += len(out)
        return out

    def pending(self) -> int:
        return len(self._inbox)

    def close(self) -> None:
        self.closed = True
        self._inbox.clear()
