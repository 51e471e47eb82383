"""The autopilot's controller: runs the chosen cascade (INDI or PID) at its loop rates.

``FlightController.update`` is called by the simulation at the IMU rate (500 Hz in the SITL) with the current
estimate and IMU sample; the inner loop runs every call, the outer loop every ``outer_decimation``
calls (250 Hz in the SITL, ``sitl.simulation.OUTER_DECIMATION``; the defaults 1000 Hz / 5 give 200 Hz).
Disarmed -> all rotors 0 (motors stopped); armed without a setpoint -> hold the position/yaw of the
moment the setpoint went missing (PX4 failsafe-like "hold").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.common.frames import quat_to_euler
from sitl.autopilot.indi import IndiGains, IndiInnerLoop, IndiOuterLoop, validate_gains
from sitl.autopilot.pid import PidGains, PidInnerLoop, PidOuterLoop
from sitl.dynamics.frozen import fast_constructor
from sitl.types import (
    GRAVITY_M_S2,
    AttitudeThrustSetpoint,
    EstimatedState,
    ImuSample,
    QuadrotorParams,
    RotorCommand,
    TrajectorySetpoint,
)

STOPPED = RotorCommand((0.0, 0.0, 0.0, 0.0))


@dataclass(frozen=True, slots=True)
class ControlSaturation:
    """tilt_limited: the attitude setpoint was cut to the tilt limit (MPC_TILTMAX_AIR); thrust_limited: its
    thrust to the usable range (90 % of full thrust at most); mixer_saturated: a rotor reached its limit
    and the mix gave up thrust, then roll/pitch, then yaw (attitude first, PX4's order)."""

    tilt_limited: bool
    thrust_limited: bool
    mixer_saturated: bool
_make_rotor_command = fast_constructor(RotorCommand)    # one per control tick (500 Hz)
CONTROLLER_KINDS = ("indi", "pid")


class FlightController:
    """Cascade position/attitude controller of the SITL autopilot.

    params: vehicle; kind: "indi" (paper §4.4) or "pid" (baseline with the same bandwidths);
    gains: IndiGains (both kinds use its proportional gains/limits); pid_gains: PID integrators;
    rate_hz: call rate of ``update`` (IMU rate), Hz; outer_decimation: outer loop every N calls.
    """

    def __init__(self, params: QuadrotorParams, kind: str = "indi", gains: IndiGains | None = None,
                 pid_gains: PidGains | None = None, rate_hz: float = 1000.0, outer_decimation: int = 5,
                 uf_source: str = "measured") -> None:
        if kind not in CONTROLLER_KINDS:
            raise ValueError(f"controller kind must be one of {CONTROLLER_KINDS}, got {kind!r}")
        self.params = params
        self.kind = kind
        self.gains = gains or IndiGains()
        validate_gains(self.gains)
        self.rate_hz = float(rate_hz)
        self.outer_decimation = int(outer_decimation)
        outer_hz = self.rate_hz / self.outer_decimation
        self._outer: IndiOuterLoop | PidOuterLoop
        self._inner: IndiInnerLoop | PidInnerLoop
        if kind == "indi":
            self._outer = IndiOuterLoop(params, self.gains, self.rate_hz, uf_source)
            self._inner = IndiInnerLoop(params, self.gains, self.rate_hz)
        else:
            self._outer = PidOuterLoop(params, self.gains, pid_gains, outer_hz)
            self._inner = PidInnerLoop(params, self.gains, pid_gains, self.rate_hz)
        self._indi = isinstance(self._outer, IndiOuterLoop)
        self._armed_prev = False
        self.reset()

    @property
    def last_attitude_setpoint(self) -> AttitudeThrustSetpoint | None:
        """Latest outer-loop output (for telemetry: ATTITUDE_TARGET)."""
        return self._att_sp

    @property
    def saturation(self) -> ControlSaturation | None:
        """What the INDI loops gave up at their last update (like PX4's control_allocator_status);
        None for the PID baseline."""
        outer, inner = self._outer, self._inner
        if isinstance(outer, IndiOuterLoop) and isinstance(inner, IndiInnerLoop):
            return ControlSaturation(outer.tilt_limited, outer.thrust_limited, inner.saturated)
        return None

    def set_gains(self, gains: IndiGains) -> None:
        """Apply new gains (from the parameter protocol) without resetting the loops."""
        validate_gains(gains)
        self.gains = gains
        outer, inner = self._outer, self._inner
        if isinstance(outer, IndiOuterLoop) and isinstance(inner, IndiInnerLoop):
            outer.set_gains(gains)
            inner.set_gains(gains)
        else:
            outer.gains = gains
            inner.gains = gains

    def reset(self, airborne: bool = True, est: EstimatedState | None = None) -> None:
        """Reset filters/integrators; ``airborne``: actuator model at hover speed, else at idle."""
        p = self.params
        w = p.hover_rotor_speed_rad_s if airborne else p.rotor_speed_min_rad_s
        thrust = 4.0 * p.thrust_coeff_n_s2 * w * w
        roll = pitch = 0.0
        rate = (0.0, 0.0, 0.0)
        if est is not None:
            roll, pitch, _ = quat_to_euler(est.attitude_q)
            rate = est.angular_velocity_frd_rad_s
        outer, inner = self._outer, self._inner
        if isinstance(outer, IndiOuterLoop) and isinstance(inner, IndiInnerLoop):
            outer.reset(roll, pitch, thrust,
                        (0.0, 0.0, 0.0) if airborne else (0.0, 0.0, 0.0))
            inner.reset(w, rate)
        elif isinstance(outer, PidOuterLoop) and isinstance(inner, PidInnerLoop):
            outer.reset()
            inner.reset(rate)
        self._tick = 0
        self._att_sp: AttitudeThrustSetpoint | None = None
        self._hold_sp: TrajectorySetpoint | None = None
        self._armed_prev = True

    def update(self, t_s: float, est: EstimatedState, imu: ImuSample, setpoint: TrajectorySetpoint | None,
               armed: bool, ground_idle: bool = False) -> RotorCommand:
        """One control tick (call at ``rate_hz``): rotor speed commands in rad/s.

        ground_idle: landed with no climb intended: rotors at their minimum speed and the loops reset,
        so nothing winds up against the ground (re-armed on the next tick without it)."""
        if not armed:
            self._armed_prev = False
            self._att_sp = None
            return STOPPED
        if ground_idle:
            self._armed_prev = False          # re-initialise the loops when flight resumes
            self._att_sp = None
            w = self.params.rotor_speed_min_rad_s
            return RotorCommand((w, w, w, w))
        if not self._armed_prev:
            self.reset(airborne=False, est=est)
        if setpoint is None:
            if self._hold_sp is None:
                p = est.position_ned_m
                self._hold_sp = TrajectorySetpoint(position_ned_m=p, velocity_ned_m_s=(0.0, 0.0, 0.0),
                                                   yaw_rad=quat_to_euler(est.attitude_q)[2])
            setpoint = self._hold_sp
        else:
            self._hold_sp = None
        outer = self._outer
        if self._indi:
            q = est.attitude_q
            w, x, y, z = q
            roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
            sp = 2.0 * (w * y - z * x)
            sp = sp if sp < 1.0 else 1.0           # max(-1, min(1, sp)) as comparisons (same result)
            pitch = math.asin(sp if sp > -1.0 else -1.0)
            # measured kinematic acceleration from this IMU sample (a = R f + g)
            fx, fy, fz = imu.specific_force_frd_m_s2
            an = (1.0 - 2.0 * (y * y + z * z)) * fx + 2.0 * (x * y - w * z) * fy + 2.0 * (x * z + w * y) * fz
            ae = 2.0 * (x * y + w * z) * fx + (1.0 - 2.0 * (x * x + z * z)) * fy + 2.0 * (y * z - w * x) * fz
            ad = 2.0 * (x * z - w * y) * fx + 2.0 * (y * z + w * x) * fy \
                + (1.0 - 2.0 * (x * x + y * y)) * fz + GRAVITY_M_S2
            # the INDI pair (``_indi``): a flag rather than isinstance on the IMU-rate path
            outer.sample3(an, ae, ad, roll, pitch)   # type: ignore[union-attr]
        if self._tick % self.outer_decimation == 0 or self._att_sp is None:
            if self._indi:
                self._att_sp = outer.update(est, setpoint,   # type: ignore[call-arg]
                                            self._inner.actuator_thrust_n)   # type: ignore[union-attr]
            else:
                self._att_sp = outer.update(est, setpoint)
        self._tick += 1
        cmd = self._inner.update(est.attitude_q, est.angular_velocity_frd_rad_s, self._att_sp)
        return _make_rotor_command(cmd)
