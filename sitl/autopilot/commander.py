"""PX4-style commander: flight modes, arming, offboard rules and the offboard-loss failsafe.

Pure logic: every method takes the time ``now_s`` (seconds, sim or wall, monotonic) as an argument, there
are no sockets and no clocks. ``update(now_s, est)`` returns the ``TrajectorySetpoint`` the flight
controller should track in the current mode (``None`` when disarmed).

Behaviour (PX4 semantics where PX4 has them):

* Offboard signal (PX4's OffboardChecks): the last offboard setpoint is younger than COM_OF_LOSS_T and the
  estimate each of its kinds needs is valid (position: local position, velocity: local velocity,
  acceleration: attitude). One setpoint suffices: there is no minimum history.
* OFFBOARD can be entered, and armed in, only with the offboard signal.
* In OFFBOARD, the signal lost -> failsafe COM_OBL_RC_ACT at once (default 5 Hold; the intended mode is
  replaced: setpoints coming back do not return to OFFBOARD). In that failsafe Hold, no new mode command
  for COM_OBL_LAND_T (this SITL's parameter) -> AUTO.LAND.
* AUTO.TAKEOFF climbs at MPC_TKO_SPEED to MIS_TAKEOFF_ALT above the takeoff point, then AUTO.LOITER.
* AUTO.LOITER / POSCTL / MANUAL (no RC: centred sticks) brake with MPC_ACC_HOR and hold the stopping point.
* AUTO.LAND brakes horizontally, holds x, y and descends at MPC_LAND_SPEED until the land detector fires.
* Auto-disarm COM_DISARM_LAND s after landing (any mode, once airborne since arming).
* AUTO.RTL: brake, climb to RTL_RETURN_ALT, fly home at MPC_XY_CRUISE, land.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum, IntEnum

from companion.common.frames import Vec3, quat_to_euler
from sitl.autopilot.land_detector import LandDetector
from sitl.autopilot.params import ParamStore
from sitl.types import EstimatedState, TrajectorySetpoint

# -- PX4 custom_mode -------------------------------------------------------------------------------
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7

PX4_AUTO_READY = 1
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6
PX4_AUTO_FOLLOW_TARGET = 8
PX4_AUTO_PRECLAND = 9

BRAKE_MIN_SPEED_M_S = 0.05
BRAKE_ACC_VERT_M_S2 = 2.0
CLIMB_INTENT_VZ_M_S = -0.2
CLIMB_INTENT_DZ_M = 0.3
TAKEOFF_DONE_TOL_M = 0.2
RAMP_ACC_M_S2 = 2.0


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode word: (sub << 24) | (main << 16)."""
    return ((int(sub) & 0xFF) << 24) | ((int(main) & 0xFF) << 16)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """custom_mode -> (main, sub)."""
    cm = int(custom_mode) & 0xFFFFFFFF
    return (cm >> 16) & 0xFF, (cm >> 24) & 0xFF


class FlightMode(Enum):
    """The modes this autopilot implements, valued (PX4 main mode, PX4 sub mode)."""

    MANUAL = (PX4_MAIN_MANUAL, 0)
    POSCTL = (PX4_MAIN_POSCTL, 0)
    AUTO_TAKEOFF = (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF)
    AUTO_LOITER = (PX4_MAIN_AUTO, PX4_AUTO_LOITER)
    AUTO_RTL = (PX4_MAIN_AUTO, PX4_AUTO_RTL)
    AUTO_LAND = (PX4_MAIN_AUTO, PX4_AUTO_LAND)
    OFFBOARD = (PX4_MAIN_OFFBOARD, 0)

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]

    @property
    def custom_mode(self) -> int:
        return encode_custom_mode(self.main, self.sub)

    @property
    def is_auto(self) -> bool:
        return self.main == PX4_MAIN_AUTO

    @property
    def px4_name(self) -> str:
        return {"AUTO_TAKEOFF": "AUTO.TAKEOFF", "AUTO_LOITER": "AUTO.LOITER", "AUTO_RTL": "AUTO.RTL",
                "AUTO_LAND": "AUTO.LAND"}.get(self.name, self.name)

    @classmethod
    def from_main_sub(cls, main: int, sub: int = 0) -> FlightMode | None:
        if main != PX4_MAIN_AUTO:
            sub = 0
        for m in cls:
            if m.value == (main, sub):
                return m
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode | None:
        return cls.from_main_sub(*decode_custom_mode(custom_mode))


