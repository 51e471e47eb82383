"""``make demo``: the landing as an operator does it — the SITL and the companion service as processes.

1. ``sitl run sim_a_straight`` (the autopilot and the platform, real time, UDP on free loopback ports);
2. ``companion run --config FILE`` (the service, a config written for those ports into the work dir);
3. ``companion mission land`` over the service's control socket, then ``companion mission status`` until
   the service is back to idle (progress on a terminal);
4. ``companion report LOG_DIR --plots DIR``: the landing report rebuilt from the flight's own logs, beside
   the SITL's ground truth of the same touchdown;
5. everything it started is stopped (also on Ctrl-C or a failure).

``--square`` first flies the old offboard square mission on ``sitl run hover`` (MAVLink link check).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.common.clock import WallClock
from companion.link.mavlink_link import MavlinkLink
from companion.link.transport import connect
from companion.runloop import Every, Tick, WallPacer, run_loop
from sitl.harness.processes import start_sitl, stop_process

SETPOINT_RATE_HZ = 50.0
POLL_PERIOD_S = 0.002


class DemoError(RuntimeError):
    pass


def min_jerk(
    p0: tuple[float, float, float], p1: tuple[float, float, float], duration_s: float, t_s: float
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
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

    def _run(self, end: Callable[[Tick], float | None], each: Callable[[float], None] | None) -> float:
        """Poll the link (and call ``each`` at the setpoint rate) on the run loop until ``end`` answers."""
        tasks = [Every(1, self.link.poll)]
        if each is not None:
            tasks.append(Every(max(1, round(1.0 / (SETPOINT_RATE_HZ * POLL_PERIOD_S))), each))
        return run_loop(WallPacer(self.clock, POLL_PERIOD_S), tasks, end)

    def spin(self, duration_s: float, each: Callable[[float], None] | None = None) -> None:
        t_end = self.clock.now() + duration_s
        self._run(lambda tick: tick.now_s if tick.now_s >= t_end else None, each)

    def command(self, what: str, send: Callable[[], None], command_id: int, retries: int = 3) -> None:
        """Send a command until COMMAND_ACK ACCEPTED (0.5 s timeout, ``retries`` tries, like MAVSDK)."""
        for _ in range(retries):
            n_before = len(self.link.acks)
            send()
            try:
                self.wait(
                    f"ack of {what}",
                    lambda n=n_before: any(  # type: ignore[misc]
                        c == command_id for _, c, _ in list(self.link.acks)[n:]
                    ),
                    0.5,
                )
            except DemoError:
                continue
            result = self.link.last_ack(command_id)
            if result == 0:
                return
            texts = "; ".join(t for _, t in list(self.link.statustexts)[-3:])
            raise DemoError(f"{what} refused (MAV_RESULT {result}): {texts}")
        raise DemoError(f"no COMMAND_ACK for {what}")

    def wait(
        self,
        what: str,
        cond: Callable[[], bool],
        timeout_s: float,
        each: Callable[[float], None] | None = None,
    ) -> float:
        """Seconds until ``cond()`` holds; DemoError after ``timeout_s``."""
        t0 = self.clock.now()

        def end(tick: Tick) -> float | None:
            if cond():
                return tick.now_s - t0
            return math.inf if tick.now_s - t0 >= timeout_s else None

        waited = self._run(end, each)
        if math.isinf(waited):
            raise DemoError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        return waited


def fly_square(
    link: MavlinkLink,
    side_m: float = 10.0,
    altitude_m: float = 5.0,
    leg_s: float = 5.0,
    log: Callable[[str], None] = print,
) -> dict[str, object]:
    pilot = Pilot(link, log=log)
    s = lambda: link.snapshot  # noqa: E731
    res: dict[str, object] = {}
    pilot.wait(
        "heartbeat, home and position",
        lambda: (
            s().home is not None
            and math.isfinite(s().position_ned_m[0])
            and s().heartbeat_rx_s == s().heartbeat_rx_s
        ),
        20.0,
    )
    link.request_message_interval(32, 50.0)  # LOCAL_POSITION_NED at 50 Hz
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

    corners = [
        (p_start[0], p_start[1], -altitude_m),
        (p_start[0] + side_m, p_start[1], -altitude_m),
        (p_start[0] + side_m, p_start[1] + side_m, -altitude_m),
        (p_start[0], p_start[1] + side_m, -altitude_m),
        (p_start[0], p_start[1], -altitude_m),
    ]
    state = {"leg": -1, "t0": 0.0}
    errors: list[float] = []
    corner_err: list[float] = []

    def send(now: float) -> None:
        p: tuple[float, ...]
        v: tuple[float, ...]
        a: tuple[float, ...]
        leg = state["leg"]
        if leg < 0:
            p, v, a = corners[0], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        else:
            p, v, a = min_jerk(corners[int(leg)], corners[int(leg) + 1], leg_s, now - state["t0"])
            pos = s().position_ned_m
            errors.append(math.dist(pos, p))
        link.send_setpoint(s().time_boot_ms, p, v, a)  # type: ignore[arg-type]

    pilot.spin(1.5, send)  # settle on the first corner (PX4 needs only one setpoint < COM_OF_LOSS_T old)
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


# ------------------------------------------------------------------------------------ the service demo
ROOT = Path(__file__).resolve().parent.parent


def cli(name: str) -> list[str]:
    """The console script from this interpreter's venv, else ``python -m name``."""
    exe = Path(sys.executable).parent / name
    return [str(exe)] if exe.exists() else [sys.executable, "-m", name]


