"""Two-stage detector with CNN verification (companion/vision/detector.py and its stages).

The test set is generated here from the ONE SITL camera renderer (``sitl.camera.renderer``), seeded,
with seeds disjoint from the verifier's training seeds (tools/train_verifier.py uses >= 100000):
marker views at 5-30 m (random view angle, motion blur, lighting, clutter and decoys, partial
occlusion) and decoy-only views (discs, rings with wrong ratios, wheels, manholes, sometimes the
marker-less vehicle).

A near detection is correct when its centre is within max(3 px, 25 % of the outer axis) of the true
outer ellipse centre and its size within 30 %. Precision counts every verified near detection over all
views; recall counts the visible-marker views with a correct verified detection.
"""

from __future__ import annotations

import functools
import io
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.vision.detect_cli import detect_files
from companion.vision.detection import Detection, DetectorConfig, TrackPrior
from companion.vision.detector import MarkerDetector, detect
from companion.vision.verifier import DEFAULT_MODEL, default_verifier, rectify
from tools import training_views as renderer

N_MARKER = 150
N_DECOY = 150


def _gt(truth):
    """(centre, outer semi-major axis) of the marker whenever it is in the scene and projects (also when
    less than half visible: finding it then is no false positive), else None."""
    if truth.outer_ellipse is None:
        return None
    e = truth.outer_ellipse
    return (e.centre_px, max(e.semi_major_px, e.semi_minor_px))


def _correct(d: Detection, gt) -> bool:
    if gt is None or d.stage != "near":
        return False
    (gx, gy), ga = gt
    tol = max(3.0, 0.25 * ga)
    return math.hypot(d.center_px[0] - gx, d.center_px[1] - gy) <= tol and 0.7 <= d.axes_px[0] / ga <= 1.3


@functools.lru_cache(maxsize=1)
def _views():
    marker = []
    for i in range(N_MARKER):
        rm = 5.0 + 25.0 * (i % 26) / 25.0
        img, truth = renderer.random_view(i, range_m=rm)
        marker.append((img, _gt(truth), rm, bool(truth.marker_visible), float(truth.visible_fraction)))
    decoy = [renderer.random_decoy_view(50_000 + i)[0] for i in range(N_DECOY)]
    return marker, decoy


@functools.lru_cache(maxsize=2)
def _evaluate(verify: bool):
    det = MarkerDetector(DetectorConfig(verify=verify))
    marker, decoy = _views()
    tp = fp = hits = visible = hits70 = visible70 = 0
    errs = []
    fp_decoy = 0
    for img, gt, _, vis, frac in marker:
        dets = [d for d in det.detect(img) if d.stage == "near" and (d.verified or not verify)]
        if vis and gt is not None:
            visible += 1
            ok = [d for d in dets if _correct(d, gt)]
            visible70 += frac >= 0.7
            if ok:
                hits += 1
                hits70 += frac >= 0.7
                errs.append(math.hypot(ok[0].center_px[0] - gt[0][0], ok[0].center_px[1] - gt[0][1]))
        for d in dets:
            if _correct(d, gt):
                tp += 1
            else:
                fp += 1
    for img in decoy:
        dets = [d for d in det.detect(img) if d.stage == "near" and (d.verified or not verify)]
        fp += len(dets)
        fp_decoy += len(dets)
    return {"precision": tp / max(1, tp + fp), "recall": hits / max(1, visible), "visible": visible,
            "recall_70pct_visible": hits70 / max(1, visible70), "visible_70pct": visible70,
            "fp_decoy": fp_decoy, "median_err_px": float(np.median(errs)) if errs else float("nan"),
            "p90_err_px": float(np.percentile(errs, 90)) if errs else float("nan")}


