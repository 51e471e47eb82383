"""A lockstep vision landing of Sim A through a distorted lens (``sim_a_wide_lens``: k1 = -0.25, k2 = 0.08,
the focal length and principal point of the lens as built), run as documented: the SITL writes the camera's
calibration, the companion given it lands within the limits; without it (the datasheet's pinhole assumed)
its vision fixes and the fused estimate are worse.

Measured (``python -m bench.lens_bench``, seeds 1/2/3, docs/results.md): calibrated, the fused estimate's
error 0.045/0.038/0.043 m rms and the raw vision fixes' 0.088/0.075/0.084 m; the datasheet's pinhole
assumed, 0.142/0.174/0.169 m and 0.43/0.51/0.54 m. Asserted with margin: the calibrated landing within the
limits and its estimate within 0.10 m (as for the ideal camera); without the calibration the estimate at
least 1.5x worse. Not asserted: the uncalibrated touchdown (it lands too, 0.02-0.04 m: the DGPS in the
fusion holds the estimate)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WRITE = "sitl camera-calibration sim_a_wide_lens --out wide.yaml"
CALIBRATED = "sitl fly sim_a_wide_lens --seed 1 --camera-calibration wide.yaml"
PINHOLE = "sitl fly sim_a_wide_lens --seed 1"


def _sh(cmd: str, cwd: Path, timeout: float = 600.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT),
           "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    return subprocess.run(["bash", "-c", cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=env)


@pytest.mark.slow
def test_distorted_camera_lands_sim_a_with_its_calibration_and_is_worse_without(tmp_path: Path) -> None:
    out = _sh(WRITE, tmp_path)
    assert out.returncode == 0, out.stderr
    cal = _sh(CALIBRATED, tmp_path)
    assert cal.returncode == 0, cal.stderr[-2000:]         # exit 0: landed within the scenario's limits
    rep = json.loads(cal.stdout)
    assert rep["success"] and rep["outcome"] == "landed"
    assert ("landing", "marker_verified") in [(m["mode"], m["reason"]) for m in rep["modes"]]
    est_cal = rep["vision"]["estimate_error_rms_m"]
    assert est_cal is not None and est_cal < 0.10
    pin = _sh(PINHOLE, tmp_path)
    assert pin.returncode in (0, 3), pin.stderr[-2000:]
    rep_pin = json.loads(pin.stdout)
    est_pin = rep_pin["vision"]["estimate_error_rms_m"]
    assert est_pin is not None and est_pin > 1.5 * est_cal, (est_pin, est_cal)


@pytest.mark.slow
def test_lens_bench_prints_its_figures_and_the_machine(tmp_path: Path) -> None:
    """``python -m bench.lens_bench`` with one seed (each seed flies four landings): every figure printed,
    the machine it ran on, no assertion on the speeds."""
    out = _sh("python -m bench.lens_bench --seeds 1", ROOT, timeout=1200.0)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = dict(line.split(None, 1) for line in out.stdout.splitlines() if line.strip())
    for key in ("machine_before", "machine_after", "render_pinhole_ms", "render_wide_lens_ms",
                "undistort_detection_us", "sim_a_wide_lens_seed1_calibrated",
                "sim_a_wide_lens_seed1_pinhole_assumed", "sim_a_wide_lens_distortion_only_seed1_calibrated",
                "sim_a_wide_lens_distortion_only_seed1_pinhole_assumed"):
        assert key in rows, key
    assert "cpu" in json.loads(rows["machine_before"])
    assert "load_avg_1min" in json.loads(rows["machine_after"])
    cal = json.loads(rows["sim_a_wide_lens_seed1_calibrated"])
    assert cal["success"] and cal["fixes_all"]["n"] > 50
