"""Pure OpenCV renderer of the gimbaled camera's view, from TRUE poses.

``render(t_s, pose, intrinsics, scene, rng_seed)`` draws, in painter's order (the passes and effects in
``sitl.camera.render``):

1. ground plane NED z = 0 (``ground``): a procedural, periodic texture (grass, asphalt roads with lane
   markings; ``textures``: ``GROUND_RES_M`` per texel, ``GROUND_TILE_PX`` texels per tile, mip-mapped)
   warped with one homography; an east-west road runs along north = ``ROAD_EW_NORTH_M``, a north-south
   one along east = 0;
2. sky for rays less than ``HORIZON_MARGIN_RAD`` below the horizon;
3. decoys on the ground (discs, rings with wrong ratios, wheels, manholes) and the platform's shadow;
4. the ground vehicle (``vehicle``): a box ``body_length_m`` x ``body_width_m`` whose top is the roof at
   the platform's roof height, Lambert-shaded faces, wheels on the sides;
5. the landing marker (``marker``) on the roof by homography;
6. image-space occluder polygons; 7. motion blur (``effects``: a linear kernel along the image-plane
   motion of the image centre during the exposure, from the camera's angular rate and velocity);
   8. lighting (global gain, a soft shadow band); 9. sensor noise (gaussian, per channel).

A camera with lens distortion (``CameraIntrinsics.distortion``): passes 1-7 draw the ideal image on a
larger pinhole canvas, which is then remapped through the lens (``lens``: why, and the table) before the
occluders, lighting and noise.

Geometry is clipped in camera coordinates before projection (``projection``), so nothing crossing the
camera plane is mirrored; plane textures are masked by their clipped outline for the same reason. All
randomness comes from ``rng_seed`` (and the seeds stored in the scene); textures and noise banks are
memoised, and the ground pyramids persist in the texture store of ``default_textures`` unless a
``GroundTextures`` is given.
"""

from __future__ import annotations

import functools
import math
import os

import numpy as np

from sitl.camera.model import MIN_DEPTH_M, CameraIntrinsics, CameraPose
from sitl.camera.render.effects import (
    apply_blur,
    apply_lighting,
    apply_noise,
    motion_blur_vector,
    noise_bank_split,
)
from sitl.camera.render.ground import render_decoys, render_ground
from sitl.camera.render.lens import distorted_px, lens_remap
from sitl.camera.render.marker import render_marker
from sitl.camera.render.projection import Projector, fill_polygon
from sitl.camera.render.scene import RenderedFrame, SceneState
from sitl.camera.render.texture_store import store_for_environment
from sitl.camera.render.textures import GroundTextures
from sitl.camera.render.vehicle import render_vehicle, vehicle_hides_frame


@functools.lru_cache(maxsize=1)
def default_textures() -> GroundTextures:
    """The ground textures ``render`` uses unless given others, built once per process: the one place
    the environment chooses the texture store (``texture_store.texture_cache_dir``)."""
    return GroundTextures(store_for_environment(os.environ))


