"""Does a rendezvous with the platform exist within the vehicle's limits? Decided from the relative state
alone, before (and while) chasing: a pure function.

The bound is the planner's own (``companion.mpc.search.search_lower_bound``: ruckig's jerk-limited
time-optimal touchdown under the planner's ``a_max`` / ``j_max``, with the vehicle's top speed less the
platform's velocity as the relative velocity range), computed in the platform's track frame (x along its
velocity), where the per-axis speed box is tightest around the vehicle's speed disc. No rendezvous when:

* the platform is at least as fast as the vehicle's top speed for plans
  (``VehicleSpec.top_speed_with_reserve_m_s``: the autopilot's ``MPC_XY_VEL_MAX``, or less where the drag
  at the tilt limit caps the level speed or would leave less than the guidance's acceleration reserve): the
  clear case, checked on the horizontal speed itself (the per-axis box would let a diagonal platform by);
* or even the time-optimal touchdown is later than ``MpcConfig.rendezvous_limit_s`` (over its ``1 +
  t_go_margin``): ``rendezvous_max_s`` or, if shorter, the longest time-to-go the planner can plan (beyond
  it the planner can only report INFEASIBLE).

The bound ignores the altitude floor and the platform's own acceleration (a constant-velocity platform), so
"exists" is necessary, not sufficient: a run judged feasible may still fail; one judged infeasible cannot
be landed by this planner unless the platform slows down.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.guidance.vehicle_spec import VehicleSpec
from companion.mpc import MpcConfig
from companion.mpc.search import search_lower_bound
from companion.mpc.time_optimal import TimeOptimalError
from companion.mpc.track_frame import track_rotation


@dataclass(frozen=True, slots=True)
class Feasibility:
    """exists: a rendezvous within the limits may exist (True also when the bound could not be computed:
    an unknown bound never aborts). bound_s: the time-optimal touchdown, s (inf: none; nan: unknown).
    why: one line for the log."""

    exists: bool
    bound_s: float
    why: str


def bound_config(vehicle: VehicleSpec, mpc: MpcConfig, speed_reserve_accel_m_s2: float = 0.0) -> MpcConfig:
    """The planner's limits with the vehicle's top speed for plans (``VehicleSpec.top_speed_with_reserve_m_s``
    at the guidance's ``speed_reserve_accel_m_s2``): what the bound is computed with."""
    top = vehicle.top_speed_with_reserve_m_s(speed_reserve_accel_m_s2)
    if mpc.max_speed_m_s == top:
        return mpc
    return dataclasses.replace(mpc, max_speed_m_s=top)


def rendezvous_exists(rel_position_m: Sequence[float], rel_velocity_m_s: Sequence[float],
                      platform_velocity_m_s: Sequence[float], vehicle: VehicleSpec, mpc: MpcConfig,
                      rel_acceleration_m_s2: Sequence[float] | None = None,
                      speed_reserve_accel_m_s2: float = 0.0) -> Feasibility:
    """The rendezvous test. ``rel_*``: vehicle minus platform (position m, velocity m/s, acceleration m/s^2,
    default 0), ``platform_velocity_m_s``: the platform's, all 3-vectors in the planner's frame
    (``mpc.up_axis`` up); ``mpc``: the planner's limits (``bound_config`` sets the vehicle's top speed for
    plans, from ``speed_reserve_accel_m_s2``: ``GuidanceConfig``'s)."""
    cfg = bound_config(vehicle, mpc, speed_reserve_accel_m_s2)
    up = cfg.up_axis
    h = [ax for ax in range(3) if ax != up]
    p = np.asarray(rel_position_m, dtype=float).reshape(3)
    v = np.asarray(rel_velocity_m_s, dtype=float).reshape(3)
    a = np.zeros(3) if rel_acceleration_m_s2 is None else np.asarray(rel_acceleration_m_s2,
                                                                     dtype=float).reshape(3)
    vp = np.asarray(platform_velocity_m_s, dtype=float).reshape(3)
    if not all(np.all(np.isfinite(x)) for x in (p, v, a, vp)):
        return Feasibility(True, math.nan, "unknown: a non-finite relative state")
    top = cfg.max_speed_m_s
    speed = math.hypot(vp[h[0]], vp[h[1]])
    if speed >= top:
        return Feasibility(False, math.inf, f"the platform's {speed:.1f} m/s is at least the vehicle's top "
                                            f"speed, {top:.1f} m/s")
    rot = track_rotation(vp, up)
    try:
        t_star, t_lo = search_lower_bound(rot @ p, rot @ v, rot @ a, cfg, rot @ vp)
    except TimeOptimalError as e:
        return Feasibility(True, math.nan, f"unknown: {e}")
    t_max = cfg.rendezvous_limit_s
    if not math.isfinite(t_star):
        return Feasibility(False, t_star, f"no touchdown within the vehicle's {top:.1f} m/s")
    if t_lo > t_max:
        return Feasibility(False, t_star, f"the fastest touchdown takes {t_star:.1f} s, beyond the "
                                          f"rendezvous limit, {t_max:.0f} s")
    return Feasibility(True, t_star, f"the fastest touchdown takes {t_star:.1f} s")


__all__ = ["Feasibility", "bound_config", "rendezvous_exists"]
