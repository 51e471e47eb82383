"""Setpoint shaping: the stream's rate, the off-roof floor, and the last check before a setpoint goes out
(finite and within the configured limits, or the last good position is held); velocity setpoints while
the link is irregular (``LinkRegularity``, ``VelocitySetpoints``); in real time, the slots the loop is late
for, filled from the stream's own thread (``SetpointShaper.fill``, ``StreamFiller``)."""

from __future__ import annotations

import math
import os
import sys
import threading
from collections.abc import Callable

from companion.common.clock import Clock
from companion.common.frames import enu_to_ned
from companion.guidance.config import GuidanceConfig
from companion.guidance.records import GuidanceLog, Setpoint, SetpointRecord
from companion.guidance.vehicle import VehicleState
from companion.link.protocol import GuidanceLink
from companion.mission.modes import MissionMode
from companion.mpc import PlatformPrediction

Flare = Callable[[float, Setpoint, MissionMode, "VehicleState | None"], Setpoint]
FLOOR_EVENT_GAP_S = 1.0     # the off-roof floor's event is logged again after this long inactive
MAX_CARRY_S = 0.2           # velocity setpoints: the vehicle's position carried at most this far to now
MAX_CORRECTION_M_S = 3.0    # velocity setpoints: the position error's correction at most this fast
MAX_LATE_GAP_S = 1.0        # a longer gap between setpoints is a stream starting again, not a late slot


def carried_forward(sp: Setpoint, dt_s: float) -> Setpoint:
    """``sp`` carried ``dt_s`` forward at its own acceleration: over a filled gap (<= ``fill_max_s``) the
    plans' jerk moves it by at most j dt^3 / 6 (4 mm at 10 m/s^3 and 0.13 s)."""
    p, v, a = sp
    return ((p[0] + dt_s * (v[0] + 0.5 * dt_s * a[0]), p[1] + dt_s * (v[1] + 0.5 * dt_s * a[1]),
             p[2] + dt_s * (v[2] + 0.5 * dt_s * a[2])),
            (v[0] + dt_s * a[0], v[1] + dt_s * a[1], v[2] + dt_s * a[2]), a)


def within_limits(sp: Setpoint, max_speed_m_s: float, max_accel_m_s2: float) -> bool:
    p, v, a = sp
    return (all(math.isfinite(x) for x in (*p, *v, *a)) and math.sqrt(sum(x * x for x in v)) <= max_speed_m_s
            and max(abs(x) for x in a) <= max_accel_m_s2)


class LinkRegularity:
    """Whether the setpoint link is irregular: late setpoints (``note_gap``) or a lossy link (``note_loss``)
    make it so for ``irregular_hold_s`` after the last sign, whatever the setpoint policy. Read by
    ``VelocitySetpoints`` (``irregular``) and by the planner's cautious replans (``Guidance``)."""

    def __init__(self, config: GuidanceConfig, log: GuidanceLog) -> None:
        self.config, self.log = config, log
        self._until_s = -math.inf              # irregular until then

    def irregular(self, now_s: float) -> bool:
        return now_s < self._until_s

    def note_gap(self, now_s: float, gap_s: float, streaming: bool) -> None:
        """A gap between two setpoints of a stream under way longer than ``irregular_gap_periods`` (and
        under ``MAX_LATE_GAP_S``: longer is a stream starting again, not a late one)."""
        c, b = self.config, self.config.budget
        if not streaming or not b.irregular_gap_periods / c.setpoint_rate_hz < gap_s <= MAX_LATE_GAP_S:
            return
        self._hold(now_s, f"the stream is irregular: {1e3 * gap_s:.0f} ms between two")

    def note_loss(self, now_s: float, loss_fraction: float) -> None:
        """A link losing more than ``irregular_loss_fraction`` of the autopilot's position stream loses
        setpoints too (``companion.link.loss``)."""
        if loss_fraction > self.config.budget.irregular_loss_fraction:
            self._hold(now_s, f"the link loses {100 * loss_fraction:.0f} % of the position stream")

    def _hold(self, now_s: float, why: str) -> None:
        b = self.config.budget
        if now_s >= self._until_s:
            what = "velocity setpoints" if b.velocity_setpoints == "irregular" else "link irregular"
            self.log.event(now_s, f"setpoints: {what} for {b.irregular_hold_s:g} s ({why})")
        self._until_s = now_s + b.irregular_hold_s


