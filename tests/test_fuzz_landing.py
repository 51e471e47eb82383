"""Fuzz both MAVLink endpoints during a lockstep landing (Sim A, seed 1).

More than 100,000 datagrams go into EACH endpoint over the flight — the SITL's API link input and the
companion's link input — on top of the real traffic: random bytes, fake MAVLink 1/2 headers, truncated,
bit-flipped, bad-CRC and wrong-length copies of real frames, several frames and garbage in one datagram,
oversized datagrams, valid frames of absurd content (NaN/inf/1e30 setpoints, unknown or absurd commands,
FOLLOW_TARGET/LOCAL_POSITION_NED/HOME_POSITION/ATTITUDE with NaN or out-of-range values, undefined
PX4 modes, clocks 1000 years ahead), and floods of 5,000 datagrams in one poll.

Everything absurd here is recognisable as absurd by its receiver; a *plausible* forged message (a
disarm, a believable platform position) can only be told apart by MAVLink signing (tests/test_signing.py).

Asserts: nothing raises, no handler error, the landing succeeds within the scenario's limits and flies
exactly like the same flight without fuzz (same mode changes, same touchdown time), the garbage is
counted, queues stay at their bounds, and memory stays bounded: the tracemalloc peak over a 1 s window
with a flood below TRACEMALLOC_PEAK_MAX_B, the RSS growth over the whole flight below RSS_GROWTH_MAX_B.
"""

from __future__ import annotations

import math
import os
import random
import tracemalloc
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.link import px4  # noqa: E402
from companion.runloop import FlightEnd
from sitl.harness.lockstep import LockstepLanding  # noqa: E402
from sitl.harness.report import build_report  # noqa: E402
from sitl.node import POLL_EVERY  # noqa: E402
from sitl.scenario import load_scenario  # noqa: E402
from sitl.simulation import PHYSICS_RATE_HZ  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config/scenarios/sim_a_straight.toml"
N_PER_ENDPOINT = 100_000
EXPECTED_FLIGHT_S = 10.0          # a little under the real ~12.4 s: the corpus is used up before touchdown
FLOOD_SIZE = 5_000
FLOODS = 6
# memory: tracemalloc (Python allocations) over a window of the flight around one flood — tracemalloc
# slows this allocation-heavy loop ~15x, so not over the whole flight — and the process RSS sampled at
# every SITL poll over the whole flight (the corpus is allocated before either is measured)
TRACE_WINDOW_S = (5.5, 6.5)
TRACEMALLOC_PEAK_MAX_B = 16 * 2**20
RSS_GROWTH_MAX_B = 64 * 2**20
NAN, INF = math.nan, math.inf
ABSURD = (NAN, INF, -INF, 1e30, -1e30, 3e38, -5e6, 2e4)
NAN3, NAN4 = [NAN] * 3, [NAN] * 4
HOME_LAT, HOME_LON = 473977420, 85455940
HANDLED_COMMANDS = {20, 21, 22, 176, 400, 510, 511, 512, 520, 519}


def _packer(sysid: int, compid: int) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _pack(mav: mavlink.MAVLink, msg) -> bytes:
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return data


def _absurd(rng: random.Random, n: int) -> list[float]:
    return [rng.choice(ABSURD) for _ in range(n)]


