"""Paper-style figures of one landing run (paper §5.1, Figs. 5-11), scenario frame (x east, y north, z up).

``write_plots(run, out_dir)`` writes one PNG per figure and returns their paths (``draw_figures(run)``
returns the matplotlib figures themselves, by file name):

* ``fig05_trajectory_3d.png``  vehicle and platform paths with the cluster of planned trajectories
* ``fig06_positions.png``      x, y, z of vehicle, platform and the streamed setpoint
* ``fig07_velocities.png``     the same for the velocities
* ``fig08_attitude.png``       roll and pitch with the touchdown attitude band, and yaw
* ``fig09_acceleration.png``   vehicle acceleration (differentiated truth velocity) and setpoint acceleration
* ``fig10_sampling_time.png``  MPC sampling time h of each replan, and the solve time
* ``fig11_plan_updates.png``   platform-update and replan instants (paper Fig. 11), and their intervals

``run`` is a ``sitl.harness.lockstep.LandingRun`` (SITL truth: ``sitl fly --plots``) or anything shaped
like it (``trace``, ``guidance.log``, ``guidance.history``, ``scenario.name``): ``companion report
--plots`` passes one rebuilt from a flight's own logs (``companion.reporting.logs``).
The figures are drawn with matplotlib's
Agg backend, never a GUI. Empty or short runs (no plans, a crash after one second) still give every
file: what cannot be drawn is replaced by a "no data" note, and a figure that fails to draw is
logged and skipped rather than raised.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

DPI = 110
MAX_CLUSTER_PLANS = 40          # Fig. 5: at most this many planned trajectories are drawn
SMOOTH_WINDOW_S = 0.1           # Fig. 9: moving-average window on the differentiated velocity
DEFAULT_A_MAX_M_S2 = 5.0        # paper: 5 m/s^2
DEFAULT_ATTITUDE_DEG = 6.0      # paper: 6 degrees at touchdown

VEHICLE = "tab:blue"
PLATFORM = "tab:red"
SETPOINT = "tab:green"
AXES = ("x (east)", "y (north)", "z (up)")

FIGURES = (
    "fig05_trajectory_3d.png",
    "fig06_positions.png",
    "fig07_velocities.png",
    "fig08_attitude.png",
    "fig09_acceleration.png",
    "fig10_sampling_time.png",
    "fig11_plan_updates.png",
)


# ---------------------------------------------------------------------------------------- data
@dataclass
class _Mark:
    t_s: float
    label: str


@dataclass
class _Data:
    """Everything the figures need, as numpy arrays (empty arrays when absent)."""

    name: str
    subtitle: str
    t: np.ndarray
    vp: np.ndarray              # (n, 3) vehicle position
    vv: np.ndarray              # (n, 3) vehicle velocity
    att: np.ndarray             # (n, 3) roll, pitch, yaw, deg
    pp: np.ndarray              # (n, 3) platform position
    pv: np.ndarray              # (n, 3) platform velocity
    sp_t: np.ndarray
    sp_p: np.ndarray
    sp_v: np.ndarray
    sp_a: np.ndarray
    plan_t: np.ndarray          # every replan attempt
    plan_h: np.ndarray
    plan_solve: np.ndarray
    plan_solved: np.ndarray     # bool
    plan_landing: np.ndarray    # bool: planner in LANDING (eq. 13) mode
    plans: list[Any]            # solved Plan objects, in order
    updates_t: np.ndarray
    marks: list[_Mark] = field(default_factory=list)
    a_max: float = DEFAULT_A_MAX_M_S2
    attitude_limit_deg: float = DEFAULT_ATTITUDE_DEG
    h_bounds: tuple[float, float] | None = None


def _f(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def _vec3_rows(rows: Sequence[Any]) -> np.ndarray:
    out = np.full((len(rows), 3), np.nan)
    for i, r in enumerate(rows):
        try:
            a = np.asarray(r, dtype=float).reshape(-1)
            if a.size >= 3:
                out[i] = a[:3]
        except (TypeError, ValueError):
            pass
    return out


def _mode_marks(run: Any, trace: Sequence[Any]) -> list[_Mark]:
    marks: list[_Mark] = []
    history = getattr(getattr(run, "guidance", None), "history", None)
    try:
        for tr in history or ():
            mode = getattr(getattr(tr, "mode", None), "name", str(getattr(tr, "mode", "?")))
            if mode == "BEGINNING":
                continue
            reason = getattr(getattr(tr, "reason", None), "name", "")
            label = mode if not reason or reason in ("MODULES_READY",) else f"{mode} ({reason.lower()})"
            marks.append(_Mark(_f(getattr(tr, "t_s", math.nan)), label))
    except Exception:       # a history that is not iterable as expected: fall back to the trace
        marks = []
    if not marks and trace:
        prev = None
        for row in trace:
            mode = getattr(row, "mode", None)
            if prev is not None and mode != prev and mode != "BEGINNING":
                marks.append(_Mark(_f(row.t_s), str(mode)))
            prev = mode
    return [m for m in marks if math.isfinite(m.t_s)]


def _extract(run: Any) -> _Data:
    sc = getattr(run, "scenario", None)
    name = str(getattr(sc, "name", None) or "landing run")
    bits = []
    seed = getattr(run, "seed", None)
    if seed is not None:
        bits.append(f"seed {seed}")
    end_ = getattr(run, "end", None)         # a FlightEnd (SITL run), or a flight log's end_reason string
    end = getattr(end_, "value", None) or getattr(run, "end_reason", "")
    end_t = _f(getattr(run, "end_t_s", math.nan))
    if end:
        bits.append(f"{end} at {end_t:.1f} s" if math.isfinite(end_t) else str(end))
    subtitle = ", ".join(bits)

    trace = list(getattr(run, "trace", None) or [])
    t = np.array([_f(r.t_s) for r in trace], dtype=float)
    vp = _vec3_rows([r.vehicle_position_m for r in trace])
    vv = _vec3_rows([r.vehicle_velocity_m_s for r in trace])
    att = np.array([[_f(r.roll_deg), _f(r.pitch_deg), _f(r.yaw_deg)] for r in trace],
                   dtype=float).reshape(-1, 3)
    pp = _vec3_rows([r.platform_position_m for r in trace])
    pv = _vec3_rows([r.platform_velocity_m_s for r in trace])

    guidance = getattr(run, "guidance", None)
    glog = getattr(guidance, "log", None)
    sps = list(getattr(glog, "setpoints", None) or [])
    recs = list(getattr(glog, "plans", None) or [])
    updates = np.array([_f(u) for u in (getattr(glog, "platform_updates_s", None) or [])], dtype=float)

    plans = []
    for r in recs:
        p = getattr(r, "plan", None)
        if p is not None and getattr(r, "status", "") == "solved":
            plans.append(p)

    d = _Data(
        name=name, subtitle=subtitle, t=t, vp=vp, vv=vv, att=att, pp=pp, pv=pv,
        sp_t=np.array([_f(s.t_s) for s in sps], dtype=float),
        sp_p=_vec3_rows([s.position_m for s in sps]),
        sp_v=_vec3_rows([s.velocity_m_s for s in sps]),
        sp_a=_vec3_rows([s.acceleration_m_s2 for s in sps]),
        plan_t=np.array([_f(r.t_s) for r in recs], dtype=float),
        plan_h=np.array([_f(r.h_s) for r in recs], dtype=float),
        plan_solve=np.array([_f(r.solve_time_s) for r in recs], dtype=float),
        plan_solved=np.array([getattr(r, "status", "") == "solved" and getattr(r, "plan", None) is not None
                              for r in recs], dtype=bool),
        plan_landing=np.array([str(getattr(r, "mode", "")).lower() == "landing" for r in recs], dtype=bool),
        plans=plans, updates_t=updates[np.isfinite(updates)], marks=_mode_marks(run, trace))

    cfg = getattr(guidance, "config", None)
    mpc = getattr(cfg, "mpc", None)
    a_max = _f(getattr(mpc, "a_max_m_s2", math.nan))
    if math.isfinite(a_max) and a_max > 0:
        d.a_max = a_max
    h_lo, h_hi = _f(getattr(mpc, "h_min_s", math.nan)), _f(getattr(mpc, "h_max_s", math.nan))
    if math.isfinite(h_lo) and math.isfinite(h_hi):
        d.h_bounds = (h_lo, h_hi)
    att_lim = _f(getattr(getattr(sc, "limits", None), "attitude_deg", math.nan))
    if math.isfinite(att_lim) and att_lim > 0:
        d.attitude_limit_deg = att_lim
    return d


# ---------------------------------------------------------------------------------------- helpers
def _title(fig: Any, what: str, d: _Data) -> None:
    head = f"{what} — {d.name}"
    fig.suptitle(f"{head}\n{d.subtitle}" if d.subtitle else head, fontsize=11)


def _no_data(ax: Any, text: str = "no data") -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.5", fontsize=11)


def _time_limits(d: _Data) -> tuple[float, float] | None:
    ts = [a[np.isfinite(a)] for a in (d.t, d.sp_t, d.plan_t, d.updates_t) if a.size]
    ts = [a for a in ts if a.size]
    if not ts:
        return None
    lo = min(float(a.min()) for a in ts)
    hi = max(float(a.max()) for a in ts)
    if hi - lo < 1e-6:
        lo, hi = lo - 0.5, hi + 0.5
    return lo, hi


def _mark_modes(axes: Sequence[Any], d: _Data, label_axis: int = 0) -> None:
    for i, ax in enumerate(axes):
        for m in d.marks:
            ax.axvline(m.t_s, color="0.35", lw=0.8, ls=(0, (4, 3)), alpha=0.8, zorder=0.5)
            if i == label_axis:
                ax.text(m.t_s, 0.98, f" {m.label}", transform=ax.get_xaxis_transform(), rotation=90,
                        ha="left", va="top", fontsize=7, color="0.25", clip_on=True, zorder=5,
                        bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7})


def _finish_time_axes(axes: Sequence[Any], d: _Data) -> None:
    lim = _time_limits(d)
    for ax in axes:
        if lim is not None:
            ax.set_xlim(*lim)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")


def _smooth(y: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average along axis 0 (edge-padded), NaN-tolerant enough for plotting."""
    if n <= 1 or y.shape[0] < n:
        return y
    k = np.ones(n) / n
    pad = n // 2
    out = np.empty_like(y)
    for j in range(y.shape[1]):
        col = np.pad(y[:, j], (pad, n - 1 - pad), mode="edge")
        out[:, j] = np.convolve(col, k, mode="valid")
    return out


