"""`companion run` as a process (no autopilot needed) and the mission CLI talking to it over its socket:
owner-only control socket, clear errors and exit codes, sd_notify READY/WATCHDOG/STOPPING, SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.link.control import request
from sitl.demo import cli
from sitl.harness.processes import free_udp_port


def companion(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cli("companion") + list(args), capture_output=True, text=True, timeout=timeout)


class Service:
    def __init__(self, tmp: Path) -> None:
        self.sock_path = Path(f"/tmp/cmp-{os.getpid()}-{free_udp_port()}.sock")  # short: AF_UNIX limit
        self.config = tmp / "c.toml"
        self.config.write_text(
            f'[link]\nautopilot_url = "udpin:127.0.0.1:{free_udp_port()}"\n'
            f"heartbeat_timeout_s = 0.5\nreconnect_interval_s = 0.5\n"
            f'[service]\ncontrol_socket = "{self.sock_path}"\nlog_dir = "{tmp}/logs"\n'
            f"watchdog_period_s = 0.2\n"
        )
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify_path = str(self.sock_path) + ".notify"
        self.notify.bind(self.notify_path)
        self.notify.settimeout(10.0)
        env = dict(os.environ, NOTIFY_SOCKET=self.notify_path)
        self.proc = subprocess.Popen(
            cli("companion") + ["run", "--config", str(self.config)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.messages: list[str] = []

    def recv_notify(self, until: str) -> str:
        while True:
            m = self.notify.recv(4096).decode()
            self.messages.append(m)
            if until in m:
                return m

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.notify.close()
        for p in (self.notify_path, str(self.sock_path)):
            if os.path.exists(p):
                os.unlink(p)


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    s = Service(tmp_path)
    try:
        s.recv_notify("READY=1")
        yield s
    finally:
        s.stop()


def test_mission_cli_against_a_service_without_autopilot(service: Service) -> None:
    cfg = str(service.config)
    st = service.sock_path.stat()
    assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o600  # owner-only
    out = companion("mission", "status", "--config", cfg)
    assert out.returncode == 0, out.stderr
    assert "mode        idle" in out.stdout and "link        DOWN" in out.stdout
    js = json.loads(companion("mission", "status", "--json", "--socket", str(service.sock_path)).stdout)
    assert js["mode"] == "idle" and js["link"]["connected"] is False and js["vision"] == "disabled"
    land = companion("mission", "land", "--config", cfg)
    assert (
        land.returncode == 1 and "land refused: cannot land: no heartbeat from the autopilot" in land.stderr
    )
    for action in ("abort", "hold"):
        r = companion("mission", action, "--config", cfg)
        assert r.returncode == 1 and "refused" in r.stderr, r.stderr
    bad = json.loads(request(service.sock_path, b'{"command": "fly"}'))
    assert bad["ok"] is False and "unknown command 'fly'" in bad["error"]
    bad = json.loads(request(service.sock_path, b"not json"))
    assert bad["ok"] is False and "not JSON" in bad["error"]
    # a second service on the same socket refuses to start
    second = companion("run", "--config", cfg, timeout=60)
    assert second.returncode == 1 and "another service is listening" in second.stdout
    # systemd: the watchdog is fed, status lines flow
    service.recv_notify("WATCHDOG=1")
    assert any(m.startswith("STATUS=") or "\nSTATUS=" in m for m in service.messages)
    # SIGTERM with nothing flying: immediate, clean exit, socket removed
    service.proc.send_signal(signal.SIGTERM)
    assert service.proc.wait(timeout=10) == 0
    service.recv_notify("STOPPING=1")
    out = service.proc.stdout.read() if service.proc.stdout else ""
    assert "companion ready" in out and "shutdown requested" in out and "service stopped" in out
    assert "reconnecting to the autopilot" in out  # no heartbeat: it keeps trying
    assert not service.sock_path.exists()


def test_no_service_is_a_clear_error(tmp_path: Path) -> None:
    out = companion("mission", "status", "--socket", str(tmp_path / "none.sock"))
    assert out.returncode == 3 and "no companion service at" in out.stderr
    stale = tmp_path / "stale.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(stale))
    s.close()  # a socket file nobody listens on
    out = companion("mission", "land", "--socket", str(stale))
    assert out.returncode == 3 and "stale socket" in out.stderr
    out = companion("mission", "fly")
    assert out.returncode == 2 and "invalid choice" in out.stderr


def test_sd_notify_outside_systemd_is_a_no_op() -> None:
    from companion.link import sdnotify

    assert sdnotify.notify("READY=1", env={}) is False
    assert sdnotify.watchdog_period_s({"WATCHDOG_USEC": "5000000"}) == 2.5
    assert sdnotify.watchdog_period_s({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "1"}) is None
    assert sdnotify.notify("READY=1", env={"NOTIFY_SOCKET": "/nonexistent/sock"}) is False
    t0 = time.monotonic()
    assert sdnotify.notify("X=1", env={"NOTIFY_SOCKET": "@companion-test-abstract"}) is False
    assert time.monotonic() - t0 < 1.0
