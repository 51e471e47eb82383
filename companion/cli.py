"""``companion`` command line: the service (``run``), the mission CLI (``mission``), config checking,
flight reports from the logs, marker printing, offline detection and camera calibration (``camera``).

Exit codes: 0 ok; 1 the service refused the command (or an I/O error); 2 a config or usage error;
3 no service reachable on the control socket; 4 (``report``) the logs hold no usable flight.
"""

from __future__ import annotations

import argparse
import sys

from companion.common.configio import ConfigError


def _marker(args: argparse.Namespace) -> int:
    from companion.common.marker import AprilTagPadSpec, load_marker, save_marker

    spec = load_marker(args.marker)
    out = save_marker(spec, args.out, dpi=args.dpi)
    if isinstance(spec, AprilTagPadSpec):
        what = "AprilTag " + spec.dictionary + " tags " + ", ".join(
            f"{t.id} ({t.size_m:.3g} m)" for t in spec.tags)
    else:
        what = f"outer ring {spec.outer_diameter_m:.2f} m"
    print(f"wrote {out}: marker '{spec.name}', board {spec.board_size_m:.2f} m, {what} "
          "(print at 100 % scale)")
    return 0


def _detect(args: argparse.Namespace) -> int:
    from companion.common.marker import load_marker
    from companion.vision.detect_cli import detect_files

    marker = load_marker(args.marker) if args.marker else None
    return int(detect_files(args.images, json=args.json, marker=marker, hfov_deg=args.hfov))


EXIT_REFUSED, EXIT_CONFIG, EXIT_NO_SERVICE, EXIT_NO_FLIGHT = 1, 2, 3, 4


def _camera_check(args: argparse.Namespace) -> int:
    from companion.camera.calibration import describe, load_calibration

    print(f"{args.file}: ok ({describe(load_calibration(args.file))})")
    return 0


def _camera_calibrate(args: argparse.Namespace) -> int:
    import cv2

    from companion.camera.calibrate import CalibrateError, calibrate, parse_board
    from companion.camera.calibration import describe, write_calibration

    try:
        board = parse_board(args.board)
    except ValueError as e:
        print(f"companion: {e}", file=sys.stderr)
        return EXIT_CONFIG
    views = [(path, cv2.imread(path, cv2.IMREAD_COLOR)) for path in args.images]
    try:
        res = calibrate(views, board, args.square_m, args.model)
    except CalibrateError as e:
        print(f"companion: calibration failed: {e}", file=sys.stderr)
        return EXIT_REFUSED
    for name, why in res.views_rejected:
        print(f"{name}: not used ({why})", file=sys.stderr)
    out = write_calibration(args.out, res.intrinsics, args.format)
    print(f"wrote {out}: {describe(res.intrinsics)}; rms reprojection error {res.rms_reprojection_px:.3f} px "
          f"over {len(res.views_used)} views")
    return 0


def _run(args: argparse.Namespace) -> int:
    from companion.appconfig import load_app_config
    from companion.service.runner import main_run

    return main_run(load_app_config(args.config))


def _socket_path(args: argparse.Namespace) -> str:
    if args.socket:
        return str(args.socket)
    if args.config:
        from companion.appconfig import load_app_config

        return str(load_app_config(args.config).service.control_socket)
    from companion.appconfig import default_socket_path

    return str(default_socket_path())


def _mission(args: argparse.Namespace) -> int:
    import json

    from companion.link.control import ControlSocketError, ServiceUnavailable, request
    from companion.service.protocol import ProtocolError, decode_response, encode_request, format_status

    path = _socket_path(args)
    try:
        resp = decode_response(request(path, encode_request(args.action), timeout_s=args.timeout))
    except ServiceUnavailable as e:
        print(f"companion: {e}", file=sys.stderr)
        return EXIT_NO_SERVICE
    except (ControlSocketError, ProtocolError) as e:
        print(f"companion: {e}", file=sys.stderr)
        return EXIT_REFUSED
    if args.json:
        print(
            json.dumps(
                resp.get("status", resp) if args.action == "status" and resp.get("ok") else resp, indent=2
            )
        )
    elif resp.get("ok"):
        if args.action == "status":
            print(format_status(resp["status"]))
        else:
            print(resp.get("message", "ok"))
    if not resp.get("ok"):
        print(f"companion: {args.action} refused: {resp.get('error')}", file=sys.stderr)
        return EXIT_REFUSED
    return 0


