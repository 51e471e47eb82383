"""Link faults between the companion and the autopilot: loss, latency, jitter, reordering, duplication.

``FaultQueue`` is the pure fault model of one direction of a link: each datagram is dropped with
probability ``loss``, otherwise delivered after ``latency + U(0, jitter)`` (so jitter reorders), with
probability ``reorder`` held back a further ``reorder_s`` (datagrams sent in that time overtake it), and
with probability ``duplicate`` delivered twice. Time is an argument (the simulated clock in lockstep, the
event loop's monotonic clock in the UDP fault proxy ``sitl.harness.udp_proxy``), randomness comes from a
seeded generator: a lockstep run with faults is as deterministic as one without. The queue is bounded
(``MAX_QUEUED``): a flood beyond it is dropped and counted, never grows memory.

``FaultyTransport`` applies a ``FaultQueue`` to what is sent through a datagram transport (anything with
``send``/``recv``/``close``): the lockstep harness wraps both ends of the companion <-> autopilot link.

``CompanionStalls`` is the pure model of the companion's loop stalling (a slow or shared CPU, a long
pause): at each step a stall starts with probability rate / step rate and lasts a uniform 0.02 s to the
maximum; lockstep skips the steps inside it, real time blocks the step that starts it.
"""

from __future__ import annotations

import heapq
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from sitl.scenario import FaultSpec

MAX_QUEUED = 10_000


