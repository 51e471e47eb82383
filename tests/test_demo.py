"""The README's `make demo` mission (issue: foundation): two processes, real UDP, real MAVLink bytes."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.realtime


@pytest.mark.slow
def test_demo_square_mission_over_udp() -> None:
    out = subprocess.run([sys.executable, "-m", "sitl.demo", "--json", "--side", "6", "--leg-time", "4",
                          "--landing", ""],
                         capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["takeoff_time_s"] < 10.0
    assert res["corner_error_max_m"] < 0.5
    assert res["tracking_error_rms_m"] < 0.4
    assert res["landing_offset_m"] < 0.5           # AUTO.LAND holds x, y
    assert res["setpoints_sent"] > 50 * 4 * 4 * 0.8  # >= 50 Hz over the four legs
    assert res["mavlink_rx_bad"] == 0
