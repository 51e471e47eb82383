"""Pure OpenCV renderer of the gimbaled camera's view, from TRUE poses, plus a synthetic-data generator.

``render(t_s, pose, intrinsics, scene, rng_seed)`` draws, in painter's order:

1. ground plane NED z = 0: a procedural, periodic texture (grass, asphalt roads with lane markings;
   ``GROUND_RES_M`` per texel, ``GROUND_TILE_PX`` texels per tile, mip-mapped) warped with one
   homography (``cv2.warpPerspective``, ``BORDER_WRAP`` tiles it); texture rows = north, columns = east;
   an east-west road runs along north = ``ROAD_EW_NORTH_M``, a north-south one along east = 0;
2. sky for rays less than ``HORIZON_MARGIN_RAD`` below the horizon;
3. decoys on the ground (discs, rings with wrong ratios, wheels, manholes) and the platform's shadow;
4. the ground vehicle: a box ``body_length_m`` x ``body_width_m`` whose top is the roof at the
   platform's roof height, Lambert-shaded faces (back faces culled; the convex box needs no z-buffer),
   wheels on the sides;
5. the landing marker (``draw_marker`` texture, mip-mapped) on the roof by homography, centre = roof
   centre, marker +x = platform heading, marker +y = the platform's left (the board as drawn is seen
   from above with its +column edge forward);
6. image-space occluder polygons; 7. motion blur (linear kernel along the image-plane motion of the
   image centre during the exposure, from the camera's angular rate and velocity); 8. lighting (global
   gain, a soft shadow band); 9. sensor noise (gaussian, per channel).

Every polygon is clipped in camera coordinates against the near plane and a widened frustum before
projection (Sutherland-Hodgman), so geometry crossing the camera plane is cut, never mirrored; plane
textures are masked by their clipped outline for the same reason. All randomness comes from
``rng_seed`` (and the seeds stored in the scene); textures and noise banks are memoised.

Ground truth for detector training: ``random_view`` / ``random_decoy_view``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import math
import os
from dataclasses import dataclass

import cv2
import numpy as np

from companion.common.frames import Vec3
from companion.common.marker import MarkerSpec, draw_marker, load_marker
from sitl.camera.model import (
    MIN_DEPTH_M,
    CameraIntrinsics,
    CameraPose,
    look_at_rotation,
    project_with_depth,
)
from sitl.types import PlatformState

GROUND_RES_M = 0.05  # metres per ground texel (mip level 0)
GROUND_TILE_PX = 1024  # texels per tile side (51.2 m)
ROAD_EW_NORTH_M = 7.0  # the east-west road's centre line (paper scenario A drives along it)
ROAD_HALF_WIDTH_M = 3.5
HORIZON_MARGIN_RAD = math.radians(0.5)
NEAR_M = 0.03  # near clipping plane (m)
FRUSTUM_MARGIN = 2.0  # clip frustum = this many times the half field of view (tan)
SKY_BGR = (235, 205, 170)
SUN_DIR_NED = (-0.40, -0.40, -0.82)  # towards the sun (unit-ish): from the north-west, high
MARKER_PPM_LEVELS = (25.0, 50.0, 100.0, 200.0, 400.0, 800.0, 1600.0)


class RenderError(ValueError):
    """Inconsistent scene or render request."""


# -- scene value objects ---------------------------------------------------------------------------

DECOY_KINDS = ("disc", "ring", "rings", "wheel", "manhole")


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
    ``marker``: the marker on the roof, or None (vehicle without marker);
    ``gain``: global brightness multiplier; ``noise_sigma``: gray levels (1-sigma), 0 = none;
    ``motion_blur``: apply the camera-motion blur; ``ground_scale``: 1 = ground texture at full image
    resolution; 2 = rendered at half resolution (one mip level coarser) and upscaled, a smoother ground
    for ~1/4 of the warp's cost (the SITL flight loop; the detector test sets keep 1).
    """

    platform: PlatformState | None = None
    marker: MarkerSpec | None = None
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


@dataclass(frozen=True, slots=True)
class EllipsePx:
    """An ellipse in the image: centre (u, v) px, semi-axes (major >= minor) px, major-axis angle in
    degrees from +u towards +v, in [0, 180)."""

    centre_px: tuple[float, float]
    semi_major_px: float
    semi_minor_px: float
    angle_deg: float


@dataclass(frozen=True, slots=True)
class ViewTruth:
    """Ground truth of a synthetic view.

    ``marker_present``: a marker is in the scene; ``marker_visible``: its outer ring is at least half
    visible (inside the image and not occluded) with a semi-minor axis >= 3 px; ``visible_fraction``:
    visible part of the outer disc area; ``marker_centre_px``: projected true centre (differs from the
    ellipse centre under perspective); ``outer_ellipse``: the projected outer ring edge;
    ``marker_x_angle_deg``:
    direction of marker +x (platform forward) in the image, from +u towards +v; ``decoys``: projected
    outlines of the decoys whose centres are in front of the camera; ``range_m``: camera to marker
    centre (or to the looked-at decoy); ``off_nadir_deg``: angle between the line of sight and the vertical.
    """

    marker_present: bool
    marker_visible: bool
    visible_fraction: float
    marker_centre_px: tuple[float, float] | None
    outer_ellipse: EllipsePx | None
    marker_x_angle_deg: float | None
    decoys: tuple[EllipsePx, ...]
    range_m: float
    off_nadir_deg: float
    blur_px: tuple[float, float]
    pose: CameraPose
    intrinsics: CameraIntrinsics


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
        tuple(float(x) for x in centre_ned_m),
        float(radius_m),
        layers,  # type: ignore[arg-type]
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


# -- memoised textures -----------------------------------------------------------------------------


def _fbm(rng: np.random.Generator, n: int, beta: float) -> np.ndarray:
    """Periodic fractal noise (n x n, zero mean, unit std) by spectral synthesis."""
    f = np.fft.fftfreq(n)
    k = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    k[0, 0] = 1.0
    spec = np.fft.fft2(rng.standard_normal((n, n))) / k**beta
    spec[0, 0] = 0.0
    out = np.real(np.fft.ifft2(spec))
    return ((out - out.mean()) / (out.std() + 1e-12)).astype(np.float32)


@functools.lru_cache(maxsize=4)
def ground_texture(seed: int) -> tuple[np.ndarray, ...]:
    """Mip pyramid of the periodic ground tile (level 0: GROUND_TILE_PX square, BGR uint8).

    Building it takes ~0.4 s (FFT noise on a 1024^2 tile), which every render process (one per
    lockstep vision landing) paid before its first frame; the arrays are kept in a file cache
    (``texture_cache_dir``) keyed by everything they depend on, and the cached arrays are the same
    bytes (checked on load: a mismatching file is rebuilt)."""
    path = _texture_cache_file(seed)
    if path is not None:
        levels = _load_levels(path)
        if levels is not None:
            return levels
    levels = _ground_texture(seed)
    if path is not None:
        _save_levels(path, levels)
    return levels


def texture_cache_dir() -> str | None:
    """Where ``ground_texture`` caches its pyramids: ``$SITL_TEXTURE_CACHE`` ("off": no cache), else
    ``$XDG_CACHE_HOME/moving-platform-landing`` (``~/.cache/...``)."""
    env = os.environ.get("SITL_TEXTURE_CACHE")
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "no", "false") else env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "moving-platform-landing")


def _texture_cache_file(seed: int) -> str | None:
    d = texture_cache_dir()
    if d is None:
        return None
    try:
        src = inspect.getsource(_ground_texture) + inspect.getsource(_fbm)
    except (OSError, TypeError):
        return None                       # no source to key on: no cache
    key = repr((src, int(seed), GROUND_TILE_PX, GROUND_RES_M, ROAD_EW_NORTH_M, ROAD_HALF_WIDTH_M,
                _pyr_wrap_ok(), np.__version__, cv2.__version__))
    return os.path.join(d, f"ground_{hashlib.sha256(key.encode()).hexdigest()[:24]}.npz")


def _load_levels(path: str) -> tuple[np.ndarray, ...] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            levels = tuple(z[f"l{i}"] for i in range(len(z.files)))
            digest = hashlib.sha256(b"".join(lv.tobytes() for lv in levels)).hexdigest()
    except (OSError, ValueError, KeyError, EOFError):
        return None
    n = GROUND_TILE_PX
    if not levels or levels[0].shape != (n, n, 3):
        return None
    for i, lv in enumerate(levels):
        if lv.dtype != np.uint8 or lv.ndim != 3 or lv.shape[2] != 3:
            return None
        if i and lv.shape[0] != (levels[i - 1].shape[0] + 1) // 2:
            return None
    side = path.rsplit(".", 1)[0] + ".sha256"
    try:
        with open(side) as fh:
            if fh.read().strip() != digest:
                return None
    except OSError:
        return None
    return levels


