"""The platform's track frame (companion/mpc/track_frame.py) and the planner's second solve in it: a plan
whose per-axis speed box lets a diagonal exceed the top speed is solved again with a box inside the speed
disc, turned to the platform's track (campaign_road seed 82: every T refused as too fast before)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation.platform_kf import predict_constant_turn_many
from companion.mpc import MpcConfig, PlannerMode, PlanStatus, PlatformPrediction, VehicleKinematics
from companion.mpc.grid import VariableStepGrid
from companion.mpc.planner import LandingPlanner
from companion.mpc.track_frame import inscribed_speed_box, track_rotation

UP = 2
# SEARCHING's terminal acceleration free, as config/companion_road.toml flies it
ROAD_MPC = MpcConfig(a_max_m_s2=3.5, max_speed_m_s=35.0, terminal_acceleration_free=True)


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
    cfg = ROAD_MPC
    grid = VariableStepGrid(cfg)
    vehicle, platform = _diagonal_road()
    for t_go in (14.0, 20.0, 30.0):
        assert grid.solve(0.0, t_go, vehicle, platform, PlannerMode.SEARCHING).status is PlanStatus.INFEASIBLE
        c = grid.solve(0.0, t_go, vehicle, platform, PlannerMode.SEARCHING, disc=True)
        assert c.status is PlanStatus.SOLVED, t_go
        plan = c.plan
        assert plan is not None
        speed = np.hypot(plan.velocity_m_s[:, 0], plan.velocity_m_s[:, 1])
        assert speed.max() <= 35.0
        assert speed.max() > 30.0          # the chase does use the speed: the per-axis box was the limit
        p_end, v_end = platform.predict(plan.t_end_s)
        np.testing.assert_allclose(plan.position_m[-1], p_end, atol=1e-3)
        np.testing.assert_allclose(plan.velocity_m_s[-1][:2], v_end[:2], atol=1e-3)
        # the acceleration box applies per axis of the frame the plan was solved in: the track frame
        box = inscribed_speed_box(vehicle, platform, 0.0, t_go, ROAD_MPC)
        assert np.abs(plan.acceleration_m_s2[1:] @ box.rotation.T).max() <= 3.5 * (1 + 1e-6)
        assert np.abs(plan.jerk_m_s3 @ box.rotation.T).max() <= cfg.j_max_m_s3 * (1 + 1e-6)


def test_the_planner_turns_to_the_disc_only_when_nothing_else_is_feasible() -> None:
    """The per-axis box first (the reference vehicle's landings fly exactly as before); when no T_A is
    feasible within it, the same search in the disc, and the landing keeps it."""
    planner = LandingPlanner(ROAD_MPC)
    # the same road: the vehicle 30 m across it and 11 m ahead, flying along it at 9.8 m/s
    _, platform = _diagonal_road()
    d = platform.velocity_m_s[:2] / np.hypot(*platform.velocity_m_s[:2])
    start = platform.position_m[:2] + 11.0 * d + 30.0 * np.array([d[1], -d[0]])
    vehicle = VehicleKinematics(np.array([*start, 15.17]), np.array([*(9.8 * d), -0.04]), np.zeros(3))
    r = planner.plan(0.0, vehicle, platform, PlannerMode.SEARCHING)
    assert r.status is PlanStatus.SOLVED and r.plan is not None
    assert np.hypot(r.plan.velocity_m_s[:, 0], r.plan.velocity_m_s[:, 1]).max() <= 35.0
    assert planner._disc                                            # noqa: SLF001 (the flag is the point)
    r2 = planner.plan(0.1, vehicle, platform, PlannerMode.SEARCHING)       # replanned in the disc
    assert r2.status is PlanStatus.SOLVED and r2.n_solves < r.n_solves
    slow = LandingPlanner(MpcConfig())
    v0 = VehicleKinematics(np.array([-20.0, 5.0, 10.0]), np.zeros(3), np.zeros(3))
    p0 = PlatformPrediction(0.0, (0.0, 0.0, 1.0), (2.1, 2.1, 0.0), (0.0, 0.0, 0.0), 1.0)
    rs = slow.plan(0.0, v0, p0, PlannerMode.SEARCHING)
    assert rs.status is PlanStatus.SOLVED and not slow._disc        # noqa: SLF001 (the flag is the point)
