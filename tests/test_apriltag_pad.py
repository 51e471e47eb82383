"""The AprilTag landing pad (issue 17, item 1): its design file, printing, detection, selection, landings.

Detection is measured on two seeded view sets: views of the PRINTED pad (the PNG `companion marker` writes,
decoded from its bytes) that ``tools/print_views.py`` lays on procedural scenes with its own camera,
clutter (boards, checkerboards, other 36h11 ids, ArUco markers), light, blur, noise and JPEG, none of it
the SITL renderer; and the SITL renderer's views (``tools/training_views.py``). A view counts for recall
when at least one tag of the pad is wholly in the image, unoccluded, and at least 24 px on its shortest
projected side (3 px a cell: below that 36h11's cells blur into each other). A near detection is correct
when its centre is within max(3 px, 25 % of the reference circle's semi-axis) of the true pad centre's
image; precision counts every near detection over pad and decoy views.
"""

from __future__ import annotations

import functools
import io
import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.appconfig import load_app_config
from companion.cli import main
from companion.common.configio import ConfigError
from companion.common.marker import (
    AprilTagPadSpec,
    MarkerSpec,
    draw_marker,
    load_marker,
    marker_from_dict,
    save_marker,
    tag_cells,
)
from companion.vision.detect_cli import detect_files
from companion.vision.detection import TrackPrior
from companion.vision.detector import MarkerDetector
from companion.vision.pipeline import VisionConfig, VisionPipeline
from companion.vision.tag_detector import TagPadDetector, pad_pose
from sitl.scenario import load_scenario, scenario_from_dict, with_marker
from tools import print_views, training_views

ROOT = Path(__file__).resolve().parents[1]
PAD_FILE = ROOT / "config" / "marker_apriltag.toml"
MIN_SIDE_PX = 24.0


@functools.lru_cache(maxsize=1)
def _pad() -> AprilTagPadSpec:
    spec = load_marker(PAD_FILE)
    assert isinstance(spec, AprilTagPadSpec)
    return spec


@functools.lru_cache(maxsize=1)
def _printed() -> print_views.PrintedPad:
    """The pad as `companion marker --out pad.png --dpi 50` prints it, decoded from the file's bytes."""
    buf = Path(os.environ.get("TMPDIR", "/tmp")) / f"pad-test-{os.getpid()}.png"
    save_marker(_pad(), buf, dpi=50.0)
    data = buf.read_bytes()
    buf.unlink()
    return print_views.PrintedPad.from_png(data, _pad())


def _correct(d, centre, semi) -> bool:  # noqa: ANN001
    return (d.stage == "near" and centre is not None
            and math.hypot(d.center_px[0] - centre[0], d.center_px[1] - centre[1]) <= max(3.0, 0.25 * semi))


# ------------------------------------------------------------------------------------------- the design
def test_shipped_pad_is_nested_in_a_black_cell_on_the_rings_board() -> None:
    pad, rings = _pad(), load_marker()
    assert isinstance(rings, MarkerSpec)
    assert pad.kind == "apriltag" and pad.board_size_m == rings.board_size_m
    big, small = pad.tags
    assert big.size_m > 5 * small.size_m and pad.outer_diameter_m == big.size_m
    # the small tag with its one-cell margin is exactly the big tag's cell, centred on the pad centre
    assert small.size_m * 10 / 8 == pytest.approx(big.cell_m) and small.centre_m == (0.0, 0.0)
    col = math.floor((small.centre_m[0] - big.centre_m[0]) / big.cell_m + 4)
    row = math.floor(4 - (small.centre_m[1] - big.centre_m[1]) / big.cell_m)
    assert not tag_cells(pad.dictionary, big.id)[row, col]          # black


def _tag_pad(**over) -> dict:  # noqa: ANN003
    d = {"kind": "apriltag", "board_size_m": 1.4,
         "tags": [{"id": 0, "size_m": 1.12, "centre_m": [0.07, -0.07]},
                  {"id": 191, "size_m": 0.112, "centre_m": [0.0, 0.0]}]}
    d.update(over)
    return d


