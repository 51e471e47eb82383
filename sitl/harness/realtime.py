"""``sitl fly --realtime``: the SITL and the companion as two processes over UDP, wall clock.

Starts ``sitl run SCENARIO --truth-out FILE`` on free loopback ports, runs the same ``Guidance`` as
lockstep against the UDP link on a ``WallClock``, stops the SITL when the landing has ended and builds
the report from the SITL's ground truth and the companion's own log.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.common.clock import Clock, WallClock
from companion.common.lens import CameraIntrinsics as CameraModel
from companion.common.trace import TraceRow
from companion.guidance import Guidance, GuidanceConfig, make_guidance
from companion.link.mavlink_link import MavlinkLink
from companion.link.transport import UdpLink, connect
from companion.mission.modes import MissionMode
from companion.runloop import Every, FlightEnd, Tick, WallPacer, mission_end, run_loop
from sitl.harness.faults import stalled_step
from sitl.harness.lockstep import LandingRun
from sitl.harness.processes import free_tcp_port, free_udp_port, start_sitl, stop_process
from sitl.harness.report import build_report
from sitl.node import PLATFORM_SYSID
from sitl.scenario import Scenario
from sitl.types import ContactEvent

REALTIME_GRACE_S = 5.0      # a real-time run may last this much longer than the scenario before it times out


def pin_process(pid: int, cpus: set[int]) -> None:
    """Pin every thread of process ``pid`` (0: this one) to ``cpus``; threads it starts later inherit it
    (``os.sched_setaffinity`` on a pid sets that one thread only)."""
    import os
    pid = pid or os.getpid()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except ProcessLookupError:      # a thread that ended meanwhile
            pass


def _event(d: dict[str, Any]) -> ContactEvent:
    return ContactEvent(d["time_s"], d["kind"], tuple(d["relative_position_ned_m"]),
                        tuple(d["relative_velocity_ned_m_s"]), tuple(d["attitude_q"]),
                        dict(d.get("extra", {})))


def _start_link_proxy(scenario: Scenario, seed: int, listen_port: int, upstream_port: int,
                      sitl_api_port: int) -> Any:
    """The scenario's [faults] link_* keys in real time: ``sitl proxy`` as its own process between the
    companion (sends to ``listen_port``) and the SITL's API link (sends to ``upstream_port``); a process
    so that the companion's threads never delay its deliveries (GIL). Returns it once it forwards."""
    import subprocess
    import sys
    fl = scenario.faults
    cmd = [sys.executable, "-m", "sitl", "proxy", "--listen", f"127.0.0.1:{listen_port}",
           "--upstream", f"127.0.0.1:{upstream_port}", "--to", f"127.0.0.1:{sitl_api_port}",
           "--loss", repr(fl.link_loss), "--latency-ms", repr(fl.link_latency_s * 1e3),
           "--jitter-ms", repr(fl.link_jitter_s * 1e3), "--duplicate", repr(fl.link_duplicate),
           "--seed", str(seed)]
    proxy = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proxy.stdout is not None
    line = proxy.stdout.readline()
    if not line.startswith("proxy ready"):
        err = proxy.stderr.read() if proxy.poll() is not None and proxy.stderr else ""
        stop_process(proxy)
        raise RuntimeError(f"sitl proxy did not start: {line.strip()} {err.strip()}")
    return proxy


def _stop_link_proxy(proxy: Any) -> dict[str, Any]:
    """Stop the proxy (SIGTERM: it prints its counters as JSON) and return the counters."""
    proxy.terminate()
    try:
        out, _ = proxy.communicate(timeout=10.0)
    except Exception:  # noqa: BLE001 - a stuck proxy must not hide the landing's report
        proxy.kill()
        return {}
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    return dict(json.loads(lines[-1])) if lines else {}


