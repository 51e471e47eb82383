"""Vision end to end in lockstep (experimental in this issue's state): the camera frames reach the
detector, the marker is verified from afar, LANDING starts on it and the report carries the vision block."""

from __future__ import annotations

import pytest

from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import load_scenario


@pytest.mark.slow
def test_sim_a_with_vision_detects_the_marker_and_lands() -> None:
    rep = build_report(LockstepLanding(load_scenario("sim_a_straight"), seed=1, vision=True).run())
    v = rep["vision"]
    assert v["frames"] > 300                      # 30 fps over the flight
    assert v["detections_near"] > 30
    assert v["first_marker_detection_range_m"] >= 20.0
    assert ("landing", "marker_verified") in [(m["mode"], m["reason"]) for m in rep["modes"]]
    assert rep["outcome"] == "landed"
    assert v["estimate_error_rms_m"] is not None and v["estimate_error_rms_m"] < 0.5
