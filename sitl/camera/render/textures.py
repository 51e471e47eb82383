"""Procedural textures: the periodic ground tile (grass, asphalt roads with lane markings) as a mip
pyramid, and the marker board.

The ground pyramid is a pure function of its seed and this module's code; ``GroundTextures`` memoises
it per seed in the process and persists it in an injected ``TextureStore`` under
``ground_texture_key``, which hashes the generating code's source with every constant and library
version the bytes depend on, so a change to any of them builds afresh. Arrays from the store are
checked to be a pyramid of the expected shape before use.
"""

from __future__ import annotations

import functools
import hashlib
import inspect

import cv2
import numpy as np

from companion.common.marker import PadSpec, draw_marker
from sitl.camera.render.texture_store import Levels, TextureStore

GROUND_RES_M = 0.05  # metres per ground texel (mip level 0)
GROUND_TILE_PX = 1024  # texels per tile side (51.2 m)
ROAD_EW_NORTH_M = 7.0  # the east-west road's centre line (paper scenario A drives along it)
ROAD_HALF_WIDTH_M = 3.5
TILED_MIN_PX = 1024  # coarse mip levels are tiled up to this size (periodic: the same texture)


def _fbm(rng: np.random.Generator, n: int, beta: float) -> np.ndarray:
    """Periodic fractal noise (n x n, zero mean, unit std) by spectral synthesis."""
    f = np.fft.fftfreq(n)
    k = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    k[0, 0] = 1.0
    spec = np.fft.fft2(rng.standard_normal((n, n))) / k**beta
    spec[0, 0] = 0.0
    out = np.real(np.fft.ifft2(spec))
    return ((out - out.mean()) / (out.std() + 1e-12)).astype(np.float32)


def build_ground_pyramid(seed: int) -> Levels:
    """The ground tile's mip pyramid built from scratch: level 0 GROUND_TILE_PX square, BGR uint8, rows =
    north, columns = east, an east-west road along north = ROAD_EW_NORTH_M and a north-south one along
    east = 0; each further level halves it, down to 64 texels."""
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


@functools.lru_cache(maxsize=1)
def _pyr_wrap_ok() -> bool:
    try:
        cv2.pyrDown(np.zeros((8, 8), np.uint8), borderType=cv2.BORDER_WRAP)
        return True
    except cv2.error:
        return False


def ground_texture_key(seed: int) -> str | None:
    """The store key of ``build_ground_pyramid(seed)``: a hash of the generating code and everything
    else its bytes depend on; None when the source is not available to key on (then no store)."""
    try:
        src = inspect.getsource(build_ground_pyramid) + inspect.getsource(_fbm)
    except (OSError, TypeError):
        return None
    key = repr((src, int(seed), GROUND_TILE_PX, GROUND_RES_M, ROAD_EW_NORTH_M, ROAD_HALF_WIDTH_M,
                _pyr_wrap_ok(), np.__version__, cv2.__version__))
    return f"ground_{hashlib.sha256(key.encode()).hexdigest()[:24]}"


def is_ground_pyramid(levels: Levels) -> bool:
    """``levels`` has the shape of a ground pyramid: GROUND_TILE_PX square BGR uint8 at level 0, each
    level half the previous one (rounded up)."""
    n = GROUND_TILE_PX
    if not levels or levels[0].shape != (n, n, 3):
        return False
    for i, lv in enumerate(levels):
        if lv.dtype != np.uint8 or lv.ndim != 3 or lv.shape[2] != 3:
            return False
        if i and lv.shape[0] != (levels[i - 1].shape[0] + 1) // 2:
            return False
    return True


class GroundTextures:
    """The ground pyramids per seed, as the renderer samples them: ``pyramid(seed)`` (from ``store``
    when it holds a valid one, else built and put there) and ``tiled(seed)``, every level repeated to
    at least ``TILED_MIN_PX`` texels a side so that a warp of the visible ground stays inside one
    array. Both are memoised (a few seeds) in the process."""

    def __init__(self, store: TextureStore) -> None:
        self.store = store
        self.pyramid = functools.lru_cache(maxsize=4)(self._pyramid)
        self.tiled = functools.lru_cache(maxsize=4)(self._tiled)

    def _pyramid(self, seed: int) -> Levels:
        key = ground_texture_key(seed)
        if key is not None:
            levels = self.store.get(key)
            if levels is not None and is_ground_pyramid(levels):
                return levels
        levels = build_ground_pyramid(seed)
        if key is not None:
            self.store.put(key, levels)
        return levels

    def _tiled(self, seed: int) -> Levels:
        return tuple(np.ascontiguousarray(np.tile(lv, (max(1, TILED_MIN_PX // lv.shape[0]),) * 2 + (1,)))
                     for lv in self.pyramid(seed))


@functools.lru_cache(maxsize=32)
def marker_texture(spec: PadSpec, px_per_m: float) -> np.ndarray:
    """The marker board (BGR uint8) at ``px_per_m``."""
    return cv2.cvtColor(marker_texture_gray(spec, px_per_m), cv2.COLOR_GRAY2BGR)


@functools.lru_cache(maxsize=32)
def marker_texture_gray(spec: PadSpec, px_per_m: float) -> np.ndarray:
    """``marker_texture`` as one grey channel (what the renderer warps)."""
    return draw_marker(spec, px_per_m)

