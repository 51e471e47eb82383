"""The QP-solver comparison's harness (bench/qp_record.py, qp_peers.py, qp_solvers.py) and the scaling
bench (bench/mpc_scaling.py): the recorder captures the planner's QPs, the harness replays them with
OSQP exactly as the planner solved them, the peers and the reference agree on the optimum."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import mpc_scaling, qp_record, qp_solvers
from bench.qp_peers import (
    PEERS,
    ClarabelPeer,
    DaqpPeer,
    OsqpPeer,
    PiqpPeer,
    ProxsuitePeer,
    reference,
    relative_gap,
)
from companion.mpc import LandingPlanner, MpcConfig, PlannerMode, PlatformPrediction, VehicleKinematics

ROOT = Path(__file__).resolve().parents[1]


def _record(n: int = 10, replans: int = 3, mode: PlannerMode = PlannerMode.LANDING) -> qp_record.Recording:
    """A few forced replans of a fresh planner, recorded."""
    rec = qp_record.Recording([], {}, {}, {}, {})
    plat = PlatformPrediction(0.0, (0.0, 0.0, 2.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0)
    planner = LandingPlanner(MpcConfig(horizon_steps=n, solver="osqp"))
    veh = VehicleKinematics((-10.0, 5.0, 8.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with qp_record.recording(rec, "test", n):
        for k in range(replans):
            r = planner.solve_at(0.1 * k, veh, plat, mode, 6.0 - 0.1 * k)
            assert r.plan is not None
            veh = VehicleKinematics(*r.plan.sample(0.1 * (k + 1)))
    return rec


def test_the_recorder_captures_each_axis_qp_with_its_tag_and_matrices() -> None:
    rec = _record(n=10, replans=2)
    assert len(rec.events) == 6                       # 3 separate axes per solve
    assert [e.axis for e in rec.events] == [0, 1, 2, 0, 1, 2]
    assert {e.mode for e in rec.events} == {"landing"} and not any(e.search for e in rec.events)
    e = rec.events[0]
    qp = rec.qp(e)
    n_var, n_con = 3 * 11 + 10, 3 + 30 + 10 + 10 + 10 + 10       # horizontal: a speed row at every knot
    assert qp.a.shape == (n_con, n_var) and qp.p_diag.shape == (n_var,) and qp.n_state == 33
    assert e.x is not None and e.status == "solved"
    # the dynamics rows hold for OSQP's solution to its tolerance, and the planner's cost is 1/2 z'Pz
    assert qp.violation(e.x) < 5e-2
    assert qp.objective(e.x) > 0
    # candidates: the 3 axes of one solve stay together
    assert qp_record.candidates(rec.events, list(range(6))) == [[0, 1, 2], [3, 4, 5]]


def test_osqp_replay_reproduces_the_planners_solve() -> None:
    """Cold on the first QP of an instance, warm from it on the second: the planner's sequence, so the
    very same iterations and objective."""
    rec = _record(n=10, replans=2)
    for i, e in enumerate(rec.events):
        qp = rec.qp(e)
        peer = OsqpPeer()
        if i < 3:
            peer.setup(qp)
        else:
            peer.setup(rec.qp(rec.events[i - 3]))
            peer.solve()
            assert peer.update(qp)
        out = peer.solve()
        assert out.solved and out.z is not None and e.x is not None
        assert out.iterations == e.iterations
        assert qp.objective(out.z) == pytest.approx(qp.objective(e.x), rel=1e-9)


def test_peers_and_reference_agree_on_the_optimum() -> None:
    rec = _record(n=10, replans=1)
    for e in rec.events:
        qp = rec.qp(e)
        ref = reference(qp)
        assert ref.solved and ref.z is not None
        assert qp.violation(ref.z) < 1e-8
        f_ref = qp.objective(ref.z)
        for name, cls in PEERS.items():
            if name == "osqp":
                continue
            peer = cls()
            peer.setup(qp)
            out = peer.solve()
            assert out.solved, name
            assert out.z is not None and qp.violation(out.z) < 1e-5, name
            assert relative_gap(qp.objective(out.z), f_ref) < 1e-3, name
        # the condensed (DAQP) form is the same QP: machine precision, not a tolerance
        d = DaqpPeer()
        d.setup(qp)
        out = d.solve()
        assert out.z is not None and relative_gap(qp.objective(out.z), f_ref) < 1e-8


def test_warm_update_follows_the_new_bounds() -> None:
    """An update moves every adapter to the new QP: its solution is the new QP's optimum, not the old."""
    rec = _record(n=10, replans=2)
    first, second = rec.qp(rec.events[0]), rec.qp(rec.events[3])
    f_second = second.objective(reference(second).z)
    assert relative_gap(first.objective(reference(first).z), f_second) > 1e-2    # really different QPs
    for cls in (DaqpPeer, ProxsuitePeer, PiqpPeer, ClarabelPeer):
        peer = cls()
        peer.setup(first)
        peer.solve()
        assert peer.update(second)
        out = peer.solve()
        assert out.z is not None and relative_gap(second.objective(out.z), f_second) < 1e-3, cls.name


