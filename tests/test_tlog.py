"""Flight .tlog files: QGC/MAVProxy format, read back by pymavlink (mavutil, mavlogdump.py)."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from companion.link.mavlink_link import MavlinkLink, mavlink  # noqa: E402
from companion.link.tlog import TlogTransport, read_tlog, split_packets  # noqa: E402


class Pipe:
    def __init__(self) -> None:
        self.inbox: list[bytes] = []
        self.sent: list[bytes] = []
        self.closed = False

    def send(self, data: bytes) -> None:
        self.sent.append(data)

    def recv(self) -> list[bytes]:
        out, self.inbox = self.inbox, []
        return out

    def close(self) -> None:
        self.closed = True


def _autopilot_packets() -> list[bytes]:
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [
        ap.heartbeat_encode(2, 12, 129, 6 << 16, 4),
        ap.local_position_ned_encode(1234, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
        ap.attitude_encode(1234, 0.01, -0.02, 1.5, 0, 0, 0),
    ]
    return [m.pack(ap) for m in msgs]


def test_split_packets_v1_v2_and_garbage() -> None:
    pk = _autopilot_packets()
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1 = ap.heartbeat_encode(2, 12, 0, 0, 4).pack(ap, force_mavlink1=True)
    assert v1[0] == 0xFE and split_packets(v1 + pk[1] + v1) == [v1, pk[1], v1]
    assert split_packets(b"".join(pk)) == pk
    assert split_packets(pk[0] + b"\x00\x01") == [pk[0], b"\x00\x01"]
    assert split_packets(b"") == []


def test_round_trip_both_directions_read_by_pymavlink(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    pipe = Pipe()
    t = [1_700_000_000.0]
    tl = TlogTransport(pipe, path, clock=lambda: t[0])
    link = MavlinkLink(tl)
    pk = _autopilot_packets()
    pipe.inbox = [pk[0] + pk[1], pk[2]]  # two packets in one datagram, one alone
    link.poll(0.0)  # rx 3 + our heartbeat out
    t[0] += 0.5
    link.send_setpoint(1234, (1.0, 2.0, -3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    tl.close()
    assert pipe.closed and tl.records == 5
    raw = path.read_bytes()
    assert struct.unpack(">Q", raw[:8])[0] == 1_700_000_000_000_000  # big-endian µs, then the packet
    assert raw[8] == 0xFD
    got = [(round(ts, 3), m.get_type(), m.get_srcComponent()) for ts, m in read_tlog(path)]
    assert got == [
        (1_700_000_000.0, "HEARTBEAT", 1),
        (1_700_000_000.0, "LOCAL_POSITION_NED", 1),
        (1_700_000_000.0, "ATTITUDE", 1),
        (1_700_000_000.0, "HEARTBEAT", 191),
        (1_700_000_000.5, "SET_POSITION_TARGET_LOCAL_NED", 191),
    ]
    conn = mavutil.mavlink_connection(str(path))
    m = conn.recv_match(type="LOCAL_POSITION_NED")
    assert m.x == 1.0 and abs(m._timestamp - 1_700_000_000.0) < 1e-6
    assert link.snapshot.position_ned_m == (1.0, 2.0, -3.0)


def test_mavlogdump_reads_it(tmp_path: Path) -> None:
    path = tmp_path / "f.tlog"
    pipe = Pipe()
    tl = TlogTransport(pipe, path)
    pipe.inbox = _autopilot_packets()
    tl.recv()
    tl.close()
    dump = Path(sys.executable).parent / "mavlogdump.py"
    out = subprocess.run(
        [sys.executable, str(dump), "--types", "LOCAL_POSITION_NED", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "LOCAL_POSITION_NED" in out.stdout and "x : 1.0" in out.stdout


def test_start_stop_switches_files_and_unwritable_never_breaks_the_link(tmp_path: Path) -> None:
    pipe = Pipe()
    tl = TlogTransport(pipe)
    tl.send(b"\xfd")  # not recording: passes through
    assert not tl.recording and pipe.sent == [b"\xfd"]
    tl.start(tmp_path / "a" / "1.tlog")
    tl.send(_autopilot_packets()[0])
    tl.start(tmp_path / "a" / "2.tlog")
    tl.send(_autopilot_packets()[0])
    tl.stop()
    assert (tmp_path / "a/1.tlog").stat().st_size == (tmp_path / "a/2.tlog").stat().st_size > 8
    blocker = tmp_path / "file"
    blocker.write_text("x")
    tl.start(blocker / "x.tlog")  # parent is a file: cannot write
    tl.send(b"\xfd\x00")
    assert tl.write_errors == 1 and pipe.sent[-1] == b"\xfd\x00"
