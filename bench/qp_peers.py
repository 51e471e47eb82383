"""The landing QP as each peer solver wants it, and one adapter per solver (``bench.qp_solvers``).

A recorded QP (:class:`Qp`) is the planner's own: ``min 1/2 z' diag(p) z  s.t.  lo <= A z <= hi`` in the
planner's scaled units, infinities as OSQP's +-1e30, the leading ``n_state`` rows the init + dynamics
equalities that fix the leading ``n_state`` variables (the states) from the jerk (``LandingQp``'s layout).

Every adapter has the same three calls: ``setup(qp)`` builds an instance for a QP (what a cold solve
pays), ``update(qp)`` moves an instance built for a QP of the same structure to this one's data (bounds,
and ``P`` when it changed: what a warm replan pays), returning False if the structure differs (then the
caller sets up anew), and ``solve()``. Each adapter uses the solver's native Python API the way a
planner would: a persistent instance, bounds-only updates, its own warm start where it has one.

- OSQP: the sparse QP as the planner sets it up (same settings, compiled-model bound updates, the
  tight retry's settings switch).
- DAQP (dense dual active set): the QP *condensed* onto the jerk (the states eliminated through the
  dynamics, ``z = M u + c(b)``; ``H = M' P M`` and the constraint rows ``A_in M`` built once per
  ``(A, P)``, only ``f`` and the bounds per solve, the jerk rows as DAQP's simple bounds); the
  previous active set is the warm start.
- ProxSuite (proximal augmented Lagrangian, sparse backend): equalities and two-sided inequality rows;
  warm start from the previous result.
- PIQP (proximal interior point, sparse): equalities, single-variable rows as variable bounds; an
  update reuses the symbolic factorisation (interior point: no warm start).
- Clarabel (interior point): equalities as a zero cone, each finite side of an inequality row in the
  non-negative cone; an update reuses the factorisation structure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

FloatArray = NDArray[np.float64]
INF = 1e29          # a bound at or beyond this (OSQP's 1e30 infinity) is no bound
PEER_TOL = 1e-6     # the accuracy every peer is asked for (scaled units): the solved criterion's


@dataclass(frozen=True)
class OsqpRecipe:
    """The planner's OSQP settings for one instance (``OsqpSettings`` fields, the search instances'
    ``eps_search`` already folded into ``eps_abs``/``eps_rel``) and whether the solve was the tight retry."""

    settings: dict[str, Any]
    tight: bool


@dataclass(frozen=True)
class Qp:
    """One recorded landing QP (scaled units)."""

    p_diag: FloatArray
    a: sparse.csc_matrix
    lo: FloatArray
    hi: FloatArray
    n_state: int
    osqp: OsqpRecipe
    key: tuple[int, int] = (0, 0)       # (A id, P id) of the recording: equal keys, equal matrices

    def objective(self, z: FloatArray) -> float:
        """``1/2 z' P z``."""
        return 0.5 * float(np.dot(self.p_diag * z, z))

    def violation(self, z: FloatArray) -> float:
        """Largest bound violation of ``A z`` (0 if feasible), scaled units."""
        az = self.a @ z
        lo_v = np.where(self.lo > -INF, self.lo - az, 0.0)
        hi_v = np.where(self.hi < INF, az - self.hi, 0.0)
        return float(max(0.0, np.max(lo_v), np.max(hi_v)))


@dataclass(frozen=True)
class Outcome:
    """One solve: the solver's verdict, the primal solution (None without one), iterations, and whether
    the solver declared the QP primal infeasible."""

    solved: bool
    status: str
    z: FloatArray | None
    iterations: int
    infeasible: bool = False


def _vector(x: Any) -> FloatArray | None:
    """A solver's primal vector as floats, None if it has none or it is not finite (OSQP returns an
    array of None when it has no solution)."""
    if x is None:
        return None
    try:
        v = np.array(x, dtype=float)
    except (TypeError, ValueError):
        return None
    return v if v.size and bool(np.all(np.isfinite(v))) else None


@dataclass
class _Rows:
    """Row classes of a QP's bounds: equalities, inequalities with at least one finite side."""

    eq: NDArray[np.bool_]
    ineq: NDArray[np.bool_]
    pattern: bytes = field(default=b"")

    @classmethod
    def of(cls, qp: Qp) -> _Rows:
        eq = qp.lo == qp.hi
        ineq = ~eq & ((qp.lo > -INF) | (qp.hi < INF))
        lo_fin, hi_fin = qp.lo > -INF, qp.hi < INF
        return cls(eq, ineq, eq.tobytes() + ineq.tobytes() + lo_fin.tobytes() + hi_fin.tobytes())


