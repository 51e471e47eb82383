"""``make demo``: a short SITL mission over real UDP, two processes.

Starts ``sitl run hover`` as a subprocess, connects to its API link with the companion's MAVLink
adapter, arms, takes off (AUTO.TAKEOFF), flies an offboard square with position, velocity and
acceleration setpoints (minimum-jerk legs), lands (AUTO.LAND) and waits for the auto-disarm. Prints
what it measured. (Once the landing guidance exists, the demo flies Simulation A instead.)
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.clock import WallClock
from companion.link.mavlink_link import MavlinkLink
from companion.link.transport import connect

SETPOINT_RATE_HZ = 50.0


class DemoError(RuntimeError):
    pass


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_sitl(scenario: str = "hover", seed: int = 0, extra: list[str] | None = None,
               timeout_s: float = 30.0) -> tuple[subprocess.Popen[str], dict[str, int]]:
    """Start ``sitl run`` on free ports; returns the process and its ports once it says 'SITL ready'."""
    ports = {"api_bind_port": free_udp_port(), "api_port": free_udp_port(),
             "gcs_bind_port": free_udp_port(), "gcs_port": free_udp_port()}
    cmd = [sys.executable, "-m", "sitl", "run", scenario, "--seed", str(seed)]
    for k, v in ports.items():
        cmd += ["--" + k.replace("_", "-"), str(v)]
    cmd += extra or []
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    assert proc.stdout is not None
    while time.monotonic() - t0 < timeout_s:
        line = proc.stdout.readline()
        if line.startswith("SITL ready"):
            return proc, ports
        if proc.poll() is not None:
            err = proc.stderr.read() if proc.stderr else ""
            raise DemoError(f"sitl exited with {proc.returncode}: {err.strip()}")
    proc.kill()
    raise DemoError("sitl did not become ready")


def stop_process(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def min_jerk(p0: tuple[float, float, float], p1: tuple[float, float, float], duration_s: float,
             t_s: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Minimum-jerk rest-to-rest leg: position, velocity, acceleration at ``t_s`` (clamped)."""
    s = min(max(t_s / duration_s, 0.0), 1.0)
    f = 10 * s**3 - 15 * s**4 + 6 * s**5
    df = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s
    ddf = (60 * s - 180 * s**2 + 120 * s**3) / duration_s**2
    d = tuple(b - a for a, b in zip(p0, p1))
    return (tuple(a + f * c for a, c in zip(p0, d)), tuple(df * c for c in d), tuple(ddf * c for c in d))


