"""The ground station sees the companion (issue 17 item 5): real processes over UDP, wall clock.

`sitl run sim_a_straight` and `companion run` on free loopback ports, and a pymavlink ground station bound
to the SITL's GCS port (QGroundControl's 14550) heartbeating at 1 Hz as QGC does. After `companion mission
land` the ground station, which talks only to the autopilot, receives through PX4-style forwarding the
companion's HEARTBEAT (system 1, component 191) and the STATUSTEXT of each mission-mode change up to LANDING.
"""

from __future__ import annotations

import os
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl.demo import cli, write_companion_config  # noqa: E402
from sitl.harness.processes import start_sitl, stop_process  # noqa: E402

pytestmark = pytest.mark.realtime
M = mavlink
COMPANION = (1, 191)


class GroundStation(threading.Thread):
    """Bound to the SITL's GCS remote port; heartbeats as a GCS (255/190) and records what arrives."""

    def __init__(self, port: int, sitl_port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.sitl = ("127.0.0.1", sitl_port)
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = M.MAVLink(None)
        self.rx.robust_parsing = True
        self.heartbeats: list[tuple[float, int, int, int, int]] = []   # (t, type, autopilot, status, mode)
        self.texts: list[tuple[float, str, int]] = []
        self.autopilot_seen = threading.Event()
        self.stop_flag = threading.Event()

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop_flag.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 1.0
                hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
                self.sock.sendto(bytes(hb.pack(self.mav)), self.sitl)
                self.mav.seq = (self.mav.seq + 1) % 256
            try:
                data = self.sock.recv(65535)
            except (TimeoutError, OSError):
                continue
            for m in self.rx.parse_buffer(data) or []:
                self._record(m)

    def _record(self, m: M.MAVLink_message) -> None:
        src, t = (m.get_srcSystem(), m.get_srcComponent()), m.get_type()
        if src == (1, 1) and t == "HEARTBEAT":
            self.autopilot_seen.set()
        elif src == COMPANION and t == "HEARTBEAT":
            self.heartbeats.append((time.monotonic(), m.type, m.autopilot, m.system_status, m.custom_mode))
        elif src == COMPANION and t == "STATUSTEXT":
            self.texts.append((time.monotonic(), m.text, m.severity))

    def wait(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if pred():
                return True
            time.sleep(0.1)
        return pred()


def mission(cfg: Path, action: str) -> subprocess.CompletedProcess[str]:
    # generous: the machine may be shared, and the answer comes from the service's 100 Hz loop
    return subprocess.run(cli("companion") + ["mission", action, "--config", str(cfg), "--timeout", "20"],
                          capture_output=True, text=True, timeout=40)


def test_a_ground_station_on_the_gcs_port_sees_the_companion_land(tmp_path: Path) -> None:
    proc, ports = start_sitl("sim_a_straight", 1)
    gcs = GroundStation(ports["gcs_port"], ports["gcs_bind_port"])
    gcs.start()
    cfg = write_companion_config(tmp_path / "companion.toml", ports["api_port"],
                                 socket_path=Path(f"/tmp/cmp-gcs-{os.getpid()}.sock"))
    log = (tmp_path / "companion.log").open("wb")
    comp = subprocess.Popen(cli("companion") + ["run", "--config", str(cfg)], stdout=log,
                            stderr=subprocess.STDOUT)
    landing = "LANDING: platform in range"
    try:
        assert gcs.autopilot_seen.wait(30.0), "no autopilot HEARTBEAT on the GCS port"
        # idle: the companion's heartbeat reaches the GCS already, STANDBY, mission mode 0
        assert gcs.wait(lambda: bool(gcs.heartbeats), 30.0), (tmp_path / "companion.log").read_text()
        _, typ, ap, status, mode = gcs.heartbeats[-1]
        assert (typ, ap, status, mode) == (M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                           M.MAV_STATE_STANDBY, 0)
        # refused (exit 1) until the service has heard the autopilot: asked again, as an operator would
        end = time.monotonic() + 30.0
        while (out := mission(cfg, "land")).returncode != 0 and time.monotonic() < end:
            assert out.returncode == 1 and "autopilot" in out.stderr, out.stderr
            time.sleep(0.5)
        assert out.returncode == 0, out.stderr
        t_land = time.monotonic()
        assert gcs.wait(lambda: any(t == landing for _, t, _ in gcs.texts), 45.0), (
            gcs.texts, (tmp_path / "companion.log").read_text()[-3000:])
        t_seen = next(t for t, txt, _ in gcs.texts if txt == landing)
        # and the heartbeat says so within the next beat or two (ACTIVE, mission mode 3 = LANDING)
        assert gcs.wait(lambda: any(t >= t_seen and (s, m) == (M.MAV_STATE_ACTIVE, 3)
                                    for t, _, _, s, m in gcs.heartbeats), 3.0), gcs.heartbeats[-5:]
    finally:
        stop_process(comp)  # type: ignore[arg-type]
        log.close()
        stop_process(proc)
        gcs.stop_flag.set()
        gcs.join(5.0)
        gcs.sock.close()
    texts = [(t, s) for _, t, s in gcs.texts]
    assert texts[:3] == [("BEGINNING: land commanded", M.MAV_SEVERITY_NOTICE),
                         ("SEARCHING: modules ready", M.MAV_SEVERITY_NOTICE),
                         (landing, M.MAV_SEVERITY_NOTICE)], texts
    print(f"GCS view: LANDING text {t_seen - t_land:.1f} s after `mission land`; "
          f"{len(gcs.heartbeats)} companion heartbeats, texts {texts}")