def _same_structure(prev: Qp | None, prev_rows: _Rows | None, qp: Qp, rows: _Rows) -> bool:
    """Whether an instance built for ``prev`` can be updated to ``qp`` (same A, same row classes)."""
    return (prev is not None and prev_rows is not None and rows.pattern == prev_rows.pattern
            and prev.key[0] == qp.key[0])


def _finite(v: FloatArray) -> FloatArray:
    """OSQP's +-1e30 as the +-inf the other solvers take."""
    return np.where(v >= INF, np.inf, np.where(v <= -INF, -np.inf, v))


# ------------------------------------------------------------------------------------------------ OSQP
class OsqpPeer:
    """OSQP as the planner runs it (``companion.mpc.qp.LandingQp``)."""

    name = "osqp"

    def __init__(self, tol: float | None = None) -> None:
        self._tol = tol         # None: the planner's settings; else eps_abs = eps_rel = tol and polish
        self._s: Any = None
        self._model: Any = None
        self._qp: Qp | None = None

    def setup(self, qp: Qp) -> None:
        import osqp
        st = dict(qp.osqp.settings)
        eps_retry = st.pop("eps_retry")
        st.pop("eps_search", None)
        st.pop("max_iter_search", None)     # the planner's: a search instance's max_iter already holds it
        if self._tol is not None:
            st.update(eps_abs=self._tol, eps_rel=self._tol, polish=True)
        elif qp.osqp.tight:
            st.update(eps_abs=eps_retry, eps_rel=eps_retry, polish=True)
        n = qp.p_diag.size
        p = sparse.csc_matrix((qp.p_diag, np.arange(n), np.arange(n + 1)), shape=(n, n))
        self._s = osqp.OSQP()
        self._s.setup(P=p, q=np.zeros(n), A=qp.a, l=qp.lo, u=qp.hi, verbose=False, **st)
        self._model = getattr(self._s, "_model", None)
        self._qp = qp

    def update(self, qp: Qp) -> bool:
        prev = self._qp
        if prev is None or prev.key[0] != qp.key[0] or prev.osqp.settings != qp.osqp.settings:
            return False
        if prev.key[1] != qp.key[1]:
            self._s.update(Px=qp.p_diag)
        if self._model is not None:
            self._model.update_bounds(qp.lo, qp.hi)
        else:
            self._s.update(l=qp.lo, u=qp.hi)
        if qp.osqp.tight != prev.osqp.tight and self._tol is None:
            st = qp.osqp.settings
            eps = st["eps_retry"] if qp.osqp.tight else st["eps_abs"]
            self._s.update_settings(eps_abs=eps, eps_rel=eps if qp.osqp.tight else st["eps_rel"],
                                    polish=qp.osqp.tight or st["polish"])
        self._qp = qp
        return True

    def solve(self) -> Outcome:
        res = self._model.solve() if self._model is not None else self._s.solve()
        code = int(res.info.status_val)
        return Outcome(code == 1, str(res.info.status), _vector(res.x), int(res.info.iter), code in (-3, 3))


