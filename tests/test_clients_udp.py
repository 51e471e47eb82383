"""Real UDP clients (MAVSDK, pymavlink) against the real SITL process (``python -m sitl run hover``).

Each test starts its own SITL on free ports, so the file can run under pytest-xdist.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

ROOT = Path(__file__).resolve().parents[1]
READY_TIMEOUT_S = 30.0
HOLD_CUSTOM_MODE = 50593792
OFFBOARD_CUSTOM_MODE = 393216
NAN = math.nan

pytestmark = pytest.mark.realtime


def _free_udp_ports(n: int) -> list[int]:
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


class SitlProcess:
    def __init__(self, scenario: str = "hover") -> None:
        self.api_bind, self.api, self.gcs_bind, self.gcs = _free_udp_ports(4)
        cmd = [sys.executable, "-m", "sitl", "run", scenario, "--api-bind-port", str(self.api_bind),
               "--api-port", str(self.api), "--gcs-bind-port", str(self.gcs_bind),
               "--gcs-port", str(self.gcs), "--platform-bind-port", "0"]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.lines: list[str] = []
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if not self._ready.wait(READY_TIMEOUT_S):
            self.stop()
            raise RuntimeError("SITL did not print 'SITL ready':\n" + "".join(self.lines[-40:]))

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith("SITL ready"):
                self._ready.set()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)

    def output(self) -> str:
        return "".join(self.lines[-60:])


@pytest.fixture
def sitl() -> Iterator[SitlProcess]:
    p = SitlProcess("hover")
    try:
        yield p
    finally:
        p.stop()
    assert p.proc.returncode in (0, -signal.SIGTERM), p.output()


# -- (a) MAVSDK ----------------------------------------------------------------------------------------

async def _first(gen, pred, timeout_s: float):
    async def _loop():
        async for item in gen:
            if pred(item):
                return item
        return None
    return await asyncio.wait_for(_loop(), timeout_s)


async def _mavsdk_flight(port: int) -> dict:
    from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    out: dict = {}
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        drone = await m.first_autopilot(timeout_s=15.0)
        assert drone is not None, "no autopilot discovered"
        out["autopilot"] = await drone.autopilot_type()
        assert out["autopilot"] == Autopilot.PX4
        tel, act, off = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone)
        health = await _first(tel.subscribe_health(), lambda h: h.is_armable and h.is_global_position_ok
                              and h.is_local_position_ok and h.is_home_position_ok, 20.0)
        out["health"] = health
        await act.set_takeoff_altitude(3.0)
        out["takeoff_alt"] = await act.get_takeoff_altitude()
        await act.arm()
        await _first(tel.subscribe_armed(), lambda a: a, 5.0)
        await act.takeoff()
        await _first(tel.subscribe_flight_mode(), lambda fm: fm == FlightMode.HOLD, 20.0)
        pos = await _first(tel.subscribe_position(), lambda p: abs(p.relative_altitude_m - 3.0) < 0.3, 10.0)
        out["takeoff_rel_alt"] = pos.relative_altitude_m
        target = (2.0, -1.5, -4.0)
        # MAVSDK's canonical sequence: one setpoint, then start() at once (OffboardError if refused)
        await off.set_position_ned(PositionNedYaw(*target, 0.0))
        await off.start()
        await _first(tel.subscribe_flight_mode(), lambda fm: fm == FlightMode.OFFBOARD, 5.0)
        pv = await _first(tel.subscribe_position_velocity_ned(),
                          lambda pv: math.dist((pv.position.north_m, pv.position.east_m, pv.position.down_m),
                                               target) < 0.2, 20.0)
        out["offboard_pos"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        await off.stop()
        await _first(tel.subscribe_flight_mode(), lambda fm: fm == FlightMode.HOLD, 5.0)
        await act.land()
        await _first(tel.subscribe_armed(), lambda a: not a, 30.0)
        out["landed_disarmed"] = True
    return out


def test_mavsdk_sees_px4_and_flies_offboard(sitl: SitlProcess) -> None:
    out = asyncio.run(asyncio.wait_for(_mavsdk_flight(sitl.api), 120.0))
    assert out["takeoff_alt"] == pytest.approx(3.0)
    assert out["takeoff_rel_alt"] == pytest.approx(3.0, abs=0.3)
    assert out["offboard_pos"] == pytest.approx((2.0, -1.5, -4.0), abs=0.2)
    assert out["landed_disarmed"]


async def _mavsdk_offboard_example(port: int) -> dict:
    """MAVSDK's examples/offboard_position_ned.py as it is written (arm on the ground, a first setpoint,
    start(), then fly), on the 4.x native API."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    out: dict = {}
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        drone = await m.first_autopilot(timeout_s=15.0)
        assert drone is not None, "no autopilot discovered"
        tel, act, off = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone)
        await _first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok,
                     20.0)
        await act.arm()
        await off.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.start()
        out["mode_after_start"] = await _first(tel.subscribe_flight_mode(),
                                               lambda fm: fm == FlightMode.OFFBOARD, 5.0)
        await off.set_position_ned(PositionNedYaw(0.0, 0.0, -5.0, 0.0))
        pv = await _first(tel.subscribe_position_velocity_ned(),
                          lambda pv: abs(pv.position.down_m + 5.0) < 0.2, 20.0)
        out["offboard_pos"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        await off.set_position_ned(PositionNedYaw(5.0, 0.0, -5.0, 90.0))
        pv = await _first(tel.subscribe_position_velocity_ned(),
                          lambda pv: math.dist((pv.position.north_m, pv.position.east_m, pv.position.down_m),
                                               (5.0, 0.0, -5.0)) < 0.2, 20.0)
        out["second_pos"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        await off.stop()
        await _first(tel.subscribe_flight_mode(), lambda fm: fm == FlightMode.HOLD, 5.0)
        await act.land()
        await _first(tel.subscribe_armed(), lambda a: not a, 30.0)
        out["landed_disarmed"] = True
    return out


def test_mavsdk_offboard_example_runs_unchanged(sitl: SitlProcess) -> None:
    """PX4 accepts OFFBOARD on one recent setpoint (OffboardChecks): the example's start() right after its
    first set_position_ned succeeds, no stream-first workaround."""
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    out = asyncio.run(asyncio.wait_for(_mavsdk_offboard_example(sitl.api), 120.0))
    assert out["mode_after_start"] == FlightMode.OFFBOARD
    assert out["offboard_pos"][2] == pytest.approx(-5.0, abs=0.2)
    assert out["second_pos"] == pytest.approx((5.0, 0.0, -5.0), abs=0.2)
    assert out["landed_disarmed"]


# -- (b), (c) pymavlink ----------------------------------------------------------------------------------

class PymavClient:
    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190)
        self.mav = self.conn.mav
        self.last: dict[str, object] = {}
        self.heartbeats: list[tuple[float, object]] = []
        self.texts: list[str] = []

    def pump(self, duration_s: float = 0.0, until=None):
        t_end = time.monotonic() + duration_s
        while True:
            m = self.conn.recv_match(blocking=True, timeout=0.01)
            if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                t = m.get_type()
                self.last[t] = m
                if t == "HEARTBEAT":
                    self.heartbeats.append((time.monotonic(), m))
                elif t == "STATUSTEXT":
                    self.texts.append(m.text)
                if until is not None and until(m):
                    return m
            if time.monotonic() >= t_end:
                return None

    def wait(self, pred, timeout_s: float, what: str):
        m = self.pump(timeout_s, until=pred)
        assert m is not None, f"timed out waiting for {what}; texts: {self.texts[-5:]}"
        return m

    def command(self, cmd: int, *p: float, retries: int = 3) -> int:
        params = list(p) + [NAN] * (7 - len(p))
        for _ in range(retries):
            self.mav.command_long_send(1, 1, cmd, 0, *params)
            ack = self.pump(0.5, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
            if ack is not None:
                return int(ack.result)
        raise AssertionError(f"no COMMAND_ACK for {cmd}")

    def setpoint(self, pos) -> None:
        self.mav.set_position_target_local_ned_send(0, 1, 1, 1, 2552, *pos, 0, 0, 0, 0, 0, 0, 0.0, 0.0)

    def stream(self, pos, duration_s: float, until=None):
        t_end = time.monotonic() + duration_s
        next_sp = 0.0
        while time.monotonic() < t_end:
            if time.monotonic() >= next_sp:
                self.setpoint(pos)
                next_sp = time.monotonic() + 0.05
            m = self.pump(0.0, until=until)
            if m is not None:
                return m
        return None

    def local_position(self):
        return self.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", 2.0, "LOCAL_POSITION_NED")

    def close(self) -> None:
        self.conn.close()


def _pymav_takeoff(c: PymavClient) -> None:
    hb = c.wait(lambda m: m.get_type() == "HEARTBEAT", 10.0, "heartbeat")
    assert hb.type == 2 and hb.autopilot == 12 and hb.base_mode & 1
    c.wait(lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & 268435456, 20.0,
           "prearm ok")
    assert c.command(400, 1) == 0
    assert c.command(22) == 0
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == HOLD_CUSTOM_MODE, 20.0, "AUTO.LOITER")


def test_pymavlink_raw_commands_and_setpoint_stream(sitl: SitlProcess) -> None:
    c = PymavClient(sitl.api)
    try:
        _pymav_takeoff(c)
        assert c.local_position().z == pytest.approx(-2.5, abs=0.3)
        target = (-1.5, 2.0, -3.5)
        c.stream(target, 1.5)
        c.mav.command_long_send(1, 1, 176, 0, 1 | 128, 6, 0, NAN, NAN, NAN, NAN)
        ack = c.stream(target, 2.0, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == 176)
        assert ack is not None and ack.result == 0
        reached = c.stream(target, 20.0, until=lambda m: m.get_type() == "LOCAL_POSITION_NED"
                           and math.dist((m.x, m.y, m.z), target) < 0.15)
        assert reached is not None, f"setpoint not reached: {c.last.get('LOCAL_POSITION_NED')}"
        assert c.last["HEARTBEAT"].custom_mode == OFFBOARD_CUSTOM_MODE
        assert c.command(21) == 0
        c.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128, 30.0, "disarmed after land")
        assert c.last["EXTENDED_SYS_STATE"].landed_state == 1
    finally:
        c.close()


def test_offboard_loss_goes_to_hold(sitl: SitlProcess) -> None:
    c = PymavClient(sitl.api)
    try:
        _pymav_takeoff(c)
        target = (0.0, 0.0, -3.0)
        c.stream(target, 1.5)
        c.mav.command_long_send(1, 1, 176, 0, 1 | 128, 6, 0, NAN, NAN, NAN, NAN)
        c.stream(target, 2.0,
                 until=lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == OFFBOARD_CUSTOM_MODE)
        assert c.last["HEARTBEAT"].custom_mode == OFFBOARD_CUSTOM_MODE
        t_stop = time.monotonic()                   # the stream stops here
        hb = c.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == HOLD_CUSTOM_MODE, 5.0,
                    "AUTO.LOITER after offboard loss")
        dt = time.monotonic() - t_stop
        assert dt < 1.0 + 1.0 + 0.5                  # COM_OF_LOSS_T + heartbeat period + margin
        assert hb.system_status == 5                 # CRITICAL: failsafe
        c.pump(0.3)
        assert any("failsafe" in t for t in c.texts)
    finally:
        c.close()