def test_precision_recall_with_verifier() -> None:
    r = _evaluate(True)
    print("verifier on:", r)
    assert r["visible"] >= 100
    assert r["precision"] >= 0.99, r
    # the target over all visible views (measured 0.953 = 123/129, 0.973 of the >= 70 % visible):
    # the second look around unmatched concentric structures finds 3 of the 9 the first pass missed
    assert r["recall"] >= 0.95, r
    assert r["recall_70pct_visible"] >= 0.95, r


def test_second_look_is_what_finds_the_hard_views() -> None:
    """The misses of the first pass (blur, dim light, a ring joined to an occluder) are found by the second
    look; without it recall falls back below the target (0.930)."""
    marker, _ = _views()
    det = MarkerDetector(DetectorConfig())
    first = MarkerDetector(DetectorConfig(retry_settings=()), det.verifier)
    rescued = lost = 0
    for img, gt, _, vis, _ in marker:
        if not (vis and gt is not None):
            continue
        a = any(_correct(d, gt) and d.verified for d in det.detect(img))
        b = any(_correct(d, gt) and d.verified for d in first.detect(img))
        rescued += a and not b
        lost += b and not a
    assert lost == 0 and rescued >= 3, (rescued, lost)


def test_activity_gate_loses_no_marker_the_whole_frame_search_finds() -> None:
    """The full-frame search traces and fits contours only where the frame has strong edges
    (``activity_mask``, about 1/6 of a frame): every marker the ungated search verifies, the gated one
    verifies too, and the gate does leave most of the frame out."""
    from companion.vision.detector import to_gray
    from companion.vision.near_stage import activity_mask

    marker, _ = _views()
    gated = MarkerDetector(DetectorConfig())
    whole = MarkerDetector(DetectorConfig(gate=False, retry_gate=False), gated.verifier)
    lost = found = 0
    fracs = []
    for img, gt, _, vis, _ in marker[:60]:
        fracs.append(float(np.mean(activity_mask(to_gray(img), gated.config)[0] > 0)))
        if not (vis and gt is not None):
            continue
        a = any(_correct(d, gt) and d.verified for d in whole.detect(img))
        b = any(_correct(d, gt) and d.verified for d in gated.detect(img))
        found += b
        lost += a and not b
    assert lost == 0 and found >= 40, (lost, found)
    assert float(np.median(fracs)) < 0.3, np.median(fracs)


