"""The renderer's shortcuts draw exactly what the plain passes draw: the batched vehicle pass against a
polygon-at-a-time reference, the skipped ground under a frame-filling shadow against the drawn one."""

from __future__ import annotations

import numpy as np
import pytest

from companion.common.marker import load_marker
from sitl.camera import renderer
from sitl.camera.model import CameraIntrinsics, CameraPose, look_at_rotation
from sitl.camera.render.projection import Projector, ellipse_ring, fill_polygon, platform_axes
from sitl.camera.render.scene import SceneState, scatter_decoys
from sitl.camera.render.vehicle import render_vehicle, shade, vehicle_hides_frame
from sitl.types import PlatformState

INTR = CameraIntrinsics()


def _reference_vehicle(img: np.ndarray, pr: Projector, scene: SceneState, bbox: list[float]) -> bool:
    """The vehicle pass one polygon at a time (the renderer's arithmetic before batching)."""
    ps = scene.platform
    assert ps is not None
    fwd, right = platform_axes(ps.heading_rad)
    down = np.array([0.0, 0.0, 1.0])
    centre = np.asarray(ps.position_ned_m, float)
    hl, hw = scene.body_length_m / 2.0, scene.body_width_m / 2.0
    base = np.array([centre[0], centre[1], 0.0])
    sh = [base + sx * (hl + 0.3) * fwd + sy * (hw + 0.3) * right
          for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    fill_polygon(img, pr.clipped_px(np.array(sh)), (28, 34, 30), bbox)
    z_top, z_bot = centre[2], -scene.body_clearance_m
    top_col = tuple(min(255, int(x * 1.15)) for x in scene.body_color_bgr)

    def corner(sx: float, sy: float, z: float) -> np.ndarray:
        return base + sx * hl * fwd + sy * hw * right + z * down

    if z_top >= z_bot:
        if pr.c[2] >= z_top:
            return False
        top = [corner(sx, sy, z_top) for sx, sy in ((1, -1), (1, 1), (-1, 1), (-1, -1))]
        fill_polygon(img, pr.clipped_px(np.array(top)), shade(-down, top_col), bbox)  # type: ignore[arg-type]
        return True
    faces = [
        ([(1, -1, z_top), (1, 1, z_top), (-1, 1, z_top), (-1, -1, z_top)], -down, top_col),
        ([(1, -1, z_top), (1, 1, z_top), (1, 1, z_bot), (1, -1, z_bot)], fwd, scene.body_color_bgr),
        ([(-1, -1, z_top), (-1, 1, z_top), (-1, 1, z_bot), (-1, -1, z_bot)], -fwd, scene.body_color_bgr),
        ([(1, 1, z_top), (-1, 1, z_top), (-1, 1, z_bot), (1, 1, z_bot)], right, scene.body_color_bgr),
        ([(1, -1, z_top), (-1, -1, z_top), (-1, -1, z_bot), (1, -1, z_bot)], -right, scene.body_color_bgr),
    ]
    roof = False
    for i, (cs, normal, col) in enumerate(faces):
        pts = np.array([corner(*c) for c in cs])
        if (pts.mean(axis=0) - pr.c) @ normal >= 0.0:
            continue
        fill_polygon(img, pr.clipped_px(pts), shade(normal, col), bbox)  # type: ignore[arg-type]
        roof |= i == 0
    wheel_r = min(0.38, scene.body_clearance_m + 0.1)
    for side in (1.0, -1.0):
        for ax in (hl - 0.9, -(hl - 0.9)):
            wc = base + ax * fwd + side * (hw + 0.02) * right + (-wheel_r) * down
            if (wc - pr.c) @ (side * right) >= 0.0:
                continue
            tyre = ellipse_ring(wc, fwd * wheel_r, down * wheel_r, 20)
            fill_polygon(img, pr.clipped_px(tyre), (22, 22, 24), bbox)
            hub = ellipse_ring(wc + side * 0.01 * right, fwd * wheel_r * 0.45, down * wheel_r * 0.45, 12)
            fill_polygon(img, pr.clipped_px(hub), (120, 120, 125), bbox)
    return roof


def _views(seed: int, n: int, low: bool) -> list[tuple[CameraPose, SceneState]]:
    g = np.random.default_rng(seed)
    out = []
    for i in range(n):
        roof = float(g.choice([0.0, 1.6, 2.0]))
        pos = (float(g.uniform(-60, 60)), float(g.uniform(-60, 60)), -roof)
        ps = PlatformState(0.0, pos, (0.0, 3.0, 0.0), (0.0, 0.0, 0.0), float(g.uniform(-3.2, 3.2)))
        c = np.asarray(ps.position_ned_m)
        if low:  # low over the roof / bed, looking roughly down
            cam = c + np.array([g.uniform(-2, 2), g.uniform(-1, 1), -g.uniform(0.1, 1.6)])
            tgt = cam + np.array([g.normal(0, 0.4), g.normal(0, 0.4), 1.0])
        else:  # anywhere around, some very close to or beside the box (clipped polygons)
            cam = c + np.array([g.normal(0, 4), g.normal(0, 4), -abs(g.normal(0, 4)) - 0.05])
            tgt = c + g.normal(0, 1, 3) * np.array([1.0, 1.0, 0.2])
        rot = look_at_rotation(tuple(cam), tuple(tgt), float(g.uniform(-1, 1)))
        pose = CameraPose.from_matrix(tuple(cam), rot, tuple(g.normal(0, 0.5, 3)), (0.0, 3.0, 0.0))
        scene = SceneState(platform=ps, marker=load_marker(), ground_scale=int(g.choice([1, 2])),
                             body_color_bgr=tuple(int(x) for x in g.integers(25, 140, 3)),  # type: ignore[arg-type]
                             decoys=scatter_decoys(i, (c[0], c[1], 0.0), 5.0, 3) if i % 3 == 0 else ())
        out.append((pose, scene))
    return out


@pytest.mark.parametrize("low", [False, True])
def test_batched_vehicle_pass_matches_per_polygon(low: bool) -> None:
    base = np.random.default_rng(1).integers(0, 255, (INTR.height_px, INTR.width_px, 3)).astype(np.uint8)
    drawn = 0
    for pose, scene in _views(7 if low else 8, 150, low):
        pr = Projector(pose, INTR)
        got, want = base.copy(), base.copy()
        bb_got, bb_want = [np.inf, np.inf, -np.inf, -np.inf], [np.inf, np.inf, -np.inf, -np.inf]
        assert render_vehicle(got, pr, scene, bb_got) == _reference_vehicle(want, pr, scene, bb_want)
        assert np.array_equal(got, want)
        assert bb_got == bb_want
        drawn += not np.array_equal(got, base)
    assert drawn > 50


def test_ground_skipped_under_a_frame_filling_shadow_is_identical(monkeypatch: pytest.MonkeyPatch) -> None:
    views = [(p, s) for p, s in _views(3, 200, True) if vehicle_hides_frame(Projector(p, INTR), s)]
    assert len(views) >= 10
    got = [renderer.render(0.1, p, INTR, s, i, i) for i, (p, s) in enumerate(views)]
    monkeypatch.setattr(renderer, "vehicle_hides_frame", lambda pr, scene: False)
    want = [renderer.render(0.1, p, INTR, s, i, i) for i, (p, s) in enumerate(views)]
    for a, b in zip(got, want):
        assert np.array_equal(a.image_bgr, b.image_bgr)
        assert (a.marker_centre_px, a.blur_px, a.ground_mip_level) == (b.marker_centre_px, b.blur_px,
                                                                         b.ground_mip_level)


def test_frames_are_fresh_buffers() -> None:
    """The noise is added in place: each frame still owns its buffer, and repeats are equal."""
    pose, scene = _views(5, 1, True)[0]
    a, b = renderer.render(0.0, pose, INTR, scene, 9), renderer.render(0.0, pose, INTR, scene, 9)
    assert np.array_equal(a.image_bgr, b.image_bgr)
    assert not np.shares_memory(a.image_bgr, b.image_bgr)
    assert a.image_bgr.flags.c_contiguous and a.image_bgr.flags.writeable
