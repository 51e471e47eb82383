"""What the renderer draws besides the camera, and what it returns: frozen value objects and builders.

``SceneState`` holds the platform (true state), its marker, the vehicle body, decoys on the ground,
image-space occluders and lighting; ``RenderedFrame`` is one rendered camera frame. ``make_decoy`` /
``scatter_decoys`` build seeded decoys; ``scene_for_platform`` is the SITL loop's scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from companion.common.frames import Vec3
from companion.common.marker import PadSpec, load_marker
from sitl.camera.model import CameraIntrinsics, CameraPose
from sitl.types import PlatformState

DECOY_KINDS = ("disc", "ring", "rings", "wheel", "manhole")


class RenderError(ValueError):
    """Inconsistent scene or render request."""


@dataclass(frozen=True, slots=True)
class Decoy:
    """An elliptical thing on the ground that is not the marker.

    ``centre_ned_m``: centre (z = 0 for the ground); ``radius_m``: outer radius along its major axis;
    ``aspect``: minor/major ratio of its ground shape (1 = circle); ``angle_rad``: major axis from north
    towards east; ``layers``: (radius fraction, gray level 0..255) drawn outermost first; build with
    ``make_decoy``.
    """

    kind: str
    centre_ned_m: Vec3
    radius_m: float
    layers: tuple[tuple[float, int], ...]
    aspect: float = 1.0
    angle_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class ShadowBand:
    """Image-space soft shadow: pixels within ``half_width_px`` of the line through the image centre
    shifted by ``offset_px`` along its normal at ``angle_rad`` (from +u towards +v) are multiplied by
    ``darkness`` (0..1), with a ``softness_px`` linear ramp at both edges."""

    angle_rad: float
    offset_px: float
    half_width_px: float
    darkness: float = 0.55
    softness_px: float = 6.0


@dataclass(frozen=True, slots=True)
class Occluder:
    """Image-space occluding polygon (pixels, (u, v) vertices) of a uniform BGR colour."""

    vertices_px: tuple[tuple[float, float], ...]
    color_bgr: tuple[int, int, int] = (40, 60, 50)


@dataclass(frozen=True, slots=True)
class SceneState:
    """Everything the renderer draws besides the camera.

    ``platform``: the roof centre (NED, z = -roof height) and heading, or None for no vehicle;
    ``marker``: the pad on the roof (either design), or None (vehicle without marker);
    ``gain``: global brightness multiplier; ``noise_sigma``: gray levels (1-sigma), 0 = none;
    ``motion_blur``: apply the camera-motion blur; ``ground_scale``: 1 = ground texture at full image
    resolution; 2 = rendered at half resolution (one mip level coarser) and upscaled, a smoother ground
    for ~1/4 of the warp's cost (the SITL flight loop; the detector test sets keep 1).
    """

    platform: PlatformState | None = None
    marker: PadSpec | None = None
    body_length_m: float = 4.5
    body_width_m: float = 2.0
    body_clearance_m: float = 0.30
    body_color_bgr: tuple[int, int, int] = (70, 58, 52)
    decoys: tuple[Decoy, ...] = ()
    occluders: tuple[Occluder, ...] = ()
    shadow: ShadowBand | None = None
    gain: float = 1.0
    noise_sigma: float = 2.0
    motion_blur: bool = True
    ground_seed: int = 0
    ground_scale: int = 1


@dataclass(frozen=True, slots=True)
class RenderedFrame:
    """One camera frame. ``exposure_mid_s``: the time the pose refers to (mid-exposure, s);
    ``marker_centre_px``: projection of the true roof centre (None if behind the camera or no
    marker; may lie outside the image); ``blur_px``: motion-blur vector (du, dv) over the exposure."""

    image_bgr: np.ndarray
    frame_id: int
    exposure_mid_s: float
    exposure_s: float
    pose: CameraPose
    intrinsics: CameraIntrinsics
    marker_centre_px: tuple[float, float] | None
    blur_px: tuple[float, float]
    ground_mip_level: int


def make_decoy(
    kind: str,
    centre_ned_m: Vec3,
    radius_m: float,
    rng: np.random.Generator | None = None,
    aspect: float = 1.0,
    angle_rad: float = 0.0,
) -> Decoy:
    """A decoy of ``kind`` (see ``DECOY_KINDS``) with plausible layers; ``rng`` varies colours/ratios."""
    g = rng if rng is not None else np.random.default_rng(0)
    if kind == "disc":
        layers: tuple[tuple[float, int], ...] = ((1.0, int(g.integers(10, 90))),)
    elif kind == "ring":
        dark = int(g.integers(5, 60))
        layers = ((1.0, dark), (float(g.uniform(0.35, 0.9)), int(g.integers(160, 250))))
    elif kind == "rings":
        # concentric rings with ratios that are NOT the marker's: evenly spaced or random
        n = int(g.integers(2, 5))
        ratios = np.sort(g.uniform(0.15, 0.95, n))[::-1]
        dark, light = int(g.integers(5, 60)), int(g.integers(170, 250))
        ls = [(1.0, dark)]
        for i, r in enumerate(ratios):
            ls.append((float(r), light if i % 2 == 0 else dark))
        layers = tuple(ls)
    elif kind == "wheel":
        layers = (
            (1.0, int(g.integers(15, 35))),
            (float(g.uniform(0.5, 0.65)), int(g.integers(110, 170))),
            (float(g.uniform(0.12, 0.25)), int(g.integers(40, 80))),
        )
    elif kind == "manhole":
        base = int(g.integers(60, 110))
        layers = ((1.0, base - 30), (0.93, base), (float(g.uniform(0.3, 0.6)), base - 15))
    else:
        raise RenderError(f"unknown decoy kind {kind!r}; expected one of {DECOY_KINDS}")
    return Decoy(
        kind,
        cast(Vec3, tuple(float(x) for x in centre_ned_m)),
        float(radius_m),
        layers,
        float(aspect),
        float(angle_rad),
    )


def scatter_decoys(
    seed: int, centre_ned_m: Vec3, radius_m: float, count: int, size_range_m: tuple[float, float] = (0.2, 0.9)
) -> tuple[Decoy, ...]:
    """``count`` random decoys on the ground (z = 0) within ``radius_m`` of ``centre_ned_m`` (seeded)."""
    g = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        r = radius_m * math.sqrt(float(g.uniform()))
        a = float(g.uniform(0.0, 2.0 * math.pi))
        c = (centre_ned_m[0] + r * math.cos(a), centre_ned_m[1] + r * math.sin(a), 0.0)
        kind = DECOY_KINDS[int(g.integers(0, len(DECOY_KINDS)))]
        aspect = 1.0 if g.uniform() < 0.7 else float(g.uniform(0.5, 0.95))
        out.append(
            make_decoy(kind, c, float(g.uniform(*size_range_m)), g, aspect, float(g.uniform(0.0, math.pi)))
        )
    return tuple(out)


def scene_for_platform(
    platform: PlatformState | None,
    marker: PadSpec | None = None,
    decoys: tuple[Decoy, ...] = (),
    **kw: Any,
) -> SceneState:
    """SceneState for the SITL loop: the platform (true state) with the default marker on its roof;
    ``kw``: further ``SceneState`` fields."""
    return SceneState(
        platform=platform, marker=marker if marker is not None else load_marker(), decoys=decoys, **kw
    )
