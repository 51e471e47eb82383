"""``companion detect IMAGE... [--json]``: the detector on image files (the CLI's file-reading adapter).

Reads each file with ``cv2.imread``, runs the default detector (``detector.default_detector``) and prints
the detections as text or JSON; the detector itself never touches files or streams.
"""

from __future__ import annotations

import json as _json
import sys
from collections.abc import Iterable
from typing import Any, TextIO

import cv2

from companion.vision.detection import Detection
from companion.vision.detector import default_detector
from companion.vision.verifier import VerifierUnavailable


def format_detection(d: Detection) -> str:
    prob = "-" if d.prob is None else f"{d.prob:.3f}"
    return (f"{d.stage:4s} centre=({d.center_px[0]:.1f}, {d.center_px[1]:.1f}) px "
            f"axes=({d.axes_px[0]:.1f}, {d.axes_px[1]:.1f}) px angle={d.angle_deg:.1f} deg "
            f"score={d.score:.3f} verified={'yes' if d.verified else 'no'} prob={prob}")


def detect_files(paths: Iterable[str], json: bool = False, *, verify: bool = True,
                 out: TextIO | None = None, err: TextIO | None = None) -> int:
    """``companion detect IMAGE... [--json]``: detect in each file, print the detections.

    Text: one ``<path>: N detection(s)`` line per file, then one line per detection. JSON: a list of
    one object per file, ``{"path", "width", "height", "detections": [...]}`` or ``{"path", "error"}``.
    A missing or unreadable file is reported (stderr in text mode) and skipped; the exit code is 1 if
    any file failed, 2 if the verifier model is unavailable, else 0."""
    out = out or sys.stdout
    err = err or sys.stderr
    rc = 0
    results: list[dict[str, Any]] = []
    det = default_detector()
    for p in paths:
        try:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        except cv2.error:           # e.g. a header claiming more pixels than CV_IO_MAX_IMAGE_PIXELS
            img = None
        if img is None:
            msg = "cannot read image (missing, unreadable or not an image)"
            rc = max(rc, 1)
            if json:
                results.append({"path": str(p), "error": msg})
            else:
                print(f"{p}: error: {msg}", file=err)
            continue
        try:
            dets = det.detect(img, None, verify=verify)
        except VerifierUnavailable as e:
            print(f"error: {e}", file=err)
            return 2
        if json:
            results.append({"path": str(p), "width": int(img.shape[1]), "height": int(img.shape[0]),
                            "detections": [d.to_dict() for d in dets]})
        else:
            print(f"{p}: {len(dets)} detection(s)", file=out)
            for d in dets:
                print("  " + format_detection(d), file=out)
    if json:
        print(_json.dumps(results, indent=2), file=out)
    return rc

