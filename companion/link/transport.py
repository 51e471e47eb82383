"""Datagram transports for the companion's MAVLink link.

``connect(url)`` understands ``udpin:HOST:PORT`` (bind, reply to whoever talks to us — what MAVSDK and
QGC do; PX4 sends first) and ``udpout:HOST:PORT`` (send to a fixed address), with or without ``//``.
In lockstep the harness hands the link any object with ``send(bytes)`` / ``recv() -> list[bytes]``.
"""

from __future__ import annotations

import errno
import socket
from typing import Protocol


class DatagramTransport(Protocol):
    def send(self, data: bytes) -> None: ...
    def recv(self) -> list[bytes]: ...
    def close(self) -> None: ...


class LinkUrlError(ValueError):
    pass


MAX_REMOTES = 8


class UdpLink:
    """A UDP datagram socket. ``remote`` None (``udpin``): every peer that sends to us is remembered and
    each datagram goes to all of them, as MAVSDK's udpin does. The companion's port hears the autopilot
    *and* the platform's DGPS radio (another source port): replying only to the last sender sent setpoints
    to the radio after each of its fixes."""

    def __init__(self, bind: tuple[str, int] | None, remote: tuple[str, int] | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if bind is not None:
            self.sock.bind(bind)
        self.sock.setblocking(False)
        self.remotes: list[tuple[str, int]] = [remote] if remote is not None else []
        self._learn = remote is None
        self.send_errors = 0

    @property
    def remote(self) -> tuple[str, int] | None:
        """The first peer (the fixed one for ``udpout``)."""
        return self.remotes[0] if self.remotes else None

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def send(self, data: bytes) -> None:
        for addr in self.remotes:
            try:
                self.sock.sendto(data, addr)
            except OSError:
                self.send_errors += 1

    def recv(self) -> list[bytes]:
        out: list[bytes] = []
        while len(out) < 10_000:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            except OSError as e:   # ECONNREFUSED from an earlier send on loopback, etc.
                if e.errno in (errno.ECONNREFUSED, errno.ENETUNREACH, errno.EHOSTUNREACH):
                    continue
                break
            if self._learn and addr not in self.remotes:
                if len(self.remotes) >= MAX_REMOTES:    # bounded: a spoofing flood cannot grow it
                    self.remotes.pop(0)
                self.remotes.append(addr)
            out.append(data)
        return out

    def close(self) -> None:
        self.sock.close()


def parse_url(url: str) -> tuple[str, str, int]:
    """'udpin:127.0.0.1:14540' -> ('udpin', '127.0.0.1', 14540)."""
    u = url.strip()
    for scheme in ("udpin", "udpout"):
        for sep in ("://", ":"):
            if u.startswith(scheme + sep):
                rest = u[len(scheme) + len(sep):]
                host, _, port = rest.rpartition(":")
                try:
                    p = int(port)
                except ValueError:
                    raise LinkUrlError(f"bad port in MAVLink URL {url!r}") from None
                if not host or not 0 < p < 65536:
                    raise LinkUrlError(f"bad MAVLink URL {url!r}: expected {scheme}:HOST:PORT")
                return scheme, host, p
    raise LinkUrlError(f"unsupported MAVLink URL {url!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")


def connect(url: str) -> UdpLink:
    scheme, host, port = parse_url(url)
    if scheme == "udpin":
        return UdpLink((host, port), None)
    return UdpLink(None, (host, port))
