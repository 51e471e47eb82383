"""The operator workflow end to end, real processes over UDP, wall clock (issue 5's acceptance).

One SITL (`sitl run sim_a_straight --truth-out`), a MAVSDK ground station on its GCS port, and the
companion service (`companion run`) started three times against it:

1. `companion mission land`, then SIGTERM while SEARCHING: the service holds the vehicle (AUTO.LOITER,
   commanded, not the failsafe) and exits 0;
2. restarted, landing commanded by the ground station over MAVLink (MAV_CMD_NAV_LAND to component 191),
   then SIGKILL while LANDING: the autopilot's offboard-loss failsafe holds the vehicle;
3. restarted: it comes back IDLE and leaves the vehicle in Hold (never re-enters OFFBOARD by itself);
   `companion mission land` lands it; the service returns to IDLE; `companion report` rebuilds the
   touchdown figures from the flight's logs and they match the SITL's truth.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from sitl.demo import (
    CompanionProcess,
    DemoError,
    cli,
    truth_touchdown,
    wait_for_flight_end,
    write_companion_config,
)
from sitl.harness.processes import free_udp_port, start_sitl, stop_process

from helpers import TOL

REALTIME_TOUCHDOWN_TIME_TOL_S = 0.25
# over UDP in real time the logs' contact instant may be off by up to REALTIME_TOUCHDOWN_TIME_TOL_S: at the
# touchdown's horizontal relative speed (<= 0.3 m/s, the limit) the horizontal error moves by up to 0.075 m
# in that time (2026-12-20: 0.051 m apart in 1 of 11 runs, 0.024 m against the truth's 0.075 m)
REALTIME_TOL = TOL | {"horizontal_error_m": 0.08}

pytestmark = pytest.mark.realtime
os.environ.setdefault("MAVLINK20", "1")


class MavsdkGcs(threading.Thread):
    """A MAVSDK ground station on the SITL's GCS link: records the flight modes and arming it sees."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.connected = threading.Event()
        self.stop_flag = threading.Event()
        self.modes: list[tuple[float, str]] = []
        self.armed: list[tuple[float, bool]] = []
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as e:  # reported by the test
            self.error = e
            self.connected.set()

    async def _main(self) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
            await m.add_any_connection(f"udpin://127.0.0.1:{self.port}")
            drone = await m.first_autopilot(timeout_s=30.0)
            assert drone is not None, "the ground station found no autopilot"
            tel = TelemetryAsync(drone)
            self.connected.set()

            async def modes() -> None:
                async for fm in tel.subscribe_flight_mode():
                    if not self.modes or self.modes[-1][1] != fm.name:
                        self.modes.append((time.monotonic(), fm.name))

            async def armed() -> None:
                async for a in tel.subscribe_armed():
                    if not self.armed or self.armed[-1][1] != a:
                        self.armed.append((time.monotonic(), bool(a)))

            tasks = [asyncio.create_task(modes()), asyncio.create_task(armed())]
            while not self.stop_flag.is_set():
                await asyncio.sleep(0.05)
            for t in tasks:
                t.cancel()

    def mode_after(self, t: float, name: str, within_s: float) -> float | None:
        """Seconds from ``t`` until the GCS saw ``name`` (None if not within ``within_s``)."""
        end = time.monotonic() + within_s
        while time.monotonic() < end:
            hit = next((tm for tm, m in list(self.modes) if tm >= t and m == name), None)
            if hit is not None:
                return hit - t
            time.sleep(0.05)
        return None


def wait_status(comp: CompanionProcess, pred, timeout_s: float, what: str) -> dict[str, Any]:
    t0 = time.monotonic()
    last = None
    while time.monotonic() - t0 < timeout_s:
        st = comp.status()
        if st is not None:
            last = st
            if pred(st):
                return st
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}; last status {json.dumps(last)[:800]}")


def wait_log_mode(comp: CompanionProcess, modes: tuple[str, ...], timeout_s: float) -> str:
    """The first of ``modes`` the service's event log announces (``mission <mode>: <reason>``)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        for line in comp.output().splitlines():
            head = line.split(":", 1)[0]
            if head.startswith("mission ") and head[len("mission "):] in modes:
                return head[len("mission "):]
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for mission mode {modes}; log tail {comp.output()[-800:]}")


def gcs_land_command(port: int, timeout_s: float = 5.0) -> int:
    """A pymavlink ground station: MAV_CMD_NAV_LAND to the companion (1/191); returns the ACK result."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            conn.mav.command_long_send(1, 191, 21, 0, 0, 0, 0, 0, 0, 0, 0)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if ack is not None and ack.command == 21:
                return int(ack.result)
        raise AssertionError("no COMMAND_ACK from the companion")
    finally:
        conn.close()


