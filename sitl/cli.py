"""``sitl`` command line: run the PX4-style SITL in real time over UDP."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

from companion.common.configio import ConfigError

if TYPE_CHECKING:
    from companion.common.lens import CameraIntrinsics as CameraModel
    from companion.guidance import Guidance
    from sitl.scenario import Scenario


def _run(args: argparse.Namespace) -> int:
    from sitl.runtime import UdpPorts, serve
    from sitl.scenario import load_scenario, with_marker

    sc = load_scenario(args.scenario)
    if args.marker:
        sc = with_marker(sc, args.marker)
    key = None
    if args.signing_key:
        from companion.common.signing_key import load_key
        key = load_key(args.signing_key)        # SigningKeyError is a ConfigError: exit 2, one line
    ports = UdpPorts(host=args.host, api_bind_port=args.api_bind_port, api_port=args.api_port,
                     gcs_bind_port=args.gcs_bind_port, gcs_port=args.gcs_port,
                     platform_bind_port=args.platform_bind_port, remote_host=args.remote_host)
    return serve(sc, args.seed, ports, controller=args.controller, duration_s=args.duration,
                 truth_out=args.truth_out, signing_key=key, camera_port=args.camera_port)


def _fly(args: argparse.Namespace) -> int:
    import json

    from sitl.harness.companion_config import load_guidance_file
    from sitl.scenario import load_scenario, with_marker

    sc = load_scenario(args.scenario)
    if args.marker:
        sc = with_marker(sc, args.marker)
    cfg = load_guidance_file(args.config, args.guidance).guidance    # ConfigError: exit 2, one line
    camera = _companion_camera(args.camera_calibration, sc) if args.camera_calibration else None
    if args.realtime:
        from sitl.harness.realtime import fly_realtime
        on_step, done = _progress_on_tty()
        try:
            report = fly_realtime(sc, args.seed, cfg, controller=args.controller, on_step=on_step,
                                  vision=bool(args.vision), camera=camera)
        finally:
            done()
        run = None
    else:
        from sitl.harness.lockstep import LockstepLanding
        from sitl.harness.report import build_report
        run = LockstepLanding(sc, seed=args.seed, config=cfg, controller=args.controller,
                              vision=args.vision, camera=camera).run()
        report = build_report(run)
    text = json.dumps(report, indent=2)
    if args.report:
        with open(args.report, "w") as fh:
            fh.write(text + "\n")
    print(text)
    if args.plots:
        if run is None:
            print("sitl: --plots is only available in lockstep runs", file=sys.stderr)
        else:
            from companion.reporting.plots import write_plots
            files = write_plots(run, args.plots)
            print(f"plots: {len(files)} figures in {args.plots}", file=sys.stderr)
    return 0 if report.get("success") else 3


def _companion_camera(path: str, sc: Scenario) -> CameraModel:
    """The companion's camera from a calibration file, for the scenario's camera (same image size)."""
    from companion.camera.calibration import load_calibration

    cam = load_calibration(path)
    if (cam.width_px, cam.height_px) != (sc.camera.width_px, sc.camera.height_px):
        raise ConfigError(path, "image_width", f"the scenario camera's image size {sc.camera.width_px}x"
                          f"{sc.camera.height_px} ({sc.source} [camera])", f"{cam.width_px}x{cam.height_px}")
    return cam


def _camera_calibration(args: argparse.Namespace) -> int:
    from companion.camera.calibration import describe, write_calibration
    from sitl.scenario import load_scenario

    sc = load_scenario(args.scenario)
    cam = sc.camera.lens()
    out = write_calibration(args.out, cam, args.format, camera_name=f"sitl_{sc.name}")
    print(f"wrote {out}: {args.format} calibration of {sc.name}'s camera ({describe(cam)})")
    return 0


def _campaign(args: argparse.Namespace) -> int:
    import json

    from sitl.harness.campaign import CampaignError, replay, run_campaign, tty_progress
    from sitl.scenario import load_scenario

    sc = load_scenario(args.scenario)           # validates the file (and its [campaign] table) first
    if args.replay is not None:
        rep = replay(args.scenario, args.replay, vision=args.vision, config=args.config)
        print(json.dumps(rep, indent=2))
        return 0 if rep.get("success") else 3
    out = args.out or f"campaign-{sc.name}-{args.seed}"
    try:
        res = run_campaign(args.scenario, args.runs, args.seed, out, workers=args.workers,
                           ray_address=args.ray, vision=args.vision, plots=not args.no_plots,
                           progress=tty_progress(), config=args.config)
    except CampaignError as e:
        print(f"sitl: {e}", file=sys.stderr)
        return 2
    print(json.dumps(res.summary, indent=2))
    print(f"results: {out}/runs.jsonl, summary: {out}/summary.json", file=sys.stderr)
    return 0 if res.summary["goals_met"] else 3


def _proxy(args: argparse.Namespace) -> int:
    import json
    import signal
    import threading

    from sitl.harness.faults import LinkFaults
    from sitl.harness.udp_proxy import ProxyConfig, UdpFaultProxy

    try:
        faults = LinkFaults(loss=args.loss, latency_s=args.latency_ms / 1000.0,
                            jitter_s=args.jitter_ms / 1000.0, duplicate=args.duplicate,
                            reorder=args.reorder, reorder_s=args.reorder_ms / 1000.0)
    except ValueError as e:
        print(f"sitl proxy: {e}", file=sys.stderr)
        return 2
    up = faults if args.direction in ("both", "up") else LinkFaults()
    down = faults if args.direction in ("both", "down") else LinkFaults()
    # the autopilot-facing socket: loopback for a loopback autopilot (local by default), else any interface
    local = args.to[0] == "localhost" or args.to[0].startswith("127.")
    cfg = ProxyConfig(listen=args.listen, target=args.to, up=up, down=down, seed=args.seed,
                      upstream_bind=args.upstream or ("127.0.0.1" if local else "0.0.0.0", 0),
                      peer=args.companion)
    stop = threading.Event()

    def _stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    proxy = UdpFaultProxy(cfg).start()
    la, ua = proxy.listen_address, proxy.upstream_address
    print(f"proxy ready: companion -> udp {la[0]}:{la[1]} -> (faults {args.direction}) -> "
          f"{args.to[0]}:{args.to[1]} from udp {ua[0]}:{ua[1]} (point `sitl run --api-port {ua[1]}` here); "
          f"loss {faults.loss:g} latency {args.latency_ms:g} ms jitter {args.jitter_ms:g} ms reorder "
          f"{faults.reorder:g} duplicate {faults.duplicate:g} seed {args.seed}", flush=True)
    try:
        stop.wait(args.duration)          # None: until SIGINT/SIGTERM
    finally:
        proxy.stop()
    print(json.dumps(proxy.stats_dict()), flush=True)
    return 0


def _address(text: str) -> tuple[str, int]:
    from sitl.harness.udp_proxy import parse_address
    try:
        return parse_address(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _progress_on_tty() -> tuple[Callable[[Guidance, float], None] | None, Callable[[], None]]:
    """`sitl fly --realtime` on a terminal: one progress line (mode, distance to the platform) on stderr,
    drawn after each guidance step. Returns (on_step callback or None, done)."""
    import math

    from companion.common.progress import ProgressLine, progress_text

    line = ProgressLine(sys.stderr)
    if not line.enabled:
        return None, line.done

    def on_step(g: Guidance, now_s: float) -> None:
        est = g.log.platform_estimates[-1] if g.log.platform_estimates else None
        veh = g.vehicle_enu()
        d = h = None
        if est is not None and veh is not None:
            d = math.hypot(veh[0][0] - est[1][0], veh[0][1] - est[1][1])
            h = veh[0][2] - est[1][2]
        line.update(now_s, progress_text(now_s, g.mode.value, d, h, g.link.snapshot.flight_mode))
    return on_step, line.done


CONFIG_HELP = ("the companion's config (companion.toml) whose guidance keys to fly, validated as "
               "`companion run` validates it (default: the shipped config/companion.toml, which flies the "
               "tuned defaults); the report judges the scenario's [limits], not the file's")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="real-time SITL with MAVLink on UDP, until Ctrl-C",
                       description="Run a scenario in real time. Like PX4 SITL instance 0: the API link "
                                   "binds 14580 and sends to 14540 (MAVSDK, the companion), the GCS link "
                                   "binds 18570 and sends to 14550 (QGroundControl, MAVProxy).")
    r.add_argument("scenario", help="scenario file or name in config/scenarios (e.g. hover, sim_a_straight)")
    r.add_argument("--seed", type=int, default=0, help="seed of every random process (default 0)")
    r.add_argument("--controller", choices=("indi", "pid"), default=None,
                   help="override the scenario's [autopilot] controller")
    r.add_argument("--host", default="127.0.0.1",
                   help="address the MAVLink sockets bind to (default loopback; 0.0.0.0 opens them to "
                        "the network, e.g. a companion on Ethernet: use --signing-key then)")
    r.add_argument("--remote-host", default="127.0.0.1",
                   help="address telemetry is sent to (default loopback)")
    r.add_argument("--api-bind-port", type=int, default=14580)
    r.add_argument("--api-port", type=int, default=14540, help="where the API link sends (MAVSDK/companion)")
    r.add_argument("--gcs-bind-port", type=int, default=18570)
    r.add_argument("--gcs-port", type=int, default=14550, help="where the GCS link sends (QGC/MAVProxy)")
    r.add_argument("--platform-bind-port", type=int, default=0, help="platform radio socket (0: ephemeral)")
    r.add_argument("--duration", type=float, default=None, help="stop after this many seconds of sim time")
    r.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing: 32 raw bytes or 64 hex characters in an owner-only file "
                        "(chmod 600); every link signs, unsigned or wrongly signed input is refused "
                        "(except PX4's allow-list: HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION)")
    r.add_argument("--camera-port", type=int, default=None, metavar="PORT",
                   help="stream the gimbal camera (scenarios with [mission] vision = true) as MJPEG over "
                        "HTTP on this TCP port (0: any free port), advertised with VIDEO_STREAM_INFORMATION; "
                        "the companion reads it with [camera] source = sitl://HOST:PORT/stream.mjpg")
    r.add_argument("--marker", metavar="FILE", default=None,
                   help="the pad on the roof: a marker design file (config/marker.toml: rings, "
                        "config/marker_apriltag.toml: AprilTags); default: the scenario's [mission] "
                        "marker_file")
    r.add_argument("--truth-out", metavar="FILE", default=None,
                   help="on exit, write ground truth (contact events, 50 Hz trace) as JSON to FILE")
    r.set_defaults(func=_run)

    f = sub.add_parser(
        "fly", help="fly a whole landing and print its report",
        description="Fly one landing: the SITL and the companion guidance. By default lockstep in one "
                    "process (real MAVLink bytes through an in-memory transport, simulated clock, "
                    "deterministic); with --realtime as two processes over UDP on loopback in real time. "
                    "Prints the landing report (JSON, scenario frame). Exit status 0 when the landing "
                    "succeeded within the scenario's [limits], 3 otherwise, 2 on a config error.")
    f.add_argument("scenario", help="scenario file or name in config/scenarios (e.g. sim_a_straight)")
    f.add_argument("--seed", type=int, default=0, help="seed of every random process (default 0)")
    f.add_argument("--report", metavar="FILE", help="also write the report JSON to FILE")
    f.add_argument("--plots", metavar="DIR", help="write the paper-style PNG figures (Figs. 5-11) to DIR")
    f.add_argument("--realtime", action="store_true",
                   help="run `sitl run` and the companion as two processes over UDP, in real time")
    f.add_argument("--config", metavar="FILE", default=None, help=CONFIG_HELP)
    f.add_argument("--guidance", choices=("mpc", "mpc_fixed_h", "baseline"), default=None,
                   help="mpc: variable sampling time; mpc_fixed_h: the same planner with a fixed sampling "
                        "time; baseline: PX4/ArduPilot-style precision landing (default: the config's "
                        "[guidance] kind, mpc in the shipped one)")
    f.add_argument("--controller", choices=("indi", "pid"), default=None,
                   help="override the scenario's [autopilot] controller")
    f.add_argument("--marker", metavar="FILE", default=None,
                   help="the pad on the roof, which the companion is configured for too: a marker design "
                        "file (config/marker.toml: rings, config/marker_apriltag.toml: AprilTags); default: "
                        "the scenario's [mission] marker_file")
    vg = f.add_mutually_exclusive_group()
    vg.add_argument("--vision", dest="vision", action="store_const", const=True, default=None,
                    help="fly on the gimbaled camera, the two-stage detector and vision-DGPS fusion "
                         "(default: as the scenario's [mission] vision says in lockstep; with --realtime "
                         "only when given: the SITL streams the camera as MJPEG over HTTP, the companion "
                         "reads it with cv2.VideoCapture)")
    vg.add_argument("--dgps-only", dest="vision", action="store_const", const=False,
                    help="fly on the platform's DGPS only (the landing-guidance issue's setting)")
    f.add_argument("--camera-calibration", metavar="FILE", default=None,
                   help="give the companion this camera calibration (OpenCV or ROS YAML, e.g. from "
                        "`sitl camera-calibration`); default: the nominal pinhole of the scenario's "
                        "[camera] (width, height, hfov), no distortion")
    f.set_defaults(func=_fly)

    cc = sub.add_parser(
        "camera-calibration", help="write the scenario camera's true calibration (OpenCV or ROS YAML)",
        description="Write the calibration of the scenario's simulated camera ([camera]: size, focal "
                    "length, principal point, lens distortion) as the file a real calibration would give "
                    "the companion: OpenCV FileStorage YAML (default) or ROS camera_info YAML. Use it as "
                    "`sitl fly --camera-calibration FILE` or the companion's [camera] calibration_file.")
    cc.add_argument("scenario", help="scenario file or name in config/scenarios (e.g. sim_a_wide_lens)")
    cc.add_argument("--out", required=True, metavar="FILE", help="the calibration file to write")
    cc.add_argument("--format", choices=("opencv", "ros"), default="opencv",
                    help="opencv: %%YAML:1.0 with !!opencv-matrix (default); ros: camera_info YAML")
    cc.set_defaults(func=_camera_calibration)

    x = sub.add_parser(
        "proxy", help="UDP fault proxy between the companion and the autopilot (real-time link faults)",
        description="Forward MAVLink datagrams between the companion (which sends to --listen) and the "
                    "autopilot's API port (--to), losing, delaying, reordering and duplicating them as the "
                    "scenario's [faults] link_* keys do in lockstep (one seeded generator per direction). "
                    "The companion's address is the last source seen on --listen. Datagrams reaching the "
                    "upstream socket from another source (the platform radio) pass unfaulted. Prints one "
                    "'proxy ready' line, and the counters as JSON on exit (SIGINT/SIGTERM or --duration).")
    x.add_argument("--listen", type=_address, required=True, metavar="HOST:PORT",
                   help="where the companion sends (e.g. its autopilot_url = udpout:HOST:PORT)")
    x.add_argument("--to", type=_address, required=True, metavar="HOST:PORT",
                   help="the autopilot's API link (sitl run --api-bind-port, default 14580)")
    x.add_argument("--upstream", type=_address, default=None, metavar="HOST:PORT",
                   help="bind the autopilot-facing socket here (default: an ephemeral port); give the "
                        "SITL this port as --api-port so its first datagrams and the platform radio's "
                        "reach the proxy")
    x.add_argument("--companion", type=_address, default=None, metavar="HOST:PORT",
                   help="send to this companion address until it has sent something (a udpin companion)")
    x.add_argument("--loss", type=float, default=0.0, help="probability a datagram is lost (each way)")
    x.add_argument("--latency-ms", type=float, default=0.0, help="one-way added latency, ms")
    x.add_argument("--jitter-ms", type=float, default=0.0,
                   help="uniform extra latency in [0, J] ms (reorders datagrams)")
    x.add_argument("--reorder", type=float, default=0.0,
                   help="probability a datagram is held back by --reorder-ms (later ones overtake it)")
    x.add_argument("--reorder-ms", type=float, default=20.0, help="hold-back of --reorder, ms (default 20)")
    x.add_argument("--duplicate", type=float, default=0.0, help="probability a datagram arrives twice")
    x.add_argument("--direction", choices=("both", "up", "down"), default="both",
                   help="fault both ways (default), only companion -> autopilot (up) or only back (down)")
    x.add_argument("--seed", type=int, default=0, help="seed of the fault generators (default 0)")
    x.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    x.set_defaults(func=_proxy)

    c = sub.add_parser(
        "campaign", help="Monte Carlo campaign of lockstep landings with summary statistics and plots",
        description="Fly N randomised variants of a scenario (its [campaign] ranges), each a lockstep "
                    "landing with seed SEED + i, in local worker processes or on a Ray cluster. Results "
                    "stream to OUT/runs.jsonl (an interrupted campaign resumes), statistics to "
                    "OUT/summary.json (success rate with a Wilson 95 %% interval, the feasible runs' "
                    "landings and the infeasible runs' safe aborts, touchdown-error percentiles, time over "
                    "the time-optimal bound, failures by cause with seeds), plots to OUT/*.png. --replay "
                    "SEED flies one run again and prints its full report. Exit status 0 when every "
                    "feasible run landed within the limits and every infeasible one aborted, 3 "
                    "otherwise, 2 on a config error.")
    c.add_argument("scenario", help="scenario file or name in config/scenarios (e.g. campaign_ab)")
    c.add_argument("--runs", type=int, default=100, help="number of runs (default 100)")
    c.add_argument("--seed", type=int, default=0, help="seed of the first run (default 0)")
    c.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPU count)")
    c.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="run on Ray: 'local' starts a private instance, else a cluster address "
                        "(needs the 'campaign' extra: pip install -e '.[campaign]')")
    c.add_argument("--out", metavar="DIR", default=None, help="output directory (default campaign-NAME-SEED)")
    c.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    c.add_argument("--vision", action="store_true", help="fly each run on the camera (much slower)")
    c.add_argument("--replay", type=int, metavar="SEED", default=None,
                   help="fly the run with this seed again and print its landing report")
    c.add_argument("--config", metavar="FILE", default=None,
                   help=CONFIG_HELP + "; OUT/campaign.json records the file and its SHA-256, and a resume "
                        "with another config is refused")
    c.set_defaults(func=_campaign)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as e:
        print(f"sitl: config error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"sitl: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