def _save_levels(path: str, levels: tuple[np.ndarray, ...]) -> None:
    """Atomically (tmp file + rename, the checksum last); any failure just leaves no cache."""
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "wb") as fh:
            arrays: dict[str, np.ndarray] = {f"l{i}": lv for i, lv in enumerate(levels)}
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)
        digest = hashlib.sha256(b"".join(lv.tobytes() for lv in levels)).hexdigest()
        side = path.rsplit(".", 1)[0] + ".sha256"
        with open(f"{side}.{os.getpid()}.tmp", "w") as fh:
            fh.write(digest)
        os.replace(f"{side}.{os.getpid()}.tmp", side)
    except OSError:
        pass


def _ground_texture(seed: int) -> tuple[np.ndarray, ...]:
    """``ground_texture`` built from scratch."""
    n = GROUND_TILE_PX
    g = np.random.default_rng(seed + 7_919)
    low, mid, fine = _fbm(g, n, 1.6), _fbm(g, n, 1.0), g.standard_normal((n, n)).astype(np.float32)
    tex = np.empty((n, n, 3), np.float32)
    for ch, (base, a_low, a_mid, a_fine) in enumerate(((50, 10, 9, 6), (112, 18, 16, 8), (82, 12, 10, 6))):
        tex[:, :, ch] = base + a_low * low + a_mid * mid + a_fine * fine
    dirt = np.clip((low - 1.0) * 1.5, 0.0, 1.0)[:, :, None]
    tex = tex * (1.0 - dirt) + dirt * np.array([70.0, 98.0, 118.0], np.float32) + dirt * 8 * mid[:, :, None]
    idx = np.arange(n)
    half = ROAD_HALF_WIDTH_M / GROUND_RES_M
    ew_row = (ROAD_EW_NORTH_M / GROUND_RES_M) % n

    def wrapped_dist(i: np.ndarray, c: float) -> np.ndarray:
        return np.abs((i - c + n / 2) % n - n / 2)

    d_ns = wrapped_dist(idx, 0.0)[None, :] * np.ones((n, 1))  # distance from the N-S road (cols)
    d_ew = wrapped_dist(idx, ew_row)[:, None] * np.ones((1, n))  # from the E-W road (rows)
    road = (d_ns < half) | (d_ew < half)
    asphalt = 88.0 + 7.0 * fine + 6.0 * mid
    for ch, tint in enumerate((4.0, 0.0, -3.0)):
        tex[:, :, ch] = np.where(road, asphalt + tint, tex[:, :, ch])
    line_w = 0.15 / GROUND_RES_M
    edge = half - 0.4 / GROUND_RES_M
    crossing = (d_ns < half) & (d_ew < half)
    paint = np.zeros((n, n), bool)
    for d, along in ((d_ns, idx[:, None] * np.ones((1, n))), (d_ew, idx[None, :] * np.ones((n, 1)))):
        paint |= (np.abs(d - edge) < line_w / 2 + 0.5) | ((d < line_w / 2 + 0.5) & ((along % 128) < 64))
    paint &= road & ~crossing
    tex[paint] = 205.0 + 10.0 * fine[paint, None]
    lvl0 = np.clip(tex, 0, 255).astype(np.uint8)
    levels = [lvl0]
    while levels[-1].shape[0] > 64:
        levels.append(
            cv2.pyrDown(levels[-1], borderType=cv2.BORDER_WRAP) if _pyr_wrap_ok() else cv2.pyrDown(levels[-1])
        )
    return tuple(levels)


TILED_MIN_PX = 1024  # coarse mip levels are tiled up to this size (periodic: the same texture)


