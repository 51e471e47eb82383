"""The mission CLI's control socket: a Unix stream socket, one JSON request line -> one response line.

``ControlServer`` is non-blocking and serviced from the service's loop (``poll(handler)``), so commands
run on the same thread as the guidance (no locks). The socket file is created owner-only (``mode``,
default 0600, umask held while binding so there is no window with wider permissions); a stale socket
file from a killed service is replaced, a live one (another service answering) is an error.
``request(path, line)`` is the client side.

Hostile or broken clients cannot stop the service: a request line is cut at MAX_REQUEST_BYTES, a
client that does not finish its line within CLIENT_TIMEOUT_S is dropped, at most MAX_CLIENTS are held
at once (more wait in the kernel's listen queue, and a client finding that full retries until its own
timeout, so a burst of CLI calls is served late rather than reset), and a handler that raises answers
``{"ok": false, ...}`` instead of taking the service loop down.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import socket
import stat
import time
from collections.abc import Callable
from pathlib import Path

MAX_REQUEST_BYTES = 4096
CLIENT_TIMEOUT_S = 2.0
MAX_CLIENTS = 64

log = logging.getLogger(__name__)


class ControlSocketError(OSError):
    pass


class ServiceUnavailable(ControlSocketError):
    """No service is listening on the socket."""


def _alive(path: Path) -> bool:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        try:
            s.connect(str(path))
            return True
        except OSError:
            return False


class ControlServer:
    def __init__(self, path: str | Path, mode: int = 0o600) -> None:
        self.path = Path(path)
        if not self.path.parent.exists():
            self.path.parent.mkdir(parents=True, mode=0o700, exist_ok=True)
        if self.path.exists() or self.path.is_socket():
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise ControlSocketError(f"{self.path} exists and is not a socket")
            if _alive(self.path):
                raise ControlSocketError(f"another service is listening on {self.path}")
            self.path.unlink()
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o777 & ~mode)
        try:
            self.sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, mode)
        self.sock.listen(MAX_CLIENTS)     # a burst of CLI calls queues instead of failing with EAGAIN
        self.sock.setblocking(False)
        self._clients: list[tuple[socket.socket, bytearray, float]] = []
        self.deferred = 0           # polls that left connections queued because MAX_CLIENTS were held
        self.handler_errors = 0

    def poll(self, handler: Callable[[bytes], bytes], now_s: float) -> int:
        """Accept, read and answer whatever is ready; returns the number of requests handled."""
        keep_waiting = []
        for c, buf, t0 in self._clients:         # drop the timed-out first: their slots are free now
            if now_s - t0 > CLIENT_TIMEOUT_S:
                c.close()
            else:
                keep_waiting.append((c, buf, t0))
        self._clients = keep_waiting
        while True:
            if len(self._clients) >= MAX_CLIENTS:
                # A flood (or a burst) waits in the listen queue: memory stays bounded, and nobody who
                # is merely early gets a reset (accepting and closing did that to honest CLI calls).
                self.deferred += 1
                break
            try:
                c, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            c.setblocking(False)
            self._clients.append((c, bytearray(), now_s))
        handled = 0
        keep: list[tuple[socket.socket, bytearray, float]] = []
        for c, buf, t0 in self._clients:
            done = False
            try:
                while True:
                    chunk = c.recv(4096)
                    if not chunk:
                        done = True
                        break
                    buf.extend(chunk)
                    if b"\n" in buf or len(buf) > MAX_REQUEST_BYTES:
                        break
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                c.close()
                continue
            if b"\n" in buf or done or len(buf) > MAX_REQUEST_BYTES:
                line = bytes(buf).split(b"\n", 1)[0]
                try:
                    answer = handler(line)
                except Exception as e:  # noqa: BLE001 - one bad request must not stop the service
                    self.handler_errors += 1
                    log.exception("control request %r failed", line[:80])
                    answer = (json.dumps({"ok": False, "command": None,
                                          "error": f"internal error: {type(e).__name__}"}) + "\n").encode()
                try:
                    c.setblocking(True)
                    c.settimeout(CLIENT_TIMEOUT_S)
                    c.sendall(answer)
                except OSError:
                    pass
                c.close()
                handled += 1
            elif now_s - t0 > CLIENT_TIMEOUT_S:
                c.close()
            else:
                keep.append((c, buf, t0))
        self._clients = keep
        return handled

    def close(self) -> None:
        for c, _, _ in self._clients:
            c.close()
        self._clients = []
        self.sock.close()
        with contextlib.suppress(OSError):
            self.path.unlink()


def _connect(s: socket.socket, path: Path, timeout_s: float) -> None:
    """connect(); a full listen queue (EAGAIN on a Unix socket with a timeout) is retried until timeout_s."""
    waited = 0.0
    while True:
        try:
            s.connect(str(path))
            return
        except BlockingIOError:
            if waited >= timeout_s:
                raise ControlSocketError(f"the service at {path} is busy (connection queue full)") from None
            time.sleep(0.01)
            waited += 0.01


def request(path: str | Path, line: bytes, timeout_s: float = 5.0) -> bytes:
    """Send one request line to the service at ``path``; returns its response line."""
    p = Path(path)
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        try:
            _connect(s, p, timeout_s)
        except FileNotFoundError:
            raise ServiceUnavailable(
                f"no companion service at {p} (is `companion run` running? "
                "is this the right --config / --socket?)"
            ) from None
        except ConnectionRefusedError:
            raise ServiceUnavailable(f"no companion service listening on {p} (stale socket)") from None
        except PermissionError:
            raise ControlSocketError(
                errno.EACCES,
                f"permission denied on {p} (the socket is owner-only: run as the service's user)",
            ) from None
        s.sendall(line if line.endswith(b"\n") else line + b"\n")
        buf = bytearray()
        while b"\n" not in buf:
            try:
                chunk = s.recv(65536)
            except TimeoutError:
                raise ControlSocketError(
                    f"the service at {p} did not answer within {timeout_s:g} s"
                ) from None
            if not chunk:
                break
            buf.extend(chunk)
    if not buf:
        raise ControlSocketError(f"the service at {p} closed the connection without answering")
    return bytes(buf).split(b"\n", 1)[0]
