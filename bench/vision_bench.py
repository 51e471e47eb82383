"""Vision benchmark: detection frame rate at 640x480 on one core, and the CNN verifier's cost.

``run()`` returns a dict: frames per second of the full-frame search and of the prior-ROI fast path
(marker views from ``sitl.camera.renderer`` at 5-30 m), with and without the verifier, the verifier's
cost per candidate batch and per patch, and the ONNX size. OpenCV is pinned to one thread.
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np


def _fps(fn: Any, items: list[Any], reps: int) -> float:
    for it in items[:3]:
        fn(it)
    t0 = time.perf_counter()
    for _ in range(reps):
        for it in items:
            fn(it)
    return reps * len(items) / (time.perf_counter() - t0)


def run(n_views: int = 30, reps: int = 3) -> dict[str, Any]:
    from companion.vision.detector import DetectorConfig, MarkerDetector, TrackPrior
    from companion.vision.verifier import DEFAULT_MODEL, default_verifier, rectify
    from sitl.camera import renderer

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
        return {
            "views": len(views),
            "full_frame_fps_verifier_on": _fps(lambda v: det_on.detect(v[0]), views, reps),
            "full_frame_fps_verifier_off": _fps(lambda v: det_off.detect(v[0]), views, reps),
            "prior_roi_fps_verifier_on (target >= 100)": _fps(lambda v: det_on.detect(v[0], v[1]),
                                                              with_prior, reps),
            "prior_roi_fps_verifier_off": _fps(lambda v: det_off.detect(v[0], v[1]), with_prior, reps),
            "verifier_ms_batch_of_1": 1e3 * t1,
            "verifier_ms_batch_of_8": 1e3 * t8,
            "onnx_bytes": DEFAULT_MODEL.stat().st_size,
        }
    finally:
        cv2.setNumThreads(prev_threads)


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:48s} {v:.4g}" if isinstance(v, float) else f"{k:48s} {v}")
