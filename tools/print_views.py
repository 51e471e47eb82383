"""Camera views of a PRINTED pad that the SITL renderer did not make: the detectors' second test set.

``printed_view(seed, PrintedPad.from_png(png, spec))`` reads nothing of ``sitl.camera``: it takes the
pad as printed (the PNG ``companion marker --out`` wrote, decoded from its bytes), lays it on a
procedural scene with a pinhole camera at a random range, view angle and roll (the PNG's pixels warped by
the plane's homography, mip-mapped when far), and spoils it the ways a real camera does and our renderer
does not: clutter that is not ellipses (boards, checkerboards, other AprilTag ids, ArUco markers,
strips), an uneven light ramp, gamma, a shadow polygon, defocus and motion blur, noise and JPEG
compression, and with some probability an occluder over part of the pad. ``printed_decoy_view`` is the
same scene without the pad. Deterministic in the seed; the truth says where each tag's corners are and
whether it is wholly visible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from companion.common.marker import AprilTagPadSpec, PadSpec

WIDTH_PX, HEIGHT_PX = 640, 480


@dataclass(frozen=True)
class PrintedPad:
    """The printed pad: its design and its PNG decoded, with the mip levels (each half the last)."""

    spec: PadSpec
    levels: tuple[np.ndarray, ...]

    @classmethod
    def from_png(cls, png: bytes, spec: PadSpec) -> PrintedPad:
        img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError("the pad PNG does not decode")
        levels = [img]
        while min(levels[-1].shape) > 32:
            levels.append(cv2.pyrDown(levels[-1]))
        return cls(spec, tuple(levels))


@dataclass(frozen=True, slots=True)
class PrintedTag:
    tag_id: int
    corners_px: np.ndarray          # (4, 2), cv2.aruco's order
    min_side_px: float
    visible: bool                   # wholly in the image (2 px margin) and not under the occluder


@dataclass(frozen=True, slots=True)
class PrintedTruth:
    """``centre_px``: the pad centre's image (None: no pad or behind the camera); ``ref_semi_px``,
    ``ref_semi_minor_px``: the semi-axes of the image of the pad's reference circle (``outer_diameter_m``:
    the rings' outer ring, the tag pad's big tag side); ``fx_px``: the
    camera's focal length; ``range_m``, ``off_nadir_deg``: camera to pad centre; ``tags``: AprilTag pads'
    tags; ``pad_inside``: the whole board in the image and unoccluded."""

    pad_present: bool
    centre_px: tuple[float, float] | None
    ref_semi_px: float
    ref_semi_minor_px: float
    fx_px: float
    range_m: float
    off_nadir_deg: float
    tags: tuple[PrintedTag, ...]
    pad_inside: bool


def _look_at(cam: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """World (x, y on the pad plane, z up) -> camera (x right, y down, z forward) rotation."""
    z = target - cam
    z /= np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[2]) > 0.99 else np.array([0.0, 0.0, 1.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.vstack([x, y, z])
    c, s = math.cos(roll), math.sin(roll)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ r


def _background(g: np.random.Generator, avoid: tuple[int, ...]) -> np.ndarray:
    """A procedural scene (BGR): smooth fields, patches, strips and square clutter."""
    h, w = HEIGHT_PX, WIDTH_PX
    img = np.zeros((h, w, 3), np.float32)
    for sigma, amp, sub in ((60.0, 40.0, 16), (12.0, 25.0, 4), (2.0, 12.0, 1)):
        # smooth fields made at a coarse resolution and scaled up: the same look for a fraction of the cost
        n = g.standard_normal((h // sub, w // sub)).astype(np.float32)
        n = cv2.GaussianBlur(n, (0, 0), sigma / sub)
        if sub > 1:
            n = cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC)
        n /= max(1e-6, float(n.std()))
        img += amp * n[..., None] * g.uniform(0.5, 1.0, 3).astype(np.float32)
    img += g.uniform(50, 170, 3).astype(np.float32)
    for _ in range(int(g.integers(3, 12))):            # patches: roofs, cars, tarmac
        pts = (g.uniform([0, 0], [w, h], (4, 2))).astype(np.int32)
        cv2.fillConvexPoly(img, cv2.convexHull(pts), [float(x) for x in g.uniform(20, 230, 3)], cv2.LINE_AA)
    for _ in range(int(g.integers(0, 5))):             # strips: lane marks, kerbs
        p0 = g.uniform([0, 0], [w, h])
        p1 = p0 + g.uniform(-300, 300, 2)
        cv2.line(img, tuple(int(v) for v in p0), tuple(int(v) for v in p1), [float(g.uniform(180, 255))] * 3,
                 int(g.integers(2, 9)), cv2.LINE_AA)
    img = np.clip(img, 0, 255).astype(np.uint8)
    for _ in range(int(g.integers(1, 6))):
        _clutter(img, g, avoid)
    return img


def _clutter(img: np.ndarray, g: np.random.Generator, avoid: tuple[int, ...]) -> None:
    """One square-ish thing that is not the pad, warped onto ``img``: a white board, a checkerboard, a
    36h11 tag of another id, an ArUco 4x4 marker."""
    kind = int(g.integers(0, 4))
    n = 64
    if kind == 0:
        tex = np.full((n, n), int(g.integers(200, 256)), np.uint8)
    elif kind == 1:
        k = int(g.integers(3, 9))
        cells = (np.indices((k, k)).sum(axis=0) % 2 * 255).astype(np.uint8)
        tex = cv2.resize(cells, (n, n), interpolation=cv2.INTER_NEAREST)
    else:
        d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11 if kind == 2
                                              else cv2.aruco.DICT_4X4_50)
        ids = [i for i in range(50) if kind == 3 or i not in avoid]
        tag = cv2.aruco.generateImageMarker(d, int(g.choice(ids)), n - 16)
        tex = np.full((n, n), 255, np.uint8)
        tex[8:-8, 8:-8] = tag
    side = float(g.uniform(12, 120))
    c = g.uniform([0, 0], [WIDTH_PX, HEIGHT_PX])
    a = float(g.uniform(0, 2 * math.pi))
    sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64) * side / 2
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    dst = sq @ rot.T * g.uniform(0.6, 1.0, (1, 2)) + c + g.normal(0, side * 0.06, (4, 2))
    src = np.array([[0, 0], [n, 0], [n, n], [0, n]], np.float64)
    _paste(img, tex, cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32)))


def _paste(img: np.ndarray, tex: np.ndarray, hom: np.ndarray) -> None:
    """Warp the grey ``tex`` by ``hom`` onto ``img`` (anti-aliased outline), in its bounding box only."""
    h, w = img.shape[:2]
    t = tex.shape[0]
    quad = _apply(hom, np.array([[0, 0], [t, 0], [t, t], [0, t]], np.float64) - 0.5)
    x0, y0 = (max(0, int(math.floor(v)) - 1) for v in quad.min(axis=0))
    x1, y1 = min(w, int(math.ceil(quad[:, 0].max())) + 2), min(h, int(math.ceil(quad[:, 1].max())) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ hom
    size = (x1 - x0, y1 - y0)
    warped = cv2.warpPerspective(tex, shift, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    alpha = cv2.warpPerspective(np.full(tex.shape, 255, np.uint8), shift, size, flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    a = alpha.astype(np.float32)[..., None] / 255.0
    roi = img[y0:y1, x0:x1]
    roi[:] = np.clip(roi * (1.0 - a) + warped[..., None].astype(np.float32) * a, 0, 255).astype(np.uint8)


def _spoil(img: np.ndarray, g: np.random.Generator) -> np.ndarray:
    """Light ramp, shadow, gamma, defocus, motion blur, noise, JPEG."""
    h, w = img.shape[:2]
    a = float(g.uniform(0, 2 * math.pi))
    gain = float(g.uniform(0.55, 1.3))
    slope = float(g.uniform(0.0, 0.5)) / w
    xs = (np.arange(w, dtype=np.float32) - w / 2) * (slope * math.cos(a))
    ys = (np.arange(h, dtype=np.float32) - h / 2) * (slope * math.sin(a))
    light = gain * (1.0 + ys[:, None] + xs[None, :])
    if g.uniform() < 0.35:
        mask = np.zeros((h, w), np.float32)
        pts = g.uniform([-w / 2, -h / 2], [1.5 * w, 1.5 * h], (4, 2)).astype(np.int32)
        cv2.fillConvexPoly(mask, cv2.convexHull(pts), 1.0, cv2.LINE_AA)
        mask = cv2.GaussianBlur(mask, (0, 0), float(g.uniform(1.0, 8.0)))
        light *= 1.0 - float(g.uniform(0.3, 0.6)) * mask
    lit = cv2.multiply(img.astype(np.float32), cv2.merge([light, light, light]))
    gamma = float(g.uniform(0.7, 1.4))
    lut = np.clip(255.0 * (np.arange(256) / 255.0) ** gamma, 0, 255).astype(np.uint8)
    out = cv2.LUT(np.clip(lit, 0, 255).astype(np.uint8), lut)
    sigma = float(g.uniform(0.0, 1.2))
    if sigma > 0.3:
        out = cv2.GaussianBlur(out, (0, 0), sigma)
    length = float(g.uniform(0.0, 4.0))
    if length >= 1.0:
        k = int(math.ceil(length)) * 2 + 1
        ker = np.zeros((k, k), np.float32)
        b = float(g.uniform(0, math.pi))
        c = k // 2
        d = np.array([math.cos(b), math.sin(b)]) * length / 2
        p0 = (int(round(c - d[0])), int(round(c - d[1])))
        cv2.line(ker, p0, (int(round(c + d[0])), int(round(c + d[1]))), 1.0, 1, cv2.LINE_AA)
        out = cv2.filter2D(out, -1, ker / max(1e-6, float(ker.sum())))
    noise = g.standard_normal(out.shape, dtype=np.float32) * float(g.uniform(0.5, 6.0))
    out = np.clip(out.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(g.integers(50, 96))])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else out


def printed_view(seed: int, printed: PrintedPad, range_m: float | None = None,
                 off_nadir_deg: float | None = None, occlusion_prob: float = 0.25
                 ) -> tuple[np.ndarray, PrintedTruth]:
    """A view of the printed pad (``PrintedPad.from_png`` of the bytes ``companion marker --out pad.png``
    wrote, with its design for the truth): range (m) default uniform 2..30, view angle from the vertical
    default 0..60 deg, focal length from a 50..70 deg field of view, the pad centre anywhere in the middle
    70 % of the image."""
    g = np.random.default_rng([seed, 7])
    spec = printed.spec
    rm = float(range_m) if range_m is not None else float(g.uniform(2.0, 30.0))
    off = math.radians(off_nadir_deg if off_nadir_deg is not None else float(g.uniform(0.0, 60.0)))
    fx = (WIDTH_PX / 2.0) / math.tan(math.radians(float(g.uniform(50.0, 70.0))) / 2.0)
    k = np.array([[fx, 0.0, (WIDTH_PX - 1) / 2.0], [0.0, fx, (HEIGHT_PX - 1) / 2.0], [0.0, 0.0, 1.0]])
    az = float(g.uniform(0, 2 * math.pi))
    cam = rm * np.array([math.sin(off) * math.cos(az), math.sin(off) * math.sin(az), math.cos(off)])
    rot = _look_at(cam, np.zeros(3), float(g.uniform(-math.pi, math.pi)))
    # aim so that the pad centre lands anywhere in the middle of the image
    du, dv = g.uniform(-0.35, 0.35) * WIDTH_PX, g.uniform(-0.35, 0.35) * HEIGHT_PX
    tilt = cv2.Rodrigues(np.array([dv / fx, -du / fx, 0.0]))[0]
    rot = tilt @ rot
    t = -rot @ cam
    h_pad = k @ np.c_[rot[:, 0], rot[:, 1], t]                     # pad (x, y) m -> image px
    h_pad /= h_pad[2, 2]
    img = _background(g, spec.tag_ids if isinstance(spec, AprilTagPadSpec) else ())
    # texture level: about one texel per image pixel or more (mip-mapping by pyrDown, as a GPU would)
    ppm0 = printed.levels[0].shape[0] / spec.board_size_m
    level = next((i for i in range(len(printed.levels)) if fx / rm / (ppm0 / 2 ** i) >= 0.5),
                 len(printed.levels) - 1)
    tex = printed.levels[level]
    # pyrDown's pixel j is centred on pixel 2 j of the level below
    level_ppm = ppm0 / 2 ** level
    c0 = (printed.levels[0].shape[0] - 1) / 2.0 / 2 ** level
    a_tex = np.array([[1.0 / level_ppm, 0.0, -c0 / level_ppm], [0.0, -1.0 / level_ppm, c0 / level_ppm],
                      [0.0, 0.0, 1.0]])                           # texel (col, row) -> pad (x, y)
    _paste(img, tex, h_pad @ a_tex)
    occluder = None
    board = spec.board_size_m / 2.0 * np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]], np.float64)
    board_px = _apply(h_pad, board)
    if g.uniform() < occlusion_prob:
        c = board_px.mean(axis=0)
        r = float(np.linalg.norm(board_px - c, axis=1).max())
        a = float(g.uniform(0, 2 * math.pi))
        nrm = np.array([math.cos(a), math.sin(a)])
        tan = np.array([-nrm[1], nrm[0]])
        edge = c + nrm * r * float(g.uniform(-0.3, 0.8))
        occluder = np.array([edge + 3 * r * tan, edge - 3 * r * tan, edge - 3 * r * tan + 3 * r * nrm,
                             edge + 3 * r * tan + 3 * r * nrm])
        cv2.fillConvexPoly(img, np.round(occluder).astype(np.int32),
                           [float(x) for x in g.uniform(20, 200, 3)], cv2.LINE_AA)
    img = _spoil(img, g)
    ctr = _apply(h_pad, np.zeros((1, 2)))[0]
    tags: list[PrintedTag] = []
    if isinstance(spec, AprilTagPadSpec):
        for tg in spec.tags:
            uv = _apply(h_pad, tg.corners_m())
            side = float(np.min(np.linalg.norm(uv - np.roll(uv, 1, axis=0), axis=1)))
            tags.append(PrintedTag(tg.id, uv, side, _clear(uv, occluder)))
    ref = _apply(h_pad, spec.outer_diameter_m / 2.0 * np.c_[np.cos(np.linspace(0, 2 * np.pi, 64)),
                                                             np.sin(np.linspace(0, 2 * np.pi, 64))])
    (_, _), (d1, d2), _ = cv2.fitEllipse(ref.astype(np.float32))
    truth = PrintedTruth(True, (float(ctr[0]), float(ctr[1])), max(d1, d2) / 2.0, min(d1, d2) / 2.0, fx, rm,
                         math.degrees(off), tuple(tags), _clear(board_px, occluder))
    return img, truth


def printed_decoy_view(seed: int, avoid_ids: tuple[int, ...] = ()) -> np.ndarray:
    """The same kind of scene with no pad (its clutter includes 36h11 tags, never of ``avoid_ids``)."""
    g = np.random.default_rng([seed, 11])
    img = _background(g, avoid_ids)
    for _ in range(int(g.integers(0, 4))):
        _clutter(img, g, avoid_ids)
    return _spoil(img, g)


def _apply(hom: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.c_[xy, np.ones(len(xy))] @ hom.T
    return np.asarray(p[:, :2] / p[:, 2:3])


def _clear(uv: np.ndarray, occluder: np.ndarray | None) -> bool:
    inside = bool(np.all(uv >= 2.0) and np.all(uv[:, 0] <= WIDTH_PX - 3.0)
                  and np.all(uv[:, 1] <= HEIGHT_PX - 3.0))
    if not inside or occluder is None:
        return inside
    area, _ = cv2.intersectConvexConvex(uv.astype(np.float32), occluder.astype(np.float32))
    return bool(area <= 0.0)