# ------------------------------------------------------------------------------------------------ DAQP
@dataclass
class Condensed:
    """The QP on the jerk alone: ``z = M u + c``, ``c = [S b; 0]`` with ``b`` the dynamics rows' values."""

    s_mat: FloatArray       # inverse of the state block of the dynamics rows (ns, ns)
    mx: FloatArray          # state part of M (ns, nu)
    h: FloatArray           # M' P M (nu, nu)
    g_rows: FloatArray      # the kept non-simple rows A_in M (k, nu)
    a_in_x: sparse.csr_matrix   # the kept non-simple rows' state columns (k, ns)
    keep: NDArray[np.intp]  # indices (into the rows after the dynamics) of the kept non-simple rows
    simple: NDArray[np.intp]    # per jerk variable the row index (after the dynamics) of its box
    sense: NDArray[np.int32]
    setup_s: float = 0.0

    @classmethod
    def build(cls, qp: Qp) -> Condensed:
        import time
        t0 = time.perf_counter()
        ns, n = qp.n_state, qp.p_diag.size
        if not 0 < ns < n:
            raise ValueError("condensing needs the state count of a single-axis QP")
        a = qp.a.tocsr()
        ax = a[:ns, :ns].toarray()
        au = a[:ns, ns:].toarray()
        if a[:ns].nnz != np.count_nonzero(ax) + np.count_nonzero(au) or not np.all(qp.lo[:ns] == qp.hi[:ns]):
            raise ValueError("the leading n_state rows must be the dynamics equalities")
        s_mat = np.linalg.inv(ax)
        mx = -s_mat @ au
        nu = n - ns
        px, pu = qp.p_diag[:ns], qp.p_diag[ns:]
        h = mx.T @ (px[:, None] * mx) + np.diag(pu)
        a_in = a[ns:]
        rows = _Rows.of(qp)
        eq_in, ineq_in = rows.eq[ns:], rows.ineq[ns:]
        # a row with a single +1 on a jerk variable and no state entry: that variable's box
        simple = np.full(nu, -1, dtype=np.intp)
        for r in range(a_in.shape[0]):
            lo_, hi_ = a_in.indptr[r], a_in.indptr[r + 1]
            if hi_ - lo_ == 1 and a_in.indices[lo_] >= ns and a_in.data[lo_] == 1.0 and ineq_in[r]:
                j = a_in.indices[lo_] - ns
                if simple[j] < 0:
                    simple[j] = r
        if np.any(simple < 0):
            simple = np.zeros(0, dtype=np.intp)
        keep_mask = eq_in | ineq_in
        keep_mask[simple] = False
        keep = np.flatnonzero(keep_mask)
        a_keep = a_in[keep]
        a_in_x = a_keep[:, :ns].tocsr()
        g_rows = a_in_x @ mx + a_keep[:, ns:].toarray()
        sense = np.concatenate([np.zeros(simple.size, dtype=np.int32),
                                np.where(eq_in[keep], 5, 0).astype(np.int32)])
        return cls(s_mat, mx, h, np.ascontiguousarray(g_rows), a_in_x, keep, simple, sense,
                   time.perf_counter() - t0)

    def vectors(self, qp: Qp) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Per solve: the state offset ``c_x``, the linear cost ``f`` and the bounds (upper, lower)."""
        ns = qp.n_state
        cx = self.s_mat @ qp.lo[:ns]
        f = self.mx.T @ (qp.p_diag[:ns] * cx)
        off = self.a_in_x @ cx
        lo_in, hi_in = qp.lo[ns:], qp.hi[ns:]
        bu = np.concatenate([hi_in[self.simple], hi_in[self.keep] - off])
        bl = np.concatenate([lo_in[self.simple], lo_in[self.keep] - off])
        return cx, f, bu, bl

    def expand(self, cx: FloatArray, u: FloatArray) -> FloatArray:
        return np.concatenate([cx + self.mx @ u, u])


class DaqpPeer:
    """DAQP on the condensed QP, one ``daqp.Model`` kept across solves."""

    name = "daqp"

    def __init__(self) -> None:
        self._cache: dict[Any, Condensed] = {}
        self._model: Any = None
        self._cond: Condensed | None = None
        self._cx: FloatArray | None = None
        self._qp: Qp | None = None

    def condensed(self, qp: Qp) -> Condensed:
        """The condensed matrices of this ``(A, P)`` and row pattern, built once per instance (a planner
        would build them when it sets ``P``: once per mode and terminal knot)."""
        key = (qp.key[0], qp.key[1], _Rows.of(qp).pattern)
        c = self._cache.get(key)
        if c is None:
            c = self._cache[key] = Condensed.build(qp)
        return c

    def setup(self, qp: Qp) -> None:
        import daqp
        cond = self.condensed(qp)
        cx, f, bu, bl = cond.vectors(qp)
        self._model = daqp.Model()
        self._model.settings = {"primal_tol": PEER_TOL * 1e-2, "iter_limit": 2000}
        self._model.setup(cond.h, f, cond.g_rows, bu, bl, cond.sense)
        self._cond, self._cx, self._qp = cond, cx, qp

    def update(self, qp: Qp) -> bool:
        cond = self.condensed(qp)
        if self._model is None or cond is not self._cond:
            return False
        cx, f, bu, bl = cond.vectors(qp)
        self._model.update(f=f, bupper=bu, blower=bl)
        self._cx, self._qp = cx, qp
        return True

    def solve(self) -> Outcome:
        assert self._cond is not None and self._cx is not None
        u, _, flag, info = self._model.solve()
        uv = _vector(u)
        z = self._cond.expand(self._cx, uv) if uv is not None else None
        # exitflags (daqp/include/constants.h): >= 1 optimal, -1 infeasible
        return Outcome(int(flag) >= 1, f"exitflag {int(flag)}", z, int(info.get("iterations", 0)),
                       int(flag) == -1)


# ------------------------------------------------------------------------------------------- ProxSuite
class ProxsuitePeer:
    """ProxSuite's ProxQP, sparse backend; warm start from the previous result."""

    name = "proxsuite"

    def __init__(self) -> None:
        self._qp_obj: Any = None
        self._rows: _Rows | None = None
        self._qp: Qp | None = None

    def _parts(self, qp: Qp, rows: _Rows) -> tuple[FloatArray, FloatArray, FloatArray]:
        return qp.lo[rows.eq], _finite(qp.lo[rows.ineq]), _finite(qp.hi[rows.ineq])

    def setup(self, qp: Qp) -> None:
        import proxsuite
        rows = _Rows.of(qp)
        n = qp.p_diag.size
        a_eq, a_in = qp.a[rows.eq], qp.a[rows.ineq]
        b, lo, hi = self._parts(qp, rows)
        obj = proxsuite.proxqp.sparse.QP(n, a_eq.shape[0], a_in.shape[0])
        obj.settings.eps_abs = PEER_TOL
        obj.settings.eps_rel = 0.0
        obj.settings.verbose = False
        obj.settings.max_iter = 10000
        obj.init(sparse.diags(qp.p_diag, format="csc"), np.zeros(n), a_eq.tocsc(), b, a_in.tocsc(), lo, hi)
        obj.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._qp_obj, self._rows, self._qp = obj, rows, qp

    def update(self, qp: Qp) -> bool:
        prev = self._qp
        rows = _Rows.of(qp)
        if not _same_structure(prev, self._rows, qp, rows):
            return False
        b, lo, hi = self._parts(qp, rows)
        if prev.key[1] != qp.key[1]:
            self._qp_obj.update(H=sparse.diags(qp.p_diag, format="csc"), b=b, l=lo, u=hi)
        else:
            self._qp_obj.update(b=b, l=lo, u=hi)
        self._qp = qp
        return True

    def solve(self) -> Outcome:
        import proxsuite
        self._qp_obj.solve()
        r = self._qp_obj.results
        st = r.info.status
        out = proxsuite.proxqp.QPSolverOutput
        return Outcome(st == out.PROXQP_SOLVED, str(st).split(".")[-1], _vector(r.x), int(r.info.iter),
                       st == out.PROXQP_PRIMAL_INFEASIBLE)


