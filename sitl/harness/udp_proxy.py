"""UDP fault proxy between the companion and the autopilot's API link, for real-time runs.

The companion talks to the proxy's *listen* socket; the proxy forwards each datagram, through the
uplink's fault model, from its *upstream* socket to the autopilot (``target``, the SITL's API bind port),
and everything that comes back on the upstream socket, through the downlink's fault model, to the
companion's address (the last source seen on the listen socket, or ``peer`` before that). The fault
models are ``sitl.harness.faults.FaultQueue``: the same semantics (and parameters) as the scenario's
``[faults] link_*`` keys in lockstep, one seeded generator per direction.

Datagrams that reach the upstream socket from anyone but ``target`` are forwarded to the companion
*unfaulted* and counted as ``passthrough``: this SITL's platform radio (its own system and radio link)
sends its FOLLOW_TARGET to the API port too, and lockstep does not fault it either. Point
``sitl run --api-port`` at the upstream socket (``upstream_bind``) so the SITL's first datagrams and the
radio's reach the proxy.

The adapter is one asyncio event loop in a daemon thread (``UdpFaultProxy.start``/``stop``, or ``with``);
deliveries are timers on the loop's monotonic clock. Nothing here reads the wall clock directly.
"""

from __future__ import annotations

import asyncio
import dataclasses
import random
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sitl.harness.faults import FaultQueue, LinkFaults, LinkFaultStats

Address = tuple[str, int]


def parse_address(text: str) -> Address:
    """'127.0.0.1:14540' -> ('127.0.0.1', 14540); ValueError naming the problem otherwise."""
    host, sep, port = text.strip().rpartition(":")
    if not sep or not host:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"bad port in {text!r}") from None
    if not 0 <= p < 65536:
        raise ValueError(f"port out of range in {text!r}")
    return host, p


@dataclass(frozen=True, slots=True)
class ProxyConfig:
    """listen: where the companion sends (port 0: ephemeral); target: the autopilot's API port (None:
    not yet known, see ``UdpFaultProxy.set_target``); up: faults companion -> autopilot; down: faults
    autopilot -> companion; upstream_bind: the autopilot-facing socket (where the autopilot sends);
    peer: the companion's address before it has sent anything (a ``udpin`` companion that waits for
    the autopilot to talk first); seed: both directions' generators derive from it."""

    listen: Address
    target: Address | None
    up: LinkFaults = LinkFaults()
    down: LinkFaults = LinkFaults()
    upstream_bind: Address = ("127.0.0.1", 0)
    peer: Address | None = None
    seed: int = 0


@dataclass
class ProxyStats:
    """Counters of the adapter (the fault decisions are in each direction's LinkFaultStats)."""

    rx_from_companion: int = 0
    rx_from_autopilot: int = 0
    passthrough: int = 0        # from other sources on the upstream socket (the platform radio): unfaulted
    no_peer: int = 0            # downlink datagrams before the companion's address was known
    no_target: int = 0          # uplink datagrams before the target was set
    socket_errors: int = 0
    up: LinkFaultStats = field(default_factory=LinkFaultStats)
    down: LinkFaultStats = field(default_factory=LinkFaultStats)


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, Address], None], on_error: Callable[[], None]) -> None:
        self._on_datagram, self._on_error = on_datagram, on_error

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self._on_datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:   # e.g. ECONNREFUSED: the SITL is not up yet
        self._on_error()


@dataclass
class _Direction:
    queue: FaultQueue
    send: Callable[[bytes], None]
    timer: asyncio.TimerHandle | None = None
    timer_at: float = 0.0


