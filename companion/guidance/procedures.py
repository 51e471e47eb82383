"""What the guidance asks of the autopilot around the landing proper, and the references it flies when it
has no plan: BEGINNING (streams, arm, take off, a setpoint, OFFBOARD), ABORT (brake, climb, hold, then PX4
Hold), ENDING (disarm); the brake-and-climb reference (``companion.mission.safe_climb``) and the carry-on
reference flown before the first plan."""

from __future__ import annotations

import math
from collections.abc import Callable

from companion.guidance.config import GuidanceConfig
from companion.guidance.records import GuidanceLog, Setpoint
from companion.guidance.vehicle import MAV_LANDED_STATE_ON_GROUND, VehicleState
from companion.link.protocol import GuidanceLink
from companion.mission.modes import MissionMode
from companion.mission.safe_climb import SafeClimb

# ABORT: after climbing this long the guidance hands the vehicle to PX4's Hold (AUTO.LOITER); a run ends
# this long after ABORT (the vehicle is climbing clear or holding) and the service hands over the same way
ABORT_LOITER_AFTER_S = 5.0
STREAM_CONFIG_TRIES = 3          # SET_MESSAGE_INTERVAL is fire-and-forget here: datagrams can be lost
STREAM_CONFIG_PERIOD_S = 0.5
ARM_RETRY_S = 1.0
TAKEOFF_RETRY_S = 2.0
OFFBOARD_RETRY_S = 0.5
# after asking for OFFBOARD, ask for PX4's HEARTBEAT this often until it reports OFFBOARD: its periodic one
# comes at 1 Hz; PX4's commander has switched a commander cycle (10 ms) after it acknowledges
MODE_POLL_S = 0.05
LOITER_RETRY_S = 1.0
DISARM_RETRY_S = 1.0

Stream = Callable[[float, Setpoint], bool]      # True: a setpoint went out


