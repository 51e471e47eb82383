"""Sparse OSQP core of the landing MPC, built once, updated per replan (paper eq. 14).

Variables (per axis, time-normalised (``step`` = h / time unit) and length-scaled, see
docs/planner.md, "Numerics")::

    z = [x~_0, ..., x~_N, u~_0, ..., u~_{N-1}],   x~_k = [e~_p, e~_v, a~]_k,   n = 3 (N+1) + N

where ``e`` is the vehicle state relative to a reference trajectory (the platform prediction) and
``a~``/``u~`` are the vehicle's own acceleration and jerk. Rows (per axis, in this order)::

    init   3      x~_0                           = x~_init          (equality)
    dyn    3N     x~_{k+1} - Ad x~_k - Bd u~_k   = d~_k             (equality, defects d~)
    pos    N      e~_p(k),      k = 1..N         in [pos_lo, pos_hi] (floor / terminal equality)
    vel    Nv     e~_v(k)                        in [vel_lo, vel_hi] (Nv = 1: k = N only; Nv = N: k = 1..N)
    acc    N      a~(k),        k = 1..N         in [acc_lo, acc_hi]
    jerk   N      u~(k),        k = 0..N-1       in [jerk_lo, jerk_hi]

``Ad, Bd = discretize(step)`` are h-free constants, so the matrix ``A`` is constant; every replan
only changes ``l``/``u`` (:meth:`LandingQp.solve_lu`, in place); the planner's weights are h-free
too, so ``update(Px=...)`` (:meth:`LandingQp.set_cost_diag`) runs only when the terminal knot or
mode changes. ``n_axes`` identical blocks may be stacked into
one QP (block diagonal); the planner measures and picks the faster layout.

The cost is ``sum_i w_i z_i^2`` (``P = 2 diag(w)``, ``q = 0``): every objective of the paper
(eq. 11, 13) is diagonal once the references are folded into the relative variables.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import osqp
from numpy.typing import NDArray
from scipy import sparse

from companion.mpc.discretize import discretize, step_normalised_matrices

FloatArray = NDArray[np.float64]

OSQP_INFTY = 1e30   # osqp's infinity: bounds are clipped to +-OSQP_INFTY before update_bounds


class QpStatus(enum.Enum):
    """OSQP's outcome, mapped from ``info.status_val``."""

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    MAX_ITER = "max_iter_reached"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    TIME_LIMIT = "time_limit_reached"
    NON_CONVEX = "non_convex"
    UNSOLVED = "unsolved"
    ERROR = "error"


# osqp 0.6.x status_val codes (osqp/include/constants.h).
_OSQP_STATUS: dict[int, QpStatus] = {
    1: QpStatus.SOLVED,
    2: QpStatus.SOLVED_INACCURATE,
    -2: QpStatus.MAX_ITER,
    -3: QpStatus.PRIMAL_INFEASIBLE,
    3: QpStatus.PRIMAL_INFEASIBLE,     # primal infeasible, inaccurate
    -4: QpStatus.DUAL_INFEASIBLE,
    4: QpStatus.DUAL_INFEASIBLE,       # dual infeasible, inaccurate
    -5: QpStatus.ERROR,                # interrupted
    -6: QpStatus.TIME_LIMIT,
    -7: QpStatus.NON_CONVEX,
    -10: QpStatus.UNSOLVED,
}


def map_osqp_status(status_val: int) -> QpStatus:
    """Map OSQP's integer ``status_val`` to :class:`QpStatus` (unknown codes -> ``ERROR``)."""
    return _OSQP_STATUS.get(int(status_val), QpStatus.ERROR)


