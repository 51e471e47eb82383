"""Touchdown gate: descend onto the roof only when the touchdown can meet its limits.

Why: the landing MPC plans a rendezvous at a committed time T_A. Whether the touchdown at that
instant is *smooth* depends on what the platform does then: matching a platform in a turn needs the
vehicle's horizontal acceleration to match the platform's (a figure eight at 3 m/s: up to
2.2 m/s^2, ~12 deg of tilt; at 5 m/s: 6 m/s^2, beyond a_max), and a touchdown tilted or sliding
relative to the roof is outside the limits (|roll|, |pitch| <= 6 deg, relative speed <= 0.3 m/s).
A pilot, like PX4's precision land, would wait above the roof for a calm moment; so does this gate.

States (``GateState``):

* ``PENDING``: the approach is flown as planned. When the committed time-to-go falls below
  ``commit_t_go_s`` the gate decides (``at_commit``): if the platform's horizontal acceleration,
  predicted up to touchdown from its estimate and trend, is within ``max_platform_accel_m_s2`` the
  landing goes on (``COMMITTED``: nothing changes, the gate never acts again in this landing);
  otherwise ``HOLDING``. It also holds when moving with the platform through the air will take more
  than ``hold_in_wind_deg`` of tilt (the caller's wind estimate: the final approach's braking
  transient would come on top of that trim) and when the platform turned within ``recent_turn_s``
  (a figure eight's straight is short: the next turn comes during the final approach). These two
  rules hold where committing is likely to fail, without the time cost of holding always.
* ``HOLDING``: the caller flies ``hold_height_m`` above the roof, velocity-matched (it streams a
  reference that blends from its plan onto the platform). ``in_hold`` releases the gate when the
  vehicle has settled (``settle_s``), is within ``max_offset_m`` / ``max_relative_speed_m_s`` of the
  roof, its tilt has stayed below ``max_tilt_deg`` (the tilt it will touch down with: a steady wind or
  a turn shows here), and the platform's acceleration is predicted calm for the descent
  (``descent_time_s``). It releases sooner, on the way in (``ARRIVING``), when the caller's forecast for a
  descent started now (``ArrivalForecast``) has the station reference within ``arrival_offset_m`` /
  ``arrival_relative_speed_m_s`` of the roof by the time the descent passes ``balk_min_height_m``, the
  vehicle on its reference and the touchdown's tilt within the limit (and the platform calm, no turn within
  ``recent_turn_s``): the blend onto the station and the descent then overlap, instead of the descent
  waiting for the blend's slow tail (a hold entered at the commit, several metres out, costs the whole
  descent otherwise). After ``max_hold_s`` the tilt limit is relaxed to ``timeout_max_tilt_deg``
  (``TIMEOUT``: a steady wind needs that tilt; land as well as it can); the platform and offset
  conditions never are: landing on a turning roof is what the gate exists to avoid. After
  ``give_up_s`` without a calm moment: ``EXPIRED`` (the caller aborts). Sooner, ``EXPIRED`` with
  ``OUT_OF_REACH`` when the hold cannot keep station: over this landing's holds the vehicle has been more
  than ``lost_offset_m`` from the roof for ``max_lost_s`` (a platform turning harder than the vehicle
  can follow leaves it tilted at its limit, metres beside the roof, turn after turn; the caller
  aborts, the platform is out of reach). The caller also enters
  HOLDING (``hold``) when the landing planner fails close to the roof (a platform turning harder
  than the vehicle can follow).
* ``COMMITTED`` and ``RELEASING`` balk back to ``HOLDING`` when the platform starts turning while
  there is still time to go around (``balk_*``).
* ``RELEASING``: the descent from the hold: the caller keeps following the roof horizontally and
  comes down on ``descent_profile`` (accelerate at ``descent_accel_m_s2`` to ``descent_speed_m_s``,
  brake to the touchdown speed at the roof), ~1.6 s from 1.3 m. Not an MPC replan: from a
  velocity-matched hold the manoeuvre is vertical, and the landing QP's descent corridor makes the
  plan from just above the roof slow (longer than a figure eight's calm stretch) and badly
  conditioned.

Pure logic: time and measurements are arguments; no I/O. Units: s, m, m/s, m/s^2, deg; horizontal
vectors are (x, y) in any fixed frame (the companion uses ENU).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

import numpy as np


class GateState(enum.Enum):
    PENDING = "pending"
    HOLDING = "holding"
    RELEASING = "releasing"
    COMMITTED = "committed"
    EXPIRED = "expired"


class GateReason(enum.Enum):
    CLEAR = "clear"                          # every condition met
    PLATFORM_TURNING = "platform_turning"    # platform acceleration (predicted) above the limit
    TILT = "tilt"                            # the vehicle's tilt above the limit (wind, turn)
    OFFSET = "offset"                        # not yet over the roof centre / not velocity-matched
    SETTLING = "settling"                    # hold entered less than settle_s ago
    TIMEOUT = "timeout"                      # held max_hold_s: land anyway (platform calm, any tilt)
    NO_DATA = "no_data"                      # no platform acceleration or tilt observed yet
    WIND = "wind"                            # moving with the platform takes more tilt than hold_in_wind_deg
    RECENT_TURN = "recent_turn"              # the platform turned within recent_turn_s
    PLANNER_FAILED = "planner_failed"        # the landing plan failed near the roof: hold and retry
    GAVE_UP = "gave_up"                      # held give_up_s without a calm moment
    OUT_OF_REACH = "out_of_reach"            # the hold cannot keep station: the platform outruns the vehicle
    ARRIVING = "arriving"                    # still closing in, but the station reference will have converged


@dataclass(frozen=True, slots=True)
class TouchdownGateConfig:
    """Touchdown gate settings. Every field: unit, range.

    enabled: False: the gate always commits (the landing is flown as planned).
    always_hold: True: every landing goes through the hold and its steady descent (the MPC flies the
        approach to the hold point; the gate releases when the vehicle is settled, level and the platform
        calm). Trade-off: more touchdowns within the limits (the wind's trim without the final
        approach's braking transient on top), at the cost of the settle time (Sim A: see README).
    commit_t_go_s: decide when the committed time-to-go falls below this, s, [0.5, 10]. On the descent
        corridor the vehicle is then at its cap height (MpcConfig.descent_corridor_height_m) above the
        roof, so holding there needs no climb.
    hold_height_m: hold this far above the touchdown point, m, [0.3, 10].
    max_platform_accel_m_s2: horizontal platform acceleration allowed at touchdown, m/s^2, [0.05, 10]
        (0.5 m/s^2 is ~3 deg of tilt, half the 6 deg limit: room for the autopilot's transient).
    max_steady_accel_m_s2: a steady turn (|a| constant within this, m/s^2, [max_platform_accel_m_s2, 10]:
        a circle) is no reason to wait: it never gets calmer, and the vehicle touches down tilted with it
        (0.9 m/s^2: ~5.2 deg).
    accel_trend_window_s: the acceleration's trend is taken over this window, s, [0.1, 5]; and
        extrapolated at most accel_trend_horizon_s ahead, s, [0, 10]. The filter's acceleration is noisy
        (a short trend extrapolated far turns that noise into a turn on a straight road) while a turn
        builds up over seconds.
    max_tilt_deg: tilt (from roll and pitch) allowed while holding before the descent, deg, [0.5, 60].
        It and the other tilts here (timeout, flared, hold in wind) are set by the guidance from the
        touchdown attitude limit (companion.guidance.vehicle_spec.TILT_RATIOS); these defaults are the 6 deg
        limit's.
    tilt_window_s: the tilt must have stayed below max_tilt_deg this long, s, [0, 5].
    max_offset_m, max_relative_speed_m_s: horizontal offset from the roof centre and relative speed
        allowed while holding before the descent, m, m/s, > 0.
    settle_s: minimum hold before a release, s, [0, 30].
    max_hold_s: after this long, release with a tilt up to timeout_max_tilt_deg (TIMEOUT: a steady wind
        needs that tilt), s, [0, 600]; the platform and offset conditions stay (a vehicle still
        catching up after a turn it could not follow is tilted too, and not over the roof).
    timeout_max_tilt_deg: tilt allowed after max_hold_s, deg, [max_tilt_deg, 60].
    give_up_s: no calm moment in this long: EXPIRED (the caller aborts), s, > max_hold_s.
    lost_offset_m, max_lost_s: holding, the vehicle farther than lost_offset_m (m, > max_offset_m) from the
        roof centre has lost the platform; lost for max_lost_s in all (s, (0, 600], counted over the
        landing's holds, from settle_s into each) it is EXPIRED (OUT_OF_REACH: the caller aborts, the
        platform is out of reach). A hold that keeps station stays well inside lost_offset_m.
    descent_time_s: the platform must be predicted calm this long after a release, s, [0.5, 10].
    descent_speed_m_s, descent_accel_m_s2: the descent from the hold (RELEASING), m/s, (0, 5], m/s^2,
        (0, 10]; it ends at the touchdown speed given to ``descent_profile``. It starts from where the
        station reference is, at its vertical speed (a descent on the way in starts while the blend still
        descends).
    balk_accel_m_s2, balk_min_t_go_s, balk_min_height_m: after committing (or during the descent from a
        hold) the platform starts to turn: its predicted acceleration over the rest of the landing rises
        above balk_accel_m_s2 (m/s^2, >= max_platform_accel_m_s2) with more than balk_min_t_go_s (s) to go,
        or the vehicle still more than balk_min_height_m (m) above the roof on the descent: balk, back
        to HOLDING (a go-around to the hold point; the estimate lags a turn's onset by ~0.5 s).
    hold_in_wind_deg: at the commit, hold (and land by the steady descent) when moving with the platform
        through the air takes more than this tilt (the caller's drag estimate), deg, [0, 60]: the final
        approach's braking transient comes on top of that trim, the hold's steady descent does not.
    flared_max_tilt_deg: the tilt allowed while holding before the descent when the caller flares the
        touchdown (``in_hold(..., flared=True)``; companion.mission.flare caps the touchdown's tilt), deg,
        [max_tilt_deg, 60]: in wind the hold's tilt is the wind's trim, steady, and waiting for it to fall
        below max_tilt_deg only runs into max_hold_s.
    recent_turn_s: at the commit, hold when the platform's acceleration was above
        max_platform_accel_m_s2 within this long, s, [0, 30] (0: off): on a figure eight's short straight
        the next turn arrives during the final approach, too late to balk. A turn is an acceleration
        above the limit for turn_confirm_s without a break, s, [0, 5]: a figure eight's turn lasts
        seconds, the platform filter's start-up transient and its noise spikes a tenth of a second.
    hold_on_failure_distance_m: a failed landing plan within this horizontal distance of the roof holds
        (and retries after a calm moment) instead of counting towards ABORT, m, [0, 100].
    arrival_offset_m, arrival_relative_speed_m_s: holding, descend on the way in (ARRIVING) when the station
        reference will be this close to the roof (m, [0, max_offset_m]) and this slow relative to it (m/s,
        [0, max_relative_speed_m_s]) when a descent started now passes balk_min_height_m (the last height
        it can go around from), and the vehicle is within
        max_offset_m / max_relative_speed_m_s of its reference (0: off, the measured offset rules).
    """

    enabled: bool = True
    always_hold: bool = False
    commit_t_go_s: float = 2.5
    hold_height_m: float = 1.3
    max_platform_accel_m_s2: float = 0.5
    accel_trend_window_s: float = 1.5
    accel_trend_horizon_s: float = 1.5
    max_tilt_deg: float = 4.5
    tilt_window_s: float = 0.3
    max_offset_m: float = 0.25
    max_relative_speed_m_s: float = 0.3
    settle_s: float = 1.5
    max_hold_s: float = 20.0
    timeout_max_tilt_deg: float = 12.0
    give_up_s: float = 60.0
    lost_offset_m: float = 5.0
    max_lost_s: float = 4.0
    descent_time_s: float = 2.5
    descent_speed_m_s: float = 1.3
    descent_accel_m_s2: float = 3.0
    hold_on_failure_distance_m: float = 10.0
    balk_accel_m_s2: float = 0.8
    max_steady_accel_m_s2: float = 0.9
    balk_min_t_go_s: float = 0.5
    balk_min_height_m: float = 0.6
    arrival_offset_m: float = 0.05
    arrival_relative_speed_m_s: float = 0.15
    hold_in_wind_deg: float = 9.0
    flared_max_tilt_deg: float = 9.0
    recent_turn_s: float = 6.0
    turn_confirm_s: float = 0.5

    def __post_init__(self) -> None:
        checks = [
            (0.5 <= self.commit_t_go_s <= 10.0, "commit_t_go_s in [0.5, 10]"),
            (0.3 <= self.hold_height_m <= 10.0, "hold_height_m in [0.3, 10]"),
            (0.05 <= self.max_platform_accel_m_s2 <= 10.0, "max_platform_accel_m_s2 in [0.05, 10]"),
            (0.1 <= self.accel_trend_window_s <= 5.0, "accel_trend_window_s in [0.1, 5]"),
            (0.0 <= self.accel_trend_horizon_s <= 10.0, "accel_trend_horizon_s in [0, 10]"),
            (0.5 <= self.max_tilt_deg <= 60.0, "max_tilt_deg in [0.5, 60]"),
            (0.0 <= self.tilt_window_s <= 5.0, "tilt_window_s in [0, 5]"),
            (self.max_offset_m > 0.0, "max_offset_m > 0"),
            (self.max_relative_speed_m_s > 0.0, "max_relative_speed_m_s > 0"),
            (0.0 <= self.settle_s <= 30.0, "settle_s in [0, 30]"),
            (0.0 <= self.max_hold_s <= 600.0, "max_hold_s in [0, 600]"),
            (self.max_hold_s < self.give_up_s <= 3600.0, "give_up_s in (max_hold_s, 3600]"),
            (self.lost_offset_m > self.max_offset_m, "lost_offset_m > max_offset_m"),
            (0.0 < self.max_lost_s <= 600.0, "max_lost_s in (0, 600]"),
            (self.max_tilt_deg <= self.timeout_max_tilt_deg <= 60.0,
             "timeout_max_tilt_deg in [max_tilt_deg, 60]"),
            (0.5 <= self.descent_time_s <= 10.0, "descent_time_s in [0.5, 10]"),
            (self.balk_accel_m_s2 >= self.max_platform_accel_m_s2,
             "balk_accel_m_s2 >= max_platform_accel_m_s2"),
            (self.max_platform_accel_m_s2 <= self.max_steady_accel_m_s2 <= 10.0,
             "max_steady_accel_m_s2 in [max_platform_accel_m_s2, 10]"),
            (self.balk_min_t_go_s >= 0.0 and self.balk_min_height_m >= 0.0, "balk_min_* >= 0"),
            (0.0 < self.descent_speed_m_s <= 5.0, "descent_speed_m_s in (0, 5]"),
            (0.0 < self.descent_accel_m_s2 <= 10.0, "descent_accel_m_s2 in (0, 10]"),
            (0.0 <= self.hold_on_failure_distance_m <= 100.0, "hold_on_failure_distance_m in [0, 100]"),
            (0.0 <= self.arrival_offset_m <= self.max_offset_m, "arrival_offset_m in [0, max_offset_m]"),
            (0.0 <= self.arrival_relative_speed_m_s <= self.max_relative_speed_m_s,
             "arrival_relative_speed_m_s in [0, max_relative_speed_m_s]"),
            (0.0 <= self.hold_in_wind_deg <= 60.0, "hold_in_wind_deg in [0, 60]"),
            (self.max_tilt_deg <= self.flared_max_tilt_deg <= 60.0,
             "flared_max_tilt_deg in [max_tilt_deg, 60]"),
            (0.0 <= self.recent_turn_s <= 30.0, "recent_turn_s in [0, 30]"),
            (0.0 <= self.turn_confirm_s <= 5.0, "turn_confirm_s in [0, 5]"),
        ]
        for ok, what in checks:
            if not ok:
                raise ValueError(f"TouchdownGateConfig: expected {what}")


@dataclass(frozen=True, slots=True)
class ArrivalForecast:
    """The caller's forecast for a descent started now: how far the station reference will still be from
    the roof, horizontally, when the descent passes ``balk_min_height_m`` (offset, relative speed), how far
    the vehicle is from the reference now (tracking), and the tilt it will touch down with (the wind's trim
    and the reference's acceleration). Units: m, m/s, deg."""

    offset_m: float
    relative_speed_m_s: float
    tracking_offset_m: float
    tracking_speed_m_s: float
    tilt_deg: float


@dataclass(frozen=True, slots=True)
class GateDecision:
    """What the gate said at ``t_s``: go (descend now) or not, why, and the figures behind it."""

    t_s: float
    go: bool
    reason: GateReason
    predicted_accel_m_s2: float
    tilt_deg: float


class TouchdownGate:
    """The gate's state machine (module docstring). Feed it observations every step."""

    def __init__(self, config: TouchdownGateConfig) -> None:
        self.config = config
        self.state = GateState.PENDING
        self.hold_since_s: float | None = None
        self.first_hold_s: float | None = None     # give_up_s counts from the first hold of a landing
        self.holds = 0
        self.held_s = 0.0
        self.last_decision: GateDecision | None = None
        self._accel: deque[tuple[float, float, float]] = deque()
        self._tilt: deque[tuple[float, float]] = deque()
        self.last_turn_s = -math.inf      # last time of a turn: above the limit for turn_confirm_s
        self._above_since_s: float | None = None   # the platform's acceleration above the limit since
        self.lost_s = 0.0                 # time held more than lost_offset_m off the roof, this landing
        self._lost_at_s: float | None = None

    def reset(self, t_s: float) -> None:
        """A new landing (mode change at ``t_s``): back to PENDING; the hold statistics stay."""
        if self.state is GateState.HOLDING and self.hold_since_s is not None:
            self.held_s += max(0.0, t_s - self.hold_since_s)
        self.state = GateState.PENDING
        self.hold_since_s = None
        self.first_hold_s = None
        self.lost_s = 0.0
        self._lost_at_s = None

    # ------------------------------------------------------------------ observations
    def observe(self, t_s: float, platform_accel_xy_m_s2: tuple[float, float] | None,
                tilt_deg: float | None) -> None:
        """The platform's estimated horizontal acceleration and the vehicle's tilt at ``t_s``."""
        c = self.config
        keep = max(c.accel_trend_window_s, c.tilt_window_s) + 0.5
        if platform_accel_xy_m_s2 is not None and all(math.isfinite(x) for x in platform_accel_xy_m_s2):
            self._accel.append((t_s, float(platform_accel_xy_m_s2[0]), float(platform_accel_xy_m_s2[1])))
            if math.hypot(platform_accel_xy_m_s2[0], platform_accel_xy_m_s2[1]) > c.max_platform_accel_m_s2:
                if self._above_since_s is None:
                    self._above_since_s = t_s
                if t_s - self._above_since_s >= c.turn_confirm_s:
                    self.last_turn_s = t_s
            else:
                self._above_since_s = None
        if tilt_deg is not None and math.isfinite(tilt_deg):
            self._tilt.append((t_s, float(tilt_deg)))
        while self._accel and self._accel[0][0] < t_s - keep:
            self._accel.popleft()
        while self._tilt and self._tilt[0][0] < t_s - keep:
            self._tilt.popleft()

    def predicted_accel_max(self, t_s: float, horizon_s: float) -> float:
        """Largest horizontal platform acceleration over ``[t_s, t_s + horizon_s]`` from the latest
        estimate and its linear trend over ``accel_trend_window_s``, m/s^2 (inf without data)."""
        if not self._accel:
            return math.inf
        t1, ax, ay = self._accel[-1]
        now = math.hypot(ax, ay)
        old = self._trend_start()
        if old is None:
            return now
        t0, ax0, ay0 = old
        dt = t1 - t0
        h = self._trend_horizon(t_s, horizon_s)
        later = math.hypot(ax + (ax - ax0) / dt * h, ay + (ay - ay0) / dt * h)
        return max(now, later)

    def _trend_start(self) -> tuple[float, float, float] | None:
        """The oldest sample inside the trend window, None if the window is less than half filled."""
        t1 = self._accel[-1][0]
        w = self.config.accel_trend_window_s
        old = next(((t, x, y) for t, x, y in self._accel if t >= t1 - w), None)
        return None if old is None or t1 - old[0] < 0.5 * w else old

    def _trend_horizon(self, t_s: float, horizon_s: float) -> float:
        """How far ahead of the latest sample a trend is extrapolated, s."""
        ahead = max(0.0, t_s - self._accel[-1][0]) + max(0.0, horizon_s)
        return min(ahead, self.config.accel_trend_horizon_s)

    def steady_turn(self, t_s: float, horizon_s: float, margin: float = 0.0) -> bool:
        """A steady turn (a circle): |a| within ``max_steady_accel_m_s2`` now and over the horizon by the
        trend of its *magnitude* (the vector of a circle's acceleration rotates, its size does not)."""
        c = self.config
        if not self._accel:
            return False
        t1, ax, ay = self._accel[-1]
        now = math.hypot(ax, ay)
        lim = c.max_steady_accel_m_s2 + margin
        if now > lim:
            return False
        old = self._trend_start()
        if old is None:
            return False
        rate = (now - math.hypot(old[1], old[2])) / (t1 - old[0])
        return now + abs(rate) * self._trend_horizon(t_s, horizon_s) <= lim

    def _turning(self, t_s: float, horizon_s: float, limit: float, margin: float = 0.0) -> tuple[bool, float]:
        """(turning, predicted |a|): above ``limit`` by the vector trend, unless a steady turn (its limit
        raised by ``margin``: the balk's hysteresis)."""
        acc = self.predicted_accel_max(t_s, horizon_s)
        return (acc > limit and not self.steady_turn(t_s, horizon_s, margin)), acc

    def recent_tilt_deg(self, t_s: float) -> float:
        """Largest tilt observed over the last ``tilt_window_s``, deg (inf without data)."""
        xs = [d for t, d in self._tilt if t >= t_s - self.config.tilt_window_s]
        if not xs:
            return self._tilt[-1][1] if self._tilt else math.inf
        return max(xs)

    # ------------------------------------------------------------------ decisions
    def at_commit(self, t_s: float, t_go_s: float, wind_tilt_deg: float | None = None) -> GateDecision:
        """PENDING, committed time-to-go below ``commit_t_go_s``: commit, or hold. ``wind_tilt_deg``:
        the tilt that moving with the platform through the air takes (the caller's drag estimate)."""
        c = self.config
        turning, acc = self._turning(t_s, t_go_s, c.max_platform_accel_m_s2)
        tilt = self.recent_tilt_deg(t_s)
        if not c.enabled:
            d = GateDecision(t_s, True, GateReason.CLEAR, acc, tilt)
        elif c.always_hold:
            d = GateDecision(t_s, False, GateReason.SETTLING, acc, tilt)
        elif not math.isfinite(acc):
            d = GateDecision(t_s, False, GateReason.NO_DATA, acc, tilt)
        elif turning:
            d = GateDecision(t_s, False, GateReason.PLATFORM_TURNING, acc, tilt)
        elif wind_tilt_deg is not None and wind_tilt_deg > c.hold_in_wind_deg:
            d = GateDecision(t_s, False, GateReason.WIND, acc, tilt)
        elif (c.recent_turn_s > 0.0 and t_s - self.last_turn_s <= c.recent_turn_s
              and math.hypot(self._accel[-1][1], self._accel[-1][2]) <= c.max_platform_accel_m_s2):
            # calm now, but it turned a moment ago (a straight between turns; a steady circle is never calm)
            d = GateDecision(t_s, False, GateReason.RECENT_TURN, acc, tilt)
        else:
            d = GateDecision(t_s, True, GateReason.CLEAR, acc, tilt)
        if d.go:
            self.state = GateState.COMMITTED
        else:
            self._enter_hold(t_s)
        self.last_decision = d
        return d

    def _enter_hold(self, t_s: float) -> None:
        self.state = GateState.HOLDING
        self.hold_since_s = t_s
        self._lost_at_s = None
        if self.first_hold_s is None:
            self.first_hold_s = t_s
        self.holds += 1

    def hold(self, t_s: float, reason: GateReason = GateReason.PLANNER_FAILED) -> GateDecision:
        """Enter HOLDING from PENDING or COMMITTED (the caller's landing plan failed near the roof)."""
        d = GateDecision(t_s, False, reason, self.predicted_accel_max(t_s, 0.0), self.recent_tilt_deg(t_s))
        if self.state is not GateState.HOLDING:
            self._enter_hold(t_s)
        self.last_decision = d
        return d

    def should_balk(self, t_s: float, t_go_s: float, height_m: float) -> bool:
        """COMMITTED / RELEASING: the platform is (predicted) turning before touchdown and there is still
        time (``t_go_s``, s) or height (``height_m``, m) to go around."""
        c = self.config
        if not c.enabled or self.state not in (GateState.COMMITTED, GateState.RELEASING):
            return False
        if self.state is GateState.COMMITTED and t_go_s <= c.balk_min_t_go_s:
            return False
        if self.state is GateState.RELEASING and height_m <= c.balk_min_height_m:
            return False
        margin = c.balk_accel_m_s2 - c.max_platform_accel_m_s2
        return self._turning(t_s, max(0.0, t_go_s), c.balk_accel_m_s2, margin)[0]

    def arriving(self, arrival: ArrivalForecast | None) -> bool:
        """The vehicle is still closing in on the station, but a descent started now passes
        ``balk_min_height_m`` with the station reference within ``arrival_offset_m`` /
        ``arrival_relative_speed_m_s`` of the roof, the
        vehicle on its reference (``max_offset_m`` / ``max_relative_speed_m_s``) and the tilt forecast within
        ``max_tilt_deg``, flare or not: the forecast leaves out what the vehicle still has of its braking
        tilt, and at the flared limit (9 deg) the touchdowns came in at up to 6.4 deg."""
        c = self.config
        if arrival is None or c.arrival_offset_m <= 0.0 or c.arrival_relative_speed_m_s <= 0.0:
            return False
        return bool(arrival.offset_m <= c.arrival_offset_m
                    and arrival.relative_speed_m_s <= c.arrival_relative_speed_m_s
                    and arrival.tracking_offset_m <= c.max_offset_m
                    and arrival.tracking_speed_m_s <= c.max_relative_speed_m_s
                    and arrival.tilt_deg <= c.max_tilt_deg)

    def in_hold(self, t_s: float, offset_m: float, relative_speed_m_s: float,
                flared: bool = False, arrival: ArrivalForecast | None = None) -> GateDecision:
        """HOLDING: release (-> RELEASING) when every condition holds (after max_hold_s: the platform
        condition only); EXPIRED after give_up_s, or once lost (``lost_offset_m``) for ``max_lost_s``.
        ``arrival``: the caller's forecast for a descent started now; when it says the vehicle arrives over
        the roof by touchdown (``arriving``), the platform is calm (not merely in a steady turn) and has not
        turned within ``recent_turn_s``, the descent starts on the way in (ARRIVING): neither the settling
        time nor the offset and tilt now are waited for."""
        c = self.config
        since = self.hold_since_s if self.hold_since_s is not None else t_s
        held = t_s - since
        first = self.first_hold_s if self.first_hold_s is not None else since
        turning, acc = self._turning(t_s, c.descent_time_s, c.max_platform_accel_m_s2)
        tilt = self.recent_tilt_deg(t_s)
        # station keeping: time spent farther than lost_offset_m from the roof (after settling in)
        lost = held >= c.settle_s and not (offset_m <= c.lost_offset_m)
        if lost and self._lost_at_s is not None:
            self.lost_s += max(0.0, t_s - self._lost_at_s)
        self._lost_at_s = t_s if lost else None
        # on the way in only with the platform calm outright (a steady turn, a circle, is waited out over the
        # roof) and not turned within recent_turn_s: the descent is a final approach, and on a figure eight's
        # short straight the next turn comes during it (as at the commit)
        recent = c.recent_turn_s > 0.0 and t_s - self.last_turn_s <= c.recent_turn_s
        early = acc <= c.max_platform_accel_m_s2 and not recent and self.arriving(arrival)
        reason = GateReason.CLEAR
        if self.lost_s >= c.max_lost_s:
            reason = GateReason.OUT_OF_REACH
        elif t_s - first >= c.give_up_s:
            reason = GateReason.GAVE_UP
        elif held < c.settle_s and not early:
            reason = GateReason.SETTLING
        elif not math.isfinite(acc):
            reason = GateReason.NO_DATA
        elif turning:
            reason = GateReason.PLATFORM_TURNING
        elif early:
            reason = GateReason.ARRIVING
        elif not (offset_m <= c.max_offset_m and relative_speed_m_s <= c.max_relative_speed_m_s):
            reason = GateReason.OFFSET
        elif held >= c.max_hold_s and tilt <= c.timeout_max_tilt_deg:
            reason = GateReason.TIMEOUT
        elif not (tilt <= (c.flared_max_tilt_deg if flared else c.max_tilt_deg)):
            reason = GateReason.TILT
        go = reason in (GateReason.CLEAR, GateReason.TIMEOUT, GateReason.ARRIVING)
        d = GateDecision(t_s, go, reason, acc, tilt)
        if go or reason in (GateReason.GAVE_UP, GateReason.OUT_OF_REACH):
            self.state = GateState.RELEASING if go else GateState.EXPIRED
            self.held_s += held
            self.hold_since_s = None
        self.last_decision = d
        return d



@dataclass(frozen=True, slots=True)
class _DescentPhases:
    """``descent_profile``'s phases: speed from v0 to v_pk at a1 (t1, d1; a1 < 0 slows), cruise (t2, d2),
    brake at a3 to v_td (t3, d3); s, m, m/s, m/s^2 (downward speeds positive)."""

    h0: float
    v0: float
    v_pk: float
    v_td: float
    a1: float
    a3: float
    t1: float
    d1: float
    t2: float
    d2: float
    t3: float
    d3: float


def _descent_phases(height0_m: float, speed_m_s: float, accel_m_s2: float, touchdown_speed_m_s: float,
                    initial_speed_m_s: float = 0.0) -> _DescentPhases:
    a = max(accel_m_s2, 1e-6)
    v_td = max(0.0, min(touchdown_speed_m_s, speed_m_s))
    h0 = max(0.0, height0_m)
    v0 = max(0.0, initial_speed_m_s)
    if v0 * v0 > 2.0 * a * h0 + v_td * v_td:
        # too fast to brake at accel_m_s2 within h0: brake harder, at once
        a3 = (v0 * v0 - v_td * v_td) / (2.0 * h0) if h0 > 0.0 else a
        t3 = (v0 - v_td) / a3
        return _DescentPhases(h0, v0, v0, v_td, 0.0, a3, 0.0, 0.0, 0.0, 0.0, t3, h0)
    # peak speed: from v0 to it and braking to v_td must fit in h0
    v_pk = min(speed_m_s, math.sqrt(max(v_td * v_td, (2.0 * a * h0 + v0 * v0 + v_td * v_td) / 2.0)))
    a1 = a if v_pk >= v0 else -a
    d1 = (v_pk * v_pk - v0 * v0) / (2.0 * a1)
    t1 = (v_pk - v0) / a1
    d3 = max(0.0, (v_pk * v_pk - v_td * v_td) / (2.0 * a))
    d2 = max(0.0, h0 - d1 - d3)
    return _DescentPhases(h0, v0, v_pk, v_td, a1, a, t1, d1, d2 / v_pk if v_pk > 0.0 else 0.0, d2,
                          (v_pk - v_td) / a, d3)


def descent_duration_s(height0_m: float, speed_m_s: float, accel_m_s2: float, touchdown_speed_m_s: float,
                       to_height_m: float = 0.0, initial_speed_m_s: float = 0.0) -> float:
    """How long ``descent_profile`` takes from ``height0_m`` down to ``to_height_m`` (m; 0: the touchdown
    point), s."""
    ph = _descent_phases(height0_m, speed_m_s, accel_m_s2, touchdown_speed_m_s, initial_speed_m_s)
    t_end = ph.t1 + ph.t2 + ph.t3
    if to_height_m <= 0.0:
        return t_end
    if to_height_m >= ph.h0:
        return 0.0
    # closed form, phase by phase (called every step of a hold): depth d covered at speed v, accel a, in
    # 2 d / (v + sqrt(v^2 + 2 a d)), stable for slowing (a < 0) as for speeding up
    d = ph.h0 - to_height_m
    if d <= ph.d1:
        return 2.0 * d / (ph.v0 + math.sqrt(max(0.0, ph.v0 * ph.v0 + 2.0 * ph.a1 * d)))
    if d <= ph.d1 + ph.d2:
        return ph.t1 + (d - ph.d1) / ph.v_pk
    r = min(d - ph.d1 - ph.d2, ph.d3)
    return ph.t1 + ph.t2 + 2.0 * r / (ph.v_pk + math.sqrt(max(0.0, ph.v_pk * ph.v_pk - 2.0 * ph.a3 * r)))


def descent_profile(height0_m: float, t_s: float, speed_m_s: float, accel_m_s2: float,
                    touchdown_speed_m_s: float, initial_speed_m_s: float = 0.0) -> tuple[float, float, float]:
    """Height above the touchdown point, its rate and acceleration (m, m/s, m/s^2; up positive) at
    ``t_s`` after leaving ``height0_m`` descending at ``initial_speed_m_s`` (0: at rest): speed up (or slow)
    at ``accel_m_s2`` to ``speed_m_s``, cruise, brake at ``accel_m_s2`` to ``touchdown_speed_m_s`` on
    reaching 0 (harder when coming in too fast for that); then keep descending at ``touchdown_speed_m_s``
    (the roof stops the vehicle; the land detector ends the landing). A short drop that cannot reach
    ``speed_m_s`` peaks lower (triangular profile)."""
    ph = _descent_phases(height0_m, speed_m_s, accel_m_s2, touchdown_speed_m_s, initial_speed_m_s)
    h0, v0, v_pk, v_td, a1, a3 = ph.h0, ph.v0, ph.v_pk, ph.v_td, ph.a1, ph.a3
    t1, t2, t3, d1, d2, d3 = ph.t1, ph.t2, ph.t3, ph.d1, ph.d2, ph.d3
    t = max(0.0, t_s)
    if t < t1:
        return h0 - (v0 * t + 0.5 * a1 * t * t), -(v0 + a1 * t), -a1
    if t < t1 + t2:
        return h0 - d1 - v_pk * (t - t1), -v_pk, 0.0
    if t < t1 + t2 + t3:
        u = t - t1 - t2
        return h0 - d1 - d2 - (v_pk * u - 0.5 * a3 * u * u), -(v_pk - a3 * u), a3
    u = t - t1 - t2 - t3
    return h0 - d1 - d2 - d3 - v_td * u, -v_td, 0.0


def blend_to_rest(e0: np.ndarray, v0: np.ndarray, a0: np.ndarray, duration_s: float | np.ndarray,
                  s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The station reference's offset from the station point ``s`` after the hold began (position, velocity,
    acceleration; m, m/s, m/s^2): per axis, the quintic from (e0, v0, a0) that reaches zero offset, relative
    velocity and acceleration at ``duration_s`` (one for all axes, or one per axis) and stays there. Finite
    time, unlike an exponential's tail: the descent can be timed to touch down as the blend ends."""
    e0, v0, a0 = (np.asarray(x, dtype=float) for x in (e0, v0, a0))
    t = np.maximum(np.broadcast_to(np.asarray(duration_s, dtype=float), e0.shape), 1e-6)
    u = np.minimum(max(0.0, s), t)          # at rest from the duration on
    c3 = (-20.0 * e0 - 12.0 * v0 * t - 3.0 * a0 * t * t) / (2.0 * t ** 3)
    c4 = (30.0 * e0 + 16.0 * v0 * t + 3.0 * a0 * t * t) / (2.0 * t ** 4)
    c5 = (-12.0 * e0 - 6.0 * v0 * t - a0 * t * t) / (2.0 * t ** 5)
    e = e0 + v0 * u + 0.5 * a0 * u * u + c3 * u ** 3 + c4 * u ** 4 + c5 * u ** 5
    v = v0 + a0 * u + 3.0 * c3 * u * u + 4.0 * c4 * u ** 3 + 5.0 * c5 * u ** 4
    a = a0 + 6.0 * c3 * u + 12.0 * c4 * u * u + 20.0 * c5 * u ** 3
    done = s >= t
    return np.where(done, 0.0, e), np.where(done, 0.0, v), np.where(done, 0.0, a)


def blend_duration_s(e0: np.ndarray, v0: np.ndarray, a0: np.ndarray, accel_m_s2: float,
                     min_s: float = 0.0) -> float:
    """The shortest ``blend_to_rest`` duration, at least ``min_s`` (s), whose relative acceleration stays
    within ``accel_m_s2`` on every axis (or the initial one, if larger), s; in 0.05 s steps, at most 30 s.
    Per axis, as the plans' limit (eq. 14) is."""
    e0, v0, a0 = (np.asarray(x, dtype=float).reshape(1, 1, -1) for x in (e0, v0, a0))
    lim = max(accel_m_s2, float(np.abs(a0).max())) * (1.0 + 1e-9)
    t = (max(min_s, 0.1) + 0.05 * np.arange(600)).reshape(-1, 1, 1)
    t = t[t[:, 0, 0] <= 30.0]
    u = np.linspace(0.0, 1.0, 41).reshape(1, -1, 1) * t
    c3 = (-20.0 * e0 - 12.0 * v0 * t - 3.0 * a0 * t * t) / (2.0 * t ** 3)
    c4 = (30.0 * e0 + 16.0 * v0 * t + 3.0 * a0 * t * t) / (2.0 * t ** 4)
    c5 = (-12.0 * e0 - 6.0 * v0 * t - a0 * t * t) / (2.0 * t ** 5)
    peak = np.abs(a0 + 6.0 * c3 * u + 12.0 * c4 * u * u + 20.0 * c5 * u ** 3).max(axis=(1, 2))
    ok = np.nonzero(peak <= lim)[0]
    return float(t[ok[0], 0, 0]) if ok.size else 30.0
