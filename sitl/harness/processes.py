"""Processes and ports for the real-time runs: ``sitl run`` started on free loopback ports, and stopped."""

from __future__ import annotations

import socket
import subprocess
import sys

from companion.common.clock import WallClock


class ProcessError(RuntimeError):
    """A helper process did not start."""


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_sitl(
    scenario: str = "hover", seed: int = 0, extra: list[str] | None = None, timeout_s: float = 30.0
) -> tuple[subprocess.Popen[str], dict[str, int]]:
    """Start ``sitl run`` on free ports; returns the process and its ports once it says 'SITL ready'."""
    ports = {
        "api_bind_port": free_udp_port(),
        "api_port": free_udp_port(),
        "gcs_bind_port": free_udp_port(),
        "gcs_port": free_udp_port(),
    }
    cmd = [sys.executable, "-m", "sitl", "run", scenario, "--seed", str(seed)]
    for k, v in ports.items():
        cmd += ["--" + k.replace("_", "-"), str(v)]
    cmd += extra or []
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    clock = WallClock()
    t0 = clock.now()
    assert proc.stdout is not None
    while clock.now() - t0 < timeout_s:
        line = proc.stdout.readline()
        if line.startswith("SITL ready"):
            return proc, ports
        if proc.poll() is not None:
            err = proc.stderr.read() if proc.stderr else ""
            raise ProcessError(f"sitl exited with {proc.returncode}: {err.strip()}")
    proc.kill()
    raise ProcessError("sitl did not become ready")


def stop_process(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