# ------------------------------------------------------------------------------------------------ PIQP
class PiqpPeer:
    """PIQP's sparse solver: equalities, single-variable rows as variable bounds."""

    name = "piqp"

    def __init__(self, tol: float = PEER_TOL) -> None:
        self._tol = tol
        self._s: Any = None
        self._rows: _Rows | None = None
        self._var_of: NDArray[np.intp] | None = None
        self._qp: Qp | None = None

    @staticmethod
    def _single(qp: Qp, rows: _Rows) -> NDArray[np.intp]:
        """Variable index of each inequality row if it is ``1 * z_j``, else -1."""
        a = qp.a.tocsr()
        out = np.full(a.shape[0], -1, dtype=np.intp)
        nnz = np.diff(a.indptr)
        one = (nnz == 1) & rows.ineq
        idx = np.flatnonzero(one)
        data = a.data[a.indptr[idx]]
        ok = data == 1.0
        out[idx[ok]] = a.indices[a.indptr[idx[ok]]]
        return out

    def _parts(self, qp: Qp, rows: _Rows, var_of: NDArray[np.intp]) -> dict[str, Any]:
        n = qp.p_diag.size
        xl, xu = np.full(n, -np.inf), np.full(n, np.inf)
        single = var_of >= 0
        np.maximum.at(xl, var_of[single], _finite(qp.lo[single]))
        np.minimum.at(xu, var_of[single], _finite(qp.hi[single]))
        gen = rows.ineq & ~single
        out: dict[str, Any] = {"b": qp.lo[rows.eq].copy(), "x_l": xl, "x_u": xu}
        if np.any(gen):
            out["h_l"], out["h_u"] = _finite(qp.lo[gen]), _finite(qp.hi[gen])
        return out

    def setup(self, qp: Qp) -> None:
        import piqp
        rows = _Rows.of(qp)
        var_of = self._single(qp, rows)
        parts = self._parts(qp, rows, var_of)
        gen = rows.ineq & (var_of < 0)
        s = piqp.SparseSolver()
        s.settings.eps_abs = self._tol
        s.settings.eps_rel = 0.0 if self._tol < 1e-8 else self._tol * 1e-2
        s.settings.verbose = False
        s.settings.num_threads = 1
        n = qp.p_diag.size
        g = qp.a[gen].tocsc() if np.any(gen) else None
        s.setup(sparse.diags(qp.p_diag, format="csc"), np.zeros(n), qp.a[rows.eq].tocsc(), parts["b"],
                g, parts.get("h_l"), parts.get("h_u"), parts["x_l"], parts["x_u"])
        self._s, self._rows, self._var_of, self._qp = s, rows, var_of, qp

    def update(self, qp: Qp) -> bool:
        prev = self._qp
        rows = _Rows.of(qp)
        if self._var_of is None or not _same_structure(prev, self._rows, qp, rows):
            return False
        parts = self._parts(qp, rows, self._var_of)
        if prev.key[1] != qp.key[1]:
            parts["P"] = sparse.diags(qp.p_diag, format="csc")
        self._s.update(**parts)
        self._qp = qp
        return True

    def solve(self) -> Outcome:
        import piqp
        st = self._s.solve()
        r = self._s.result
        return Outcome(st == piqp.PIQP_SOLVED, str(st).split(".")[-1], _vector(r.x), int(r.info.iter),
                       st == piqp.PIQP_PRIMAL_INFEASIBLE)