class Procedures:
    def __init__(self, config: GuidanceConfig) -> None:
        self.config = config
        self.climb: SafeClimb | None = None           # brake-and-climb reference (ABORT, recovery)
        self.abort_since_s: float | None = None       # ABORT: when it began (None: not in ABORT)
        self.abort_height_m = math.nan                # ABORT: the height to climb to (the up coordinate)
        self._carry_on: tuple[float, tuple[float, float, float], tuple[float, float, float]] | None = None
        self.stream_since_s: float | None = None      # BEGINNING: when it began streaming before OFFBOARD
        self.setpoint_sent = False                    # BEGINNING: a setpoint has gone out: ask for OFFBOARD
        self._streams_configured = 0
        self._streams_configured_s = -math.inf
        self._last_arm_request_s = -math.inf
        self._takeoff_sent_s = -math.inf
        self._last_mode_request_s = -math.inf
        self._mode_polled_s = -math.inf
        self._disarm_sent_s = -math.inf

    # ------------------------------------------------------------------ references
    def carry_on(self, now_s: float, veh: VehicleState) -> Setpoint:
        """'Keep doing what you are doing' before there is a plan: the state when it started, carried on at
        constant velocity (open loop). Echoing the latest telemetry back as the setpoint closes a loop through
        the link's latency, which is unstable."""
        if self._carry_on is None:
            self._carry_on = (now_s, veh[0], veh[1])
        t0, p0, v0 = self._carry_on
        dt = now_s - t0
        return ((p0[0] + v0[0] * dt, p0[1] + v0[1] * dt, p0[2] + v0[2] * dt), v0, (0.0, 0.0, 0.0))

    def restart_carry_on(self) -> None:
        self._carry_on = None

    def start_climb(self, now_s: float, veh: VehicleState, height_m: float, last: Setpoint | None) -> None:
        """Start the brake-and-climb reference from the vehicle's state (and the last setpoint's
        acceleration) to ``height_m`` (the up coordinate), or above where the vehicle is."""
        up = self.config.mpc.up_axis
        a0 = last[2] if last is not None else (0.0, 0.0, 0.0)
        self.climb = SafeClimb(now_s + self.config.setpoint_lead_s, veh[0], veh[1], max(height_m, veh[0][up]),
                               a0, self.config.safe_climb, up, self.config.mpc.a_max_m_s2)

    def recover(self, now_s: float, why: str, veh: VehicleState, roof_height_m: float | None,
                last: Setpoint | None, log: GuidanceLog) -> None:
        """Brake and climb to at least ``recovery_height_m`` above the roof (no usable plan in SEARCHING)."""
        roof = roof_height_m if roof_height_m is not None else veh[0][self.config.mpc.up_axis]
        self.start_climb(now_s, veh, roof + self.config.recovery_height_m, last)
        assert self.climb is not None
        log.event(now_s, f"recovery: {why}, landing plan dropped; brake and climb to "
                         f"{self.climb.target_height_m - roof:.1f} m above the roof")

    def new_mission(self) -> None:
        self.stream_since_s = None
        self.setpoint_sent = False
        self.climb = None

    def climb_reference(self, now_s: float) -> Setpoint:
        assert self.climb is not None
        return self.climb.sample(now_s + self.config.setpoint_lead_s)

    # ------------------------------------------------------------------ modes
    def act(self, now_s: float, mode: MissionMode, veh: VehicleState, link: GuidanceLink, stream: Stream,
            last: Setpoint | None) -> bool:
        """The mode's procedure (BEGINNING, ABORT, ENDING); False in the other modes."""
        if mode is MissionMode.ENDING:
            self.end(now_s, link)
        elif mode is MissionMode.BEGINNING:
            self.begin(now_s, veh, link, stream)
        elif mode is MissionMode.ABORT:
            self.abort(now_s, veh, link, stream, last)
        else:
            return False
        return True

    def begin(self, now_s: float, veh: VehicleState, link: GuidanceLink, stream: Stream) -> None:
        """BEGINNING: configure the telemetry streams; on the ground arm and take off; airborne, stream the
        carry-on reference and ask for OFFBOARD as soon as a setpoint has gone out: PX4 accepts OFFBOARD on
        one setpoint younger than COM_OF_LOSS_T (OffboardChecks); the link delivers the setpoint before
        the request sent in the same step."""
        snap = link.snapshot
        if self._streams_configured < STREAM_CONFIG_TRIES and \
                now_s - self._streams_configured_s > STREAM_CONFIG_PERIOD_S:
            self._streams_configured += 1
            self._streams_configured_s = now_s
            link.configure_streams()
        if not snap.armed:
            if snap.landed_state == MAV_LANDED_STATE_ON_GROUND and \
                    now_s - self._last_arm_request_s > ARM_RETRY_S:
                self._last_arm_request_s = now_s
                link.arm()
            return
        if snap.landed_state == MAV_LANDED_STATE_ON_GROUND or snap.flight_mode == "AUTO.TAKEOFF":
            if snap.flight_mode != "AUTO.TAKEOFF" and now_s - self._takeoff_sent_s > TAKEOFF_RETRY_S:
                self._takeoff_sent_s = now_s
                link.takeoff(self.config.takeoff_altitude_m)
            return
        if self.stream_since_s is None:
            self.stream_since_s = now_s
            self._carry_on = None
        if stream(now_s, self.carry_on(now_s, veh)):
            self.setpoint_sent = True
        if snap.flight_mode == "OFFBOARD" or not self.setpoint_sent:
            return
        if now_s - self._last_mode_request_s > OFFBOARD_RETRY_S:
            self._last_mode_request_s = now_s
            self._mode_polled_s = now_s
            link.set_mode("OFFBOARD")
        elif now_s - self._mode_polled_s >= MODE_POLL_S - 1e-9:
            self._mode_polled_s = now_s
            link.request_heartbeat()

    def enter_abort(self, now_s: float, veh: VehicleState | None, last: Setpoint | None) -> None:
        if veh is not None:
            self.abort_since_s = now_s
            self.abort_height_m = veh[0][2] + self.config.abort_climb_m
            self.start_climb(now_s, veh, self.abort_height_m, last)

    def abort(self, now_s: float, veh: VehicleState, link: GuidanceLink, stream: Stream,
              last: Setpoint | None) -> None:
        """ABORT: brake and climb ``abort_climb_m``, hold; after ABORT_LOITER_AFTER_S, PX4's Hold."""
        if self.abort_since_s is None:
            self.abort_since_s = now_s
            self.abort_height_m = veh[0][2] + self.config.abort_climb_m
        if self.climb is None:
            self.start_climb(now_s, veh, self.abort_height_m, last)
        stream(now_s, self.climb_reference(now_s))
        if link.snapshot.flight_mode == "OFFBOARD" and now_s - self.abort_since_s > ABORT_LOITER_AFTER_S and \
                now_s - self._last_mode_request_s > LOITER_RETRY_S:
            self._last_mode_request_s = now_s
            link.set_mode("AUTO.LOITER")

    def end(self, now_s: float, link: GuidanceLink) -> None:
        """ENDING: disarm on the roof."""
        if link.snapshot.armed and now_s - self._disarm_sent_s > DISARM_RETRY_S:
            self._disarm_sent_s = now_s
            link.disarm()
