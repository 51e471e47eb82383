"""Train the marker verifier CNN and export it to ONNX for ``cv2.dnn`` (companion/vision/verifier.py).

Usage (PyTorch CPU lives in the ``train`` extra, never in the default/dev install)::

    pip install -e '.[train]'            # torch==2.13.0 (CPU), onnx
    python tools/train_verifier.py --out companion/vision/assets
    python tools/train_verifier.py --out /tmp/v --views 300 --epochs 4     # a quick smoke run

Writes ``verifier.onnx`` (opset 13, legacy TorchScript exporter, ~90 kB) and ``verifier.json``
(input size, crop geometry, normalisation, threshold, seed, dataset sizes, validation accuracy).
Reproducible: every random choice derives from ``--seed`` (numpy generators, ``torch.manual_seed``,
single-threaded torch); the same seed and versions give the same weights.

Data (all images from the ONE SITL camera renderer, through ``tools.training_views``; the test set in
tests/test_detector.py uses seeds < 100000, training uses seeds from ``100000 + seed * 1000000``):

* positives: for marker views at 5-35 m (random view angle, blur, lighting, clutter, partial
  occlusion), the crops of the geometric candidates the detector itself proposes at the true marker
  (exactly what the CNN sees in flight), plus the ground-truth outer ellipse with jitter (centre
  +-8 % of the axis, scale x0.9-1.1, axis ratio +-5 %, any in-plane rotation);
* negatives: every other candidate the geometric stage proposes on marker views and on decoy-only
  views (ellipses, circles, rings, wheels), random background crops at random ellipse shapes, the true
  marker at a wrong scale (x0.5, x1.9: the inner rings or the board taken for the marker), and
  synthetic concentric rings with WRONG ring ratios (drawn here, a few lines of cv2.circle).

The crop is ``companion.vision.verifier.rectify`` (outer ellipse -> circle of 12 px in 32 x 32) and
``normalise`` (per-patch zero mean / unit std), shared with inference.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from companion.common.marker import load_marker  # noqa: E402
from companion.vision.detection import DetectorConfig  # noqa: E402
from companion.vision.detector import MarkerDetector, to_gray  # noqa: E402
from companion.vision.verifier import OUTER_RADIUS, PATCH, normalise, rectify  # noqa: E402

TRAIN_SEED_BASE = 100_000


def gt_ellipse(gt: Any) -> tuple[tuple[float, float], tuple[float, float], float] | None:
    """(centre, semi-axes (a >= b), angle) of the marker's outer ring from the renderer's ``ViewTruth``
    (``marker_visible``, ``outer_ellipse``), or None when the marker is not visible."""
    if not getattr(gt, "marker_visible", False):
        return None
    e = getattr(gt, "outer_ellipse", None)
    if e is None:
        return None
    a, b, ang = float(e.semi_major_px), float(e.semi_minor_px), float(e.angle_deg)
    if b > a:
        a, b, ang = b, a, ang + 90.0
    return (float(e.centre_px[0]), float(e.centre_px[1])), (a, b), ang % 180.0


def matches_gt(center: tuple[float, float], a: float, gt_e: tuple[Any, Any, float] | None) -> bool:
    """A candidate is the marker when its centre is within max(3 px, 25 % of the axis) of the truth and
    its size within 30 %."""
    if gt_e is None:
        return False
    (gx, gy), (ga, _), _ = gt_e
    tol = max(3.0, 0.25 * ga)
    return (center[0] - gx) ** 2 + (center[1] - gy) ** 2 <= tol * tol and 0.7 <= a / ga <= 1.3


def _wrong_ratio_rings(rng: np.random.Generator, good: tuple[float, ...]) -> np.ndarray:
    """A patch of concentric rings whose ratios are NOT the marker's (hard negatives)."""
    n = int(rng.integers(2, 6))
    while True:
        r = np.sort(rng.uniform(0.1, 1.0, n))[::-1]
        r[0] = 1.0
        if n != len(good) or np.max(np.abs(r - np.asarray(good))) > 0.08:
            break
    big = PATCH * 4
    bgv = int(rng.integers(60, 255))
    img = np.full((big, big), bgv, np.uint8)
    c = (big - 1) / 2.0
    first = int(rng.integers(0, 60)) if rng.random() < 0.8 else int(rng.integers(180, 255))
    other = 255 - first
    rr = OUTER_RADIUS * 4 * rng.uniform(0.85, 1.15)
    for i, ri in enumerate(r):
        cv2.circle(img, (int(round(c * 16)), int(round(c * 16))), int(round(ri * rr * 16)),
                   first if i % 2 == 0 else other, -1, cv2.LINE_AA, 4)
    small = cv2.resize(img, (PATCH, PATCH), interpolation=cv2.INTER_AREA)
    return _augment_patch(rng, small)


