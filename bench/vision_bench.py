"""Vision benchmark: detection frame rate at 640x480 on one core, the CNN verifier's cost, the
frame-to-setpoint latency and the lockstep real-time factor of a whole vision landing.

``run()`` returns a dict:

* frames per second of the full-frame search (three measurements: median and range; target >= 100) and
  of the prior-ROI fast path (marker views from ``sitl.camera.renderer`` at 5-30 m), with and without the
  verifier (OpenCV pinned to one thread); the verifier's cost per candidate batch and per patch, and the
  ONNX size;
* ``landing(...)``: lockstep landings with vision (seed 1, three times: the latency from the first, the
  real-time factor the median and range of all three), through the real code path (camera
  rig -> ``Capture`` -> ``VisionPipeline`` -> ``PlatformFusion`` -> planner -> SET_POSITION_TARGET): for
  every frame, the companion's processing latency (wall clock, from the step that takes the frame from
  the capture to the setpoint that step sends, p50/p99; target p99 <= 30 ms) and, on top, the modelled
  camera latency (sim time from the exposure to that step: readout/transfer + waiting for the loop);
  the run's real-time factor (sim time / wall time; target >= 5x) and the CPU seconds of the loop process
  and of the render process; the touchdown error and the first marker detection range (Sim A: target
  >= 25 m). Seeds 2 and 3 are flown once each for their touchdown and first detection. ``run()`` flies
  Sim A and Sim B.

Every figure is the raw one on this machine; on a shared machine the wall time is whatever the other
processes leave (``bench.run`` records the load average around the section).
"""

from __future__ import annotations

import os
import time
from typing import Any

import cv2
import numpy as np

from bench.figures import stats, target

SEEDS = (1, 2, 3)
FPS_REPEATS = 3


def _fps(fn: Any, items: list[Any], reps: int) -> float:
    for it in items[:3]:
        fn(it)
    t0 = time.perf_counter()
    for _ in range(reps):
        for it in items:
            fn(it)
    return reps * len(items) / (time.perf_counter() - t0)


def landing(scenario: str = "sim_a_straight", seed: int = 1, reps: int = 3,
            other_seeds: tuple[int, ...] = ()) -> dict[str, Any]:
    """Latency (the first of ``reps`` lockstep vision landings of ``seed``), real-time factor (all of them:
    median and range), and the touchdown and first detection of ``seed`` and ``other_seeds``."""
    out: dict[str, Any] = {}
    rtfs: list[float] = []
    for r in range(max(1, reps)):
        res, rtf = _vision_landing(scenario, seed, timed=r == 0)
        rtfs.append(rtf)
        if r == 0:
            out.update(res)
    out[f"{scenario}_vision_lockstep_realtime_factor"] = target(stats(rtfs), ">=", 5.0, "x")
    for s in other_seeds:
        res, _ = _vision_landing(scenario, s, timed=False)
        out.update(res)
    return out


def _vision_landing(scenario: str, seed: int, timed: bool) -> tuple[dict[str, Any], float]:
    """One lockstep vision landing: (its figures, its real-time factor); ``timed``: with the per-frame
    frame-to-setpoint latency and the processes' CPU time."""
    from companion.guidance.vision_source import VisionSource
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report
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
    rep = build_report(run)
    td = rep.get("touchdown") or {}
    vis = rep.get("vision") or {}
    first = vis.get("first_marker_detection_range_m")
    tag = f"{scenario}_seed{seed}"
    out: dict[str, Any] = {
        f"{tag}_outcome / success / touchdown_error_m":
            f"{rep['outcome']} / {rep['success']} / {td.get('horizontal_error_m')}",
        f"{tag}_first_marker_detection_m": (target(first, ">=", 25.0, "m") if scenario == "sim_a_straight"
                                            else first),
        f"{tag}_estimate_error_rms_m (vision + DGPS fusion, LANDING)": vis.get("estimate_error_rms_m"),
    }
    if not timed:
        return out, rtf
    loop_cpu = (t1.user - t0.user) + (t1.system - t0.system)
    # the render child is reaped by the rig's close() at the end of run(): its CPU is the children's
    child_cpu = (t1.children_user - t0.children_user) + (t1.children_system - t0.children_system)
    p = np.percentile
    out.update({
        f"{scenario}_frames_to_setpoint": len(proc_ms),
        f"{scenario}_frame_to_setpoint_ms_p50 (frame taken -> setpoint)":
            float(p(proc_ms, 50)) if proc_ms else None,
        f"{scenario}_frame_to_setpoint_ms_p99":
            target(float(p(proc_ms, 99)) if proc_ms else None, "<=", 30.0, "ms"),
        f"{scenario}_exposure_to_setpoint_ms_p50 (incl. camera 33 ms)":
            float(p(total_ms, 50)) if total_ms else None,
        f"{scenario}_exposure_to_setpoint_ms_p99": float(p(total_ms, 99)) if total_ms else None,
        f"{scenario}_simulated_s / loop_cpu_s / render_cpu_s / wall_s":
            f"{run.end_t_s:.2f} / {loop_cpu:.2f} / {child_cpu:.2f} / {run.wall_time_s:.2f}",
    })
    return out, rtf


def run(n_views: int = 30, reps: int = 3, with_landing: bool = True, quick: bool = False) -> dict[str, Any]:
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
        fps_runs = [_fps(lambda v: det_on.detect(v[0]), views, reps) for _ in range(FPS_REPEATS)]
        out: dict[str, Any] = {
            "views": len(views),
            "full_frame_fps_verifier_on": target(stats(fps_runs), ">=", 100.0, "fps"),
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
        for scenario in ("sim_a_straight", "sim_b_figure_eight"):
            out.update(landing(scenario, SEEDS[0], reps=1 if quick else 3,
                               other_seeds=() if quick else SEEDS[1:]))
    return out


if __name__ == "__main__":
    from bench.figures import flatten, fmt
    for k, v in flatten(run()):
        print(f"{k:56s} {fmt(v)}")
