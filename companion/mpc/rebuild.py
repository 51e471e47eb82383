"""The exact plan of a QP solution: the ZOH integration of its jerk from the true initial state.

The QP's terminal residual (an ADMM tolerance; DAQP's is at rounding level) is removed by a minimum
slack-weighted-norm jerk correction, alternated with an acceleration repair, the jerk clipped to ``j_max``
and the result validated cheaply (docs/planner.md, "Numerics"). Per-axis 3-vectors are Python floats here:
a numpy call on a 3-vector costs more than its arithmetic.
"""

from __future__ import annotations

import math

import numpy as np

from companion.mpc.config import MpcConfig
from companion.mpc.types import FloatArray, Plan, PlannerMode, VehicleKinematics

_EMPTY = np.zeros((0, 0))
_EMPTY.setflags(write=False)


class PlanRebuilder:
    """Rebuilds and validates the plan of one QP jerk (one per planner core: it caches the terminal
    sensitivities per terminal knot)."""

    def __init__(self, config: MpcConfig) -> None:
        self.config = config
        self._up = config.up_axis
        self._v_target = [0.0, 0.0, 0.0]
        self._v_target[config.up_axis] = -config.touchdown_vertical_speed_m_s
        self._proj_cache: dict[tuple[int, bool], FloatArray] = {}

    def build(self, t_s: float, h: float, kf: int, beyond: bool, a_term: list[float] | None,
              vehicle: VehicleKinematics, a0: FloatArray, a0l: list[float], pp: FloatArray, vp: FloatArray,
              jerk: FloatArray, mode: PlannerMode, floor_rel: FloatArray, exact: bool = False) -> Plan | None:
        """Exact ZOH plan (knots 0..kf) from the true initial state (``a0`` the clipped initial
        acceleration, as an array and as floats) and the QP jerk (kf, 3), which this takes over
        (clipped in place); None if it fails validation.

        ``exact``: the jerk is an active-set solution (DAQP), on the terminal set to rounding, so the
        terminal correction is skipped unless an acceleration repair moved it; the validation is the same.

        The check that makes the plan trusted (``Plan.trusted``): the knots are cumulative sums of the
        finite, clipped jerk from a finite state, so a non-finite value anywhere reaches the terminal
        position or velocity, which are checked.
        """
        cfg = self.config
        if not math.isfinite(float(jerk.sum())):      # a sum of finite values of this size is finite
            return None
        p0, v0 = vehicle.position_m, vehicle.velocity_m_s
        j_max = cfg.j_max_m_s3
        g = target = _EMPTY
        ppk, vpk = pp[kf].tolist(), vp[kf].tolist()
        vt = self._v_target
        correct = not beyond and not exact
        if correct:
            g, target = self._terminal_set(h, kf, a_term, p0, v0, a0l, ppk, vpk)
        a_max = cfg.a_max_m_s2
        a_cap = a_max * (1.0 - 0.5 * cfg.bound_margin)
        np.maximum(jerk, -j_max, out=jerk)
        np.minimum(jerk, j_max, out=jerk)
        knots = np.empty((3, kf + 1, 3))      # position, velocity, acceleration: one allocation
        pos, vel, acc = knots[0], knots[1], knots[2]
        within = False
        for _ in range(8):      # alternating projections: terminal set (jerk box) / acceleration box
            if correct:
                corrected = self._terminal_correction(jerk, g, target, j_max, kf)
                if corrected is None:
                    return None
                jerk = corrected
            # the knot accelerations; an ADMM solution's beyond the box are clipped and the jerk re-derived
            acc_k = acc[1:]
            jerk.cumsum(axis=0, out=acc_k)
            acc_k *= h
            acc_k += a0
            if abs(acc_k).max() <= a_max * (1.0 + 1e-9):
                within = True
                break
            acc_k = np.clip(acc_k, -a_cap, a_cap)
            jerk = np.clip(np.diff(np.vstack([a0, acc_k]), axis=0) / h, -j_max, j_max)
            if not beyond and not correct:      # exact, but the repair moved it off the terminal set
                g, target = self._terminal_set(h, kf, a_term, p0, v0, a0l, ppk, vpk)
                correct = True
        j = jerk        # within +-j_max: clipped above, by the correction or by the repair
        acc[0], vel[0], pos[0] = a0, v0, p0
        if not within:       # the repair moved the jerk after the last acceleration check
            j.cumsum(axis=0, out=acc[1:])
            acc[1:] *= h
            acc[1:] += a0
        (h * acc[:-1] + (0.5 * h * h) * j).cumsum(axis=0, out=vel[1:])
        vel[1:] += v0
        (h * vel[:-1] + (0.5 * h * h) * acc[:-1] + (h ** 3 / 6.0) * j).cumsum(axis=0, out=pos[1:])
        pos[1:] += p0
        # cheap validation (finite, limits, floor, terminal)
        posk, velk = pos[kf].tolist(), vel[kf].tolist()
        if not all(math.isfinite(x) for x in posk + velk):
            return None
        if not within and abs(acc[1:]).max() > a_max * (1.0 + 1e-6):
            return None
        up, tol = self._up, cfg.terminal_tolerance_m
        if kf > 1 and (pos[1:kf, up] - pp[1:kf, up] - floor_rel).min() < -tol:
            return None
        if not beyond and (max(abs(posk[i] - ppk[i]) for i in range(3)) > tol
                           or max(abs(velk[i] - vpk[i] - vt[i]) for i in range(3)) > tol):
            return None
        return Plan.trusted(t_s, h, pos, vel, acc, j, mode)

    def _terminal_set(self, h: float, kf: int, a_term: list[float] | None, p0: FloatArray, v0: FloatArray,
                      a0l: list[float], ppk: list[float], vpk: list[float]) -> tuple[FloatArray, FloatArray]:
        """The terminal conditions on the jerk: sensitivities G (r, kf) and targets (r, 3), the terminal
        position, velocity (and pinned acceleration) less their jerk-free parts, in units of G."""
        g = self._projector(kf, a_term is not None)
        vt = self._v_target
        tt = kf * h
        h3, hh, half = h ** 3, h * h, 0.5 * tt * tt
        p0l, v0l = p0.tolist(), v0.tolist()
        rows = [[(ppk[i] - p0l[i] - tt * v0l[i] - half * a0l[i]) / h3 for i in range(3)],
                [(vpk[i] + vt[i] - v0l[i] - tt * a0l[i]) / hh for i in range(3)]]
        if a_term is not None:
            rows.append([(a_term[i] - a0l[i]) / h for i in range(3)])
        return g, np.array(rows)

    def _projector(self, kf: int, a_pin: bool) -> FloatArray:
        """Terminal sensitivities G (r, kf) of ``[p/h^3, v/h^2(, a/h)]`` at knot kf to the jerk (cached)."""
        key = (kf, a_pin)
        hit = self._proj_cache.get(key)
        if hit is not None:
            return hit
        m = (kf - 1 - np.arange(kf)).astype(float)       # steps from interval k to knot kf
        rows = [1.0 / 6.0 + m / 2.0 + m * m / 2.0, 0.5 + m]
        if a_pin:
            rows.append(np.ones(kf))
        g = np.array(rows)
        g.setflags(write=False)
        self._proj_cache[key] = g
        return g

    @staticmethod
    def _terminal_correction(jerk: FloatArray, g: FloatArray, target: FloatArray, j_max: float,
                             kf: int) -> FloatArray | None:
        """Minimum slack-weighted-norm jerk change reaching ``g @ jerk = target`` (saturated
        intervals do not move), iterated with clipping to ``j_max``."""
        for _ in range(3):
            res = target - g @ jerk                 # (r, 3)
            if abs(res).max() < 1e-9 * j_max * kf:
                break
            s_w = np.maximum(j_max - np.abs(jerk), 0.0) + 1e-12 * j_max   # (kf, 3)
            gram = np.einsum("ik,jk,ka->aij", g, g, s_w)                   # (3, r, r)
            try:
                lam = np.linalg.solve(gram, res.T[:, :, None])[:, :, 0]    # (3, r)
            except np.linalg.LinAlgError:
                return None
            jerk = np.clip(jerk + s_w * (g.T @ lam.T), -j_max, j_max)
        return jerk