def _augment_patch(rng: np.random.Generator, p: np.ndarray) -> np.ndarray:
    if rng.random() < 0.5:
        p = cv2.GaussianBlur(p, (0, 0), float(rng.uniform(0.3, 1.5)))
    g = p.astype(np.float32) * rng.uniform(0.5, 1.2) + rng.uniform(-40, 40)
    g += rng.normal(0, rng.uniform(0, 8), g.shape)
    return np.clip(g, 0, 255).astype(np.uint8)


def _rot_jitter(rng: np.random.Generator, gray: np.ndarray, gt_e: tuple[Any, Any, float],
                wrong_scale: float | None = None) -> np.ndarray:
    (cx, cy), (a, b), ang = gt_e
    if wrong_scale is None:
        s = rng.uniform(0.9, 1.1)
        cx += rng.normal(0, 0.04 * a)
        cy += rng.normal(0, 0.04 * a)
        rb = b * rng.uniform(0.95, 1.05)
    else:
        s = wrong_scale
        rb = b
    # any in-plane rotation of the patch: rotate the (a, b) frame by 180 deg or flip at random
    ang = ang + (180.0 if rng.random() < 0.5 else 0.0)
    p = rectify(gray, (cx, cy), (a * s, rb * s), ang)
    k = int(rng.integers(0, 4))
    p = np.rot90(p, k)
    if rng.random() < 0.5:
        p = p[:, ::-1]
    return np.ascontiguousarray(p)


def build_dataset(n_views: int, seed: int, log: bool = True, renderer_module: str = "tools.training_views"
                  ) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    import importlib

    renderer = importlib.import_module(renderer_module)

    spec = load_marker()
    rng = np.random.default_rng(seed)
    det = MarkerDetector(DetectorConfig(verify=False, far=False))
    X: list[np.ndarray] = []
    y: list[int] = []
    counts = {"marker_views": 0, "decoy_views": 0, "pos_candidates": 0, "pos_jitter": 0,
              "neg_candidates": 0, "neg_background": 0, "neg_wrong_scale": 0, "neg_wrong_ratio": 0}
    base = TRAIN_SEED_BASE + seed * 1_000_000
    t0 = time.perf_counter()
    for i in range(n_views):
        for kind in ("marker", "decoy"):
            vseed = base + 2 * i + (kind == "decoy")
            if kind == "marker":
                img, gt = renderer.random_view(vseed, range_m=float(rng.uniform(5.0, 35.0)))
                counts["marker_views"] += 1
                gt_e = gt_ellipse(gt)
            else:
                img, gt = renderer.random_decoy_view(vseed)
                counts["decoy_views"] += 1
                gt_e = None
            gray = to_gray(img)
            if gray is None:
                continue
            for d in det.detect(gray, None, verify=False):
                p = rectify(gray, d.center_px, d.axes_px, d.angle_deg)
                if matches_gt(d.center_px, d.axes_px[0], gt_e):
                    for _ in range(2):
                        X.append(np.ascontiguousarray(np.rot90(p, int(rng.integers(0, 4)))))
                        y.append(1)
                        counts["pos_candidates"] += 1
                else:
                    X.append(p)
                    y.append(0)
                    counts["neg_candidates"] += 1
            if gt_e is not None and gt_e[1][0] >= 4.0:
                for _ in range(3):
                    X.append(_rot_jitter(rng, gray, gt_e))
                    y.append(1)
                    counts["pos_jitter"] += 1
                ws = 0.5 if rng.random() < 0.5 else 1.9
                X.append(_rot_jitter(rng, gray, gt_e, ws))
                y.append(0)
                counts["neg_wrong_scale"] += 1
            for _ in range(2):
                h, w = gray.shape
                a = float(rng.uniform(5, 60))
                b = a * float(rng.uniform(0.35, 1.0))
                cx, cy = float(rng.uniform(a, w - a)), float(rng.uniform(a, h - a))
                if gt_e is not None and matches_gt((cx, cy), a, gt_e):
                    continue
                X.append(rectify(gray, (cx, cy), (a, b), float(rng.uniform(0, 180))))
                y.append(0)
                counts["neg_background"] += 1
            X.append(_wrong_ratio_rings(rng, spec.ring_ratios))
            y.append(0)
            counts["neg_wrong_ratio"] += 1
        if log and (i + 1) % 100 == 0:
            print(f"  views {i + 1}/{n_views}: {len(y)} patches, {time.perf_counter() - t0:.0f} s",
                  flush=True)
    return np.stack(X).astype(np.uint8), np.asarray(y, np.int64), counts


