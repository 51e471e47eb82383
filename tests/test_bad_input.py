"""Bad input beyond MAVLink: garbage configs and scenarios, corrupt images and streams, malformed
control-socket requests. Each gives a clear error (ConfigError naming file and key; exit 2 with one
line; an error response) and nothing crashes or stops serving.

Complements tests/test_scenario.py, test_companion_config.py (hand-picked bad keys), test_capture.py
(corrupt frames in the queue source), test_detector.py (garbage arrays) and test_service_protocol.py
(bad request lines)."""

from __future__ import annotations

import io
import json
import random
import socket
import struct
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from companion.appconfig import load_app_config
from companion.common.configio import ConfigError
from companion.link.control import CLIENT_TIMEOUT_S, ControlServer, request
from companion.service.protocol import ProtocolError, encode_response, error, ok, parse_request
from sitl.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config/scenarios/sim_a_straight.toml"
COMPANION = ROOT / "config/companion.toml"


# -- configs and scenarios ---------------------------------------------------------------------------------

def _garbage_variants(src: bytes, seed: int, n: int) -> list[bytes]:
    """Truncations, random bytes, byte flips and line shuffles of a real file."""
    rng = random.Random(seed)
    out = [b"", b"\x00" * 64, bytes(rng.randrange(256) for _ in range(300)), b"x = " + b"[" * 3000,
           b'name = "x"\n' + b"[a]\n" * 50, b"\xef\xbb\xbf" + src, src.replace(b"=", b"==", 1)]
    lines = src.splitlines(keepends=True)
    for _ in range(n):
        k = rng.randrange(4)
        if k == 0:
            out.append(src[: rng.randrange(len(src))])
        elif k == 1:
            b = bytearray(src)
            for _ in range(rng.randint(1, 8)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            out.append(bytes(b))
        elif k == 2:
            ls = lines[:]
            rng.shuffle(ls)
            out.append(b"".join(ls))
        else:
            i = rng.randrange(len(lines))
            junk = bytes(rng.randrange(256) for _ in range(40))
            out.append(b"".join(lines[:i]) + junk + b"".join(lines[i:]))
    return out


@pytest.mark.parametrize("src, loader", [(SCENARIO, load_scenario), (COMPANION, load_app_config)],
                         ids=["scenario", "companion"])
def test_garbage_files_load_or_raise_config_error_naming_the_file(tmp_path: Path, src: Path, loader) -> None:
    n_err = 0
    for i, data in enumerate(_garbage_variants(src.read_bytes(), seed=7, n=150)):
        p = tmp_path / f"g{i}.toml"
        p.write_bytes(data)
        try:
            loader(p)
        except ConfigError as e:
            n_err += 1
            assert str(p) in str(e) and e.key and e.expected, str(e)
        # anything else (RecursionError, UnicodeDecodeError, KeyError...) fails the test
    assert n_err > 100


@pytest.mark.parametrize("text, key", [
    ('name = "x"\nduration_s = nan\n', "duration_s"),
    ('name = "x"\nduration_s = inf\n', "duration_s"),
    ('name = "x"\nduration_s = 1e400\n', "duration_s"),
    ('name = "x"\nduration_s = 99999999999999999999\n', "duration_s"),
    ('name = "x"\nduration_s = true\n', "duration_s"),
    ('name = "x"\n[vehicle]\nmass_kg = [1, 2]\n', "vehicle.mass_kg"),
    ('name = "x"\n[platform]\ninitial_position_m = [1, "a", 3]\n', "platform.initial_position_m"),
    ('name = "x"\n[platform]\ninitial_position_m = [nan, 0, 0]\n', "platform.initial_position_m"),
    ('name = 5\n', "name"),
    ('name = "x"\n[vehicle.sub]\nmass_kg = 1\n', "vehicle.sub"),
    ("x = " + "[" * 3000 + "\n", "(syntax)"),
])
def test_scenario_wrong_types_and_absurd_values(tmp_path: Path, text: str, key: str) -> None:
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    assert e.value.key == key and str(p) in str(e.value)


@pytest.mark.parametrize("text, key", [
    ("[link]\nautopilot_sysid = 1e9\n", "link.autopilot_sysid"),
    ("[link]\nautopilot_sysid = 300\n", "link.autopilot_sysid"),
    ('[link]\nautopilot_url = "udpin:0.0.0.0:99999"\n', "link.autopilot_url"),
    ('[link]\nautopilot_url = "udpin::"\n', "link.autopilot_url"),
    ("[link]\nsigning_key_file = 5\n", "link.signing_key_file"),
    ('[link]\nsigning_key_file = "/nonexistent/key"\n', "link.signing_key_file"),
    ("[mpc]\nh_min_s = nan\n", "mpc.h_min_s"),
    ("[service]\nsocket_mode = -1\n", "service.socket_mode"),
    ("[guidance]\nloop_rate_hz = inf\n", "guidance.loop_rate_hz"),
    ("link = 1\n", "link"),
])
def test_companion_config_wrong_types_and_absurd_values(tmp_path: Path, text: str, key: str) -> None:
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_app_config(p)
    assert e.value.key == key and str(p) in str(e.value)


@pytest.mark.parametrize("data", [b"x = " + b"[" * 3000, bytes(range(256)), b"\xff\xfe = 1\n", None],
                         ids=["deep", "binary", "bad-utf8", "directory"])
def test_clis_exit_2_with_one_line(tmp_path: Path, data: bytes | None,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    from companion.cli import main as companion_main
    from sitl.cli import main as sitl_main
    p = tmp_path / "bad.toml"
    if data is None:
        p.mkdir()
    else:
        p.write_bytes(data)
    for main, argv in ((sitl_main, ["fly", str(p)]), (companion_main, ["config", "check", str(p)])):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(p) in err[0] and "config error" in err[0], err


# -- corrupt images ----------------------------------------------------------------------------------------

def _png(width: int, height: int, payload: bytes = b"") -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(payload)) + \
        chunk(b"IEND", b"")


def test_detect_reports_corrupt_images_and_goes_on(tmp_path: Path) -> None:
    import cv2

    from companion.vision.detect_cli import detect_files
    img = np.full((120, 160, 3), 200, np.uint8)
    ok_png, ok_jpg = cv2.imencode(".png", img)[1].tobytes(), cv2.imencode(".jpg", img)[1].tobytes()
    files = {
        "zero.png": b"",
        "trunc.png": ok_png[: len(ok_png) // 2],
        "trunc.jpg": ok_jpg[: len(ok_jpg) // 3],
        "huge_empty.png": _png(65535, 1, b"\x00"),     # a valid header, no pixel data
        "garbage.jpg": b"\xff\xd8\xff" + bytes(random.Random(3).randrange(256) for _ in range(5000)),
        "good.png": ok_png,
    }
    paths = []
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
        paths.append(str(tmp_path / name))
    out, err = io.StringIO(), io.StringIO()
    rc = detect_files(paths, json=True, out=out, err=err)
    res = {Path(r["path"]).name: r for r in json.loads(out.getvalue())}
    assert rc == 1 and set(res) == set(files)
    for name in ("zero.png", "huge_empty.png", "trunc.png"):
        assert "error" in res[name], (name, res[name])
    assert res["good.png"].get("detections") == []


def test_detect_reports_an_image_header_with_huge_dimensions(tmp_path: Path) -> None:
    from companion.vision.detect_cli import detect_files
    p = tmp_path / "huge.png"
    p.write_bytes(_png(100_000, 100_000))          # header claims 10^10 pixels
    out = io.StringIO()
    assert detect_files([str(p)], json=True, out=out, err=io.StringIO()) == 1
    assert "error" in json.loads(out.getvalue())[0]


def test_capture_of_an_mjpeg_stream_that_sends_garbage_then_closes() -> None:
    from companion.camera.capture import Capture, CaptureStatus, SourceOpenError, open_source

    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    port = srv.getsockname()[1]
    stop = threading.Event()

    def serve() -> None:
        srv.settimeout(0.2)
        rng = random.Random(5)
        while not stop.is_set():
            try:
                c, _ = srv.accept()
            except TimeoutError:
                continue
            with c:
                try:
                    c.recv(4096)
                    c.sendall(b"HTTP/1.0 200 OK\r\n"
                              b"Content-Type: multipart/x-mixed-replace; boundary=frame\r\n\r\n")
                    for _ in range(5):
                        body = b"\xff\xd8\xff\xe0" + bytes(rng.randrange(256) for _ in range(2000))
                        c.sendall(b"--frame\r\nContent-Type: image/jpeg\r\n"
                                  b"Content-Length: 9999\r\n\r\n" + body)
                    c.sendall(bytes(rng.randrange(256) for _ in range(4000)))
                except OSError:
                    pass

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        try:
            src = open_source(f"http://127.0.0.1:{port}/stream.mjpg", timeout_s=2.0)
        except SourceOpenError as e:              # the clear error at open: fine
            assert str(port) in str(e)
            return
        cap = Capture(src, stall_periods=3)
        end = time.monotonic() + 3.0
        while time.monotonic() < end and cap.status not in (CaptureStatus.ENDED, CaptureStatus.FAILED,
                                                             CaptureStatus.STALLED):
            cap.latest()                          # never raises
            time.sleep(0.05)
        st = cap.status
        assert st in (CaptureStatus.ENDED, CaptureStatus.FAILED, CaptureStatus.STALLED), st
        assert cap.latest() is None or cap.latest().image.size > 0
        cap.close()
        assert cap.status is CaptureStatus.CLOSED
    finally:
        stop.set()
        th.join(timeout=2)
        srv.close()


# -- the control socket ------------------------------------------------------------------------------------

def _handler(line: bytes) -> bytes:
    """What ``companion run`` answers (companion.service.runner.handle_line) with a stub service."""
    try:
        req = parse_request(line)
    except ProtocolError as e:
        return encode_response(error(None, str(e)))
    if req.command == "land":
        raise RuntimeError("service bug")         # a handler failure must not stop the server
    return encode_response(ok(req, "ok", {"mode": "idle"}))


class Served:
    """A ControlServer polled from a thread with a controllable 'now' (s)."""

    def __init__(self, path: Path) -> None:
        self.server = ControlServer(path)
        self.path = path
        self.now = 0.0
        self.errors: list[BaseException] = []
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._loop, daemon=True)
        self._th.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.server.poll(_handler, self.now)
            except BaseException as e:  # noqa: BLE001 - recorded, the test fails on it
                self.errors.append(e)
                return
            time.sleep(0.002)

    def close(self) -> None:
        self._stop.set()
        self._th.join(timeout=2)
        self.server.close()


@pytest.fixture
def served(tmp_path: Path):
    s = Served(tmp_path / "control.sock")
    yield s
    s.close()
    assert not s.errors, s.errors


def _ask(path: Path, line: bytes) -> dict:
    return json.loads(request(path, line, timeout_s=5.0))


def test_malformed_requests_get_an_error_and_the_server_keeps_serving(served: Served) -> None:
    bad = [b"not json", b"\x00\x01\x02\xff" * 50, b'{"command": "fly"}', b'{"command": 5}',
           b'{"command": "status", "id": {"a": 1}}', b"[" * 4000, b'{"command": "status", "id": 1e400}',
           b'"just a string"', b"{" + b" " * 3000 + b"}", b'{"command": "land"}']
    for line in bad:
        r = _ask(served.path, line)
        assert r["ok"] is False and r["error"], (line[:40], r)
    assert _ask(served.path, b'{"command": "status", "id": 7}') == {
        "ok": True, "command": "status", "message": "ok", "status": {"mode": "idle"}, "id": 7}


def test_huge_line_is_refused_and_the_server_keeps_serving(served: Served) -> None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(5.0)
        s.connect(str(served.path))
        try:
            s.sendall(b"x" * (2 * 2**20))           # 2 MiB, no newline
        except OSError:
            pass                                    # the server may close on us mid-send
        data = b""
        try:
            while not data.endswith(b"\n"):
                chunk = s.recv(65536)
                if not chunk:
                    break
                data += chunk
        except OSError:
            data = b""
    if data:
        assert json.loads(data)["ok"] is False
    assert _ask(served.path, b'{"command": "status"}')["ok"] is True


def test_many_connections_at_once_and_silent_clients(served: Served) -> None:
    silent = []
    for _ in range(20):                             # connect and never send
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(served.path))
        silent.append(s)
    results: list[dict] = []
    errors: list[BaseException] = []

    def one(i: int) -> None:
        try:
            results.append(_ask(served.path, b'{"command": "status", "id": %d}' % i))
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(100)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=10)
    assert not errors and len(results) == 100 and all(r["ok"] for r in results)
    assert sorted(r["id"] for r in results) == list(range(100))
    served.now += CLIENT_TIMEOUT_S + 1.0           # the silent ones time out and are dropped
    for s in silent:
        s.settimeout(5.0)
        assert s.recv(10) == b""                   # closed by the server, no answer
        s.close()
    assert _ask(served.path, b'{"command": "status"}')["ok"] is True


