"""Time-optimal, jerk-limited lower bound on the time-to-go (``ruckig``; notes §3).

With a constant-velocity platform the relative state ``[P_r, V_r, A_r]`` (vehicle minus platform)
obeys the same per-axis triple integrator as the vehicle. The shortest time in which the vehicle
can bring all three axes to the target relative state simultaneously, under ``|a| <= a_max`` and
``|j| <= j_max`` per axis (and, given, a per-axis range of the relative velocity: the vehicle's top
speed less the platform's velocity), is Ruckig's ``Synchronization.Time`` duration ``T*`` (the maximum
over the per-axis optima, accounting for blocked intervals).

Ruckig ignores the altitude floor, so ``T*`` is a lower bound, not a guarantee of feasibility.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

# "No velocity limit": far above anything a 5 m/s^2 vehicle reaches in a landing.
_V_MAX_UNLIMITED_M_S = 1.0e4


class TimeOptimalError(RuntimeError):
    """Ruckig could not compute the bound (invalid input or a ruckig error code)."""


def time_optimal_bound(rel_pos: Sequence[float] | np.ndarray, rel_vel: Sequence[float] | np.ndarray,
                       rel_acc: Sequence[float] | np.ndarray, a_max: float, j_max: float,
                       target_rel_vel: Sequence[float] | np.ndarray | None = None,
                       rel_vel_range: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """Shortest time (s) to drive the relative state to the target under acc/jerk limits.

    Parameters
    ----------
    rel_pos : array_like, shape (3,)
        Vehicle minus platform position, m (any consistent frame).
    rel_vel : array_like, shape (3,)
        Vehicle minus platform velocity, m/s.
    rel_acc : array_like, shape (3,)
        Vehicle minus platform acceleration, m/s^2. Components beyond ``a_max`` are clipped
        (Ruckig rejects them; the vehicle cannot hold them anyway).
    a_max : float
        Per-axis acceleration limit, m/s^2, > 0.
    j_max : float
        Per-axis jerk limit, m/s^3, > 0.
    target_rel_vel : array_like, shape (3,), optional
        Target relative velocity, m/s (e.g. ``-touchdown_speed`` on the up axis). Default zero.
        Target relative position and acceleration are zero.
    rel_vel_range : (lo, hi) arrays, shape (3,), optional
        Per-axis range of the relative velocity, m/s; default unlimited. A target velocity outside it
        (the platform faster than the vehicle's top speed) has no rendezvous: ``inf``. A current
        velocity outside it is not the bound's business: the range is widened to hold it.

    Returns
    -------
    float
        ``T*`` in seconds (0 if already at the target, ``inf`` if the target velocity is out of range).

    Raises
    ------
    TimeOptimalError
        On non-finite input, non-positive limits, or a ruckig failure.
    """
    p = np.asarray(rel_pos, dtype=float).reshape(3)
    v = np.asarray(rel_vel, dtype=float).reshape(3)
    a = np.asarray(rel_acc, dtype=float).reshape(3)
    vt = np.zeros(3) if target_rel_vel is None else np.asarray(target_rel_vel, dtype=float).reshape(3)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))
            and np.all(np.isfinite(vt))):
        raise TimeOptimalError("non-finite relative state")
    if not (np.isfinite(a_max) and np.isfinite(j_max) and a_max > 0.0 and j_max > 0.0):
        raise TimeOptimalError(f"limits must be finite and > 0, got a_max={a_max!r}, j_max={j_max!r}")
    a = np.clip(a, -a_max, a_max)
    inp = InputParameter(3)
    inp.current_position = p.tolist()
    inp.current_velocity = v.tolist()
    inp.current_acceleration = a.tolist()
    inp.target_position = [0.0, 0.0, 0.0]
    inp.target_velocity = vt.tolist()
    inp.target_acceleration = [0.0, 0.0, 0.0]
    if rel_vel_range is None:
        inp.max_velocity = [_V_MAX_UNLIMITED_M_S] * 3
    else:
        lo = np.asarray(rel_vel_range[0], dtype=float)
        hi = np.asarray(rel_vel_range[1], dtype=float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise TimeOptimalError("relative velocity range must be finite")
        if not np.all((lo < vt) & (vt < hi)):
            return float("inf")
        inp.max_velocity = np.maximum(hi, v).tolist()
        inp.min_velocity = np.minimum(lo, v).tolist()
    inp.max_acceleration = [float(a_max)] * 3
    inp.max_jerk = [float(j_max)] * 3
    inp.synchronization = Synchronization.Time
    traj = Trajectory(3)
    try:
        result = Ruckig(3).calculate(inp, traj)
    except (RuntimeError, ValueError) as e:
        # ruckig raises on some inputs instead of returning an error code; an error code its Python enum
        # does not list (-101, the execution-time calculation) comes out as a ValueError
        raise TimeOptimalError(f"ruckig failed: {e}") from None
    if result not in (Result.Working, Result.Finished):
        raise TimeOptimalError(f"ruckig failed: {result}")
    duration = float(traj.duration)
    if not np.isfinite(duration) or duration < 0.0:
        raise TimeOptimalError(f"ruckig returned duration {duration!r}")
    return duration
