"""The camera faults of a scenario's ``[faults]`` table, applied to rendered frames, in lockstep and in
real time with the same semantics:

* ``camera_stall_s = [t0, t1]``: no frame whose mid-exposure falls in the window is delivered;
* ``marker_occluded_s = [t0, t1]``: the lens is covered: frames keep coming (with their frame id and
  exposure time) but show only dark noise (mean 30, sd 4, seeded by the exposure time in ms).

``apply_camera_faults`` returns the frame to deliver (the same object, or a copy with the covered image)
or None; ``FaultyFrameSink`` wraps a rig's sink with it (``sitl run --camera-port``'s MJPEG stream).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from sitl.camera.render.scene import RenderedFrame
from sitl.scenario import in_window


def covered_lens_image(shape: tuple[int, ...], exposure_mid_s: float) -> np.ndarray:
    """A covered lens: dark Gaussian noise (mean 30, sd 4), the same for the same exposure time."""
    n = np.random.default_rng(int(exposure_mid_s * 1e3)).standard_normal(shape, dtype=np.float32)
    n *= 4.0
    n += 30.0
    np.clip(n, 0.0, 255.0, out=n)
    return n.astype(np.uint8)


def apply_camera_faults(faults: Any, frame: RenderedFrame) -> RenderedFrame | None:
    """``frame`` as the faulty camera delivers it (``faults``: a ``FaultSpec``), or None (stalled)."""
    t = frame.exposure_mid_s
    if in_window(faults.camera_stall_s, t):
        return None
    if in_window(faults.marker_occluded_s, t):
        return dataclasses.replace(frame, image_bgr=covered_lens_image(frame.image_bgr.shape, t),
                                   marker_centre_px=None)
    return frame


def has_camera_faults(faults: Any) -> bool:
    return bool(faults.camera_stall_s or faults.marker_occluded_s)


class FaultyFrameSink:
    """A rig sink that applies the scenario's camera faults before handing frames on; counts them."""

    def __init__(self, sink: Callable[[RenderedFrame], Any], faults: Any) -> None:
        self.sink = sink
        self.faults = faults
        self.stalled = 0          # frames not delivered (camera_stall_s)
        self.covered = 0          # frames delivered covered (marker_occluded_s)

    def __call__(self, frame: RenderedFrame) -> None:
        out = apply_camera_faults(self.faults, frame)
        if out is None:
            self.stalled += 1
            return
        if out is not frame:
            self.covered += 1
        self.sink(out)
