"""Is the platform within the vehicle's reach? The watchdogs that feed the mission's PLATFORM_UNREACHABLE and
LANDED_OFF_PLATFORM inputs; the checks are pure functions, ``ReachWatch`` keeps the time they accumulate.

Out of reach (sticky for the mission; the mission ABORTs with a climb): the vehicle spent ``max_strain_s`` at
its tilt limit low beside the roof (it cannot follow, and at the limit it has no thrust margin for the
height); the platform got away from LANDING ``max_landing_exits`` times, or is not back in landing range
``max_recapture_s`` after it got away; SEARCHING lasted ``max_search_s`` without reaching landing range (both
timeouts wait, once, for twice the rendezvous bound of the first test in that SEARCHING: a fast road's chase
back into range takes about that long);
in SEARCHING, ``unreachable_confirm_updates`` platform updates in a row found no rendezvous within the
vehicle's limits (``companion.guidance.feasibility``: a platform faster than the vehicle is not chased) while
the planner held no plan to a touchdown still ahead (a solved plan is a rendezvous within those limits).
"""

from __future__ import annotations

import math

from companion.estimation.platform_kf import PlatformEstimate
from companion.guidance.config import GuidanceConfig
from companion.guidance.feasibility import Feasibility, rendezvous_exists
from companion.guidance.records import GuidanceLog
from companion.guidance.vehicle import VehicleState
from companion.mission.modes import MissionMode, Reason, Transition

LANDED_OFF_PLATFORM_S = 1.0     # the autopilot's "landed" held this long away from the roof ends the mission
# the recapture and search timeouts wait until this many times the rendezvous bound after the first test in
# SEARCHING (the bound is a lower one: the planner's touchdown comes 1.2-1.8x later on campaign_road)
RENDEZVOUS_PROMISE_FACTOR = 2.0


def strained(config: GuidanceConfig, mode: MissionMode, tilt_deg: float | None, height_m: float | None,
             distance_m: float | None) -> bool:
    """The vehicle at its tilt limit, low, beside the platform: the guidance asks more than it can give."""
    c = config
    return (mode in (MissionMode.SEARCHING, MissionMode.LANDING) and c.kind.plans and tilt_deg is not None
            and tilt_deg >= c.strain_tilt_deg and height_m is not None and height_m < c.strain_height_m
            and distance_m is not None and distance_m > c.strain_distance_m)


def on_ground_off_roof(config: GuidanceConfig, mode: MissionMode, landed: bool,
                       distance_m: float | None) -> bool:
    """The autopilot says "landed" in SEARCHING / LANDING while our estimate puts us away from the roof."""
    return (landed and mode in (MissionMode.SEARCHING, MissionMode.LANDING)
            and (distance_m is None or distance_m > config.touchdown_max_offset_m))


def feasibility(config: GuidanceConfig, vehicle: VehicleState, platform: PlatformEstimate) -> Feasibility:
    """The rendezvous test on the vehicle's state and the platform's estimate (its acceleration ignored:
    the filter's is noisy, and a turn is the touchdown gate's business)."""
    rel_p = [vehicle[0][i] - platform.position_m[i] for i in range(3)]
    rel_v = [vehicle[1][i] - platform.velocity_m_s[i] for i in range(3)]
    return rendezvous_exists(rel_p, rel_v, platform.velocity_m_s, config.vehicle, config.mpc,
                             speed_reserve_accel_m_s2=config.speed_reserve_accel_m_s2)


