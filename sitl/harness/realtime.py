"""``sitl fly --realtime``: the SITL and the companion as two processes over UDP, wall clock.

Starts ``sitl run SCENARIO --truth-out FILE`` on free loopback ports, runs the same ``Guidance`` as
lockstep against the UDP link on a ``WallClock``, stops the SITL when the landing has ended and builds
the report from the SITL's ground truth and the companion's own log.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.clock import WallClock
from companion.guidance import Guidance, GuidanceConfig
from companion.link.mavlink_link import MavlinkLink
from companion.link.transport import connect
from companion.mission.modes import MissionMode
from sitl.demo import start_sitl, stop_process
from sitl.harness.lockstep import LandingRun, TraceRow
from sitl.harness.report import build_report
from sitl.node import PLATFORM_SYSID
from sitl.scenario import Scenario
from sitl.types import ContactEvent


def _event(d: dict[str, Any]) -> ContactEvent:
    return ContactEvent(d["time_s"], d["kind"], tuple(d["relative_position_ned_m"]),  # type: ignore[arg-type]
                        tuple(d["relative_velocity_ned_m_s"]), tuple(d["attitude_q"]),  # type: ignore[arg-type]
                        dict(d.get("extra", {})))


def fly_realtime(scenario: Scenario, seed: int, config: GuidanceConfig, controller: str | None = None,
                 settle_s: float = 1.5, on_step: Callable[[Guidance, float], None] | None = None
                 ) -> dict[str, Any]:
    """on_step(guidance, now_s): called after every guidance step (progress display)."""
    truth_file = Path(tempfile.mkstemp(prefix="sitl_truth_", suffix=".json")[1])
    extra = ["--truth-out", str(truth_file)]
    if controller:
        extra += ["--controller", controller]
    src = scenario.source if scenario.source != "<memory>" else scenario.name
    proc, ports = start_sitl(src, seed, extra)
    clock = WallClock()
    link = MavlinkLink(connect(f"udpin:127.0.0.1:{ports['api_port']}"), platform_sysid=PLATFORM_SYSID)
    g = Guidance(dataclasses.replace(config, plan_in_thread=True), link, t0_s=clock.now())
    wall0 = time.perf_counter()
    t_start = clock.now()
    end = "timeout"
    ended_at: float | None = None
    try:
        g.request_land()
        period = 1.0 / config.loop_rate_hz
        next_t = clock.now()
        while clock.now() - t_start < scenario.duration_s + 5.0:
            now = clock.now()
            g.step(now)
            if on_step is not None:
                on_step(g, now)
            if ended_at is None:
                if g.mode is MissionMode.ENDING:
                    ended_at, end = now, "touchdown"
                elif g.mode is MissionMode.ABORT and now - g.fsm.entered_at_s > 5.0:
                    ended_at, end = now, "aborted"
            elif now - ended_at >= settle_s:
                break
            if proc.poll() is not None:
                end = "sitl_exited"
                break
            next_t += period
            clock.sleep_until(next_t)
    finally:
        g.close()
        stop_process(proc)
    wall = time.perf_counter() - wall0
    truth = json.loads(truth_file.read_text()) if truth_file.stat().st_size else {}
    truth_file.unlink(missing_ok=True)
    events = [_event(e) for e in truth.get("contact_events", [])]
    status = truth.get("contact_status", "")
    if status == "crashed":
        end = "crashed"
    elif status == "on_ground" and not any(e.kind == "roof" for e in events) and events:
        end = "landed_on_ground"
    trace = [TraceRow(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in r.items()})
             for r in truth.get("trace", [])]
    run = LandingRun(scenario, seed, g, str(truth.get("controller", controller or "")), events, trace, end,
                     float(truth.get("end_t_s", math.nan)), wall)
    rep = build_report(run)
    rep["mode"] = "realtime_udp"
    rep["autopilot_mode_changes"] = truth.get("mode_changes", [])
    return rep
