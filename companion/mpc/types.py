"""The planner's value types: modes, statuses, vehicle and platform inputs, the plan, a replan's result.

See docs/planner.md (interpolation: eq. 15).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.mpc.config import MpcError
from companion.mpc.discretize import zoh_state

FloatArray = NDArray[np.float64]


class PlanValidationError(MpcError, ValueError):
    """A ``Plan`` was constructed with wrong shapes or non-finite values."""


class PlannerMode(enum.Enum):
    """SEARCHING: eq. 11 objective (approach). LANDING: eq. 13 objective (smooth rendezvous)."""

    SEARCHING = "searching"
    LANDING = "landing"


class PlanStatus(enum.Enum):
    """Outcome of one replan. Anything but ``SOLVED`` means ``PlanResult.plan`` is the last valid plan."""

    SOLVED = "solved"
    FINAL_APPROACH = "final_approach"   # T_go < N h_min: not replanning, fly the last plan out
    INFEASIBLE = "infeasible"           # no T in [T_lo, N h_max] is feasible (or T* > N h_max)
    INACCURATE = "inaccurate"           # OSQP "solved inaccurate" or the plan failed validation
    MAX_ITER = "max_iter"
    SOLVER_ERROR = "solver_error"
    INVALID_INPUT = "invalid_input"     # NaN/inf in the inputs


class InterpolationMethod(enum.Enum):
    """How ``Plan.sample`` evaluates between knots."""

    EXACT = "exact"     # ZOH-jerk polynomial (default)
    LINEAR = "linear"   # paper eq. 15


def _as3(name: str, v: ArrayLike) -> FloatArray:
    a = np.array(v, dtype=float).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected a 3-vector, got shape {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class VehicleKinematics:
    """Current vehicle state in the caller's frame: position m, velocity m/s, acceleration m/s^2."""

    position_m: FloatArray
    velocity_m_s: FloatArray
    acceleration_m_s2: FloatArray

    def __post_init__(self) -> None:
        for name in ("position_m", "velocity_m_s", "acceleration_m_s2"):
            object.__setattr__(self, name, _as3(name, getattr(self, name)))

    def is_finite(self) -> bool:
        """True if every component is finite (Python floats: nine ``math.isfinite`` calls cost less than six
        numpy reductions on 3-vectors, once per replan)."""
        return all(math.isfinite(x) for x in (
            self.position_m.tolist() + self.velocity_m_s.tolist() + self.acceleration_m_s2.tolist()))


Predictor = Callable[[float], tuple[ArrayLike, ArrayLike]]


