"""Camera renderer / stream benchmark: ``run() -> dict`` of ms per 640x480 frame."""

from __future__ import annotations

import math
import time

import numpy as np


def _median_ms(fn, n: int) -> tuple[float, float]:  # noqa: ANN001
    fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts)), float(np.percentile(ts, 95))


def run(frames: int = 60) -> dict:
    import cv2

    from companion.common.marker import load_marker
    from sitl.camera.model import CameraIntrinsics, CameraPose, look_at_rotation
    from sitl.camera.render.scene import SceneState, ShadowBand, scatter_decoys
    from sitl.camera.renderer import render
    from sitl.camera.stream import encode_frame_strip
    from sitl.types import PlatformState
    from tools.training_views import random_view

    intr = CameraIntrinsics()
    ps = PlatformState(0.0, (7.0, 50.0, -2.0), (0.0, 3.0, 0.0), (0.0, 0.0, 0.0), math.radians(90.0))
    scene = SceneState(
        platform=ps,
        marker=load_marker(),
        decoys=scatter_decoys(1, (7.0, 50.0, 0.0), 15.0, 8),
        shadow=ShadowBand(0.5, 30.0, 60.0),
    )
    out: dict = {"resolution": f"{intr.width_px}x{intr.height_px}"}
    for name, cam in (
        ("nadir_10m", (7.0, 50.0, -12.0)),
        ("oblique_25m", (-5.0, 30.0, -15.0)),
        ("far_horizon", (-40.0, 0.0, -20.0)),
    ):
        pose = CameraPose.from_matrix(cam, look_at_rotation(cam, ps.position_ned_m), (0.3, 0.5, 0.0))

        def one(pose: CameraPose = pose, k: list[int] = [0]) -> None:  # noqa: B006 - frame counter
            k[0] += 1
            render(k[0] / 30.0, pose, intr, scene, k[0])

        med, p95 = _median_ms(one, frames)
        out[f"render_{name}_ms_median"] = round(med, 2)
        out[f"render_{name}_ms_p95"] = round(p95, 2)
    # the SITL flight loop's setting (``CameraRig``): the ground at half resolution, upscaled
    import dataclasses
    coarse = dataclasses.replace(scene, ground_scale=2)
    for name, cam in (("nadir_10m", (7.0, 50.0, -12.0)), ("oblique_25m", (-5.0, 30.0, -15.0))):
        pz = CameraPose.from_matrix(cam, look_at_rotation(cam, ps.position_ned_m), (0.3, 0.5, 0.0))
        med, _ = _median_ms(lambda pz=pz: render(0.0, pz, intr, coarse, 1), frames)
        out[f"render_{name}_flight_rig_ground_scale2_ms_median"] = round(med, 2)
    img = render(0.0, pose, intr, scene, 0).image_bgr
    med, _ = _median_ms(
        lambda: cv2.imencode(".jpg", encode_frame_strip(img, 1, 0.1), [cv2.IMWRITE_JPEG_QUALITY, 85]), frames
    )
    out["strip_plus_jpeg_ms_median"] = round(med, 2)
    s = [0]

    def rv() -> None:
        s[0] += 1
        random_view(s[0])

    med, _ = _median_ms(rv, max(10, frames // 3))
    out["random_view_ms_median"] = round(med, 2)
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k}: {v}")