def _sitl_pools(rng: random.Random) -> tuple[list[bytes], list[bytes]]:
    """(real frames as the companion sends them, for mutation; valid frames of absurd content)."""
    comp = _packer(1, 191)
    real = [
        _pack(comp, mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)),
        _pack(comp, mavlink.MAVLink_set_position_target_local_ned_message(
            1000, 1, 1, 1, 2048, 1.0, 2.0, -3.0, 0.5, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)),
        _pack(comp, mavlink.MAVLink_command_long_message(1, 1, 511, 0, 32, 20000, 0, 0, 0, 0, 0)),
        _pack(comp, mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)),
        _pack(comp, mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)),
    ]
    absurd: list[bytes] = []
    senders = [comp, _packer(255, 190), _packer(1, 1), _packer(77, 3)]
    for _ in range(3000):
        s = rng.choice(senders)
        k = rng.randrange(12)
        if k <= 2:       # setpoints: every field absurd (NaN = "not set", so never a usable setpoint)
            v = _absurd(rng, 10)
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                rng.randrange(2**32), 1, rng.choice((0, 1)), rng.choice((1, 1, 1, 8, 9, 200)),
                rng.choice((0, 2048, 3072, 0xFFFF)), *v, 0.0)
        elif k == 3:     # unknown commands
            ids = [c for c in (rng.randrange(65536) for _ in range(4)) if c not in HANDLED_COMMANDS]
            cmd = rng.choice(ids or [31000])
            msg = mavlink.MAVLink_command_long_message(1, 1, cmd, rng.randrange(256), *_absurd(rng, 7))
        elif k == 4:     # known commands with absurd parameters
            cmd = rng.choice((400, 176, 22, 511, 512, 510))
            p = _absurd(rng, 7)
            if cmd == 400:
                p[1] = 0.0 if p[0] != p[0] else p[1]     # never a valid force-disarm (param1 stays absurd)
            if cmd == 22:                               # NaN altitude means "default": not absurd
                p[6] = rng.choice(ABSURD[1:])
            if cmd == 176:
                p[0] = rng.choice((NAN, 1.0, 1e30))
                p[1] = rng.choice((NAN, 1e30, 200.0, -3.0))
            msg = mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p)
        elif k == 5:
            msg = mavlink.MAVLink_command_int_message(1, 1, 6, rng.choice((31000, 60000, 1)), 0, 0,
                                                      *_absurd(rng, 4), rng.randrange(-2**31, 2**31),
                                                      rng.randrange(-2**31, 2**31), rng.choice(ABSURD))
        elif k == 6:     # undefined PX4 modes
            msg = mavlink.MAVLink_set_mode_message(1, rng.choice((1, 0, 255)),
                                                   (rng.randrange(9, 256) << 16) | (rng.randrange(256) << 24))
        elif k == 7:     # parameters: unknown names, real names with non-finite / out-of-range values
            name = rng.choice((b"MPC_XY_VEL_MAX", b"COM_OF_LOSS_T", b"MAV_SYS_ID", b"NOPE_NOT_REAL",
                               bytes(rng.randrange(32, 127) for _ in range(16))))
            msg = mavlink.MAVLink_param_set_message(1, 1, name, rng.choice((NAN, INF, 1e30, -1e30)),
                                                    rng.randrange(12))
        elif k == 8:
            msg = mavlink.MAVLink_param_request_read_message(1, 1, b"X" * 16, rng.choice((30000, 32767, -5)))
        elif k == 9:
            msg = mavlink.MAVLink_file_transfer_protocol_message(
                0, 1, 1, [rng.randrange(256) for _ in range(251)])
        elif k == 10:
            msg = mavlink.MAVLink_timesync_message(rng.randrange(-2**63, 2**63), rng.randrange(-2**63, 2**63))
        else:
            msg = mavlink.MAVLink_ping_message(rng.randrange(2**64), rng.randrange(2**32), 0, 0)
        absurd.append(_pack(s, msg))
    return real, absurd