def _config_check(args: argparse.Namespace) -> int:
    from companion.appconfig import load_app_config

    cfg = load_app_config(args.file)
    g = cfg.guidance
    print(
        f"{args.file}: ok (autopilot {cfg.link.autopilot_url}, guidance {g.kind.value}, camera "
        f"{cfg.camera.source or 'disabled'}, control socket {cfg.service.control_socket}, logs "
        f"{cfg.service.log_dir})"
    )
    print(f"camera model: {cfg.camera.describe_intrinsics()}")
    from companion.guidance.vehicle_spec import describe

    for line in describe(g.vehicle, g.touchdown_attitude_deg, g.derived):
        print(f"derived: {line}")
    return 0


def _report(args: argparse.Namespace) -> int:
    import json

    from companion.reporting.logs import NoFlightError, load_flight
    from companion.reporting.report import build_log_report, print_summary

    try:
        flight = load_flight(args.log_dir, args.flight)
    except NoFlightError as e:
        print(f"companion: {e}", file=sys.stderr)
        return EXIT_NO_FLIGHT
    rep = build_log_report(flight)
    if args.plots:
        from companion.reporting.plots import write_plots

        files = write_plots(flight.as_run(), args.plots)
        rep["plots"] = [str(f) for f in files]
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print_summary(rep)
        if args.plots:
            print(f"plots: {len(rep['plots'])} figures in {args.plots}")
    return 0 if rep.get("success") else 3 if args.strict else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion", description="Moving-platform landing companion app")
    sub = p.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser(
        "marker",
        help="write the landing marker to scale for printing",
        description="Write the landing pad (config/marker.toml: rings; config/marker_apriltag.toml: "
        "AprilTags) to scale: PDF as vector art (the page is the board), PNG with its DPI recorded.",
    )
    m.add_argument("--out", required=True, help="output file, .pdf or .png")
    m.add_argument("--marker", "--config", dest="marker", default=None, metavar="FILE",
                   help="marker design TOML (default config/marker.toml)")
    m.add_argument("--dpi", type=float, default=150.0, help="PNG resolution (default 150)")
    m.set_defaults(func=_marker)
    d = sub.add_parser(
        "detect",
        help="run the marker detector on image files",
        description="Run the pad's detector on image files and print each detection: for the rings "
        "marker the two-stage detector (vehicle far away, ellipse marker close, CNN verification), for "
        "an AprilTag pad cv2.aruco with the pad's pose from the tag corners.",
    )
    d.add_argument("images", nargs="+", help="image files (anything cv2.imread reads)")
    d.add_argument("--json", action="store_true", help="one JSON object per image")
    d.add_argument("--marker", default=None, metavar="FILE",
                   help="marker design TOML: which pad to detect (default config/marker.toml)")
    d.add_argument("--hfov", type=float, default=60.0, metavar="DEG",
                   help="the camera's horizontal field of view for an AprilTag pad's pose (pinhole, "
                        "principal point at the centre, no distortion; default 60, the SITL camera)")
    d.set_defaults(func=_detect)

    cam = sub.add_parser("camera",
                         help="camera calibration files: check one, or calibrate from chessboard views")
    camsub = cam.add_subparsers(dest="camera_cmd", required=True)
    cchk = camsub.add_parser(
        "check", help="validate a calibration file (OpenCV or ROS YAML) and print its camera model",
        description="Read a camera calibration file as [camera] calibration_file does and print the model "
        "(exit 0), or the file, the key and what was expected (exit 2).")
    cchk.add_argument("file")
    cchk.set_defaults(func=_camera_check)
    ccal = camsub.add_parser(
        "calibrate", help="calibrate the camera from chessboard images (cv2.calibrateCamera)",
        description="Find a chessboard in each image (cv2.findChessboardCorners, sub-pixel refined), fit the "
        "pinhole and the lens distortion (cv2.calibrateCamera) and write the calibration file for [camera] "
        "calibration_file. Images without the board are listed and skipped; at least 3 usable views are "
        "needed (10-20 views covering the image corners give a calibration that holds at the edges). "
        "Exit 0 written, 1 too few usable views, 2 usage error.")
    ccal.add_argument("images", nargs="+", help="chessboard images (anything cv2.imread reads), one size")
    ccal.add_argument("--board", default="9x6",
                      help="INNER corners COLSxROWS (default 9x6: a 10x7 squares board)")
    ccal.add_argument("--square-m", type=float, default=0.025, help="square size, m (default 0.025)")
    ccal.add_argument("--model", choices=("plumb_bob", "rational_polynomial"), default="plumb_bob",
                      help="plumb_bob: k1 k2 p1 p2 k3 (default); rational_polynomial: also k4 k5 k6")
    ccal.add_argument("--format", choices=("opencv", "ros"), default="opencv",
                      help="output file: OpenCV FileStorage YAML (default) or ROS camera_info YAML")
    ccal.add_argument("--out", required=True, help="the calibration file to write")
    ccal.set_defaults(func=_camera_calibrate)

    r = sub.add_parser(
        "run",
        help="run the companion service (systemd: Type=notify)",
        description="The long-running service: connects to the autopilot, waits for land / "
        "abort / hold commands (mission CLI or MAVLink), flies the landings, writes "
        "a .tlog and a .jsonl log per flight. SIGTERM holds the vehicle, then exits.",
    )
    r.add_argument("--config", required=True, help="companion config TOML (e.g. config/companion.toml)")
    r.set_defaults(func=_run)

    m2 = sub.add_parser(
        "mission",
        help="tell the running service to land, abort, hold, or show its status",
        description="Talk to `companion run` over its control socket. Exit status: 0 done, "
        "1 refused by the service, 2 config error, 3 no service.",
    )
    m2.add_argument("action", choices=("land", "abort", "hold", "status"))
    m2.add_argument("--json", action="store_true", help="print the service's JSON response")
    m2.add_argument("--config", default=None, help="the service's config (for its control socket path)")
    m2.add_argument("--socket", default=None, help="control socket path (overrides --config)")
    m2.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the answer (default 5)")
    m2.set_defaults(func=_mission)

    c = sub.add_parser("config", help="validate a companion config file")
    csub = c.add_subparsers(dest="config_cmd", required=True)
    ck = csub.add_parser(
        "check", help="validate FILE without starting (exit 0 ok, 2 with file: key: expected)"
    )
    ck.add_argument("file")
    ck.set_defaults(func=_config_check)

    rp = sub.add_parser(
        "report",
        help="rebuild the landing report (and figures) from a flight's logs",
        description="Rebuild the landing report from the .tlog and .jsonl a flight left in "
        "LOG_DIR (the newest flight unless --flight): touchdown figures from the "
        "companion's own telemetry, modes, MPC statistics; --plots writes the "
        "paper-style figures like `sitl fly --plots`.",
    )
    rp.add_argument("log_dir", metavar="LOG_DIR", help="the service's log directory (or one flight's .jsonl)")
    rp.add_argument("--flight", default=None, help="flight name (default: the newest in LOG_DIR)")
    rp.add_argument("--plots", metavar="DIR", default=None, help="write the PNG figures (Figs. 5-11) to DIR")
    rp.add_argument("--json", action="store_true", help="print the report as JSON")
    rp.add_argument("--strict", action="store_true", help="exit 3 unless the landing met the limits")
    rp.set_defaults(func=_report)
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