class VelocitySetpoints:
    """When the setpoints go out as velocity setpoints (the budget's ``velocity_setpoints``: always, never,
    or while the link is irregular, ``LinkRegularity``) and what they are (``setpoint``). PX4 holds the
    last setpoint until the next; a held velocity stays right where a held position falls behind a fast
    vehicle."""

    def __init__(self, config: GuidanceConfig, regularity: LinkRegularity) -> None:
        self.config, self.regularity = config, regularity

    def active(self, now_s: float) -> bool:
        pol = self.config.budget.velocity_setpoints
        return pol == "always" or (pol == "irregular" and self.regularity.irregular(now_s))

    def setpoint(self, now_s: float, sp: Setpoint, veh: VehicleState, position_time_s: float) -> Setpoint:
        """``sp`` for a velocity setpoint: its velocity plus ``velocity_gain_1_s`` times the plan's lead
        on the vehicle now (the plan carried back by ``setpoint_lead_s``, the vehicle's sample forward to
        now, at most ``MAX_CARRY_S``), the correction at most ``MAX_CORRECTION_M_S``."""
        p, v, a = sp
        pv, vv = veh
        dt = min(MAX_CARRY_S, max(0.0, now_s - position_time_s)) if math.isfinite(position_time_s) else 0.0
        k = self.config.budget.velocity_gain_1_s
        pp = carried_forward(sp, -self.config.setpoint_lead_s)[0]
        c = [k * (pp[i] - (pv[i] + vv[i] * dt)) for i in range(3)]
        n = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        f = MAX_CORRECTION_M_S / n if n > MAX_CORRECTION_M_S else 1.0
        return p, (v[0] + f * c[0], v[1] + f * c[1], v[2] + f * c[2]), a