class UdpFaultProxy:
    """The proxy; ``start()`` binds both sockets (OSError if it cannot) and returns once it forwards."""

    def __init__(self, config: ProxyConfig) -> None:
        self.config = config
        self.stats = ProxyStats()
        self.target: Address | None = config.target
        self.peer: Address | None = config.peer
        self._up = _Direction(FaultQueue(config.up, random.Random(f"proxy-up:{config.seed}"), self.stats.up),
                              self._send_up)
        self._down = _Direction(FaultQueue(config.down, random.Random(f"proxy-down:{config.seed}"),
                                           self.stats.down), self._send_down)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._listen: asyncio.DatagramTransport | None = None
        self._upstream: asyncio.DatagramTransport | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.listen_address: Address = config.listen
        self.upstream_address: Address = config.upstream_bind

    # ------------------------------------------------------------------ lifecycle
    def start(self, timeout_s: float = 5.0) -> UdpFaultProxy:
        self._thread = threading.Thread(target=self._run, name="udp-fault-proxy", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise OSError("UDP fault proxy did not start")
        if self._error is not None:
            raise self._error
        return self

    def stop(self) -> None:
        loop, thread = self._loop, self._thread
        if loop is not None and thread is not None and thread.is_alive():
            loop.call_soon_threadsafe(loop.stop)
            thread.join(5.0)
        self._thread = None

    def __enter__(self) -> UdpFaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def set_target(self, target: Address) -> None:
        """Where the uplink goes (e.g. once the SITL has been started on the upstream socket's port)."""
        self.target = target

    def stats_dict(self) -> dict[str, Any]:
        """A snapshot of every counter (JSON-ready)."""
        return dataclasses.asdict(self.stats)

    # ------------------------------------------------------------------ event loop thread
    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._open())
        except BaseException as e:  # noqa: BLE001 - reported to start()'s caller
            self._error = e
            self._ready.set()
            loop.close()
            return
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            for tr in (self._listen, self._upstream):
                if tr is not None:
                    tr.close()
            loop.run_until_complete(asyncio.sleep(0))   # let the transports finish closing
            loop.close()

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        self._listen, _ = await loop.create_datagram_endpoint(
            lambda: _Protocol(self._from_companion, self._socket_error), local_addr=self.config.listen)
        self._upstream, _ = await loop.create_datagram_endpoint(
            lambda: _Protocol(self._from_autopilot, self._socket_error), local_addr=self.config.upstream_bind)
        self.listen_address = _sockname(self._listen)
        self.upstream_address = _sockname(self._upstream)

    def _socket_error(self) -> None:
        self.stats.socket_errors += 1

    def _from_companion(self, data: bytes, addr: Address) -> None:
        self.stats.rx_from_companion += 1
        self.peer = addr                 # remember where the companion is (it may rebind and move)
        self._submit(self._up, data)

    def _from_autopilot(self, data: bytes, addr: Address) -> None:
        # the autopilot is recognised by its port (the host may be spelled differently, e.g. localhost)
        if self.target is not None and addr[1] != self.target[1]:
            self.stats.passthrough += 1  # the platform radio: its own link, not faulted here
            self._send_down(data)
            return
        self.stats.rx_from_autopilot += 1
        self._submit(self._down, data)

    def _submit(self, d: _Direction, data: bytes) -> None:
        assert self._loop is not None
        now = self._loop.time()
        times = d.queue.submit(data, now)
        if any(t <= now for t in times):
            self._flush(d)
        else:
            self._arm(d)

    def _arm(self, d: _Direction) -> None:
        """One timer per direction, at the earliest delivery time."""
        nxt = d.queue.next_due_s()
        if nxt is None or self._loop is None:
            return
        if d.timer is not None:
            if d.timer_at <= nxt:
                return
            d.timer.cancel()
        d.timer, d.timer_at = self._loop.call_at(nxt, self._flush, d), nxt

    def _flush(self, d: _Direction) -> None:
        assert self._loop is not None
        if d.timer is not None:
            d.timer.cancel()
            d.timer = None
        for data in d.queue.pop_due(self._loop.time()):
            d.send(data)
        self._arm(d)

    def _send_up(self, data: bytes) -> None:
        if self.target is None or self._upstream is None:
            self.stats.no_target += 1
            return
        self._upstream.sendto(data, self.target)

    def _send_down(self, data: bytes) -> None:
        if self.peer is None or self._listen is None:
            self.stats.no_peer += 1
            return
        self._listen.sendto(data, self.peer)


def _sockname(tr: asyncio.DatagramTransport) -> Address:
    name = tr.get_extra_info("sockname")
    return str(name[0]), int(name[1])
