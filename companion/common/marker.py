"""The landing pad on the platform roof: its design (a ``config/marker*.toml`` file), drawn to scale.

Two designs, selected by the file's ``kind``:

* ``rings`` (``config/marker.toml``, ``MarkerSpec``): concentric black and white rings on a white board;
* ``apriltag`` (``config/marker_apriltag.toml``, ``AprilTagPadSpec``): AprilTag 36h11 tags on a white
  board, nested: a big tag found far off, a small one inside one of its black data cells, seen at
  touchdown (the big tag still decodes: the small tag and its white margin read as that black cell).

One definition serves the printer (``companion marker --out``), the SITL's camera renderer (the roof
texture) and the detectors (the ring ratios; the tags' corners on the pad). Pad frame: x forward (the
platform's heading), y left, metres, origin the pad centre (the landing point). Pure: returns arrays;
files only in ``load_marker`` / ``save_marker``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from companion.common.configio import ConfigError, Field, load_toml, validate
from companion.common.paths import shipped_config_dir

KINDS = ("rings", "apriltag")
TAG_DICTIONARIES = ("36h11",)       # AprilTag families drawn and detected (OpenCV's cv2.aruco names)
TAG_GRID = 8                        # 36h11: 6 x 6 data cells inside a one-cell black border
TAG_COUNT = {"36h11": 587}

SCHEMA: dict[str, Any] = {
    "kind": Field("str", "rings", choices=KINDS, doc="the pad design"),
    "name": Field("str", "concentric_rings_v1"),
    "ring_diameters_m": Field("floats", (1.20, 0.96, 0.66, 0.42, 0.16), lo=0.01, hi=10.0, unit="m",
                              doc="ring diameters, outermost first, strictly decreasing"),
    "outer_color": Field("str", "black", choices=("black", "white")),
    "board_size_m": Field("float", 1.40, lo=0.02, hi=12.0, unit="m", doc="square backing board"),
    "notch": Field("bool", True, doc="orientation wedge at +x"),
}

TAG_PAD_SCHEMA: dict[str, Any] = {
    "kind": Field("str", "apriltag", choices=KINDS, doc="the pad design"),
    "name": Field("str", "apriltag_36h11_nested_v1"),
    "dictionary": Field("str", "36h11", choices=TAG_DICTIONARIES, doc="AprilTag family"),
    "board_size_m": Field("float", 1.40, lo=0.02, hi=12.0, unit="m", doc="square white board"),
}

TAG_SCHEMA: dict[str, Any] = {
    "id": Field("int", lo=0, hi=TAG_COUNT["36h11"] - 1, doc="tag id in the family"),
    "size_m": Field("float", lo=0.01, hi=12.0, unit="m", doc="side of the tag's black square"),
    "centre_m": Field("vec2", (0.0, 0.0), lo=-6.0, hi=6.0, unit="m", doc="tag centre on the pad (x, y)"),
}


@dataclass(frozen=True, slots=True)
class MarkerSpec:
    """The concentric-rings marker."""

    name: str
    ring_diameters_m: tuple[float, ...]
    outer_color: str
    board_size_m: float
    notch: bool

    @property
    def kind(self) -> Literal["rings"]:
        return "rings"

    @property
    def outer_diameter_m(self) -> float:
        """The reference diameter: what the geometry ranges by (the outer ring)."""
        return self.ring_diameters_m[0]

    @property
    def ring_ratios(self) -> tuple[float, ...]:
        """Each ring's diameter over the outer diameter (what survives projection as axis ratios)."""
        d0 = self.ring_diameters_m[0]
        return tuple(d / d0 for d in self.ring_diameters_m)


@dataclass(frozen=True, slots=True)
class TagSpec:
    """One tag: its id, the side of its black square (m) and its centre on the pad (m, pad frame)."""

    id: int
    size_m: float
    centre_m: tuple[float, float]

    @property
    def cell_m(self) -> float:
        return self.size_m / TAG_GRID

    def corners_m(self) -> np.ndarray:
        """(4, 2) pad coordinates of the black square's corners in cv2.aruco's order: the tag image's
        top-left, top-right, bottom-right, bottom-left (the image's top row is at +y)."""
        x, y = self.centre_m
        h = self.size_m / 2.0
        return np.array([[x - h, y + h], [x + h, y + h], [x + h, y - h], [x - h, y - h]], np.float64)


