"""Camera faults in a vision landing (scenario [faults] ``marker_occluded_s``: the lens covered, dark noisy
frames; ``camera_stall_s``: no frames), lockstep Sim A seed 1 on the camera: every run ends safely. The
windows are placed relative to the fault-free flight's LANDING entry or touchdown (``helpers.nominal_sim_a``).

Safe, as in tests/test_faults.py: touched down on the roof within the limits (on the marker again, or on
the DGPS fallback), or aborted (climb and hold); never a crash, never on the ground beside the platform,
never a refused setpoint. The nominal run (seed 1, OFFBOARD at 0.07 s): first detection ~42 m at ~5.1 s,
LANDING on the verified marker at 5.9 s, 3 m above the roof (marker loss no longer leaves LANDING) at
~9.5 s, touchdown 12.6 s. The fault windows below are placed on that timeline (they move when the
landing gets faster). The real-time camera (``sitl run --camera-port``'s MJPEG stream)
applies the same two keys.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.common.configio import load_toml
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import load_scenario, scenario_from_dict

from helpers import nominal_sim_a

SIM_A = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "sim_a_straight.toml"
FOREVER = 3600.0


@functools.lru_cache(maxsize=8)
def _fly(faults: tuple[tuple[str, tuple[float, float]], ...], seed: int = 1) -> dict[str, Any]:
    d = load_toml(SIM_A)
    d["faults"] = {k: list(v) for k, v in faults}
    run = LockstepLanding(scenario_from_dict(d, "vision-fault-test"), seed=seed, vision=True).run()
    g = run.guidance
    return build_report(run) | {"_end": run.end.value, "_events": list(g.log.events),
                                "_stalls": g.source.capture.stats.stalls,
                                "_fallback_s": g.source.dgps_fallback_at_s,
                                "_trace": run.trace}


def _modes(rep: dict[str, Any]) -> list[tuple[str, str]]:
    return [(m["mode"], m["reason"]) for m in rep["modes"]]


def _mode_t(rep: dict[str, Any], mode: str, reason: str) -> list[float]:
    return [m["t_s"] for m in rep["modes"] if (m["mode"], m["reason"]) == (mode, reason)]


def _events(rep: dict[str, Any], prefix: str) -> list[tuple[float, str]]:
    return [(t, e) for t, e in rep["_events"] if e.startswith(prefix)]


def _assert_safe_landing(rep: dict[str, Any]) -> None:
    """On the roof within the limits, through the mission's own touchdown (LANDING -> ENDING)."""
    assert rep["_end"] not in ("crashed", "landed_on_ground"), rep["_end"]
    assert not _events(rep, "setpoint refused")
    for r in rep["_trace"]:
        assert all(math.isfinite(x) for x in (*r.vehicle_position_m, r.roll_deg, r.pitch_deg))
    assert rep["outcome"] == "landed", (rep["outcome"], rep["_end"], _modes(rep))
    assert _modes(rep)[-1] == ("ending", "touchdown")          # not a touchdown in SEARCHING
    assert rep["success"], rep["touchdown"]