def make_model() -> Any:
    import torch.nn as nn

    return nn.Sequential(
        nn.Conv2d(1, 8, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),        # 16 x 16
        nn.Conv2d(8, 16, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),       # 8 x 8
        nn.Conv2d(16, 32, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),      # 4 x 4
        nn.Flatten(), nn.Linear(32 * 4 * 4, 32), nn.ReLU(), nn.Linear(32, 1), nn.Sigmoid(),
    )


def train(X: np.ndarray, y: np.ndarray, seed: int, epochs: int, log: bool = True
          ) -> tuple[Any, dict[str, float]]:
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed + 1)
    idx = rng.permutation(len(y))
    n_val = max(1, len(y) // 5)
    va, tr = idx[:n_val], idx[n_val:]
    xt = torch.from_numpy(normalise(X))
    yt = torch.from_numpy(y.astype(np.float32))[:, None]
    model = make_model()
    opt = torch.optim.Adam(model.parameters(), lr=2e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    pos_w = float((y[tr] == 0).sum()) / max(1.0, float((y[tr] == 1).sum()))
    lossf = torch.nn.BCELoss(reduction="none")
    for ep in range(epochs):
        model.train()
        perm = tr[rng.permutation(len(tr))]
        tot = 0.0
        for k in range(0, len(perm), 128):
            bi = torch.from_numpy(perm[k:k + 128])
            xb, yb = xt[bi], yt[bi]
            if rng.random() < 0.5:                      # flips/rotations: the marker is symmetric
                xb = torch.flip(xb, dims=[3])
            xb = torch.rot90(xb, int(rng.integers(0, 4)), dims=[2, 3])
            out = model(xb)
            w = torch.where(yb > 0.5, torch.full_like(yb, pos_w), torch.ones_like(yb))
            loss = (lossf(out, yb) * w).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += loss.item() * len(bi)
        sched.step()
        if log:
            acc = _accuracy(model, xt[va], y[va], 0.5)
            print(f"  epoch {ep + 1}/{epochs}: loss {tot / len(tr):.4f}, val acc {acc['accuracy']:.4f}",
                  flush=True)
    model.eval()
    with torch.no_grad():
        pv = model(xt[va]).numpy()[:, 0]
    yv = y[va]
    # threshold: the smallest that keeps validation precision >= 99.5 %, at least 0.5
    thr = 0.5
    for t in np.linspace(0.5, 0.98, 49):
        tp = int(((pv >= t) & (yv == 1)).sum())
        fp = int(((pv >= t) & (yv == 0)).sum())
        if tp + fp > 0 and tp / (tp + fp) >= 0.995:
            thr = float(t)
            break
    stats = _accuracy(model, xt[va], yv, thr)
    stats["threshold"] = thr
    stats["val_size"] = int(n_val)
    stats["train_size"] = int(len(tr))
    return model, stats


def _accuracy(model: Any, xv: Any, yv: np.ndarray, thr: float) -> dict[str, float]:
    import torch

    with torch.no_grad():
        pv = model(xv).numpy()[:, 0]
    pred = pv >= thr
    tp = int((pred & (yv == 1)).sum())
    fp = int((pred & (yv == 0)).sum())
    fn = int((~pred & (yv == 1)).sum())
    return {"accuracy": float((pred == (yv == 1)).mean()), "precision": tp / max(1, tp + fp),
            "recall": tp / max(1, tp + fn)}


def export(model: Any, out_dir: Path, meta: dict[str, Any]) -> Path:
    import torch

    out_dir.mkdir(parents=True, exist_ok=True)
    onnx_p = out_dir / "verifier.onnx"
    dummy = torch.zeros(1, 1, PATCH, PATCH)
    torch.onnx.export(model, (dummy,), str(onnx_p), input_names=["patch"], output_names=["prob"],
                      opset_version=13, dynamic_axes={"patch": {0: "n"}, "prob": {0: "n"}}, dynamo=False)
    # the deployed runtime must read it
    net = cv2.dnn.readNetFromONNX(str(onnx_p))
    net.setInput(np.zeros((3, 1, PATCH, PATCH), np.float32))
    assert net.forward().shape[0] == 3
    (out_dir / "verifier.json").write_text(json.dumps(meta, indent=2) + "\n")
    return onnx_p


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "companion" / "vision" / "assets"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--views", type=int, default=1200, help="marker views (and as many decoy views)")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--renderer", default="tools.training_views",
                    help="module providing random_view / random_decoy_view")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    print(f"building the dataset from {args.renderer} ({args.views} + {args.views} views)", flush=True)
    X, y, counts = build_dataset(args.views, args.seed, renderer_module=args.renderer)
    print(f"  {len(y)} patches ({int(y.sum())} positive), {time.perf_counter() - t0:.0f} s: {counts}",
          flush=True)
    model, stats = train(X, y, args.seed, args.epochs)
    import torch

    meta = {
        "model": "verifier.onnx",
        "architecture": "3x(conv3x3+ReLU+maxpool2) 8-16-32 ch, FC 512-32-1, sigmoid",
        "input_size": PATCH,
        "input_layout": "N x 1 x 32 x 32 float32, grey",
        "outer_radius_px": OUTER_RADIUS,
        "crop": "companion.vision.verifier.rectify: outer-ring ellipse affinely warped to a centred circle",
        "normalisation": "per patch: (x - mean) / max(std, 4) on 0..255 grey",
        "output": "marker probability (sigmoid)",
        "threshold": stats["threshold"],
        "seed": args.seed,
        "renderer": args.renderer,
        "train_seed_base": TRAIN_SEED_BASE + args.seed * 1_000_000,
        "views": args.views,
        "epochs": args.epochs,
        "dataset": {**counts, "patches": int(len(y)), "positives": int(y.sum()),
                    "train": stats["train_size"], "validation": stats["val_size"]},
        "validation": {k: round(float(stats[k]), 5) for k in ("accuracy", "precision", "recall")},
        "torch": torch.__version__,
        "opencv": cv2.__version__,
        "opset": 13,
    }
    p = export(model, Path(args.out), meta)
    print(f"wrote {p} ({p.stat().st_size} bytes) and verifier.json; validation {meta['validation']}, "
          f"threshold {stats['threshold']:.2f}; total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