def _differentiate(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration from the velocity trace, lightly smoothed. Drops repeated/non-increasing stamps."""
    ok = np.isfinite(t)
    t, v = t[ok], v[ok]
    if t.size < 3:
        return np.empty(0), np.empty((0, 3))
    keep = np.concatenate([[True], np.diff(t) > 1e-9])
    t, v = t[keep], v[keep]
    if t.size < 3:
        return np.empty(0), np.empty((0, 3))
    a = np.gradient(v, t, axis=0)
    dt = float(np.median(np.diff(t)))
    n = max(1, int(round(SMOOTH_WINDOW_S / dt))) if dt > 0 else 1
    return t, _smooth(a, n | 1)


def _cluster(plans: list[Any]) -> tuple[list[Any], int]:
    """Every k-th solved plan (and always the last one), at most ``MAX_CLUSTER_PLANS``."""
    if not plans:
        return [], 1
    k = max(1, math.ceil(len(plans) / MAX_CLUSTER_PLANS))
    chosen = plans[::k]
    if chosen[-1] is not plans[-1]:
        chosen.append(plans[-1])
    return chosen, k


def _finite_rows(a: np.ndarray) -> np.ndarray:
    return a[np.all(np.isfinite(a), axis=1)] if a.size else a.reshape(0, 3)


# ---------------------------------------------------------------------------------------- figures
def _fig05(fig: Any, d: _Data) -> None:
    from matplotlib.lines import Line2D

    ax = fig.add_subplot(projection="3d")
    chosen, k = _cluster(d.plans)
    pts = []
    for i, p in enumerate(chosen):
        kn = np.asarray(p.position_m, dtype=float)
        ax.plot(kn[:, 0], kn[:, 1], kn[:, 2], color="0.25", lw=0.6, alpha=0.55,
                label=(f"planned trajectories (every {k}th of {len(d.plans)})" if k > 1
                       else f"planned trajectories ({len(d.plans)})") if i == 0 else None)
        pts.append(kn)
    vp, pp = _finite_rows(d.vp), _finite_rows(d.pp)
    for arr, col, lab in ((vp, VEHICLE, "quadrotor"), (pp, PLATFORM, "platform")):
        if arr.size:
            ax.plot(arr[:, 0], arr[:, 1], arr[:, 2], color=col, lw=1.8, label=lab)
            ax.scatter(*arr[0], color=col, marker="o", s=25)
            ax.scatter(*arr[-1], color=col, marker="x", s=40)
            pts.append(arr)
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_zlabel("z (up) [m]")
    if not pts:
        ax.text2D(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", color="0.5")
        return
    # mode changes: where the vehicle was when the mission mode changed
    ok = np.isfinite(d.t) & np.all(np.isfinite(d.vp), axis=1)
    if ok.sum() >= 2:
        tt, vpp = d.t[ok], d.vp[ok]
        for m in d.marks:
            if tt[0] <= m.t_s <= tt[-1]:
                q = [float(np.interp(m.t_s, tt, vpp[:, j])) for j in range(3)]
                ax.scatter(*q, color="k", marker="^", s=22, depthshade=False)
                ax.text(q[0], q[1], q[2], f"  {m.label}", fontsize=7, color="0.2")
    allp = np.vstack(pts)
    span = np.maximum(np.ptp(allp, axis=0), 1.0)
    span[2] = max(span[2], 0.3 * max(span[0], span[1]))
    ax.set_box_aspect(tuple(float(s) for s in span / span.max()), zoom=1.1)
    ax.view_init(elev=22, azim=-60)
    handles, _ = ax.get_legend_handles_labels()
    extra = [Line2D([], [], color="0.3", marker="o", ls="", label="start"),
             Line2D([], [], color="0.3", marker="x", ls="", label="end")]
    if d.marks:
        extra.append(Line2D([], [], color="k", marker="^", ls="", label="mode change"))
    ax.legend(handles=handles + extra, loc="upper left", fontsize=8)


def _xyz(fig: Any, d: _Data, veh: np.ndarray, plat: np.ndarray | None, sp: np.ndarray, unit: str,
         limit: float | None = None, veh_label: str = "quadrotor", veh_t: np.ndarray | None = None) -> None:
    axes = fig.subplots(3, 1, sharex=True)
    vt = d.t if veh_t is None else veh_t
    for j, ax in enumerate(axes):
        drawn = False
        if veh.shape[0]:
            ax.plot(vt, veh[:, j], color=VEHICLE, lw=1.4, label=veh_label)
            drawn = True
        if plat is not None and plat.shape[0]:
            ax.plot(d.t, plat[:, j], color=PLATFORM, lw=1.4, ls="--", label="platform")
            drawn = True
        if sp.shape[0]:
            ax.plot(d.sp_t, sp[:, j], color=SETPOINT, lw=1.0, alpha=0.85, label="setpoint")
            drawn = True
        if limit is not None:
            for s in (1, -1):
                ax.axhline(s * limit, color="0.2", lw=0.8, ls=":",
                           label=f"±{limit:g} {unit}" if s == 1 else None)
        if not drawn:
            _no_data(ax)
        ax.set_ylabel(f"{AXES[j]} [{unit}]")
    _mark_modes(axes, d)
    _finish_time_axes(axes, d)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[0].legend(handles, labels, loc="lower left", fontsize=8, ncol=len(handles), framealpha=0.8)


def _fig06(fig: Any, d: _Data) -> None:
    _xyz(fig, d, d.vp, d.pp, d.sp_p, "m")


def _fig07(fig: Any, d: _Data) -> None:
    _xyz(fig, d, d.vv, d.pv, d.sp_v, "m/s")


def _fig08(fig: Any, d: _Data) -> None:
    ax, ay = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    lim = d.attitude_limit_deg
    ax.axhspan(-lim, lim, color="tab:green", alpha=0.12, lw=0, label=f"±{lim:g}° touchdown band")
    for s in (1, -1):
        ax.axhline(s * lim, color="tab:green", lw=0.8, ls=":")
    if d.t.size:
        ax.plot(d.t, d.att[:, 0], color="tab:blue", lw=1.3, label="roll")
        ax.plot(d.t, d.att[:, 1], color="tab:orange", lw=1.3, label="pitch")
        ay.plot(d.t, d.att[:, 2], color="tab:purple", lw=1.2, label="yaw")
        ay.legend(loc="lower left", fontsize=8)
    else:
        _no_data(ax)
        _no_data(ay)
    ax.set_ylabel("angle [deg]")
    ay.set_ylabel("yaw [deg]")
    ax.legend(loc="lower left", fontsize=8, ncol=3, framealpha=0.8)
    _mark_modes((ax, ay), d)
    _finish_time_axes((ax, ay), d)


def _fig09(fig: Any, d: _Data) -> None:
    ta, acc = _differentiate(d.t, d.vv)
    _xyz(fig, d, acc, None, d.sp_a, "m/s²", limit=d.a_max, veh_label="quadrotor (d/dt of velocity)",
         veh_t=ta)


def _fig10(fig: Any, d: _Data) -> None:
    ah, asol = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ok = d.plan_solved & np.isfinite(d.plan_h)
    bad = ~d.plan_solved & np.isfinite(d.plan_h)
    if d.h_bounds is not None:
        for hb, lab in zip(d.h_bounds, ("h_min", "h_max"), strict=True):
            ah.axhline(hb, color="0.3", lw=0.8, ls=":")
            ah.text(0.005, hb, f"{lab} = {hb:g} s", transform=ah.get_yaxis_transform(), ha="left",
                    va="bottom", fontsize=7, color="0.3")
    if ok.any():
        search, land = ok & ~d.plan_landing, ok & d.plan_landing
        ah.plot(d.plan_t[ok], d.plan_h[ok], color="k", lw=0.8, alpha=0.6)
        if search.any():
            ah.plot(d.plan_t[search], d.plan_h[search], "o", ms=3, color="tab:blue",
                    label="solved (searching)")
        if land.any():
            ah.plot(d.plan_t[land], d.plan_h[land], "o", ms=3, color="tab:orange", label="solved (landing)")
    if bad.any():
        ah.plot(d.plan_t[bad], d.plan_h[bad], "x", ms=4, color="tab:red", alpha=0.7, label="not solved")
    if ok.any() or bad.any():
        ah.legend(loc="best", fontsize=8)
    else:
        _no_data(ah, "no plans")
    ah.set_ylabel("sampling time h [s]")
    st = np.isfinite(d.plan_solve)
    if st.any():
        asol.plot(d.plan_t[st], 1e3 * d.plan_solve[st], ".", ms=3, color="0.3")
    else:
        _no_data(asol, "no plans")
    asol.set_ylabel("solve time [ms]")
    _mark_modes((ah, asol), d)
    _finish_time_axes((ah, asol), d)


def _fig11(fig: Any, d: _Data) -> None:
    ax, ai = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [1, 1]})
    if d.updates_t.size:
        ax.vlines(d.updates_t, 0.0, 1.0, colors="tab:red", linestyles=":", lw=0.8, alpha=0.8,
                  label=f"platform update ({d.updates_t.size})")
    solved_t = d.plan_t[d.plan_solved & np.isfinite(d.plan_t)]
    failed_t = d.plan_t[~d.plan_solved & np.isfinite(d.plan_t)]
    if solved_t.size:
        ax.vlines(solved_t, 0.25, 0.75, colors="k", lw=1.1, label=f"new plan ({solved_t.size})")
    if failed_t.size:
        ax.vlines(failed_t, 0.35, 0.65, colors="tab:orange", lw=1.1, label=f"replan failed ({failed_t.size})")
    ax.set_ylim(0.0, 1.0)
    ax.set_yticks([])
    if d.updates_t.size or solved_t.size or failed_t.size:
        ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=8, ncol=3, frameon=False)
    else:
        _no_data(ax)
    drawn = False
    for tt, col, lab, mk in ((np.sort(d.updates_t), "tab:red", "between platform updates", "."),
                             (np.sort(d.plan_t[np.isfinite(d.plan_t)]), "k", "between replans", "o")):
        if tt.size >= 2:
            ai.step(tt[1:], np.diff(tt), where="pre", color=col, lw=0.8, alpha=0.6)
            ai.plot(tt[1:], np.diff(tt), mk, ms=2.5, color=col, label=lab)
            drawn = True
    if drawn:
        ai.legend(loc="best", fontsize=8)
        ai.set_ylim(bottom=0.0, top=1.15 * ai.get_ylim()[1])
    else:
        _no_data(ai)
    ai.set_ylabel("interval [s]")
    _mark_modes((ax, ai), d, label_axis=1)
    _finish_time_axes((ax, ai), d)


_DRAW: dict[str, tuple[str, Callable[[Any, _Data], None], tuple[float, float]]] = {
    "fig05_trajectory_3d.png": ("3D landing trajectory", _fig05, (9.0, 6.5)),
    "fig06_positions.png": ("Positions of quadrotor and platform", _fig06, (9.0, 7.5)),
    "fig07_velocities.png": ("Velocities of quadrotor and platform", _fig07, (9.0, 7.5)),
    "fig08_attitude.png": ("Attitude of the quadrotor", _fig08, (9.0, 6.0)),
    "fig09_acceleration.png": ("Acceleration of the quadrotor", _fig09, (9.0, 7.5)),
    "fig10_sampling_time.png": ("Sampling time of the MPC", _fig10, (9.0, 6.0)),
    "fig11_plan_updates.png": ("Platform updates and replans", _fig11, (9.0, 5.5)),
}


def draw_figures(run: Any) -> dict[str, Any]:
    """The Figs. 5-11 of ``run`` as matplotlib ``Figure`` objects (Agg, not saved), by file name.

    Never raises on odd or empty run data: a figure that cannot be drawn is logged and left out.
    """
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    try:
        d = _extract(run)
    except Exception:
        log.exception("plots: could not read the run; drawing empty figures")
        d = _extract(None)
    figures: dict[str, Any] = {}
    for fname in FIGURES:
        title, draw, size = _DRAW[fname]
        try:
            fig = Figure(figsize=size, layout="constrained")
            draw(fig, d)
            _title(fig, title, d)
        except Exception:
            log.exception("plots: %s failed", fname)
            continue
        figures[fname] = fig
    return figures


def write_plots(run: Any, out_dir: str | Path) -> list[Path]:
    """Write the Figs. 5-11 PNGs of ``run`` into ``out_dir`` (created); return the paths written.

    Never raises on odd or empty run data: a figure that cannot be drawn is logged and left out.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for fname, fig in draw_figures(run).items():
        path = out / fname
        try:
            fig.savefig(path, dpi=DPI)
        except Exception:
            log.exception("plots: %s failed", fname)
            continue
        written.append(path)
    return written