@pytest.mark.parametrize("data, key", [
    (_tag_pad(tags=[]), "tags"),
    (_tag_pad(tags={"id": 0}), "tags"),
    (_tag_pad(tags=[{"id": 600, "size_m": 1.0}]), "tags[0].id"),
    (_tag_pad(tags=[{"id": 0, "size_m": 1.0}, {"id": 0, "size_m": 0.1, "centre_m": [0.5, 0.5]}]),
     "tags[1].id"),
    (_tag_pad(tags=[{"id": 0, "size_m": 1.0, "sizee_m": 2}]), "tags[0].sizee_m"),
    (_tag_pad(tags=[{"id": 0}]), "tags[0].size_m"),
    (_tag_pad(tags=[{"id": 0, "size_m": 1.36}]), "tags[0]"),                           # off the board
    # the small tag in a WHITE cell of the big one (row 3, column 4: the big tag would not decode)
    (_tag_pad(tags=[{"id": 0, "size_m": 1.12, "centre_m": [0.07, -0.07]},
                    {"id": 191, "size_m": 0.112, "centre_m": [0.14, 0.0]}]), "tags[1]"),
    # straddling two cells
    (_tag_pad(tags=[{"id": 0, "size_m": 1.12, "centre_m": [0.07, -0.07]},
                    {"id": 191, "size_m": 0.112, "centre_m": [0.07, 0.0]}]), "tags[1]"),
    (_tag_pad(dictionary="16h5"), "dictionary"),
    (_tag_pad(ring_diameters_m=[1.0, 0.5]), "ring_diameters_m"),
    ({"kind": "qr"}, "kind"),
])
def test_bad_pad_designs_are_refused_naming_the_key(data: dict, key: str) -> None:
    with pytest.raises(ConfigError) as ei:
        marker_from_dict(data, "pad.toml")
    assert ei.value.key == key and ei.value.file == "pad.toml"


def test_a_malformed_pad_file_names_the_file_and_key(tmp_path: Path) -> None:
    p = tmp_path / "pad.toml"
    p.write_text('kind = "apriltag"\n[[tags]]\nid = 3\nsize_m = -1.0\n')
    with pytest.raises(ConfigError) as ei:
        load_marker(p)
    assert str(p) in str(ei.value) and "tags[0].size_m" in str(ei.value)
    assert main(["marker", "--marker", str(p), "--out", str(tmp_path / "x.png")]) == 2


def test_drawing_is_to_scale_and_both_tags_decode() -> None:
    img = draw_marker(_pad(), px_per_m=400.0)
    n = img.shape[0]
    assert img.shape == (560, 560)
    # the big tag's black square: from x = 0.07 - 0.56 m to 0.07 + 0.56 m along the row through y = -0.07
    row = img[int(round(n / 2 + 0.07 * 400))]
    dark = np.where(row < 128)[0]
    assert abs(dark.min() - (n / 2 + (0.07 - 0.56) * 400)) <= 1
    assert abs(dark.max() + 1 - (n / 2 + 0.63 * 400)) <= 1
    dets = TagPadDetector(_pad()).detect(np.pad(img, 20, constant_values=90))
    assert len(dets) == 1 and dets[0].tag_ids == (0, 191)
    assert dets[0].center_px == pytest.approx((20 + (n - 1) / 2, 20 + (n - 1) / 2), abs=0.3)


