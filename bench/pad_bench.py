"""The two landing pads side by side (issue 17, item 2): the rings marker and the AprilTag pad, each found
by its own detector on its own frames of the SAME approach.

1. Fly the Sim A vision landing once in lockstep (the rings pad, ``seed``) and record every camera frame's
   pose, intrinsics, exposure time and frame id, with the platform's true state then.
2. Render those views again with each pad on the roof (the SITL renderer, the flight's render seeds:
   the rings frames are the flight's own), both pads of the same printed size (a 1.40 m board).
3. Run each pad's detector as the companion's pipeline runs it in flight (``VisionPipeline.detector_for``
   the range, the ROI ``estimate_prior`` puts around the platform estimate; the estimate here is the true
   pad centre moved by a seeded 0.1 m error per axis, about a standard GPS's) and, separately, on the
   full frame without a prior (``companion detect``). OpenCV on one thread; per-frame CPU is
   ``time.process_time`` around ``detect``.
4. Per pad: per-frame CPU (median, p90, both modes), the first detection's range (camera to pad centre, in
   flight order), the fraction of frames detected below 10 m (pad centre in the image), wrong detections;
   precision / recall on still views with decoys: the renderer's (``tools/training_views``) and the
   printed pad's (``tools/print_views``), the same camera poses for both pads. Recall is given on one rule
   for both (the whole board in view, unoccluded, the reference circle >= 3 px across its minor axis) and
   on each pad's own (rings: the outer ring at least half visible, minor semi-axis >= 3 px; tags: a tag of
   the pad wholly visible and >= 24 px on its shortest side).

A near detection is correct when it is verified and its centre within max(3 px, 25 % of the reference
circle's semi-axis) of the true pad centre's image. ``run()`` prints a table and the machine (CPU model,
cores, load average before and after), writes the plot (matplotlib, Agg) and returns the figures.

    python -m bench.pad_bench --plot pad_bench.png --json pad_bench.json [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

PAD_FILE = Path(__file__).resolve().parents[1] / "config" / "marker_apriltag.toml"
MIN_TAG_SIDE_PX = 24.0


@dataclass(frozen=True)
class FrameRecord:
    t_s: float
    frame_id: int
    pose: Any              # sitl.camera.model.CameraPose
    intrinsics: Any        # sitl.camera.model.CameraIntrinsics
    platform: Any          # sitl.types.PlatformState


def machine() -> dict[str, Any]:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu_model": model, "cores": os.cpu_count(), "loadavg": [round(x, 2) for x in os.getloadavg()]}


def record_approach(scenario: str = "sim_a_straight", seed: int = 1
                    ) -> tuple[list[FrameRecord], dict[str, Any]]:
    """Fly the vision landing (the rings pad) once; every frame's camera pose and the platform then."""
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report
    from sitl.scenario import load_scenario

    ll = LockstepLanding(load_scenario(scenario), seed=seed, vision=True)
    rig = ll.node.camera
    assert rig is not None
    seen: list[tuple[float, int, Any, Any]] = []
    sink = rig.sink

    def record(frame: Any) -> None:
        seen.append((frame.exposure_mid_s, frame.frame_id, frame.pose, frame.intrinsics))
        sink(frame)

    rig.sink = record
    run = ll.run()
    path = ll.sim.platform_path
    frames = [FrameRecord(t, i, pose, intr, path.state(t)) for t, i, pose, intr in seen]
    rep = build_report(run)
    return frames, {"outcome": rep["outcome"], "touchdown_error_m": rep["touchdown"]["horizontal_error_m"],
                    "render_seed": ll.node.camera.seed if ll.node.camera is not None else seed,
                    "ground_scale": rig.ground_scale}


def _truth(fr: FrameRecord) -> tuple[tuple[float, float] | None, float, bool]:
    from sitl.camera.model import project_with_depth
    c = np.asarray(fr.platform.position_ned_m, float)
    uv, z = project_with_depth(fr.intrinsics, fr.pose, c[None, :])
    rng = float(np.linalg.norm(c - np.asarray(fr.pose.position_ned_m, float)))
    if not z[0] > 0.0:
        return None, rng, False
    u, v = float(uv[0, 0]), float(uv[0, 1])
    return (u, v), rng, 0.0 <= u < fr.intrinsics.width_px and 0.0 <= v < fr.intrinsics.height_px


def _correct(d: Any, centre: tuple[float, float] | None, semi: float) -> bool:
    return (d.stage == "near" and d.verified and centre is not None
            and math.dist(d.center_px, centre) <= max(3.0, 0.25 * semi))