def test_camera_faults_have_the_same_semantics_in_real_time() -> None:
    """``sitl.camera.faults``: what the MJPEG stream applies; the same windows and covered-lens frames
    as lockstep's ``_deliver_frame`` (no frame; dark noise, mean 30, sd 4, seeded by the exposure)."""
    import dataclasses

    from sitl.camera.faults import FaultyFrameSink, apply_camera_faults, covered_lens_image
    from sitl.scenario import FaultSpec
    from tools.training_views import random_view

    img, _ = random_view(5, range_m=10.0, occlusion_prob=0.0)
    fl = FaultSpec(camera_stall_s=(1.0, 2.0), marker_occluded_s=(3.0, 4.0))

    from sitl.camera.render.scene import RenderedFrame
    fr = RenderedFrame(img, 0, 0.5, 0.01, None, None, (320.0, 240.0), (0.0, 0.0), 0)  # type: ignore[arg-type]
    assert apply_camera_faults(fl, fr) is fr
    assert apply_camera_faults(fl, dataclasses.replace(fr, exposure_mid_s=1.5)) is None
    assert apply_camera_faults(fl, dataclasses.replace(fr, exposure_mid_s=2.0)) is not None   # [t0, t1)
    cov = apply_camera_faults(fl, dataclasses.replace(fr, exposure_mid_s=3.5))
    assert cov is not None and cov.image_bgr.shape == img.shape and cov.marker_centre_px is None
    assert abs(float(cov.image_bgr.mean()) - 29.5) < 0.5 and 3.5 < float(cov.image_bgr.std()) < 4.5
    assert np.array_equal(cov.image_bgr, covered_lens_image(img.shape, 3.5))                  # seeded
    got: list[Any] = []
    sink = FaultyFrameSink(got.append, fl)
    for t in (0.5, 1.5, 3.5):
        sink(dataclasses.replace(fr, exposure_mid_s=t))
    assert [f.exposure_mid_s for f in got] == [0.5, 3.5] and (sink.stalled, sink.covered) == (1, 1)


def test_sitl_camera_stream_applies_the_scenario_camera_faults() -> None:
    """``sitl run --camera-port``: frames in a stall window never reach the stream, frames in an
    occlusion window are served covered (with their frame strip: the companion still reads the time)."""
    from sitl.camera.stream import MjpegReader, SitlCameraStream
    from sitl.mavlink.transport import MemoryTransport
    from sitl.node import SitlNode
    from sitl.simulation import Simulation

    d = load_toml(SIM_A)
    d["faults"] = {"camera_stall_s": [0.0, 0.2], "marker_occluded_s": [0.2, FOREVER]}
    sim = Simulation(scenario_from_dict(d, "stream-fault-test"), seed=1)
    a, _ = MemoryTransport.pair()
    node = SitlNode(sim, api=a)
    cam = SitlCameraStream(node, port=0, seed=1)
    try:
        assert cam.faults is not None and cam.rig.sink is cam.faults
        for _ in range(300):                      # 0.3 s: ~6 frames stalled, the next ones covered
            node.step()
        with MjpegReader(cam.url, timeout_s=5.0) as rd:
            for _ in range(100):
                node.step()
            part = rd.read()
        assert cam.faults.stalled >= 5 and cam.faults.covered >= 1
        assert part.exposure_mid_s >= 0.2
        body = part.image_bgr[16:].astype(float)             # below the frame strip
        assert body.mean() < 40.0 and body.std() < 8.0
    finally:
        cam.close()
        node.close()
    node = SitlNode(Simulation(load_scenario("sim_a_straight"), seed=1), api=MemoryTransport.pair()[0])
    plain = SitlCameraStream(node, port=0, seed=1)
    try:
        assert plain.faults is None and plain.rig.sink == plain.server.publish
    finally:
        plain.close()
        node.close()


@pytest.mark.slow
def test_marker_covered_while_searching_delays_landing_until_it_is_seen() -> None:
    # covered before the first detection (~42 m, ~0.6 s before LANDING nominally)
    t_l = nominal_sim_a(True).landing_s
    t1 = t_l + 2.56
    rep = _fly((("marker_occluded_s", (t_l - 1.24, t1)),))
    _assert_safe_landing(rep)
    t_landing = _mode_t(rep, "landing", "marker_verified")
    assert len(t_landing) == 1 and t_landing[0] >= t1         # only once the lens is clear
    assert rep["vision"]["first_marker_detection_range_m"] < 20.0
    assert rep["_fallback_s"] is None and rep["_stalls"] == 0  # frames kept coming: not a stall