def _realtime_vision_figures(g: Guidance, trace: list[TraceRow], capture: Any) -> dict[str, Any]:
    """The real-time vision run's capture figures, and the fused estimate's error against the SITL's
    truth while in LANDING: the companion's times mapped to sim time with the link's boot-clock offset
    (the truth trace carries no companion mode in real time)."""
    import bisect

    st = capture.stats
    out: dict[str, Any] = {"capture_frames": st.frames, "capture_dropped": st.dropped,
                           "capture_corrupt": st.corrupt, "capture_stalls": st.stalls}
    snap = g.link.snapshot
    if not trace or not snap.time_boot_ms:
        return out
    offset = g.link.position_time_s() - snap.time_boot_ms / 1000.0
    spans, start = [], None
    for tr in g.history:
        if tr.mode is MissionMode.LANDING and start is None:
            start = tr.t_s
        elif tr.mode is not MissionMode.LANDING and start is not None:
            spans.append((start, tr.t_s))
            start = None
    if start is not None:
        spans.append((start, math.inf))
    ts = [r.t_s for r in trace]
    errs = []
    for t, p_est, _ in g.log.platform_estimates:
        if not any(a <= t < b for a, b in spans):
            continue
        t_sim = t - offset
        i = bisect.bisect_left(ts, t_sim)
        if 0 < i < len(ts) and ts[i] - ts[i - 1] > 0:
            a, b = trace[i - 1], trace[i]
            w = (t_sim - ts[i - 1]) / (ts[i] - ts[i - 1])
            p_true = [pa + w * (pb - pa) for pa, pb in zip(a.platform_position_m, b.platform_position_m)]
            errs.append(math.dist(p_est, p_true) ** 2)
    out["estimate_error_rms_m"] = round(math.sqrt(sum(errs) / len(errs)), 4) if errs else None
    return out