def approach(frames: list[FrameRecord], spec: Any, render_seed: int, ground_scale: int,
             every: int = 1) -> dict[str, Any]:
    """One pad on the recorded approach: its frames rendered, its detector in flight and full-frame modes."""
    from companion.vision.pipeline import VisionConfig, VisionPipeline, estimate_prior
    from sitl.camera.model import project_with_depth
    from sitl.camera.render.scene import scene_for_platform
    from sitl.camera.renderer import render

    pipe = VisionPipeline(VisionConfig(marker=spec))
    f = pipe.config.intrinsics.fx_px
    d_ref = spec.outer_diameter_m
    g = np.random.default_rng(12345)
    rows = []
    warm = False
    for i, fr in enumerate(frames):
        err = g.normal(0.0, 0.1, 3)           # drawn for every frame: the same errors in every run and mode
        if i % every:
            continue
        scene = scene_for_platform(fr.platform, spec, ground_scale=ground_scale)
        img = render(fr.t_s, fr.pose, fr.intrinsics, scene, render_seed * 100003 + fr.frame_id,
                     fr.frame_id).image_bgr
        centre, rng, in_view = _truth(fr)
        est = np.asarray(fr.platform.position_ned_m, float) + err
        uv, z = project_with_depth(fr.intrinsics, fr.pose, est[None, :])
        uv_est = (float(uv[0, 0]), float(uv[0, 1])) if z[0] > 0.0 else None
        prior = estimate_prior(uv_est, rng, pipe.config, i)
        det = pipe.detector_for(rng)
        if not warm:
            det.detect(img, prior)
            pipe.detector.detect(img)
            warm = True
        t0 = time.process_time()
        dets = det.detect(img, prior)
        t1 = time.process_time()
        full = pipe.detector.detect(img)
        t2 = time.process_time()
        semi = 0.5 * f * d_ref / rng
        rows.append({"t_s": fr.t_s, "range_m": rng, "in_view": in_view,
                     "cpu_ms_flight": 1e3 * (t1 - t0), "cpu_ms_full": 1e3 * (t2 - t1),
                     "ok_flight": any(_correct(d, centre, semi) for d in dets),
                     "ok_full": any(_correct(d, centre, semi) for d in full),
                     "wrong_flight": sum(d.stage == "near" and d.verified and not _correct(d, centre, semi)
                                         for d in dets),
                     "wrong_full": sum(d.stage == "near" and d.verified and not _correct(d, centre, semi)
                                       for d in full)})
    out: dict[str, Any] = {"frames": len(rows)}
    for mode in ("flight", "full"):
        cpu = np.array([r[f"cpu_ms_{mode}"] for r in rows])
        first = next((r["range_m"] for r in rows if r[f"ok_{mode}"]), math.nan)
        below = [r for r in rows if r["range_m"] < 10.0 and r["in_view"]]
        out[mode] = {"cpu_ms_median": float(np.median(cpu)), "cpu_ms_p90": float(np.percentile(cpu, 90)),
                     "cpu_ms_max": float(cpu.max()),
                     "first_detection_m": round(first, 2),
                     "frames_below_10m": len(below),
                     "detected_below_10m": (sum(r[f"ok_{mode}"] for r in below) / len(below))
                     if below else None,
                     "frames_detected": sum(r[f"ok_{mode}"] for r in rows),
                     "wrong_detections": sum(r[f"wrong_{mode}"] for r in rows)}
    out["rows"] = rows
    return out