@dataclass(frozen=True, eq=False)
class PlatformPrediction:
    """Platform (roof centre) estimate at ``t_s`` and its prediction.

    Attributes
    ----------
    t_s : float
        Absolute time of the estimate, s.
    position_m, velocity_m_s, acceleration_m_s2 : ndarray, shape (3,)
        Roof-centre state at ``t_s`` (touchdown point), caller's frame.
    roof_height_m : float
        h_p: up-coordinate of the roof, m (the SEARCHING altitude floor).
    predictor : callable, optional
        ``predictor(t_s) -> (position_m, velocity_m_s)`` at absolute time ``t_s``; default:
        constant acceleration from the estimate.
    predictor_many : callable, optional
        The same at many times at once: ``predictor_many(times_s) -> (positions (K, 3), velocities (K, 3))``
        (what the planner calls once per candidate; ``predictor`` is then only the single-time form).
    """

    t_s: float
    position_m: FloatArray
    velocity_m_s: FloatArray
    acceleration_m_s2: FloatArray
    roof_height_m: float
    predictor: Predictor | None = None
    predictor_many: Callable[[FloatArray], tuple[FloatArray, FloatArray]] | None = None

    def __post_init__(self) -> None:
        for name in ("position_m", "velocity_m_s", "acceleration_m_s2"):
            object.__setattr__(self, name, _as3(name, getattr(self, name)))
        object.__setattr__(self, "t_s", float(self.t_s))
        object.__setattr__(self, "roof_height_m", float(self.roof_height_m))

    def predict(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Predicted (position m, velocity m/s) at absolute time ``t_s``."""
        p, v = self.predict_many(np.array([float(t_s)]))
        return p[0], v[0]

    def predict_many(self, times_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Predicted positions and velocities, shape (K, 3) each, at absolute times (K,)."""
        if self.predictor_many is not None:
            return self.predictor_many(np.asarray(times_s, dtype=float))
        if self.predictor is None:
            dt = (np.asarray(times_s, dtype=float) - self.t_s)[:, None]
            return (self.position_m + self.velocity_m_s * dt + 0.5 * self.acceleration_m_s2 * dt * dt,
                    self.velocity_m_s + self.acceleration_m_s2 * dt)
        ps, vs = [], []
        for t in np.asarray(times_s, dtype=float):
            p, v = self.predictor(float(t))
            ps.append(np.asarray(p, dtype=float).reshape(3))
            vs.append(np.asarray(v, dtype=float).reshape(3))
        return np.array(ps), np.array(vs)

    def is_finite(self) -> bool:
        """True if every numeric field is finite (on Python floats, as ``VehicleKinematics.is_finite``)."""
        return all(math.isfinite(x) for x in (
            self.position_m.tolist() + self.velocity_m_s.tolist() + self.acceleration_m_s2.tolist()
            + [self.t_s, self.roof_height_m]))


_PLAN_ARRAYS = ("position_m", "velocity_m_s", "acceleration_m_s2", "jerk_m_s3")


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned trajectory: knots every ``h_s`` from ``t0_s``, ZOH jerk between knots.

    Attributes
    ----------
    t0_s : float
        Absolute time of knot 0, s.
    h_s : float
        Sampling time, s.
    position_m, velocity_m_s, acceleration_m_s2 : ndarray, shape (K+1, 3)
        Knots (K = N for the variable-h planner).
    jerk_m_s3 : ndarray, shape (K, 3)
        Jerk held over each interval.
    mode : PlannerMode
    """

    t0_s: float
    h_s: float
    position_m: FloatArray
    velocity_m_s: FloatArray
    acceleration_m_s2: FloatArray
    jerk_m_s3: FloatArray
    mode: PlannerMode = PlannerMode.SEARCHING

    def __post_init__(self) -> None:
        # the validation rule of a plan (its one home): finite t0 and h > 0, finite (K+1, 3) knots and a
        # finite (K, 3) jerk, K >= 1; the arrays are copied and made read-only
        if not (math.isfinite(self.t0_s) and math.isfinite(self.h_s) and self.h_s > 0):
            raise PlanValidationError("t0_s must be finite and h_s finite and > 0")
        arrays = {}
        for name in _PLAN_ARRAYS:
            a = np.array(getattr(self, name), dtype=float)
            if a.ndim != 2 or a.shape[1] != 3 or not np.all(np.isfinite(a)):
                raise PlanValidationError(f"{name}: expected finite (K, 3) array")
            a.setflags(write=False)
            arrays[name] = a
            object.__setattr__(self, name, a)
        k = arrays["jerk_m_s3"].shape[0]
        if k < 1 or any(arrays[n].shape[0] != k + 1 for n in ("position_m", "velocity_m_s",
                                                             "acceleration_m_s2")):
            raise PlanValidationError("knots must have K+1 rows and jerk K rows, K >= 1")

    @classmethod
    def trusted(cls, t0_s: float, h_s: float, position_m: FloatArray, velocity_m_s: FloatArray,
                acceleration_m_s2: FloatArray, jerk_m_s3: FloatArray, mode: PlannerMode) -> Plan:
        """A plan from arrays whose builder already holds them to the rule ``__post_init__`` checks (the
        planner core: float64 ``(K+1, 3)`` knots and ``(K, 3)`` jerk by construction, finite by its own
        validation, h > 0): no copy and no second check. The plan takes the arrays over (made read-only);
        the builder must not keep writing them."""
        plan = object.__new__(cls)
        put = object.__setattr__
        put(plan, "t0_s", t0_s)
        put(plan, "h_s", h_s)
        for name, a in zip(_PLAN_ARRAYS, (position_m, velocity_m_s, acceleration_m_s2, jerk_m_s3)):
            a.setflags(write=False)
            put(plan, name, a)
        put(plan, "mode", mode)
        return plan

    @property
    def n_intervals(self) -> int:
        """Number of intervals K."""
        return int(self.jerk_m_s3.shape[0])

    @property
    def t_end_s(self) -> float:
        """Absolute time of the last knot (planned touchdown), s."""
        return self.t0_s + self.n_intervals * self.h_s

    @property
    def knot_times_s(self) -> FloatArray:
        """Absolute knot times, shape (K+1,)."""
        return np.asarray(self.t0_s + self.h_s * np.arange(self.n_intervals + 1), dtype=np.float64)

    def sample(self, t_s: float, method: InterpolationMethod = InterpolationMethod.EXACT
               ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position m, velocity m/s, acceleration m/s^2 (each shape (3,)) at absolute ``t_s``.

        Parameters
        ----------
        t_s : float
            Absolute time, s.
        method : InterpolationMethod
            ``EXACT`` (default): the ZOH-jerk polynomial. ``LINEAR``: paper eq. 15.
        """
        dt = float(t_s) - self.t0_s
        if dt <= 0.0:
            return self.position_m[0].copy(), self.velocity_m_s[0].copy(), self.acceleration_m_s2[0].copy()
        k_n = self.n_intervals
        if dt > k_n * self.h_s:
            extra = dt - k_n * self.h_s
            return (self.position_m[k_n] + self.velocity_m_s[k_n] * extra, self.velocity_m_s[k_n].copy(),
                    np.zeros(3))
        k = min(int(dt / self.h_s), k_n - 1)
        tau = dt - k * self.h_s
        if method is InterpolationMethod.LINEAR:
            s = tau / self.h_s
            pos, vel, acc = (arr[k] + s * (arr[k + 1] - arr[k])
                             for arr in (self.position_m, self.velocity_m_s, self.acceleration_m_s2))
            return pos, vel, acc
        return zoh_state(self.position_m[k], self.velocity_m_s[k], self.acceleration_m_s2[k],
                         self.jerk_m_s3[k], tau)


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one replan.

    Attributes
    ----------
    status : PlanStatus
    plan : Plan or None
        The new plan if ``status`` is SOLVED, else the last valid plan (None if there is none).
    solve_time_s : float
        CPU wall time of the whole replan (all QP solves and the T_A choice), s.
    iterations : int
        OSQP iterations of the final solve (summed over separately solved axes).
    t_go_s : float
        Time-to-go T_A used (NaN if none could be chosen), s.
    h_s : float
        Sampling time T_A / N (NaN if none), s.
    searched : bool
        Whether this replan ran the T_A search.
    n_solves : int
        QP solves in this replan (one per candidate T; 3 separate axes count as one).
    """

    status: PlanStatus
    plan: Plan | None
    solve_time_s: float
    iterations: int
    t_go_s: float
    h_s: float
    searched: bool = False
    n_solves: int = 0
