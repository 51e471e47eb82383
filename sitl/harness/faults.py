"""Link faults between the companion and the autopilot: loss, latency, jitter (reordering), duplication.

``FaultyTransport`` wraps a datagram transport (anything with ``send``/``recv``/``close``) on the sending
side: each datagram is dropped with probability ``loss``, otherwise delivered after ``latency + U(0,
jitter)`` (so jitter reorders), and with probability ``duplicate`` delivered twice. Time comes from a
``now`` callable (the simulated clock in lockstep, the wall clock in the UDP fault proxy), randomness from
a seeded generator: a lockstep run with faults is as deterministic as one without. The queue is bounded
(``MAX_QUEUED``): a flood beyond it is dropped and counted, never grows memory.
"""

from __future__ import annotations

import heapq
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

MAX_QUEUED = 10_000


class _Transport(Protocol):
    def send(self, data: bytes) -> None: ...
    def recv(self) -> list[bytes]: ...
    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class LinkFaults:
    """loss, duplicate: probabilities in [0, 1]; latency_s, jitter_s: seconds >= 0."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.loss <= 1.0 and 0.0 <= self.duplicate <= 1.0):
            raise ValueError("loss and duplicate are probabilities in [0, 1]")
        if self.latency_s < 0.0 or self.jitter_s < 0.0:
            raise ValueError("latency_s and jitter_s must be >= 0")

    @property
    def active(self) -> bool:
        return self.loss > 0 or self.latency_s > 0 or self.jitter_s > 0 or self.duplicate > 0


@dataclass
class LinkFaultStats:
    sent: int = 0
    lost: int = 0
    duplicated: int = 0
    delivered: int = 0
    overflow: int = 0
    reordered: int = 0


@dataclass
class FaultyTransport:
    """Apply ``faults`` to what is sent through ``inner`` (deliveries happen on any later send/recv/pump)."""

    inner: _Transport
    faults: LinkFaults
    now: Callable[[], float]
    rng: random.Random
    stats: LinkFaultStats = field(default_factory=LinkFaultStats)
    _queue: list[tuple[float, int, bytes]] = field(default_factory=list)
    _seq: int = 0
    _last_delivered_seq: int = -1

    def send(self, data: bytes) -> None:
        self.pump()
        self.stats.sent += 1
        f = self.faults
        if f.loss > 0.0 and self.rng.random() < f.loss:
            self.stats.lost += 1
            return
        copies = 2 if f.duplicate > 0.0 and self.rng.random() < f.duplicate else 1
        self.stats.duplicated += copies - 1
        for _ in range(copies):
            if len(self._queue) >= MAX_QUEUED:
                self.stats.overflow += 1
                continue
            delay = f.latency_s + (self.rng.uniform(0.0, f.jitter_s) if f.jitter_s > 0.0 else 0.0)
            heapq.heappush(self._queue, (self.now() + delay, self._seq, data))
            self._seq += 1
        self.pump()

    def pump(self) -> None:
        """Deliver every datagram whose time has come (in delivery-time order)."""
        t = self.now()
        q = self._queue
        while q and q[0][0] <= t:
            _, seq, data = heapq.heappop(q)
            if seq < self._last_delivered_seq:
                self.stats.reordered += 1
            self._last_delivered_seq = max(self._last_delivered_seq, seq)
            self.stats.delivered += 1
            self.inner.send(data)

    def recv(self) -> list[bytes]:
        self.pump()
        return self.inner.recv()

    def close(self) -> None:
        self._queue.clear()
        self.inner.close()