@pytest.fixture(scope="module")
def loopback(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("loopback")
    truth_file = tmp / "truth.json"
    res: dict[str, Any] = {"tmp": tmp, "t0": time.monotonic()}
    proc, ports = start_sitl("sim_a_straight", 1, ["--truth-out", str(truth_file)])
    gcs = MavsdkGcs(ports["gcs_port"])
    gcs.start()
    cmd_port = free_udp_port()
    cfg = write_companion_config(
        tmp / "companion.toml",
        ports["api_port"],
        gcs_port=cmd_port,
        log_dir=tmp / "logs",
        socket_path=Path(f"/tmp/cmp-loop-{os.getpid()}.sock"),
    )
    comps: list[CompanionProcess] = []
    try:
        assert gcs.connected.wait(40.0) and gcs.error is None, gcs.error
        # -- 1. land, SIGTERM while searching: the service holds, exits 0
        c1 = CompanionProcess(cfg, tmp / "companion1.log").start()
        comps.append(c1)
        t_land1 = time.monotonic()
        res["land1"] = c1.mission("land")
        wait_status(
            c1,
            lambda s: s["mode"] == "searching" and s["link"]["autopilot_mode"] == "OFFBOARD",
            20,
            "searching in OFFBOARD",
        )
        # SEARCHING begins 0.06 s after the command, and PX4 reports its mode in the 1 Hz HEARTBEAT: hold the
        # SIGTERM until the ground station has seen OFFBOARD, or a short OFFBOARD is never in its sequence
        res["gcs_offboard1_s"] = gcs.mode_after(t_land1, "OFFBOARD", 5.0)
        t_term = time.monotonic()
        c1.signal(signal.SIGTERM)
        res["term_exit"] = c1.wait(15)
        res["term_hold_s"] = gcs.mode_after(t_term, "HOLD", 5.0)
        res["log1"] = c1.output()
        # -- 2. restart; the ground station commands the landing over MAVLink; SIGKILL while landing
        c2 = CompanionProcess(cfg, tmp / "companion2.log").start()
        comps.append(c2)
        res["restart2_status"] = c2.status()
        res["gcs_ack"] = gcs_land_command(cmd_port)
        # kill on the event log's line, not a `companion mission status` poll: each poll is a CLI start-up
        # (up to 2 s on a loaded 2-core machine), and a kill that late in a fast approach is a different
        # test (the hold failsafe in the last second before touchdown: the vehicle overruns the roof)
        res["mode_before_kill"] = wait_log_mode(c2, ("landing", "ending", "abort"), 60)
        t_kill = time.monotonic()
        c2.signal(signal.SIGKILL)
        res["kill_exit"] = c2.wait(10)
        res["kill_hold_s"] = gcs.mode_after(t_kill, "HOLD", 5.0)
        res["log2"] = c2.output()
        # -- 3. restart: idle, vehicle left in hold; land again
        c3 = CompanionProcess(cfg, tmp / "companion3.log").start()
        comps.append(c3)
        res["restart3_status"] = c3.status()
        time.sleep(1.0)
        res["restart3_status_later"] = c3.status()
        res["land3"] = c3.mission("land")
        try:
            res["final_status"] = wait_for_flight_end(c3, 60.0)
            res["landing_ended"] = True
        except DemoError:  # the guidance never ended the landing (e.g. after a crash): hold it
            res["landing_ended"] = False
            res["hold3"] = c3.mission("hold")
            res["final_status"] = wait_status(c3, lambda s: s["service"]["state"] == "idle", 10, "idle")
        res["gcs_armed"] = list(gcs.armed)
        c3.signal(signal.SIGTERM)
        res["exit3"] = c3.wait(15)
        res["log3"] = c3.output()
    finally:
        for c in comps:
            c.stop()
        stop_process(proc)
        gcs.stop_flag.set()
        gcs.join(10)
    res["gcs_modes"] = [m for _, m in gcs.modes]
    res["truth"] = json.loads(truth_file.read_text())
    rep = subprocess.run(
        cli("companion") + ["report", str(tmp / "logs"), "--json", "--plots", str(tmp / "figs")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    res["report_rc"], res["report"] = (
        rep.returncode,
        json.loads(rep.stdout) if rep.returncode == 0 else rep.stderr,
    )
    res["flights"] = sorted(p.stem for p in (tmp / "logs").glob("flight-*.jsonl"))
    res["wall_s"] = time.monotonic() - res["t0"]
    print(
        "loopback:",
        json.dumps({k: v for k, v in res.items() if k not in ("truth", "log1", "log2", "log3")}, default=str)[
            :4000
        ],
    )
    return res


def test_sigterm_holds_the_vehicle_and_exits_cleanly(loopback: dict[str, Any]) -> None:
    r = loopback
    assert r["land1"].returncode == 0, r["land1"].stderr
    assert r["term_exit"] == 0, r["log1"][-2000:]
    assert r["term_hold_s"] is not None and r["term_hold_s"] < 3.0, r["gcs_modes"]
    assert "hold confirmed: autopilot mode AUTO.LOITER" in r["log1"]
    changes = r["truth"]["mode_changes"]
    first_hold = next(m for m in changes if m["mode"] == "AUTO.LOITER")
    assert "failsafe" not in first_hold["reason"], changes  # the service held it, not the failsafe


def test_ground_station_commands_the_landing_over_mavlink(loopback: dict[str, Any]) -> None:
    r = loopback
    st = r["restart2_status"]
    assert st["mode"] == "idle" and st["link"]["autopilot_mode"] == "AUTO.LOITER"
    assert r["gcs_ack"] == 0  # MAV_RESULT_ACCEPTED
    assert "MAVLink command land (MAV_CMD 21) from 255/190" in r["log2"]
    assert r["mode_before_kill"] == "landing"


def test_sigkill_mid_landing_failsafe_then_safe_restart(loopback: dict[str, Any]) -> None:
    r = loopback
    assert r["kill_exit"] == -signal.SIGKILL
    assert r["kill_hold_s"] is not None and r["kill_hold_s"] < 3.5, r["gcs_modes"]  # COM_OF_LOSS_T 1 s
    fs = [m for m in r["truth"]["mode_changes"] if "failsafe" in m["reason"]]
    assert fs and fs[0]["mode"] == "AUTO.LOITER", r["truth"]["mode_changes"]
    for key in ("restart3_status", "restart3_status_later"):
        st = r[key]
        assert st["mode"] == "idle" and st["service"]["state"] == "idle", st
        assert st["link"]["autopilot_mode"] != "OFFBOARD" and st["link"]["setpoints_sent"] == 0, st
    assert r["land3"].returncode == 0, r["land3"].stderr  # and it can be told to land again


def test_ground_station_sees_the_vehicle_and_its_mode_changes(loopback: dict[str, Any]) -> None:
    modes = loopback["gcs_modes"]
    assert modes[0] == "POSCTL"
    # three landings: each OFFBOARD ends in Hold (SIGTERM hold, SIGKILL failsafe), the last one lands
    assert [m for m in modes if m in ("OFFBOARD", "HOLD")][:5] == [
        "OFFBOARD",
        "HOLD",
        "OFFBOARD",
        "HOLD",
        "OFFBOARD",
    ], modes


def test_service_back_to_idle_with_logs_of_every_flight(loopback: dict[str, Any]) -> None:
    r = loopback
    st = r["final_status"]
    assert st["mode"] == "idle" and st["service"]["state"] == "idle" and st["service"]["flight"] is None
    assert r["exit3"] == 0
    assert len(r["flights"]) == 3, r["flights"]
    logs = r["tmp"] / "logs"
    for f in r["flights"]:
        assert (logs / f"{f}.tlog").stat().st_size > 10_000
        assert (logs / f"{f}.jsonl").stat().st_size > 1_000
    assert r["report_rc"] == 0, r["report"]
    assert len(r["report"]["plots"]) == 7


def test_report_from_the_logs_reproduces_the_truth_touchdown(loopback: dict[str, Any]) -> None:
    r = loopback
    truth = truth_touchdown(r["truth"])
    # the service's last landing must end on the roof: without a roof touchdown there is nothing to
    # compare, and that is a failed landing, not a reason to pass
    assert r["landing_ended"], "the service's last landing never ended"
    assert truth is not None and truth["kind"] == "roof", f"no roof touchdown (first contact: {truth})"
    rep = r["report"]
    assert rep["flight"] == r["flights"][-1] and rep["outcome"] == "landed", rep
    td = rep["touchdown"]
    print("touchdown: companion logs", td, "\n           SITL truth   ", truth)
    for k in (
        "horizontal_error_m",
        "horizontal_relative_speed_m_s",
        "vertical_speed_m_s",
        "roll_deg",
        "pitch_deg",
    ):
        assert abs(td[k] - truth[k]) <= REALTIME_TOL[k], (k, td[k], truth[k])
    # the contact instant from the logs rests on 10 Hz radar + 50 Hz position telemetry received over UDP;
    # measured 14-46 ms off in most runs, once 160 ms (lockstep, tests/test_report_logs.py: within 0.1 s)
    assert abs(td["autopilot_time_s"] - truth["time_s"]) <= REALTIME_TOUCHDOWN_TIME_TOL_S


def test_touchdown_within_limits(loopback: dict[str, Any]) -> None:
    truth = truth_touchdown(loopback["truth"])
    assert truth is not None and truth["kind"] == "roof"
    assert truth["horizontal_error_m"] <= 0.15
    assert truth["horizontal_relative_speed_m_s"] <= 0.3
    assert abs(truth["roll_deg"]) <= 6.0 and abs(truth["pitch_deg"]) <= 6.0
    assert abs(truth["vertical_speed_m_s"]) <= 1.0
    assert loopback["report"]["success"]