@dataclass(frozen=True)
class OsqpSettings:
    """OSQP settings used by every planner instance.

    Attributes
    ----------
    eps_abs, eps_rel : float
        Absolute / relative termination tolerances (scaled QP units), in (0, 1e-2].
    eps_retry : float
        Tolerance of the single retry after an inaccurate / unvalidated solve, (0, 1e-2].
    eps_search : float
        Tolerance (abs and rel) of the T_A-search solves (own OSQP instances), (0, 1e-1].
    max_iter : int
        ADMM iteration cap, >= 10.
    max_iter_search : int
        The cap of the T_A search's candidate solves (for a QP of up to ``weight_reference_knots`` knots;
        proportionally more above), >= 10: a candidate that has not converged by then
        is taken as infeasible (near the feasibility edge ADMM crawls for thousands of iterations before
        it can tell; the search only needs to know the candidate is not a good one).
    polish : bool
        Solution polishing (active-set refinement; makes active bounds and equalities exact).
    rho, sigma, alpha : float
        ADMM step, regularisation and relaxation parameters.
    adaptive_rho : bool
        Let OSQP adapt rho.
    adaptive_rho_interval : int
        Iterations between rho adaptations (0: OSQP's timing-based default, which makes the
        iteration counts, and hence the plans, depend on the machine load; > 0 is deterministic).
    scaling : int
        Ruiz equilibration iterations, 0..100.
    check_termination : int
        Check the termination criteria every this many iterations.
    warm_start : bool
        Start each solve from the previous solution.
    polish_refine_iter : int
        Iterative-refinement steps of the polish.
    """

    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    eps_retry: float = 1e-4
    eps_search: float = 1e-3
    max_iter: int = 4000
    max_iter_search: int = 300
    polish: bool = False
    rho: float = 0.003
    sigma: float = 1e-6
    alpha: float = 1.6
    adaptive_rho: bool = True
    adaptive_rho_interval: int = 25
    scaling: int = 10
    check_termination: int = 10
    warm_start: bool = True
    polish_refine_iter: int = 3

    def __post_init__(self) -> None:
        if not (0.0 < self.eps_abs <= 1e-2 and 0.0 < self.eps_rel <= 1e-2 and 0.0 < self.eps_retry <= 1e-2
                and 0.0 < self.eps_search <= 1e-1):
            raise ValueError("OSQP eps_abs/eps_rel must be in (0, 1e-2]")
        if self.max_iter < 10 or self.max_iter_search < 10 or not (0 <= self.scaling <= 100) \
                or self.check_termination < 1:
            raise ValueError("OSQP max_iter >= 10, 0 <= scaling <= 100, check_termination >= 1")
        if not (self.rho > 0 and self.sigma > 0 and 0 < self.alpha < 2):
            raise ValueError("OSQP rho, sigma > 0 and 0 < alpha < 2")


class _WrapperModel:
    """Fallback with the compiled model's ``update_bounds``/``solve`` signature."""

    def __init__(self, solver: osqp.OSQP) -> None:
        self._solver = solver

    def update_bounds(self, lo: FloatArray, hi: FloatArray) -> None:
        self._solver.update(l=lo, u=hi)

    def solve(self) -> Any:
        return self._solver.solve()


@dataclass(frozen=True)
class QpBounds:
    """Per-solve data of a :class:`LandingQp` (scaled units), leading axis = stacked axis.

    Attributes
    ----------
    x0 : ndarray, shape (n_axes, 3)
        Initial scaled state.
    defects : ndarray, shape (n_axes, N, 3)
        Right-hand side ``d~_k`` of the dynamics rows.
    pos_lo, pos_hi : ndarray, shape (n_axes, N)
        Bounds of ``e~_p(k)``, k = 1..N.
    vel_lo, vel_hi : ndarray, shape (n_axes, Nv)
        Bounds of the velocity rows.
    acc_lo, acc_hi : ndarray, shape (n_axes, N)
        Bounds of ``a~(k)``, k = 1..N.
    jerk_lo, jerk_hi : ndarray, shape (n_axes, N)
        Bounds of ``u~(k)``, k = 0..N-1.
    cost_diag : ndarray, shape (n_axes, n)
        Diagonal cost weights ``w`` (cost = sum w z^2).
    """

    x0: FloatArray
    defects: FloatArray
    pos_lo: FloatArray
    pos_hi: FloatArray
    vel_lo: FloatArray
    vel_hi: FloatArray
    acc_lo: FloatArray
    acc_hi: FloatArray
    jerk_lo: FloatArray
    jerk_hi: FloatArray
    cost_diag: FloatArray


