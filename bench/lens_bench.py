"""Lens distortion: what the calibration buys in flight, and what the distortion costs.

``python -m bench.lens_bench [--seeds 1 2 3]`` prints, on this machine (CPU model, cores, load average
before and after):

* lockstep vision landings of ``sim_a_wide_lens`` (k1 = -0.25, k2 = 0.08) with the companion given the
  true calibration (``sitl camera-calibration``) and without it (the nominal pinhole): the touchdown, the
  fused estimate's error, and the error of every raw vision fix against the true marker centre at its
  exposure (horizontal, m: rms, 95th percentile, max), all fixes and those whose marker centre lay in the
  outer part of the image (more than ``OUTER_FRAC`` of the half-diagonal from the principal point);
* the renderer's cost per frame with and without the lens (wall and CPU, median and range, the two
  cameras alternating frame by frame), and ``undistort_detection``'s cost per detection.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from typing import Any

import numpy as np

OUTER_FRAC = 0.5


def machine() -> dict[str, Any]:
    """CPU model, core count and the 1-minute load average now."""
    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            model = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), model)
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2)}


def _stats(errs: list[float]) -> dict[str, Any]:
    if not errs:
        return {"n": 0}
    a = np.asarray(errs)
    return {"n": int(a.size), "rms_m": round(float(np.sqrt(np.mean(a * a))), 4),
            "p95_m": round(float(np.percentile(a, 95)), 4), "max_m": round(float(a.max()), 4)}


def fly(scenario: str, seed: int, calibrated: bool, distortion_only: bool = False) -> dict[str, Any]:
    """One lockstep vision landing; the raw vision fixes' errors against truth. distortion_only: the
    scenario's camera with the nominal focal length and principal point (only the lens distortion left)."""
    import dataclasses

    from companion.common.frames import ned_to_enu
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report
    from sitl.scenario import load_scenario

    sc = load_scenario(scenario)
    if distortion_only:
        nominal_k = dataclasses.replace(sc.camera, focal_px=(), principal_point_px=())
        sc = dataclasses.replace(sc, camera=nominal_k)
    cam = sc.camera.lens() if calibrated else None
    landing = LockstepLanding(sc, seed=seed, vision=True, camera=cam)
    pipeline = landing.guidance.source.vision       # type: ignore[attr-defined]
    intr = sc.camera.lens()
    half_diag = 0.5 * math.hypot(intr.width_px, intr.height_px)
    errs: list[float] = []
    outer: list[float] = []
    finish = pipeline.finish

    def recording_finish(job: Any, dets: Any) -> Any:
        res = finish(job, dets)
        if res.fix is not None and res.marker is not None:
            truth = ned_to_enu(landing.sim.platform_path.state(res.fix.measured_at_s).position_ned_m)
            e = math.hypot(res.fix.position_enu_m[0] - truth[0], res.fix.position_enu_m[1] - truth[1])
            errs.append(e)
            u, v = res.marker.center_px
            if math.hypot(u - intr.cx_px, v - intr.cy_px) > OUTER_FRAC * half_diag:
                outer.append(e)
        return res

    pipeline.finish = recording_finish
    t0 = time.perf_counter()
    rep = build_report(landing.run())
    td = rep["touchdown"]
    return {"success": rep["success"], "outcome": rep["outcome"],
            "touchdown_error_m": td["horizontal_error_m"],
            "touchdown_speed_m_s": td["horizontal_relative_speed_m_s"],
            "estimate_error_rms_m": rep["vision"]["estimate_error_rms_m"],
            "fixes_all": _stats(errs), "fixes_outer": _stats(outer),
            "wall_s": round(time.perf_counter() - t0, 1)}


def _summary(ts: list[float]) -> dict[str, float]:
    return {"median": round(float(np.median(ts)), 2), "min": round(min(ts), 2), "max": round(max(ts), 2)}


