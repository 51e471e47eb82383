"""Vision in real time, end to end: ``sitl run --camera-port`` renders the gimbal camera and streams it as
MJPEG over HTTP (advertised with VIDEO_STREAM_INFORMATION), the companion reads it through
``cv2.VideoCapture`` (the ``sitl://`` capture source, exposure times from the frame strip), detects the
marker on a worker thread beside its 100 Hz loop, fuses it with the DGPS over UDP MAVLink and lands —
``sitl fly --realtime --vision``, i.e. ``sitl run`` + the companion with ``[camera] source`` = the stream.
"""

from __future__ import annotations

import pytest

from companion.guidance import GuidanceConfig
from sitl.harness.realtime import fly_realtime
from sitl.scenario import load_scenario

pytestmark = pytest.mark.realtime


@pytest.mark.slow
def test_sim_a_lands_on_the_camera_stream_in_real_time() -> None:
    sc = load_scenario("sim_a_straight")
    rep = fly_realtime(sc, 1, GuidanceConfig(), vision=True)
    assert rep["mode"] == "realtime_udp"
    v = rep["vision"]
    print("real-time vision landing:", rep["outcome"], rep["touchdown"], "first detection",
          v["first_marker_detection_range_m"], "m, estimate RMS", v["estimate_error_rms_m"], "m")
    # the frames came through the HTTP stream at ~30 fps (not the in-memory queue), none corrupt
    assert v["capture_frames"] > 25 * rep["sim_time_s"] * 0.8, v
    assert v["capture_corrupt"] == 0 and v["capture_stalls"] == 0, v
    if rep.get("budget", {}).get("max_level", 0) >= 2:
        # the machine was loaded and the degraded mode limited the detections (a frame in 2-4 at most,
        # companion.guidance.budget): its own test is test_budget_realtime
        assert v["frames"] > 100, (v, rep["budget"])
    else:
        assert v["frames"] > 300, v
    assert v["detections_near"] > 50, v
    # the board stage finds the marker far off (measured 37 m in real time, 37.1 m in lockstep; without it
    # about 25 m)
    assert v["first_marker_detection_range_m"] is not None and v["first_marker_detection_range_m"] >= 30.0, v
    modes = [(m["mode"], m["reason"]) for m in rep["modes"]]
    assert ("landing", "marker_verified") in modes, modes
    # the exposure times from the strip pair each frame with the right pose: the fused estimate is
    # as good as in lockstep (measured 0.03-0.05 m RMS in LANDING against the SITL's truth)
    assert v["estimate_error_rms_m"] is not None and v["estimate_error_rms_m"] < 0.10, v
    # landed on the roof within the scenario's limits, by the SITL's truth
    td, lim = rep["touchdown"], sc.limits
    assert rep["outcome"] == "landed" and td is not None, rep["outcome"]
    assert td["horizontal_error_m"] <= lim.horizontal_error_m, td
    assert td["horizontal_relative_speed_m_s"] <= lim.horizontal_speed_m_s, td
    assert max(abs(td["roll_deg"]), abs(td["pitch_deg"])) <= lim.attitude_deg, td
    assert abs(td["vertical_speed_m_s"]) <= lim.vertical_speed_m_s, td
    assert rep["success"], rep