def test_verifier_is_what_rejects_the_decoys() -> None:
    on, off = _evaluate(True), _evaluate(False)
    print("verifier on:", on, "off:", off)
    assert off["fp_decoy"] >= 20, off                  # the geometric stage alone is fooled by decoys
    assert on["fp_decoy"] <= max(1, off["fp_decoy"] // 20), (on, off)
    assert off["precision"] < on["precision"] - 0.1, (on, off)


def test_centre_error_small() -> None:
    r = _evaluate(True)
    assert r["median_err_px"] <= 1.5, r
    assert r["p90_err_px"] <= 4.0, r


def test_prior_roi_fast_path_finds_the_marker() -> None:
    marker, _ = _views()
    det = MarkerDetector()
    found = n = 0
    for img, gt, _, vis, _ in marker[:40]:
        if gt is None or not vis:
            continue
        n += 1
        (gx, gy), ga = gt
        prior = TrackPrior((gx + 4.0, gy - 3.0), (ga, ga), search_radius_px=20.0)
        found += any(_correct(d, gt) and d.verified for d in det.detect(img, prior))
    assert found >= 0.95 * n, (found, n)


def test_prior_roi_scales_big_markers_down() -> None:
    """A big marker (> 50 px semi-axis) with a size prior is searched at reduced resolution (the fast path
    for close range) and still found, centred and sized right in full-resolution pixels (speed:
    bench/vision_bench.py)."""
    marker, _ = _views()
    det = MarkerDetector()
    big = [(img, gt) for img, gt, _, vis, frac in marker
           if vis and gt is not None and gt[1] > 50 and frac > 0.9]
    assert big
    for img, gt in big[:5]:
        (gx, gy), ga = gt
        dets = det.detect(img, TrackPrior((gx + 5.0, gy + 4.0), (ga, ga), 30.0, roi_only=True))
        assert any(_correct(d, gt) and d.verified for d in dets), (gt, dets[:2])


def _far_oblique_views():
    """Marker views like Simulation A's approach at 26-28 m: 70-74 deg off nadir, so the outer ring's
    semi-minor axis is 3.3-4.5 px and its rings are thinner than a pixel across it; each with a prior as
    the platform estimate gives it (centre 2.5 px off, the size from the range, the estimate's search
    radius)."""
    out = []
    for i in range(24):
        rm = 26.0 + (i % 3)
        img, truth = renderer.random_view(4200 + i, range_m=rm, off_nadir_deg=70.0 + (i % 5),
                                          occlusion_prob=0.0, centre_jitter=0.3)
        e = truth.outer_ellipse
        if e is None or not truth.marker_visible:
            continue
        a_est = 0.5 * truth.intrinsics.fx_px * 1.2 / rm
        prior = TrackPrior((e.centre_px[0] + 2.0, e.centre_px[1] - 1.5), (a_est, a_est), 30.0, roi_only=True)
        out.append((img, e, prior))
    return out


def test_board_stage_finds_far_oblique_markers() -> None:
    """Beyond ~25 m in an oblique view the rings merge across the minor axis and the ring search finds
    none of these; the board stage (the white board's moments give the rings' ellipse, its grey profile
    shows the rings, the CNN verifies) finds most, centred within a pixel and sized within 6 %."""
    views = _far_oblique_views()
    on = MarkerDetector(DetectorConfig())
    off = MarkerDetector(DetectorConfig(board=False), on.verifier)

    def ok(det: MarkerDetector, img: np.ndarray, e, prior: TrackPrior) -> bool:  # noqa: ANN001
        return any(d.verified and d.stage == "near"
                   and math.hypot(d.center_px[0] - e.centre_px[0], d.center_px[1] - e.centre_px[1]) <= 1.0
                   and abs(d.axes_px[0] / e.semi_major_px - 1.0) <= 0.06 for d in det.detect(img, prior))
    n = len(views)
    found_on = sum(ok(on, *v) for v in views)
    found_off = sum(ok(off, *v) for v in views)
    assert n >= 20
    assert found_on >= 0.75 * n, (found_on, found_off, n)     # measured 20 of 24
    assert found_off <= 0.1 * n, (found_on, found_off, n)     # measured 0


def test_board_ellipse_is_the_rings_ellipse() -> None:
    """The board stage's ellipse (before the CNN) against the true outer ring on views at 12-45 m, 0-78 deg
    off nadir: centre to a fraction of a pixel, size unbiased to ~1 % (``BOARD_EDGE_BIAS_PX``)."""
    from companion.vision.board_stage import board_candidates
    from companion.vision.detector import to_gray
    from companion.vision.near_stage import contrast_margin

    cfg = DetectorConfig()
    pol = MarkerDetector(cfg)._pol
    dc, ratio = [], []
    for i in range(120):
        g = np.random.default_rng(i)
        img, truth = renderer.random_view(900_000 + i, range_m=float(g.uniform(12, 45)),
                                          off_nadir_deg=float(g.uniform(0, 78)), occlusion_prob=0.0)
        e = truth.outer_ellipse
        if e is None or not truth.marker_visible:
            continue
        gray = to_gray(img)
        prior = TrackPrior((e.centre_px[0] + 2.0, e.centre_px[1] - 1.0), (e.semi_major_px,) * 2, 20.0)
        for cd in board_candidates(gray, cfg, prior, contrast_margin(gray, cfg), pol):
            d = math.hypot(cd.outer.cx - e.centre_px[0], cd.outer.cy - e.centre_px[1])
            if d < 2.0:
                dc.append(d)
                ratio.append(cd.outer.a / e.semi_major_px)
                break
    assert len(dc) >= 60, len(dc)
    assert float(np.median(dc)) <= 0.4, np.median(dc)
    assert abs(float(np.mean(ratio)) - 1.0) <= 0.015, np.mean(ratio)
    assert float(np.std(ratio)) <= 0.04, np.std(ratio)


def test_board_stage_verifies_no_decoy() -> None:
    """Priors centred on decoys (sized as the decoy and as the marker would be at that range, near and far
    off): the board stage may propose a bright region with dark inside, never one the CNN and the ring
    profile let through."""
    f = 554.256
    det = MarkerDetector(DetectorConfig())
    n = fp = 0
    for i in range(120):
        far_m = None if i % 2 else 30.0 + 20.0 * ((i * 7919) % 100) / 100.0    # every other one 30-50 m off
        img, truth = renderer.random_decoy_view(60_000 + i, vehicle_prob=0.7, range_m=far_m)
        for d in truth.decoys[:3]:
            for a_pred in (d.semi_major_px, 0.5 * f * 1.2 / truth.range_m):
                if not 4.0 <= a_pred <= 80.0:
                    continue
                prior = TrackPrior((d.centre_px[0] + 2.0, d.centre_px[1] - 1.0), (a_pred, a_pred), 30.0,
                                   roi_only=True)
                n += 1
                fp += sum(1 for x in det.detect(img, prior) if x.stage == "near" and x.verified)
    assert n >= 300, n
    assert fp == 0, (fp, n)


def test_area_shrink_keeps_the_pixel_geometry() -> None:
    """``area_shrink`` (a whole factor first, then the rest): every output pixel is the mean over its box, at
    the scale it reports (a ramp comes out as the ramp sampled at the box centres)."""
    from companion.vision.near_stage import area_shrink

    ramp = np.tile(np.arange(256, dtype=np.uint8), (200, 1))
    for size in ((40, 31), (97, 76), (128, 100), (60, 47)):
        out, sx, sy = area_shrink(ramp, size)
        assert out.shape == (size[1], size[0])
        x = np.arange(size[0])
        err = out[size[1] // 2].astype(float) - ((x + 0.5) * sx - 0.5)
        # two uint8 roundings (OpenCV's area average rounds halves up): within ~1 grey level, and no
        # drift along the row (a wrong scale or offset would grow with x)
        assert np.max(np.abs(err)) <= 1.25 and abs(float(np.mean(err))) <= 0.75, (size, err)
        assert abs(float(np.polyfit(x, err, 1)[0])) * size[0] <= 0.5, (size, err)
        assert sx * size[0] <= 256 and 256 - sx * size[0] < sx * 2 + 1


@pytest.mark.parametrize("bad", [
    np.zeros((0, 0), np.uint8), np.zeros((0, 5, 3), np.uint8), np.zeros((1, 1), np.uint8),
    np.zeros((480, 640, 3), np.uint8), np.full((480, 640), np.nan, np.float32),
    np.zeros((10, 10, 3), np.uint8), np.zeros((100,), np.uint8), np.zeros((4, 4, 4, 4), np.uint8),
    np.zeros((64, 64, 7), np.uint8), np.zeros((64, 64), np.complex64), np.zeros((64, 64), object),
    np.full((64, 64), np.inf, np.float64), np.ones((64, 64), bool), None, "image.png", 3.0,
])
def test_garbage_input_never_raises(bad) -> None:
    assert detect(bad) == [] or all(isinstance(d, Detection) for d in detect(bad))


def test_other_dtypes_are_accepted() -> None:
    marker, _ = _views()
    img, gt, _, _, _ = next(v for v in marker if v[3] and v[2] < 10)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    for variant in (gray, gray.astype(np.float32) / 255.0, gray.astype(np.uint16) * 256, gray[:, :, None],
                    cv2.cvtColor(img, cv2.COLOR_BGR2BGRA)):
        assert any(_correct(d, gt) and d.verified for d in detect(variant)), variant.dtype


def test_onnx_loads_with_cv2_dnn_and_is_small() -> None:
    assert DEFAULT_MODEL.stat().st_size < 200_000
    net = cv2.dnn.readNetFromONNX(str(DEFAULT_MODEL))
    net.setInput(np.zeros((2, 1, 32, 32), np.float32))
    assert net.forward().shape[0] == 2
    meta = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    for key in ("input_size", "normalisation", "threshold", "seed", "dataset", "validation"):
        assert key in meta
    v = default_verifier()
    p = v.probs(np.stack([rectify(np.full((64, 64), 128, np.uint8), (32, 32), (10, 8), 0.0)]))
    assert p.shape == (1,) and 0.0 <= float(p[0]) <= 1.0


def test_far_stage_finds_the_vehicle_when_the_marker_is_tiny() -> None:
    """At 60 m (the marker ~5 px): the far stage alone, as the pipeline runs it beyond the near stage's
    range (a prior with ``near=False``), finds the vehicle among its few candidates. The renderer's
    bodies come in any colour: dark blobs alone find 6 of 20 (the old xfail: ~25 %); with the bright ones
    (a light body, the white board on any roof) and specks below 10 px ignored, 19 of 20."""
    far_only = TrackPrior((320.0, 240.0), None, 0.0, near=False)
    on, off = MarkerDetector(), MarkerDetector(DetectorConfig(far_bright=False))
    found = found_dark = n = 0
    for i in range(20):
        img, truth = renderer.random_view(200 + i, range_m=60.0, occlusion_prob=0.0)
        if truth.marker_centre_px is None:
            continue
        n += 1
        u, v = truth.marker_centre_px

        def hit(dets: list[Detection], u: float = u, v: float = v) -> bool:
            far = [d for d in dets if d.stage == "far"]
            assert len(far) <= DetectorConfig().far_max and not any(d.stage == "near" for d in dets)
            return any(math.hypot(d.center_px[0] - u, d.center_px[1] - v) < max(8.0, 1.5 * d.axes_px[0])
                       for d in far)
        found += hit(on.detect(img, far_only))
        found_dark += hit(off.detect(img, far_only))
    assert n >= 15
    assert found >= 0.8 * n, (found, found_dark, n)
    assert found > found_dark, (found, found_dark, n)


def test_detect_files(tmp_path: Path) -> None:
    marker, _ = _views()
    img = next(v for v in marker if v[3] and v[2] < 10)[0]
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), img)
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"not a png")
    out, err = io.StringIO(), io.StringIO()
    rc = detect_files([str(good), str(corrupt), str(tmp_path / "missing.png")], json=False, out=out, err=err)
    assert rc == 1
    assert "near" in out.getvalue() and "verified=yes" in out.getvalue()
    assert err.getvalue().count("error") == 2
    out = io.StringIO()
    rc = detect_files([str(good)], json=True, out=out, err=io.StringIO())
    assert rc == 0
    res = json.loads(out.getvalue())
    assert res[0]["detections"][0]["stage"] == "near" and res[0]["detections"][0]["verified"] is True


def test_companion_detect_cli_is_detect_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``companion detect IMAGE... [--json]`` prints what ``detect_files`` prints, with its exit code."""
    from companion.cli import main

    marker, _ = _views()
    img = next(v for v in marker if v[3] and v[2] < 10)[0]
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), img)
    paths = [str(good), str(tmp_path / "missing.png")]
    for flags in ([], ["--json"]):
        out, err = io.StringIO(), io.StringIO()
        rc = detect_files(paths, json=bool(flags), out=out, err=err)
        assert main(["detect", *paths, *flags]) == rc == 1
        cap = capsys.readouterr()
        assert (cap.out, cap.err) == (out.getvalue(), err.getvalue())
