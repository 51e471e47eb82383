"""The landing QP condensed onto the jerk and solved by DAQP (dual active set, for embedded MPC).

Same problem, same interface as :class:`companion.mpc.qp.LandingQp` (one axis, states interleaved
``[e_p, e_v, a]`` per knot, jerk last; rows init, dynamics, position, velocity, acceleration, jerk): the
initial-state and dynamics equalities are eliminated, ``x = c + M u`` with ``M`` built once from the
constant ``Ad, Bd`` (the horizon-normalised units keep them constant) and ``c`` from the initial state and the
dynamics' defects per solve. DAQP then solves ``min 1/2 u' H u + f' u`` with ``H = M' P_x M + P_u`` (built
once per weight set) under the jerk boxes (simple bounds) and the state rows that have a finite side.
Active-set: the solution is exact (no ADMM tolerance) and an infeasible QP is told at once; each solve starts
from the previous working set. Why DAQP: docs/planner.md, "Solver".
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import daqp
import numpy as np
from numpy.typing import NDArray

from companion.mpc.discretize import discretize
from companion.mpc.qp import OSQP_INFTY, LandingQp, QpObserver, QpStatus, QpTag, gather_axes

FloatArray = NDArray[np.float64]

# DAQP exit flags (daqp/include/constants.h)
_DAQP_STATUS = {1: QpStatus.SOLVED, 2: QpStatus.SOLVED, -1: QpStatus.PRIMAL_INFEASIBLE,
                -3: QpStatus.DUAL_INFEASIBLE, -4: QpStatus.MAX_ITER, -5: QpStatus.NON_CONVEX}
_EQUALITY = 5            # DAQP's constraint sense: active + immutable


@functools.cache
def single_threaded_blas() -> None:
    """Run the process's BLAS on one thread (once; the planner's condensed products are its only dense BLAS
    calls). They are small (at most a few hundred rows): OpenBLAS's threads add nothing but their wake-up
    and spin, which put a 4-5 ms tail on 1-2 % of the replans at N >= 80 on a 2-core machine (1 ms on one
    thread), and on a Jetson-class board the cores belong to the vision and the stream."""
    from threadpoolctl import threadpool_limits
    threadpool_limits(limits=1, user_api="blas")


@dataclass(frozen=True, eq=False)
class _Condensing:
    """The condensed dynamics of one (knots, velocity rows, step), shared by every axis and instance:
    ``x = phi x_0 + psi d + m u`` (``d`` the dynamics rows' values) and the state index of each state row."""

    phi: FloatArray            # (n_state, 3)
    psi: FloatArray            # (n_state, 3 n)
    m: FloatArray              # (n_state, n)
    row_state: NDArray[np.intp]
    phi_t: FloatArray          # transposes, C-contiguous, for the three axes' free responses at once
    psi_t: FloatArray


@functools.lru_cache(maxsize=64)
def _condensing(n: int, velocity_rows_every_knot: bool, step: float) -> _Condensing:
    ad, bd = discretize(step)
    # x_k = phi_k x_0 + sum_{j<k} psi_{k,j} d_j + sum_{j<k} m_{k,j} u_j,  psi_{k,j} = Ad^(k-1-j)
    ns = 3 * (n + 1)
    phi, psi, m = np.zeros((ns, 3)), np.zeros((ns, 3 * n)), np.zeros((ns, n))
    phi[0:3] = np.eye(3)
    for k in range(n):
        r0, r1 = 3 * k, 3 * (k + 1)
        phi[r1:r1 + 3] = ad @ phi[r0:r1]
        psi[r1:r1 + 3] = ad @ psi[r0:r1]
        psi[r1:r1 + 3, 3 * k:3 * k + 3] += np.eye(3)
        m[r1:r1 + 3] = ad @ m[r0:r1]
        m[r1:r1 + 3, k] += bd[:, 0]
    # the state rows (position, velocity, acceleration) as rows on x: the state index of each
    vel_knots = range(1, n + 1) if velocity_rows_every_knot else [n]
    row_state = np.array([3 * k for k in range(1, n + 1)] + [3 * k + 1 for k in vel_knots]
                         + [3 * k + 2 for k in range(1, n + 1)], dtype=np.intp)
    out = _Condensing(phi, psi, m, row_state, np.ascontiguousarray(phi.T), np.ascontiguousarray(psi.T))
    for a in (out.phi, out.psi, out.m, out.row_state, out.phi_t, out.psi_t):
        a.setflags(write=False)
    return out


class CondensedQp:
    """One axis' landing QP on DAQP; ``velocity_rows_every_knot`` and ``step`` as LandingQp's."""

    observers: ClassVar[list[QpObserver]] = LandingQp.observers   # one registry, whichever solver runs

    def __init__(self, n_knots: int, velocity_rows_every_knot: bool, step: float, iter_limit: int = 2000,
                 tag: QpTag | None = None) -> None:
        if n_knots < 2:
            raise ValueError("n_knots >= 2 required")
        self.n_knots = n = int(n_knots)
        self.n_axes = 1
        self.n_vel = n if velocity_rows_every_knot else 1
        self.n_state = 3 * (n + 1)
        self.n_var = self.n_state + n
        self.n_con = 3 + 3 * n + n + self.n_vel + n + n
        self.off_init, self.off_dyn = 0, 3
        self.off_pos = 3 + 3 * n
        self.off_vel = self.off_pos + n
        self.off_acc = self.off_vel + self.n_vel
        self.off_jerk = self.off_acc + n
        self.step = float(step)
        self.tag = tag if tag is not None else QpTag()
        self.iter_limit = int(iter_limit)
        self.last_solve_tight = False
        single_threaded_blas()
        cd = _condensing(n, self.n_vel == n, self.step)
        self._cd = cd
        self._phi, self._psi, self._m, self._row_state = cd.phi, cd.psi, cd.m, cd.row_state
        self._p_diag: FloatArray | None = None
        self._h: FloatArray | None = None
        self._model: Any = None
        self._pattern: bytes | None = None
        self._keep: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._rows: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._hi_inf: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._lo_inf: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._sense: NDArray[np.int32] = np.zeros(n, dtype=np.int32)
        self._bu: FloatArray = np.zeros(n)
        self._bl: FloatArray = np.zeros(n)
        self._c: FloatArray = np.zeros(self.n_state)
        self._g: FloatArray = np.zeros((0, n))
        self._a_matrix: Any = None

    # --- the LandingQp interface ------------------------------------------------------------------------
    @property
    def p_diag(self) -> FloatArray:
        assert self._p_diag is not None
        return self._p_diag

    @property
    def a_matrix(self) -> Any:
        """The uncondensed constraint matrix, LandingQp's (for observers only; built on first use)."""
        if self._a_matrix is None:
            from companion.mpc.qp import LandingQp, OsqpSettings
            self._a_matrix = LandingQp(self.n_knots, 1, self.n_vel == self.n_knots, OsqpSettings(),
                                       self.step).a_matrix
        return self._a_matrix

    def set_cost_diag(self, cost_diag: FloatArray) -> None:
        px = 2.0 * np.asarray(cost_diag, dtype=float).ravel()
        if self._p_diag is not None and np.array_equal(px, self._p_diag):
            return
        self._p_diag = px
        ns = self.n_state
        pxs, pu = px[:ns], px[ns:]
        self._h = self._m.T @ (pxs[:, None] * self._m) + np.diag(pu)
        self._model = None              # a new H: a new model at the next solve

    def solve_lu(self, lo: FloatArray, hi: FloatArray, tight: bool = False
                 ) -> tuple[QpStatus, FloatArray | None, int]:
        """Solve with the row bounds ``lo``/``hi`` (LandingQp's layout; +-1e30 is infinity): ``(status, x,
        iterations)``, ``x`` LandingQp's variables (states and jerk). ``tight`` is accepted for the
        interface: an active-set solution is exact already."""
        status, u, iters = self.solve_jerk(lo, hi, tight)
        return status, None if u is None else self._states(u), iters

    def solve_jerk(self, lo: FloatArray, hi: FloatArray, tight: bool = False
                   ) -> tuple[QpStatus, FloatArray | None, int]:
        """:meth:`solve_lu` returning only the jerk ``u`` (n_knots,) of the solution: the states ``c + M u``
        are formed only for observers. One axis alone (the interface, and the contract tests' reference);
        the planner prepares its three axes together (:class:`CondensedAxes`)."""
        t0 = time.perf_counter() if self.observers else 0.0
        assert self._h is not None and self._p_diag is not None
        n, ns = self.n_knots, self.n_state
        c = self._phi @ lo[0:3] + self._psi @ lo[self.off_dyn:self.off_pos]
        f = self._m.T @ (self._p_diag[:ns] * c)
        st_lo, st_hi = lo[self.off_pos:self.off_jerk], hi[self.off_pos:self.off_jerk]
        lo_fin, hi_fin = st_lo > -OSQP_INFTY, st_hi < OSQP_INFTY
        pattern = lo_fin.tobytes() + hi_fin.tobytes() + (st_lo == st_hi).tobytes()
        if pattern != self._pattern or self._model is None:
            self._set_pattern(st_lo, st_hi, lo_fin, hi_fin, pattern)
        self._c = c
        # the bounds of [jerk; kept state rows - their free response]; an infinite side stays infinite
        off = c.take(self._rows)
        bu, bl = self._bu, self._bl
        bu[:n] = hi[self.off_jerk:self.off_jerk + n]
        bl[:n] = lo[self.off_jerk:self.off_jerk + n]
        np.subtract(st_hi.take(self._keep), off, out=bu[n:])
        np.subtract(st_lo.take(self._keep), off, out=bl[n:])
        bu[self._hi_inf] = np.inf
        bl[self._lo_inf] = -np.inf
        return self._solve_prepared(f, bu, bl, lo, hi, tight, t0)

    def _solve_prepared(self, f: FloatArray, bu: FloatArray, bl: FloatArray, lo: FloatArray, hi: FloatArray,
                        tight: bool, t0: float) -> tuple[QpStatus, FloatArray | None, int]:
        """DAQP on the gradient ``f`` and the bounds ``bu``/``bl`` of the current pattern (formed by
        :meth:`solve_jerk` or, for three axes at once, :class:`CondensedAxes`); ``lo``/``hi`` for the
        observers."""
        if self._model is None:
            self._model = daqp.Model()
            self._model.settings = {"iter_limit": self.iter_limit}
            self._model.setup(self._h, f, self._g, bu, bl, self._sense)
        else:
            self._model.update(f=f, bupper=bu, blower=bl)
        u, _, flag, info = self._model.solve()
        status = _DAQP_STATUS.get(int(flag), QpStatus.ERROR)
        iters = int(info.get("iterations", 0))
        uv: FloatArray | None = None
        if status is QpStatus.SOLVED and u is not None:
            uv = u                      # DAQP returns a new array every solve
        elif status is not QpStatus.SOLVED:
            self._model = None          # start the next solve from a clean working set
        self.last_solve_tight = tight
        if self.observers:
            x = None if uv is None else self._states(uv)
            for obs in self.observers:
                obs(self, lo, hi, status, x, iters, time.perf_counter() - t0)  # type: ignore[arg-type]
        return status, uv, iters

    def _set_pattern(self, st_lo: FloatArray, st_hi: FloatArray, lo_fin: NDArray[np.bool_],
                     hi_fin: NDArray[np.bool_], pattern: bytes) -> None:
        """A new set of finite state-row sides or equalities: DAQP's constraint rows (the state rows with a
        finite side), their senses, the bound buffers and where their infinite sides are."""
        n = self.n_knots
        keep = np.flatnonzero(lo_fin | hi_fin)
        self._keep = keep
        self._rows = self._row_state[keep]
        self._g = np.ascontiguousarray(self._m[self._rows])
        self._hi_inf = n + np.flatnonzero(~hi_fin[keep])
        self._lo_inf = n + np.flatnonzero(~lo_fin[keep])
        self._sense = np.concatenate([np.zeros(n, dtype=np.int32),
                                      np.where(st_lo[keep] == st_hi[keep], _EQUALITY, 0).astype(np.int32)])
        self._bu = np.empty(n + keep.size)
        self._bl = np.empty(n + keep.size)
        self._pattern = pattern
        self._model = None

    def _states(self, u: FloatArray) -> FloatArray:
        """LandingQp's variable vector ``[states; jerk]`` of the jerk ``u`` (the states ``c + M u`` of the
        last solve's free response)."""
        return np.concatenate([self._c + self._m @ u, u])


class CondensedAxes:
    """The three axes' condensed QPs of one planner instance set, prepared together.

    The same problems and solutions as three :meth:`CondensedQp.solve_jerk` calls (the axes share the
    condensed dynamics): the free responses, gradients and DAQP bounds of all three are formed in a few
    whole-array operations instead of a dozen small ones per axis (a numpy call on these sizes costs more
    than its arithmetic); each axis keeps its own DAQP model and working set.
    """

    def __init__(self, axes: list[CondensedQp]) -> None:
        if len(axes) != 3 or any(a._cd is not axes[0]._cd for a in axes):
            raise ValueError("three axes of the same condensed dynamics required")
        self.axes = axes
        q = axes[0]
        self._n, self._ns, self._ncon = q.n_knots, q.n_state, q.n_con
        # the three free responses, and one zero after them (the jerk bounds' "free response")
        self._cbuf = np.zeros(3 * q.n_state + 1)
        self._c = self._cbuf[:3 * q.n_state].reshape(3, q.n_state)
        self._pattern: bytes | None = None
        self._p_of: tuple[FloatArray | None, ...] = (None, None, None)
        self._p3: FloatArray = np.zeros((3, q.n_state))
        self._g_idx: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._c_idx: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._hi_inf: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._lo_inf: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._bu: FloatArray = np.zeros(0)
        self._bl: FloatArray = np.zeros(0)
        self._views: list[tuple[FloatArray, FloatArray]] = []
        self._own: list[bytes | None] = [None, None, None]

    def solve(self, lo: FloatArray, hi: FloatArray, kf: int, tight: bool = False
              ) -> tuple[QpStatus, FloatArray | None, int]:
        """The three axes with the row bounds ``lo``/``hi`` (3, n_con), C-contiguous: ``gather_axes``'s
        ``(status, jerk (3, kf) or None, iterations)``."""
        t0 = time.perf_counter() if CondensedQp.observers else 0.0
        axes, q = self.axes, self.axes[0]
        o_pos, o_jerk = q.off_pos, q.off_jerk
        p = tuple(a._p_diag for a in axes)
        if any(x is not y for x, y in zip(p, self._p_of)):
            for i, pd in enumerate(p):
                assert pd is not None
                self._p3[i] = pd[:self._ns]
            self._p_of = p
        cd = q._cd
        c = self._c
        np.matmul(lo[:, 0:3], cd.phi_t, out=c)
        c += lo[:, q.off_dyn:o_pos] @ cd.psi_t
        f = (c * self._p3) @ cd.m
        st_lo, st_hi = lo[:, o_pos:o_jerk], hi[:, o_pos:o_jerk]
        lo_fin, hi_fin, eq = st_lo > -OSQP_INFTY, st_hi < OSQP_INFTY, st_lo == st_hi
        pattern = lo_fin.tobytes() + hi_fin.tobytes() + eq.tobytes()
        if pattern != self._pattern or any(a._pattern is not o for a, o in zip(axes, self._own)):
            self._set_pattern(st_lo, st_hi, lo_fin, hi_fin, eq, pattern)
        off = self._cbuf.take(self._c_idx)
        np.subtract(hi.reshape(-1).take(self._g_idx), off, out=self._bu)
        np.subtract(lo.reshape(-1).take(self._g_idx), off, out=self._bl)
        self._bu[self._hi_inf] = np.inf
        self._bl[self._lo_inf] = -np.inf
        for i, a in enumerate(axes):
            a._c = c[i]
        views = self._views
        return gather_axes((a._solve_prepared(f[i], views[i][0], views[i][1], lo[i], hi[i], tight, t0)
                            for i, a in enumerate(axes)), kf)

    def _set_pattern(self, st_lo: FloatArray, st_hi: FloatArray, lo_fin: NDArray[np.bool_],
                     hi_fin: NDArray[np.bool_], eq: NDArray[np.bool_], pattern: bytes) -> None:
        """A new joint pattern: each axis' own (its model kept if unchanged) and the gather indices that
        form the three axes' DAQP bounds, ``[jerk; kept state rows - their free response]`` each, in one
        buffer."""
        n, ns, ncon = self._n, self._ns, self._ncon
        g_parts, c_parts, hi_parts, lo_parts, spans = [], [], [], [], []
        start = 0
        for i, a in enumerate(self.axes):
            own = lo_fin[i].tobytes() + hi_fin[i].tobytes() + eq[i].tobytes()
            if own != a._pattern:
                a._set_pattern(st_lo[i], st_hi[i], lo_fin[i], hi_fin[i], own)
            k = a._keep
            g_parts += [i * ncon + a.off_jerk + np.arange(n), i * ncon + a.off_pos + k]
            c_parts += [np.full(n, 3 * ns), i * ns + a._rows]
            hi_parts.append(start + a._hi_inf)
            lo_parts.append(start + a._lo_inf)
            spans.append((start, start + n + k.size))
            start += n + k.size
        self._g_idx = np.concatenate(g_parts).astype(np.intp)
        self._c_idx = np.concatenate(c_parts).astype(np.intp)
        self._hi_inf = np.concatenate(hi_parts).astype(np.intp)
        self._lo_inf = np.concatenate(lo_parts).astype(np.intp)
        self._bu, self._bl = np.empty(start), np.empty(start)
        # each update hands DAQP these views (it keeps pointers to what it is given), so a model set up on
        # an axis' own buffers follows the new ones
        self._views = [(self._bu[s:e], self._bl[s:e]) for s, e in spans]
        self._pattern = pattern
        self._own = [a._pattern for a in self.axes]