@pytest.mark.slow
def test_marker_covered_in_early_landing_goes_back_to_searching_and_reacquires() -> None:
    t_l = nominal_sim_a(True).landing_s
    t0, t1 = t_l + 1.76, t_l + 3.16
    rep = _fly((("marker_occluded_s", (t0, t1)),))
    _assert_safe_landing(rep)
    modes = _modes(rep)
    i = modes.index(("searching", "marker_lost"))
    assert modes[i - 1] == ("landing", "marker_verified") and modes[i + 1] == ("landing", "marker_verified")
    t_lost = _mode_t(rep, "searching", "marker_lost")[0]
    assert t_lost >= t0 + 1.0 - 0.05                           # after marker_loss_s (1 s) without it
    assert _mode_t(rep, "landing", "marker_verified")[1] >= t1
    assert rep["vision"]["marker_lost_s"] > 0.5
    assert rep["_fallback_s"] is None                          # re-acquired within marker_loss_s in range


@pytest.mark.slow
def test_marker_covered_for_good_close_to_the_roof_lands_on_the_fused_dgps() -> None:
    rep = _fly((("marker_occluded_s", (nominal_sim_a(True).touchdown_s - 1.6, FOREVER)),))
    _assert_safe_landing(rep)
    assert ("searching", "marker_lost") not in _modes(rep)     # committed below 3 m: no way back
    assert rep["vision"]["marker_lost_s"] > 1.5                 # the last ~2.1 s without the marker
    assert rep["_fallback_s"] is None


@pytest.mark.slow
def test_camera_stall_of_a_few_seconds_is_detected_and_the_landing_completes() -> None:
    t_l = nominal_sim_a(True).landing_s
    t0, t1 = t_l + 1.76, t_l + 5.06
    rep = _fly((("camera_stall_s", (t0, t1)),))
    _assert_safe_landing(rep)
    stalled, again = _events(rep, "camera stalled"), _events(rep, "camera frames again")
    assert rep["_stalls"] == 1 and len(stalled) == 1 and len(again) == 1
    assert t0 < stalled[0][0] < t0 + 0.4 and again[0][0] > t1     # 5 frame periods without a frame
    assert ("searching", "marker_lost") in _modes(rep)
    # still stalled 1 s after coming within the DGPS landing distance: the DGPS rules take over
    assert rep["_fallback_s"] is not None and rep["_fallback_s"] < t1
    assert ("landing", "platform_in_range") in _modes(rep)
    assert rep["vision"]["frames"] < 400 and rep["vision"]["marker_lost_s"] > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("key,after_landing_s", [("camera_stall_s", -2.94), ("camera_stall_s", 1.76),
                                                 ("marker_occluded_s", 1.76)],
                         ids=["stall-searching", "stall-landing", "covered-landing"])
def test_camera_fault_that_never_ends_falls_back_to_a_dgps_landing(key: str, after_landing_s: float) -> None:
    """The camera dead for good (from ``after_landing_s`` after the nominal LANDING entry): without the
    fallback the SEARCHING approach touched the roof in SEARCHING (pitch 11 deg, no ENDING); now the
    DGPS-only rules land it, touchdown gate and flare."""
    start = nominal_sim_a(True).landing_s + after_landing_s
    rep = _fly(((key, (start, FOREVER)),))
    _assert_safe_landing(rep)
    fb = _events(rep, "vision fallback")
    assert len(fb) == 1 and rep["_fallback_s"] == fb[0][0]
    assert _modes(rep)[-2] == ("landing", "platform_in_range")
    if key == "camera_stall_s":
        assert rep["_stalls"] == 1 and "camera stalled" in fb[0][1]
        assert not _events(rep, "camera frames again")
    if after_landing_s < 0.0:                                  # before LANDING
        assert ("landing", "marker_verified") not in _modes(rep)
        assert rep["vision"]["first_marker_detection_range_m"] is None
    else:
        assert _modes(rep)[2:4] == [("landing", "marker_verified"), ("searching", "marker_lost")]
        assert rep["vision"]["marker_lost_s"] > 2.0