@dataclass(frozen=True)
class QpSolution:
    """Result of one :meth:`LandingQp.solve`.

    Attributes
    ----------
    status : QpStatus
    states : ndarray, shape (n_axes, N+1, 3) or None
        Scaled ``[e~_p, e~_v, a~]`` knots (None unless a primal solution exists).
    jerk : ndarray, shape (n_axes, N) or None
        Scaled jerk ``u~``.
    cost : float
        ``sum w z^2`` at the solution (scaled units), ``inf`` without a solution.
    iterations : int
        ADMM iterations.
    solve_time_s : float
        Wall time of update + solve, s.
    """

    status: QpStatus
    states: FloatArray | None
    jerk: FloatArray | None
    cost: float
    iterations: int
    solve_time_s: float


@dataclass(frozen=True)
class QpTag:
    """What a :class:`LandingQp` instance is for: metadata only, read by benchmark observers.

    Attributes
    ----------
    mode : str
        The planner mode whose weights it carries (``PlannerMode.value``), "" if unset.
    search : bool
        A T_A-search instance (loose ``eps_search``) rather than a tracking one.
    axis : int
        The axis it solves (0..2), -1 for stacked axes.
    """

    mode: str = ""
    search: bool = False
    axis: int = -1


def gather_axes(solves: Iterable[tuple[QpStatus, FloatArray | None, int]], kf: int
                ) -> tuple[QpStatus, FloatArray | None, int]:
    """The axes' solves in turn, from a lazy iterable of ``(status, jerk, iterations)``: ``(the first status
    that is not SOLVED, else SOLVED; the jerk (3, kf) or None; the iterations)``, stopping at the first axis
    without a solution (the candidate is lost: the others need not be solved)."""
    status, iters = QpStatus.SOLVED, 0
    jerk = np.empty((3, kf))
    for ax, (st, u, it) in enumerate(solves):
        iters += it
        if st is not QpStatus.SOLVED and status is QpStatus.SOLVED:
            status = st
        if u is None:
            return status, None, iters
        jerk[ax] = u[:kf]
    return status, jerk, iters


QpObserver = Callable[["LandingQp", FloatArray, FloatArray, QpStatus, "FloatArray | None", int, float], None]


