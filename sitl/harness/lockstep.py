"""Lockstep: the SITL and the companion's guidance on one simulated clock, in one process.

Real MAVLink bytes pass through in-memory datagram transports; the same ``SitlNode`` and ``Guidance``
code runs over UDP in real time, on the same run loop (``companion.runloop``): here its pacer steps the
simulation one physics tick. Deterministic for a given scenario and seed.
"""

from __future__ import annotations

import gc
import math
import os
import random
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.common.clock import SimClock
from companion.common.lens import CameraIntrinsics as CameraModel
from companion.common.trace import TraceRow
from companion.guidance import Guidance, GuidanceConfig, make_guidance
from companion.link.mavlink_link import MavlinkLink
from companion.mission.modes import MissionMode
from companion.runloop import Every, FlightEnd, Tick, mission_end, run_loop
from sitl.dynamics.contact import ContactStatus
from sitl.harness.faults import CompanionStalls, FaultyTransport, LinkFaults, stalled_step
from sitl.mavlink.transport import MemoryTransport
from sitl.node import SitlNode
from sitl.scenario import Scenario, in_window
from sitl.simulation import PHYSICS_RATE_HZ, Simulation
from sitl.truth import trace_row
from sitl.types import ContactEvent

TRACE_EVERY = PHYSICS_RATE_HZ // 50   # truth trace at 50 Hz
SETTLE_AFTER_TOUCHDOWN_S = 1.5


class MergedTransport:
    """The companion's one socket sees both the autopilot and the platform radio (as on UDP 14540)."""

    def __init__(self, api: MemoryTransport, radio: MemoryTransport) -> None:
        self.api, self.radio = api, radio

    def send(self, data: bytes) -> None:
        self.api.send(data)

    def recv(self) -> list[bytes]:
        return self.api.recv() + self.radio.recv()

    def close(self) -> None:
        self.api.close()
        self.radio.close()


@dataclass
class LandingRun:
    """Everything a report needs from one landing (lockstep or real time)."""

    scenario: Scenario
    seed: int
    guidance: Guidance
    controller_kind: str
    contact_events: list[ContactEvent] = field(default_factory=list)
    trace: list[TraceRow] = field(default_factory=list)
    end: FlightEnd | None = None
    end_t_s: float = math.nan
    wall_time_s: float = math.nan
    sim: Simulation | None = None

    @property
    def first_roof_event(self) -> ContactEvent | None:
        return next((e for e in self.contact_events if e.kind == "roof"), None)


