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
    return serve(sc, args.seed, ports, controller=args.controller, duration_s=args.duration)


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
    r.set_defaults(func=_run)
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