def write_companion_config(
    path: Path,
    api_port: int,
    *,
    gcs_port: int | None = None,
    log_dir: Path | None = None,
    socket_path: Path | None = None,
) -> Path:
    """A companion config for a SITL whose API link sends to ``api_port`` (everything else default)."""
    log_dir = log_dir or path.parent / "logs"
    socket_path = socket_path or path.parent / "control.sock"
    gcs = f'gcs_url = "udpin:127.0.0.1:{gcs_port}"\n' if gcs_port else ""
    path.write_text(
        f"# written by sitl.demo for a `sitl run` on loopback\n[link]\n"
        f'autopilot_url = "udpin:127.0.0.1:{api_port}"\n{gcs}'
        f'[service]\ncontrol_socket = "{socket_path}"\nlog_dir = "{log_dir}"\n'
    )
    return path


@dataclass
class CompanionProcess:
    """``companion run`` as a child process; its stdout (the event log) goes to ``log_path``."""

    config: Path
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    _fh: Any = None

    def start(self, ready_timeout_s: float = 30.0) -> CompanionProcess:
        self._fh = self.log_path.open("ab")
        self.proc = subprocess.Popen(
            cli("companion") + ["run", "--config", str(self.config)],
            stdout=self._fh,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
        )
        proc, clock = self.proc, WallClock()
        t0 = clock.now()

        def connected(tick: Tick) -> bool | None:
            if proc.poll() is not None:
                raise DemoError(f"companion exited with {proc.returncode}:\n{self.output()[-2000:]}")
            st = self.status()
            if st is not None and st["link"]["connected"]:
                return True
            return False if tick.now_s - t0 >= ready_timeout_s else None

        if not run_loop(WallPacer(clock, 0.2), [], connected):
            raise DemoError(f"companion not connected to the autopilot after {ready_timeout_s:g} s:\n"
                            f"{self.output()[-2000:]}")
        return self

    def mission(self, action: str, *extra: str, timeout_s: float = 10.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            cli("companion") + ["mission", action, "--config", str(self.config), *extra],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            cwd=ROOT,
        )

    def status(self) -> dict[str, Any] | None:
        out = self.mission("status", "--json")
        if out.returncode != 0:
            return None
        return json.loads(out.stdout)

    def output(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait(self, timeout_s: float = 15.0) -> int:
        assert self.proc is not None
        try:
            return self.proc.wait(timeout=timeout_s)
        finally:
            if self._fh is not None:
                self._fh.close()
                self._fh = None

    def stop(self) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        return self.proc.returncode


def wait_for_flight_end(
    comp: CompanionProcess,
    timeout_s: float,
    on_status: Callable[[float, dict[str, Any]], None] | None = None,
    poll_s: float = 0.25,
) -> dict[str, Any]:
    """Poll the service's status until its flight has ended and it is idle again; returns the last status."""
    clock = WallClock()
    t0 = clock.now()
    seen_flight = [False]

    def ended(tick: Tick) -> dict[str, Any] | None:
        st = comp.status()
        if st is not None:
            if on_status is not None:
                on_status(tick.now_s - t0, st)
            if st["service"]["flight"]:
                seen_flight[0] = True
            elif seen_flight[0] and st["service"]["state"] == "idle":
                return st
        elif comp.proc is not None and comp.proc.poll() is not None:
            raise DemoError(f"companion exited with {comp.proc.returncode}:\n{comp.output()[-2000:]}")
        if tick.now_s - t0 >= timeout_s:
            raise DemoError(f"the landing did not end within {timeout_s:g} s")
        return None

    return run_loop(WallPacer(clock, poll_s), [], ended)


def truth_touchdown(truth: dict[str, Any]) -> dict[str, Any] | None:
    """The SITL's first roof contact in the report's terms (scenario frame), or None."""
    from companion.common.frames import ned_to_enu, quat_to_euler

    ev = next((e for e in truth.get("contact_events", []) if e["kind"] == "roof"), None) or next(
        iter(truth.get("contact_events", [])), None
    )
    if ev is None:
        return None
    rp, rv = (
        ned_to_enu(tuple(ev["relative_position_ned_m"])),
        ned_to_enu(tuple(ev["relative_velocity_ned_m_s"])),
    )
    roll, pitch, _ = quat_to_euler(tuple(ev["attitude_q"]))
    return {
        "time_s": round(ev["time_s"], 3),
        "kind": ev["kind"],
        "horizontal_error_m": round(math.hypot(rp[0], rp[1]), 4),
        "relative_position_m": [round(c, 4) for c in rp],
        "relative_velocity_m_s": [round(c, 4) for c in rv],
        "horizontal_relative_speed_m_s": round(math.hypot(rv[0], rv[1]), 4),
        "vertical_speed_m_s": round(rv[2], 4),
        "roll_deg": round(math.degrees(roll), 3),
        "pitch_deg": round(math.degrees(pitch), 3),
    }


@contextlib.contextmanager
def _stopping(*stoppers: Callable[[], object]) -> Iterator[None]:
    """Run every stopper on the way out, also on Ctrl-C and failures (SIGTERM becomes KeyboardInterrupt)."""
    old = signal.getsignal(signal.SIGTERM)

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    with contextlib.suppress(ValueError):  # not the main thread
        signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        for stop in stoppers:
            with contextlib.suppress(Exception):
                stop()
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGTERM, old)


