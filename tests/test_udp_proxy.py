"""The UDP fault proxy (``sitl proxy``, ``sitl.harness.udp_proxy``): the fault model's statistics, real
sockets through it, and a real-time landing through it that ends safely.

The fault model is ``sitl.harness.faults.FaultQueue``, the same code the lockstep ``FaultyTransport``
runs: its figures are checked against the configured probabilities for fixed seeds (binomial bounds of
about 4 sigma), its delays against the configured latency, its payloads byte for byte.
"""

from __future__ import annotations

import math
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from sitl.harness.faults import FaultQueue, LinkFaults
from sitl.harness.udp_proxy import ProxyConfig, UdpFaultProxy, parse_address

ROOT = Path(__file__).resolve().parent.parent


def _within(count: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    """count of n Bernoulli(p) trials within ``sigmas`` standard deviations of n p."""
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1.0 - p)) + 1.0


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_loss_and_duplication_follow_their_probabilities(seed: int) -> None:
    q = FaultQueue(LinkFaults(loss=0.1, duplicate=0.05), random.Random(seed))
    n = 20_000
    out: list[bytes] = []
    for i in range(n):
        q.submit(i.to_bytes(4, "big"), i * 1e-3)
        out += q.pop_due(i * 1e-3)
    assert len(q) == 0                              # no latency: delivered at once
    st = q.stats
    assert st.sent == n
    assert _within(st.lost, n, 0.1)
    assert _within(st.duplicated, n - st.lost, 0.05)
    assert len(out) == st.delivered == n - st.lost + st.duplicated
    assert st.reordered == 0                        # no jitter, no reorder: order kept
    ids = [int.from_bytes(b, "big") for b in out]
    assert ids == sorted(ids) and len(set(ids)) == n - st.lost


def test_same_seed_same_faults_other_seed_other_faults() -> None:
    def fate(seed: int) -> list[bytes]:
        q = FaultQueue(LinkFaults(loss=0.2, jitter_s=0.01, duplicate=0.1, reorder=0.1), random.Random(seed))
        for i in range(2000):
            q.submit(i.to_bytes(4, "big"), i * 1e-3)
        return q.pop_due(1e9)

    assert fate(3) == fate(3)
    assert fate(3) != fate(4)


def test_latency_is_honoured_and_jitter_bounded() -> None:
    lat, jit = 0.02, 0.01
    q = FaultQueue(LinkFaults(latency_s=lat, jitter_s=jit), random.Random(5))
    delays = []
    for i in range(5000):
        t = i * 1e-3
        times = q.submit(b"x", t)
        delays += [d - t for d in times]
    assert len(delays) == 5000
    assert min(delays) >= lat - 1e-12 and max(delays) <= lat + jit + 1e-12
    assert sum(delays) / len(delays) == pytest.approx(lat + jit / 2, abs=0.0005)   # U(0, jitter) mean
    q2 = FaultQueue(LinkFaults(latency_s=lat), random.Random(0))
    q2.submit(b"a", 1.0)
    assert q2.pop_due(1.0 + lat - 1e-6) == []            # not a moment early
    assert q2.pop_due(1.0 + lat) == [b"a"]


def test_reorder_holds_back_a_fraction_and_later_datagrams_overtake() -> None:
    q = FaultQueue(LinkFaults(reorder=0.1, reorder_s=0.02), random.Random(2))
    n = 10_000
    for i in range(n):
        q.submit(i.to_bytes(4, "big"), i * 1e-3)     # 1 kHz: 20 datagrams overtake each held one
    out = q.pop_due(1e9)
    st = q.stats
    assert _within(st.held_back, n, 0.1)
    assert st.reordered == st.held_back              # each held datagram arrives after later ones
    ids = [int.from_bytes(b, "big") for b in out]
    assert sorted(ids) == list(range(n)) and ids != list(range(n))


def test_payload_bytes_are_never_modified() -> None:
    rng = random.Random(9)
    q = FaultQueue(LinkFaults(loss=0.3, latency_s=0.005, jitter_s=0.005, duplicate=0.3, reorder=0.2),
                   random.Random(1))
    sent = [rng.randbytes(rng.randint(0, 300)) + i.to_bytes(4, "big") for i in range(3000)]
    for i, d in enumerate(sent):
        q.submit(d, i * 1e-3)
    got = q.pop_due(1e9)
    known = set(sent)
    assert got and all(d in known for d in got)


