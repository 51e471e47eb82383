"""Setpoint shaping: the stream's rate, the off-roof floor, and the last check before a setpoint goes out
(finite and within the configured limits, or the last good position is held)."""

from __future__ import annotations

import math
from collections.abc import Callable

from companion.common.frames import enu_to_ned
from companion.guidance.config import GuidanceConfig
from companion.guidance.records import GuidanceLog, Setpoint, SetpointRecord
from companion.guidance.vehicle import VehicleState
from companion.link.protocol import GuidanceLink
from companion.mission.modes import MissionMode
from companion.mpc import PlatformPrediction

Flare = Callable[[float, Setpoint, MissionMode, "VehicleState | None"], Setpoint]
FLOOR_EVENT_GAP_S = 1.0     # the off-roof floor's event is logged again after this long inactive


def within_limits(sp: Setpoint, max_speed_m_s: float, max_accel_m_s2: float) -> bool:
    p, v, a = sp
    return (all(math.isfinite(x) for x in (*p, *v, *a)) and math.sqrt(sum(x * x for x in v)) <= max_speed_m_s
            and max(abs(x) for x in a) <= max_accel_m_s2)


class SetpointShaper:
    def __init__(self, config: GuidanceConfig, log: GuidanceLog) -> None:
        self.config = config
        self.log = log
        self._h = config.horizontal_axes
        self._last_sent_s = -math.inf
        self.last: Setpoint | None = None                # the last setpoint sent
        self.floor_active_s: list[float] = []            # when the off-roof floor lifted a setpoint

    def due(self, now_s: float) -> bool:
        """A setpoint is due at ``now_s`` (the loop runs faster than the setpoint stream): from half a loop
        period before its slot, so that a real-time tick that wakes a little earlier after its period than the
        last one did is not pushed to the next tick (the stream fell to ~35 Hz); on lockstep's exact ticks
        the same ticks as a slot-exact test."""
        c = self.config
        return now_s - self._last_sent_s >= 1.0 / c.setpoint_rate_hz - 0.5 / c.loop_rate_hz

    def off_roof_floor(self, now_s: float, sp: Setpoint, mode: MissionMode, veh: VehicleState | None,
                       prediction: Callable[[float], PlatformPrediction | None]) -> Setpoint:
        """SEARCHING / LANDING (MPC kinds): lift a setpoint below ``off_roof_floor_m`` above the touchdown
        point while the vehicle is away from the roof (``off_roof_floor_radius_m``): beside the platform,
        below the roof's level is its side or the ground."""
        c = self.config
        if (c.off_roof_floor_m <= 0.0 or not c.kind.plans or veh is None
                or mode not in (MissionMode.SEARCHING, MissionMode.LANDING)):
            return sp
        pred = prediction(now_s)
        if pred is None:
            return sp
        up = c.mpc.up_axis
        h = self._h
        pp, _ = pred.predict(now_s)
        pv = veh[0]
        d = math.hypot(pv[h[0]] - pp[h[0]], pv[h[1]] - pp[h[1]])
        r0, r1 = c.off_roof_floor_radius_m
        w = min(1.0, max(0.0, (d - r0) / (r1 - r0)))
        floor = float(pp[up]) + w * c.off_roof_floor_m
        p, v, a = sp
        if w <= 0.0 or not (p[up] < floor):
            return sp
        p, v, a = list(p), list(v), list(a)      # type: ignore[assignment]
        p[up], v[up], a[up] = floor, max(v[up], 0.0), max(a[up], 0.0)  # type: ignore[index]
        if not self.floor_active_s or now_s - self.floor_active_s[-1] > FLOOR_EVENT_GAP_S:
            self.log.event(now_s, f"off-roof floor: setpoint lifted to {w * c.off_roof_floor_m:.2f} m above "
                                  f"the roof ({d:.1f} m off it)")
        self.floor_active_s.append(now_s)
        return (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2])

    def stream(self, now_s: float, sp: Setpoint, link: GuidanceLink, mode: MissionMode,
               veh: VehicleState | None, prediction: Callable[[float], PlatformPrediction | None],
               flare: Flare) -> bool:
        """When a setpoint is due: the flare's transform (LANDING), the off-roof floor, then ``send``.
        True when a setpoint went out."""
        if self.due(now_s):
            sp = self.off_roof_floor(now_s, flare(now_s, sp, mode, veh), mode, veh, prediction)
            return self.send(now_s, sp, link)
        return False

    def send(self, now_s: float, sp: Setpoint, link: GuidanceLink) -> bool:
        """Send ``sp`` (ENU) as the autopilot's NED setpoint; one that is non-finite or out of limits is not
        sent: the last good position is held (zero velocity and acceleration), or nothing before the first.
        True when a setpoint went out."""
        c = self.config
        p, v, a = sp
        if not within_limits(sp, c.max_setpoint_speed_m_s, c.max_setpoint_accel_m_s2):
            if self.last is None:
                return False
            p, v, a = self.last[0], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
            self.log.event(now_s, "setpoint refused: non-finite or out of limits")
        self._last_sent_s = now_s
        self.last = (p, v, a)
        snap = link.snapshot
        if link.send_setpoint(snap.time_boot_ms, enu_to_ned(p), enu_to_ned(v), enu_to_ned(a)):
            self.log.setpoints.append(SetpointRecord(now_s, p, v, a))
            return True
        return False