def test_companion_marker_prints_the_pad_to_scale(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png, pdf = tmp_path / "pad.png", tmp_path / "pad.pdf"
    assert main(["marker", "--marker", str(PAD_FILE), "--out", str(png), "--dpi", "30"]) == 0
    assert "tags 0 (1.12 m), 191 (0.112 m)" in capsys.readouterr().out
    b = png.read_bytes()
    i = b.index(b"pHYs")
    ppm, _, unit = struct.unpack(">IIB", b[i + 4:i + 13])
    assert unit == 1 and abs(ppm - 30 / 0.0254) < 1
    img = cv2.imread(str(png))                                   # decodes, the tags found in it
    assert img.shape[0] == round(1.40 * 30 / 0.0254)
    dets = TagPadDetector(_pad()).detect(img)
    assert [d.tag_ids for d in dets] == [(0, 191)]
    assert main(["marker", "--marker", str(PAD_FILE), "--out", str(pdf)]) == 0
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF") and (b"3968.5" in data or b"3969" in data)   # page = 1.40 m board


# --------------------------------------------------------------------------------------- detection
@functools.lru_cache(maxsize=1)
def _printed_scores() -> dict:
    det = TagPadDetector(_pad())
    tp = fp = hits = resolvable = 0
    errs = []
    for seed in range(240):
        img, tr = print_views.printed_view(seed, _printed())
        dets = [d for d in det.detect(img) if d.stage == "near"]
        ok = [d for d in dets if _correct(d, tr.centre_px, tr.ref_semi_px)]
        tp += len(ok)
        fp += len(dets) - len(ok)
        if any(t.visible and t.min_side_px >= MIN_SIDE_PX for t in tr.tags):
            resolvable += 1
            hits += bool(ok)
        if ok:
            errs.append(math.dist(ok[0].center_px, tr.centre_px))
    fp_decoy = 0
    for seed in range(240):
        view = print_views.printed_decoy_view(seed, _pad().tag_ids)
        fp_decoy += sum(d.stage == "near" for d in det.detect(view))
    return {"precision": tp / max(1, tp + fp + fp_decoy), "recall": hits / max(1, resolvable),
            "resolvable": resolvable, "fp": fp, "fp_decoy": fp_decoy, "median_err_px": float(np.median(errs))}


def test_printed_pad_on_views_we_did_not_render() -> None:
    r = _printed_scores()
    # measured: precision 1.000 (no false detection on the 240 pad and 240 decoy views), recall 0.985 of
    # 135 resolvable views, median centre error 0.40 px
    assert r["resolvable"] >= 100, r
    assert r["precision"] >= 0.99, r
    assert r["recall"] >= 0.95, r
    assert r["fp_decoy"] == 0, r                  # no pad, other 36h11 ids and ArUco markers: nothing
    assert r["median_err_px"] < 1.0, r


@functools.lru_cache(maxsize=1)
def _rendered_scores() -> dict:
    det = TagPadDetector(_pad())
    tp = fp = hits = resolvable = 0
    for i in range(200):
        img, tr = training_views.random_view(i, range_m=3.0 + 37.0 * (i % 38) / 37.0, marker=_pad())
        semi = 0.5 * tr.intrinsics.fx_px * _pad().outer_diameter_m / tr.range_m
        dets = [d for d in det.detect(img) if d.stage == "near"]
        ok = [d for d in dets if _correct(d, tr.marker_centre_px, semi)]
        tp += len(ok)
        fp += len(dets) - len(ok)
        if any(t.visible and t.min_side_px >= MIN_SIDE_PX for t in training_views.tag_views(tr, _pad())):
            resolvable += 1
            hits += bool(ok)
    fp_decoy = sum(d.stage == "near" for i in range(150)
                   for d in det.detect(training_views.random_decoy_view(50_000 + i)[0]))
    return {"precision": tp / max(1, tp + fp + fp_decoy), "recall": hits / max(1, resolvable),
            "resolvable": resolvable, "fp": fp, "fp_decoy": fp_decoy}


def test_rendered_views_precision_and_recall() -> None:
    r = _rendered_scores()
    # measured: precision 1.000 (no false detection on 200 pad and 150 decoy views), recall 0.987 of 75
    assert r["resolvable"] >= 60, r
    assert r["precision"] >= 0.99 and r["fp_decoy"] == 0, r
    assert r["recall"] >= 0.95, r


def test_prior_roi_finds_a_far_pad_and_refuses_a_wrong_size() -> None:
    det = TagPadDetector(_pad())
    found = 0
    for seed in range(12):
        img, tr = training_views.random_view(seed, range_m=22.0, off_nadir_deg=20.0, marker=_pad(),
                                             occlusion_prob=0.0, blur=False)
        u, v = tr.marker_centre_px
        semi = 0.5 * tr.intrinsics.fx_px * _pad().outer_diameter_m / tr.range_m
        near = [d for d in det.detect(img, TrackPrior((u + 3, v - 2), (semi, semi), 24.0, roi_only=True))
                if d.stage == "near"]
        found += any(_correct(d, (u, v), semi) for d in near)
        # a prior 3x too big: the pad found is not the one predicted
        wrong = det.detect(img, TrackPrior((u, v), (3 * semi, 3 * semi), 24.0, roi_only=True))
        assert not any(d.stage == "near" for d in wrong)
    assert found == 12, found


def test_pose_from_the_tag_corners() -> None:
    det = TagPadDetector(_pad())
    checked = 0
    for seed in range(10):
        img, tr = training_views.random_view(seed, range_m=6.0, off_nadir_deg=30.0, marker=_pad(),
                                             occlusion_prob=0.0, blur=False)
        near = [d for d in det.detect(img) if d.stage == "near"]
        if not near:
            continue
        from companion.vision.geometry import CameraIntrinsics
        i = tr.intrinsics
        rot, t = pad_pose(near[0], CameraIntrinsics(i.width_px, i.height_px, i.fx_px, i.fy_px, i.cx_px,
                                                    i.cy_px))
        assert float(np.linalg.norm(t)) == pytest.approx(tr.range_m, rel=0.03)
        # the pad's normal against the line of sight to its centre: the view's angle from the vertical
        los = math.degrees(math.acos(abs(float(rot[:, 2] @ t)) / float(np.linalg.norm(t))))
        assert los == pytest.approx(tr.off_nadir_deg, abs=3.0)
        checked += 1
    assert checked >= 8


@pytest.mark.parametrize("bad", [np.zeros((0, 0)), np.zeros(100), np.full((8, 8), 3, np.uint8), "x", None,
                                 np.full((480, 640), np.nan), np.zeros((480, 640, 5), np.uint8)])
def test_garbage_input_never_raises(bad) -> None:  # noqa: ANN001
    assert TagPadDetector(_pad()).detect(bad) == []


# -------------------------------------------------------------------------------------- selection
def test_pipeline_selects_the_detector_from_the_marker() -> None:
    tags = VisionPipeline(VisionConfig(marker=_pad()))
    assert isinstance(tags.detector, TagPadDetector) and isinstance(tags.near_detector, TagPadDetector)
    assert not tags.near_detector.config.far.far and tags.detector.config.far.far
    assert tags.config.geometry.marker_outer_diameter_m == 1.12
    rings = VisionPipeline()
    assert isinstance(rings.detector, MarkerDetector) and rings.config.geometry.marker_outer_diameter_m == 1.2


def test_companion_config_names_the_pad(tmp_path: Path) -> None:
    (tmp_path / "pad.toml").write_text(PAD_FILE.read_text())
    c = tmp_path / "c.toml"
    c.write_text('[vision]\nmarker_file = "pad.toml"\n')         # relative to the config file
    cfg = load_app_config(c)
    assert cfg.vision.marker == _pad() and cfg.vision.marker_file == tmp_path / "pad.toml"
    assert load_app_config(ROOT / "config" / "companion.toml").vision.marker == load_marker()
    c.write_text('[vision]\nmarker_file = "nope.toml"\n')
    with pytest.raises(ConfigError) as ei:
        load_app_config(c)
    assert ei.value.key == "vision.marker_file" and ei.value.file == str(c)
    (tmp_path / "pad.toml").write_text('kind = "apriltag"\nboard_size_m = 1.4\n')
    c.write_text('[vision]\nmarker_file = "pad.toml"\n')
    with pytest.raises(ConfigError) as ei:
        load_app_config(c)
    assert ei.value.key == "tags" and ei.value.file.endswith("pad.toml")


def test_scenario_names_the_pad_on_the_roof(tmp_path: Path) -> None:
    (tmp_path / "pad.toml").write_text(PAD_FILE.read_text())
    sc = scenario_from_dict({"name": "x", "mission": {"marker_file": "pad.toml"}}, str(tmp_path / "s.toml"))
    assert sc.mission.marker() == _pad()
    assert load_scenario("sim_a_straight").mission.marker() == load_marker()
    with pytest.raises(ConfigError) as ei:
        scenario_from_dict({"name": "x", "mission": {"marker_file": "none.toml"}}, str(tmp_path / "s.toml"))
    assert ei.value.key == "mission.marker_file"
    assert with_marker(load_scenario("sim_a_straight"), PAD_FILE).mission.marker() == _pad()


def test_detect_files_with_the_pad_gives_tags_and_pose(tmp_path: Path) -> None:
    img, tr = training_views.random_view(3, range_m=8.0, off_nadir_deg=25.0, marker=_pad(),
                                         occlusion_prob=0.0, blur=False)
    cv2.imwrite(str(tmp_path / "v.png"), img)
    out = io.StringIO()
    assert detect_files([str(tmp_path / "v.png")], json=True, out=out, marker=_pad()) == 0
    res = json.loads(out.getvalue())
    d = next(x for x in res[0]["detections"] if x["stage"] == "near")
    assert 0 in d["tag_ids"] and d["verified"]
    assert d["pose"]["range_m"] == pytest.approx(tr.range_m, rel=0.03)


# ------------------------------------------------------------------------------- documented commands
def _shell(tmp_path: Path, cmd: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    """A documented command through bash in a scratch directory with the repository's config/ linked in."""
    (tmp_path / "config").symlink_to(ROOT / "config")
    bindir = tmp_path / ".bin"
    bindir.mkdir()
    for name in ("sitl", "companion"):
        (bindir / name).write_text(f'#!/bin/sh\nexec "{sys.executable}" -m {name} "$@"\n')
        (bindir / name).chmod(0o755)
    (bindir / "python").symlink_to(sys.executable)
    # the venv's own bin first (its python finds the venv), the fallback scripts after it
    env = dict(os.environ, PATH=os.pathsep.join([str(Path(sys.executable).parent), str(bindir),
                                                 os.environ["PATH"]]),
               PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    return subprocess.run(["bash", "-c", cmd], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("cmd, file, magic", [
    ("companion marker --marker config/marker_apriltag.toml --out pad.pdf", "pad.pdf", b"%PDF"),
    ("companion marker --marker config/marker_apriltag.toml --out pad.png --dpi 150", "pad.png", b"\x89PNG"),
])
def test_documented_pad_printing(tmp_path: Path, cmd: str, file: str, magic: bytes) -> None:
    out = _shell(tmp_path, cmd, 120)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / file).read_bytes().startswith(magic)


def test_documented_pad_detection(tmp_path: Path) -> None:
    img, _ = training_views.random_view(1, range_m=10.0, off_nadir_deg=20.0, marker=_pad(),
                                        occlusion_prob=0.0)
    cv2.imwrite(str(tmp_path / "frame1.png"), img)
    out = _shell(tmp_path, "companion detect --marker config/marker_apriltag.toml frame1.png --json", 120)
    assert out.returncode == 0, out.stderr
    found = json.loads(out.stdout)
    assert any(d["stage"] == "near" and d["tag_ids"] for d in found[0]["detections"]), found


# ------------------------------------------------------------------------------------------ landings
def _within_limits(rep: dict, lim) -> None:  # noqa: ANN001
    td = rep["touchdown"]
    assert rep["outcome"] == "landed" and rep["success"], rep["outcome"]
    assert td["horizontal_error_m"] <= lim.horizontal_error_m, td
    assert td["horizontal_relative_speed_m_s"] <= lim.horizontal_speed_m_s, td
    assert max(abs(td["roll_deg"]), abs(td["pitch_deg"])) <= lim.attitude_deg, td
    assert abs(td["vertical_speed_m_s"]) <= lim.vertical_speed_m_s, td


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sim_a_straight", "sim_b_figure_eight"])
def test_vision_landing_on_the_apriltag_pad(tmp_path: Path, name: str) -> None:
    """`sitl fly NAME --vision --marker config/marker_apriltag.toml --seed 1`, as documented."""
    out = _shell(tmp_path, f"sitl fly {name} --vision --marker config/marker_apriltag.toml --seed 1 "
                           "--report report.json", 600)
    rep = json.loads((tmp_path / "report.json").read_text())
    assert out.returncode == 0, (rep.get("outcome"), rep.get("touchdown"))
    _within_limits(rep, load_scenario(name).limits)
    v = rep["vision"]
    assert ("landing", "marker_verified") in [(m["mode"], m["reason"]) for m in rep["modes"]]
    assert v["detections_near"] > 60 and v["estimate_error_rms_m"] < 0.10, v


@pytest.mark.slow
def test_documented_pad_bench(tmp_path: Path) -> None:
    """`python -m bench.pad_bench --plot pad_bench.png --json pad_bench.json`, with --quick (every third
    frame, 40 still views: the full run takes minutes): both pads' figures and the plot."""
    cmd = "python -m bench.pad_bench --quick --plot pad_bench.png --json pad_bench.json"
    out = _shell(tmp_path, cmd, 900)
    assert out.returncode == 0, out.stderr
    res = json.loads((tmp_path / "pad_bench.json").read_text())
    assert set(res["figures"]) == {"rings", "apriltag"} and res["machine"] and res["loadavg_after"]
    for fig in res["figures"].values():
        a = fig["approach"]
        assert a["flight"]["cpu_ms_median"] > 0.0 and a["flight"]["frames_below_10m"] > 0
        assert 0.0 <= a["flight"]["detected_below_10m"] <= 1.0
        assert set(fig["still"]) == {"renderer", "printed"}
    assert res["figures"]["apriltag"]["approach"]["flight"]["first_detection_m"] > 10.0
    assert (tmp_path / "pad_bench.png").read_bytes().startswith(b"\x89PNG")
