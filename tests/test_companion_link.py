"""The companion's MAVLink adapter: URLs, garbage in never crashes, nothing non-finite goes out."""

from __future__ import annotations

import math
import os
import random

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.guidance import GuidanceConfig, make_guidance  # noqa: E402
from companion.link import px4  # noqa: E402
from companion.link.mavlink_link import MavlinkLink  # noqa: E402
from companion.link.transport import LinkUrlError, parse_url  # noqa: E402


class Loop:
    """In-memory transport: what we send is recorded, what is queued is received."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.inbox: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)

    def recv(self) -> list[bytes]:
        out, self.inbox = self.inbox, []
        return out

    def close(self) -> None:
        pass


class _Buf:
    def __init__(self) -> None:
        self.data: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.data.append(bytes(b))


def autopilot() -> tuple[mavlink.MAVLink, _Buf]:
    buf = _Buf()
    return mavlink.MAVLink(buf, srcSystem=1, srcComponent=1), buf


def decode_all(datagrams: list[bytes]) -> list[object]:
    m = mavlink.MAVLink(None)
    out = []
    for d in datagrams:
        out.extend(m.parse_buffer(d) or [])
    return out


@pytest.mark.parametrize("url, expected", [
    ("udpin:0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
    ("udpin://127.0.0.1:14540", ("udpin", "127.0.0.1", 14540)),
    ("udpout:10.0.0.2:14550", ("udpout", "10.0.0.2", 14550)),
])
def test_parse_url(url: str, expected: tuple[str, str, int]) -> None:
    assert parse_url(url) == expected


@pytest.mark.parametrize("url", ["tcp:1.2.3.4:5", "udpin:host:notaport", "udpin::14540", "udpout:1.2.3.4:0"])
def test_bad_urls_are_clear_errors(url: str) -> None:
    with pytest.raises(LinkUrlError, match="URL"):
        parse_url(url)


def test_px4_mode_names_round_trip() -> None:
    for name in ("POSCTL", "OFFBOARD", "AUTO.LOITER", "AUTO.LAND", "AUTO.TAKEOFF"):
        assert px4.decode(px4.custom_mode(name)) == name
    assert px4.custom_mode("AUTO.LOITER") == 50593792 and px4.custom_mode("OFFBOARD") == 393216


def test_garbage_in_never_raises_and_is_counted() -> None:
    t = Loop()
    link = MavlinkLink(t)
    ap, buf = autopilot()
    rng = random.Random(5)
    ap.heartbeat_send(2, 12, 1 | 128, px4.custom_mode("OFFBOARD"), 4)
    good = buf.data[-1]
    for i in range(3000):
        kind = i % 4
        if kind == 0:
            t.inbox.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))))
        elif kind == 1:
            t.inbox.append(good[: rng.randint(1, len(good) - 1)])
        elif kind == 2:
            b = bytearray(good)
            b[rng.randrange(len(b))] ^= 0xFF
            t.inbox.append(bytes(b))
        else:
            t.inbox.append(good)
        link.poll(i * 0.001)
    assert link.stats.rx_bad > 0
    assert link.snapshot.armed and link.snapshot.flight_mode == "OFFBOARD"


def test_non_finite_or_absurd_setpoints_are_never_sent() -> None:
    t = Loop()
    link = MavlinkLink(t)
    assert not link.send_setpoint(0, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not link.send_setpoint(0, (0.0, 0.0, 0.0), (math.inf, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not link.send_setpoint(0, (1e6, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not link.send_setpoint(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 500.0, 0.0))
    assert t.sent == [] and link.stats.setpoints_refused == 4
    assert link.send_setpoint(10, (1.0, 2.0, -3.0), (0.5, 0.0, 0.0), (0.1, 0.0, 0.0))
    (msg,) = decode_all(t.sent)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert msg.type_mask == 2048 | 1024              # pos + vel + acc, yaw and yaw rate ignored
    assert (msg.x, msg.y, msg.z, msg.vx, msg.afx) == pytest.approx((1.0, 2.0, -3.0, 0.5, 0.1))


def test_guidance_never_streams_a_bad_plan_sample() -> None:
    t = Loop()
    link = MavlinkLink(t)
    g = make_guidance(GuidanceConfig(), link)
    g._stream(0.0, ((1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    g._stream(1.0, ((math.nan, 2.0, 3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    g._stream(2.0, ((1.0, 2.0, 3.0), (99.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    msgs = decode_all(t.sent)
    assert len(msgs) == 3
    for m in msgs:
        vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz)
        assert all(math.isfinite(v) for v in vals)
        assert (m.x, m.y, m.z) == pytest.approx((2.0, 1.0, -3.0))   # ENU (1, 2, 3) -> NED
        assert abs(m.vx) < 20.0


def test_one_frame_with_less_latency_than_ever_does_not_move_the_clock_mapping() -> None:
    """A replayed or corrupted frame stamped 0.2 s 'ahead' (the fuzz test's real ATTITUDE / position frames
    that got through) is dropped and leaves the mapping alone: taking it shifted every later timestamp by
    0.2 s and the touchdown 0.43 m off. A run of such samples is a real change and is followed; a few ms
    of improvement is the ordinary least-latency refinement."""
    from companion.link.mavlink_link import LATENCY_CONFIRM_SAMPLES, _ClockMap, _Track

    c = _ClockMap()
    c.offset_s = 0.010
    assert c.track(0.008, 100) is _Track.TRACKED and c.offset_s == 0.008       # 2 ms less latency: taken
    assert c.track(-0.2, 100) is _Track.REJECTED and c.offset_s == 0.008       # one frame 0.2 s early
    assert c.track(0.012, 100) is _Track.TRACKED and c.offset_s == 0.008       # the run is broken
    for k in range(LATENCY_CONFIRM_SAMPLES - 1):
        assert c.track(-0.2 - 0.001 * k, 100) is _Track.REJECTED
    assert c.track(-0.19, 100) is _Track.TRACKED and c.offset_s == pytest.approx(-0.19)


def test_setpoints_sent_from_two_threads_come_out_whole_and_in_sequence() -> None:
    """Real time, the stream's thread sends setpoints while the loop polls and sends its own: the link's
    lock keeps each frame whole and the sequence numbers in the order the frames leave (and signed
    frames' timestamps rising)."""
    import threading

    from companion.link.signing import SigningConfig

    out = Loop()
    link = MavlinkLink(out, signing=SigningConfig(key=bytes(range(32)), link_id=1))
    n = 400

    def spam(x: float) -> None:
        for i in range(n):
            link.send_setpoint(i, (x, float(i), -5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    threads = [threading.Thread(target=spam, args=(float(k),)) for k in range(2)]
    for t in threads:
        t.start()
    for i in range(n):
        link.poll(float(i))                 # heartbeats, parser state, signing timestamps
        link.send_statustext(f"step {i}", 6)
    for t in threads:
        t.join()
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    msgs = [m for d in out.sent for m in (rx.parse_buffer(d) or [])]
    kinds = [m.get_type() for m in msgs]
    assert "BAD_DATA" not in kinds and kinds.count("SET_POSITION_TARGET_LOCAL_NED") == 2 * n
    seqs = [m.get_seq() for m in msgs]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    stamps = [int.from_bytes(bytes(m.get_msgbuf()[-12:-6]), "little") for m in msgs]
    assert all(m.get_msgbuf()[2] & 1 for m in msgs)                  # MAVLINK_IFLAG_SIGNED
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert link.stats.setpoints_sent == 2 * n


def test_a_velocity_setpoint_ignores_the_position_as_px4_reads_the_type_mask() -> None:
    import math as _m

    from sitl.mavlink.commands import parse_position_target

    out = Loop()
    link = MavlinkLink(out)
    assert link.send_setpoint(10, None, (1.0, 2.0, -0.5), (0.1, 0.2, 0.3))
    rx = mavlink.MAVLink(None)
    (m,) = [m for d in out.sent for m in (rx.parse_buffer(d) or [])
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert m.type_mask & 0b111 == 0b111 and not m.type_mask & 0b111111000
    sp = parse_position_target(m)
    assert not isinstance(sp, str)
    assert all(_m.isnan(x) for x in sp.position_ned_m)
    assert sp.velocity_ned_m_s == pytest.approx((1.0, 2.0, -0.5))
    assert sp.acceleration_ned_m_s2 == pytest.approx((0.1, 0.2, 0.3))
    assert not link.send_setpoint(11, None, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0))
