"""systemd's notification protocol (sd_notify(3)) without libsystemd: one datagram to $NOTIFY_SOCKET.

``notify("READY=1")``, ``notify("WATCHDOG=1")``, ``notify("STATUS=...")``, ``notify("STOPPING=1")``.
Outside systemd ($NOTIFY_SOCKET unset) every call is a no-op returning False; errors are swallowed (a
missing notification must never stop the service: systemd's watchdog is the one that acts on it);
the send is non-blocking, so a stuck receiver never stalls the control loop.
"""

from __future__ import annotations

import os
import socket


def notify(state: str, env: dict[str, str] | None = None) -> bool:
    addr = (os.environ if env is None else env).get("NOTIFY_SOCKET", "")
    if not addr:
        return False
    if addr.startswith("@"):  # abstract namespace
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
            s.setblocking(False)  # a full or stuck receiver must never stall the control loop
            s.connect(addr)
            s.send(state.encode())
        return True
    except OSError:
        return False


def watchdog_period_s(env: dict[str, str] | None = None) -> float | None:
    """Half of systemd's WatchdogSec (from $WATCHDOG_USEC, when it is meant for this process), else None."""
    e = os.environ if env is None else env
    usec, pid = e.get("WATCHDOG_USEC"), e.get("WATCHDOG_PID")
    if not usec:
        return None
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return None
    try:
        return max(0.05, int(usec) / 2e6)
    except ValueError:
        return None