def render(
    t_s: float,
    pose: CameraPose,
    intrinsics: CameraIntrinsics,
    scene: SceneState,
    rng_seed: int,
    frame_id: int = 0,
    textures: GroundTextures | None = None,
) -> RenderedFrame:
    """Render one BGR frame (H x W x 3 uint8) of ``scene`` seen from ``pose`` at mid-exposure time ``t_s``.

    Deterministic in (pose, intrinsics, scene, rng_seed). ``textures``: the ground's (default:
    ``default_textures()``). Raises ``RenderError`` for inconsistent scenes.
    """
    tex = textures if textures is not None else default_textures()
    # a lens with distortion: the passes draw the ideal image on the remap's larger pinhole canvas
    remap = lens_remap(intrinsics) if intrinsics.has_distortion else None
    draw = remap.canvas if remap is not None else intrinsics
    w, h = draw.width_px, draw.height_px
    pr = Projector(pose, draw)
    img = np.empty((h, w, 3), np.uint8)
    ps = scene.platform
    blur = motion_blur_vector(pose, draw) if scene.motion_blur else (0.0, 0.0)
    # Motion blur by layer: the ground smears with the camera's motion over the ground, the vehicle and
    # its marker with the motion relative to the vehicle (chasing it, the roof barely moves in the image
    # while the ground streaks). The ground is blurred on its coarse warp (ground_scale > 1: a quarter
    # of the pixels), the vehicle in its own bounding box. A static vehicle with a full-resolution
    # ground (the detector's synthetic views) keeps the one blur of the whole frame.
    blur_v = blur
    if scene.motion_blur and ps is not None:
        blur_v = motion_blur_vector(pose, draw, ps.position_ned_m[2], ps.velocity_ned_m_s)
    coarse = scene.motion_blur and scene.ground_scale > 1 and not scene.decoys
    layered = coarse or math.hypot(blur_v[0] - blur[0], blur_v[1] - blur[1]) > 0.25
    # the vehicle's shadow paints over every pixel (low over the platform): no ground to draw
    hidden = ps is not None and vehicle_hides_frame(pr, scene)
    level = render_ground(img, pr, tex, scene.ground_seed, scene.ground_scale, blur if coarse else None,
                          hidden)
    render_decoys(img, pr, scene.decoys)
    if layered and not coarse:
        img = apply_blur(img, blur)
    marker_px: tuple[float, float] | None = None
    bbox = [math.inf, math.inf, -math.inf, -math.inf]
    if ps is not None:
        roof_visible = render_vehicle(img, pr, scene, bbox)
        if scene.marker is not None:
            if roof_visible:
                render_marker(img, pr, ps, scene.marker)
            # project_with_depth's arithmetic, on the one point and without its NaN array
            pc = pr.to_cam(np.asarray([ps.position_ned_m]))
            if pc[0, 2] > MIN_DEPTH_M:
                if remap is not None:
                    marker_px = distorted_px(intrinsics, pc[0])
                else:
                    u, v = pr.to_px(pc)[0].tolist()
                    marker_px = (u, v)
    if remap is None:
        for occ in scene.occluders:
            fill_polygon(img, np.asarray(occ.vertices_px, float), occ.color_bgr)
    if not layered:
        img = apply_blur(img, blur)
    elif math.isfinite(bbox[0]) and math.hypot(*blur_v) >= 0.75:
        # the vehicle's box, grown by the blur (its edges smear over the ground around it)
        m = int(math.ceil(math.hypot(*blur_v))) + 2
        x0, y0 = max(0, int(math.floor(bbox[0])) - m), max(0, int(math.floor(bbox[1])) - m)
        x1, y1 = min(w, int(math.ceil(bbox[2])) + m + 1), min(h, int(math.ceil(bbox[3])) + m + 1)
        if x1 - x0 >= 2 and y1 - y0 >= 2:
            img[y0:y1, x0:x1] = apply_blur(img[y0:y1, x0:x1], blur_v)
    if remap is not None:
        img = remap.apply(img, (intrinsics.width_px, intrinsics.height_px))
        for occ in scene.occluders:
            fill_polygon(img, np.asarray(occ.vertices_px, float), occ.color_bgr)
    img = apply_lighting(img, scene)
    # in place: every frame buffer here is this call's own (the warp's, a blur's or lighting's output)
    img = apply_noise(img, scene.noise_sigma, np.random.default_rng(rng_seed), inplace=True)
    return RenderedFrame(
        img,
        int(frame_id),
        float(t_s),
        intrinsics.exposure_s,
        pose,
        intrinsics,
        marker_px,
        (float(blur[0]), float(blur[1])),
        level,
    )


def warm_caches(intrinsics: CameraIntrinsics, scene: SceneState,
                textures: GroundTextures | None = None) -> None:
    """Build what the first ``render`` of ``scene`` would otherwise build (the ground texture's mip
    pyramid and its tiled copy, the noise bank, the lens's remap table): a render process calls it as it
    starts, beside the loop."""
    tex = textures if textures is not None else default_textures()
    tex.pyramid(scene.ground_seed)
    tex.tiled(scene.ground_seed)
    sq = int(round(scene.noise_sigma))
    if sq > 0:
        noise_bank_split(intrinsics.height_px, intrinsics.width_px, sq)
    if intrinsics.has_distortion:
        lens_remap(intrinsics)
