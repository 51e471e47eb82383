"""``companion detect [--marker FILE] IMAGE... [--json]``: the pad's detector on image files (the CLI's
file-reading adapter).

Reads each file with ``cv2.imread``, runs the detector of the pad (``pads.pad_detector``; the default
rings marker: ``detector.default_detector``) and prints the detections as text or JSON; for an AprilTag
pad also the pad's pose from the tag corners (``tag_detector.pad_pose``, with a pinhole camera of the
given horizontal field of view). The detectors themselves never touch files or streams.
"""

from __future__ import annotations

import json as _json
import math
import sys
from collections.abc import Iterable
from typing import Any, TextIO

import cv2

from companion.common.marker import PadSpec
from companion.vision.detection import Detection
from companion.vision.detector import default_detector
from companion.vision.geometry import CameraIntrinsics
from companion.vision.pads import PadDetector, pad_detector
from companion.vision.tag_detector import pad_pose
from companion.vision.verifier import VerifierUnavailable


def format_detection(d: Detection) -> str:
    prob = "-" if d.prob is None else f"{d.prob:.3f}"
    tags = f" tags={','.join(str(i) for i in d.tag_ids)}" if d.tag_ids else ""
    return (f"{d.stage:4s} centre=({d.center_px[0]:.1f}, {d.center_px[1]:.1f}) px "
            f"axes=({d.axes_px[0]:.1f}, {d.axes_px[1]:.1f}) px angle={d.angle_deg:.1f} deg "
            f"score={d.score:.3f} verified={'yes' if d.verified else 'no'} prob={prob}{tags}")


def pose_dict(d: Detection, intrinsics: CameraIntrinsics) -> dict[str, Any] | None:
    """The pad's pose in the camera frame (x right, y down, z optical axis) from a tag detection."""
    pose = pad_pose(d, intrinsics)
    if pose is None:
        return None
    rot, t = pose
    normal = rot[:, 2]                         # the pad's +z (up out of the board) in the camera frame
    return {"pad_centre_cam_m": [round(float(x), 4) for x in t],
            "range_m": round(float(math.sqrt(float(t @ t))), 4),
            "tilt_deg": round(math.degrees(math.acos(min(1.0, abs(float(normal[2]))))), 2),
            "rotation_pad_to_cam": [[round(float(x), 5) for x in row] for row in rot]}


def detect_files(paths: Iterable[str], json: bool = False, *, verify: bool = True,
                 out: TextIO | None = None, err: TextIO | None = None, marker: PadSpec | None = None,
                 hfov_deg: float = 60.0) -> int:
    """``companion detect [--marker FILE] IMAGE... [--json]``: detect in each file, print the detections.

    Text: one ``<path>: N detection(s)`` line per file, then one line per detection. JSON: a list of
    one object per file, ``{"path", "width", "height", "detections": [...]}`` or ``{"path", "error"}``;
    an AprilTag detection carries ``tag_ids`` and ``pose`` (the pad centre in the camera frame, m, with
    a pinhole camera of ``hfov_deg``). A missing or unreadable file is reported (stderr in text mode)
    and skipped; the exit code is 1 if any file failed, 2 if the verifier model is unavailable, else 0."""
    out = out or sys.stdout
    err = err or sys.stderr
    rc = 0
    results: list[dict[str, Any]] = []
    det: PadDetector = default_detector() if marker is None else pad_detector(marker)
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
        intr = CameraIntrinsics.from_hfov(int(img.shape[1]), int(img.shape[0]), math.radians(hfov_deg))
        if json:
            items = []
            for d in dets:
                item = d.to_dict()
                if d.pad_points:
                    item["pose"] = pose_dict(d, intr)
                items.append(item)
            results.append({"path": str(p), "width": int(img.shape[1]), "height": int(img.shape[0]),
                            "detections": items})
        else:
            print(f"{p}: {len(dets)} detection(s)", file=out)
            for d in dets:
                print("  " + format_detection(d), file=out)
                pose = pose_dict(d, intr) if d.pad_points else None
                if pose is not None:
                    c = pose["pad_centre_cam_m"]
                    print(f"       pad centre ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m in the camera frame, "
                          f"range {pose['range_m']:.3f} m, tilt {pose['tilt_deg']:.1f} deg", file=out)
    if json:
        print(_json.dumps(results, indent=2), file=out)
    return rc