class MavResult(IntEnum):
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class SystemStatus(IntEnum):
    """MAV_STATE values the commander reports."""

    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5


@dataclass(frozen=True, slots=True)
class Health:
    """Pre-arm health the glue derives from the estimator and sensors."""

    estimator_ok: bool = True
    gps_ok: bool = True
    detail: str = ""

    # the estimate validities PX4's offboard check reads (failsafe_flags): this SITL's estimator has an
    # attitude while it runs, a local position and velocity once GPS has a fix
    @property
    def attitude_valid(self) -> bool:
        return self.estimator_ok

    @property
    def local_position_valid(self) -> bool:
        return self.estimator_ok and self.gps_ok

    @property
    def local_velocity_valid(self) -> bool:
        return self.estimator_ok and self.gps_ok


@dataclass(frozen=True, slots=True)
class OffboardControlMode:
    """PX4's offboard_control_mode as its MAVLink receiver publishes it for a SET_POSITION_TARGET_LOCAL_NED:
    when it arrived and the setpoint kinds it uses (a vector not all NaN)."""

    t_s: float
    position: bool
    velocity: bool
    acceleration: bool

    @classmethod
    def of(cls, t_s: float, sp: TrajectorySetpoint) -> OffboardControlMode:
        return cls(t_s, _any_finite(sp.position_ned_m), _any_finite(sp.velocity_ned_m_s),
                   _any_finite(sp.acceleration_ned_m_s2))

    @property
    def any(self) -> bool:
        return self.position or self.velocity or self.acceleration


def offboard_signal(ocm: OffboardControlMode | None, now_s: float, loss_t_s: float,
                    health: Health) -> tuple[bool, str]:
    """(available, why not); PX4: commander/HealthAndArmingChecks/checks/offboardCheck.cpp, checkAndReport."""
    if ocm is None or not ocm.any:
        return False, "no offboard setpoint"
    if not now_s < ocm.t_s + loss_t_s:
        return False, f"last offboard setpoint {now_s - ocm.t_s:.2f} s old (COM_OF_LOSS_T {loss_t_s:g} s)"
    if ocm.position and not health.local_position_valid:
        return False, "position setpoint without a valid local position"
    if ocm.velocity and not health.local_velocity_valid:
        return False, "velocity setpoint without a valid local velocity"
    if ocm.acceleration and not health.attitude_valid:
        return False, "acceleration setpoint without a valid attitude"
    return True, "ok"


@dataclass(frozen=True, slots=True)
class ModeChange:
    t_s: float
    mode: FlightMode
    previous: FlightMode
    reason: str
    failsafe: bool = False


@dataclass(frozen=True, slots=True)
class ArmingChange:
    t_s: float
    armed: bool
    reason: str


ModeListener = Callable[[ModeChange], None]
ArmingListener = Callable[[ArmingChange], None]

ArmableModes = frozenset({FlightMode.MANUAL, FlightMode.POSCTL, FlightMode.AUTO_TAKEOFF,
                          FlightMode.AUTO_LOITER, FlightMode.OFFBOARD})


def _finite3(v: Vec3) -> bool:
    return all(math.isfinite(c) for c in v)


def _any_finite(v: Vec3) -> bool:
    return any(math.isfinite(c) for c in v)


def _yaw_of(est: EstimatedState) -> float:
    return quat_to_euler(est.attitude_q)[2]


