"""External disturbances: the paper's moment disturbance (eq. 19) and wind with gusts.

Pure and seeded: the wind is a deterministic function of (seed, time) as long as time does not go
backwards; nothing here reads a clock.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

from companion.common.frames import Vec3, enu_to_ned
from sitl.scenario import DisturbanceSpec

ZERO3: Vec3 = (0.0, 0.0, 0.0)


class DisturbanceError(ValueError):
    """Bad disturbance configuration or a query going backwards in time."""


def paper_eq19_moment_frd_nm(t_s: float, inertia_kg_m2: Vec3) -> Vec3:
    """Paper eq. 19: M = I_q [1 + sin 5t, 1 + cos 5t, 0.5 (1 + sin 5t + cos 5t)], body FRD, N m.

    ``inertia_kg_m2`` is diag(I_q) (kg m^2); the bracket is dimensionless per the paper, so the
    moment equals the inertia times the bracket componentwise.
    """
    s, c = math.sin(5.0 * t_s), math.cos(5.0 * t_s)
    ix, iy, iz = inertia_kg_m2
    return (ix * (1.0 + s), iy * (1.0 + c), iz * 0.5 * (1.0 + s + c))


def no_moment_frd_nm(t_s: float, inertia_kg_m2: Vec3) -> Vec3:
    """No disturbance moment."""
    return ZERO3


MOMENT_MODELS: dict[str, Callable[[float, Vec3], Vec3]] = {
    "none": no_moment_frd_nm,
    "paper_eq19": paper_eq19_moment_frd_nm,
}


def moment_model(kind: str) -> Callable[[float, Vec3], Vec3]:
    """The moment function ``f(t_s, inertia_kg_m2) -> Vec3`` named in a scenario (``disturbance.moments``)."""
    try:
        return MOMENT_MODELS[kind]
    except KeyError:
        raise DisturbanceError(f"unknown moment disturbance {kind!r}; expected one of "
                               f"{sorted(MOMENT_MODELS)}") from None


class WindModel:
    """Mean wind plus first-order Gauss-Markov (Dryden-like) gusts, NED, m/s.

    Each axis carries an independent Ornstein-Uhlenbeck process with stationary 1-sigma
    ``gust_m_s`` and correlation time ``time_constant_s`` (default: length scale / reference
    speed, the Dryden relation tau = L / V with V = max(|mean wind|, 5 m/s)). It is advanced with the
    exact discretisation at ``update_rate_hz`` and held between updates (zero-order hold), so a
    caller at the physics rate costs a comparison most of the time.
    """

    def __init__(self, mean_wind_ned_m_s: Vec3 = ZERO3, gust_m_s: float = 0.0, seed: int = 0,
                 length_scale_m: float = 50.0, time_constant_s: float | None = None,
                 update_rate_hz: float = 100.0) -> None:
        if gust_m_s < 0.0 or not math.isfinite(gust_m_s):
            raise DisturbanceError(f"gust_m_s must be finite and >= 0, got {gust_m_s!r}")
        if update_rate_hz <= 0.0:
            raise DisturbanceError(f"update_rate_hz must be > 0, got {update_rate_hz!r}")
        if time_constant_s is None:
            if length_scale_m <= 0.0:
                raise DisturbanceError(f"length_scale_m must be > 0, got {length_scale_m!r}")
            v_ref = max(math.sqrt(sum(c * c for c in mean_wind_ned_m_s)), 5.0)
            time_constant_s = length_scale_m / v_ref
        if time_constant_s <= 0.0:
            raise DisturbanceError(f"time_constant_s must be > 0, got {time_constant_s!r}")
        self.mean_wind_ned_m_s: Vec3 = (float(mean_wind_ned_m_s[0]), float(mean_wind_ned_m_s[1]),
                                        float(mean_wind_ned_m_s[2]))
        self.gust_m_s = float(gust_m_s)
        self.time_constant_s = float(time_constant_s)
        self.update_period_s = 1.0 / update_rate_hz
        self._a = math.exp(-self.update_period_s / self.time_constant_s)
        self._b = self.gust_m_s * math.sqrt(1.0 - self._a * self._a)
        self._rng = random.Random(seed)
        sg = self.gust_m_s
        # start from the stationary distribution so statistics hold from t = 0
        self._g = [self._rng.gauss(0.0, sg), self._rng.gauss(0.0, sg), self._rng.gauss(0.0, sg)]
        self._k = 0                          # index of the update interval currently held
        self._value: Vec3 = self._compose()

    @classmethod
    def from_spec(cls, spec: DisturbanceSpec, seed: int, **kwargs: float) -> WindModel:
        """From a scenario's ``[disturbance]`` (wind given in the scenario/ENU frame)."""
        return cls(enu_to_ned(spec.wind_m_s), spec.gust_m_s, seed, **kwargs)

    def _compose(self) -> Vec3:
        mn, me, md = self.mean_wind_ned_m_s
        g = self._g
        return (mn + g[0], me + g[1], md + g[2])

    def wind_ned_m_s(self, t_s: float) -> Vec3:
        """Wind at time ``t_s`` (s, non-decreasing across calls), NED, m/s."""
        k = int(math.floor(t_s / self.update_period_s + 1e-9))
        if k == self._k:
            return self._value
        if k < self._k:
            raise DisturbanceError(f"wind queried backwards in time: t={t_s} s before update {self._k}")
        if self.gust_m_s > 0.0:
            a, b, g, gauss = self._a, self._b, self._g, self._rng.gauss
            for _ in range(k - self._k):
                g[0] = a * g[0] + b * gauss(0.0, 1.0)
                g[1] = a * g[1] + b * gauss(0.0, 1.0)
                g[2] = a * g[2] + b * gauss(0.0, 1.0)
        self._k = k
        self._value = self._compose()
        return self._value