class _Transport(Protocol):
    def send(self, data: bytes) -> None: ...
    def recv(self) -> list[bytes]: ...
    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class LinkFaults:
    """loss, duplicate, reorder: probabilities in [0, 1]; latency_s, jitter_s, reorder_s: seconds >= 0.

    The first four are the scenario's ``[faults] link_*`` keys; ``reorder`` (a datagram held back by
    ``reorder_s``) is the UDP proxy's ``--reorder``: reordering without delaying every datagram."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_s: float = 0.02

    def __post_init__(self) -> None:
        if not all(0.0 <= p <= 1.0 for p in (self.loss, self.duplicate, self.reorder)):
            raise ValueError("loss, duplicate and reorder are probabilities in [0, 1]")
        if not all(0.0 <= s < float("inf") for s in (self.latency_s, self.jitter_s, self.reorder_s)):
            raise ValueError("latency_s, jitter_s and reorder_s must be finite and >= 0")

    @property
    def active(self) -> bool:
        return (self.loss > 0 or self.latency_s > 0 or self.jitter_s > 0 or self.duplicate > 0
                or self.reorder > 0)


@dataclass
class LinkFaultStats:
    sent: int = 0          # datagrams submitted
    lost: int = 0          # dropped by ``loss``
    duplicated: int = 0    # extra copies queued
    held_back: int = 0     # copies held back by ``reorder``
    delivered: int = 0     # copies handed on (sent - lost + duplicated - overflow once drained)
    overflow: int = 0      # copies dropped because the queue was full
    reordered: int = 0     # copies delivered after a copy submitted later


@dataclass
class FaultQueue:
    """The fault model of one direction: ``submit`` decides each datagram's fate, ``pop_due`` hands out
    what is due (in delivery-time order, ties in submission order). Payloads are never modified."""

    faults: LinkFaults
    rng: random.Random
    stats: LinkFaultStats = field(default_factory=LinkFaultStats)
    max_queued: int = MAX_QUEUED
    _queue: list[tuple[float, int, bytes]] = field(default_factory=list)
    _seq: int = 0
    _last_delivered_seq: int = -1

    def submit(self, data: bytes, now_s: float) -> list[float]:
        """One datagram sent at ``now_s``; returns the delivery times of the copies queued (none if lost).
        The order of random draws is fixed (loss, duplicate, then per copy jitter, reorder): a seed
        replays the same faults."""
        self.stats.sent += 1
        f = self.faults
        if f.loss > 0.0 and self.rng.random() < f.loss:
            self.stats.lost += 1
            return []
        copies = 2 if f.duplicate > 0.0 and self.rng.random() < f.duplicate else 1
        self.stats.duplicated += copies - 1
        times: list[float] = []
        for _ in range(copies):
            if len(self._queue) >= self.max_queued:
                self.stats.overflow += 1
                continue
            delay = f.latency_s + (self.rng.uniform(0.0, f.jitter_s) if f.jitter_s > 0.0 else 0.0)
            if f.reorder > 0.0 and self.rng.random() < f.reorder:
                delay += f.reorder_s
                self.stats.held_back += 1
            heapq.heappush(self._queue, (now_s + delay, self._seq, data))
            self._seq += 1
            times.append(now_s + delay)
        return times

    def pop_due(self, now_s: float) -> list[bytes]:
        """Every queued copy whose delivery time is <= ``now_s``."""
        out: list[bytes] = []
        q = self._queue
        while q and q[0][0] <= now_s:
            _, seq, data = heapq.heappop(q)
            if seq < self._last_delivered_seq:
                self.stats.reordered += 1
            self._last_delivered_seq = max(self._last_delivered_seq, seq)
            self.stats.delivered += 1
            out.append(data)
        return out

    def next_due_s(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def __len__(self) -> int:
        return len(self._queue)

    def clear(self) -> None:
        self._queue.clear()


@dataclass
class FaultyTransport:
    """Apply ``faults`` to what is sent through ``inner`` (deliveries happen on any later send/recv/pump)."""

    inner: _Transport
    faults: LinkFaults
    now: Callable[[], float]
    rng: random.Random
    stats: LinkFaultStats = field(default_factory=LinkFaultStats)
    _fq: FaultQueue = field(init=False)

    def __post_init__(self) -> None:
        self._fq = FaultQueue(self.faults, self.rng, self.stats)

    def send(self, data: bytes) -> None:
        self.pump()
        self._fq.submit(data, self.now())
        self.pump()

    def pump(self) -> None:
        """Deliver every datagram whose time has come (in delivery-time order)."""
        for data in self._fq.pop_due(self.now()):
            self.inner.send(data)

    def recv(self) -> list[bytes]:
        self.pump()
        return self.inner.recv()

    def close(self) -> None:
        self._fq.clear()
        self.inner.close()


MIN_STALL_S = 0.02


class CompanionStalls:
    """Seeded stalls of the companion's loop (``[faults] companion_stall_rate_hz`` / ``_max_s``)."""

    def __init__(self, rate_hz: float, max_s: float, step_rate_hz: float, rng: random.Random) -> None:
        if not (rate_hz >= 0.0 and max_s >= MIN_STALL_S and step_rate_hz > 0.0):
            raise ValueError("stall rate >= 0, max >= 0.02 s and a positive step rate")
        self.p = rate_hz / step_rate_hz
        self.max_s = max_s
        self._rng = rng
        self._until_s = -float("inf")
        self.stalls_s: list[tuple[float, float]] = []      # (start, duration)

    def at(self, now_s: float) -> float | None:
        """None: inside a stall (skip the step); 0: step normally; > 0: a stall of this long starts now."""
        if now_s < self._until_s:
            return None
        if self._rng.random() < self.p:
            d = self._rng.uniform(MIN_STALL_S, self.max_s)
            self._until_s = now_s + d
            self.stalls_s.append((now_s, d))
            return d
        return 0.0


def stalled_step(step: Callable[[float], None], faults: FaultSpec, seed: int, step_rate_hz: float,
                 block: Callable[[float], None] | None = None) -> tuple[Callable[[float], None],
                                                                      CompanionStalls | None]:
    """``step`` under ``[faults] companion_stall_*`` (seeded by ``seed``), and its stalls (None: no
    stalls, ``step`` itself). A stall skips the steps inside it (lockstep) or, with ``block`` (real time:
    the clock's ``sleep_until``), blocks the step that starts it until its end."""
    if faults.companion_stall_rate_hz <= 0.0:
        return step, None
    stalls = CompanionStalls(faults.companion_stall_rate_hz, faults.companion_stall_max_s, step_rate_hz,
                             random.Random(f"stall:{seed}"))

    def stalled(now_s: float) -> None:
        d = stalls.at(now_s)
        if d == 0.0:
            step(now_s)
        elif d is not None and block is not None:
            block(now_s + d)
    return stalled, stalls