class _Brake:
    """Constant deceleration from v0 to rest; position/velocity/acceleration setpoint ramp."""

    def __init__(self, t0_s: float, p0: Vec3, v0: Vec3, acc_hor_m_s2: float, horizontal_only: bool) -> None:
        self.t0, self.p0 = t0_s, p0
        v = (v0[0], v0[1], 0.0 if horizontal_only else v0[2])
        self.v0 = v if math.hypot(*v) > BRAKE_MIN_SPEED_M_S else (0.0, 0.0, 0.0)
        t_h = math.hypot(self.v0[0], self.v0[1]) / acc_hor_m_s2
        t_v = abs(self.v0[2]) / BRAKE_ACC_VERT_M_S2
        self.duration_s = max(t_h, t_v)

    def stop_point(self) -> Vec3:
        t = self.duration_s
        return tuple(p + v * t / 2.0 for p, v in zip(self.p0, self.v0, strict=True))  # type: ignore[return-value]

    def at(self, now_s: float) -> tuple[Vec3, Vec3, Vec3]:
        big_t = self.duration_s
        if big_t <= 0.0:
            return self.p0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        tau = min(max(now_s - self.t0, 0.0), big_t)
        k = 1.0 - tau / big_t
        pos = tuple(p + v * (tau - tau * tau / (2.0 * big_t)) for p, v in zip(self.p0, self.v0, strict=True))
        vel = tuple(v * k for v in self.v0)
        acc = tuple((-v / big_t) if tau < big_t else 0.0 for v in self.v0)
        return pos, vel, acc  # type: ignore[return-value]

    def done(self, now_s: float) -> bool:
        return now_s - self.t0 >= self.duration_s


class _Ramp:
    """Straight line start -> end, trapezoidal speed profile (speed, RAMP_ACC_M_S2), rest to rest."""

    def __init__(self, t0_s: float, start: Vec3, end: Vec3, speed_m_s: float) -> None:
        self.t0, self.start, self.end = t0_s, start, end
        d = tuple(e - s for s, e in zip(start, end, strict=True))
        self.length = math.sqrt(sum(c * c for c in d))
        self.dir = tuple(c / self.length for c in d) if self.length > 1e-9 else (0.0, 0.0, 0.0)
        a, v = RAMP_ACC_M_S2, max(speed_m_s, 1e-3)
        if self.length < v * v / a:     # triangle profile
            v = math.sqrt(self.length * a)
        self.v, self.a = v, a
        self.t_acc = v / a
        self.t_cruise = (self.length - v * self.t_acc) / v if v > 0 else 0.0
        self.duration_s = 2.0 * self.t_acc + max(self.t_cruise, 0.0)

    def at(self, now_s: float) -> tuple[Vec3, Vec3, Vec3]:
        t = min(max(now_s - self.t0, 0.0), self.duration_s)
        a, v, ta, tc = self.a, self.v, self.t_acc, max(self.t_cruise, 0.0)
        if self.length <= 1e-9:
            return self.end, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        if t < ta:
            s, sv, sa = 0.5 * a * t * t, a * t, a
        elif t < ta + tc:
            s, sv, sa = 0.5 * a * ta * ta + v * (t - ta), v, 0.0
        elif t < self.duration_s:
            td = self.duration_s - t
            s, sv, sa = self.length - 0.5 * a * td * td, a * td, -a
        else:
            s, sv, sa = self.length, 0.0, 0.0
        pos = tuple(p + d * s for p, d in zip(self.start, self.dir, strict=True))
        return pos, tuple(d * sv for d in self.dir), tuple(d * sa for d in self.dir)  # type: ignore[return-value]

    def done(self, now_s: float) -> bool:
        return now_s - self.t0 >= self.duration_s


