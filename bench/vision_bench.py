"""Vision benchmark: detection frame rate at 640x480 on one core, the CNN verifier's cost, the
frame-to-setpoint latency and the lockstep real-time factor of a whole vision landing.

``run()`` returns a dict:

* frames per second of the full-frame search and of the prior-ROI fast path (marker views from
  ``sitl.camera.renderer`` at 5-30 m), with and without the verifier (OpenCV pinned to one thread);
  the verifier's cost per candidate batch and per patch, and the ONNX size;
* ``landing(...)``: lockstep Sim A landings with vision (seed 1; three: the latency from the first, the
  real-time factor the median over all), through the real code path (camera
  rig -> ``Capture`` -> ``VisionPipeline`` -> ``PlatformFusion`` -> planner -> SET_POSITION_TARGET): for
  every frame, the companion's processing latency (wall clock, from the step that takes the frame from
  the capture to the setpoint that step sends, p50/p99; target p99 <= 30 ms) and, on top, the modelled
  camera latency (sim time from the exposure to that step: readout/transfer + waiting for the loop);
  and the run's real-time factor (sim time / wall time; target >= 5x). On a shared machine the wall
  time is whatever the other processes leave; the CPU-bound figure (sim time / the larger of the loop
  process's and the render process's CPU time) is what two free cores would give. Also the touchdown
  error and the first marker detection range (target >= 25 m). ``run()`` flies Sim A and Sim B.

Speed targets against a baseline in the same run. The VM's speed varies 1.5-3x from run to run (and
by tens of % within one), so every speed figure is also given *at the reference speed*: that of a
machine on which the whole DGPS-only landing runs at ``REFERENCE_DGPS_RTF`` = 20x real time (issue 3's
target for it). The yardstick is that DGPS-only landing (the SITL, the estimator and the planner, all
Python/numpy, one process), flown in the same run right before and right after each measurement (three
of each, medians); a figure at the reference speed is the measured one x 20 / the yardstick's RTF. It is a
same-run ratio, not a second measurement: "at the reference speed" says what the figure would be on a
machine that meets the DGPS-only target, if both slow down alike (the vision landing is more OpenCV,
the yardstick more Python).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

REFERENCE_DGPS_RTF = 20.0        # the DGPS-only landing's lockstep RTF target (issue 3): the yardstick


def _fps(fn: Any, items: list[Any], reps: int) -> float:
    for it in items[:3]:
        fn(it)
    t0 = time.perf_counter()
    for _ in range(reps):
        for it in items:
            fn(it)
    return reps * len(items) / (time.perf_counter() - t0)


def landing(scenario: str = "sim_a_straight", seed: int = 1, reps: int = 3) -> dict[str, Any]:
    """Latency (the first of ``reps`` lockstep vision landings) and real-time factor (all of them, each
    against the DGPS-only yardstick flown right before and right after it; median and range)."""
    out: dict[str, Any] = {}

    def fly(r: int) -> float:
        res, rtf = _vision_landing(scenario, seed, timed=r == 0)
        out.update(res)
        return rtf

    # each yardstick flown before the next vision landing's render process starts
    rtfs, yard, ratios = _against_yardstick(fly, max(1, reps), scenario, seed)
    med = float(np.median(ratios))
    out[f"{scenario}_vision_lockstep_realtime_factor (target >= 5), median of {len(rtfs)}"] = \
        float(np.median(rtfs))
    out[f"{scenario}_dgps_only_lockstep_realtime_factor (yardstick, same run)"] = \
        " / ".join(f"{y:.2f}" for y in yard)
    out[f"{scenario}_vision_over_dgps_only_rtf, median (range)"] = \
        f"{med:.3f} ({min(ratios):.3f}-{max(ratios):.3f})"
    out[f"{scenario}_vision_rtf_at_reference_speed (target >= 5)"] = med * REFERENCE_DGPS_RTF
    return out


def _vision_landing(scenario: str, seed: int, timed: bool) -> tuple[dict[str, Any], float]:
    """One lockstep vision landing: (its figures, its real-time factor); ``timed``: with the per-frame
    frame-to-setpoint latency."""
    from companion.guidance.vision_source import VisionSource
    from sitl.harness.lockstep import LockstepLanding
    from sitl.scenario import load_scenario

    ll = LockstepLanding(load_scenario(scenario), seed=seed, vision=True)
    g = ll.guidance
    src = g.source
    assert isinstance(src, VisionSource)
    proc_ms: list[float] = []
    total_ms: list[float] = []
    step = g.step
    pending: list[tuple[float, float, float]] = []      # (exposure, step time, wall of that step)

    def timed_step(now_s: float) -> None:
        n0, sp0 = src.capture.stats.delivered, len(g.log.setpoints)
        t0 = time.perf_counter()
        step(now_s)
        dt = time.perf_counter() - t0
        if src.capture.stats.delivered > n0:
            pending.append((src.last_frame_exposure_s, now_s, dt))
        if len(g.log.setpoints) > sp0:
            # the first setpoint after the frame was fused: loop pacing (sim time between the two steps,
            # what it is in real time too) + the processing of the frame's step (+ this step's, if later)
            for exp, t_f, dt_f in pending:
                lat = (now_s - t_f) + dt_f + (dt if now_s > t_f else 0.0)
                proc_ms.append(1e3 * lat)
                total_ms.append(1e3 * (t_f - exp + lat))
            pending.clear()

    if timed:
        g.step = timed_step  # type: ignore[method-assign]
    t0 = os.times()
    run = ll.run()
    t1 = os.times()
    rtf = run.end_t_s / run.wall_time_s
    if not timed:
        return {}, rtf
    loop_cpu = (t1.user - t0.user) + (t1.system - t0.system)
    # the render child is reaped by the rig's close() at the end of run(): its CPU is the children's
    child_cpu = (t1.children_user - t0.children_user) + (t1.children_system - t0.children_system)
    from sitl.harness.report import build_report
    rep = build_report(run)
    td = rep.get("touchdown") or {}
    vis = rep.get("vision") or {}
    p = np.percentile
    out: dict[str, Any] = {
        f"{scenario}_frames_to_setpoint": len(proc_ms),
        "frame_to_setpoint_ms_p50 (frame taken -> setpoint)": float(p(proc_ms, 50)) if proc_ms else None,
        "frame_to_setpoint_ms_p99 (target <= 30)": float(p(proc_ms, 99)) if proc_ms else None,
        "exposure_to_setpoint_ms_p50 (incl. camera 33 ms)": float(p(total_ms, 50)) if total_ms else None,
        "exposure_to_setpoint_ms_p99": float(p(total_ms, 99)) if total_ms else None,
        f"{scenario}_vision_lockstep_rtf_cpu_bound (sim / max(loop, render) CPU)":
            run.end_t_s / max(loop_cpu, child_cpu, 1e-9),
        f"{scenario}_loop_cpu_s / render_cpu_s / wall_s": f"{loop_cpu:.2f} / {child_cpu:.2f} / "
                                                          f"{run.wall_time_s:.2f}",
        f"{scenario}_outcome / touchdown_error_m": f"{rep['outcome']} / {td.get('horizontal_error_m')}",
        f"{scenario}_first_marker_detection_m (target >= 25)": vis.get("first_marker_detection_range_m"),
    }
    return out, rtf


def _against_yardstick(measure: Callable[[int], float], n: int, scenario: str = "sim_a_straight",
                       seed: int = 1) -> tuple[list[float], list[float], list[float]]:
    """``measure(i)`` for i < n, each between two flights of the yardstick: (the n values, the n + 1
    yardstick RTFs, each value over the mean of the two yardstick RTFs around it)."""
    yard = [_dgps_rtf(scenario, seed)]
    vals: list[float] = []
    ratios: list[float] = []
    for i in range(n):
        vals.append(measure(i))
        yard.append(_dgps_rtf(scenario, seed))
        ratios.append(vals[-1] / (0.5 * (yard[-2] + yard[-1])))
    return vals, yard, ratios


def _dgps_rtf(scenario: str = "sim_a_straight", seed: int = 1) -> float:
    """The yardstick: the lockstep real-time factor of a whole DGPS-only landing."""
    from sitl.harness.lockstep import LockstepLanding
    from sitl.scenario import load_scenario
    run = LockstepLanding(load_scenario(scenario), seed=seed, vision=False).run()
    return run.end_t_s / run.wall_time_s


def run(n_views: int = 30, reps: int = 3, with_landing: bool = True) -> dict[str, Any]:
    from companion.vision.detection import DetectorConfig, TrackPrior
    from companion.vision.detector import MarkerDetector
    from companion.vision.verifier import DEFAULT_MODEL, default_verifier, rectify
    from tools import training_views as renderer

    prev_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        views = []
        for i in range(n_views):
            img, truth = renderer.random_view(900_000 + i, range_m=5.0 + 25.0 * i / max(1, n_views - 1),
                                              occlusion_prob=0.0)
            e = truth.outer_ellipse
            prior = None
            if truth.marker_visible and e is not None:
                a = max(e.semi_major_px, e.semi_minor_px)
                prior = TrackPrior((e.centre_px[0] + 3.0, e.centre_px[1] - 2.0), (a, a), 20.0)
            views.append((img, prior))
        with_prior = [v for v in views if v[1] is not None]
        det_on = MarkerDetector(DetectorConfig(verify=True))
        det_off = MarkerDetector(DetectorConfig(verify=False))
        det_nogate = MarkerDetector(DetectorConfig(gate=False, retry_gate=False, retry_near_frac=0.0,
                                                   pyramid_lazy=False))
        ver = default_verifier()
        gray0 = cv2.cvtColor(views[0][0], cv2.COLOR_BGR2GRAY)
        patches = np.stack([rectify(gray0, (320, 240), (20, 15), 0.0)] * 8)
        t0 = time.perf_counter()
        for _ in range(200):
            ver.probs(patches[:1])
        t1 = (time.perf_counter() - t0) / 200
        t0 = time.perf_counter()
        for _ in range(100):
            ver.probs(patches)
        t8 = (time.perf_counter() - t0) / 100
        # three measurements, each between two flights of the yardstick (a fps at the reference speed =
        # fps x 20 / the yardstick's RTF around it); medians
        def full_frame_fps(_: int) -> float:
            return _fps(lambda v: det_on.detect(v[0]), views, reps)

        fps_runs, yard, per_yard = _against_yardstick(full_frame_fps, 3)
        at_ref = [x * REFERENCE_DGPS_RTF for x in per_yard]
        out: dict[str, Any] = {
            "views": len(views),
            "full_frame_fps_verifier_on (target >= 100), median of 3": float(np.median(fps_runs)),
            "yardstick: DGPS-only landing RTF around them": " / ".join(f"{y:.2f}" for y in yard),
            "full_frame_fps_at_reference_speed (target >= 100)":
                f"{np.median(at_ref):.1f} ({min(at_ref):.1f}-{max(at_ref):.1f})",
            "full_frame_fps_verifier_off": _fps(lambda v: det_off.detect(v[0]), views, reps),
            "full_frame_fps_ungated (the old search path)": _fps(lambda v: det_nogate.detect(v[0]), views, 1),
            "prior_roi_fps_verifier_on": _fps(lambda v: det_on.detect(v[0], v[1]), with_prior, reps),
            "prior_roi_fps_verifier_off": _fps(lambda v: det_off.detect(v[0], v[1]), with_prior, reps),
            "verifier_ms_batch_of_1": 1e3 * t1,
            "verifier_ms_batch_of_8": 1e3 * t8,
            "onnx_bytes": DEFAULT_MODEL.stat().st_size,
        }
    finally:
        cv2.setNumThreads(prev_threads)
    if with_landing:
        out.update(landing())
        out.update(landing("sim_b_figure_eight"))
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:48s} {v:.4g}" if isinstance(v, float) else f"{k:48s} {v}")