def _companion_pools(rng: random.Random) -> tuple[list[bytes], list[bytes]]:
    ap, radio, gimbal = _packer(1, 1), _packer(200, 158), _packer(1, 154)
    real = [
        _pack(ap, mavlink.MAVLink_heartbeat_message(2, 12, 1 | 128, px4.custom_mode("OFFBOARD"), 4, 3)),
        _pack(ap, mavlink.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.0)),
        _pack(ap, mavlink.MAVLink_attitude_message(1000, 0.01, 0.02, 0.3, 0.0, 0.0, 0.0)),
        _pack(radio, mavlink.MAVLink_follow_target_message(
            1000, 3, HOME_LAT, HOME_LON, 488.0, [5.0, 0.0, 0.0], NAN3, NAN4, NAN3, NAN3, 0)),
    ]
    absurd: list[bytes] = []
    for _ in range(3000):
        k = rng.randrange(11)
        if k <= 1:       # LOCAL_POSITION_NED with at least one absurd field
            v = [rng.uniform(-5, 5) for _ in range(6)]
            for i in rng.sample(range(6), rng.randint(1, 6)):
                v[i] = rng.choice(ABSURD)
            msg = mavlink.MAVLink_local_position_ned_message(rng.randrange(2**32), *v)
            absurd.append(_pack(ap, msg))
        elif k == 2:
            v = [rng.uniform(-0.3, 0.3) for _ in range(3)]
            v[rng.randrange(3)] = rng.choice(ABSURD[:6])
            absurd.append(_pack(ap, mavlink.MAVLink_attitude_message(rng.randrange(2**32), *v, 0, 0, 0)))
        elif k == 3:     # HEARTBEAT claiming an undefined mode, or without the custom-mode flag
            cm = (rng.randrange(9, 256) << 16) | (rng.randrange(256) << 24)
            base = rng.choice((1 | 128, 1, 128, 0))
            if base & 1:
                msg = mavlink.MAVLink_heartbeat_message(2, 12, base, cm, rng.randrange(256), 3)
            else:
                msg = mavlink.MAVLink_heartbeat_message(2, 12, base, px4.custom_mode("AUTO.LOITER"), 4, 3)
            absurd.append(_pack(ap, msg))
        elif k <= 6:     # FOLLOW_TARGET with one absurd field
            lat, lon = HOME_LAT + rng.randrange(-3000, 3000), HOME_LON + rng.randrange(-3000, 3000)
            alt = 488.0
            vel = [rng.uniform(-5, 5), rng.uniform(-5, 5), 0.0]
            ts = None
            what = rng.randrange(6)
            if what == 0:
                alt = rng.choice((NAN, INF, -INF))
            elif what == 1:
                vel[rng.randrange(3)] = rng.choice(ABSURD[:6])
            elif what == 2:
                lat = rng.choice((1, -1)) * rng.randrange(900_000_001, 2**31)
            elif what == 3:
                lon = rng.choice((1, -1)) * rng.randrange(1_800_000_001, 2**31)
            elif what == 4:
                lat = HOME_LAT + rng.choice((1, -1)) * rng.randrange(1_000_000, 50_000_000)   # 11 km+ away
            else:
                ts = rng.randrange(2**33, 2**64)                                             # far future
            msg = mavlink.MAVLink_follow_target_message(
                rng.randrange(2**32) if ts is None else ts, 3, lat, lon, alt, vel, NAN3, NAN4, NAN3, NAN3, 0)
            absurd.append(_pack(radio, msg))
        elif k == 7:
            msg = mavlink.MAVLink_home_position_message(
                rng.choice((1, -1)) * rng.randrange(900_000_001, 2**31), rng.randrange(-2**31, 2**31),
                rng.randrange(-2**31, 2**31), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            absurd.append(_pack(ap, msg))
        elif k == 8:
            absurd.append(_pack(ap, mavlink.MAVLink_extended_sys_state_message(0, rng.randrange(5, 256))))
        elif k == 9:     # commands to the companion: unknown ids (bounded queue, nobody acts on them)
            absurd.append(_pack(_packer(255, 190), mavlink.MAVLink_command_long_message(
                1, 191, rng.randrange(30000, 65536), 0, *_absurd(rng, 7))))
        else:            # gimbal status with a non-unit / NaN quaternion
            q = [rng.choice((NAN, 1e30, 0.0, 2.0)) for _ in range(4)]
            absurd.append(_pack(gimbal, mavlink.MAVLink_gimbal_device_attitude_status_message(
                1, 191, rng.randrange(2**32), 0, q, NAN, NAN, NAN, 0, NAN, NAN, 0)))
    return real, absurd


def _bad_crc(frame: bytes, rng: random.Random) -> bytes:
    b = bytearray(frame)
    b[-1] ^= rng.randrange(1, 256)
    return bytes(b)


def make_corpus(seed: int, real: list[bytes], absurd: list[bytes], n: int) -> list[bytes]:
    """n fuzz datagrams: each a random mix of garbage, broken real frames and absurd valid frames."""
    rng = random.Random(seed)
    nrng = np.random.default_rng(seed)
    blob = nrng.integers(0, 256, size=n * 160, dtype=np.uint8).tobytes()   # random bytes to cut from
    out: list[bytes] = []
    pos = 0

    def rnd(k: int) -> bytes:
        nonlocal pos
        if pos + k > len(blob):
            pos = 0
        b = blob[pos:pos + k]
        pos += k
        return b

    for _ in range(n):
        kind = rng.randrange(20)
        frame = rng.choice(real)
        if kind <= 2:
            d = rnd(rng.randrange(0, 300))
        elif kind == 3:
            d = b"\xfd" + rnd(rng.randrange(0, 280))                  # MAVLink 2 magic, random rest
        elif kind == 4:
            d = b"\xfe" + rnd(rng.randrange(0, 270))                  # MAVLink 1 magic, random rest
        elif kind == 5:
            d = frame[: rng.randrange(1, len(frame))]                 # truncated
        elif kind == 6:
            d = _bad_crc(frame, rng)
        elif kind == 7:
            b = bytearray(frame)
            for _ in range(rng.randint(1, 3)):                        # bit flips (CRC-16 catches <= 3)
                i = rng.randrange(1, len(b))
                b[i] ^= 1 << rng.randrange(8)
            d = bytes(b)
        elif kind == 8:
            b = bytearray(frame)
            b[1] = (b[1] + rng.randrange(1, 256)) % 256               # wrong payload length
            d = bytes(b)
        elif kind == 9:
            d = _bad_crc(frame, rng) + rnd(rng.randrange(1, 40))      # broken frame + trailing junk
        elif kind == 10:      # several things in one datagram (a real frame only ever with a broken CRC:
            # an intact copy of a real setpoint or position would be a forgery only signing can stop)
            d = b"".join(rng.choice((rnd(rng.randrange(1, 50)), rng.choice(absurd), _bad_crc(frame, rng)))
                         for _ in range(rng.randint(2, 6)))
        elif kind == 11 and rng.random() < 0.02:
            d = rnd(rng.randrange(2000, 65000))                       # oversized
        else:
            d = rng.choice(absurd)                                    # valid frame, absurd content
        out.append(d)
    return out


def _rss_b() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class MemoryProbe:
    """Called at every SITL poll: samples the RSS, runs tracemalloc over TRACE_WINDOW_S of sim time."""

    def __init__(self, now_s) -> None:  # type: ignore[no-untyped-def]
        self.now_s = now_s
        self.rss0 = self.rss_peak = _rss_b()
        self.trace_base: int | None = None
        self.trace_peak = 0
        self.traced = False

    def __call__(self) -> None:
        self.rss_peak = max(self.rss_peak, _rss_b())
        t = self.now_s()
        if not self.traced and self.trace_base is None and t >= TRACE_WINDOW_S[0]:
            tracemalloc.start()
            self.trace_base = tracemalloc.get_traced_memory()[0]
        elif self.trace_base is not None and t >= TRACE_WINDOW_S[1]:
            self.stop()

    def stop(self) -> None:
        if self.trace_base is not None:
            self.trace_peak = tracemalloc.get_traced_memory()[1] - self.trace_base
            tracemalloc.stop()
            self.trace_base, self.traced = None, True


class Injector:
    """Wraps a transport: every ``recv`` adds the next ``per_call`` fuzz datagrams around the real ones,
    and at the flood calls ``FLOOD_SIZE`` more."""

    def __init__(self, inner, corpus: list[bytes], per_call: int, flood_calls: set[int],
                 flood: list[bytes], probe=None) -> None:  # type: ignore[no-untyped-def]
        self.inner, self.corpus, self.per_call, self.probe = inner, corpus, per_call, probe
        self.flood_calls, self.flood = flood_calls, flood
        self.calls = self.injected = self.floods = 0
        self.flood_t: list[float] = []
        self._pos = 0
        self.max_batch = 0

    def send(self, data: bytes) -> None:
        self.inner.send(data)

    def recv(self) -> list[bytes]:
        if self.probe is not None:
            self.probe()
        real = self.inner.recv()
        chunk = self.corpus[self._pos:self._pos + self.per_call]
        self._pos += len(chunk)
        if self.calls in self.flood_calls:
            chunk = chunk + self.flood
            self.floods += 1
            if self.probe is not None:
                self.flood_t.append(round(self.probe.now_s(), 3))
        self.calls += 1
        self.injected += len(chunk)
        self.max_batch = max(self.max_batch, len(chunk) + len(real))
        half = len(chunk) // 2
        return chunk[:half] + real + chunk[half:]

    def close(self) -> None:
        self.inner.close()


def _fly(fuzz: bool):  # type: ignore[no-untyped-def]
    sc = load_scenario(SCENARIO)
    L = LockstepLanding(sc, seed=1, vision=False)
    ep = L.node.endpoints[0]
    inj_sitl = inj_comp = probe = None
    if fuzz:
        rng = random.Random(6)
        s_real, s_absurd = _sitl_pools(rng)
        c_real, c_absurd = _companion_pools(rng)
        s_corpus = make_corpus(61, s_real, s_absurd, N_PER_ENDPOINT)
        c_corpus = make_corpus(62, c_real, c_absurd, N_PER_ENDPOINT)
        s_flood = make_corpus(63, s_real, s_absurd, FLOOD_SIZE)
        c_flood = make_corpus(64, c_real, c_absurd, FLOOD_SIZE)
        sitl_polls = int(EXPECTED_FLIGHT_S * PHYSICS_RATE_HZ / POLL_EVERY)   # the endpoint's service rate
        comp_polls = int(EXPECTED_FLIGHT_S * L.config.loop_rate_hz)
        probe = MemoryProbe(lambda: L.sim.t_s)
        inj_sitl = Injector(ep.transport, s_corpus, math.ceil(N_PER_ENDPOINT / sitl_polls),
                            {int(sitl_polls * (i + 0.5) / FLOODS) for i in range(FLOODS)}, s_flood, probe)
        inj_comp = Injector(L.link.transport, c_corpus, math.ceil(N_PER_ENDPOINT / comp_polls),
                            {int(comp_polls * (i + 0.5) / FLOODS) for i in range(FLOODS)}, c_flood)
        ep.transport = inj_sitl
        L.link.transport = inj_comp
    try:
        run = L.run()
    finally:
        if probe is not None:
            probe.stop()
    return L, run, probe, inj_sitl, inj_comp


def test_fuzz_both_endpoints_during_a_landing() -> None:
    clean, clean_run, _, _, _ = _fly(fuzz=False)
    assert clean_run.end is FlightEnd.TOUCHDOWN
    L, run, probe, inj_sitl, inj_comp = _fly(fuzz=True)
    rep = build_report(run)
    ep, link = L.node.endpoints[0], L.link
    st, ls = ep.stats, link.stats
    print(f"\nfuzz: SITL API link {inj_sitl.injected} datagrams ({inj_sitl.floods} floods of {FLOOD_SIZE}), "
          f"companion link {inj_comp.injected} ({inj_comp.floods} floods); SITL malformed {st.rx_malformed}, "
          f"unknown {st.rx_unknown}, unhandled {st.rx_unhandled}, not for us {st.rx_not_for_us}, setpoints "
          f"rejected {st.setpoints_rejected} {st.reject_reasons}, empty {st.setpoints_empty}, commands "
          f"{st.commands} (unsupported {st.commands_unsupported}), params rejected {st.params_rejected}, "
          f"handler errors {st.handler_errors}; companion bad {ls.rx_bad}, implausible {ls.rx_implausible}, "
          f"messages {ls.rx_messages}; landing {run.end} at {run.end_t_s:.2f} s (clean "
          f"{clean_run.end_t_s:.2f} s), success {rep['success']}; tracemalloc peak "
          f"{probe.trace_peak / 2**20:.2f} MiB in "
          f"{TRACE_WINDOW_S} s (flood at {inj_sitl.flood_t}), RSS growth "
          f"{(probe.rss_peak - probe.rss0) / 2**20:.1f} MiB")
    # every datagram went in, more than 100,000 per endpoint
    assert inj_sitl.injected >= N_PER_ENDPOINT and inj_comp.injected >= N_PER_ENDPOINT
    assert inj_sitl.floods == FLOODS and inj_comp.floods == FLOODS
    # the landing still succeeds, within the scenario's limits
    assert run.end is FlightEnd.TOUCHDOWN and rep["success"], rep.get("failures")
    assert run.end_t_s == clean_run.end_t_s          # the fuzz changed nothing of the flight
    # garbage was seen and counted; nothing reached the handlers as an exception
    assert st.rx_malformed > 10_000 and st.setpoints_rejected > 1000 and st.commands_unsupported > 100
    assert st.params_rejected > 100 and st.setpoints_accepted > 500
    assert st.handler_errors == 0
    assert ls.rx_bad > 10_000 and ls.rx_implausible > 1000
    # nothing absurd was acted on: the autopilot never left OFFBOARD/landing, the setpoint stayed sane
    modes = [c.mode.px4_name for c in L.sim.commander.mode_changes]
    assert modes == [c.mode.px4_name for c in clean.sim.commander.mode_changes], modes
    sp = L.sim.commander.current_setpoint
    assert sp is None or all(not math.isfinite(v) or abs(v) < 1e3 for v in sp.position_ned_m)
    # queues at their bounds, memory bounded
    for q in (link.platform_fixes, link.acks, link.statustexts, link.gimbal_status, link.incoming_commands):
        assert q.maxlen is not None and len(q) <= q.maxlen
    assert link.mav.buf_len() == 0 and not ep._pending_text
    assert probe.traced and any(TRACE_WINDOW_S[0] <= t <= TRACE_WINDOW_S[1] for t in inj_sitl.flood_t)
    assert 0 < probe.trace_peak <= TRACEMALLOC_PEAK_MAX_B
    assert probe.rss_peak - probe.rss0 <= RSS_GROWTH_MAX_B
