"""Where the platform estimate comes from: its DGPS alone (here), or the camera fused with it
(``companion.guidance.vision_source``). The guidance loop reads a source through ``PlatformSource``."""

from __future__ import annotations

from typing import Any, Protocol

from companion.common.frames import ned_to_enu
from companion.estimation.platform_kf import FusionStatus, PlatformKalmanFilter, PlatformMeasurement
from companion.guidance.config import GuidanceConfig
from companion.guidance.records import GuidanceLog
from companion.link.protocol import GuidanceLink
from companion.mission.modes import MissionConfig, MissionMode, Transition

ACCEPTED = (FusionStatus.FUSED, FusionStatus.INITIALISED, FusionStatus.REINITIALISED)


class PlatformSource(Protocol):
    """kf: the filter planning, the mission logic and the gimbal predict from. last_update_s: when the
    estimate last took a measurement (None: never). vision: the vision pipeline (None: no camera).
    mission_config: the mission rules in force (the camera's, or the DGPS-only fallback's)."""

    last_update_s: float | None
    vision: Any

    @property
    def kf(self) -> PlatformKalmanFilter: ...

    @property
    def mission_config(self) -> MissionConfig: ...

    def sheds(self, now_s: float) -> bool:
        """True: the loop skips this tick (the CPU budget's degraded mode, ``companion.guidance.budget``)."""
        ...

    def ingest(self, now_s: float, link: GuidanceLink, mode: MissionMode) -> bool:
        """Take what arrived (fixes, frames); True when it should trigger a replan."""
        ...

    def mission_inputs(self, now_s: float, link: GuidanceLink, mode: MissionMode) -> dict[str, Any]:
        """More ``MissionInputs`` fields (vision: marker_verified, marker_last_seen_s)."""
        ...

    def on_transition(self, now_s: float, tr: Transition) -> None: ...

    def close(self) -> None: ...


class DgpsSource:
    """The platform from its DGPS (FOLLOW_TARGET fixes) alone."""

    vision = None

    def __init__(self, config: GuidanceConfig, log: GuidanceLog) -> None:
        self._kf = PlatformKalmanFilter(config.platform_kf)
        self._mission = config.mission
        self.log = log
        self.last_update_s: float | None = None

    @property
    def kf(self) -> PlatformKalmanFilter:
        return self._kf

    @property
    def mission_config(self) -> MissionConfig:
        return self._mission

    def sheds(self, now_s: float) -> bool:
        return False

    def ingest(self, now_s: float, link: GuidanceLink, mode: MissionMode) -> bool:
        new = False
        for fix in link.take_platform_fixes():
            m = PlatformMeasurement(fix.measured_at_s, ned_to_enu(fix.position_ned_m),
                                    ned_to_enu(fix.velocity_ned_m_s))
            if self._kf.update(m) in ACCEPTED:
                self.last_update_s = now_s
                new = True
                self.log.platform_updates_s.append(now_s)
        return new

    def mission_inputs(self, now_s: float, link: GuidanceLink, mode: MissionMode) -> dict[str, Any]:
        return {}

    def on_transition(self, now_s: float, tr: Transition) -> None:
        pass

    def close(self) -> None:
        pass