def _board_clear(truth: Any, spec: Any) -> bool:
    """The whole board of ``spec`` in the renderer view and under no occluder."""
    from sitl.camera.model import project_with_depth
    from sitl.camera.render.projection import platform_axes
    ps = truth.platform
    if ps is None:
        return False
    fwd, right = platform_axes(ps.heading_rad)
    c = np.asarray(ps.position_ned_m, float)
    h = spec.board_size_m / 2.0
    pts = np.array([c + sx * h * fwd + sy * h * right for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    uv, z = project_with_depth(truth.intrinsics, truth.pose, pts)
    intr = truth.intrinsics
    if not (np.all(z > 0.0) and np.all(uv >= 0.0) and np.all(uv[:, 0] < intr.width_px)
            and np.all(uv[:, 1] < intr.height_px)):
        return False
    quad = uv.astype(np.float32)
    return not any(cv2.intersectConvexConvex(quad, np.asarray(o.vertices_px, np.float32))[0] > 0
                   for o in truth.occluders)


def _tag_ids() -> tuple[int, ...]:
    """The AprilTag pad's ids: no decoy carries them (for both pads' decoy views alike)."""
    from companion.common.marker import AprilTagPadSpec, load_marker
    spec = load_marker(PAD_FILE)
    return spec.tag_ids if isinstance(spec, AprilTagPadSpec) else ()


def still_views(spec: Any, n: int, printed: Any) -> dict[str, Any]:
    """Precision / recall of ``spec``'s detector (full frame) on renderer and printed-pad views + decoys."""
    from companion.common.marker import AprilTagPadSpec
    from companion.vision.pads import pad_detector
    from tools import print_views, training_views

    det = pad_detector(spec)
    tags = isinstance(spec, AprilTagPadSpec)
    out: dict[str, Any] = {}
    sets = {
        "renderer": lambda i: training_views.random_view(900 + i, range_m=3.0 + 32.0 * (i % 33) / 32.0,
                                                         marker=spec),
        "printed": lambda i: print_views.printed_view(900 + i, printed),
    }
    decoys = {"renderer": lambda i: training_views.random_decoy_view(60_000 + i)[0],
              "printed": lambda i: print_views.printed_decoy_view(900 + i, _tag_ids())}
    for name, make in sets.items():
        tp = fp = common = common_hit = own = own_hit = 0
        cpu = []
        for i in range(n):
            img, tr = make(i)
            if name == "renderer":
                centre = tr.marker_centre_px
                semi = 0.5 * tr.intrinsics.fx_px * spec.outer_diameter_m / tr.range_m
                e = tr.outer_ellipse
                in_common = _board_clear(tr, spec) and e is not None and e.semi_minor_px >= 3.0
                in_own = (any(t.visible and t.min_side_px >= MIN_TAG_SIDE_PX
                              for t in training_views.tag_views(tr, spec))
                          if tags else bool(tr.marker_visible))
            else:
                centre, semi = tr.centre_px, tr.ref_semi_px
                in_common = tr.pad_inside and tr.ref_semi_minor_px >= 3.0
                in_own = (any(t.visible and t.min_side_px >= MIN_TAG_SIDE_PX for t in tr.tags) if tags
                          else tr.pad_inside and tr.ref_semi_minor_px >= 3.0)
            t0 = time.process_time()
            dets = [d for d in det.detect(img) if d.stage == "near" and d.verified]
            cpu.append(1e3 * (time.process_time() - t0))
            ok = [d for d in dets if _correct(d, centre, semi)]
            tp += len(ok)
            fp += len(dets) - len(ok)
            common += in_common
            common_hit += in_common and bool(ok)
            own += in_own
            own_hit += in_own and bool(ok)
        fp_decoy = sum(d.stage == "near" and d.verified
                       for i in range(n) for d in det.detect(decoys[name](i)))
        out[name] = {"views": n, "decoy_views": n, "precision": round(tp / max(1, tp + fp + fp_decoy), 4),
                     "false_on_pad_views": fp, "false_on_decoys": fp_decoy,
                     "recall_common_rule": round(common_hit / max(1, common), 4), "views_common_rule": common,
                     "recall_own_rule": round(own_hit / max(1, own), 4), "views_own_rule": own,
                     "cpu_ms_median": round(float(np.median(cpu)), 3)}
    return out


def plot(results: dict[str, Any], path: str | Path, title: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 7.5))
    ax1, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    colours = {"rings": "tab:blue", "apriltag": "tab:orange"}
    top = max(x["range_m"] for res in results.values() for x in res["approach"]["rows"])
    bins = np.arange(0.0, top + 2.0, 2.0)
    for name, res in results.items():
        rows = res["approach"]["rows"]
        r = np.array([x["range_m"] for x in rows])
        ax1.scatter(r, [x["cpu_ms_flight"] for x in rows], s=6, color=colours[name],
                    label=f"{name}: in flight")
        ax1.scatter(r, [x["cpu_ms_full"] for x in rows], s=6, color=colours[name], marker="x", alpha=0.4,
                    label=f"{name}: full frame, no prior")
        ok = np.array([x["ok_flight"] for x in rows], float)
        view = np.array([x["in_view"] for x in rows], bool)
        idx = np.digitize(r, bins)
        frac = [ok[(idx == k) & view].mean() if np.any((idx == k) & view) else np.nan
                for k in range(1, len(bins))]
        ax2.step(bins[:-1], frac, where="post", color=colours[name],
                 label=f"{name} (first at {res['approach']['flight']['first_detection_m']} m)")
    ax1.set_ylabel("detector CPU per frame (ms, one core)")
    ax1.set_yscale("log")
    ax1.legend(fontsize=8, ncol=2)
    ax1.grid(True, which="both", alpha=0.3)
    ax1.invert_xaxis()
    ax2.set_xlabel("range camera -> pad centre (m): the Sim A approach, right to left")
    ax2.set_ylabel("frames detected (pad in view), 2 m bins")
    ax2.set_ylim(-0.02, 1.02)
    ax2.legend(fontsize=8)
    ax2.grid(True, alpha=0.3)
    ax2.invert_xaxis()
    fig.suptitle(title, fontsize=9)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    return p


def run(quick: bool = False, plot_path: str | Path | None = None, scenario: str = "sim_a_straight",
        seed: int = 1) -> dict[str, Any]:
    from companion.common.marker import load_marker, save_marker
    from tools.print_views import PrintedPad

    before = machine()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        frames, flight = record_approach(scenario, seed)
        pads = {"rings": load_marker(), "apriltag": load_marker(PAD_FILE)}
        results: dict[str, Any] = {}
        n = 40 if quick else 150
        for name, spec in pads.items():
            with tempfile.TemporaryDirectory() as d:
                png = Path(d) / "pad.png"
                save_marker(spec, png, dpi=50.0)           # printed as `companion marker --out pad.png`
                printed = PrintedPad.from_png(png.read_bytes(), spec)
            results[name] = {"approach": approach(frames, spec, flight["render_seed"], flight["ground_scale"],
                                                  every=3 if quick else 1),
                             "still": still_views(spec, n, printed)}
    finally:
        cv2.setNumThreads(threads)
    after = machine()
    out: dict[str, Any] = {
        "machine": f"{before['cpu_model']}, {before['cores']} cores",
        "loadavg_before": before["loadavg"], "loadavg_after": after["loadavg"],
        "approach": f"{scenario} seed {seed}, flown on the rings pad: {flight['outcome']}, "
                    f"{len(frames)} frames ({'every 3rd' if quick else 'all'} used)",
    }
    table = []
    for name, res in results.items():
        a, s = res["approach"], res["still"]
        for mode in ("flight", "full"):
            m = a[mode]
            key = f"{name} {'in flight (ROI prior)' if mode == 'flight' else 'full frame'}"
            out[f"{key}: cpu_ms median / p90"] = f"{m['cpu_ms_median']:.2f} / {m['cpu_ms_p90']:.2f}"
            out[f"{key}: first detection (m)"] = m["first_detection_m"]
            out[f"{key}: detected below 10 m"] = (f"{m['detected_below_10m']:.3f} of {m['frames_below_10m']}"
                                                  if m["detected_below_10m"] is not None else None)
            out[f"{key}: wrong detections"] = m["wrong_detections"]
        for vs in ("renderer", "printed"):
            v = s[vs]
            out[f"{name} {vs} views: precision"] = v["precision"]
            out[f"{name} {vs} views: recall (common rule / own rule)"] = (
                f"{v['recall_common_rule']:.3f} of {v['views_common_rule']} / "
                f"{v['recall_own_rule']:.3f} of {v['views_own_rule']}")
            out[f"{name} {vs} views: false detections (pad views / decoys)"] = (
                f"{v['false_on_pad_views']} / {v['false_on_decoys']} of {v['decoy_views']}")
        table.append(name)
    title = (f"rings vs AprilTag pad (1.40 m boards): {out['approach']}\n{out['machine']}, load average "
             f"{before['loadavg']} before, {after['loadavg']} after")
    if plot_path is not None:
        out["plot"] = str(plot(results, plot_path, title))
    out["figures"] = {name: {"approach": {k: v for k, v in res["approach"].items() if k != "rows"},
                             "still": res["still"]} for name, res in results.items()}
    _print_table(results)
    return out


def _print_table(results: dict[str, Any]) -> None:
    names = list(results)
    lines = [("", *names)]
    for mode, label in (("flight", "in flight"), ("full", "full frame")):
        lines.append((f"cpu ms/frame median ({label})",
                      *(f"{results[n]['approach'][mode]['cpu_ms_median']:.2f}" for n in names)))
        lines.append((f"cpu ms/frame p90 ({label})",
                      *(f"{results[n]['approach'][mode]['cpu_ms_p90']:.2f}" for n in names)))
        lines.append((f"first detection m ({label})",
                      *(str(results[n]["approach"][mode]["first_detection_m"]) for n in names)))
        lines.append((f"detected below 10 m ({label})",
                      *(f"{results[n]['approach'][mode]['detected_below_10m']:.3f}" for n in names)))
    for vs in ("renderer", "printed"):
        lines.append((f"precision ({vs} views)",
                      *(f"{results[n]['still'][vs]['precision']:.3f}" for n in names)))
        lines.append((f"recall, common rule ({vs})",
                      *(f"{results[n]['still'][vs]['recall_common_rule']:.3f}" for n in names)))
        lines.append((f"recall, own rule ({vs})",
                      *(f"{results[n]['still'][vs]['recall_own_rule']:.3f}" for n in names)))
    w = max(len(x[0]) for x in lines)
    for row in lines:
        print(f"  {row[0]:<{w}}  " + "  ".join(f"{c:>10}" for c in row[1:]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.pad_bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="every 3rd frame of the approach, 40 still views")
    ap.add_argument("--plot", metavar="PNG", default="bench-out/pad_bench.png", help="where the plot goes")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    res = run(args.quick, args.plot)
    for k, v in res.items():
        if k != "figures":
            print(f"{k}: {v}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