class LockstepLanding:
    """Builds and steps one landing; ``run()`` returns the finished ``LandingRun``."""

    def __init__(self, scenario: Scenario, seed: int = 0, config: GuidanceConfig | None = None,
                 controller: str | None = None, vision: bool | None = None,
                 camera: CameraModel | None = None, land_at_s: float = 0.0) -> None:
        """vision: fly on the camera (True), on the platform's DGPS only (False), or as the scenario's
        ``[mission] vision`` says (None, the default). camera: the companion's camera model (a
        calibration, ``companion.camera.calibration.load_calibration``); None: the nominal pinhole of the
        scenario's ``[camera]`` (what a companion without a calibration assumes). land_at_s: the operator's
        land command at this sim time (0: before the first step); until then the guidance is idle and the
        SITL flies the scenario's start (an airborne start: PX4's velocity hold)."""
        self.land_at_s = float(land_at_s)
        self.clock = SimClock()
        self.sim = Simulation(scenario, seed=seed, controller=controller)
        if vision is None:
            vision = scenario.mission.vision
        if not (vision and scenario.mission.vision):
            # DGPS only: fly without the camera payload (no gimbal device to step, no component on the link)
            self.sim.has_camera = False
        api_sitl, api_comp = MemoryTransport.pair()
        radio_sitl, radio_comp = MemoryTransport.pair()
        fl = scenario.faults
        self.link_faults: tuple[FaultyTransport, FaultyTransport] | None = None
        sitl_side: Any = api_sitl
        comp_side: Any = api_comp
        if fl.link_faulty:
            # the companion <-> autopilot link misbehaves both ways (seeded: still deterministic)
            lf = LinkFaults(fl.link_loss, fl.link_latency_s, fl.link_jitter_s, fl.link_duplicate)
            sitl_side = FaultyTransport(api_sitl, lf, lambda: self.sim.t_s, random.Random(f"link-up:{seed}"))
            comp_side = FaultyTransport(api_comp, lf, lambda: self.sim.t_s, random.Random(f"link-dn:{seed}"))
            self.link_faults = (sitl_side, comp_side)
        self.node = SitlNode(self.sim, api=sitl_side, radio=radio_sitl)
        self.link = MavlinkLink(MergedTransport(comp_side, radio_comp), platform_sysid=self.node.radio_sysid)
        self.config = config or GuidanceConfig()
        self.vision = bool(vision) and scenario.mission.vision
        if self.vision and self.sim.has_camera:
            from companion.camera.capture import Capture, FrameQueueSource
            from companion.vision.pipeline import VisionConfig
            from sitl.camera.model import CameraIntrinsics
            from sitl.camera.rig import CameraRig
            # the pad the SITL renders on the roof is the one the companion is configured for
            marker = scenario.mission.marker()
            queue = FrameQueueSource()
            self.capture = Capture(queue, clock=self.clock)
            # render in a child process when there is a second core (same frames, see CameraRig)
            worker = "process" if (os.cpu_count() or 1) > 1 else "thread"
            self.node.attach_camera(CameraRig(lambda f: self._deliver_frame(queue, f),
                                              CameraIntrinsics.from_spec(scenario.camera), seed=seed,
                                              worker=worker, marker=marker))
            vis = VisionConfig(intrinsics=camera if camera is not None else scenario.camera.nominal,
                               marker=marker)
            self.guidance: Guidance = make_guidance(self.config, self.link, 0.0, capture=self.capture,
                                                    vision=vis)
        else:
            self.vision = False
            self.guidance = make_guidance(self.config, self.link, 0.0)
        self.run_data = LandingRun(scenario, seed, self.guidance, self.sim.controller_kind, sim=self.sim)
        self._guidance_every = max(1, int(round(PHYSICS_RATE_HZ / self.config.loop_rate_hz)))
        self._touchdown_t: float | None = None          # the first roof contact (truth)
        self.stalls: CompanionStalls | None = None      # [faults] companion_stall_*
        self._was_airborne = scenario.vehicle.airborne_start

    def _deliver_frame(self, queue: Any, frame: Any) -> None:
        """Camera faults: no frame in a stall window; a covered lens (dark, noisy) while occluded."""
        fl = self.sim.scenario.faults
        t = frame.exposure_mid_s
        if in_window(fl.camera_stall_s, t):
            return
        img = frame.image_bgr
        if in_window(fl.marker_occluded_s, t):
            img = np.clip(np.random.default_rng(int(t * 1e3)).normal(30.0, 4.0, img.shape), 0, 255
                          ).astype(np.uint8)
        queue.push(img, t)

    def _trace(self) -> None:
        self.run_data.trace.append(trace_row(self.sim, self.guidance.mode.name))

    def run(self) -> LandingRun:
        import time as _time
        # objects alive before the landing (earlier runs' traces and reports in a bench or a campaign
        # worker) are moved out of the cyclic collector's view for the run: its full passes otherwise
        # scan them over and over, and a landing flown after others ran up to 1.5x slower
        gc.freeze()
        try:
            return self._run(_time)
        finally:
            gc.unfreeze()

    def next_tick(self) -> Tick:
        """The run loop's pacer: one physics tick of the SITL, and the clock set to its time."""
        self.node.step()
        self.clock.set(self.sim.t_s)
        return Tick(self.sim.tick, self.clock.now())

    def _end(self, tick: Tick) -> FlightEnd | None:
        """The flight's end from the SITL's truth (contact), the mission's abort, or the duration."""
        sim, g = self.sim, self.guidance
        cs = sim.contact_status
        if cs is ContactStatus.AIRBORNE and not self._was_airborne and sim.state.position_ned_m[2] < -0.5:
            self._was_airborne = True          # a ground start counts as flying once 0.5 m up
        if cs is ContactStatus.CRASHED:
            return FlightEnd.CRASHED
        if cs is ContactStatus.ON_ROOF and self._touchdown_t is None:
            self._touchdown_t = sim.t_s
        if cs is ContactStatus.ON_GROUND and self._was_airborne:
            return FlightEnd.LANDED_OFF_ROOF
        if self._touchdown_t is not None and (sim.t_s - self._touchdown_t >= SETTLE_AFTER_TOUCHDOWN_S
                                              or (g.mode is MissionMode.ENDING and not sim.commander.armed)):
            return FlightEnd.TOUCHDOWN
        if mission_end(g.mode, g.fsm.time_in_mode_s(sim.t_s)) is FlightEnd.ABORTED:
            return FlightEnd.ABORTED
        if sim.t_s >= self.run_data.scenario.duration_s:
            return FlightEnd.TIMEOUT
        return None

    def _run(self, _time: Any) -> LandingRun:
        wall0 = _time.perf_counter()
        sim, g = self.sim, self.guidance
        step, self.stalls = stalled_step(g.step, sim.scenario.faults, self.run_data.seed,
                                         self.config.loop_rate_hz)
        tasks = [Every(self._guidance_every, step), Every(TRACE_EVERY, lambda t: self._trace())]
        if self.land_at_s <= 0.0:
            g.request_land()
        else:
            commanded = False

            def land_when_due(now_s: float) -> None:
                nonlocal commanded
                if not commanded and now_s >= self.land_at_s - 1e-9:
                    commanded = True
                    g.request_land()
            tasks.insert(0, Every(self._guidance_every, land_when_due))
        end = run_loop(self, tasks, self._end)
        self._trace()
        cam = getattr(self.node, "camera", None)
        if cam is not None:
            cam.close()              # its render thread or process
        self.run_data.contact_events = list(sim.contact.events)
        self.run_data.end = end
        self.run_data.end_t_s = sim.t_s
        self.run_data.wall_time_s = _time.perf_counter() - wall0
        return self.run_data