@dataclass(frozen=True, slots=True)
class AprilTagPadSpec:
    """The AprilTag pad: ``tags`` biggest first."""

    name: str
    dictionary: str
    board_size_m: float
    tags: tuple[TagSpec, ...]

    @property
    def kind(self) -> Literal["apriltag"]:
        return "apriltag"

    @property
    def outer_diameter_m(self) -> float:
        """The reference diameter: the detector reports the image of a circle this wide around the pad
        centre (the biggest tag's side: close to the rings' 1.20 m, so the pipeline's size rules carry)."""
        return self.tags[0].size_m

    @property
    def tag_ids(self) -> tuple[int, ...]:
        return tuple(t.id for t in self.tags)

    def tag(self, tag_id: int) -> TagSpec | None:
        return next((t for t in self.tags if t.id == tag_id), None)


PadSpec = MarkerSpec | AprilTagPadSpec


# ------------------------------------------------------------------------------------------- loading
def marker_from_dict(data: dict[str, Any], file: str = "<memory>") -> PadSpec:
    kind = data.get("kind", "rings")
    if kind not in KINDS:
        raise ConfigError(file, "kind", "one of " + " | ".join(KINDS), kind)
    if kind == "apriltag":
        return _tag_pad_from_dict(data, file)
    v = validate(data, SCHEMA, file)
    d = v["ring_diameters_m"]
    if len(d) < 2 or any(b >= a for a, b in zip(d, d[1:])):
        raise ConfigError(file, "ring_diameters_m", "at least 2 strictly decreasing diameters", list(d))
    if v["board_size_m"] < d[0]:
        raise ConfigError(file, "board_size_m", f">= the outer ring diameter {d[0]} m", v["board_size_m"])
    return MarkerSpec(v["name"], tuple(d), v["outer_color"], v["board_size_m"], v["notch"])


def _tag_pad_from_dict(data: dict[str, Any], file: str) -> AprilTagPadSpec:
    raw = data.get("tags")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(file, "tags", "an array of tables [[tags]] (id, size_m, centre_m), at least one",
                          raw)
    v = validate({k: x for k, x in data.items() if k != "tags"}, TAG_PAD_SCHEMA, file)
    tags: list[tuple[int, TagSpec]] = []
    for i, t in enumerate(raw):
        if not isinstance(t, dict):
            raise ConfigError(file, f"tags[{i}]", "a table (id, size_m, centre_m)", t)
        tv = validate(t, TAG_SCHEMA, file, f"tags[{i}].")
        if tv["id"] >= TAG_COUNT[v["dictionary"]]:
            raise ConfigError(file, f"tags[{i}].id", f"an id in [0, {TAG_COUNT[v['dictionary']] - 1}]",
                              tv["id"])
        if any(tv["id"] == o.id for _, o in tags):
            raise ConfigError(file, f"tags[{i}].id", "an id no other tag of the pad has", tv["id"])
        tags.append((i, TagSpec(tv["id"], tv["size_m"], (tv["centre_m"][0], tv["centre_m"][1]))))
    hb = v["board_size_m"] / 2.0
    for i, t in tags:
        # half a cell of white between the tag's black border and the board's edge, at least
        reach = max(abs(t.centre_m[0]), abs(t.centre_m[1])) + t.size_m / 2.0 + t.cell_m / 2.0
        if reach > hb + 1e-9:
            raise ConfigError(file, f"tags[{i}]", f"a tag on the {v['board_size_m']:g} m board with half a "
                              f"cell ({t.cell_m / 2:.3g} m) of white around it", f"reaching {reach:.4g} m")
    ordered = sorted(tags, key=lambda it: -it[1].size_m)
    for j, (i, small) in enumerate(ordered):
        for _, big in ordered[:j]:
            _check_nesting(file, i, small, big, v["dictionary"])
    return AprilTagPadSpec(v["name"], v["dictionary"], v["board_size_m"], tuple(t for _, t in ordered))


