"""``companion`` command line: marker printing and offline detection (the service arrives later)."""

from __future__ import annotations

import argparse
import sys

from companion.configio import ConfigError


def _marker(args: argparse.Namespace) -> int:
    from companion.vision.marker import load_marker, save_marker
    spec = load_marker(args.config)
    out = save_marker(spec, args.out, dpi=args.dpi)
    print(f"wrote {out}: marker '{spec.name}', board {spec.board_size_m:.2f} m, outer ring "
          f"{spec.outer_diameter_m:.2f} m (print at 100 % scale)")
    return 0


def _detect(args: argparse.Namespace) -> int:
    from companion.vision.detector import detect_files
    return int(detect_files(args.images, json=args.json))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion", description="Moving-platform landing companion app")
    sub = p.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("marker", help="write the landing marker to scale for printing",
                       description="Write the landing marker (config/marker.toml) to scale: PDF as vector "
                                   "art (the page is the marker board), PNG with its DPI recorded.")
    m.add_argument("--out", required=True, help="output file, .pdf or .png")
    m.add_argument("--config", default=None, help="marker design TOML (default config/marker.toml)")
    m.add_argument("--dpi", type=float, default=150.0, help="PNG resolution (default 150)")
    m.set_defaults(func=_marker)
    d = sub.add_parser("detect", help="run the marker detector on image files",
                       description="Run the two-stage detector (vehicle far away, ellipse marker close, CNN "
                                   "verification) on image files and print each detection.")
    d.add_argument("images", nargs="+", help="image files (anything cv2.imread reads)")
    d.add_argument("--json", action="store_true", help="one JSON object per image")
    d.set_defaults(func=_detect)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as e:
        print(f"companion: config error: {e}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as e:
        print(f"companion: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
