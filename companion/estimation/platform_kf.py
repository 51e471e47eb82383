"""Landing-platform state estimate from the platform's DGPS broadcast (pure numeric core).

The platform's differential GPS arrives as FOLLOW_TARGET-like messages: position and velocity measured
at ``measured_at_s`` and received ~50 ms later, ~10 Hz, noise ~0.02 m / 0.02 m/s per axis. This
module fuses them in a Kalman filter and predicts the platform to any later time.

Model
-----
Per axis (3 independent axes, frame-agnostic; the caller uses scenario/ENU: x east, y north, z up)
the state is ``[p, v, a]`` (m, m/s, m/s^2) with a constant-acceleration model driven by white jerk
of power spectral density ``q`` (m^2/s^5; one value for x and y, a smaller one for z; in a turn the
horizontal q is at least what the jerk of the rotating acceleration needs, ``turn_jerk_time_s``)::

    F(dt) = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
    Q(dt) = q * [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]

The measurement is ``[p, v]`` per axis with diagonal noise.

Latency
-------
The filter state is kept at the time of the newest fused measurement (``state_time_s``), never at
the arrival time. A measurement is predicted-to and fused at its own ``measured_at_s``; one that is
not newer than the last fused one (out of sequence or duplicate) is rejected and counted.
``predict(t_s)`` propagates the state (mean and covariance) without modifying it, so the planner
can ask for "now" and for "now + time-to-go".

Robustness
----------
* Non-finite inputs (NaN/inf in time, position or velocity) are rejected and counted; the state is
  untouched.
* Innovation gating: the squared Mahalanobis distance of the 6-dim innovation is compared to a chi^2
  threshold (6 degrees of freedom). Rejections are counted; after ``max_consecutive_rejections``
  consecutive rejections (e.g. a DGPS jump) the filter re-initialises from the newest measurement.

Turning prediction
------------------
``predict_state(t_s, horizon_s, model)`` extrapolates beyond the filtered time either with the
constant-acceleration parabola or with a constant-turn-rate model (CTRV/CTRA) in the
horizontal plane: the horizontal acceleration is split into a tangential part (speed change) and a
normal part giving the turn rate ``omega = (v x a)_z / |v|^2``, and the position is integrated along
the circle. The vertical axis is always constant acceleration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# chi^2 quantiles, 6 degrees of freedom (3 positions + 3 velocities)
CHI2_6DOF_P999 = 22.458
CHI2_6DOF_P9999 = 27.856
# chi^2 quantiles, 3 degrees of freedom (position-only fixes, ``update_position``)
CHI2_3DOF_P999 = 16.266
CHI2_3DOF_P9999 = 21.108


class PlatformKfError(ValueError):
    """Invalid filter configuration or an invalid call (e.g. predicting before initialisation)."""


class PredictionModel(Enum):
    """Extrapolation model used by ``PlatformKalmanFilter.predict_state`` beyond the filtered time."""

    CONSTANT_ACCELERATION = "constant_acceleration"
    CONSTANT_TURN = "constant_turn"   # CTRV/CTRA in the horizontal plane, constant acceleration vertically


class FusionStatus(Enum):
    """What ``PlatformKalmanFilter.update`` did with one measurement."""

    INITIALISED = "initialised"              # first measurement: state set from it
    FUSED = "fused"
    REJECTED_NONFINITE = "rejected_nonfinite"
    REJECTED_OUT_OF_ORDER = "rejected_out_of_order"   # not newer than the last fused measurement
    REJECTED_OUTLIER = "rejected_outlier"    # failed the chi^2 innovation gate
    REINITIALISED = "reinitialised"          # too many consecutive outliers: state reset from it


@dataclass(frozen=True, slots=True)
class PlatformKfConfig:
    """Tuning of the platform filter. Every field: unit, valid range.

    jerk_psd_m2_s5: horizontal (x, y) white-jerk power spectral density q (m^2/s^5), > 0. The default
        0.05 tracks a ground vehicle at 3 m/s on a 10 m radius (jerk v^3/r^2 ~ 0.3 m/s^3) while keeping
        the acceleration noise low enough for multi-second predictions.
    vertical_jerk_psd_m2_s5: same for z (m^2/s^5), > 0; smaller, a road vehicle barely accelerates
        vertically.
    position_noise_std_m: DGPS position noise, 1-sigma per axis (m), > 0.
    velocity_noise_std_m_s: DGPS velocity noise, 1-sigma per axis (m/s), > 0.
    initial_acceleration_std_m_s2: prior 1-sigma of the unobserved acceleration at (re)initialisation
        (m/s^2), > 0.
    gate_chi2: innovation gate on the squared Mahalanobis distance (6 dof), > 0; the default
        ``CHI2_6DOF_P9999`` = 27.86 is the 99.99 % quantile (``CHI2_6DOF_P999`` = 22.46: 99.9 %).
    max_consecutive_rejections: consecutive gate rejections that trigger re-initialisation, >= 1.
    max_extrapolation_s: an estimate predicted more than this beyond the last fused measurement is
        reported ``valid=False`` (s), > 0.
    min_turn_speed_m_s: below this horizontal speed the turn rate is undefined and the turning
        predictor falls back to constant acceleration (m/s), > 0.
    max_turn_rate_rad_s: clamp of the estimated turn rate used by the turning predictor (rad/s), > 0.
    turn_uses_tangential_acceleration: the turning predictor also integrates the tangential
        (speed-changing) acceleration (CTRA); False (default) holds the speed constant (CTRV), which
        is more robust over seconds because the estimated tangential acceleration is mostly noise
        for a vehicle cruising along a curve.
    turn_jerk_time_s: in a turn the horizontal jerk PSD is at least ``turn_jerk_time_s (w |a|)^2`` (w the
        estimated turn rate, |a| the acceleration: the jerk of the acceleration vector rotating with
        the turn), s, [0, 10]; 0: off. It changes nothing on a straight road or in a gentle turn (3 m/s
        on a 10 m radius: 0.036 < jerk_psd_m2_s5), only in the hard ones.
    """

    jerk_psd_m2_s5: float = 0.05
    vertical_jerk_psd_m2_s5: float = 0.002
    position_noise_std_m: float = 0.02
    velocity_noise_std_m_s: float = 0.02
    initial_acceleration_std_m_s2: float = 2.0
    gate_chi2: float = CHI2_6DOF_P9999
    max_consecutive_rejections: int = 5
    max_extrapolation_s: float = 30.0
    min_turn_speed_m_s: float = 0.5
    max_turn_rate_rad_s: float = 1.5
    turn_uses_tangential_acceleration: bool = False
    turn_jerk_time_s: float = 0.5

    def __post_init__(self) -> None:
        positive = {
            "jerk_psd_m2_s5": self.jerk_psd_m2_s5,
            "vertical_jerk_psd_m2_s5": self.vertical_jerk_psd_m2_s5,
            "position_noise_std_m": self.position_noise_std_m,
            "velocity_noise_std_m_s": self.velocity_noise_std_m_s,
            "initial_acceleration_std_m_s2": self.initial_acceleration_std_m_s2,
            "gate_chi2": self.gate_chi2,
            "max_extrapolation_s": self.max_extrapolation_s,
            "min_turn_speed_m_s": self.min_turn_speed_m_s,
            "max_turn_rate_rad_s": self.max_turn_rate_rad_s,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise PlatformKfError(f"PlatformKfConfig.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.turn_jerk_time_s) and 0.0 <= self.turn_jerk_time_s <= 10.0):
            raise PlatformKfError(f"PlatformKfConfig.turn_jerk_time_s must be in [0, 10] s, "
                                  f"got {self.turn_jerk_time_s!r}")
        if self.max_consecutive_rejections < 1:
            raise PlatformKfError("PlatformKfConfig.max_consecutive_rejections must be >= 1, "
                                  f"got {self.max_consecutive_rejections}")


@dataclass(frozen=True, slots=True)
class PlatformMeasurement:
    """One DGPS fix of the platform: measured at ``measured_at_s`` (s, companion clock).

    position_m (m) and velocity_m_s (m/s): 3-vectors in the caller's frame (scenario/ENU).
    """

    measured_at_s: float
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class PlatformEstimate:
    """Platform state at ``time_s`` (s): 3-vectors in the caller's frame, m, m/s, m/s^2.

    position_std_m: 1-sigma position uncertainty per axis (m), from the filter covariance.
    valid: False before initialisation or beyond ``max_extrapolation_s`` after the last fused fix;
        the vectors are then still finite (zeros before initialisation).
    """

    time_s: float
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    acceleration_m_s2: tuple[float, float, float]
    position_std_m: tuple[float, float, float]
    valid: bool


@dataclass(frozen=True, slots=True)
class PredictedState:
    """Extrapolated platform position (m) and velocity (m/s) at ``time_s`` (s), by ``model``."""

    time_s: float
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    model: PredictionModel
    valid: bool


@dataclass(frozen=True, slots=True)
class PlatformKfStats:
    """Counters since construction (neither ``reset`` nor re-initialisation clears them).

    fused: measurements accepted into the state, including (re)initialisations.
    rejected_outlier: gate rejections that left the state untouched (REJECTED_OUTLIER only; the
        measurement that triggers a re-initialisation counts in ``reinitialisations``).
    consecutive_rejections: current run of gate rejections (cleared by a fusion or re-initialisation).
    """

    fused: int
    rejected_nonfinite: int
    rejected_out_of_order: int
    rejected_outlier: int
    reinitialisations: int
    consecutive_rejections: int


def _vec3(a: FloatArray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def transition_matrix(dt_s: float) -> FloatArray:
    """Constant-acceleration transition F(dt) for one axis, shape (3, 3), state [p, v, a]."""
    return np.array([[1.0, dt_s, 0.5 * dt_s * dt_s], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]])


def process_noise(dt_s: float, jerk_psd_m2_s5: float) -> FloatArray:
    """White-jerk process noise Q(dt) for one axis, shape (3, 3); zero for dt <= 0."""
    if dt_s <= 0.0:
        return np.zeros((3, 3))
    d = dt_s
    d2, d3 = d * d, d * d * d
    d4, d5 = d3 * d, d3 * d2
    q: FloatArray = jerk_psd_m2_s5 * np.array([
        [d5 / 20.0, d4 / 8.0, d3 / 6.0],
        [d4 / 8.0, d3 / 3.0, d2 / 2.0],
        [d3 / 6.0, d2 / 2.0, d],
    ])
    return q


def _finite(values: Sequence[float]) -> bool:
    return all(math.isfinite(float(x)) for x in values)


_PredictCache = tuple[tuple[float | None, bytes, bytes], dict[float, "PlatformEstimate"]]


class PlatformKalmanFilter:
    """Constant-acceleration Kalman filter of the platform, fed with delayed DGPS fixes.

    State: ``x`` shape (3 axes, 3) = per axis [p, v, a]; covariance ``P`` shape (3 axes, 3, 3).
    Pure: time is always an argument; nothing here reads a clock.
    """

    def __init__(self, config: PlatformKfConfig | None = None) -> None:
        self.config = config if config is not None else PlatformKfConfig()
        c = self.config
        self._r = np.diag([c.position_noise_std_m ** 2, c.velocity_noise_std_m_s ** 2])   # (2, 2)
        self._h = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])                              # (2, 3)
        self._x = np.zeros((3, 3))
        self._p = np.zeros((3, 3, 3))
        self._t_s: float | None = None
        self._fused = 0
        self._rej_nonfinite = 0
        self._rej_order = 0
        self._rej_outlier = 0
        self._reinit = 0
        self._consecutive = 0
        # predict()'s answers for the current state: (state key, {query time: estimate})
        self._predict_cache: _PredictCache | None = None

    def copy(self) -> PlatformKalmanFilter:
        """An independent copy (state, covariance, counters; the frozen config is shared). What the fusion's
        replay window snapshots before each fix: far cheaper than ``copy.deepcopy`` of the filter."""
        new = type(self).__new__(type(self))
        new.__dict__.update(self.__dict__)
        new._x = self._x.copy()
        new._p = self._p.copy()
        new._predict_cache = None
        return new

    # -- queries -------------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return self._t_s is not None

    @property
    def state_time_s(self) -> float | None:
        """Time (s) of the filter state = measurement time of the newest fused fix; None before any."""
        return self._t_s

    @property
    def stats(self) -> PlatformKfStats:
        return PlatformKfStats(self._fused, self._rej_nonfinite, self._rej_order, self._rej_outlier,
                               self._reinit, self._consecutive)

    def reset(self) -> None:
        """Forget the state (counters are kept)."""
        self._t_s = None
        self._x = np.zeros((3, 3))
        self._p = np.zeros((3, 3, 3))
        self._consecutive = 0

    # -- update --------------------------------------------------------------------------------
    def update(self, measurement: PlatformMeasurement) -> FusionStatus:
        """Fuse one DGPS fix at its measurement time; returns what was done (never raises on data)."""
        m = measurement
        if not (math.isfinite(m.measured_at_s) and len(m.position_m) == 3 and len(m.velocity_m_s) == 3
                and _finite(m.position_m) and _finite(m.velocity_m_s)):
            self._rej_nonfinite += 1
            return FusionStatus.REJECTED_NONFINITE
        z = np.column_stack([np.asarray(m.position_m, dtype=float),
                             np.asarray(m.velocity_m_s, dtype=float)])                     # (3, 2)
        if self._t_s is None:
            self._initialise(m.measured_at_s, z)
            return FusionStatus.INITIALISED
        if m.measured_at_s <= self._t_s:
            self._rej_order += 1
            return FusionStatus.REJECTED_OUT_OF_ORDER
        x_pred, p_pred = self._propagate(m.measured_at_s - self._t_s)
        h, r = self._h, self._r
        innov = z - x_pred @ h.T                                                            # (3, 2)
        s = h @ p_pred @ h.T + r                                                            # (3, 2, 2)
        s_inv = np.linalg.inv(s)
        d2 = float(np.einsum("ai,aij,aj->", innov, s_inv, innov))
        if not math.isfinite(d2) or d2 > self.config.gate_chi2:
            if self._consecutive + 1 >= self.config.max_consecutive_rejections:
                self._initialise(m.measured_at_s, z)
                self._reinit += 1
                return FusionStatus.REINITIALISED
            self._rej_outlier += 1
            self._consecutive += 1
            return FusionStatus.REJECTED_OUTLIER
        k = p_pred @ h.T @ s_inv                                                            # (3, 3, 2)
        x_new = x_pred + np.einsum("aij,aj->ai", k, innov)
        ikh = np.eye(3) - k @ h                                                             # (3, 3, 3)
        p_new = ikh @ p_pred @ np.swapaxes(ikh, 1, 2) + k @ r @ np.swapaxes(k, 1, 2)       # Joseph form
        p_new = 0.5 * (p_new + np.swapaxes(p_new, 1, 2))
        if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(p_new))):   # pragma: no cover - guard
            self._rej_nonfinite += 1
            return FusionStatus.REJECTED_NONFINITE
        self._x, self._p, self._t_s = x_new, p_new, float(m.measured_at_s)
        self._fused += 1
        self._consecutive = 0
        return FusionStatus.FUSED

    def update_position(self, measured_at_s: float, position_m: Sequence[float], std_m: Sequence[float], *,
                        gate_chi2: float = CHI2_3DOF_P9999, initial_velocity_std_m_s: float = 3.0,
                        count_towards_reinitialisation: bool = False) -> FusionStatus:
        """Fuse one position-only fix (e.g. vision) with its own per-axis 1-sigma ``std_m`` (m, > 0).

        Same conventions as ``update``: fused at ``measured_at_s`` (s); a fix older than the state is
        REJECTED_OUT_OF_ORDER, but one at exactly ``state_time_s`` is fused (another sensor at the same
        instant, dt = 0). Gated on the 3-dof squared Mahalanobis distance against ``gate_chi2``. The first
        fix of an uninitialised filter initialises it with zero velocity of 1-sigma
        ``initial_velocity_std_m_s`` (m/s). Gate rejections count in ``stats.rejected_outlier``; they only
        count towards re-initialisation when ``count_towards_reinitialisation`` (default False: a decoy
        seen for many frames must not reset a DGPS-backed state). Never raises on data.
        """
        if not (math.isfinite(measured_at_s) and len(position_m) == 3 and len(std_m) == 3
                and _finite(position_m) and _finite(std_m) and all(float(s) > 0.0 for s in std_m)
                and math.isfinite(gate_chi2) and gate_chi2 > 0.0):
            self._rej_nonfinite += 1
            return FusionStatus.REJECTED_NONFINITE
        z = np.asarray(position_m, dtype=float)                                             # (3,)
        r = np.asarray(std_m, dtype=float) ** 2                                             # (3,)
        if self._t_s is None:
            self._initialise_position(measured_at_s, z, r, initial_velocity_std_m_s)
            return FusionStatus.INITIALISED
        if measured_at_s < self._t_s:
            self._rej_order += 1
            return FusionStatus.REJECTED_OUT_OF_ORDER
        x_pred, p_pred = self._propagate(measured_at_s - self._t_s)
        innov = z - x_pred[:, 0]                                                            # (3,)
        s = p_pred[:, 0, 0] + r                                                             # (3,)
        d2 = float(np.sum(innov * innov / s))
        if not math.isfinite(d2) or d2 > gate_chi2:
            if count_towards_reinitialisation:
                if self._consecutive + 1 >= self.config.max_consecutive_rejections:
                    self._initialise_position(measured_at_s, z, r, initial_velocity_std_m_s)
                    self._reinit += 1
                    return FusionStatus.REINITIALISED
                self._consecutive += 1
            self._rej_outlier += 1
            return FusionStatus.REJECTED_OUTLIER
        k = p_pred[:, :, 0] / s[:, None]                                                    # (3, 3)
        x_new = x_pred + k * innov[:, None]
        ikh = np.eye(3)[None, :, :] - k[:, :, None] * np.array([1.0, 0.0, 0.0])[None, None, :]
        p_new = ikh @ p_pred @ np.swapaxes(ikh, 1, 2) + r[:, None, None] * (k[:, :, None] * k[:, None, :])
        p_new = 0.5 * (p_new + np.swapaxes(p_new, 1, 2))
        if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(p_new))):   # pragma: no cover - guard
            self._rej_nonfinite += 1
            return FusionStatus.REJECTED_NONFINITE
        self._x, self._p, self._t_s = x_new, p_new, float(measured_at_s)
        self._fused += 1
        self._consecutive = 0
        return FusionStatus.FUSED

    def _initialise_position(self, t_s: float, z: FloatArray, r: FloatArray, velocity_std_m_s: float) -> None:
        """State from a position-only fix ``z`` (3,) of variance ``r`` (3,): zero velocity/acceleration."""
        c = self.config
        self._x = np.column_stack([z, np.zeros(3), np.zeros(3)])
        acc_var = c.initial_acceleration_std_m_s2 ** 2
        self._p = np.stack([np.diag([float(r[a]), velocity_std_m_s ** 2, acc_var]) for a in range(3)])
        self._t_s = float(t_s)
        self._consecutive = 0
        self._fused += 1

    def _initialise(self, t_s: float, z: FloatArray) -> None:
        c = self.config
        self._x = np.column_stack([z[:, 0], z[:, 1], np.zeros(3)])
        p0 = np.diag([c.position_noise_std_m ** 2, c.velocity_noise_std_m_s ** 2,
                      c.initial_acceleration_std_m_s2 ** 2])
        self._p = np.repeat(p0[None, :, :], 3, axis=0)
        self._t_s = float(t_s)
        self._consecutive = 0
        self._fused += 1

    def _propagate(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance ``dt_s`` after the state (no process noise added for dt < 0)."""
        f = transition_matrix(dt_s)
        x = self._x @ f.T
        p = f @ self._p @ f.T + self._process_noise(dt_s)
        return x, p

    def _process_noise(self, dt_s: float) -> FloatArray:
        """Per-axis process noise, shape (3 axes, 3, 3): ``process_noise`` for the horizontal axes twice
        and the vertical one, built in one array (the same float products as ``psd * np.array(...)``)."""
        if dt_s <= 0.0:
            return np.zeros((3, 3, 3))
        d = dt_s
        d2, d3 = d * d, d * d * d
        d4, d5 = d3 * d, d3 * d2
        m = ((d5 / 20.0, d4 / 8.0, d3 / 6.0), (d4 / 8.0, d3 / 3.0, d2 / 2.0), (d3 / 6.0, d2 / 2.0, d))
        jh, jv = max(self.config.jerk_psd_m2_s5, self._turn_jerk_psd()), self.config.vertical_jerk_psd_m2_s5
        qh = [[jh * e for e in row] for row in m]
        return np.array([qh, qh, [[jv * e for e in row] for row in m]])

    def _turn_jerk_psd(self) -> float:
        """The horizontal jerk PSD a turn needs (m^2/s^5; the filter uses at least this): in a turn at
        rate w the acceleration vector rotates, a jerk of w |a| the constant-acceleration model does not
        have; as white jerk over ``turn_jerk_time_s`` that is ``turn_jerk_time_s (w |a|)^2``. Without it
        the filter is overconfident in hard turns (a figure eight's jerk is far above what
        ``jerk_psd_m2_s5`` allows for): it gates out true fixes, re-initialises, and each
        re-initialisation steps the prediction."""
        c = self.config
        if c.turn_jerk_time_s <= 0.0 or self._t_s is None:
            return 0.0
        vx, vy, ax, ay = self._x[0, 1], self._x[1, 1], self._x[0, 2], self._x[1, 2]
        v2 = vx * vx + vy * vy
        if not v2 >= c.min_turn_speed_m_s * c.min_turn_speed_m_s:
            return 0.0
        w = min(abs(vx * ay - vy * ax) / v2, c.max_turn_rate_rad_s)
        j = w * math.hypot(ax, ay)
        return c.turn_jerk_time_s * j * j if math.isfinite(j) else 0.0

    # -- prediction ----------------------------------------------------------------------------
    def predict(self, t_s: float) -> PlatformEstimate:
        """Estimate at ``t_s`` (s) by constant-acceleration propagation; the filter is not modified.

        ``t_s`` before ``state_time_s`` propagates backwards (mean only; no process noise is added).
        Before initialisation returns zeros with ``valid=False``.
        """
        if self._t_s is None or not math.isfinite(t_s):
            z = (0.0, 0.0, 0.0)
            return PlatformEstimate(float(t_s), z, z, z, (math.inf, math.inf, math.inf), False)
        # guidance asks for the same few instants (now, the telemetry's time, the exposure) several times
        # per step: a small cache per filter state, keyed by the state's bytes (any update invalidates it)
        skey = (self._t_s, self._x.tobytes(), self._p.tobytes())
        cache = self._predict_cache
        if cache is None or cache[0] != skey:
            cache = self._predict_cache = (skey, {})
        hit = cache[1].get(float(t_s))
        if hit is not None:
            return hit
        dt = t_s - self._t_s
        x, p = self._propagate(dt)
        std = np.sqrt(np.maximum(p[:, 0, 0], 0.0)).tolist()
        valid = dt <= self.config.max_extrapolation_s
        xp, xv, xa = x.T.tolist()               # Python floats, as _vec3 gives them (one conversion)
        est = PlatformEstimate(float(t_s), (xp[0], xp[1], xp[2]), (xv[0], xv[1], xv[2]),
                               (xa[0], xa[1], xa[2]), (std[0], std[1], std[2]), valid)
        if len(cache[1]) >= 8:
            cache[1].clear()
        cache[1][float(t_s)] = est
        return est

    def predict_state(self, t_s: float, horizon_s: float,
                      model: PredictionModel = PredictionModel.CONSTANT_TURN) -> PredictedState:
        """Platform position/velocity at ``t_s + horizon_s`` (s).

        The filtered estimate is first propagated to ``t_s`` (constant acceleration, e.g. "now"), then
        extrapolated ``horizon_s`` (>= 0, e.g. a time-to-go) with ``model``. For CONSTANT_ACCELERATION
        this equals ``predict(t_s + horizon_s)``.
        """
        if not math.isfinite(horizon_s) or horizon_s < 0.0:
            raise PlatformKfError(f"horizon_s must be finite and >= 0, got {horizon_s!r}")
        base = self.predict(t_s)
        t_end = t_s + horizon_s
        if not base.valid:
            return PredictedState(t_end, base.position_m, base.velocity_m_s, model, False)
        c = self.config
        valid = self._t_s is not None and (t_end - self._t_s) <= c.max_extrapolation_s
        if model is PredictionModel.CONSTANT_ACCELERATION:
            est = self.predict(t_end)
            return PredictedState(t_end, est.position_m, est.velocity_m_s, model, valid)
        pos, vel = predict_constant_turn(base.position_m, base.velocity_m_s, base.acceleration_m_s2,
                                         horizon_s, min_speed_m_s=c.min_turn_speed_m_s,
                                         max_turn_rate_rad_s=c.max_turn_rate_rad_s,
                                         use_tangential_acceleration=c.turn_uses_tangential_acceleration)
        return PredictedState(t_end, pos, vel, model, valid)