class ReachWatch:
    def __init__(self, config: GuidanceConfig, log: GuidanceLog) -> None:
        self.config = config
        self.log = log
        self.unreachable_updates = 0                    # platform updates in a row without a rendezvous
        self.out_of_reach = False
        self.landing_exits = 0                          # LANDING -> SEARCHING in this mission
        self.strain_s = 0.0                             # time at the tilt limit low beside the roof
        self._strain_at_s: float | None = None
        self._got_away_s: float | None = None           # when the platform last got away (LANDING exit)
        # the rendezvous the test promised after the get-away (or the SEARCHING entry): its bound from then,
        # once; the recapture and search timeouts wait for it (a fast road's chase back takes that long)
        self._promised_by_s: float | None = None
        self._searching_since_s: float | None = None    # when SEARCHING was entered (None: not in it)
        self._off_roof_since_s: float | None = None

    def _give_up(self, now_s: float, why: str) -> None:
        self.out_of_reach = True
        self.log.event(now_s, f"platform out of reach: {why}")

    def watch(self, now_s: float, mode: MissionMode, distance_m: float | None, height_m: float | None,
              tilt_deg: float | None, vehicle: VehicleState | None = None,
              update: PlatformEstimate | None = None, planned: bool = False) -> None:
        """``update``: the platform's estimate when a platform update arrived in this step (else None).
        ``planned``: the planner holds a plan whose touchdown is still ahead, a rendezvous it solved within
        the vehicle's limits: the test's bound (a necessary condition only, and sensitive to a chase flown
        slower than time-optimally) does not overrule it."""
        c = self.config
        now_strained = strained(c, mode, tilt_deg, height_m, distance_m)
        if now_strained and self._strain_at_s is not None:
            self.strain_s += max(0.0, now_s - self._strain_at_s)
            if self.strain_s >= c.max_strain_s and not self.out_of_reach:
                self._give_up(now_s, f"{self.strain_s:.1f} s at {c.strain_tilt_deg:g}+ deg of tilt below "
                                     f"{c.strain_height_m:g} m, {distance_m:.1f} m from the roof")
        self._strain_at_s = now_s if now_strained else None
        if mode is not MissionMode.SEARCHING or self.out_of_reach:
            return
        if update is not None and update.valid and vehicle is not None:
            f = feasibility(c, vehicle, update)
            self.unreachable_updates = 0 if f.exists or planned else self.unreachable_updates + 1
            if self.unreachable_updates >= c.unreachable_confirm_updates:
                self._give_up(now_s, f"no rendezvous within the vehicle's limits ({f.why})")
                return
            if self._promised_by_s is None and f.exists and math.isfinite(f.bound_s):
                self._promised_by_s = now_s + RENDEZVOUS_PROMISE_FACTOR * f.bound_s
        if self._promised_by_s is not None and now_s < self._promised_by_s:
            return
        if self._got_away_s is not None and now_s - self._got_away_s >= c.max_recapture_s:
            self._give_up(now_s, f"it got away and is not back in range after "
                                 f"{now_s - self._got_away_s:.0f} s")
        if (self._searching_since_s is not None and not self.out_of_reach
                and now_s - self._searching_since_s >= c.max_search_s):
            self._give_up(now_s, f"{now_s - self._searching_since_s:.0f} s in SEARCHING without reaching "
                                 f"landing range")

    def landed_off_platform(self, now_s: float, mode: MissionMode, landed: bool,
                            distance_m: float | None) -> bool:
        """The autopilot has said "landed" for LANDED_OFF_PLATFORM_S while we are not over the roof."""
        if not on_ground_off_roof(self.config, mode, landed, distance_m):
            self._off_roof_since_s = None
            return False
        if self._off_roof_since_s is None:
            self._off_roof_since_s = now_s
        return now_s - self._off_roof_since_s >= LANDED_OFF_PLATFORM_S

    def on_transition(self, now_s: float, tr: Transition) -> None:
        self._searching_since_s = now_s if tr.mode is MissionMode.SEARCHING else None
        self._promised_by_s = None
        self.unreachable_updates = 0
        if tr.mode is MissionMode.BEGINNING:
            self.landing_exits = 0
            self._got_away_s = None
            self.out_of_reach = False
            self.strain_s = 0.0
        elif tr.mode is MissionMode.LANDING:
            self._got_away_s = None
        elif (tr.mode is MissionMode.SEARCHING and tr.from_mode is MissionMode.LANDING
              and tr.reason is Reason.PLATFORM_OUT_OF_RANGE):
            self._got_away_s = now_s
            self.landing_exits += 1
            if self.landing_exits >= self.config.max_landing_exits:
                self._give_up(now_s, f"it got away {self.landing_exits} times (LANDING -> SEARCHING)")
