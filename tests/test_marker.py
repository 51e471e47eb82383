"""The landing marker: design validation, drawing to scale, `companion marker --out`."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main
from companion.common.configio import ConfigError
from companion.common.marker import draw_marker, load_marker, marker_from_dict


def test_default_marker_and_ratios() -> None:
    s = load_marker()
    assert s.outer_diameter_m == pytest.approx(1.2)
    assert s.ring_ratios[0] == 1.0 and all(a > b for a, b in zip(s.ring_ratios, s.ring_ratios[1:]))


def test_drawing_is_to_scale() -> None:
    s = load_marker()
    img = draw_marker(s, px_per_m=200.0)
    assert img.shape == (280, 280) and img.dtype == np.uint8
    row = img[140]                           # through the centre, along +x
    dark = np.where(row < 128)[0]
    # the outer black ring spans the outer diameter (the notch is on +x: use the -x side)
    assert abs((140 - dark.min()) - 0.60 * 200) <= 2
    assert img[140, 140] > 128 if len(s.ring_diameters_m) % 2 == 0 else img[140, 140] < 128


@pytest.mark.parametrize("data, key", [
    ({"ring_diameters_m": [1.0, 1.2]}, "ring_diameters_m"),
    ({"ring_diameters_m": [1.0]}, "ring_diameters_m"),
    ({"board_size_m": 0.5}, "board_size_m"),
    ({"outer_color": "red"}, "outer_color"),
    ({"colour": "black"}, "colour"),
])
def test_bad_marker_designs_are_rejected(data: dict, key: str) -> None:
    with pytest.raises(ConfigError) as ei:
        marker_from_dict(data, "m.toml")
    assert ei.value.key == key


def test_cli_writes_pdf_and_png_to_scale(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pdf = tmp_path / "marker.pdf"
    assert main(["marker", "--out", str(pdf)]) == 0
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF")
    # page size in points = board size (1.40 m = 3968.5 pt)
    assert b"3968.5" in data or b"3968.50" in data or b"3969" in data
    png = tmp_path / "marker.png"
    assert main(["marker", "--out", str(png), "--dpi", "50"]) == 0
    b = png.read_bytes()
    assert b[:8] == b"\x89PNG\r\n\x1a\n"
    i = b.index(b"pHYs")
    ppm_x, _, unit = struct.unpack(">IIB", b[i + 4:i + 13])
    assert unit == 1 and abs(ppm_x - 50 / 0.0254) < 1
    w = struct.unpack(">I", b[16:20])[0]
    assert abs(w - round(1.40 * 50 / 0.0254)) <= 1
    assert "print at 100 % scale" in capsys.readouterr().out


def test_cli_rejects_unknown_format(tmp_path: Path) -> None:
    assert main(["marker", "--out", str(tmp_path / "m.gif")]) == 1
