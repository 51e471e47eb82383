"""``companion run``: the adapters around ``CompanionService`` — wall clock, UDP MAVLink with its tlog,
the control socket, systemd notification and signals. One thread; the loop runs at the guidance rate.

systemd: READY=1 once the control socket is bound and the autopilot link is open (the service accepts
commands from then on); WATCHDOG=1 from the loop (a stuck loop gets the service restarted); STATUS=
one line with the mission mode; STOPPING=1 on SIGTERM. Exit status 0 after a clean stop, 1 if the
control socket or the log directory cannot be set up.
"""

from __future__ import annotations

import math
import signal
import sys
from collections.abc import Callable
from typing import Any

from companion.appconfig import AppConfig
from companion.common.clock import Clock, WallClock, unix_time_s
from companion.guidance import Guidance, make_guidance
from companion.link import sdnotify
from companion.link.control import ControlServer, ControlSocketError
from companion.link.mavlink_link import MavlinkLink
from companion.link.signing import SigningConfig
from companion.link.tlog import TlogTransport
from companion.link.transport import connect
from companion.runloop import Every, WallPacer, run_loop
from companion.service.core import CompanionService
from companion.service.protocol import ProtocolError, encode_response, error, parse_request

STATUS_PERIOD_S = 1.0


def _signing(cfg: AppConfig, link_id: int) -> SigningConfig | None:
    key = cfg.link.signing_key
    return None if key is None else SigningConfig(key, link_id)


def link_factory(cfg: AppConfig) -> Callable[[], tuple[MavlinkLink, TlogTransport]]:
    lk = cfg.link

    def make() -> tuple[MavlinkLink, TlogTransport]:
        tlog = TlogTransport(connect(lk.autopilot_url))
        link = MavlinkLink(
            tlog,
            sysid=lk.autopilot_sysid,
            compid=lk.companion_compid,
            target=(lk.autopilot_sysid, lk.autopilot_compid),
            platform_sysid=lk.platform_sysid,
            signing=_signing(cfg, 0),
        )
        return link, tlog

    return make


def gcs_factory(cfg: AppConfig) -> Callable[[], MavlinkLink] | None:
    lk = cfg.link
    if not lk.gcs_url.strip():
        return None
    return lambda: MavlinkLink(
        connect(lk.gcs_url),
        sysid=lk.autopilot_sysid,
        compid=lk.companion_compid,
        target=(lk.autopilot_sysid, lk.autopilot_compid),
        platform_sysid=lk.platform_sysid,
        signing=_signing(cfg, 1),
    )


def guidance_factory(cfg: AppConfig, log: Callable[[str], None],
                     clock: Clock) -> Callable[[MavlinkLink, float], Guidance]:
    """DGPS-only ``Guidance``, or ``VisionGuidance`` on the configured camera (opened once, shared); on
    ``clock``, the service's."""
    import dataclasses

    gcfg = cfg.guidance
    if not cfg.camera.enabled:
        return lambda link, t: make_guidance(gcfg, link, t, realtime=True, clock=clock)

    from companion.camera.capture import Capture, open_source
    from companion.vision.pipeline import VisionConfig
    from companion.vision.tracker import GimbalTrackerConfig

    cam, gm = cfg.camera, cfg.gimbal
    capture = Capture(open_source(cam.source), stall_periods=cam.stall_periods, latency_s=cam.latency_s)
    vis = VisionConfig(
        marker=cfg.vision.marker,
        intrinsics=cam.intrinsics,          # the calibration (lens distortion included) or hfov's pinhole
        tracker=dataclasses.replace(
            GimbalTrackerConfig(),
            pitch_min_rad=math.radians(gm.pitch_min_deg),
            pitch_max_rad=math.radians(gm.pitch_max_deg),
            max_rate_rad_s=math.radians(gm.max_rate_deg_s),
        ),
    )
    log(f"camera {cam.source}: open ({cam.describe_intrinsics()}), pad '{cfg.vision.marker.name}' "
        f"({cfg.vision.marker.kind})")
    return lambda link, t: make_guidance(gcfg, link, t, capture=capture, vision=vis, realtime=True,
                                         clock=clock)


def _log(text: str) -> None:
    # one line per event; journald stamps it (stdout is a pipe under systemd: flush each line)
    print(text, flush=True)


def run_service(cfg: AppConfig, log: Callable[[str], None] = _log) -> int:
    clock = WallClock()
    unix0 = unix_time_s() - clock.now()
    stop_requests: list[int] = []

    def on_signal(signum: int, frame: Any) -> None:
        stop_requests.append(signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        cfg.service.log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        log(f"log directory {cfg.service.log_dir}: {e}")
        return 1
    try:
        server = ControlServer(cfg.service.control_socket, cfg.service.socket_mode)
    except (ControlSocketError, OSError) as e:
        log(f"control socket {cfg.service.control_socket}: {e}")
        return 1
    now = clock.now()
    svc = CompanionService(
        cfg,
        link_factory(cfg),
        guidance_factory=guidance_factory(cfg, log, clock),
        gcs_factory=gcs_factory(cfg),
        log=log,
        unix0_s=unix0,
        now_s=now,
    )
    log(
        f"companion ready: config {cfg.source}, autopilot {cfg.link.autopilot_url}, control socket "
        f"{cfg.service.control_socket}, logs {cfg.service.log_dir}, guidance {cfg.guidance.kind.value}, "
        f"camera {cfg.camera.source or 'disabled'}"
    )
    sdnotify.notify("READY=1\nSTATUS=idle")
    wd = sdnotify.watchdog_period_s() or cfg.service.watchdog_period_s
    last = {"watchdog": -math.inf, "status": -math.inf}
    last_mode = [""]
    handled_signals = [0]

    def handle_line(line: bytes) -> bytes:
        try:
            req = parse_request(line)
        except ProtocolError as e:
            return encode_response(error(None, str(e)))
        return encode_response(svc.handle(req, clock.now()))

    def signals(now: float) -> None:
        while handled_signals[0] < len(stop_requests):
            handled_signals[0] += 1
            if handled_signals[0] == 1:
                sdnotify.notify("STOPPING=1")
            svc.request_shutdown(now)

    def notify(now: float) -> None:
        if now - last["watchdog"] >= wd:
            last["watchdog"] = now
            sdnotify.notify("WATCHDOG=1")
        mode = svc.guidance.mode.value if svc.guidance is not None else "-"
        if mode != last_mode[0] or now - last["status"] >= 10 * STATUS_PERIOD_S:
            last_mode[0], last["status"] = mode, now
            sdnotify.notify(f"STATUS=service {svc.state.value}, mission {mode}, link "
                            f"{'up' if svc.link_up(now) else 'down'}")

    tasks = [Every(1, signals), Every(1, svc.step), Every(1, lambda now: server.poll(handle_line, now)),
             Every(1, notify)]
    try:
        run_loop(WallPacer(clock, 1.0 / cfg.guidance.loop_rate_hz), tasks,
                 lambda tick: True if svc.finished else None)
    finally:
        svc.close(clock.now())
        server.close()
    return 0


def main_run(cfg: AppConfig) -> int:
    try:
        return run_service(cfg)
    except KeyboardInterrupt:  # pragma: no cover - SIGINT is handled by the loop
        return 0
    finally:
        sys.stdout.flush()