def fly_realtime(scenario: Scenario, seed: int, config: GuidanceConfig, controller: str | None = None,
                 settle_s: float = 1.5, on_step: Callable[[Guidance, float], None] | None = None,
                 vision: bool = False, camera: CameraModel | None = None,
                 on_sitl: Callable[[int], None] | None = None,
                 on_guidance: Callable[[Guidance, Clock], None] | None = None) -> dict[str, Any]:
    """on_step(guidance, now_s): called after every guidance step (progress display). on_sitl(pid): called
    once the SITL process is ready (CPU placement: ``pin_process``); on_guidance(guidance, clock): called
    before the first step (measurement: the clock is the guidance's). vision: fly on the
    camera (scenarios with ``[mission] vision = true``): the SITL streams it as MJPEG over HTTP
    (``sitl run --camera-port``) and the companion reads it through ``cv2.VideoCapture`` (``sitl://``
    source, ``companion.camera.capture``), exactly as ``companion run`` with ``[camera] source``.
    camera: the companion's camera model (a calibration); None: the scenario camera's nominal pinhole."""
    truth_file = Path(tempfile.mkstemp(prefix="sitl_truth_", suffix=".json")[1])
    extra = ["--truth-out", str(truth_file)]
    if controller:
        extra += ["--controller", controller]
    vision = bool(vision) and scenario.mission.vision
    camera_port = free_tcp_port() if vision else None
    if camera_port is not None:
        extra += ["--camera-port", str(camera_port)]
        if scenario.mission.marker_file:
            extra += ["--marker", scenario.mission.marker_file]
    src = scenario.source if scenario.source != "<memory>" else scenario.name
    proxy = None
    transport: UdpLink | None = None
    if scenario.faults.link_faulty:     # the SITL sends to the proxy (the last --api-port wins)
        proxy_ports = (free_udp_port(), free_udp_port())
        extra += ["--api-port", str(proxy_ports[1])]
    else:
        # the companion's udpin socket is bound before the SITL starts and its port handed over: a port
        # picked free and bound later can be taken meanwhile (EADDRINUSE, seen once in a fresh clone)
        transport = UdpLink(("127.0.0.1", 0), None)
        extra += ["--api-port", str(transport.local_address[1])]
    try:
        proc, ports = start_sitl(src, seed, extra)
    except BaseException:
        if transport is not None:
            transport.close()
        raise
    if on_sitl is not None:
        try:
            on_sitl(proc.pid)
        except BaseException:
            stop_process(proc)
            raise
    if scenario.faults.link_faulty:     # the companion sends to the proxy, which forwards to the SITL
        try:
            proxy = _start_link_proxy(scenario, seed, *proxy_ports, ports["api_bind_port"])
        except BaseException:
            stop_process(proc)
            raise
        transport = connect(f"udpout:127.0.0.1:{proxy_ports[0]}")
    assert transport is not None
    clock = WallClock()
    link = MavlinkLink(transport, platform_sysid=PLATFORM_SYSID)
    capture = None
    if camera_port is not None:
        from companion.camera.capture import Capture, SourceOpenError, open_source
        try:
            capture = Capture(open_source(f"sitl://127.0.0.1:{camera_port}/stream.mjpg", timeout_s=10.0))
        except SourceOpenError:
            stop_process(proc)
            if proxy is not None:
                _stop_link_proxy(proxy)
            raise
    vis = None
    if capture is not None:
        from companion.vision.pipeline import VisionConfig
        vis = VisionConfig(intrinsics=camera if camera is not None else scenario.camera.nominal,
                           marker=scenario.mission.marker())   # the pad the SITL renders
    g = make_guidance(config, link, clock.now(), capture=capture, vision=vis, realtime=True, clock=clock)
    wall0 = time.perf_counter()
    t_start = clock.now()
    ended: list[tuple[float, FlightEnd]] = []

    def end(tick: Tick) -> FlightEnd | None:
        now = tick.now_s
        if not ended:
            e = mission_end(g.mode, g.fsm.time_in_mode_s(now))
            if e is not None:
                ended.append((now, e))
        elif now - ended[0][0] >= settle_s:
            return ended[0][1]
        if proc.poll() is not None:
            return FlightEnd.SITL_EXITED
        if now - t_start >= scenario.duration_s + REALTIME_GRACE_S:
            return ended[0][1] if ended else FlightEnd.TIMEOUT
        return None

    try:
        if on_guidance is not None:
            on_guidance(g, clock)
        step, _ = stalled_step(g.step, scenario.faults, seed, config.loop_rate_hz, block=clock.sleep_until)
        tasks = [Every(1, step)]
        if on_step is not None:
            tasks.append(Every(1, lambda now: on_step(g, now)))
        g.request_land()
        end_of_flight = run_loop(WallPacer(clock, 1.0 / config.loop_rate_hz, max_lag_s=math.inf), tasks, end)
        t_end = clock.now()
    finally:
        g.close()
        if capture is not None:
            capture.close()
        stop_process(proc)
        proxy_stats = _stop_link_proxy(proxy) if proxy is not None else None
    wall = time.perf_counter() - wall0
    truth = json.loads(truth_file.read_text()) if truth_file.stat().st_size else {}
    truth_file.unlink(missing_ok=True)
    events = [_event(e) for e in truth.get("contact_events", [])]
    status = truth.get("contact_status", "")
    if status == "crashed":
        end_of_flight = FlightEnd.CRASHED
    elif status == "on_ground" and not any(e.kind == "roof" for e in events) and events:
        end_of_flight = FlightEnd.LANDED_OFF_ROOF
    trace = [TraceRow.from_dict(r) for r in truth.get("trace", [])]
    run = LandingRun(scenario, seed, g, str(truth.get("controller", controller or "")), events, trace,
                     end_of_flight, float(truth.get("end_t_s", math.nan)), wall)
    rep = build_report(run)
    rep["mode"] = "realtime_udp"
    if capture is not None and "vision" in rep:
        rep["vision"].update(_realtime_vision_figures(g, trace, capture))
    budget = getattr(g.source, "budget", None)
    if budget is not None:      # the CPU budget's degraded mode (companion.guidance.budget)
        rep["budget"] = {"changes": [{"t_s": round(c.t_s - t_start, 3), "level": c.level, "why": c.why}
                                     for c in budget.changes],
                         "max_level": max((c.level for c in budget.changes), default=0),
                         "degraded_s": round(sum((b if math.isfinite(b) else t_end) - a
                                                 for a, b in budget.degraded_s), 3)}
    rep["autopilot_mode_changes"] = truth.get("mode_changes", [])
    if proxy_stats is not None:
        rep["link_proxy"] = proxy_stats
    return rep