# -------------------------------------------------------------------------------------------- Clarabel
class ClarabelPeer:
    """Clarabel: zero cone (equalities) and non-negative cone (each finite side of an inequality)."""

    name = "clarabel"

    def __init__(self, tol: float = PEER_TOL) -> None:
        self._tol = tol
        self._s: Any = None
        self._rows: _Rows | None = None
        self._qp: Qp | None = None

    @staticmethod
    def _sides(qp: Qp, rows: _Rows) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        return rows.ineq & (qp.hi < INF), rows.ineq & (qp.lo > -INF)

    def _b(self, qp: Qp, rows: _Rows) -> FloatArray:
        up, dn = self._sides(qp, rows)
        return np.concatenate([qp.lo[rows.eq], qp.hi[up], -qp.lo[dn]])

    def settings(self) -> Any:
        import clarabel
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.presolve_enable = False
        st.max_threads = 1
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = self._tol
        if self._tol < 1e-8:
            st.tol_ktratio = 1e-10
            st.max_iter = 400
        return st

    def setup(self, qp: Qp) -> None:
        import clarabel
        rows = _Rows.of(qp)
        up, dn = self._sides(qp, rows)
        a = sparse.vstack([qp.a[rows.eq], qp.a[up], -qp.a[dn]], format="csc")
        cones = [clarabel.ZeroConeT(int(rows.eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + dn.sum()))]
        n = qp.p_diag.size
        self._s = clarabel.DefaultSolver(sparse.diags(qp.p_diag, format="csc"), np.zeros(n), a,
                                         self._b(qp, rows), cones, self.settings())
        self._rows, self._qp = rows, qp

    def update(self, qp: Qp) -> bool:
        prev = self._qp
        rows = _Rows.of(qp)
        if not _same_structure(prev, self._rows, qp, rows):
            return False
        if prev.key[1] != qp.key[1]:
            self._s.update(P=sparse.diags(qp.p_diag, format="csc"), b=self._b(qp, rows))
        else:
            self._s.update(b=self._b(qp, rows))
        self._qp = qp
        return True

    def solve(self) -> Outcome:
        r = self._s.solve()
        st = str(r.status)
        return Outcome(st == "Solved", st, _vector(r.x), int(r.iterations),
                       st in ("PrimalInfeasible", "AlmostPrimalInfeasible"))


PEERS: dict[str, type] = {"osqp": OsqpPeer, "daqp": DaqpPeer, "proxsuite": ProxsuitePeer, "piqp": PiqpPeer,
                          "clarabel": ClarabelPeer}


def reference(qp: Qp) -> Outcome:
    """A tight reference: Clarabel at 1e-10, PIQP at 1e-10 if Clarabel does not converge. A QP both
    declare primal infeasible is infeasible (``infeasible``; no ``z``)."""
    verdicts = []
    for peer in (ClarabelPeer(1e-10), PiqpPeer(1e-10)):
        peer.setup(qp)
        out = peer.solve()
        if out.solved and out.z is not None:
            return out
        verdicts.append(out)
    both = all(v.infeasible for v in verdicts)
    return Outcome(False, "infeasible" if both else "no reference", None, 0, both)


def relative_gap(f: float, f_ref: float) -> float:
    """``|f - f_ref| / max(|f_ref|, 1e-9)``; inf without a value."""
    if not (math.isfinite(f) and math.isfinite(f_ref)):
        return math.inf
    return abs(f - f_ref) / max(abs(f_ref), 1e-9)