@functools.lru_cache(maxsize=4)
def _tiled_ground(seed: int) -> tuple[np.ndarray, ...]:
    """``ground_texture(seed)`` with every level repeated to at least ``TILED_MIN_PX`` texels a side."""
    return tuple(np.ascontiguousarray(np.tile(lv, (max(1, TILED_MIN_PX // lv.shape[0]),) * 2 + (1,)))
                 for lv in ground_texture(seed))


@functools.lru_cache(maxsize=1)
def _pyr_wrap_ok() -> bool:
    try:
        cv2.pyrDown(np.zeros((8, 8), np.uint8), borderType=cv2.BORDER_WRAP)
        return True
    except cv2.error:
        return False


@functools.lru_cache(maxsize=32)
def marker_texture(spec: MarkerSpec, px_per_m: float) -> np.ndarray:
    """The marker board (BGR uint8) at ``px_per_m``."""
    return cv2.cvtColor(_marker_texture_gray(spec, px_per_m), cv2.COLOR_GRAY2BGR)


@functools.lru_cache(maxsize=32)
def _marker_texture_gray(spec: MarkerSpec, px_per_m: float) -> np.ndarray:
    """``marker_texture`` as one grey channel (what the renderer warps)."""
    return draw_marker(spec, px_per_m)


@functools.lru_cache(maxsize=8)
def _noise_bank(h: int, w: int, sigma_q: int) -> np.ndarray:
    """Gaussian noise (h + 64, w + 64, 3) int16 of 1-sigma ``sigma_q`` gray levels, fixed seed."""
    g = np.random.default_rng(1_000_003 + sigma_q)
    return np.round(g.standard_normal((h + 64, w + 64, 3)) * sigma_q).astype(np.int16)


@functools.lru_cache(maxsize=8)
def _noise_bank_split(h: int, w: int, sigma_q: int) -> tuple[np.ndarray, np.ndarray]:
    """``_noise_bank`` as its positive and negative parts, uint8 each (at most one is non-zero per
    element): adding one and subtracting the other with saturation is exactly the clipped int16 sum,
    in two uint8 passes instead of a widening one (0.8 -> 0.2 ms a frame)."""
    bank = _noise_bank(h, w, sigma_q)
    return (np.clip(bank, 0, 255).astype(np.uint8), np.clip(-bank, 0, 255).astype(np.uint8))


# -- geometry helpers ------------------------------------------------------------------------------


@functools.lru_cache(maxsize=16)
def _frustum_planes(intr: CameraIntrinsics) -> np.ndarray:
    """Clip half-spaces of ``intr`` (read-only: cached)."""
    tx = FRUSTUM_MARGIN * (intr.width_px / 2.0) / intr.fx_px
    ty = FRUSTUM_MARGIN * (intr.height_px / 2.0) / intr.fy_px
    # rows (a, b, c, d): inside when a x + b y + c z + d >= 0 (camera coordinates)
    planes = np.array(
        [
            [0.0, 0.0, 1.0, -NEAR_M],
            [-1.0, 0.0, tx, 0.0],
            [1.0, 0.0, tx, 0.0],
            [0.0, -1.0, ty, 0.0],
            [0.0, 1.0, ty, 0.0],
        ]
    )
    planes.flags.writeable = False
    return planes


@functools.lru_cache(maxsize=16)
def _intr_consts(
    intr: CameraIntrinsics,
) -> tuple[float, float, float, float, np.ndarray, np.ndarray, np.ndarray]:
    """(fx, fy, cx, cy, K, (fx, fy), (cx, cy)) of ``intr`` (the properties recompute a tan per call);
    arrays read-only: cached."""
    fx, fy, cx, cy = intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px
    arrs = (intr.K, np.array([fx, fy]), np.array([cx, cy]))
    for a in arrs:
        a.flags.writeable = False
    return (fx, fy, cx, cy, *arrs)


def _plane_distances(pc: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """(N, M) signed distances of points ``pc`` (N, 3) to ``planes`` (M, 4), element by element (as
    ``to_cam``: the same for a point whatever batch it is in)."""
    return pc[:, 0:1] * planes[:, 0] + pc[:, 1:2] * planes[:, 1] + pc[:, 2:3] * planes[:, 2] + planes[:, 3]


def clip_polygon_camera(pc: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex-or-not planar polygon ((N, 3) camera coordinates) against
    half-spaces ``planes`` (M, 4); returns the (K, 3) clipped polygon (K may be 0)."""
    d = _plane_distances(pc, planes)
    if (d >= 0.0).all():
        return pc
    if (d < 0.0).all(axis=0).any():
        return pc[:0]
    poly = pc
    for pl in planes:
        if poly.shape[0] == 0:
            break
        dist = poly @ pl[:3] + pl[3]
        if (dist >= 0.0).all():
            continue
        # the edge loop in plain floats (numpy's per-call cost on 3-vectors dominated); the same
        # arithmetic a + (b - a) * (da / (da - db)), element by element
        pts, ds = poly.tolist(), dist.tolist()
        out = []
        n = len(pts)
        for i in range(n):
            j = (i + 1) % n
            pa, da, db = pts[i], ds[i], ds[j]
            if da >= 0.0:
                out.append(pa)
            if (da >= 0.0) != (db >= 0.0):
                pb, t = pts[j], da / (da - db)
                out.append([pa[0] + (pb[0] - pa[0]) * t, pa[1] + (pb[1] - pa[1]) * t,
                            pa[2] + (pb[2] - pa[2]) * t])
        poly = np.array(out, float) if out else poly[:0]
    return poly


class _Projector:
    """Per-frame camera constants: world -> camera -> pixels, clipping and polygon filling."""

    def __init__(self, pose: CameraPose, intr: CameraIntrinsics) -> None:
        self.intr = intr
        self.R = pose.R
        self._r0, self._r1, self._r2 = self.R[0], self.R[1], self.R[2]
        self.c = np.asarray(pose.position_ned_m, float)
        self.fx, self.fy, self.cx, self.cy, self.K, self.f2, self.c2 = _intr_consts(intr)
        self.planes = _frustum_planes(intr)

    def to_cam(self, p_ned: np.ndarray) -> np.ndarray:
        # column by column, not a matrix product: each point's result is then the same whatever else is
        # transformed with it (a BLAS kernel may round differently for another batch size), which the
        # batched vehicle pass relies on to draw exactly what one polygon at a time draws
        d = np.asarray(p_ned, float).reshape(-1, 3) - self.c
        x, y, z = d[:, 0:1], d[:, 1:2], d[:, 2:3]
        return x * self._r0 + y * self._r1 + z * self._r2

    def to_px(self, pc: np.ndarray) -> np.ndarray:
        # (f x) / z + c per axis, as two column expressions would give, in one broadcast
        return pc[:, :2] * self.f2 / pc[:, 2:3] + self.c2

    def clipped_px(self, p_ned: np.ndarray) -> np.ndarray:
        """World polygon -> clipped, projected (K, 2) pixel polygon (K = 0: invisible)."""
        pc = clip_polygon_camera(self.to_cam(p_ned), self.planes)
        return self.to_px(pc) if pc.shape[0] >= 3 else np.zeros((0, 2))

    def plane_homography(self, a: np.ndarray) -> np.ndarray:
        """Image-from-texture homography for texture coords (s, t, 1) -> NED point a @ (s, t, 1)."""
        rt = self.R.T
        m = rt @ a
        m[:, 2] -= rt @ self.c
        return self.K @ m


def _fill(img: np.ndarray, px: np.ndarray, color: tuple[int, ...] | int,
          bbox: list[float] | None = None) -> None:
    """Fill the (K, 2) pixel polygon ``px`` (anti-aliased); ``bbox`` ([u0, v0, u1, v1], px) grows to
    cover it."""
    if px.shape[0] < 3:
        return
    if bbox is not None:
        lo, hi = px.min(axis=0), px.max(axis=0)
        bbox[:] = [min(bbox[0], lo[0]), min(bbox[1], lo[1]), max(bbox[2], hi[0]), max(bbox[3], hi[1])]
    pts = np.round(px * 16.0).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(img, [pts], color, cv2.LINE_AA, 4)


def _clip_rect_halfplane(w: int, h: int, a: float, b: float, c: float) -> np.ndarray:
    """Image rectangle (with a 1 px margin) clipped to a u + b v + c >= 0; (K, 2) polygon."""
    poly = [(-1.0, -1.0), (w, -1.0), (w, h), (-1.0, h)]
    out = []
    for i in range(4):
        p, q = poly[i], poly[(i + 1) % 4]
        dp, dq = a * p[0] + b * p[1] + c, a * q[0] + b * q[1] + c
        if dp >= 0:
            out.append(p)
        if (dp >= 0) != (dq >= 0):
            s = dp / (dp - dq)
            out.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
    return np.array(out, float).reshape(-1, 2)


_SUN_UNIT = np.asarray(SUN_DIR_NED, float) / np.linalg.norm(np.asarray(SUN_DIR_NED, float))
_SUN_UNIT.flags.writeable = False


def _shade(normal_ned: np.ndarray, color: tuple[int, int, int]) -> tuple[int, int, int]:
    k = 0.45 + 0.55 * max(0.0, float(normal_ned @ _SUN_UNIT))
    return (int(color[0] * k), int(color[1] * k), int(color[2] * k))


def _platform_axes(heading_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """(forward, right) unit vectors (NED) of the platform."""
    ch, sh = math.cos(heading_rad), math.sin(heading_rad)
    return np.array([ch, sh, 0.0]), np.array([-sh, ch, 0.0])


# -- rendering passes ------------------------------------------------------------------------------


def _render_ground(img: np.ndarray, pr: _Projector, seed: int, ground_scale: int = 1,
                   blur_px: tuple[float, float] | None = None, hidden: bool = False) -> int:
    """The textured ground plane and the sky into ``img``; returns the mip level used. ``blur_px``: the
    ground's motion blur, applied to the coarse warp before its upscale (``ground_scale`` > 1 only: a
    quarter of the pixels at 2), not to the sky. ``hidden``: a later pass paints over every pixel
    (``_vehicle_hides_frame``): only the level is computed, ``img`` is zeroed."""
    intr = pr.intr
    w, h = intr.width_px, intr.height_px
    r20, r21, r22 = pr.R[2].tolist()
    cam_n, cam_e, cam_d = pr.c.tolist()
    # ray z-component (NED down) of pixel (u, v): a u + b v + c, with the camera-frame ray (x, y, 1)
    a, b = r20 / pr.fx, r21 / pr.fy
    c = r22 - a * pr.cx - b * pr.cy
    eps = math.sin(HORIZON_MARGIN_RAD)
    if cam_d >= -1e-3:  # at or below the ground plane: nothing but a dark view
        img[:] = 30
        return -1
    ground = _clip_rect_halfplane(w, h, a, b, c - eps)
    if ground.shape[0] < 3:
        img[:] = SKY_BGR
        return -1
    levels = ground_texture(seed)
    tiled = _tiled_ground(seed)
    tile_m = GROUND_TILE_PX * GROUND_RES_M
    # texel footprint at a representative ground pixel (centroid of the visible ground) -> mip level
    uc, vc = ground.mean(axis=0)
    ray = pr.R @ np.array([(uc - pr.cx) / pr.fx, (vc - pr.cy) / pr.fy, 1.0])
    ray_len = float(np.linalg.norm(ray))
    ray_n, ray_e, ray_d = ray.tolist()
    dist = -cam_d / max(ray_d, eps) * ray_len
    # texture origin: whole tiles (the texture is periodic: the same image) such that the visible ground
    # falls inside the tiled level, where the warp runs its fast path (a warp that wraps around a small
    # tile for every pixel cost 1.5-2 ms of the frame's ~6 ms)
    g_n = cam_n + ray_n * (-cam_d / max(ray_d, eps))
    g_e = cam_e + ray_e * (-cam_d / max(ray_d, eps))
    cos_inc = max(ray_d / ray_len, 0.05)
    gsd_m = dist / (pr.fx * math.sqrt(cos_inc))
    level = int(min(len(levels) - 1, max(0, math.floor(math.log2(max(gsd_m / GROUND_RES_M, 1.0)) + 0.25))))

    def origin(lvl: int) -> tuple[float, float]:
        half = (tiled[lvl].shape[0] // levels[lvl].shape[0]) // 2     # tiles from the edge to the middle
        return ((math.floor(g_n / tile_m + 0.5) - half) * tile_m,
                (math.floor(g_e / tile_m + 0.5) - half) * tile_m)

    if hidden:
        img[:] = 0
        return level
    if ground_scale > 1:
        # coarse ground: warp at 1/ground_scale resolution one mip level up, then upscale (the wrapped
        # perspective warp is memory bound: 2-7 ms at full resolution, ~1/4 of it here)
        k = int(ground_scale)
        lvl = min(len(levels) - 1, level + k.bit_length() - 1)
        r = GROUND_RES_M * (1 << lvl)
        n0, e0 = origin(lvl)
        sw, sh = (w + k - 1) // k, (h + k - 1) // k
        down = _downscale_matrix(k)
        a_c = np.array([[0.0, r, n0], [r, 0.0, e0], [0.0, 0.0, 0.0]])
        small = cv2.warpPerspective(tiled[lvl], down @ pr.plane_homography(a_c), (sw, sh),
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        if blur_px is not None:
            small = _apply_blur(small, (blur_px[0] / k, blur_px[1] / k))
        cv2.resize(small, (w, h), dst=img, interpolation=cv2.INTER_LINEAR)
    else:
        res = GROUND_RES_M * (1 << level)
        n0, e0 = origin(level)
        a_tex = np.array([[0.0, res, n0], [res, 0.0, e0], [0.0, 0.0, 0.0]])  # (col, row, 1) -> NED
        cv2.warpPerspective(
            tiled[level], pr.plane_homography(a_tex), (w, h), dst=img, flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_WRAP,
        )
    sky = _clip_rect_halfplane(w, h, -a, -b, -(c - eps))
    _fill(img, sky, SKY_BGR)
    return level


@functools.lru_cache(maxsize=8)
def _downscale_matrix(k: int) -> np.ndarray:
    """Pixel (u, v) -> the 1/k image's pixel, centres aligned (read-only: cached)."""
    m = np.array([[1.0 / k, 0.0, 0.5 / k - 0.5], [0.0, 1.0 / k, 0.5 / k - 0.5], [0.0, 0.0, 1.0]])
    m.flags.writeable = False
    return m


@functools.lru_cache(maxsize=64)
def _ring_cos_sin(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 1) cos and sin of n angles evenly spaced from 0 (read-only: cached)."""
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    c.flags.writeable = s.flags.writeable = False
    return c, s


def _ellipse_ring(centre: np.ndarray, ax1: np.ndarray, ax2: np.ndarray, n: int) -> np.ndarray:
    c, s = _ring_cos_sin(n)
    return centre + c * ax1 + s * ax2


def _n_segments(pr: _Projector, centre: np.ndarray, radius: float) -> int:
    depth = max(float(pr.to_cam(centre)[0, 2]), NEAR_M)
    r_px = pr.intr.fx_px * radius / depth
    return int(min(96, max(12, 2.0 * math.sqrt(r_px) * 3.0)))


def _render_decoys(img: np.ndarray, pr: _Projector, decoys: tuple[Decoy, ...]) -> None:
    for d in decoys:
        c = np.asarray(d.centre_ned_m, float)
        pc = pr.to_cam(c)[0]
        if pc[2] < -d.radius_m:  # entirely behind the camera
            continue
        ca, sa = math.cos(d.angle_rad), math.sin(d.angle_rad)
        ax1 = np.array([ca, sa, 0.0]) * d.radius_m
        ax2 = np.array([-sa, ca, 0.0]) * d.radius_m * d.aspect
        n = _n_segments(pr, c, d.radius_m)
        for frac, gray in d.layers:
            _fill(img, pr.clipped_px(_ellipse_ring(c, ax1 * frac, ax2 * frac, n)), (gray, gray, gray))


def _fill_batch(img: np.ndarray, pr: _Projector, pc: np.ndarray,
                polys: list[tuple[slice | np.ndarray, tuple[int, ...]]], bbox: list[float] | None) -> None:
    """``_fill`` of each polygon ``pc[rows]`` ((N, 3) camera coordinates of all polygons' vertices) in
    order, each clipped (``clipped_px``) and bbox-grown as ``_fill`` would; the frustum test and the
    projection run once for all the vertices, the clip only for polygons not entirely inside."""
    if not polys:
        return
    planes = pr.planes
    inside = (_plane_distances(pc, planes) >= 0.0).all(axis=1)
    # inside vertices have z >= NEAR_M: the clamp only spares the others a division by ~0
    px = pc[:, :2] * pr.f2 / np.maximum(pc[:, 2:3], NEAR_M) + pr.c2
    if inside.all() or all(inside[rows].all() for rows, _ in polys):
        pts = np.round(px * 16.0).astype(np.int32)
        drawn = np.zeros(px.shape[0], bool)
        for rows, color in polys:
            cv2.fillPoly(img, [pts[rows].reshape(-1, 1, 2)], color, cv2.LINE_AA, 4)
            drawn[rows] = True
        if bbox is not None:
            sel = px[drawn]
            (u0, v0), (u1, v1) = sel.min(axis=0).tolist(), sel.max(axis=0).tolist()
            bbox[:] = [min(bbox[0], u0), min(bbox[1], v0), max(bbox[2], u1), max(bbox[3], v1)]
        return
    for rows, color in polys:
        if inside[rows].all():
            _fill(img, px[rows], color, bbox)
        else:
            cl = clip_polygon_camera(pc[rows], planes)
            if cl.shape[0] >= 3:
                _fill(img, pr.to_px(cl), color, bbox)


# box corners (forward sign, right sign, top = 0 / bottom = 1) and the faces' corner indices (the
# draw order and vertex order of the per-face polygons)
_BOX_CORNERS = ((1, -1, 0), (1, 1, 0), (-1, 1, 0), (-1, -1, 0),
                (1, -1, 1), (1, 1, 1), (-1, 1, 1), (-1, -1, 1))
_BOX_FACES = np.array([[0, 1, 2, 3], [0, 1, 5, 4], [3, 2, 6, 7], [1, 2, 6, 5], [0, 3, 7, 4]])
_QUAD_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
_WHEEL_SIDES = np.array([1.0, 1.0, -1.0, -1.0])  # per wheel: side, then the axle sign
_WHEEL_AXLES = np.array([1.0, -1.0, 1.0, -1.0])
_DOWN = np.array([0.0, 0.0, 1.0])
for _a in (_BOX_FACES, _QUAD_SIGNS, _WHEEL_SIDES, _WHEEL_AXLES, _DOWN):
    _a.flags.writeable = False
# vertex rows of the batch: shadow 0-3, box corners 4-11, tyres 12-91 (4 x 20), hubs 92-139 (4 x 12),
# wheel centres 140-143 (culling only)
_TYRE_ROWS = tuple(slice(12 + 20 * i, 32 + 20 * i) for i in range(4))
_HUB_ROWS = tuple(slice(92 + 12 * i, 104 + 12 * i) for i in range(4))
_FACE_ROWS = tuple(np.ascontiguousarray(f + 4) for f in _BOX_FACES)


@dataclass(frozen=True)
class _VehicleTemplate:
    """What the vehicle's geometry depends on besides its position (cached per heading and body).

    ``terms`` (T, N, 3): vertex v = (...((base + terms[0, v]) + terms[1, v]) + ...), the same sums in
    the same order as the per-polygon expressions (padding terms are -0.0, the exact identity of
    IEEE addition); ``face_normals`` (5, 3), ``wheel_normals`` (4, 3): outward normals (culling);
    ``face_colors``: the shaded colours (only the roof's for a flat bed)."""

    terms: np.ndarray
    face_normals: np.ndarray
    wheel_normals: np.ndarray
    face_colors: tuple[tuple[int, int, int], ...]


@functools.lru_cache(maxsize=16)
def _vehicle_template(heading_rad: float, hl: float, hw: float, z_top: float, z_bot: float,
                      clearance_m: float, color: tuple[int, int, int]) -> _VehicleTemplate:
    fwd, right = _platform_axes(heading_rad)
    down = _DOWN
    flat = z_top >= z_bot
    n = 8 if flat else 144
    terms = np.full((3 if flat else 6, n, 3), -0.0)
    # soft ground shadow
    terms[0, 0:4] = (_QUAD_SIGNS[:, :1] * (hl + 0.3)) * fwd
    terms[1, 0:4] = (_QUAD_SIGNS[:, 1:] * (hw + 0.3)) * right
    corners = np.array(_BOX_CORNERS[:4] if flat else _BOX_CORNERS, float)
    terms[0, 4:4 + len(corners)] = (corners[:, :1] * hl) * fwd
    terms[1, 4:4 + len(corners)] = (corners[:, 1:2] * hw) * right
    terms[2, 4:4 + len(corners)] = np.where(corners[:, 2:] == 0.0, z_top, z_bot) * down
    normals = np.array([-down, fwd, -fwd, right, -right])
    top_col = tuple(min(255, int(x * 1.15)) for x in color)
    cols = tuple(_shade(normals[f], top_col if f == 0 else color)  # type: ignore[arg-type]
                 for f in range(1 if flat else 5))
    if not flat:
        # wheel centre (base + ax fwd + side (hw + 0.02) right - r down), tyre and hub rings around it
        wheel_r = min(0.38, clearance_m + 0.1)
        f_r, d_r = fwd * wheel_r, down * wheel_r
        c20, s20 = _ring_cos_sin(20)
        c12, s12 = _ring_cos_sin(12)
        t1 = (_WHEEL_AXLES * (hl - 0.9))[:, None] * fwd
        t2 = (_WHEEL_SIDES * (hw + 0.02))[:, None] * right
        t3 = (-wheel_r) * down
        for rows, reps in ((slice(12, 92), 20), (slice(92, 140), 12), (slice(140, 144), 1)):
            terms[0, rows] = np.repeat(t1, reps, axis=0)
            terms[1, rows] = np.repeat(t2, reps, axis=0)
            terms[2, rows] = t3
        terms[3, 12:92] = np.tile(c20 * f_r, (4, 1))
        terms[4, 12:92] = np.tile(s20 * d_r, (4, 1))
        terms[3, 92:140] = np.repeat((_WHEEL_SIDES * 0.01)[:, None] * right, 12, axis=0)
        terms[4, 92:140] = np.tile(c12 * (f_r * 0.45), (4, 1))
        terms[5, 92:140] = np.tile(s12 * (d_r * 0.45), (4, 1))
    terms.flags.writeable = False
    wheel_normals = _WHEEL_SIDES[:, None] * right
    for arr in (normals, wheel_normals):
        arr.flags.writeable = False
    return _VehicleTemplate(terms, normals, wheel_normals, cols)


FILL_INTERIOR_MARGIN_PX = 3.0  # an AA fill sets pixels this far inside its outline to exactly its colour


def _vehicle_hides_frame(pr: _Projector, scene: SceneState) -> bool:
    """True when the vehicle's ground shadow, as ``_render_vehicle`` will fill it (clipped, 1/16 px
    vertices), covers every pixel with at least ``FILL_INTERIOR_MARGIN_PX`` to spare: the fill then
    sets each pixel to its colour whatever lay beneath, so the ground under it needs no drawing (a
    camera low over the platform bed: the warp, its blur and upscale were ~1 ms of the frame)."""
    ps = scene.platform
    assert ps is not None
    # quick reject: the rays through both ends of the middle row (angle 2 atan(cx / fx) apart) meet the
    # ground at least 2 H sin(atan(cx / fx)) apart, H the camera's height; both inside the shadow
    # needs that <= its diameter d (checked with a factor 2 to spare)
    d = math.hypot(scene.body_length_m + 0.6, scene.body_width_m + 0.6)
    t = pr.cx / pr.fx
    if -float(pr.c[2]) * t / math.sqrt(1.0 + t * t) > d:
        return False
    cn, ce, roof_z = (float(x) for x in ps.position_ned_m)
    tpl = _vehicle_template(float(ps.heading_rad), scene.body_length_m / 2.0, scene.body_width_m / 2.0,
                            roof_z, -scene.body_clearance_m, scene.body_clearance_m,
                            tuple(scene.body_color_bgr))
    quad = (np.array([cn, ce, 0.0]) + tpl.terms[0, :4]) + tpl.terms[1, :4]
    cl = clip_polygon_camera(pr.to_cam(quad), pr.planes)
    if cl.shape[0] < 3:
        return False
    # the clipped quad is convex: the frame is inside when its corner pixels are, m px inside every edge
    poly = (np.round(pr.to_px(cl) * 16.0) / 16.0).tolist()
    m = FILL_INTERIOR_MARGIN_PX
    w, h = pr.intr.width_px - 1.0, pr.intr.height_px - 1.0  # the outermost pixel centres
    corners = ((0.0, 0.0), (w, 0.0), (w, h), (0.0, h))
    area2 = sum(poly[i - 1][0] * poly[i][1] - poly[i][0] * poly[i - 1][1] for i in range(len(poly)))
    if abs(area2) < 1.0:
        return False
    sgn = 1.0 if area2 > 0 else -1.0
    for i in range(len(poly)):
        (x0, y0), (x1, y1) = poly[i - 1], poly[i]
        ex, ey = x1 - x0, y1 - y0
        elen = math.hypot(ex, ey)
        if elen == 0.0:
            continue
        for qx, qy in corners:
            if sgn * (ex * (qy - y0) - ey * (qx - x0)) < m * elen:
                return False
    return True


def _render_vehicle(img: np.ndarray, pr: _Projector, scene: SceneState,
                    bbox: list[float] | None = None) -> bool:
    """Draw the box, its ground shadow and wheels; True when the roof faces the camera. ``bbox``
    ([u0, v0, u1, v1], px) grows to cover every polygon drawn.

    All vertices are built (the same arithmetic per vertex as one polygon at a time, from a cached
    template) and taken to camera coordinates in one batch; back faces and hidden wheels are culled
    before drawing."""
    ps = scene.platform
    assert ps is not None
    cn, ce, roof_z = (float(x) for x in ps.position_ned_m)
    z_top, z_bot = roof_z, -scene.body_clearance_m
    if z_top > 1e-6:
        raise RenderError(f"roof height {-roof_z} m is below the ground")
    tpl = _vehicle_template(float(ps.heading_rad), scene.body_length_m / 2.0, scene.body_width_m / 2.0,
                            z_top, z_bot, scene.body_clearance_m, tuple(scene.body_color_bgr))
    verts = np.array([cn, ce, 0.0]) + tpl.terms[0]
    for t in tpl.terms[1:]:
        verts += t
    polys: list[tuple[slice | np.ndarray, tuple[int, ...]]] = [(slice(0, 4), (28, 34, 30))]
    if z_top >= z_bot:
        # a roof at (or just above) ground level (the paper's Simulation B: h_p = 0): a flat, dark
        # platform bed lying on the ground, no sides and no wheels
        if pr.c[2] >= z_top:
            _fill_batch(img, pr, pr.to_cam(verts[:4]), polys, bbox)
            return False
        polys.append((slice(4, 8), tpl.face_colors[0]))
        _fill_batch(img, pr, pr.to_cam(verts), polys, bbox)
        return True
    # np.mean's arithmetic (sum, then / count)
    means = np.add.reduce(verts[4:12][_BOX_FACES], axis=1) / 4
    facing = (((means - pr.c) * tpl.face_normals).sum(axis=1) < 0.0).tolist()
    for f in range(5):
        if facing[f]:
            polys.append((_FACE_ROWS[f], tpl.face_colors[f]))
    # wheels (vertical discs just outside the body sides) on the sides facing the camera, drawn over
    # the side face: tyre + hub, elliptical in the image, not the marker
    seen = (((verts[140:144] - pr.c) * tpl.wheel_normals).sum(axis=1) < 0.0).tolist()
    for i in range(4):
        if seen[i]:
            polys.append((_TYRE_ROWS[i], (22, 22, 24)))
            polys.append((_HUB_ROWS[i], (120, 120, 125)))
    _fill_batch(img, pr, pr.to_cam(verts[:140]), polys, bbox)
    return bool(facing[0])


def _render_marker(img: np.ndarray, pr: _Projector, ps: PlatformState, spec: MarkerSpec) -> None:
    """The marker board on the roof into ``img`` (BGR frame)."""
    fwd, right = _platform_axes(ps.heading_rad)
    left = -right
    centre = np.asarray(ps.position_ned_m, float)
    hb = spec.board_size_m / 2.0
    quad = (centre + (_QUAD_SIGNS[:, :1] * hb) * fwd) + (_QUAD_SIGNS[:, 1:] * hb) * left
    clipped = clip_polygon_camera(pr.to_cam(quad), pr.planes)
    if clipped.shape[0] < 3:
        return
    poly = pr.to_px(clipped)
    w, h = pr.intr.width_px, pr.intr.height_px
    (u_lo, v_lo), (u_hi, v_hi) = poly.min(axis=0).tolist(), poly.max(axis=0).tolist()
    x0, y0 = max(0, int(math.floor(u_lo)) - 1), max(0, int(math.floor(v_lo)) - 1)
    x1, y1 = min(w, int(math.ceil(u_hi)) + 2), min(h, int(math.ceil(v_hi)) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    # texture resolution: about one texel per pixel at the nearest visible part of the board
    depth = max(NEAR_M, float(clipped[:, 2].min()))
    img_ppm = pr.fx / depth
    ppm = next((p for p in MARKER_PPM_LEVELS if p >= img_ppm), MARKER_PPM_LEVELS[-1])
    tex = _marker_texture_gray(spec, ppm)
    n = tex.shape[0]
    c0 = (n - 1) / 2.0
    s = spec.board_size_m / n  # metres per texel (draw_marker rounds the size)
    # texel (col, row): marker x = (col - c0) s (forward), marker y = (c0 - row) s (left)
    a_tex = np.empty((3, 3))
    a_tex[:, 0], a_tex[:, 1], a_tex[:, 2] = fwd * s, -left * s, centre - c0 * s * fwd + c0 * s * left
    hom = pr.plane_homography(a_tex)
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    roi_w, roi_h = x1 - x0, y1 - y0
    # the board is grey: warped as one channel (the same bilinear arithmetic per channel as the BGR
    # texture's, a third of the work)
    warped = cv2.warpPerspective(
        tex, shift @ hom, (roi_w, roi_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    mask = np.zeros((roi_h, roi_w), np.uint8)
    _fill(mask, poly - np.array([x0, y0]), 255)
    roi = img[y0:y1, x0:x1]
    # anti-aliased edge: blend by the (AA-filled) outline's coverage. Inside the outline (coverage 1)
    # the blend is the board itself and outside it (0) the image: copied; ``cv2.blendLinear`` runs on
    # the partly covered outline pixels only (the whole ROI's blend and its float weights were most of
    # the pass's cost for a frame-filling board), the same values
    board = cv2.cvtColor(warped, cv2.COLOR_GRAY2BGR)
    cv2.copyTo(board, cv2.compare(mask, 255, cv2.CMP_EQ), roi)
    pts = cv2.findNonZero(cv2.inRange(mask, 1, 254))
    if pts is not None:
        pts = pts.reshape(-1, 2)
        # gathers by flat index (take) where the layouts allow: cheaper than 2-D fancy indexing
        flat = np.asarray(pts[:, 1] * roi_w + pts[:, 0], np.intp)
        w1 = mask.ravel().take(flat).astype(np.float32)[:, None] * (1.0 / 255.0)
        src = board.reshape(-1, 3).take(flat, axis=0)[:, None, :]
        if img.flags.c_contiguous:    # a flat view of the frame
            gi = np.asarray((pts[:, 1] + y0) * img.shape[1] + (pts[:, 0] + x0), np.intp)
            dst = img.reshape(-1, 3)
            dst[gi] = cv2.blendLinear(src, dst.take(gi, axis=0)[:, None, :], w1, 1.0 - w1).reshape(-1, 3)
        else:                         # a view into a padded blur canvas (strided rows): 2-D indexing
            edge = (pts[:, 1], pts[:, 0])
            roi[edge] = cv2.blendLinear(src, roi[edge][:, None, :], w1, 1.0 - w1).reshape(-1, 3)


def _motion_blur_vector(pose: CameraPose, intr: CameraIntrinsics, surface_z_ned_m: float = 0.0,
                        surface_velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
                        ) -> tuple[float, float]:
    """Image-plane displacement (du, dv) px, over the exposure, of a horizontal surface at height
    ``-surface_z_ned_m`` moving at ``surface_velocity_ned_m_s`` (default: the ground), seen at the image
    centre: the camera's rotation plus its translation relative to the surface at the surface's depth."""
    wx, wy, _ = pose.angular_velocity_cam_rad_s
    du, dv = -intr.fx_px * wy, intr.fy_px * wx
    axis = pose.R[:, 2]
    height = surface_z_ned_m - pose.position_ned_m[2]
    if axis[2] > 1e-3 and height > 0.0:
        depth = max(0.5, height / axis[2])
        v_rel = np.asarray(pose.velocity_ned_m_s, float) - np.asarray(surface_velocity_ned_m_s, float)
        vc = pose.R.T @ v_rel
        du -= intr.fx_px * vc[0] / depth
        dv -= intr.fy_px * vc[1] / depth
    return du * intr.exposure_s, dv * intr.exposure_s


LONG_BLUR_KERNEL_PX = 13       # from this kernel size on, OpenCV's filter2D takes its slow DFT path


def _apply_blur(img: np.ndarray, b: tuple[float, float]) -> np.ndarray:
    """Linear motion blur along ``b`` (px over the exposure): an anti-aliased line kernel, or for long
    blurs (kernel >= ``LONG_BLUR_KERNEL_PX``) a 1-D box along the blur direction (``_long_blur``)."""
    length = math.hypot(*b)
    if length < 0.75:
        return img
    k = 2 * int(math.ceil(length / 2.0)) + 1
    if k >= LONG_BLUR_KERNEL_PX:
        return _long_blur(img, b)
    c = (k - 1) / 2.0
    p0 = (int(round((c - b[0] / 2) * 16)), int(round((c - b[1] / 2) * 16)))
    p1 = (int(round((c + b[0] / 2) * 16)), int(round((c + b[1] / 2) * 16)))
    return cv2.filter2D(img, -1, _line_kernel(k, p0, p1), borderType=cv2.BORDER_REFLECT)


@functools.lru_cache(maxsize=256)
def _line_kernel(k: int, p0: tuple[int, int], p1: tuple[int, int]) -> np.ndarray:
    """Normalised k x k anti-aliased line kernel from p0 to p1 (1/16 px); read-only: cached."""
    ker = np.zeros((k, k), np.uint8)
    cv2.line(ker, p0, p1, 255, 1, cv2.LINE_AA, 4)
    kf = ker.astype(np.float32)
    kf /= kf.sum()
    kf.flags.writeable = False
    return kf


def _long_blur(img: np.ndarray, b: tuple[float, float]) -> np.ndarray:
    """A long linear motion blur at O(1) per pixel: a 1-D box of the blur's length (odd, ~length + 1 px,
    as the anti-aliased line kernel covers) along the blur direction. Along an image axis (within a
    fraction of a pixel over the length) directly; otherwise on the frame rotated by the angle to the
    nearest axis (<= 45 deg, bilinear) and rotated back. The frame is first extended by reflection (as
    filter2D's BORDER_REFLECT), so the edges blur like the interior. The 2-D line kernel (filter2D) cost
    7-11 ms a frame here on OpenCV's DFT path; this 2-4 ms."""
    length = math.hypot(*b)
    n = 2 * int(round(length / 2.0)) + 1
    h, w = img.shape[:2]
    ang = math.degrees(math.atan2(b[1], b[0]))
    # the nearest image axis: 0 (x) or 90 (y) deg, and the residual angle in (-45, 45]
    base = 90.0 * round(ang / 90.0)
    res = ang - base
    ksize = (n, 1) if int(round(base / 90.0)) % 2 == 0 else (1, n)
    pad = n // 2 + 2
    ext = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    if abs(math.sin(math.radians(res))) * length < 0.5:
        return cv2.blur(ext, ksize, borderType=cv2.BORDER_REFLECT)[pad:pad + h, pad:pad + w]
    he, we = ext.shape[:2]
    c, s = abs(math.cos(math.radians(res))), abs(math.sin(math.radians(res)))
    cw, ch = int(math.ceil(we * c + he * s)) + 2, int(math.ceil(we * s + he * c)) + 2
    # ext -> canvas: rotate by -res about the centres (the blur direction onto the axis)
    m = cv2.getRotationMatrix2D((we / 2.0, he / 2.0), res, 1.0)
    m[0, 2] += (cw - we) / 2.0
    m[1, 2] += (ch - he) / 2.0
    rot = cv2.warpAffine(ext, m, (cw, ch), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    rot = cv2.blur(rot, ksize, borderType=cv2.BORDER_REFLECT)
    # canvas -> the frame: the inverse map, offset by the padding (only the frame's pixels)
    m[0, 2] += m[0, 0] * pad + m[0, 1] * pad
    m[1, 2] += m[1, 0] * pad + m[1, 1] * pad
    return cv2.warpAffine(rot, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def _apply_lighting(img: np.ndarray, scene: SceneState) -> np.ndarray:
    if scene.shadow is None:
        if scene.gain != 1.0:
            return cv2.convertScaleAbs(img, alpha=scene.gain)
        return img
    sb = scene.shadow
    h, w = img.shape[:2]
    ca, sa = math.cos(sb.angle_rad), math.sin(sb.angle_rad)
    # signed distance along the band normal (-sin, cos) from the band centre line, on a 1/4 grid
    hs, ws = (h + 3) // 4, (w + 3) // 4
    u = (np.arange(ws, dtype=np.float32) * 4.0 + 1.5 - (w - 1) / 2.0) * -sa
    v = (np.arange(hs, dtype=np.float32) * 4.0 + 1.5 - (h - 1) / 2.0) * ca
    d = np.abs(v[:, None] + u[None, :] - sb.offset_px)
    inside = np.clip((sb.half_width_px + sb.softness_px / 2.0 - d) / max(sb.softness_px, 1e-3), 0.0, 1.0)
    gain = np.clip(scene.gain * (1.0 - (1.0 - sb.darkness) * inside) * 64.0, 0.0, 255.0).astype(np.uint8)
    gmap = cv2.resize(gain, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.multiply(img, cv2.merge([gmap, gmap, gmap]), scale=1.0 / 64.0)


def _apply_noise(img: np.ndarray, sigma: float, rng: np.random.Generator,
                 inplace: bool = False) -> np.ndarray:
    """``img`` plus the noise bank at a random offset; ``inplace``: into ``img`` when it is a
    contiguous 3-channel frame (the caller owns it), saving a frame's allocation."""
    sq = int(round(sigma))
    if sq <= 0:
        return img
    h, w = img.shape[:2]
    pos, neg = _noise_bank_split(h, w, sq)
    oy, ox = int(rng.integers(0, 64)), int(rng.integers(0, 64))
    if img.ndim != 3 or img.shape[2] != 3:
        return cv2.add(img, _noise_bank(h, w, sq)[oy : oy + h, ox : ox + w], dtype=cv2.CV_8U)
    if inplace and img.flags.c_contiguous and img.flags.writeable:
        out = cv2.add(img, pos[oy : oy + h, ox : ox + w], dst=img)
    else:
        out = cv2.add(img, pos[oy : oy + h, ox : ox + w])
    return cv2.subtract(out, neg[oy : oy + h, ox : ox + w], dst=out)


def render(
    t_s: float,
    pose: CameraPose,
    intrinsics: CameraIntrinsics,
    scene: SceneState,
    rng_seed: int,
    frame_id: int = 0,
) -> RenderedFrame:
    """Render one BGR frame (H x W x 3 uint8) of ``scene`` seen from ``pose`` at mid-exposure time ``t_s``.

    Deterministic in (pose, intrinsics, scene, rng_seed). Raises ``RenderError`` for inconsistent scenes.
    """
    w, h = intrinsics.width_px, intrinsics.height_px
    pr = _Projector(pose, intrinsics)
    img = np.empty((h, w, 3), np.uint8)
    ps = scene.platform
    blur = _motion_blur_vector(pose, intrinsics) if scene.motion_blur else (0.0, 0.0)
    # Motion blur by layer: the ground smears with the camera's motion over the ground, the vehicle and
    # its marker with the motion relative to the vehicle (chasing it, the roof barely moves in the image
    # while the ground streaks). The ground is blurred on its coarse warp (ground_scale > 1: a quarter
    # of the pixels), the vehicle in its own bounding box. A static vehicle with a full-resolution
    # ground (the detector's synthetic views) keeps the one blur of the whole frame.
    blur_v = blur
    if scene.motion_blur and ps is not None:
        blur_v = _motion_blur_vector(pose, intrinsics, ps.position_ned_m[2], ps.velocity_ned_m_s)
    coarse = scene.motion_blur and scene.ground_scale > 1 and not scene.decoys
    layered = coarse or math.hypot(blur_v[0] - blur[0], blur_v[1] - blur[1]) > 0.25
    # the vehicle's shadow paints over every pixel (low over the platform): no ground to draw
    hidden = ps is not None and _vehicle_hides_frame(pr, scene)
    level = _render_ground(img, pr, scene.ground_seed, scene.ground_scale, blur if coarse else None, hidden)
    _render_decoys(img, pr, scene.decoys)
    if layered and not coarse:
        img = _apply_blur(img, blur)
    marker_px: tuple[float, float] | None = None
    bbox = [math.inf, math.inf, -math.inf, -math.inf]
    if ps is not None:
        roof_visible = _render_vehicle(img, pr, scene, bbox)
        if scene.marker is not None:
            if roof_visible:
                _render_marker(img, pr, ps, scene.marker)
            # project_with_depth's arithmetic, on the one point and without its NaN array
            pc = pr.to_cam(np.asarray([ps.position_ned_m]))
            if pc[0, 2] > MIN_DEPTH_M:
                u, v = pr.to_px(pc)[0].tolist()
                marker_px = (u, v)
    for occ in scene.occluders:
        _fill(img, np.asarray(occ.vertices_px, float), occ.color_bgr)
    if not layered:
        img = _apply_blur(img, blur)
    elif math.isfinite(bbox[0]) and math.hypot(*blur_v) >= 0.75:
        # the vehicle's box, grown by the blur (its edges smear over the ground around it)
        m = int(math.ceil(math.hypot(*blur_v))) + 2
        x0, y0 = max(0, int(math.floor(bbox[0])) - m), max(0, int(math.floor(bbox[1])) - m)
        x1, y1 = min(w, int(math.ceil(bbox[2])) + m + 1), min(h, int(math.ceil(bbox[3])) + m + 1)
        if x1 - x0 >= 2 and y1 - y0 >= 2:
            img[y0:y1, x0:x1] = _apply_blur(img[y0:y1, x0:x1], blur_v)
    img = _apply_lighting(img, scene)
    # in place: every frame buffer here is this call's own (the warp's, a blur's or lighting's output)
    img = _apply_noise(img, scene.noise_sigma, np.random.default_rng(rng_seed), inplace=True)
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


def warm_caches(intrinsics: CameraIntrinsics, scene: SceneState) -> None:
    """Build what the first ``render`` of ``scene`` would otherwise build (the ground texture's mip
    pyramid, ~0.4 s, and the noise bank): a render process calls it as it starts, beside the loop."""
    ground_texture(scene.ground_seed)
    _tiled_ground(scene.ground_seed)
    sq = int(round(scene.noise_sigma))
    if sq > 0:
        _noise_bank_split(intrinsics.height_px, intrinsics.width_px, sq)


def scene_for_platform(
    platform: PlatformState | None,
    marker: MarkerSpec | None = None,
    decoys: tuple[Decoy, ...] = (),
    **kw: object,
) -> SceneState:
    """SceneState for the SITL loop: the platform (true state) with the default marker on its roof."""
    return SceneState(
        platform=platform, marker=marker if marker is not None else load_marker(), decoys=decoys, **kw
    )  # type: ignore[arg-type]


# -- synthetic data ---------------------------------------------------------------------------------


def _ellipse_from_points(px: np.ndarray) -> EllipsePx:
    (cx, cy), (d1, d2), ang = cv2.fitEllipse(px.astype(np.float32))
    if d1 >= d2:
        major, minor, a = d1 / 2.0, d2 / 2.0, ang
    else:
        major, minor, a = d2 / 2.0, d1 / 2.0, ang + 90.0
    return EllipsePx((float(cx), float(cy)), float(major), float(minor), float(a % 180.0))


def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation matrix mapping unit vector a onto unit vector b."""
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _place_camera(
    g: np.random.Generator,
    target: np.ndarray,
    range_m: float,
    off_nadir_rad: float,
    intr: CameraIntrinsics,
    centre_jitter: float,
    blur: bool,
) -> CameraPose:
    az = float(g.uniform(0.0, 2.0 * math.pi))
    dirn = np.array(
        [
            math.sin(off_nadir_rad) * math.cos(az),
            math.sin(off_nadir_rad) * math.sin(az),
            -math.cos(off_nadir_rad),
        ]
    )
    cam = target + range_m * dirn
    r_look = look_at_rotation(tuple(cam), tuple(target), float(g.uniform(-0.25, 0.25)))
    u = intr.cx_px + centre_jitter * intr.width_px / 2.0 * float(g.uniform(-1.0, 1.0))
    v = intr.cy_px + centre_jitter * intr.height_px / 2.0 * float(g.uniform(-1.0, 1.0))
    dc = np.array([(u - intr.cx_px) / intr.fx_px, (v - intr.cy_px) / intr.fy_px, 1.0])
    dc /= np.linalg.norm(dc)
    r = r_look @ _rotation_taking(dc, np.array([0.0, 0.0, 1.0]))
    omega = (0.0, 0.0, 0.0)
    if blur and g.uniform() < 0.7:
        wdir = g.standard_normal(3)
        wdir /= np.linalg.norm(wdir)
        omega = tuple(float(x) for x in wdir * g.uniform(0.0, 1.5))
    return CameraPose.from_matrix(tuple(cam), r, omega)  # type: ignore[arg-type]


def _random_scene_extras(g: np.random.Generator, lighting: bool, noise: bool) -> dict[str, object]:
    out: dict[str, object] = {"ground_seed": int(g.integers(0, 4)), "noise_sigma": 0.0, "gain": 1.0}
    if noise:
        out["noise_sigma"] = float(g.uniform(0.5, 6.0))
    if lighting:
        out["gain"] = float(g.uniform(0.55, 1.4))
        if g.uniform() < 0.4:
            out["shadow"] = ShadowBand(
                float(g.uniform(0, math.pi)),
                float(g.uniform(-200, 200)),
                float(g.uniform(20, 150)),
                float(g.uniform(0.35, 0.75)),
                float(g.uniform(2, 25)),
            )
    out["body_color_bgr"] = tuple(int(x) for x in g.integers(25, 140, 3))
    return out


def _occluder_over(g: np.random.Generator, ell: EllipsePx) -> Occluder:
    """A quadrilateral covering part of the ellipse: a straight edge crossing it, extending outwards."""
    ang = float(g.uniform(0.0, 2.0 * math.pi))
    nrm = np.array([math.cos(ang), math.sin(ang)])
    tan = np.array([-nrm[1], nrm[0]])
    c = np.array(ell.centre_px)
    r = ell.semi_major_px
    edge = c + nrm * r * float(g.uniform(-0.3, 0.9))
    far = edge + nrm * 4.0 * r
    verts = [
        edge + tan * 4 * r,
        edge - tan * 4 * r * float(g.uniform(0.2, 1.0)),
        far - tan * 4 * r,
        far + tan * 4 * r,
    ]
    color = tuple(int(x) for x in g.integers(20, 200, 3))
    return Occluder(tuple((float(p[0]), float(p[1])) for p in verts), color)  # type: ignore[arg-type]


def _truth_for(
    pose: CameraPose, intr: CameraIntrinsics, scene: SceneState, target: np.ndarray, blur: tuple[float, float]
) -> ViewTruth:
    decoys = []
    for d in scene.decoys:
        ca, sa = math.cos(d.angle_rad), math.sin(d.angle_rad)
        ring = _ellipse_ring(
            np.asarray(d.centre_ned_m),
            np.array([ca, sa, 0.0]) * d.radius_m,
            np.array([-sa, ca, 0.0]) * d.radius_m * d.aspect,
            48,
        )
        uv, z = project_with_depth(intr, pose, ring)
        if np.all(z > NEAR_M):
            decoys.append(_ellipse_from_points(uv))
    cam = np.asarray(pose.position_ned_m)
    los = target - cam
    rng_m = float(np.linalg.norm(los))
    off = math.degrees(math.acos(max(-1.0, min(1.0, los[2] / rng_m))))
    present = scene.marker is not None and scene.platform is not None
    centre_px = ell = x_ang = None
    frac = 0.0
    if present:
        assert scene.platform is not None and scene.marker is not None
        ps = scene.platform
        fwd, right = _platform_axes(ps.heading_rad)
        c = np.asarray(ps.position_ned_m, float)
        r0 = scene.marker.outer_diameter_m / 2.0
        uv, z = project_with_depth(
            intr, pose, np.vstack([c, c + 0.5 * fwd, _ellipse_ring(c, fwd * r0, right * r0, 96)])
        )
        if np.all(z > NEAR_M) and cam[2] < c[2]:
            centre_px = (float(uv[0, 0]), float(uv[0, 1]))
            x_ang = math.degrees(math.atan2(uv[1, 1] - uv[0, 1], uv[1, 0] - uv[0, 0]))
            ell = _ellipse_from_points(uv[2:])
            # visible fraction: rasterise the disc, the image bounds and the occluders
            pts = uv[2:]
            lo = np.floor(pts.min(axis=0)).astype(int) - 2
            hi = np.ceil(pts.max(axis=0)).astype(int) + 2
            size = hi - lo
            if size[0] * size[1] < 4_000_000:
                disc = np.zeros((size[1], size[0]), np.uint8)
                cv2.fillPoly(
                    disc, [np.round((pts - lo) * 16).astype(np.int32).reshape(-1, 1, 2)], 255, cv2.LINE_8, 4
                )
                total = max(1, int(np.count_nonzero(disc)))
                vis = np.zeros_like(disc)
                ix0, iy0 = max(0, -lo[0]), max(0, -lo[1])
                ix1, iy1 = min(size[0], intr.width_px - lo[0]), min(size[1], intr.height_px - lo[1])
                if ix1 > ix0 and iy1 > iy0:
                    vis[iy0:iy1, ix0:ix1] = 255
                for occ in scene.occluders:
                    op = np.asarray(occ.vertices_px, float) - lo
                    cv2.fillPoly(
                        vis, [np.round(op * 16).astype(np.int32).reshape(-1, 1, 2)], 0, cv2.LINE_8, 4
                    )
                frac = float(np.count_nonzero(disc & vis)) / total
    visible = bool(present and ell is not None and frac >= 0.5 and ell.semi_minor_px >= 3.0)
    return ViewTruth(
        present, visible, frac, centre_px, ell, x_ang, tuple(decoys), rng_m, off, blur, pose, intr
    )


def random_view(
    seed: int,
    range_m: float | None = None,
    off_nadir_deg: float | None = None,
    intrinsics: CameraIntrinsics | None = None,
    marker: MarkerSpec | None = None,
    blur: bool = True,
    lighting: bool = True,
    clutter: bool = True,
    occlusion_prob: float = 0.3,
    noise: bool = True,
    centre_jitter: float = 0.6,
) -> tuple[np.ndarray, ViewTruth]:
    """A random view of the marker on the vehicle roof, with its ground truth.

    ``range_m``: camera to marker centre (m; default uniform 5..35); ``off_nadir_deg``: line of sight
    from the vertical (default uniform 0..60); the marker centre lands uniformly within
    ``centre_jitter`` of the half-image around the centre; random exposure (2..12 ms) and camera
    rate (motion blur), gain/shadow band, noise, 0..10 decoys around the vehicle, and with
    ``occlusion_prob`` an occluding polygon over part of the marker. Deterministic in ``seed``.
    """
    g = np.random.default_rng(seed)
    spec = marker if marker is not None else load_marker()
    intr = intrinsics if intrinsics is not None else CameraIntrinsics()
    intr = dataclasses.replace(intr, exposure_s=min(float(g.uniform(0.002, 0.012)), 1.0 / intr.fps))
    rm = float(range_m) if range_m is not None else float(g.uniform(5.0, 35.0))
    off = math.radians(off_nadir_deg if off_nadir_deg is not None else float(g.uniform(0.0, 60.0)))
    roof_h = float(g.uniform(1.4, 2.4))
    pos = (float(g.uniform(-150, 150)), float(g.uniform(-150, 150)), -roof_h)
    ps = PlatformState(0.0, pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), float(g.uniform(-math.pi, math.pi)))
    target = np.asarray(pos, float)
    pose = _place_camera(g, target, rm, off, intr, centre_jitter, blur)
    extras = _random_scene_extras(g, lighting, noise)
    decoys: tuple[Decoy, ...] = ()
    if clutter:
        decoys = scatter_decoys(
            int(g.integers(0, 2**31)), (pos[0], pos[1], 0.0), max(4.0, 0.6 * rm), int(g.integers(0, 11))
        )
        # keep them off the vehicle footprint so they are visible
        decoys = tuple(
            d for d in decoys if math.hypot(d.centre_ned_m[0] - pos[0], d.centre_ned_m[1] - pos[1]) > 3.2
        )
    scene = SceneState(platform=ps, marker=spec, decoys=decoys, motion_blur=blur, **extras)  # type: ignore[arg-type]
    if g.uniform() < occlusion_prob:
        t0 = _truth_for(pose, intr, scene, target, (0.0, 0.0))
        if t0.outer_ellipse is not None:
            scene = dataclasses.replace(scene, occluders=(_occluder_over(g, t0.outer_ellipse),))
    frame = render(0.0, pose, intr, scene, int(g.integers(0, 2**31)))
    return frame.image_bgr, _truth_for(pose, intr, scene, target, frame.blur_px)


def random_decoy_view(
    seed: int,
    range_m: float | None = None,
    off_nadir_deg: float | None = None,
    intrinsics: CameraIntrinsics | None = None,
    blur: bool = True,
    lighting: bool = True,
    noise: bool = True,
    vehicle_prob: float = 0.5,
    centre_jitter: float = 0.6,
) -> tuple[np.ndarray, ViewTruth]:
    """A random view with decoys and NO marker: the camera looks at a decoy (range/angle as in
    ``random_view``); with ``vehicle_prob`` the (marker-less) vehicle stands nearby. Truth lists the
    decoy outlines; ``marker_present`` is False."""
    g = np.random.default_rng(seed + 1_000_000_007)
    intr = intrinsics if intrinsics is not None else CameraIntrinsics()
    intr = dataclasses.replace(intr, exposure_s=min(float(g.uniform(0.002, 0.012)), 1.0 / intr.fps))
    rm = float(range_m) if range_m is not None else float(g.uniform(5.0, 35.0))
    off = math.radians(off_nadir_deg if off_nadir_deg is not None else float(g.uniform(0.0, 60.0)))
    centre = (float(g.uniform(-150, 150)), float(g.uniform(-150, 150)), 0.0)
    kind = DECOY_KINDS[int(g.integers(0, len(DECOY_KINDS)))]
    main = make_decoy(kind, centre, float(g.uniform(0.3, 0.9)), g)
    others = scatter_decoys(int(g.integers(0, 2**31)), centre, max(4.0, 0.6 * rm), int(g.integers(0, 9)))
    ps = None
    if g.uniform() < vehicle_prob:
        a = float(g.uniform(0, 2 * math.pi))
        d = float(g.uniform(3.5, 8.0))
        ps = PlatformState(
            0.0,
            (centre[0] + d * math.cos(a), centre[1] + d * math.sin(a), -float(g.uniform(1.4, 2.4))),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            float(g.uniform(-math.pi, math.pi)),
        )
    target = np.asarray(centre, float)
    pose = _place_camera(g, target, rm, off, intr, centre_jitter, blur)
    extras = _random_scene_extras(g, lighting, noise)
    scene = SceneState(platform=ps, marker=None, decoys=(main, *others), motion_blur=blur, **extras)  # type: ignore[arg-type]
    frame = render(0.0, pose, intr, scene, int(g.integers(0, 2**31)))
    return frame.image_bgr, _truth_for(pose, intr, scene, target, frame.blur_px)