class LandingQp:
    """One OSQP instance for ``n_axes`` stacked identical axis blocks, built once.

    ``LandingQp.observers`` (benchmarks only): callables ``(qp, l, u, status, x, iterations, solve_s)`` run
    after every :meth:`solve_lu`, to record the QPs the planner really solves (``qp.p_diag`` and
    ``qp.a_matrix`` are the problem's current ``P`` diagonal and ``A``; ``qp.tag`` says what the instance
    is for and ``qp.last_solve_tight`` whether that solve was the tight retry).

    Parameters
    ----------
    n_knots : int
        Horizon N (intervals), >= 2.
    n_axes : int
        Number of stacked axis blocks (1 or 3 in practice).
    velocity_rows_every_knot : bool
        ``False``: one terminal velocity row (k = N); ``True``: a velocity row at every knot
        k = 1..N (the fixed-step planner moves its terminal knot).
    settings : OsqpSettings
    step : float
        Normalised sampling time of the dynamics rows (``Ad, Bd = discretize(step)``): 1.0 for
        step-normalised units (tau = t/h), ``1/N`` for horizon-normalised units (tau = t/T, used by
        the planner).
    tag : QpTag
        Metadata for observers; no effect on the solve.
    """

    observers: ClassVar[list[QpObserver]] = []

    def __init__(self, n_knots: int, n_axes: int, velocity_rows_every_knot: bool,
                 settings: OsqpSettings, step: float = 1.0, tag: QpTag = QpTag()) -> None:
        if n_knots < 2 or n_axes < 1:
            raise ValueError("n_knots >= 2 and n_axes >= 1 required")
        self.n_knots = n = int(n_knots)
        self.n_axes = int(n_axes)
        self.n_vel = n if velocity_rows_every_knot else 1
        self.n_var = 3 * (n + 1) + n
        self.n_con = 3 + 3 * n + n + self.n_vel + n + n
        self.settings = settings
        self.step = float(step)
        self.tag = tag
        self.last_solve_tight = False
        self._last_px: FloatArray | None = None
        a_mat = self._constraint_matrix(self.step)
        self.a_matrix = a_mat
        self._a_indices = a_mat.indices.copy()
        self._a_indptr = a_mat.indptr.copy()
        self._a_codes: NDArray[np.intp] | None = None      # set_step_and_cost's layout (lazy)
        nv_tot = self.n_var * self.n_axes
        diag = np.ones(nv_tot)
        p_mat = sparse.csc_matrix((diag, np.arange(nv_tot), np.arange(nv_tot + 1)), shape=(nv_tot, nv_tot))
        m_tot = self.n_con * self.n_axes
        self._solver = osqp.OSQP()
        self._solver.setup(P=p_mat, q=np.zeros(nv_tot), A=a_mat, l=np.zeros(m_tot), u=np.zeros(m_tot),
                           verbose=False, eps_abs=settings.eps_abs, eps_rel=settings.eps_rel,
                           max_iter=settings.max_iter, polish=settings.polish, rho=settings.rho,
                           sigma=settings.sigma, alpha=settings.alpha, adaptive_rho=settings.adaptive_rho,
                           adaptive_rho_interval=settings.adaptive_rho_interval,
                           scaling=settings.scaling, check_termination=settings.check_termination,
                           warm_start=settings.warm_start, polish_refine_iter=settings.polish_refine_iter)
        self._last_px = 2.0 * diag
        # the compiled model: update_bounds/solve without the Python wrapper's per-call checks and
        # copies (osqp 0.6.x; the wrapper's own update/solve are used if it ever moves).
        self._model: Any = getattr(self._solver, "_model", None) or _WrapperModel(self._solver)
        # row offsets of the constraint blocks inside one axis block
        self.off_init = 0
        self.off_dyn = 3
        self.off_pos = 3 + 3 * n
        self.off_vel = self.off_pos + n
        self.off_acc = self.off_vel + self.n_vel
        self.off_jerk = self.off_acc + n

    # --- index helpers (per axis block) -------------------------------------------------------
    def state_index(self, k: int, c: int) -> int:
        """Variable index of component ``c`` (0 pos, 1 vel, 2 acc) of knot ``k`` in one block."""
        return 3 * k + c

    def jerk_index(self, k: int) -> int:
        """Variable index of the jerk of interval ``k`` in one block."""
        return 3 * (self.n_knots + 1) + k

    def _constraint_matrix(self, step: float) -> sparse.csc_matrix:
        """The stacked (block-diagonal) constraint matrix for normalised sampling time ``step``."""
        a_mat = sparse.block_diag([self._axis_constraint_matrix(step)] * self.n_axes, format="csc")
        a_mat.sort_indices()        # what OSQP's setup does: ``update(Ax)`` data must follow its order
        return a_mat

    def _axis_constraint_matrix(self, step: float, coded: bool = False) -> sparse.csc_matrix:
        """One axis block of ``A``; ``coded``: every entry holds the index of its value in
        :meth:`_coefficients` instead (the data layout used by :meth:`set_step_and_cost`)."""
        n = self.n_knots
        ad, bd = discretize(step) if step != 1.0 else step_normalised_matrices()
        one, m_ad, m_bd = 1.0, -ad, -bd[:, 0]
        if coded:
            one, m_ad, m_bd = 1.0, 2.0 + np.arange(9.0).reshape(3, 3), 11.0 + np.arange(3.0)
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []

        def put(r: int, c: int, v: float) -> None:
            rows.append(r)
            cols.append(c)
            vals.append(v)

        r = 0
        for c in range(3):
            put(r + c, self.state_index(0, c), one)
        r += 3
        for k in range(n):
            for i in range(3):
                put(r + i, self.state_index(k + 1, i), one)
                for c in range(3):
                    if ad[i, c] != 0.0:
                        put(r + i, self.state_index(k, c), m_ad[i, c])
                put(r + i, self.jerk_index(k), m_bd[i])
            r += 3
        for k in range(1, n + 1):
            put(r, self.state_index(k, 0), one)
            r += 1
        vel_knots = range(1, n + 1) if self.n_vel == n else [n]
        for k in vel_knots:
            put(r, self.state_index(k, 1), one)
            r += 1
        for k in range(1, n + 1):
            put(r, self.state_index(k, 2), one)
            r += 1
        for k in range(n):
            put(r, self.jerk_index(k), one)
            r += 1
        assert r == self.n_con
        return sparse.csc_matrix((vals, (rows, cols)), shape=(self.n_con, self.n_var))

    # --- fast path used by the planner ----------------------------------------------------------
    def set_cost_diag(self, cost_diag: FloatArray) -> None:
        """Set the diagonal weights ``w`` (flat, length ``n_axes * n_var``); ``update(Px)`` only on change.

        The planner keeps ``w`` constant (h-free weights), so this refactorises once per mode/terminal
        knot, never per replan.
        """
        px = 2.0 * np.asarray(cost_diag, dtype=float).ravel()
        if self._last_px is None or not np.array_equal(px, self._last_px):
            self._solver.update(Px=px)
            self._last_px = px.copy()

    def set_step_and_cost(self, step: float, cost_diag: FloatArray) -> None:
        """Set the normalised sampling time of the dynamics rows and the diagonal weights together.

        Used by the fixed-step planner, whose QP time unit is its time-to-go (``step = 1 / k_f``, the
        terminal knot ``k_f`` moves every replan): ``Ad, Bd = discretize(step)`` change the values of
        ``A`` but never its sparsity (every entry of ``Ad``/``Bd`` is non-zero for ``step > 0``), so
        one OSQP ``update(Px, Ax)`` (one refactorisation, OSQP re-equilibrates) replaces the matrices
        in place. Nothing happens when neither changed.
        """
        step = float(step)
        if not (np.isfinite(step) and step > 0.0):
            raise ValueError(f"step must be finite and > 0, got {step!r}")
        kw: dict[str, FloatArray] = {}
        px = 2.0 * np.asarray(cost_diag, dtype=float).ravel()
        if self._last_px is None or not np.array_equal(px, self._last_px):
            kw["Px"] = px
        if step != self.step:
            kw["Ax"] = self._coefficients(step)[self._codes()]
        if not kw:
            return
        if "Ax" in kw:
            self.a_matrix = sparse.csc_matrix((kw["Ax"], self._a_indices, self._a_indptr),
                                              shape=self.a_matrix.shape)
        self._solver.update(**kw)
        self._last_px = px.copy()
        self.step = step

    @staticmethod
    def _coefficients(step: float) -> FloatArray:
        """Values of ``A``'s entries by code (see ``_axis_constraint_matrix(coded=True)``)."""
        ad, bd = discretize(step)
        return np.concatenate(([0.0, 1.0], -ad.ravel(), -bd[:, 0]))

    def _codes(self) -> NDArray[np.intp]:
        """Code of each stored entry of ``A`` in OSQP's (sorted CSC) order, built once."""
        if self._a_codes is None:
            coded = sparse.block_diag([self._axis_constraint_matrix(1.0, coded=True)] * self.n_axes,
                                      format="csc")
            coded.sort_indices()
            if not (np.array_equal(coded.indices, self._a_indices)
                    and np.array_equal(coded.indptr, self._a_indptr)):
                raise RuntimeError("constraint matrix layout mismatch")      # cannot happen
            self._a_codes = np.rint(coded.data).astype(np.intp)
        return self._a_codes

    @property
    def p_diag(self) -> FloatArray:
        """The current diagonal of ``P`` (``2 w``)."""
        assert self._last_px is not None
        return self._last_px

    def solve_lu(self, lo: FloatArray, hi: FloatArray, tight: bool = False
                 ) -> tuple[QpStatus, FloatArray | None, int]:
        """Update ``l``/``u`` in place in the solver and warm-solve (no allocation, no polish unless set).

        Parameters
        ----------
        lo, hi : ndarray, shape (n_axes * n_con,)
            Bounds, float64, C-contiguous; infinities must already be clipped to +-1e30.
        tight : bool
            Solve with ``eps_abs = eps_rel = settings.eps_retry`` and polish (then restore).

        Returns
        -------
        (status, x, iterations)
            ``x`` is OSQP's primal solution (a view, valid until the next solve), None without one.
        """
        t0 = time.perf_counter() if self.observers else 0.0
        self._model.update_bounds(lo, hi)
        if tight:
            self._solver.update_settings(eps_abs=self.settings.eps_retry, eps_rel=self.settings.eps_retry,
                                         polish=True)
            res = self._model.solve()
            self._solver.update_settings(eps_abs=self.settings.eps_abs, eps_rel=self.settings.eps_rel,
                                         polish=self.settings.polish)
        else:
            res = self._model.solve()
        status = _OSQP_STATUS.get(int(res.info.status_val), QpStatus.ERROR)
        x = res.x
        if status not in (QpStatus.SOLVED, QpStatus.SOLVED_INACCURATE, QpStatus.MAX_ITER) or x is None:
            x = None
        if self.observers:
            self.last_solve_tight = tight
        for obs in self.observers:
            obs(self, lo, hi, status, x, int(res.info.iter), time.perf_counter() - t0)
        return status, x, int(res.info.iter)

    def solve_jerk(self, lo: FloatArray, hi: FloatArray, tight: bool = False
                   ) -> tuple[QpStatus, FloatArray | None, int]:
        """:meth:`solve_lu` returning only the jerk part of ``x`` (one axis: shape (n_knots,), a view)."""
        status, x, iters = self.solve_lu(lo, hi, tight)
        j0 = 3 * (self.n_knots + 1)
        return status, None if x is None else x[j0:j0 + self.n_knots], iters

    def solve(self, b: QpBounds, tight: bool = False) -> QpSolution:
        """Update ``l``/``u`` (and ``Px`` if the weights changed), warm-solve, unpack.

        Parameters
        ----------
        b : QpBounds
            Per-solve data; shapes as documented there.
        tight : bool
            Solve with ``eps_abs = eps_rel = settings.eps_retry`` (then restore).

        Returns
        -------
        QpSolution
        """
        t_start = time.perf_counter()
        na, n = self.n_axes, self.n_knots
        eq = np.concatenate([b.x0.reshape(na, 3), b.defects.reshape(na, 3 * n)], axis=1)
        lo = np.concatenate([eq, b.pos_lo, b.vel_lo, b.acc_lo, b.jerk_lo], axis=1).ravel()
        hi = np.concatenate([eq, b.pos_hi, b.vel_hi, b.acc_hi, b.jerk_hi], axis=1).ravel()
        self.set_cost_diag(b.cost_diag)
        status, x, iters = self.solve_lu(np.maximum(lo, -OSQP_INFTY), np.minimum(hi, OSQP_INFTY), tight)
        elapsed = time.perf_counter() - t_start
        if x is None or not np.all(np.isfinite(x)):
            return QpSolution(status, None, None, float("inf"), iters, elapsed)
        z = np.asarray(x, dtype=float).reshape(na, self.n_var)
        states = z[:, : 3 * (n + 1)].reshape(na, n + 1, 3).copy()
        jerk = z[:, 3 * (n + 1):].copy()
        cost = float(np.sum(b.cost_diag * z * z))
        return QpSolution(status, states, jerk, cost, iters, elapsed)