def service_landing(
    workdir: Path,
    scenario: str = "sim_a_straight",
    seed: int = 1,
    timeout_s: float = 120.0,
    log: Callable[[str], None] = print,
    progress: bool = True,
) -> dict[str, Any]:
    """The demo proper: SITL + service processes, land via the CLI, report from the logs."""
    from companion.common.progress import ProgressLine, progress_text

    workdir.mkdir(parents=True, exist_ok=True)
    truth_file = workdir / "truth.json"
    proc, ports = start_sitl(scenario, seed, ["--truth-out", str(truth_file)])
    comp = CompanionProcess(
        write_companion_config(workdir / "companion.toml", ports["api_port"]), workdir / "companion.log"
    )
    res: dict[str, Any] = {"workdir": str(workdir), "scenario": scenario, "seed": seed}
    line = ProgressLine(sys.stderr if progress else open(os.devnull, "w"))  # noqa: SIM115
    with _stopping(comp.stop, lambda: stop_process(proc), line.done):
        log(
            f"started `sitl run {scenario}` (pid {proc.pid}); API link -> udp 127.0.0.1:{ports['api_port']}, "
            f"GCS link -> udp 127.0.0.1:{ports['gcs_port']}"
        )
        chk = subprocess.run(
            cli("companion") + ["config", "check", str(comp.config)], capture_output=True, text=True, cwd=ROOT
        )
        if chk.returncode != 0:
            raise DemoError(chk.stderr.strip())
        log(f"$ companion config check {comp.config}\n  {chk.stdout.strip()}")
        comp.start()
        assert comp.proc is not None
        log(
            f"started `companion run --config {comp.config}` (pid {comp.proc.pid}), "
            "connected to the autopilot"
        )
        out = comp.mission("land")
        if out.returncode != 0:
            raise DemoError(f"companion mission land: {out.stderr.strip()}")
        log(f"$ companion mission land\n  {out.stdout.strip()}")

        def show(t: float, st: dict[str, Any]) -> None:
            est = st["estimator"]
            line.update(
                t,
                progress_text(
                    t,
                    st["mode"],
                    est["distance_to_platform_m"],
                    est["height_above_roof_m"],
                    st["link"]["autopilot_mode"],
                ),
            )

        final = wait_for_flight_end(comp, timeout_s, show)
        line.done()
        res["final_status"] = {"mode": final["mode"], "state": final["service"]["state"]}
        log(
            f"service back to {final['mode']} ({final['service']['state']}); "
            "stopping the service and the SITL"
        )
        res["companion_exit"] = comp.stop()
        stop_process(proc)
    truth = json.loads(truth_file.read_text()) if truth_file.is_file() and truth_file.stat().st_size else {}
    res["truth_touchdown"] = truth_touchdown(truth)
    res["autopilot_mode_changes"] = truth.get("mode_changes", [])
    figs = workdir / "figs"
    rep = subprocess.run(
        cli("companion") + ["report", str(workdir / "logs"), "--plots", str(figs), "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    if rep.returncode != 0:
        raise DemoError(f"companion report: {rep.stderr.strip()}")
    res["report"] = json.loads(rep.stdout)
    res["plots_dir"] = str(figs)
    return res


def _print_landing(res: dict[str, Any]) -> None:
    rep = res["report"]
    td, tt = rep.get("touchdown") or {}, res.get("truth_touchdown") or {}
    print(f"\n$ companion report {res['workdir']}/logs --plots {res['plots_dir']}")
    print(f"landing report from the companion's logs (flight {rep.get('flight')}), beside the SITL's truth:")
    for k in ("outcome", "success", "time_to_touchdown_s", "time_optimal_bound_s"):
        print(f"  {k:32s} {rep.get(k)}")
    print(f"  {'touchdown':32s} {'companion logs':>16s} {'SITL truth':>12s}")
    for k in (
        "horizontal_error_m",
        "horizontal_relative_speed_m_s",
        "vertical_speed_m_s",
        "roll_deg",
        "pitch_deg",
    ):
        print(f"    {k:30s} {td.get(k)!s:>16s} {tt.get(k)!s:>12s}")
    print(f"  {'modes':32s} {' -> '.join(m['mode'] for m in rep.get('modes', []))}")
    print(f"  {'mpc solves (failed)':32s} {rep['mpc']['solves']} ({rep['mpc']['failed']})")
    print(
        f"  {'autopilot modes':32s} {' -> '.join(m['mode'] for m in res.get('autopilot_mode_changes', []))}"
    )
    print(f"\nplots: {res['plots_dir']} ({len(rep.get('plots', []))} figures)")
    print(f"logs:  {res['workdir']}/logs (.tlog: `mavlogdump.py FILE.tlog`; .jsonl: the companion's own log)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m sitl.demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--scenario", default="sim_a_straight", help="scenario of the landing (default sim_a_straight)"
    )
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workdir", default=None, help="where config, logs, plots go (default: a new temp dir)")
    ap.add_argument("--timeout", type=float, default=120.0, help="give the landing this long, s")
    ap.add_argument("--json", action="store_true", help="print the measurements as JSON only")
    ap.add_argument("--square", action="store_true", help="first fly the offboard square on `sitl run hover`")
    ap.add_argument("--no-landing", action="store_true", help="skip the landing (with --square)")
    ap.add_argument("--side", type=float, default=10.0, help="square side, m")
    ap.add_argument("--altitude", type=float, default=5.0, help="square altitude, m")
    ap.add_argument("--leg-time", type=float, default=5.0, help="square: time per leg, s")
    args = ap.parse_args(argv)
    log = (lambda _m: None) if args.json else (lambda m: print(m, flush=True))
    res: dict[str, Any] = {}
    try:
        if args.square:
            proc, ports = start_sitl("hover")
            log(f"started sitl (pid {proc.pid}), API link -> udp 127.0.0.1:{ports['api_port']}")
            with _stopping(lambda: stop_process(proc)):
                link = MavlinkLink(connect(f"udpin:127.0.0.1:{ports['api_port']}"))
                res["square"] = fly_square(link, args.side, args.altitude, args.leg_time, log)
            if not args.json:
                print("\nsquare mission, measured:")
                for k, v in res["square"].items():
                    print(f"  {k:24s} {v}")
        if not args.no_landing:
            workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="companion-demo-"))
            res["landing"] = service_landing(
                workdir, args.scenario, args.seed, args.timeout, log, progress=not args.json
            )
            if not args.json:
                _print_landing(res["landing"])
    except DemoError as e:
        print(f"demo failed: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("demo interrupted: stopped everything it started", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