def predict_constant_acceleration(position_m: Sequence[float], velocity_m_s: Sequence[float],
                                  acceleration_m_s2: Sequence[float], horizon_s: float
                                  ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Parabolic extrapolation: p + v h + a h^2 / 2, v + a h (3-vectors, m, m/s, m/s^2, h in s)."""
    h = horizon_s
    p = tuple(float(position_m[i] + velocity_m_s[i] * h + 0.5 * acceleration_m_s2[i] * h * h)
              for i in range(3))
    v = tuple(float(velocity_m_s[i] + acceleration_m_s2[i] * h) for i in range(3))
    return (p[0], p[1], p[2]), (v[0], v[1], v[2])


def predict_constant_turn(position_m: Sequence[float], velocity_m_s: Sequence[float],
                          acceleration_m_s2: Sequence[float], horizon_s: float, *,
                          min_speed_m_s: float = 0.5, max_turn_rate_rad_s: float = 1.5,
                          use_tangential_acceleration: bool = False
                          ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Constant turn rate in x-y (CTRV, or CTRA with tangential acceleration), parabola in z.

    The horizontal acceleration is decomposed along the velocity (tangential ``a_t``, speed change,
    used only if ``use_tangential_acceleration``) and across it (turn rate
    ``omega = (v_x a_y - v_y a_x) / |v|^2``, clamped to +-``max_turn_rate_rad_s``). With CTRA the
    speed is held at zero once a deceleration would reverse it. Below
    ``min_speed_m_s`` (m/s) the heading is undefined and the parabola is returned.
    Inputs are 3-vectors (m, m/s, m/s^2), horizon in s; returns (position_m, velocity_m_s).
    """
    px, py, pz = (float(x) for x in position_m)
    vx, vy, vz = (float(x) for x in velocity_m_s)
    ax, ay, az = (float(x) for x in acceleration_m_s2)
    s0 = math.hypot(vx, vy)
    if s0 < min_speed_m_s:
        return predict_constant_acceleration(position_m, velocity_m_s, acceleration_m_s2, horizon_s)
    a_t = (vx * ax + vy * ay) / s0 if use_tangential_acceleration else 0.0
    omega = (vx * ay - vy * ax) / (s0 * s0)
    omega = max(-max_turn_rate_rad_s, min(max_turn_rate_rad_s, omega))
    h = horizon_s
    # vertical: parabola
    z = pz + vz * h + 0.5 * az * h * h
    vz_end = vz + az * h
    # horizontal: speed s(t) = s0 + a_t t until it would reach zero
    t_move = h
    if a_t < 0.0 and s0 + a_t * h < 0.0:
        t_move = -s0 / a_t
    th0 = math.atan2(vy, vx)
    th = th0 + omega * t_move
    s1 = s0 + a_t * t_move
    if abs(omega) * t_move < 1e-6:
        # straight-line limit (avoids 1/omega); heading change negligible
        d = s0 * t_move + 0.5 * a_t * t_move * t_move
        x = px + d * math.cos(th0)
        y = py + d * math.sin(th0)
    else:
        w, w2 = omega, omega * omega
        x = px + (s1 * math.sin(th) - s0 * math.sin(th0)) / w + a_t * (math.cos(th) - math.cos(th0)) / w2
        y = py + (-s1 * math.cos(th) + s0 * math.cos(th0)) / w + a_t * (math.sin(th) - math.sin(th0)) / w2
    if t_move < h:
        s1 = 0.0
    return (x, y, z), (s1 * math.cos(th), s1 * math.sin(th), vz_end)


def predict_constant_turn_many(position_m: Sequence[float], velocity_m_s: Sequence[float],
                               acceleration_m_s2: Sequence[float], horizons_s: np.ndarray, *,
                               min_speed_m_s: float = 0.5, max_turn_rate_rad_s: float = 1.5
                               ) -> tuple[np.ndarray, np.ndarray]:
    """``predict_constant_turn`` (CTRV: no tangential acceleration) at many horizons at once: positions and
    velocities, shape (K, 3) each, for ``horizons_s`` (K,) in s (negative horizons count as 0)."""
    h = np.maximum(np.asarray(horizons_s, dtype=float), 0.0)
    px, py, pz = (float(x) for x in position_m)
    vx, vy, vz = (float(x) for x in velocity_m_s)
    ax, ay, az = (float(x) for x in acceleration_m_s2)
    pos = np.empty((h.size, 3))
    vel = np.empty((h.size, 3))
    pos[:, 2] = pz + vz * h + 0.5 * az * h * h
    vel[:, 2] = vz + az * h
    s0 = math.hypot(vx, vy)
    if s0 < min_speed_m_s:
        pos[:, 0] = px + vx * h + 0.5 * ax * h * h
        pos[:, 1] = py + vy * h + 0.5 * ay * h * h
        vel[:, 0] = vx + ax * h
        vel[:, 1] = vy + ay * h
        return pos, vel
    omega = max(-max_turn_rate_rad_s, min(max_turn_rate_rad_s, (vx * ay - vy * ax) / (s0 * s0)))
    th0 = math.atan2(vy, vx)
    th = th0 + omega * h
    if abs(omega) * float(h.max(initial=0.0)) < 1e-6:
        pos[:, 0] = px + s0 * h * math.cos(th0)
        pos[:, 1] = py + s0 * h * math.sin(th0)
    else:
        pos[:, 0] = px + s0 * (np.sin(th) - math.sin(th0)) / omega
        pos[:, 1] = py + s0 * (-np.cos(th) + math.cos(th0)) / omega
    vel[:, 0] = s0 * np.cos(th)
    vel[:, 1] = s0 * np.sin(th)
    return pos, vel