def _check_nesting(file: str, i: int, small: TagSpec, big: TagSpec, dictionary: str) -> None:
    """``small`` (with its one-cell white margin) must be clear of ``big``'s black square or fill one of
    its black data cells (so ``big`` still decodes), else ``ConfigError`` naming ``tags[i]``."""
    qs = small.size_m / 2.0 + small.cell_m          # the small tag's square with its white margin
    hb = big.size_m / 2.0
    dx, dy = small.centre_m[0] - big.centre_m[0], small.centre_m[1] - big.centre_m[1]
    if abs(dx) >= hb + qs - 1e-9 or abs(dy) >= hb + qs - 1e-9:
        return                                       # clear of it
    c = big.cell_m
    col, row = math.floor(dx / c + TAG_GRID / 2.0), math.floor(TAG_GRID / 2.0 - dy / c)
    cx, cy = (col + 0.5 - TAG_GRID / 2.0) * c, (TAG_GRID / 2.0 - row - 0.5) * c
    inside = (abs(dx - cx) + qs <= c / 2.0 + 1e-9 and abs(dy - cy) + qs <= c / 2.0 + 1e-9
              and 1 <= row <= TAG_GRID - 2 and 1 <= col <= TAG_GRID - 2)
    if not inside or tag_cells(dictionary, big.id)[row, col]:
        raise ConfigError(file, f"tags[{i}]", f"clear of tag id {big.id}, or with its one-cell white margin "
                          f"inside one black data cell of it ({c:.4g} m)",
                          f"id {small.id} at {list(small.centre_m)}")


def default_marker_path() -> Path:
    return shipped_config_dir() / "marker.toml"


def load_marker(path: str | Path | None = None) -> PadSpec:
    """The pad described by ``path`` (default: the shipped rings marker)."""
    p = Path(path) if path is not None else default_marker_path()
    return marker_from_dict(load_toml(p), str(p))


def load_ring_marker(path: str | Path | None = None) -> MarkerSpec:
    """``load_marker`` for what must be a rings marker (the ring detector's configuration)."""
    spec = load_marker(path)
    if not isinstance(spec, MarkerSpec):
        raise ConfigError(str(path or default_marker_path()), "kind", "rings", spec.kind)
    return spec


# ------------------------------------------------------------------------------------------- drawing
@functools.lru_cache(maxsize=64)
def tag_cells(dictionary: str, tag_id: int) -> np.ndarray:
    """The tag's (8, 8) cells, True = white, row 0 at the tag's top (+y on the pad), the black border
    included: the code words of OpenCV's dictionary, the ones its detector decodes."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(_ARUCO_DICT[dictionary])
    bits = cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[tag_id:tag_id + 1], d.markerSize)
    cells = np.zeros((TAG_GRID, TAG_GRID), bool)
    cells[1:-1, 1:-1] = np.asarray(bits).reshape(d.markerSize, d.markerSize) > 0
    cells.setflags(write=False)
    return cells


_ARUCO_DICT = {"36h11": 20}          # cv2.aruco.DICT_APRILTAG_36h11 (not imported at module load)


def draw_marker(spec: PadSpec, px_per_m: float) -> np.ndarray:
    """The pad board as a uint8 grayscale image (0 black, 255 white), square, ``board_size_m *
    px_per_m`` pixels on a side, anti-aliased; pad +x points along +column, +y towards row 0."""
    if isinstance(spec, AprilTagPadSpec):
        return _draw_tag_pad(spec, px_per_m)
    import cv2

    n = max(8, int(round(spec.board_size_m * px_per_m)))
    img = np.full((n, n), 255, np.uint8)
    shift = 4                                   # sub-pixel precision of the drawing calls
    sc = 1 << shift
    c = int(round((n - 1) / 2.0 * sc))
    colors = {"black": 0, "white": 255}
    first = colors[spec.outer_color]
    other = 255 - first
    for i, d in enumerate(spec.ring_diameters_m):
        r = int(round(d / 2.0 * px_per_m * sc))
        cv2.circle(img, (c, c), r, first if i % 2 == 0 else other, -1, cv2.LINE_AA, shift)
        if i == 0 and spec.notch:
            # the wedge spans the outer ring only: draw it now, the next ring covers its inner part
            cv2.ellipse(img, (c, c), (r, r), 0.0, -12.0, 12.0, other, -1, cv2.LINE_AA, shift)
    return img


def tag_grid_m(tag: TagSpec, dictionary: str, margin: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cell x edges, cell y edges (top first), cells True = white) of ``tag`` in pad metres; with
    ``margin`` a one-cell white frame around the black border (a nested tag's quiet zone)."""
    cells = tag_cells(dictionary, tag.id)
    k = TAG_GRID
    if margin:
        cells = np.pad(cells, 1, constant_values=True)
        k += 2
    c = tag.cell_m
    xs = tag.centre_m[0] + (np.arange(k + 1) - k / 2.0) * c
    ys = tag.centre_m[1] + (k / 2.0 - np.arange(k + 1)) * c
    return xs, ys, cells


