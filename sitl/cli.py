"""``sitl`` command line: run the PX4-style SITL in real time over UDP."""

from __future__ import annotations

import argparse
import sys

from companion.configio import ConfigError


def _run(args: argparse.Namespace) -> int:
    from sitl.runtime import UdpPorts, serve
    from sitl.scenario import load_scenario

    sc = load_scenario(args.scenario)
    ports = UdpPorts(host=args.host, api_bind_port=args.api_bind_port, api_port=args.api_port,
                     gcs_bind_port=args.gcs_bind_port, gcs_port=args.gcs_port,
                     platform_bind_port=args.platform_bind_port, remote_host=args.remote_host)
    return serve(sc, args.seed, ports, controller=args.controller, duration_s=args.duration,
                 truth_out=args.truth_out)


def _fly(args: argparse.Namespace) -> int:
    import json

    from companion.guidance import GuidanceConfig, GuidanceKind
    from sitl.scenario import load_scenario

    sc = load_scenario(args.scenario)
    cfg = GuidanceConfig(kind=GuidanceKind(args.guidance))
    if args.realtime:
        from sitl.harness.realtime import fly_realtime
        report = fly_realtime(sc, args.seed, cfg, controller=args.controller)
        run = None
    else:
        from sitl.harness.lockstep import LockstepLanding
        from sitl.harness.report import build_report
        run = LockstepLanding(sc, seed=args.seed, config=cfg, controller=args.controller,
                              vision=args.vision).run()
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
            from sitl.harness.plots import write_plots
            files = write_plots(run, args.plots)
            print(f"plots: {len(files)} figures in {args.plots}", file=sys.stderr)
    return 0 if report.get("success") else 3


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
                   help="address the MAVLink sockets bind to (default loopback)")
    r.add_argument("--remote-host", default="127.0.0.1",
                   help="address telemetry is sent to (default loopback)")
    r.add_argument("--api-bind-port", type=int, default=14580)
    r.add_argument("--api-port", type=int, default=14540, help="where the API link sends (MAVSDK/companion)")
    r.add_argument("--gcs-bind-port", type=int, default=18570)
    r.add_argument("--gcs-port", type=int, default=14550, help="where the GCS link sends (QGC/MAVProxy)")
    r.add_argument("--platform-bind-port", type=int, default=0, help="platform radio socket (0: ephemeral)")
    r.add_argument("--duration", type=float, default=None, help="stop after this many seconds of sim time")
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
    f.add_argument("--guidance", choices=("mpc", "mpc_fixed_h", "baseline"), default="mpc",
                   help="mpc: variable sampling time (default); mpc_fixed_h: the same planner with a fixed "
                        "sampling time; baseline: PX4/ArduPilot-style precision landing")
    f.add_argument("--controller", choices=("indi", "pid"), default=None,
                   help="override the scenario's [autopilot] controller")
    f.add_argument("--vision", action="store_true",
                   help="EXPERIMENTAL (vision issue in progress): fly on the gimbaled camera, detector and "
                        "vision-DGPS fusion, lockstep only; default: the platform's DGPS only")
    f.set_defaults(func=_fly)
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
