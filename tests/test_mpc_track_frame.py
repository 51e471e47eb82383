"""The platform's track frame (companion/mpc/track_frame.py) and the planner's second solve in it: a plan
whose per-axis speed box lets a diagonal exceed the top speed is solved again with a box inside the speed
disc, turned to the platform's track (campaign_road seed 82: every T refused as too fast before; Sim A:
every T_A under 12.25 s, solved there with ``[mpc] track_frame_candidates = "all"``)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.common.configio import load_toml
from companion.estimation.platform_kf import predict_constant_turn_many
from companion.mpc import MpcConfig, PlannerMode, PlanStatus, PlatformPrediction, VehicleKinematics
from companion.mpc.grid import VariableStepGrid
from companion.mpc.planner import LandingPlanner
from companion.mpc.track_frame import BOX_SCALE, inscribed_speed_box, track_rotation
from sitl.harness.companion_config import load_guidance_file
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import load_scenario

UP = 2
# SEARCHING's terminal acceleration free, as config/companion_road.toml flies it
ROAD_MPC = MpcConfig(a_max_m_s2=3.5, max_speed_m_s=35.0, terminal_acceleration_free=True,
                     track_frame_candidates="fallback")
ALL = dataclasses.replace(ROAD_MPC, track_frame_candidates="all")


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, 111.0, -150.0])
def test_track_rotation_puts_the_velocity_on_the_first_axis(heading_deg: float) -> None:
    psi = math.radians(heading_deg)
    v = np.array([20.0 * math.cos(psi), 20.0 * math.sin(psi), 1.5])
    r = track_rotation(v, UP)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r @ v, [20.0, 0.0, 1.5], atol=1e-9)


def test_track_rotation_is_the_identity_at_rest() -> None:
    np.testing.assert_array_equal(track_rotation(np.array([1e-5, -1e-5, 3.0]), UP), np.eye(3))


def _diagonal_road() -> tuple[VehicleKinematics, PlatformPrediction]:
    """campaign_road seed 82 at its first failed search (ENU, z up): a platform at 26.9 m/s on a road at
    111 deg, bending slightly in its prediction; the vehicle 31 m across the road and 11 m ahead, slower."""
    vehicle = VehicleKinematics(np.array([73.05, 23.38, 15.17]), np.array([-3.59, 9.15, -0.04]),
                                np.array([-0.20, 0.38, -0.02]))
    p, v, a = (48.47, 3.89, 1.61), (-9.90, 25.03, -0.03), (-0.59, -0.11, 0.0)

    def many(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return predict_constant_turn_many(p, v, a, times_s)     # the companion's predictor (a 1.3 deg/s turn)

    return vehicle, PlatformPrediction(0.0, p, v, a, 1.61, predictor_many=many)


def test_the_inscribed_box_lies_inside_the_speed_disc_and_holds_the_platform() -> None:
    vehicle, platform = _diagonal_road()
    for t_go in (8.0, 20.0, 40.0):
        box = inscribed_speed_box(vehicle, platform, 0.0, t_go, ROAD_MPC)
        along, cross, up = box.speed_limits_m_s
        assert math.hypot(along, cross) <= 35.0 + 1e-9
        assert up == math.inf
        assert cross >= 3.5 - 1e-9                           # never locked across the road
        _, vps = platform.predict_many(np.linspace(0.0, t_go, 9))
        assert np.all(np.abs(vps @ box.rotation[0]) < along)  # the platform's along-track speed fits
        assert np.all(np.abs(vps @ box.rotation[1]) < cross)  # and its predicted cross-track speed


def test_a_diagonal_chase_at_the_top_speed_plans_within_it() -> None:
    cfg = ALL
    grid = VariableStepGrid(cfg)
    vehicle, platform = _diagonal_road()
    a_lim = cfg.a_max_m_s2 * (1 + 1e-6)
    for t_go, wide in ((14.0, True), (20.0, False), (20.0, True), (30.0, False)):
        c = grid.solve(0.0, t_go, vehicle, platform, PlannerMode.SEARCHING, wide=wide)
        assert c.status is PlanStatus.SOLVED, t_go
        assert c.track is not None          # the per-axis box's plan was too fast: solved in the track frame
        assert c.track.box_scale == (1.0 if wide else BOX_SCALE)
        plan = c.plan
        assert plan is not None
        speed = np.hypot(plan.velocity_m_s[:, 0], plan.velocity_m_s[:, 1])
        assert speed.max() <= 35.0
        assert speed.max() > 30.0          # the chase does use the speed: the per-axis box was the limit
        p_end, v_end = platform.predict(plan.t_end_s)
        np.testing.assert_allclose(plan.position_m[-1], p_end, atol=1e-3)
        np.testing.assert_allclose(plan.velocity_m_s[-1][:2], v_end[:2], atol=1e-3)
        a_track = plan.acceleration_m_s2[1:] @ c.track.rotation.T
        j_track = plan.jerk_m_s3 @ c.track.rotation.T
        if wide:        # eq. 14's boxes, turned: per track axis
            assert np.abs(a_track).max() <= a_lim
            assert np.abs(j_track).max() <= cfg.j_max_m_s3 * (1 + 1e-6)
        else:           # the squares inscribed in the discs: the horizontal norm within the limit
            assert np.hypot(a_track[:, 0], a_track[:, 1]).max() <= a_lim
            assert np.hypot(j_track[:, 0], j_track[:, 1]).max() <= cfg.j_max_m_s3 * (1 + 1e-6)
    # 14 s needs more than the square's along-track acceleration: the planner's wide search's case
    tight = grid.solve(0.0, 14.0, vehicle, platform, PlannerMode.SEARCHING)
    assert tight.status is PlanStatus.INFEASIBLE and tight.track is not None
    # "fallback": the too-fast plan refused unless the search asks for eq. 14's boxes turned
    default = VariableStepGrid(ROAD_MPC)
    refused = default.solve(0.0, 20.0, vehicle, platform, PlannerMode.SEARCHING)
    assert refused.status is PlanStatus.INFEASIBLE and refused.track is None
    wide = default.solve(0.0, 20.0, vehicle, platform, PlannerMode.SEARCHING, wide=True)
    assert wide.status is PlanStatus.SOLVED and wide.track is not None and wide.track.box_scale == 1.0


def test_a_candidate_too_fast_for_the_box_is_solved_in_the_track_frame_and_tracked_there() -> None:
    """``track_frame_candidates = "all"``: every candidate whose per-axis plan is too fast gets its second
    solve in the track frame, not only when nothing else is feasible; the committed touchdown's tracking
    solve does the same (one grid solve: the too-fast plan, then its frame chosen afresh)."""
    planner = LandingPlanner(ALL)
    # the same road: the vehicle 30 m across it and 11 m ahead, flying along it at 9.8 m/s
    _, platform = _diagonal_road()
    d = platform.velocity_m_s[:2] / np.hypot(*platform.velocity_m_s[:2])
    start = platform.position_m[:2] + 11.0 * d + 30.0 * np.array([d[1], -d[0]])
    vehicle = VehicleKinematics(np.array([*start, 15.17]), np.array([*(9.8 * d), -0.04]), np.zeros(3))
    r = planner.plan(0.0, vehicle, platform, PlannerMode.SEARCHING)
    assert r.status is PlanStatus.SOLVED and r.plan is not None
    assert np.hypot(r.plan.velocity_m_s[:, 0], r.plan.velocity_m_s[:, 1]).max() <= 35.0
    assert planner.committed_track is not None
    assert planner.committed_track.box_scale == BOX_SCALE      # a 19 s chase within the squares
    on_plan = VehicleKinematics(*(np.asarray(x, dtype=float) for x in r.plan.sample(0.1)))
    r2 = planner.plan(0.1, on_plan, platform, PlannerMode.SEARCHING)
    # (searched: the first plan's along-track acceleration sits on the square's edge, infeasible from a
    # state between its knots)
    assert r2.status is PlanStatus.SOLVED and r2.plan is not None and planner.committed_track is not None
    on_plan = VehicleKinematics(*(np.asarray(x, dtype=float) for x in r2.plan.sample(0.2)))
    r3 = planner.plan(0.2, on_plan, platform, PlannerMode.SEARCHING)
    assert r3.status is PlanStatus.SOLVED and not r3.searched and r3.n_solves == 1
    assert r3.t_go_s == pytest.approx(r2.t_go_s - 0.1) and planner.committed_track is not None
    # Sim A's start (the paper's): the diagonal to the platform needs most of the 12 m/s top speed on both
    # axes. Refusing the box's too-fast plans kept every T_A below 12.25 s out; ruckig's bound within the
    # per-axis top speed is 8.1 s
    sim_a = LandingPlanner(MpcConfig(max_speed_m_s=12.0))          # the default: "all"
    v0 = VehicleKinematics(np.array([0.0, -20.0, 20.0]), np.array([2.0, 0.0, 0.0]), np.zeros(3))
    p0 = PlatformPrediction(0.0, (50.0, 7.0, 2.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0)
    ra = sim_a.plan(0.0, v0, p0, PlannerMode.SEARCHING)
    assert ra.status is PlanStatus.SOLVED and ra.plan is not None and sim_a.committed_track is not None
    assert sim_a.committed_track.box_scale == BOX_SCALE
    assert ra.t_go_s < 10.0
    assert np.hypot(ra.plan.velocity_m_s[:, 0], ra.plan.velocity_m_s[:, 1]).max() <= 12.0
    # "fallback": the same start, T_A past the refused ones, in the planner's frame
    rd = LandingPlanner(MpcConfig(max_speed_m_s=12.0, track_frame_candidates="fallback")).plan(
        0.0, v0, p0, PlannerMode.SEARCHING)
    assert rd.status is PlanStatus.SOLVED and rd.t_go_s > 12.0
    # a slow approach stays in the planner's own frame
    slow = LandingPlanner(MpcConfig(track_frame_candidates="fallback"))
    v1 = VehicleKinematics(np.array([-20.0, 5.0, 10.0]), np.zeros(3), np.zeros(3))
    p1 = PlatformPrediction(0.0, (0.0, 0.0, 1.0), (2.1, 2.1, 0.0), (0.0, 0.0, 0.0), 1.0)
    rs = slow.plan(0.0, v1, p1, PlannerMode.SEARCHING)
    assert rs.status is PlanStatus.SOLVED and slow.committed_track is None


def test_a_candidate_expected_too_fast_goes_to_the_track_frame_in_one_solve() -> None:
    """``track_first``: the search's shorter T after a too-fast one, and a committed track-frame plan's
    tracking solve, skip the per-axis QP. Same frame, same box, a plan of the same touchdown within the top
    speed; ``track_first`` does nothing with "fallback" (its track-frame solves are the wide search's)."""
    _, platform = _diagonal_road()
    d = platform.velocity_m_s[:2] / np.hypot(*platform.velocity_m_s[:2])
    start = platform.position_m[:2] + 11.0 * d + 30.0 * np.array([d[1], -d[0]])
    vehicle = VehicleKinematics(np.array([*start, 15.17]), np.array([*(9.8 * d), -0.04]), np.zeros(3))
    grid = VariableStepGrid(ALL)
    both = grid.solve(0.0, 20.0, vehicle, platform, PlannerMode.SEARCHING)
    first = VariableStepGrid(ALL).solve(0.0, 20.0, vehicle, platform, PlannerMode.SEARCHING, track_first=True)
    assert both.track is not None and first.track is not None
    assert np.array_equal(first.track.rotation, both.track.rotation)
    assert first.track.speed_limits_m_s == both.track.speed_limits_m_s and first.track.box_scale == BOX_SCALE
    assert first.status is PlanStatus.SOLVED and first.plan is not None
    assert first.iterations < both.iterations          # one QP: the per-axis one was skipped
    assert first.objective == pytest.approx(both.objective, rel=1e-3)
    assert np.hypot(first.plan.velocity_m_s[:, 0], first.plan.velocity_m_s[:, 1]).max() <= 35.0
    fallback = VariableStepGrid(ROAD_MPC).solve(0.0, 20.0, vehicle, platform, PlannerMode.SEARCHING,
                                                track_first=True)
    assert fallback.status is PlanStatus.INFEASIBLE and fallback.track is None


def test_the_search_sends_shorter_candidates_than_a_too_fast_one_to_the_track_frame() -> None:
    from companion.mpc.core import Candidate
    from companion.mpc.search import Evaluator

    class Grid:
        calls: list[tuple[float, bool]] = []

        def solve(self, t_s, t_go_s, vehicle, platform, mode, search=False, wide=False, track_first=False):
            self.calls.append((t_go_s, track_first))
            track = inscribed_speed_box(vehicle, platform, t_s, t_go_s, ALL) if t_go_s < 10.0 else None
            return Candidate(t_go_s, PlanStatus.SOLVED, None, t_go_s, 1, track)

    _, platform = _diagonal_road()
    vehicle = VehicleKinematics(np.array([0.0, 0.0, 15.0]), np.zeros(3), np.zeros(3))
    g = Grid()
    ev = Evaluator(g, 0.0, vehicle, platform, PlannerMode.SEARCHING)     # type: ignore[arg-type]
    for t in (12.0, 9.0, 11.0, 8.0, 9.5):
        ev(t)
    assert g.calls == [(12.0, False), (9.0, False), (11.0, False), (8.0, True), (9.5, False)]


def test_a_cautious_replan_flies_the_per_axis_candidates_and_keeps_the_committed_touchdown() -> None:
    """``plan(cautious=True)`` (the guidance asks it while the setpoint link is irregular): with "all" the
    replan is the "fallback" planner's, on its own QP cores; the committed touchdown carries over."""
    v0 = VehicleKinematics(np.array([0.0, -20.0, 20.0]), np.array([2.0, 0.0, 0.0]), np.zeros(3))
    p0 = PlatformPrediction(0.0, (50.0, 7.0, 2.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0)
    careful = LandingPlanner(MpcConfig(max_speed_m_s=12.0))       # the default: "all"
    rc = careful.plan(0.0, v0, p0, PlannerMode.SEARCHING, cautious=True)
    rd = LandingPlanner(MpcConfig(max_speed_m_s=12.0, track_frame_candidates="fallback")).plan(
        0.0, v0, p0, PlannerMode.SEARCHING)
    assert rc.status is PlanStatus.SOLVED and careful.committed_track is None
    assert rc.t_go_s == pytest.approx(rd.t_go_s, abs=1e-9) and rc.t_go_s > 12.0      # the default's choice
    # the next replan, not cautious, tracks that touchdown (no re-search: the commitment carried over)
    assert rc.plan is not None
    on_plan = VehicleKinematics(*(np.asarray(x, dtype=float) for x in rc.plan.sample(0.1)))
    r2 = careful.plan(0.1, on_plan, p0, PlannerMode.SEARCHING)
    assert r2.status is PlanStatus.SOLVED and not r2.searched
    assert r2.t_go_s == pytest.approx(rc.t_go_s - 0.1)
    # "fallback" has nothing to be cautious about: one set of cores
    plain = LandingPlanner(MpcConfig(track_frame_candidates="fallback"))
    assert plain._cautious is plain._normal and careful._cautious is not careful._normal


PER_AXIS = Path(__file__).resolve().parents[1] / "config" / "companion_per_axis_approach.toml"


def test_the_per_axis_approach_config_is_the_shipped_one_with_the_fallback_rule() -> None:
    shipped, per_axis = load_toml(PER_AXIS.parent / "companion.toml"), load_toml(PER_AXIS)
    assert per_axis == shipped | {"mpc": shipped.get("mpc", {}) | {"track_frame_candidates": "fallback"}}
    assert load_guidance_file(None).guidance.mpc.track_frame_candidates == "all"
    # the fast approach's file (named by docs/results.md's campaign commands) is the shipped config now
    assert load_toml(PER_AXIS.parent / "companion_fast_approach.toml") == shipped


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_sim_a_with_every_too_fast_candidate_in_the_track_frame_lands_in_1_5x_the_bound(seed: int) -> None:
    """Issue 15's Sim A target (time over the bound <= 1.5, within the limits), met by the shipped config
    (``[mpc] track_frame_candidates = "all"``); config/companion_per_axis_approach.toml ("fallback", through
    ``sitl fly --config``'s loader), the same seed, is the peer: it refuses the T_A under 12.25 s
    (docs/planner.md)."""
    sc = load_scenario("sim_a_straight")
    rep = {name: build_report(LockstepLanding(sc, seed=seed, config=load_guidance_file(path).guidance,
                                              vision=False).run())
           for name, path in (("all", None), ("fallback", PER_AXIS))}
    a, b = rep["all"], rep["fallback"]
    assert a["outcome"] == "landed" and a["success"], a["touchdown"]
    assert b["outcome"] == "landed" and b["success"], b["touchdown"]
    assert a["time_to_touchdown_s"] <= 1.5 * a["time_optimal_bound_s"], (a["time_to_touchdown_s"],
                                                                          a["time_optimal_bound_s"])
    assert a["time_to_touchdown_s"] < b["time_to_touchdown_s"] - 1.0
