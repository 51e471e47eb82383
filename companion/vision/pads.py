"""Which detector finds the configured pad: the one place that looks at the pad's ``kind``.

``pad_detector(marker, config)``: the ring detector (``detector.MarkerDetector``, CNN-verified) for a
rings marker, the AprilTag detector (``tag_detector.TagPadDetector``) for an AprilTag pad; both return
the same ``Detection`` list, so the pipeline, the geometry, the fusion and the gimbal tracking do not
know which pad is on the roof. ``near_only`` is the same detector without its far (vehicle) stage.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

from companion.common.marker import AprilTagPadSpec, PadSpec
from companion.vision.detection import Detection, DetectorConfig, TrackPrior
from companion.vision.detector import MarkerDetector
from companion.vision.tag_detector import TagDetectorConfig, TagPadDetector
from companion.vision.verifier import Verifier


class PadDetector(Protocol):
    def detect(self, image: Any, prior: TrackPrior | None = None, *, verify: bool | None = None
               ) -> list[Detection]: ...


def pad_detector(marker: PadSpec, config: DetectorConfig | None = None,
                 verifier: Verifier | None = None) -> PadDetector:
    """The detector of ``marker``; ``config``: the ring detector's settings (for an AprilTag pad, its
    far stage's), ``verifier``: the ring detector's CNN (default: loaded on first use)."""
    cfg = config or DetectorConfig()
    if isinstance(marker, AprilTagPadSpec):
        return TagPadDetector(marker, TagDetectorConfig(far=cfg))
    if cfg.marker != marker:
        cfg = dataclasses.replace(cfg, marker=marker)
    return MarkerDetector(cfg, verifier)


def near_only(det: PadDetector) -> PadDetector:
    """``det`` without its far stage (the same CNN for the ring detector)."""
    if isinstance(det, TagPadDetector):
        return TagPadDetector(det.pad, dataclasses.replace(
            det.config, far=dataclasses.replace(det.config.far, far=False)))
    if isinstance(det, MarkerDetector):
        return MarkerDetector(dataclasses.replace(det.config, far=False), det.shared_verifier)
    raise TypeError(f"no near-only form of {type(det).__name__}")