class SetpointShaper:
    def __init__(self, config: GuidanceConfig, log: GuidanceLog) -> None:
        self.config = config
        self.log = log
        self._h = config.horizontal_axes
        self._last_sent_s = -math.inf
        self.last: Setpoint | None = None                # the last setpoint sent
        self.floor_active_s: list[float] = []            # when the off-roof floor lifted a setpoint
        # the loop's last setpoint (its time, the setpoint) while the stream is open: what ``fill`` carries
        # forward; the lock: ``fill`` runs on the stream's thread in real time
        self._made: tuple[float, Setpoint, bool] | None = None     # + sent as a velocity setpoint
        self._lock = threading.Lock()
        self.filled = 0                                  # slots filled by ``fill``
        self.regularity = LinkRegularity(config, log)
        self.velocity = VelocitySetpoints(config, self.regularity)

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
            return self.send(now_s, sp, link, veh)
        return False

    def send(self, now_s: float, sp: Setpoint, link: GuidanceLink, veh: VehicleState | None = None) -> bool:
        """Send ``sp`` (ENU) as the autopilot's NED setpoint (a velocity setpoint while ``velocity`` is active
        and the vehicle's state is known); one that is non-finite or out of limits is not sent:
        the last good position is held (zero velocity and acceleration), or nothing before the first.
        True when a setpoint went out."""
        c = self.config
        with self._lock:
            self.regularity.note_gap(now_s, now_s - self._last_sent_s, streaming=self._made is not None)
            self.regularity.note_loss(now_s, link.snapshot.position_loss_fraction)
            by_velocity = veh is not None and self.velocity.active(now_s)
            if by_velocity and veh is not None:
                sp = self.velocity.setpoint(now_s, sp, veh, link.position_time_s())
            if not within_limits(sp, c.max_setpoint_speed_m_s, c.max_setpoint_accel_m_s2):
                if self.last is None:
                    return False
                sp, by_velocity = (self.last[0], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), False
                self.log.event(now_s, "setpoint refused: non-finite or out of limits")
            self._made = (now_s, sp, by_velocity)
            return self._send(now_s, sp, link, filled=False, by_velocity=by_velocity)

    def _send(self, now_s: float, sp: Setpoint, link: GuidanceLink, filled: bool, by_velocity: bool) -> bool:
        self._last_sent_s = now_s
        self.last = sp
        p, v, a = sp
        pos = None if by_velocity else enu_to_ned(p)
        if link.send_setpoint(link.snapshot.time_boot_ms, pos, enu_to_ned(v), enu_to_ned(a)):
            self.log.setpoints.append(SetpointRecord(now_s, p, v, a, filled, by_velocity))
            return True
        return False

    def close_stream(self) -> None:
        """The loop stops streaming on purpose (ENDING, IDLE): nothing is filled after its last setpoint."""
        with self._lock:
            self._made = None

    def fill(self, now_s: float, link: GuidanceLink) -> float:
        """Real time, from the stream's thread: a slot the loop is ``fill_after_periods`` late for gets the
        loop's last setpoint carried forward to ``now_s`` (``carried_forward``), for ``fill_max_s`` after
        that setpoint at most (then the autopilot holds, and its offboard failsafe follows a loop that
        stays silent). Returns how long until the next slot could need filling, s."""
        b = self.config.budget
        period = 1.0 / self.config.setpoint_rate_hz
        with self._lock:
            made = self._made
            if made is None or b.fill_max_s <= 0.0:
                return period
            due_s = self._last_sent_s + b.fill_after_periods * period
            if now_s < due_s:
                return due_s - now_s
            age_s = now_s - made[0]
            if age_s > b.fill_max_s:
                return period
            self.regularity.note_gap(now_s, now_s - self._last_sent_s, streaming=True)
            sp = carried_forward(made[1], age_s)
            if not within_limits(sp, self.config.max_setpoint_speed_m_s, self.config.max_setpoint_accel_m_s2):
                return period
            if self._send(now_s, sp, link, filled=True, by_velocity=made[2]):
                self.filled += 1
            return b.fill_after_periods * period


class StreamFiller:
    """Real time: the setpoint stream's own thread (``SetpointShaper.fill``), so that a loop step stretched
    by a slow or shared CPU does not leave the autopilot holding a setpoint the vehicle flies past. It
    sleeps until the next slot could need filling; ``close`` stops it. On Linux it runs at the budget's
    ``stream_nice``: its work is tiny, but at a quarter of a core it waits behind the loop's and the
    workers' for the CPU."""

    def __init__(self, shaper: SetpointShaper, link: GuidanceLink, clock: Clock) -> None:
        self._shaper, self._link, self._clock = shaper, link, clock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="setpoints", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        self._prioritise()
        failed = False
        while not self._stop.is_set():
            try:
                wait_s = self._shaper.fill(self._clock.now(), self._link)
            except Exception as exc:   # a send error must not end the thread unseen (logged once)
                if not failed:
                    self._shaper.log.event(self._clock.now(), f"setpoint fill failed: {exc!r}")
                failed = True
                wait_s = 1.0 / self._shaper.config.setpoint_rate_hz
            self._stop.wait(max(wait_s, 1e-4))

    def _prioritise(self) -> None:
        nice = self._shaper.config.budget.stream_nice
        if not sys.platform.startswith("linux"):
            return
        tid = threading.get_native_id()
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) != nice:     # Linux: a thread's own nice value
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError as exc:
            self._shaper.log.event(self._clock.now(), f"setpoint stream thread: nice {nice} not set "
                                   f"({exc.strerror}; lowering it needs CAP_SYS_NICE): runs at the process's")

    def close(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