def _draw_tag_pad(spec: AprilTagPadSpec, px_per_m: float) -> np.ndarray:
    n = max(8, int(round(spec.board_size_m * px_per_m)))
    ppm = n / spec.board_size_m                 # the exact scale of the rounded image
    img = np.full((n, n), 255.0, np.float64)
    for j, tag in enumerate(spec.tags):         # biggest first: a nested tag paints over its cell
        xs, ys, cells = tag_grid_m(tag, spec.dictionary, margin=j > 0)
        cx = _coverage(xs * ppm + n / 2.0, n)   # (n, k): how much of pixel column p each cell column covers
        cy = _coverage(n / 2.0 - ys * ppm, n)
        rows, cols = np.nonzero(cy.sum(axis=1))[0], np.nonzero(cx.sum(axis=1))[0]
        if rows.size == 0 or cols.size == 0:
            continue
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        wy, wx = cy[r0:r1], cx[c0:c1]
        inside = np.outer(wy.sum(axis=1), wx.sum(axis=1))
        # exact area anti-aliasing of the axis-aligned cell grid: separable coverage
        img[r0:r1, c0:c1] = img[r0:r1, c0:c1] * (1.0 - inside) + wy @ (cells * 255.0) @ wx.T
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _coverage(edges_px: np.ndarray, n: int) -> np.ndarray:
    """(n, len(edges) - 1): the overlap of pixel p ([p, p + 1]) with the interval between edges i, i + 1
    (given in either order)."""
    lo = np.minimum(edges_px[:-1], edges_px[1:])
    hi = np.maximum(edges_px[:-1], edges_px[1:])
    p = np.arange(n, dtype=np.float64)[:, None]
    return np.clip(np.minimum(p + 1.0, hi[None, :]) - np.maximum(p, lo[None, :]), 0.0, 1.0)


def save_marker(spec: PadSpec, out: str | Path, dpi: float = 150.0) -> Path:
    """Write the pad to scale for printing: PNG (with its DPI recorded) or PDF (vector art, the page is
    the board)."""
    p = Path(out)
    if p.suffix.lower() == ".png":
        img = draw_marker(spec, dpi / 0.0254)
        import cv2
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise OSError(f"could not encode {p}")
        data = _png_with_dpi(buf.tobytes(), dpi)
        p.write_bytes(data)
        return p
    if p.suffix.lower() == ".pdf":
        # vector drawing: exact to scale at any printer resolution
        import matplotlib
        matplotlib.use("Agg")
        from matplotlib.figure import Figure
        size_in = spec.board_size_m / 0.0254
        fig = Figure(figsize=(size_in, size_in))
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        half = spec.board_size_m / 2.0
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        ax.set_axis_off()
        if isinstance(spec, AprilTagPadSpec):
            _pdf_tags(ax, spec)
        else:
            _pdf_rings(ax, spec)
        fig.savefig(p, format="pdf")
        return p
    raise ValueError(f"unsupported marker output {p.suffix!r}: use .png or .pdf")


def _pdf_rings(ax: Any, spec: MarkerSpec) -> None:
    from matplotlib.patches import Circle, Wedge
    first = spec.outer_color
    other = "white" if first == "black" else "black"
    for i, d in enumerate(spec.ring_diameters_m):
        ax.add_patch(Circle((0.0, 0.0), d / 2.0, color=first if i % 2 == 0 else other, lw=0))
        if i == 0 and spec.notch:
            ax.add_patch(Wedge((0.0, 0.0), d / 2.0, -12.0, 12.0, color=other, lw=0))


def _pdf_tags(ax: Any, spec: AprilTagPadSpec) -> None:
    from matplotlib.patches import Rectangle
    for j, tag in enumerate(spec.tags):
        xs, ys, cells = tag_grid_m(tag, spec.dictionary, margin=j > 0)
        k = cells.shape[0]
        # the tag's square in its background colour, then each black cell (abutting cells: no seams to
        # speak of at print resolution, and a nested tag's white margin paints over its parent's cell)
        ax.add_patch(Rectangle((xs[0], ys[-1]), xs[-1] - xs[0], ys[0] - ys[-1], color="white", lw=0))
        for r in range(k):
            for c in range(k):
                if not cells[r, c]:
                    ax.add_patch(Rectangle((xs[c], ys[r + 1]), xs[c + 1] - xs[c], ys[r] - ys[r + 1],
                                           color="black", lw=0))


def _png_with_dpi(png: bytes, dpi: float) -> bytes:
    """Insert a pHYs chunk so viewers and printers know the physical size."""
    import struct
    import zlib
    ppm = int(round(dpi / 0.0254))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    # after the 8-byte signature and the 25-byte IHDR chunk
    return png[:33] + chunk + png[33:]
