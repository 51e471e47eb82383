"""Decision layer: the landing guidance as a composition of parts, stepped by ``Guidance.step``.

``make_guidance`` builds one (DGPS only, or on a camera); ``GuidanceConfig`` holds its settings.
See docs/guidance.md.
"""

from companion.guidance.config import GuidanceConfig, GuidanceKind
from companion.guidance.factory import make_guidance
from companion.guidance.loop import Guidance
from companion.guidance.procedures import ABORT_LOITER_AFTER_S
from companion.guidance.records import GuidanceLog, PlanRecord, SetpointRecord

__all__ = ["ABORT_LOITER_AFTER_S", "Guidance", "GuidanceConfig", "GuidanceKind", "GuidanceLog", "PlanRecord",
           "SetpointRecord", "make_guidance"]