def test_queue_is_bounded() -> None:
    q = FaultQueue(LinkFaults(latency_s=10.0), random.Random(0), max_queued=100)
    for _ in range(1000):
        q.submit(b"x", 0.0)
    assert len(q) == 100 and q.stats.overflow == 900


def test_bad_parameters_and_addresses_are_refused() -> None:
    for kw in ({"loss": 1.5}, {"duplicate": -0.1}, {"reorder": 2.0}, {"latency_s": -1.0},
               {"jitter_s": math.inf}):
        with pytest.raises(ValueError):
            LinkFaults(**kw)  # type: ignore[arg-type]
    assert parse_address("127.0.0.1:14540") == ("127.0.0.1", 14540)
    for bad in ("14540", ":1", "host:x", "host:70000"):
        with pytest.raises(ValueError):
            parse_address(bad)


# ---------------------------------------------------------------------------------------- real sockets
def _udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.01)
    return s


def _collect(sock: socket.socket, seconds: float) -> list[tuple[float, bytes, Any]]:
    out = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        try:
            data, addr = sock.recvfrom(65535)
        except TimeoutError:
            continue
        out.append((time.perf_counter(), data, addr))
    return out


class _Receiver(threading.Thread):
    """Receives (and timestamps on arrival) while the test sends."""

    def __init__(self, sock: socket.socket, seconds: float) -> None:
        super().__init__(daemon=True)
        self.sock, self.seconds = sock, seconds
        self.got: list[tuple[float, bytes, Any]] = []

    def run(self) -> None:
        self.got = _collect(self.sock, self.seconds)


