"""The marker detector's value types: the tracker's prior in, detections out, and the configuration.

Shared by the detector (``detector``), its stages (``near_stage``, ``board_stage``, ``far_stage``) and
its users (``pipeline``, ``detect_cli``). ``axes_px`` are SEMI-axes throughout.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from companion.common.marker import MarkerSpec, load_ring_marker

Stage = Literal["far", "near"]


@dataclass(frozen=True, slots=True)
class TrackPrior:
    """The tracker's prediction for this frame: where the marker should be and how big.

    ``outer_axes_px``: predicted semi-axes of the outer ring (None: size unknown, search all sizes);
    ``search_radius_px``: how far from ``center_px`` the marker may be (about 3 sigma)."""
    center_px: tuple[float, float]
    outer_axes_px: tuple[float, float] | None = None
    search_radius_px: float = 40.0
    roi_only: bool = False              # nothing in the ROI -> no full-frame fallback (frame budget)
    near: bool = True                   # False: the marker is too small to resolve, far stage only


@dataclass(frozen=True, slots=True)
class Detection:
    stage: Stage
    center_px: tuple[float, float]
    axes_px: tuple[float, float]        # semi-axes (a >= b), px
    angle_deg: float                    # direction of the major axis, degrees, image frame
    score: float                        # [0, 1]: CNN probability if verified, else the geometric score
    verified: bool
    prob: float | None = None           # CNN marker probability (None: not run)
    rings: int = 0                      # near: marker ring boundaries found
    # near: the largest ring boundary as fitted, (cx, cy, semi-major, semi-minor, angle_deg) px: with the
    # roof plane's orientation it gives the exact image of the marker centre (``geometry``)
    conic: tuple[float, float, float, float, float] | None = None
    # AprilTag pad (``tag_detector``): the tags used, biggest first, and their corners as (pad x m, pad y m,
    # u px, v px) correspondences (``tag_detector.pad_pose``)
    tag_ids: tuple[int, ...] = ()
    pad_points: tuple[tuple[float, float, float, float], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["center_px"] = [round(float(x), 2) for x in self.center_px]
        d["axes_px"] = [round(float(x), 2) for x in self.axes_px]
        d["angle_deg"] = round(float(self.angle_deg), 2)
        d["score"] = round(float(self.score), 4)
        d["prob"] = None if self.prob is None else round(float(self.prob), 4)
        d.pop("conic", None)            # internal (for ``geometry``), not part of the CLI's output
        d.pop("pad_points", None)       # internal (for ``tag_detector.pad_pose``)
        tags = d.pop("tag_ids")
        if tags:                        # ring detections keep their keys
            d["tag_ids"] = list(tags)
        return d


@dataclass(frozen=True)
class DetectorConfig:
    """The detector's settings, grouped by stage; pixel sizes are full-resolution px unless noted."""

    verify: bool = True
    threshold: float | None = None          # CNN threshold; None: the model metadata's
    keep_rejected: bool = False             # return CNN-rejected near candidates (verified=False)
    # near stage
    block: int = 15                         # adaptive-threshold window, px (full frame)
    c: float = 11.0                         # grey levels below the local mean counted as dark (at most)
    c_contrast_frac: float = 0.06           # ... and at most this fraction of the frame's 5-95 % range
    c_min: float = 3.0
    min_outer_axis_px: float = 4.0          # the smallest outer-ring semi-axis searched
    min_rings: int = 2                      # ring boundaries a candidate must explain
    max_verify: int = 8                     # CNN-check at most this many candidates per frame
    pyramid_above_px: float = 60.0          # also search at half resolution (big markers)
    pyramid_lazy: bool = True               # ... with verify: only when the full resolution verified nothing
    roi_min_half_px: int = 24
    work_outer_px: float = 32.0             # with a size prior, search where the outer semi-axis is ~this
    # (px; the cost falls with the square of the scale, and at this size the marker verifies as well as
    # at full resolution)
    # second look when nothing verified (``MarkerDetector._second_look``): (threshold window px, dark
    # margin x the frame's) tried in a window around each of at most retry_max_seeds concentric structures
    # with an outer semi-axis up to retry_max_axis_px; () turns it off
    retry_settings: tuple[tuple[int, float], ...] = ((15, 1.0), (11, 1.0), (9, 1.0), (15, 1.5))
    retry_max_seeds: int = 6
    retry_max_axis_px: float = 32.0
    retry_gate: bool = True                 # ... and only where the full-frame search's gate is open
    retry_near_frac: float = 0.5            # fit only contours within this x the seed's axis (+4 px); 0: all
    # ... and with a size prior (the tracker's or the estimate's ROI in flight) only while the marker is
    # predicted at most this big; 0: never. Off by default: the landing is sensitive to the timing of its
    # first fixes, extra early fixes shift it, and the ROI search already acquires at ~25 m
    retry_max_pred_px: float = 0.0
    # activity gate of the full-frame search (``activity_mask``): contours are traced and fitted only
    # near strong edges (the printed rings' black/white edges are among the strongest in the frame; the
    # ground texture's thousands of low-contrast specks are not); False: the whole frame
    gate: bool = True
    gate_k: float = 2.5                     # strong: half-res gradient >= gate_k x its 90th percentile
    gate_min_grad: float = 8.0              # ... and >= this many grey levels
    gate_min_count: int = 9                 # strong pixels in a 5x5 half-res window to seed activity
    gate_dilate_px: int = 7                 # active: within this window (half-res px) of a seed
    # far stage
    far: bool = True
    far_scale: float = 0.5                  # work resolution of the far stage
    far_window_px: int = 121                # background window at full resolution, px
    far_contrast: float = 18.0              # grey levels darker than the background
    far_min_side_px: float = 10.0           # plausible vehicle size at full resolution, px (~230 m)
    far_max_side_px: float = 240.0
    far_max_aspect: float = 4.0
    far_min_fill: float = 0.45
    far_max: int = 3
    far_min_score: float = 0.25
    far_bright: bool = True                 # also blobs brighter than the background (light vehicles)
    # the vehicle's length in marker outer semi-axes (a 4.5 m body, a 0.6 m ring radius): with a size
    # prior the far stage keeps only boxes 0.4-2.5x that long (texture specks cost a fit each); 0: off
    far_vehicle_semi_axes: float = 7.5
    # board stage (``board_candidates``): with a size prior, when the ROI's ring search verified nothing
    # (far off, the rings thinner than a pixel on the minor axis), the marker's white board as the
    # candidate: its second moments give the ring's ellipse; False: off
    board: bool = True
    board_size_tol: float = 0.3             # the ring's semi-major axis within this fraction of the prior's
    board_max_cands: int = 4                # CNN-check at most this many board candidates
    board_levels: tuple[float, ...] = (0.3, 0.5, 0.7)   # fixed levels (fractions from the ROI's median up)
    # ring boundaries the grey profile across a board candidate must show, the outer ring's edge among
    # them (marker views nearly always show the outer three or more, decoys rarely more than two)
    board_min_rings: int = 3
    marker: MarkerSpec = field(default_factory=load_ring_marker)
