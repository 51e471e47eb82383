"""The landing marker: its design (config/marker.toml), drawn to scale.

One definition serves the printer (``companion marker --out``), the SITL's camera renderer (the roof
texture) and the detector (the expected ring ratios). Pure: returns arrays; files only in
``save_marker``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.common.configio import ConfigError, Field, load_toml, validate
from companion.common.paths import shipped_config_dir

SCHEMA: dict[str, Any] = {
    "name": Field("str", "concentric_rings_v1"),
    "ring_diameters_m": Field("floats", (1.20, 0.96, 0.66, 0.42, 0.16), lo=0.01, hi=10.0, unit="m",
                              doc="ring diameters, outermost first, strictly decreasing"),
    "outer_color": Field("str", "black", choices=("black", "white")),
    "board_size_m": Field("float", 1.40, lo=0.02, hi=12.0, unit="m", doc="square backing board"),
    "notch": Field("bool", True, doc="orientation wedge at +x"),
}


@dataclass(frozen=True, slots=True)
class MarkerSpec:
    name: str
    ring_diameters_m: tuple[float, ...]
    outer_color: str
    board_size_m: float
    notch: bool

    @property
    def outer_diameter_m(self) -> float:
        return self.ring_diameters_m[0]

    @property
    def ring_ratios(self) -> tuple[float, ...]:
        """Each ring's diameter over the outer diameter (what survives projection as axis ratios)."""
        d0 = self.ring_diameters_m[0]
        return tuple(d / d0 for d in self.ring_diameters_m)


def marker_from_dict(data: dict[str, Any], file: str = "<memory>") -> MarkerSpec:
    v = validate(data, SCHEMA, file)
    d = v["ring_diameters_m"]
    if len(d) < 2 or any(b >= a for a, b in zip(d, d[1:])):
        raise ConfigError(file, "ring_diameters_m", "at least 2 strictly decreasing diameters", list(d))
    if v["board_size_m"] < d[0]:
        raise ConfigError(file, "board_size_m", f">= the outer ring diameter {d[0]} m", v["board_size_m"])
    return MarkerSpec(v["name"], tuple(d), v["outer_color"], v["board_size_m"], v["notch"])


def default_marker_path() -> Path:
    return shipped_config_dir() / "marker.toml"


def load_marker(path: str | Path | None = None) -> MarkerSpec:
    p = Path(path) if path is not None else default_marker_path()
    return marker_from_dict(load_toml(p), str(p))


def draw_marker(spec: MarkerSpec, px_per_m: float) -> np.ndarray:
    """The marker board as a uint8 grayscale image (0 black, 255 white), square, ``board_size_m *
    px_per_m`` pixels on a side, anti-aliased; marker +x points along +column, +y towards row 0."""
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


def save_marker(spec: MarkerSpec, out: str | Path, dpi: float = 150.0) -> Path:
    """Write the marker to scale for printing: PNG (with its DPI recorded) or PDF (page = board size)."""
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
        from matplotlib.patches import Circle, Wedge
        size_in = spec.board_size_m / 0.0254
        fig = Figure(figsize=(size_in, size_in))
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        half = spec.board_size_m / 2.0
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        ax.set_axis_off()
        first = spec.outer_color
        other = "white" if first == "black" else "black"
        for i, d in enumerate(spec.ring_diameters_m):
            ax.add_patch(Circle((0.0, 0.0), d / 2.0, color=first if i % 2 == 0 else other, lw=0))
            if i == 0 and spec.notch:
                ax.add_patch(Wedge((0.0, 0.0), d / 2.0, -12.0, 12.0, color=other, lw=0))
        fig.savefig(p, format="pdf")
        return p
    raise ValueError(f"unsupported marker output {p.suffix!r}: use .png or .pdf")


def _png_with_dpi(png: bytes, dpi: float) -> bytes:
    """Insert a pHYs chunk so viewers and printers know the physical size."""
    import struct
    import zlib
    ppm = int(round(dpi / 0.0254))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    # after the 8-byte signature and the 25-byte IHDR chunk
    return png[:33] + chunk + png[33:]