def test_two_sockets_through_the_proxy_both_ways() -> None:
    """A 'companion' socket sends to the proxy, an 'autopilot' socket answers the proxy's upstream
    socket and a third ('radio') socket sends there too: faults both ways, the companion's address
    learnt, the radio passed through untouched, latency measured on the wire."""
    autopilot, companion, radio = _udp(), _udp(), _udp()
    lat = 0.03
    cfg = ProxyConfig(listen=("127.0.0.1", 0), target=autopilot.getsockname(),
                      up=LinkFaults(loss=0.2, latency_s=lat, duplicate=0.1),
                      down=LinkFaults(latency_s=lat, reorder=0.2, reorder_s=0.01), seed=4)
    with UdpFaultProxy(cfg) as proxy:
        n = 300
        t_sent: dict[bytes, float] = {}
        rx = _Receiver(autopilot, 1.0)
        rx.start()
        for i in range(n):
            d = b"up%05d" % i
            t_sent[d] = time.perf_counter()
            companion.sendto(d, proxy.listen_address)
            time.sleep(0.002)
        rx.join()
        got_up = rx.got
        assert proxy.peer == companion.getsockname()      # remembered where the companion is
        ups = [d for _, d, _ in got_up]
        assert set(ups) <= set(t_sent)                      # bytes unchanged
        assert {a for _, _, a in got_up} == {proxy.upstream_address}
        st = proxy.stats
        assert st.up.sent == n and st.up.lost > 0 and st.up.duplicated > 0
        assert len(ups) == n - st.up.lost + st.up.duplicated
        one_way = sorted(t - t_sent[d] for t, d, _ in got_up)
        assert one_way[0] >= lat - 0.002                    # never early
        assert one_way[len(one_way) // 2] < lat + 0.015     # and not much late on an idle box

        for i in range(200):
            autopilot.sendto(b"dn%05d" % i, proxy.upstream_address)
            time.sleep(0.001)
        for i in range(20):
            radio.sendto(b"radio%03d" % i, proxy.upstream_address)
        got_dn = _collect(companion, 0.3)
        dn = [d for _, d, _ in got_dn if d.startswith(b"dn")]
        rd = [d for _, d, _ in got_dn if d.startswith(b"radio")]
        assert sorted(dn) == [b"dn%05d" % i for i in range(200)]    # no loss configured downlink
        assert dn != sorted(dn) and proxy.stats.down.reordered > 0    # but reordered
        assert rd == [b"radio%03d" % i for i in range(20)]            # passthrough: untouched, in order
        assert proxy.stats.passthrough == 20 and proxy.stats.rx_from_autopilot == 200
    for s in (autopilot, companion, radio):
        s.close()


def test_sitl_proxy_command_forwards_and_reports_its_counters() -> None:
    autopilot, companion = _udp(), _udp()
    listen = _udp()
    port = listen.getsockname()[1]
    listen.close()
    cmd = [sys.executable, "-m", "sitl", "proxy", "--listen", f"127.0.0.1:{port}",
           "--to", f"127.0.0.1:{autopilot.getsockname()[1]}", "--loss", "0.5", "--duplicate", "0.5",
           "--latency-ms", "5", "--seed", "3", "--duration", "3"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("proxy ready")
        for i in range(200):
            companion.sendto(b"%d" % i, ("127.0.0.1", port))
        got = _collect(autopilot, 0.5)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    import json
    stats = json.loads(out.strip().splitlines()[-1])
    assert proc.returncode == 0, err
    assert stats["up"]["sent"] == 200 and _within(stats["up"]["lost"], 200, 0.5)
    assert stats["up"]["duplicated"] > 0 and len(got) == stats["up"]["delivered"]
    r = subprocess.run([sys.executable, "-m", "sitl", "proxy", "--listen", "nope", "--to", "127.0.0.1:1"],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "HOST:PORT" in r.stderr
    autopilot.close()
    companion.close()


# ---------------------------------------------------------------------------------------- real time
@pytest.mark.realtime
def test_realtime_landing_through_the_fault_proxy_ends_safely(tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """`sitl fly --realtime` with [faults] link_* keys inserts the proxy (its own process) between the
    companion and the SITL: 10 % loss, 20 ms latency and 5 % duplication both ways. Safe: on the roof, or
    aborted and climbing; never crashed, never on the ground, no NaN in the SITL's truth; and the proxy
    really lost and duplicated datagrams both ways."""
    from companion.guidance import GuidanceConfig
    from sitl.harness import realtime
    from sitl.scenario import load_scenario

    runs: list[Any] = []
    build = realtime.build_report
    monkeypatch.setattr(realtime, "build_report", lambda run: runs.append(run) or build(run))
    src = (ROOT / "config/scenarios/sim_a_straight.toml").read_text()
    src = src.replace("vision = true", "vision = false")      # the real-time landing flies DGPS only
    f = tmp_path / "sim_a_link_faults.toml"
    f.write_text(src + "\n[faults]\nlink_loss = 0.1\nlink_latency_s = 0.02\nlink_duplicate = 0.05\n")
    rep = realtime.fly_realtime(load_scenario(f), 1, GuidanceConfig())
    px = rep["link_proxy"]
    assert px["up"]["sent"] > 300 and px["down"]["sent"] > 1000, px
    for d in ("up", "down"):
        assert _within(px[d]["lost"], px[d]["sent"], 0.1, sigmas=5.0), px
        assert _within(px[d]["duplicated"], px[d]["sent"] - px[d]["lost"], 0.05, sigmas=5.0), px
    assert px["passthrough"] > 50                 # the platform radio's fixes, unfaulted
    assert rep["outcome"] in ("landed", "aborted"), (rep["outcome"], rep["end_reason"], rep["modes"],
                                                     rep["crash"])
    assert rep["end_reason"] not in ("crashed", "landed_on_ground", "sitl_exited")
    trace = runs[0].trace
    assert len(trace) > 500
    assert all(math.isfinite(c) for r in trace for c in (*r.vehicle_position_m, *r.vehicle_velocity_m_s,
                                                         r.roll_deg, r.pitch_deg))
    if rep["outcome"] == "landed":
        assert all(math.isfinite(v) for v in rep["touchdown"]["relative_position_m"])
    else:                                         # aborted: climbing (abort_climb_m) at the end
        z = [r.vehicle_position_m[2] for r in trace if r.t_s > trace[-1].t_s - 6.0]
        assert z[-1] > min(z) + 1.0, z[::25]
