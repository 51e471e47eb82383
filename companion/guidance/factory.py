"""The one place that builds a guidance: DGPS only, or on a camera (vision fused with the DGPS)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from companion.guidance.config import GuidanceConfig
from companion.guidance.loop import Guidance
from companion.guidance.records import GuidanceLog
from companion.guidance.sources import DgpsSource
from companion.link.protocol import GuidanceLink

if TYPE_CHECKING:
    from companion.camera.capture import Capture
    from companion.common.clock import Clock
    from companion.estimation.fusion import FusionConfig
    from companion.vision.pipeline import VisionConfig


def make_guidance(config: GuidanceConfig, link: GuidanceLink, t0_s: float = 0.0, *,
                  capture: Capture | None = None, vision: VisionConfig | None = None,
                  fusion: FusionConfig | None = None, realtime: bool = False,
                  clock: Clock | None = None) -> Guidance:
    """A guidance over ``link``; with a ``capture`` it lands on the camera (the mission's vision rules).
    realtime: replans and detections run on worker threads (``plan_in_thread``) so that the setpoint stream
    never waits for them; lockstep solves inline (deterministic). clock (real time): the clock ``step`` is
    called with; the slots the loop is late for are then filled from the stream's own thread
    (``Guidance.fill_stream``)."""
    if realtime and not config.plan_in_thread:
        config = dataclasses.replace(config, plan_in_thread=True)
    log = GuidanceLog()
    if capture is not None:
        from companion.guidance.vision_source import VisionSource
        if not config.mission.use_vision:
            config = dataclasses.replace(config, mission=dataclasses.replace(config.mission, use_vision=True))
        vs = VisionSource(config, log, capture, vision=vision, fusion=fusion)
        g = Guidance(config, link, vs, log, t0_s)
        vs.attach_planner(g.replanner.planner)      # the degraded mode's fewer T_A searches
    else:
        g = Guidance(config, link, DgpsSource(config, log), log, t0_s)
    if realtime and clock is not None:
        g.fill_stream(clock)
    return g