@dataclass
class Pilot:
    """Blocking mission steps on top of the non-blocking link (demo and tests only)."""

    link: MavlinkLink
    clock: WallClock = field(default_factory=WallClock)
    log: Callable[[str], None] = print

    def spin(self, duration_s: float, each: Callable[[float], None] | None = None) -> None:
        t_end = self.clock.now() + duration_s
        next_sp = self.clock.now()
        while self.clock.now() < t_end:
            now = self.clock.now()
            self.link.poll(now)
            if each is not None and now >= next_sp:
                each(now)
                next_sp += 1.0 / SETPOINT_RATE_HZ
            time.sleep(0.002)

    def command(self, what: str, send: Callable[[], None], command_id: int, retries: int = 3) -> None:
        """Send a command until COMMAND_ACK ACCEPTED (0.5 s timeout, ``retries`` tries, like MAVSDK)."""
        for _ in range(retries):
            n_before = len(self.link.acks)
            send()
            try:
                self.wait(f"ack of {what}", lambda n=n_before: any(  # type: ignore[misc]
                    c == command_id for _, c, _ in list(self.link.acks)[n:]), 0.5)
            except DemoError:
                continue
            result = self.link.last_ack(command_id)
            if result == 0:
                return
            texts = "; ".join(t for _, t in list(self.link.statustexts)[-3:])
            raise DemoError(f"{what} refused (MAV_RESULT {result}): {texts}")
        raise DemoError(f"no COMMAND_ACK for {what}")

    def wait(self, what: str, cond: Callable[[], bool], timeout_s: float,
             each: Callable[[float], None] | None = None) -> float:
        t0 = self.clock.now()
        next_sp = t0
        while self.clock.now() - t0 < timeout_s:
            now = self.clock.now()
            self.link.poll(now)
            if cond():
                return now - t0
            if each is not None and now >= next_sp:
                each(now)
                next_sp += 1.0 / SETPOINT_RATE_HZ
            time.sleep(0.002)
        raise DemoError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def fly_square(link: MavlinkLink, side_m: float = 10.0, altitude_m: float = 5.0, leg_s: float = 5.0,
               log: Callable[[str], None] = print) -> dict[str, object]:
    pilot = Pilot(link, log=log)
    s = lambda: link.snapshot  # noqa: E731
    res: dict[str, object] = {}
    pilot.wait("heartbeat, home and position", lambda: s().home is not None and
               math.isfinite(s().position_ned_m[0]) and s().heartbeat_rx_s == s().heartbeat_rx_s, 20.0)
    link.request_message_interval(32, 50.0)   # LOCAL_POSITION_NED at 50 Hz
    log(f"connected: mode {s().flight_mode}, home {s().home}")
    pilot.command("arm", link.arm, 400)
    pilot.wait("armed", lambda: s().armed, 5.0)
    pilot.command("takeoff", lambda: link.takeoff(altitude_m), 22)
    t = pilot.wait("AUTO.TAKEOFF", lambda: s().flight_mode == "AUTO.TAKEOFF", 5.0)
    t += pilot.wait("takeoff altitude", lambda: -s().position_ned_m[2] > altitude_m - 0.3, 30.0)
    pilot.wait("AUTO.LOITER", lambda: s().flight_mode == "AUTO.LOITER", 15.0)
    res["takeoff_time_s"] = round(t, 2)
    p_start = s().position_ned_m
    log(f"took off in {t:.1f} s to {-p_start[2]:.2f} m, holding")

    corners = [(p_start[0], p_start[1], -altitude_m), (p_start[0] + side_m, p_start[1], -altitude_m),
               (p_start[0] + side_m, p_start[1] + side_m, -altitude_m),
               (p_start[0], p_start[1] + side_m, -altitude_m), (p_start[0], p_start[1], -altitude_m)]
    state = {"leg": -1, "t0": 0.0}
    errors: list[float] = []
    corner_err: list[float] = []

    def send(now: float) -> None:
        leg = state["leg"]
        if leg < 0:
            p, v, a = corners[0], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        else:
            p, v, a = min_jerk(corners[int(leg)], corners[int(leg) + 1], leg_s, now - state["t0"])
            pos = s().position_ned_m
            errors.append(math.dist(pos, p))
        link.send_setpoint(s().time_boot_ms, p, v, a)  # type: ignore[arg-type]

    pilot.spin(1.5, send)                       # PX4: setpoints for > 1 s before OFFBOARD
    pilot.command("OFFBOARD", lambda: link.set_mode("OFFBOARD"), 176)
    pilot.wait("OFFBOARD", lambda: s().flight_mode == "OFFBOARD", 5.0, send)
    for leg in range(4):
        state["leg"], state["t0"] = leg, pilot.clock.now()
        pilot.spin(leg_s + 1.0, send)
        corner_err.append(math.dist(s().position_ned_m, corners[leg + 1]))
        log(f"corner {leg + 1}: error {corner_err[-1]:.3f} m")
    res["square_side_m"] = side_m
    res["leg_time_s"] = leg_s
    res["tracking_error_rms_m"] = round(math.sqrt(sum(e * e for e in errors) / max(len(errors), 1)), 3)
    res["tracking_error_max_m"] = round(max(errors), 3)
    res["corner_error_max_m"] = round(max(corner_err), 3)
    pilot.command("land", link.land, 21)
    pilot.wait("AUTO.LAND", lambda: s().flight_mode == "AUTO.LAND", 5.0)
    t_land = pilot.wait("landed and disarmed", lambda: not s().armed, 60.0)
    res["land_time_s"] = round(t_land, 2)
    pos = s().position_ned_m
    res["landing_offset_m"] = round(math.hypot(pos[0] - p_start[0], pos[1] - p_start[1]), 3)
    res["setpoints_sent"] = link.stats.setpoints_sent
    res["mavlink_rx_messages"] = link.stats.rx_messages
    res["mavlink_rx_bad"] = link.stats.rx_bad
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.demo", description=__doc__)
    ap.add_argument("--side", type=float, default=10.0, help="square side, m")
    ap.add_argument("--altitude", type=float, default=5.0, help="flight altitude, m")
    ap.add_argument("--leg-time", type=float, default=5.0, help="time per leg, s")
    ap.add_argument("--json", action="store_true", help="print the measurements as JSON only")
    ap.add_argument("--landing", default="sim_a_straight",
                    help="after the square, land on this scenario over UDP ('' skips it)")
    ap.add_argument("--no-square", action="store_true", help="skip the square mission")
    ap.add_argument("--landing-realtime", action="store_true",
                    help="fly the landing as two processes over UDP in real time (default: lockstep, the "
                         "deterministic run; real time is still less accurate, see README)")
    args = ap.parse_args(argv)
    log = (lambda _m: None) if args.json else (lambda m: print(m, flush=True))
    res: dict[str, object] = {}
    if not args.no_square:
        proc, ports = start_sitl("hover")
        log(f"started sitl (pid {proc.pid}), API link -> udp 127.0.0.1:{ports['api_port']}")
        try:
            link = MavlinkLink(connect(f"udpin:127.0.0.1:{ports['api_port']}"))
            res = fly_square(link, args.side, args.altitude, args.leg_time, log)
        except DemoError as e:
            print(f"demo failed: {e}", file=sys.stderr)
            return 1
        finally:
            stop_process(proc)
        if not args.json:
            print("\nsquare mission, measured:")
            for k, v in res.items():
                print(f"  {k:24s} {v}")
    if args.landing:
        from companion.guidance import GuidanceConfig
        from sitl.harness.lockstep import LockstepLanding
        from sitl.harness.realtime import fly_realtime
        from sitl.harness.report import build_report
        from sitl.scenario import load_scenario
        how = ("`sitl run` + the companion guidance, two processes over UDP, real time"
               if args.landing_realtime else "SITL + companion in lockstep, real MAVLink bytes in memory")
        log(f"\nlanding on {args.landing}: {how} ...")
        sc = load_scenario(args.landing)
        rep = (fly_realtime(sc, 1, GuidanceConfig()) if args.landing_realtime
               else build_report(LockstepLanding(sc, seed=1).run()))
        res["landing"] = rep
        if not args.json:
            td = rep.get("touchdown") or {}
            mode = "real time over UDP" if args.landing_realtime else "lockstep"
            print(f"\nlanding report ({args.landing}, {mode}):")
            for k in ("outcome", "success", "time_to_touchdown_s", "time_optimal_bound_s"):
                print(f"  {k:32s} {rep.get(k)}")
            for k in ("horizontal_error_m", "horizontal_relative_speed_m_s", "vertical_speed_m_s", "roll_deg",
                      "pitch_deg"):
                print(f"  touchdown.{k:22s} {td.get(k)}")
            print(f"  {'modes':32s} {' -> '.join(m['mode'] for m in rep.get('modes', []))}")
            print(f"  {'mpc solves (failed)':32s} {rep['mpc']['solves']} ({rep['mpc']['failed']})")
            print(f"  {'mpc sampling time first/last':32s} {rep['mpc']['sampling_time_s']['first']} / "
                  f"{rep['mpc']['sampling_time_s']['last']} s")
            print("  full report: `sitl fly sim_a_straight --report report.json`; figures: "
                  "`sitl fly sim_a_straight --plots figs/`; over UDP: `sitl fly sim_a_straight --realtime`")
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