class Commander:
    """Modes, arming and failsafes. See the module docstring for the behaviour."""

    def __init__(self, params: ParamStore, *, land_detector: LandDetector | None = None) -> None:
        self.params = params
        self.land_detector = land_detector or LandDetector()
        self.armed = False
        self.mode = FlightMode.POSCTL
        self.failsafe = False
        self.health = Health()
        self.mode_changes: list[ModeChange] = []
        self.arming_changes: list[ArmingChange] = []
        self.current_setpoint: TrajectorySetpoint | None = None
        self.ground_idle = False      # armed, landed, no climb intended: rotors at idle
        self._mode_listeners: list[ModeListener] = []
        self._arming_listeners: list[ArmingListener] = []
        self._last_est: EstimatedState | None = None
        self._landed_state = LandedState.ON_GROUND
        # the last offboard setpoint and its offboard_control_mode
        self._ocm: OffboardControlMode | None = None
        self._offboard_sp: TrajectorySetpoint | None = None
        # mode-specific state (set up lazily in update())
        self._setup_pending = True
        self._hold: _Brake | None = None
        self._hold_yaw = math.nan
        self._hold_target: Vec3 | None = None
        self._velocity_hold: tuple[Vec3, float] | None = None   # airborne start: (velocity, altitude z)
        self._takeoff_alt_m = math.nan
        self._takeoff_ramp: _Ramp | None = None
        self._rtl_phase = ""
        self._rtl_ramp: _Ramp | None = None
        self._rtl_z = 0.0
        self._failsafe_since: float | None = None
        self._airborne_since_arm = False
        self._airborne_start = False
        self._landed_since: float | None = None

    # -- listeners ----------------------------------------------------------------------------
    def add_mode_listener(self, cb: ModeListener) -> None:
        self._mode_listeners.append(cb)

    def add_arming_listener(self, cb: ArmingListener) -> None:
        self._arming_listeners.append(cb)

    def set_health(self, health: Health) -> None:
        self.health = health

    # -- status -------------------------------------------------------------------------------
    @property
    def landed(self) -> bool:
        return self.land_detector.landed

    @property
    def landed_state(self) -> LandedState:
        return self._landed_state

    @property
    def system_status(self) -> SystemStatus:
        if not self.armed:
            return SystemStatus.STANDBY
        return SystemStatus.CRITICAL if self.failsafe else SystemStatus.ACTIVE

    def offboard_available(self, now_s: float) -> tuple[bool, str]:
        """PX4's offboard signal now: (available, why not); see ``offboard_signal``."""
        return offboard_signal(self._ocm, now_s, self.params.get_float("COM_OF_LOSS_T"), self.health)

    def can_arm(self, now_s: float, force: bool = False) -> tuple[bool, str]:
        if not force:
            detail = f": {self.health.detail}" if self.health.detail else ""
            if not self.health.estimator_ok:
                return False, "estimator not ready" + detail
            if not self.health.gps_ok:
                return False, "no GPS fix" + detail
        if self.mode not in ArmableModes:
            return False, f"arming not allowed in {self.mode.px4_name}"
        if self.mode is FlightMode.OFFBOARD:
            # PX4: ModeChecks make OFFBOARD unarmable without the offboard signal (modeCheck.cpp)
            ok, why = self.offboard_available(now_s)
            if not ok:
                return False, f"no offboard signal: {why}"
        if not force and not self.land_detector.landed and not self._airborne_start:
            return False, "not landed"
        return True, "ok"

    # -- commands -----------------------------------------------------------------------------
    def arm(self, now_s: float, force: bool = False) -> tuple[MavResult, str]:
        if self.armed:
            return MavResult.ACCEPTED, "already armed"
        ok, reason = self.can_arm(now_s, force)
        if not ok:
            return MavResult.TEMPORARILY_REJECTED, f"arming denied: {reason}"
        self._set_armed(now_s, True, "forced arm" if force else "arm command")
        return MavResult.ACCEPTED, "armed"

    def disarm(self, now_s: float, force: bool = False) -> tuple[MavResult, str]:
        if not self.armed:
            return MavResult.ACCEPTED, "already disarmed"
        if not force and not self.land_detector.landed:
            return MavResult.TEMPORARILY_REJECTED, "disarming denied: not landed"
        self._set_armed(now_s, False, "forced disarm" if force else "disarm command")
        return MavResult.ACCEPTED, "disarmed"

    def set_mode(self, now_s: float, mode: FlightMode, reason: str = "commanded") -> tuple[MavResult, str]:
        if mode is FlightMode.AUTO_TAKEOFF:
            return self.takeoff(now_s)
        if mode is FlightMode.OFFBOARD:
            ok, why = self.offboard_available(now_s)
            if not ok:
                return MavResult.TEMPORARILY_REJECTED, f"offboard denied: no offboard signal: {why}"
        if mode is self.mode and not self.failsafe and self._velocity_hold is None:
            return MavResult.ACCEPTED, "already in mode"
        self._enter(now_s, mode, reason)
        return MavResult.ACCEPTED, f"mode {mode.px4_name}"

    def takeoff(self, now_s: float, alt_m: float = math.nan) -> tuple[MavResult, str]:
        if math.isnan(alt_m):
            alt_m = self.params.get_float("MIS_TAKEOFF_ALT")
        if not math.isfinite(alt_m) or not 0.0 < alt_m <= 1000.0:
            return MavResult.DENIED, f"takeoff denied: altitude {alt_m} m"
        self._takeoff_alt_m = float(alt_m)
        self._enter(now_s, FlightMode.AUTO_TAKEOFF, f"takeoff to {alt_m:.1f} m")
        return MavResult.ACCEPTED, "takeoff"

    def land(self, now_s: float) -> tuple[MavResult, str]:
        if self.mode is FlightMode.AUTO_LAND and not self.failsafe:
            return MavResult.ACCEPTED, "already landing"
        self._enter(now_s, FlightMode.AUTO_LAND, "land command")
        return MavResult.ACCEPTED, "land"

    def offboard_setpoint(self, now_s: float, sp: TrajectorySetpoint) -> bool:
        """Record an offboard setpoint; returns False (ignored) if it has no finite pos/vel/acc field
        (PX4's receiver publishes offboard_control_mode only for one that has)."""
        ocm = OffboardControlMode.of(now_s, sp)
        if not ocm.any:
            return False
        self._ocm = ocm
        self._offboard_sp = sp
        return True

    def start_airborne(self, now_s: float, est: EstimatedState, velocity_ned_m_s: Vec3) -> None:
        """Scenario airborne start: armed, POSCTL holding this velocity at the current altitude."""
        self._last_est = est
        self._airborne_start = True
        self.land_detector.reset(landed=False)
        self._velocity_hold = ((float(velocity_ned_m_s[0]), float(velocity_ned_m_s[1]), 0.0),
                               float(est.position_ned_m[2]))
        self._hold_yaw = _yaw_of(est)
        prev = self.mode
        self.mode = FlightMode.POSCTL
        self.failsafe = False
        self._setup_pending = False
        self._record_mode(ModeChange(now_s, self.mode, prev, "airborne start (velocity hold)"))
        if not self.armed:
            self._set_armed(now_s, True, "airborne start")
        self._airborne_since_arm = True
        self._landed_state = LandedState.IN_AIR

    # -- the periodic step --------------------------------------------------------------------
    def update(self, now_s: float, est: EstimatedState) -> TrajectorySetpoint | None:
        self._last_est = est
        landed = self.land_detector.update(now_s, est, climb_intended=self._climb_intended(est))
        if self.armed and not landed:
            self._airborne_since_arm = True
            self._airborne_start = False

        if self.armed:
            self._check_failsafes(now_s)
        if self._setup_pending:
            self._setup(now_s, est)
        sp = self._mode_setpoint(now_s, est) if self.armed else None
        if self.armed:
            self._mode_progress(now_s, est)
        self._update_landed_state()

        if self.armed and landed and self._airborne_since_arm:
            if self._landed_since is None:
                self._landed_since = now_s
            t_disarm = self.params.get_float("COM_DISARM_LAND")
            if t_disarm > 0.0 and now_s - self._landed_since >= t_disarm:
                self._set_armed(now_s, False, f"auto-disarm {t_disarm:g} s after landing")
                sp = None
                self._update_landed_state()
        else:
            self._landed_since = None
        # PX4's "ground contact"/landed behaviour: spool down to idle instead of fighting the surface
        # (the integrators of any controller would otherwise wind up against the ground reaction)
        self.ground_idle = bool(self.armed and landed and not self._climb_intended(est))
        self.current_setpoint = sp
        return sp

    # -- internals ----------------------------------------------------------------------------
    def _set_armed(self, now_s: float, armed: bool, reason: str) -> None:
        self.armed = armed
        if armed:
            self._airborne_since_arm = False
            self._setup_pending = self._velocity_hold is None
            self._landed_since = None
        else:
            self.failsafe = False
            self._failsafe_since = None
            self._velocity_hold = None
            self._airborne_start = False
            self.current_setpoint = None
        ch = ArmingChange(now_s, armed, reason)
        self.arming_changes.append(ch)
        for cb in list(self._arming_listeners):
            cb(ch)

    def _record_mode(self, ch: ModeChange) -> None:
        self.mode_changes.append(ch)
        for cb in list(self._mode_listeners):
            cb(ch)

    def _enter(self, now_s: float, mode: FlightMode, reason: str, failsafe: bool = False) -> None:
        prev = self.mode
        self.mode = mode
        self.failsafe = failsafe
        self._failsafe_since = now_s if failsafe else None
        self._velocity_hold = None
        self._setup_pending = True
        self._record_mode(ModeChange(now_s, mode, prev, reason, failsafe))

    def _check_failsafes(self, now_s: float) -> None:
        if self.mode is FlightMode.OFFBOARD:
            # PX4 Failsafe::checkModeFallback: the offboard signal lost -> COM_OBL_RC_ACT at once (no delay)
            ok, why = self.offboard_available(now_s)
            if not ok:
                action = self.params.get_int("COM_OBL_RC_ACT")
                target = {0: FlightMode.POSCTL, 1: FlightMode.POSCTL, 2: FlightMode.POSCTL,
                          3: FlightMode.AUTO_RTL, 4: FlightMode.AUTO_LAND}.get(action, FlightMode.AUTO_LAND)
                if action == 5:
                    target = FlightMode.AUTO_LOITER
                self._enter(now_s, target, f"failsafe: offboard signal lost: {why}", failsafe=True)
                return
        if (self.failsafe and self.mode is FlightMode.AUTO_LOITER and self._failsafe_since is not None
                and now_s - self._failsafe_since > self.params.get_float("COM_OBL_LAND_T")):
            self._enter(now_s, FlightMode.AUTO_LAND,
                        f"failsafe: no command for {self.params.get_float('COM_OBL_LAND_T'):g} s in Hold -> "
                        "AUTO.LAND", failsafe=True)

    def _climb_intended(self, est: EstimatedState) -> bool:
        if not self.armed:
            return False
        if self.mode is FlightMode.AUTO_TAKEOFF:
            return True
        sp = self.current_setpoint
        if self.mode is FlightMode.OFFBOARD and self._offboard_sp is not None:
            sp = self._offboard_sp
        if sp is None:
            return False
        vz, pz, az = sp.velocity_ned_m_s[2], sp.position_ned_m[2], sp.acceleration_ned_m_s2[2]
        return ((math.isfinite(vz) and vz < CLIMB_INTENT_VZ_M_S)
                or (math.isfinite(pz) and pz < est.position_ned_m[2] - CLIMB_INTENT_DZ_M)
                or (math.isfinite(az) and az < -1.0))

    def _setup(self, now_s: float, est: EstimatedState) -> None:
        self._setup_pending = False
        p, v = est.position_ned_m, est.velocity_ned_m_s
        self._hold_yaw = _yaw_of(est)
        acc = self.params.get_float("MPC_ACC_HOR")
        mode = self.mode
        self._hold = None
        if mode is FlightMode.AUTO_TAKEOFF:
            alt = self._takeoff_alt_m if math.isfinite(self._takeoff_alt_m) else \
                self.params.get_float("MIS_TAKEOFF_ALT")
            target_z = p[2] - alt if self.land_detector.landed else min(p[2], -alt)
            self._takeoff_ramp = _Ramp(now_s, p, (p[0], p[1], target_z),
                                       self.params.get_float("MPC_TKO_SPEED"))
        elif mode is FlightMode.AUTO_LOITER and self._hold_target is not None:
            self._hold = _Brake(now_s, self._hold_target, (0.0, 0.0, 0.0), acc, False)
        elif mode is FlightMode.AUTO_LAND:
            self._hold = _Brake(now_s, p, v, acc, horizontal_only=True)
        elif mode is FlightMode.AUTO_RTL:
            self._hold = _Brake(now_s, p, v, acc, horizontal_only=False)
            self._rtl_phase = "brake"
            self._rtl_z = min(p[2], -self.params.get_float("RTL_RETURN_ALT"))
        elif mode is not FlightMode.OFFBOARD:
            if self.land_detector.landed:   # on the ground: hold where we are, no braking
                self._hold = _Brake(now_s, p, (0.0, 0.0, 0.0), acc, False)
            else:
                self._hold = _Brake(now_s, p, v, acc, horizontal_only=False)
        self._hold_target = None

    def _mode_setpoint(self, now_s: float, est: EstimatedState) -> TrajectorySetpoint | None:
        mode = self.mode
        if mode is FlightMode.OFFBOARD:
            return self._offboard_tracked()
        if self._velocity_hold is not None:
            vel, z = self._velocity_hold
            return TrajectorySetpoint(position_ned_m=(math.nan, math.nan, z), velocity_ned_m_s=vel,
                                      yaw_rad=self._hold_yaw)
        if mode is FlightMode.AUTO_TAKEOFF and self._takeoff_ramp is not None:
            pos, vel, acc = self._takeoff_ramp.at(now_s)
            return TrajectorySetpoint(pos, vel, acc, self._hold_yaw)
        if mode is FlightMode.AUTO_LAND or (mode is FlightMode.AUTO_RTL and self._rtl_phase == "land"):
            return self._land_setpoint(now_s)
        if mode is FlightMode.AUTO_RTL and self._rtl_phase in ("climb", "cruise") and self._rtl_ramp:
            pos, vel, acc = self._rtl_ramp.at(now_s)
            return TrajectorySetpoint(pos, vel, acc, self._hold_yaw)
        if self._hold is None:
            self._hold = _Brake(now_s, est.position_ned_m, (0.0, 0.0, 0.0), 1.0, False)
        pos, vel, acc = self._hold.at(now_s)
        return TrajectorySetpoint(pos, vel, acc, self._hold_yaw)

    def _land_setpoint(self, now_s: float) -> TrajectorySetpoint:
        assert self._hold is not None
        pos, vel, acc = self._hold.at(now_s)
        speed = self.params.get_float("MPC_LAND_SPEED")
        return TrajectorySetpoint((pos[0], pos[1], math.nan), (vel[0], vel[1], speed),
                                  (acc[0], acc[1], math.nan), self._hold_yaw)

    def _offboard_tracked(self) -> TrajectorySetpoint | None:
        sp = self._offboard_sp
        if sp is None:
            return None
        vmax = self.params.get_float("MPC_XY_VEL_MAX")
        vx, vy, vz = sp.velocity_ned_m_s
        if math.isfinite(vx) and math.isfinite(vy) and vmax > 0.0:
            h = math.hypot(vx, vy)
            if h > vmax:
                sp = TrajectorySetpoint(sp.position_ned_m, (vx * vmax / h, vy * vmax / h, vz),
                                        sp.acceleration_ned_m_s2, sp.yaw_rad)
        return sp

    def _mode_progress(self, now_s: float, est: EstimatedState) -> None:
        p = est.position_ned_m
        if self.mode is FlightMode.AUTO_TAKEOFF and self._takeoff_ramp is not None:
            r = self._takeoff_ramp
            if r.done(now_s) and abs(p[2] - r.end[2]) < TAKEOFF_DONE_TOL_M:
                self._hold_target = r.end
                self._takeoff_ramp = None
                self._enter(now_s, FlightMode.AUTO_LOITER, "takeoff complete")
        elif self.mode is FlightMode.AUTO_RTL:
            if self._rtl_phase == "brake" and self._hold is not None and self._hold.done(now_s):
                start = self._hold.stop_point()
                self._rtl_phase = "climb"
                self._rtl_ramp = _Ramp(now_s, start, (start[0], start[1], min(start[2], self._rtl_z)),
                                       self.params.get_float("MPC_TKO_SPEED"))
            elif self._rtl_phase == "climb" and self._rtl_ramp is not None and self._rtl_ramp.done(now_s):
                start = self._rtl_ramp.end
                self._rtl_phase = "cruise"
                self._rtl_ramp = _Ramp(now_s, start, (0.0, 0.0, start[2]),
                                       self.params.get_float("MPC_XY_CRUISE"))
            elif self._rtl_phase == "cruise" and self._rtl_ramp is not None and self._rtl_ramp.done(now_s):
                self._rtl_phase = "land"
                self._hold = _Brake(now_s, self._rtl_ramp.end, (0.0, 0.0, 0.0), 1.0, False)

    def _update_landed_state(self) -> None:
        if self.land_detector.landed:
            taking_off = self.armed and self.mode is FlightMode.AUTO_TAKEOFF
            self._landed_state = LandedState.TAKEOFF if taking_off else LandedState.ON_GROUND
        elif self.mode is FlightMode.AUTO_TAKEOFF:
            self._landed_state = LandedState.TAKEOFF
        elif self.mode is FlightMode.AUTO_LAND or (
                self.mode is FlightMode.AUTO_RTL and self._rtl_phase == "land"):
            self._landed_state = LandedState.LANDING
        else:
            self._landed_state = LandedState.IN_AIR


__all__ = ["ArmingChange", "Commander", "FlightMode", "Health", "LandedState", "MavResult", "ModeChange",
           "OffboardControlMode", "SystemStatus", "decode_custom_mode", "encode_custom_mode",
           "offboard_signal"]