def render_cost(frames: int = 40) -> dict[str, Any]:
    """ms per rendered frame (wall and this process's CPU), the flight loop's scene (ground at half
    resolution), oblique 25 m view, one OpenCV thread (as the render process runs). The two cameras
    alternate frame by frame, so both see the machine's load alike; the ratio is the lens's cost."""
    import cv2

    from companion.common.marker import load_marker
    from sitl.camera.model import CameraIntrinsics, CameraPose, look_at_rotation
    from sitl.camera.render.scene import scene_for_platform
    from sitl.camera.renderer import render
    from sitl.scenario import load_scenario
    from sitl.types import PlatformState

    ps = PlatformState(0.0, (7.0, 50.0, -2.0), (0.0, 3.0, 0.0), (0.0, 0.0, 0.0), math.radians(90.0))
    scene = scene_for_platform(ps, load_marker(), ground_scale=2)
    cam = (-5.0, 30.0, -15.0)
    pose = CameraPose.from_matrix(cam, look_at_rotation(cam, ps.position_ned_m), (0.3, 0.5, 0.0))
    cams = {"pinhole": CameraIntrinsics(),
            "wide_lens": CameraIntrinsics.from_spec(load_scenario("sim_a_wide_lens").camera)}
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    wall: dict[str, list[float]] = {k: [] for k in cams}
    cpu: dict[str, list[float]] = {k: [] for k in cams}
    try:
        for intr in cams.values():
            render(0.0, pose, intr, scene, 0)              # caches (the remap table) outside the timing
        for k in range(frames):
            for name, intr in cams.items():
                t0, c0 = time.perf_counter(), time.process_time()
                render(k / 30.0, pose, intr, scene, k)
                wall[name].append((time.perf_counter() - t0) * 1e3)
                cpu[name].append((time.process_time() - c0) * 1e3)
    finally:
        cv2.setNumThreads(threads)
    out: dict[str, Any] = {}
    for name in cams:
        out[f"render_{name}_ms"] = {"wall": _summary(wall[name]), "cpu": _summary(cpu[name])}
    ratio = float(np.median(cpu["wide_lens"]) / np.median(cpu["pinhole"]))
    out["render_wide_over_pinhole_cpu"] = round(ratio, 2)
    return out


def undistort_cost(n: int = 2000) -> dict[str, Any]:
    """µs per ``undistort_detection`` of a near detection with its conic."""
    from companion.vision.detection import Detection
    from companion.vision.geometry import undistort_detection
    from sitl.scenario import load_scenario

    intr = load_scenario("sim_a_wide_lens").camera.lens()
    det = Detection("near", (420.0, 300.0), (40.0, 30.0), 20.0, 0.9, True, 0.9, 5,
                    (420.0, 300.0, 40.0, 30.0, 20.0))
    undistort_detection(det, intr)
    wall, cpu = [], []
    for _ in range(5):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            undistort_detection(det, intr)
        wall.append((time.perf_counter() - t0) / n * 1e6)
        cpu.append((time.process_time() - c0) / n * 1e6)
    return {"undistort_detection_us": {"wall": _summary(wall), "cpu": _summary(cpu)}}


def run(seeds: tuple[int, ...] = (1, 2, 3)) -> dict[str, Any]:
    out: dict[str, Any] = {"machine_before": machine()}
    for seed in seeds:
        for dist_only in (False, True):
            for calibrated in (True, False):
                key = (f"sim_a_wide_lens{'_distortion_only' if dist_only else ''}_seed{seed}_"
                       f"{'calibrated' if calibrated else 'pinhole_assumed'}")
                out[key] = fly("sim_a_wide_lens", seed, calibrated, dist_only)
    out.update(render_cost())
    out.update(undistort_cost())
    out["machine_after"] = machine()
    return out


def main(argv: list[str] | None = None) -> int:
    import json

    ap = argparse.ArgumentParser(prog="python -m bench.lens_bench")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    args = ap.parse_args(argv)
    for k, v in run(tuple(args.seeds)).items():
        print(f"{k:48s} {json.dumps(v)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
