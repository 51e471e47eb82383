"""The touchdown phase of LANDING: the gate's decision, the station above the roof, the descent, the balk, and
the flare's transform of the last setpoints (MPC kinds only).

The gate (``companion.mission.touchdown_gate``) decides; this part turns its state into a reference: while
the gate holds, the vehicle keeps station ``hold_height_m`` above the roof, reached by a finite-time blend
from where the plan was (``blend_to_rest``: position, velocity and acceleration continuous, over the plan's
own time to go where a_max allows); released, it descends on ``descent_profile`` from where the reference
is, at its vertical speed (a release on the way in: ``ArrivalForecast``); a balk returns it to the station.
The flare (``companion.mission.flare``) caps the thrust tilt for the last fraction of a second before
contact.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.guidance.config import GuidanceConfig
from companion.guidance.planning import Replanner
from companion.guidance.records import GuidanceLog, Setpoint
from companion.guidance.vehicle import VehicleState
from companion.mission.flare import GRAVITY_M_S2, DisturbanceObserver, TouchdownFlare, predicted_drag_tilt_deg
from companion.mission.modes import MissionMode
from companion.mission.touchdown_gate import (
    ArrivalForecast,
    GateReason,
    GateState,
    TouchdownGate,
    blend_duration_s,
    blend_to_rest,
    descent_duration_s,
    descent_profile,
)
from companion.mpc import PlanStatus, PlatformPrediction

Prediction = Callable[[float], PlatformPrediction | None]


@dataclass(frozen=True, slots=True)
class TouchdownStep:
    """What a LANDING step of the touchdown phase decided.

    holding: the gate holds (or descends, or gave up): no replans. handled: the step is done (the station
    reference is ``setpoint``, or no setpoint is due); False: fly the plan. out_of_reach: the station cannot
    be kept (the platform outruns the vehicle)."""

    holding: bool = False
    handled: bool = False
    setpoint: Setpoint | None = None
    out_of_reach: bool = False


class TouchdownPhase:
    def __init__(self, config: GuidanceConfig, log: GuidanceLog, replanner: Replanner,
                 prediction: Prediction) -> None:
        self.config = config
        self.log = log
        self._rp = replanner
        self._prediction = prediction
        fl = config.touchdown_flare
        # the wind's drag, from the vehicle's tilt and velocity: the flare's and the gate's wind estimate
        self.disturbance = DisturbanceObserver(fl.observer_time_constant_s, fl.max_sample_gap_s,
                                               up_axis=config.mpc.up_axis)
        self.gate = TouchdownGate(config.touchdown_gate)
        self.flare = TouchdownFlare(config.touchdown_flare, up_axis=config.mpc.up_axis)
        self._h = config.horizontal_axes
        # the station's blend: (since, offset, relative velocity, acceleration, duration per axis)
        self._blend_from: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        # the descent: (since, height above the touchdown point, downward speed) at its start
        self._descent_from: tuple[float, float, float] | None = None
        self._station_accel: tuple[float, np.ndarray] | None = None   # last station feed-forward (t, a)

    @property
    def enabled(self) -> bool:
        return self.config.touchdown_gate.enabled and self.config.kind.plans

    # ------------------------------------------------------------------ transitions
    def on_transition(self, now_s: float) -> tuple[GateState, bool]:
        """A mode change: the flare and the gate start afresh. Returns the gate's state before, and whether
        it was holding the vehicle (the caller's before-a-plan reference restarts from the vehicle then)."""
        self.flare.reset()
        was = self.gate.state
        held = was in (GateState.HOLDING, GateState.RELEASING)
        if was is not GateState.PENDING:
            self.gate.reset(now_s)
            self._blend_from = None
            self._descent_from = None
        return was, held

    # ------------------------------------------------------------------ LANDING step
    def step(self, now_s: float, veh: VehicleState, last_setpoint: Setpoint | None,
             due: bool) -> TouchdownStep:
        gate = self.gate
        gc = self.config.touchdown_gate
        plan = self._rp.plan
        out_of_reach = False
        if gate.state is GateState.PENDING and plan is not None and not self._rp.busy:
            t_go = plan.t_end_s - now_s
            if t_go <= gc.commit_t_go_s:
                d = gate.at_commit(now_s, t_go, self._touchdown_drag_tilt(now_s, veh))
                if not d.go:
                    self.start_hold(now_s, veh, plan_time=True)
                    self.log.event(now_s, f"touchdown gate: hold {gc.hold_height_m:g} m above the roof "
                                          f"({d.reason.value}: platform accel "
                                          f"{d.predicted_accel_m_s2:.2f} m/s^2)")
        plan = self._rp.plan
        if gate.state is GateState.COMMITTED and plan is not None:
            t_go = plan.t_end_s - now_s
            if gate.should_balk(now_s, t_go, math.inf):
                self._balk(now_s, veh, last_setpoint, f"{t_go:.1f} s before touchdown")
        elif gate.state is GateState.RELEASING and self._descent_from is not None:
            height = self._descent(now_s + self.config.setpoint_lead_s)[0]
            if gate.should_balk(now_s, gc.descent_time_s, height):
                self._balk(now_s, veh, last_setpoint, f"{height:.1f} m above the roof")
        if gate.state is GateState.HOLDING:
            out_of_reach = self._keep_station(now_s, veh)
        if gate.state in (GateState.HOLDING, GateState.RELEASING, GateState.EXPIRED):
            if not due:
                return TouchdownStep(holding=True, handled=True, out_of_reach=out_of_reach)
            sp = self._station_reference(now_s)
            return TouchdownStep(holding=True, handled=sp is not None, setpoint=sp, out_of_reach=out_of_reach)
        return TouchdownStep(out_of_reach=out_of_reach)

    def _keep_station(self, now_s: float, veh: VehicleState) -> bool:
        """The gate's decision while holding; True when the station cannot be kept."""
        gate, gc = self.gate, self.config.touchdown_gate
        pred = self._prediction(now_s)
        if pred is None:
            return False
        h = self._h
        pp, vp = pred.predict(now_s)
        off = math.hypot(veh[0][h[0]] - pp[h[0]], veh[0][h[1]] - pp[h[1]])
        rel_v = math.hypot(veh[1][h[0]] - vp[h[0]], veh[1][h[1]] - vp[h[1]])
        since = gate.hold_since_s if gate.hold_since_s is not None else now_s
        d = gate.in_hold(now_s, off, rel_v, flared=self.config.touchdown_flare.enabled,
                         arrival=self._arrival_forecast(now_s, veh))
        out_of_reach = False
        if gate.state is GateState.EXPIRED and d.reason is GateReason.OUT_OF_REACH:
            out_of_reach = True
            self.log.event(now_s, f"touchdown gate: platform out of reach ({gate.lost_s:.1f} s more than "
                                  f"{gc.lost_offset_m:g} m off the roof while holding, offset {off:.1f} m, "
                                  f"platform accel {d.predicted_accel_m_s2:.2f} m/s^2)")
        elif gate.state is GateState.EXPIRED:
            self.log.event(now_s, f"touchdown gate: no calm moment in {gc.give_up_s:g} s (platform accel "
                                  f"{d.predicted_accel_m_s2:.2f} m/s^2)")
        if d.go:
            self.log.event(now_s, f"touchdown gate: descend after {now_s - since:.1f} s ({d.reason.value}: "
                                  f"platform accel {d.predicted_accel_m_s2:.2f} m/s^2, "
                                  f"tilt {d.tilt_deg:.1f} deg, offset {off:.2f} m)")
            self._start_descent(now_s)
        return out_of_reach

    def _arrival_forecast(self, now_s: float, veh: VehicleState) -> ArrivalForecast | None:
        """For a descent started now: how far the station reference will still be from the station point
        (horizontally: what is left of the blend) when the descent passes ``balk_min_height_m``, the
        vehicle's distance from the reference now, and the tilt at touchdown (the wind's trim plus the
        reference's horizontal acceleration then). None without the estimates."""
        if self._blend_from is None:
            return None
        wind_tilt = self._touchdown_drag_tilt(now_s, veh)
        now_ref = self._station_point(now_s, now_s)
        if wind_tilt is None or now_ref is None:
            return None
        gc, h = self.config.touchdown_gate, self._h
        t_sp = now_s + self.config.setpoint_lead_s
        h0, v0 = self._descent_start(t_sp)
        # at the last height the descent can still balk from, the reference must be over the roof: a balk
        # from low beside the roof would be a missed approach
        t_low = t_sp + descent_duration_s(h0, gc.descent_speed_m_s, gc.descent_accel_m_s2,
                                          self.config.mpc.touchdown_vertical_speed_m_s,
                                          to_height_m=gc.balk_min_height_m, initial_speed_m_s=v0)
        ep, ev, ea = self._blend(t_low)
        tp, tv, ta = now_ref
        bp, bv, _ = self._blend(now_s)

        def norm_h(x: np.ndarray) -> float:
            return math.hypot(float(x[h[0]]), float(x[h[1]]))

        return ArrivalForecast(
            offset_m=norm_h(ep), relative_speed_m_s=norm_h(ev),
            tracking_offset_m=norm_h(np.asarray(veh[0], dtype=float) - (tp + bp)),
            tracking_speed_m_s=norm_h(np.asarray(veh[1], dtype=float) - (tv + bv)),
            tilt_deg=wind_tilt + math.degrees(math.atan2(norm_h(ea + ta), GRAVITY_M_S2)))

    def hold_on_failure(self, now_s: float, pred: PlatformPrediction, status: PlanStatus, mode: MissionMode,
                        vehicle: Callable[[], VehicleState | None]) -> bool:
        """A landing plan failed close to the roof (e.g. the platform turns harder than the vehicle can
        follow): hold above the roof and wait for a calm moment instead of counting towards ABORT.
        Not for a platform faster than the vehicle (that is unreachable, and aborts)."""
        gc = self.config.touchdown_gate
        if not (self.enabled and mode is MissionMode.LANDING
                and self.gate.state in (GateState.PENDING, GateState.COMMITTED)):
            return False
        veh = vehicle()
        h = self._h
        p_speed = math.hypot(pred.velocity_m_s[h[0]], pred.velocity_m_s[h[1]])
        if veh is None or p_speed > 0.8 * self.config.max_vehicle_speed_m_s:
            return False
        pp, _ = pred.predict(now_s)
        if math.hypot(veh[0][h[0]] - pp[h[0]], veh[0][h[1]] - pp[h[1]]) > gc.hold_on_failure_distance_m:
            return False
        self.gate.hold(now_s)
        self.start_hold(now_s, veh)
        self.log.event(now_s, f"touchdown gate: hold {gc.hold_height_m:g} m above the roof "
                              f"(landing plan {status.value})")
        return True

    def _touchdown_drag_tilt(self, now_s: float, veh: VehicleState) -> float | None:
        """The tilt (deg) moving with the platform through the air will take at touchdown: the wind from the
        drag estimated now, the airspeed from the platform's velocity (None without either estimate)."""
        dist = self.disturbance.estimate_m_s2
        pred = self._prediction(now_s)
        if dist is None or pred is None:
            return None
        h = self._h
        vp = pred.predict(now_s)[1]
        return predicted_drag_tilt_deg(dist, (veh[1][h[0]], veh[1][h[1]]), (float(vp[h[0]]), float(vp[h[1]])),
                                       self.config.vehicle_ballistic_coefficient_kg_m2)

    def _balk(self, now_s: float, veh: VehicleState, last_setpoint: Setpoint | None, where: str) -> None:
        d = self.gate.hold(now_s, GateReason.PLATFORM_TURNING)
        sp = last_setpoint
        descending = sp is not None and self._descent_from is not None
        self.start_hold(now_s, veh, (sp[0], sp[1]) if sp is not None and descending else None)
        self._descent_from = None
        self.log.event(now_s, f"touchdown gate: balk {where}, back to the hold (platform accel "
                              f"{d.predicted_accel_m_s2:.2f} m/s^2)")

    def _descent_start(self, t_sp: float) -> tuple[float, float]:
        """Where a descent starting at ``t_sp`` starts: the station reference's height above the touchdown
        point (the hold height plus what is left of the blend) and its downward speed, m, m/s."""
        up = self.config.mpc.up_axis
        h0 = self.config.touchdown_gate.hold_height_m
        if self._blend_from is None:
            return h0, 0.0
        ep, ev, _ = self._blend(t_sp)
        return h0 + float(ep[up]), -float(ev[up])

    def _start_descent(self, now_s: float) -> None:
        """Leave the station: ``descent_profile`` from where the station reference is, at its vertical speed
        (position and velocity continuous when the descent starts on the way in)."""
        t_sp = now_s + self.config.setpoint_lead_s
        self._descent_from = (t_sp, *self._descent_start(t_sp))

    def _descent_end_s(self) -> float:
        """When the descent reaches the touchdown point (its reference's time), s."""
        assert self._descent_from is not None
        t_d, h0, v0 = self._descent_from
        gc = self.config.touchdown_gate
        return t_d + descent_duration_s(h0, gc.descent_speed_m_s, gc.descent_accel_m_s2,
                                        self.config.mpc.touchdown_vertical_speed_m_s,
                                        initial_speed_m_s=v0) - self.config.setpoint_lead_s

    def _descent(self, t_sp: float) -> tuple[float, float, float]:
        """The descent profile at ``t_sp``: height above the touchdown point, its rate and acceleration."""
        assert self._descent_from is not None
        t_d, h0, v0 = self._descent_from
        gc = self.config.touchdown_gate
        return descent_profile(h0, t_sp - t_d, gc.descent_speed_m_s, gc.descent_accel_m_s2,
                               self.config.mpc.touchdown_vertical_speed_m_s, v0)

    def _blend(self, t_sp: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The station reference's offset from the station point at ``t_sp`` (position, velocity,
        acceleration): ``blend_to_rest`` from where the plan was, over the duration set at the hold's
        start."""
        assert self._blend_from is not None
        t0, e0, ed0, edd0, duration = self._blend_from
        return blend_to_rest(e0, ed0, edd0, duration, t_sp - t0)

    def start_hold(self, now_s: float, veh: VehicleState, reference: tuple[tuple[float, float, float],
                   tuple[float, float, float]] | None = None, plan_time: bool = False) -> None:
        """Blend from ``reference`` (position, velocity), else the current plan, else the vehicle, onto the
        station point above the roof; the final approach (if any) is over. The blend is as short as the
        plans' ``a_max_m_s2`` on an axis allows; with ``plan_time`` (the gate's hold at the commit, the plan
        still good) it takes at least the plan's time to go, arriving when the plan would have. A balk or a
        failed plan (the platform doing what the plan did not expect: braking, turning) takes the shortest."""
        t_sp = now_s + self.config.setpoint_lead_s
        target = self._station_point(now_s, t_sp)
        plan = self._rp.plan
        a: np.ndarray | None = None        # the plan's acceleration (another reference's is unknown)
        min_s = 0.0
        if reference is not None:
            p, v = np.array(reference[0], dtype=float), np.array(reference[1], dtype=float)
        elif plan is not None:
            p, v, a = plan.sample(t_sp)
            if plan_time:
                min_s = max(0.0, plan.t_end_s - t_sp)
        else:
            p, v = np.array(veh[0], dtype=float), np.array(veh[1], dtype=float)
        self.flare.reset()
        self._station_accel = None if plan is None else (t_sp, np.asarray(plan.sample(t_sp)[2], dtype=float))
        if target is None:
            z = np.zeros(3)
            self._blend_from = (t_sp, z, z, z, np.zeros(3))
        else:
            e0 = np.asarray(p, dtype=float) - target[0]
            v0 = np.asarray(v, dtype=float) - target[1]
            a0 = np.zeros(3) if a is None else np.asarray(a, dtype=float) - target[2]
            # the vertical on its own: stretched to the horizontal's duration it would dip below the
            # station (a plan still descending fast at the commit), low over the roof while off it
            a_max, h, up = self.config.mpc.a_max_m_s2, list(self._h), self.config.mpc.up_axis
            duration = np.zeros(3)
            duration[h] = blend_duration_s(e0[h], v0[h], a0[h], a_max, min_s)
            duration[up] = blend_duration_s(e0[up:up + 1], v0[up:up + 1], a0[up:up + 1], a_max, min_s)
            self._blend_from = (t_sp, e0, v0, a0, duration)
        self._rp.final_approach = False

    def _station_point(self, now_s: float, t_sp: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The station point (hold_height_m above the touchdown point) at ``t_sp``: position, velocity and
        horizontal acceleration of the platform's current prediction."""
        pred = self._prediction(now_s)
        if pred is None:
            return None
        d = 0.01
        pn, vn = pred.predict_many(np.array([t_sp - d, t_sp, t_sp + d]))
        if not (np.all(np.isfinite(pn)) and np.all(np.isfinite(vn))):
            return None
        up = self.config.mpc.up_axis
        p = np.array(pn[1], dtype=float)
        p[up] += self.config.touchdown_gate.hold_height_m
        v = np.array(vn[1], dtype=float)
        v[up] = 0.0
        a = (vn[2] - vn[0]) / (2.0 * d)
        a[up] = 0.0
        return p, v, a

    def _station_reference(self, now_s: float) -> Setpoint | None:
        """The station point plus the blend from where the plan was when the hold began, so position,
        velocity and acceleration stay consistent and continuous with the plan; during the descent
        (RELEASING) the vertical follows ``descent_profile`` instead. Acceleration within a_max."""
        t_sp = now_s + self.config.setpoint_lead_s
        tgt = self._station_point(now_s, t_sp)
        if tgt is None or self._blend_from is None:
            return None
        ep, ev, ea = self._blend(t_sp)
        p, v, a = tgt[0] + ep, tgt[1] + ev, tgt[2] + ea
        # a platform turning harder than a_max is followed at a_max: the vehicle lags in the turn and
        # catches up after it (horizontal norm, not per axis)
        a_max = self.config.mpc.a_max_m_s2
        h = self._h
        norm = math.hypot(a[h[0]], a[h[1]])
        if norm > a_max:
            a[h] *= a_max / norm
        a = np.clip(a, -a_max, a_max)
        # jerk-limited feed-forward: the prediction's acceleration steps with every DGPS fix in a hard turn;
        # fed raw, the attitude loop chases the steps and the vehicle rocks
        prev = self._station_accel
        if prev is not None and t_sp >= prev[0]:
            # from the hold's first step on (dt = 0: it starts at the plan's acceleration, no jump)
            step = self.config.mpc.j_max_m_s3 * (t_sp - prev[0])
            a = prev[1] + np.clip(a - prev[1], -step, step)
        self._station_accel = (t_sp, a.copy())
        if self.gate.state is GateState.RELEASING and self._descent_from is not None:
            up = self.config.mpc.up_axis
            z, zd, zdd = self._descent(t_sp)
            p[up] = tgt[0][up] - self.config.touchdown_gate.hold_height_m + z
            v[up], a[up] = zd, zdd
        return ((float(p[0]), float(p[1]), float(p[2])), (float(v[0]), float(v[1]), float(v[2])),
                (float(a[0]), float(a[1]), float(a[2])))

    # ------------------------------------------------------------------ flare
    def flared(self, now_s: float, sp: Setpoint, mode: MissionMode, veh: VehicleState | None) -> Setpoint:
        """The flare's transform of a LANDING setpoint (see companion.mission.flare)."""
        fl = self.flare
        if (not self.config.touchdown_flare.enabled or mode is not MissionMode.LANDING
                or not self.config.kind.plans or veh is None):
            return sp
        if self.gate.state in (GateState.HOLDING, GateState.EXPIRED):
            # holding means "not now": a hold low over the roof after a balk is no touchdown to flare
            fl.reset()
            return sp
        pred = self._prediction(now_s)
        if pred is None:
            return sp
        up = self.config.mpc.up_axis
        pp, vp = pred.predict(now_s)
        (pv, vv) = veh
        height = float(pv[up] - pp[up])
        descent = float(vp[up] - vv[up])
        if self.gate.state is GateState.RELEASING and self._descent_from is not None:
            # the descent's own time to contact: it slows to the touchdown speed before the roof, so the
            # vehicle's speed now would start the flare early (and let the drag build up relative speed)
            t_rem = self._descent_end_s() - now_s
            if t_rem > 1e-3:
                descent = height / t_rem
        if fl.active and height > self.config.touchdown_flare.max_height_m + 0.5:
            fl.reset()                      # went back up (balk, missed approach): start afresh
        was = fl.active
        out = fl.apply(now_s, sp[0], sp[1], sp[2], self.disturbance.estimate_m_s2, height, descent)
        if out.active and not was:
            d = self.disturbance.estimate_m_s2 or (0.0, 0.0)
            cap, drag = self.config.touchdown_flare.max_tilt_deg, math.hypot(d[0], d[1])
            self.log.event(now_s, f"touchdown flare: {height:.2f} m above the roof, thrust tilt capped at "
                                  f"{cap:g} deg (drag {drag:.2f} m/s^2)")
        return out.position_m, out.velocity_m_s, out.acceleration_m_s2