def test_sample_keeps_whole_candidates_and_weights_estimate_the_flight() -> None:
    rec = _record(n=10, replans=6)
    picks = qp_record.sample(rec, easy_per_flight=2, hard_per_flight=1)
    groups = qp_record.candidates(rec.events, list(range(len(rec.events))))
    assert all(len(s.events) == 3 for s in picks)
    assert sum(s.weight for s in picks) >= len(groups) - 1e-9
    for s in picks:
        for i, ip in zip(s.events, s.prev):      # the predecessor is the previous solve of that instance
            assert ip < i and (ip < 0 or rec.events[ip].chain == rec.events[i].chain)


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    rec = _record(n=10, replans=3)
    picks = qp_record.sample(rec, 5, 5)
    qp_record.save(rec, picks, tmp_path)
    rec2, picks2 = qp_record.load(tmp_path)
    assert [s.weight for s in picks2] == [s.weight for s in picks]
    for s, s2 in zip(picks, picks2):
        for i, i2 in zip(s.events, s2.events):
            a, b = rec.qp(rec.events[i]), rec2.qp(rec2.events[i2])
            assert np.array_equal(a.lo, b.lo) and np.array_equal(a.p_diag, b.p_diag)
            assert (a.a != b.a).nnz == 0


def test_weighted_quantile() -> None:
    v = np.arange(1.0, 101.0)
    assert qp_solvers.wquantile(v, np.ones(100), 50) == 50.0
    assert qp_solvers.wquantile(v, np.ones(100), 99) == 99.0
    w = np.ones(100)
    w[-1] = 100.0            # the largest value stands for half the population
    assert qp_solvers.wquantile(v, w, 60) == 100.0
    assert np.isnan(qp_solvers.wquantile(np.array([np.nan]), np.ones(1), 50))


def test_replay_table_and_pick() -> None:
    rec = _record(n=10, replans=4)
    picks = qp_record.sample(rec, 10, 10)
    rows, figs, _ = qp_solvers.replay(rec, picks, {"osqp", "daqp"}, repeats=1)
    assert len(rows) == sum(len(s.events) for s in picks)
    assert set(figs) == {"osqp warm", "osqp cold", "osqp 1e-6 warm", "daqp warm", "daqp cold",
                         "osqp flight (wall)"}
    table = qp_solvers.tabulate(rows, figs)
    daqp = table["daqp warm"]["N10/landing"]
    assert daqp["solved_feasible_pct"] == 100.0 and daqp["gap_p99"] < 1e-8
    # OSQP at the planner's eps = 1e-3 is not feasible to 1e-6: the criterion does discriminate
    assert table["osqp flight (wall)"]["N10/landing"]["solved_feasible_pct"] < 100.0
    assert table["daqp warm"]["N10/tracking_candidate"]["candidates"] == 4
    assert qp_solvers.pick(table)["pick"] == "daqp warm"


def test_slope_of_a_power_law() -> None:
    ns = (20, 40, 80, 160)
    s = mpc_scaling.slope(ns, [3.0 * n ** 1.5 for n in ns])
    assert s["two_point"] == pytest.approx(1.5) and s["fit"] == pytest.approx(1.5)


def test_receding_approach_counts_every_qp() -> None:
    r = mpc_scaling.receding(10, PlannerMode.SEARCHING)
    replans = sum(r["statuses"].values())
    assert replans == r["n"] == 391
    assert sum(r["qp_statuses"].values()) >= 3 * replans       # 3 axes per solve, retries on top
    assert r["all_solved"] == (r["statuses"] == {"solved": replans} and set(r["qp_statuses"]) == {"solved"})


@pytest.mark.slow
def test_qp_solvers_bench_records_replays_and_plots(tmp_path: Path) -> None:
    """`python -m bench.qp_solvers --plot FILE`, `--record DIR`, `--replay DIR --plot FILE`, on Sim A and B
    at N = 10 only with 2 + 2 candidates per flight (the documented run flies 20 landings)."""
    small = ["--n", "10", "--campaign-runs", "0", "--easy", "2", "--hard", "2"]
    run = [sys.executable, "-m", "bench.qp_solvers"]
    fresh = tmp_path / "fresh.png"
    out = subprocess.run([*run, *small, "--plot", str(fresh)], cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "tracking candidate" in out.stdout and fresh.stat().st_size > 10_000
    out = subprocess.run([*run, *small, "--record", str(tmp_path / "qps")], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "qps" / "qps.npz").exists()
    kept = int(out.stdout.split("kept ", 1)[1].split()[0])
    assert 0 < kept <= 2 * (2 + 2) * 3             # 2 flights, 2 + 2 candidates each, 3 axes
    png, js = tmp_path / "qp.png", tmp_path / "qp.json"
    out = subprocess.run([*run, "--replay", str(tmp_path / "qps"), "--plot", str(png), "--json", str(js)],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "machine:" in out.stdout and "load avg before" in out.stdout and "choice:" in out.stdout
    assert png.stat().st_size > 10_000
    res = json.loads(js.read_text())
    assert set(res["table"]) >= {"osqp warm", "daqp warm", "proxsuite warm", "piqp warm", "clarabel warm"}
    assert res["qps_solved"] == kept and res["reference_failures"] == 0


@pytest.mark.slow
def test_mpc_scaling_bench_runs_and_plots(tmp_path: Path) -> None:
    """`python -m bench.mpc_scaling --plot FILE` at N = 10, 20 (the documented run goes to 160)."""
    png = tmp_path / "scaling.png"
    out = subprocess.run([sys.executable, "-m", "bench.mpc_scaling", "--n", "10,20", "--plot", str(png)],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "target receding_all_solved" in out.stdout and "load avg before" in out.stdout
    assert png.stat().st_size > 10_000