def test_a_connection_flood_is_capped_and_queued_not_reset(served: Served) -> None:
    from companion.link.control import MAX_CLIENTS
    flood = []
    for _ in range(MAX_CLIENTS + 10):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(served.path))                   # blocking: waits while the queue is full
        s.settimeout(5.0)
        flood.append(s)
    end = time.monotonic() + 5.0
    while served.server.deferred == 0 and time.monotonic() < end:
        time.sleep(0.01)
    assert served.server.deferred > 0
    assert len(served.server._clients) == MAX_CLIENTS  # held; the other 10 wait in the listen queue
    answer: list[dict] = []
    asker = threading.Thread(target=lambda: answer.append(_ask(served.path, b'{"command": "status"}')))
    asker.start()                                     # queued behind the flood, not refused
    time.sleep(0.2)
    assert not answer
    served.now += CLIENT_TIMEOUT_S + 1.0              # the flood times out; the queue drains
    asker.join(timeout=5.0)
    assert answer and answer[0]["ok"] is True
    time.sleep(0.1)
    served.now += CLIENT_TIMEOUT_S + 1.0              # ...and the ten it queued time out in turn
    for s in flood:
        assert s.recv(10) == b""                      # every flood connection closed, none answered
        s.close()
    assert _ask(served.path, b'{"command": "status"}')["ok"] is True
