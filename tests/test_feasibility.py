"""Feasibility decided early and honestly (issue 16 item 3): the rendezvous test on the vehicle's limits,
the guidance's abort on it at SEARCHING (confirmed over a few platform updates), and what it is in lockstep.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.common.configio import load_toml
from companion.estimation.platform_kf import PlatformEstimate
from companion.guidance import GuidanceConfig
from companion.guidance.feasibility import rendezvous_exists
from companion.guidance.reach import ReachWatch
from companion.guidance.records import GuidanceLog
from companion.guidance.vehicle_spec import VehicleSpec
from companion.mission.modes import MissionMode, Reason, Transition
from companion.mpc import MpcConfig
from companion.mpc.search import search_lower_bound
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import scenario_from_dict

SIM_A = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "sim_a_straight.toml"
REF = VehicleSpec()
MPC = GuidanceConfig().mpc


def _ahead(d_m: float, v_platform: float, v_vehicle: float, heading_deg: float = 0.0,
           vehicle: VehicleSpec = REF, mpc: MpcConfig = MPC):  # noqa: ANN202
    """The platform ``d_m`` ahead of the vehicle along ``heading_deg``, both moving that way, 8 m up."""
    u = np.array([math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg)), 0.0])
    return rendezvous_exists(-d_m * u + [0, 0, 8.0], (v_vehicle - v_platform) * u, v_platform * u, vehicle,
                             mpc)


def test_a_platform_faster_than_the_vehicle_has_no_rendezvous() -> None:
    f = _ahead(30.0, 18.0, 12.0)
    assert not f.exists and f.bound_s == math.inf
    assert "18.0 m/s is at least the vehicle's top speed, 12.0 m/s" in f.why
    assert not _ahead(30.0, 12.0, 12.0).exists                       # as fast is not catchable either
    # diagonal: 9.2 m/s per axis is inside the per-axis box, 13 m/s is not inside the vehicle's 12 m/s
    assert not _ahead(30.0, 13.0, 0.0, heading_deg=45.0).exists


def test_a_platform_the_vehicle_can_catch_is_feasible() -> None:
    f = _ahead(50.0, 3.0, 0.0)
    assert f.exists and 0.0 < f.bound_s < 20.0, f
    assert _ahead(20.0, 11.0, 11.0).exists                                 # 1 m/s to close 20 m
    # a fast vehicle catches what the reference one cannot
    fast = VehicleSpec(drag_coefficient_n_s2_m2=(0.005, 0.005, 0.01), max_tilt_deg=40.0, max_speed_m_s=35.0)
    assert not _ahead(30.0, 18.0, 12.0).exists and _ahead(30.0, 18.0, 12.0, vehicle=fast).exists


def test_a_rendezvous_beyond_the_planners_longest_time_to_go_is_infeasible() -> None:
    # 11.5 m/s, 60 m ahead, the vehicle at rest: catchable in principle, not within N far_h_max = 40 s
    f = _ahead(60.0, 11.5, 0.0)
    assert not f.exists and MPC.t_go_far_max_s / (1 + MPC.t_go_margin) < f.bound_s < math.inf, f
    assert "beyond the rendezvous limit, 40 s" in f.why
    # the edge is the planner's own: T_lo = (1 + margin) T* against N far_h_max
    for d in (40.0, 45.0, 50.0, 55.0):
        g = _ahead(d, 10.0, 5.0)
        assert g.exists == (g.bound_s * (1 + MPC.t_go_margin) <= MPC.t_go_far_max_s), (d, g)


def test_the_rendezvous_limit_is_its_own_below_the_planners_ladder() -> None:
    """config/companion_road.toml: the planner's ladder to 60 s (far_h_max_s = 3), the rendezvous test still
    at 40 s (rendezvous_max_s): the QP lands 1.3-1.9x later than the bound when the closing speed is small."""
    ladder = dataclasses.replace(MPC, far_h_max_s=3.0)
    assert ladder.t_go_far_max_s == 60.0 and ladder.rendezvous_limit_s == 40.0 == MPC.rendezvous_limit_s
    f = _ahead(80.0, 10.0, 5.0, mpc=ladder)                            # 43.8 s
    assert not f.exists and 40.0 < f.bound_s < 50.0 and "beyond the rendezvous limit, 40 s" in f.why
    g = _ahead(80.0, 10.0, 5.0, mpc=dataclasses.replace(ladder, rendezvous_max_s=60.0))
    assert g.exists and g.bound_s == pytest.approx(f.bound_s)
    # never beyond what the planner can plan
    assert dataclasses.replace(MPC, rendezvous_max_s=90.0).rendezvous_limit_s == 40.0
    with pytest.raises(ValueError, match="rendezvous_max_s"):
        dataclasses.replace(MPC, rendezvous_max_s=0.5)


def test_the_drag_limited_top_speed_counts() -> None:
    draggy = VehicleSpec(drag_coefficient_n_s2_m2=(0.2, 0.2, 0.4))        # level at 35 deg: 6.3 m/s
    assert not _ahead(20.0, 8.0, 0.0, vehicle=draggy).exists and _ahead(20.0, 8.0, 0.0).exists


def test_the_bound_is_the_planners_and_independent_of_the_heading() -> None:
    rel_p, rel_v, vp = np.array([-30.0, 4.0, 8.0]), np.array([-2.0, 0.5, 0.0]), np.array([6.0, 0.0, 0.0])
    f = rendezvous_exists(rel_p, rel_v, vp, REF, MPC)
    t_star, _ = search_lower_bound(rel_p, rel_v, np.zeros(3), MPC, vp)      # along x: no rotation
    assert f.exists and f.bound_s == pytest.approx(t_star, rel=1e-12)
    for hd in (30.0, 135.0, -100.0):
        c, s = math.cos(math.radians(hd)), math.sin(math.radians(hd))
        r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        g = rendezvous_exists(r @ rel_p, r @ rel_v, r @ vp, REF, MPC)
        assert g.bound_s == pytest.approx(f.bound_s, rel=1e-9), hd


def test_an_unknown_bound_never_says_no() -> None:
    f = rendezvous_exists([math.nan, 0.0, 5.0], [0.0, 0.0, 0.0], [3.0, 0.0, 0.0], REF, MPC)
    assert f.exists and math.isnan(f.bound_s) and f.why.startswith("unknown")
    assert _ahead(0.0, 0.0, 0.0).exists                                    # already over a parked roof


def _estimate(x: float, vx: float, valid: bool = True) -> PlatformEstimate:
    return PlatformEstimate(0.0, (x, 0.0, 1.0), (vx, 0.0, 0.0), (0.0, 0.0, 0.0), (0.02, 0.02, 0.02), valid)


def test_the_watch_aborts_after_a_few_updates_not_on_one() -> None:
    log = GuidanceLog()
    w = ReachWatch(GuidanceConfig(), log)
    w.on_transition(1.0, Transition(MissionMode.SEARCHING, 1.0, Reason.MODULES_READY, MissionMode.BEGINNING))
    veh = ((0.0, 0.0, 10.0), (10.0, 0.0, 0.0))
    too_fast, catchable = _estimate(30.0, 18.0), _estimate(30.0, 8.0)
    seq = [too_fast, too_fast, catchable, too_fast, too_fast, None, _estimate(30.0, 18.0, valid=False)]
    for k, est in enumerate(seq):                  # two noisy fixes, a good one; no update; invalid: no count
        w.watch(1.1 + 0.1 * k, MissionMode.SEARCHING, 30.0, 9.0, 5.0, veh, est)
    assert not w.out_of_reach and w.unreachable_updates == 2
    w.watch(2.0, MissionMode.LANDING, 30.0, 9.0, 5.0, veh, too_fast)       # SEARCHING only
    assert not w.out_of_reach
    w.watch(2.1, MissionMode.SEARCHING, 30.0, 9.0, 5.0, veh, too_fast)
    assert w.out_of_reach and w.unreachable_updates == 3
    assert log.events[-1] == (2.1, "platform out of reach: no rendezvous within the vehicle's limits (the "
                                   "platform's 18.0 m/s is at least the vehicle's top speed, 12.0 m/s)")
    # a new mission starts afresh
    w.on_transition(3.0, Transition(MissionMode.BEGINNING, 3.0, Reason.LAND_COMMANDED, MissionMode.ABORT))
    assert not w.out_of_reach and w.unreachable_updates == 0


def test_a_solved_plan_overrules_the_rendezvous_bound() -> None:
    """A plan to a touchdown still ahead is a rendezvous within the vehicle's limits: the bound, a necessary
    condition that rises while a chase near the top speed is flown slower than time-optimally (campaign_road
    seeds 91, 241: 36-37 s at the start, past the 40 s limit after a second), does not abort it."""
    w = ReachWatch(GuidanceConfig(), GuidanceLog())
    w.on_transition(1.0, Transition(MissionMode.SEARCHING, 1.0, Reason.MODULES_READY, MissionMode.BEGINNING))
    veh = ((0.0, 0.0, 10.0), (10.0, 0.0, 0.0))
    for k in range(6):
        w.watch(1.1 + 0.1 * k, MissionMode.SEARCHING, 30.0, 9.0, 5.0, veh, _estimate(30.0, 18.0),
                planned=True)
    assert not w.out_of_reach and w.unreachable_updates == 0
    for k in range(3):                          # the plan gone (failed, flown out): the bound decides
        w.watch(2.0 + 0.1 * k, MissionMode.SEARCHING, 30.0, 9.0, 5.0, veh, _estimate(30.0, 18.0))
    assert w.out_of_reach


def test_the_recapture_timeout_waits_for_the_rendezvous_the_test_promised() -> None:
    """campaign_road seeds 273, 275, 289 (and 1004, 1118, 1280): inside landing range at the start but slower
    than a 25-28 m/s platform, out of range after 1-2 s, and the chase back (bound 19-25 s) outlasted the
    20 s recapture timeout: safe aborts of feasible runs. The timeout now waits, once, for twice the bound of
    the first rendezvous test after the get-away."""
    cfg = GuidanceConfig()
    w = ReachWatch(cfg, GuidanceLog())
    w.on_transition(10.0, Transition(MissionMode.SEARCHING, 10.0, Reason.PLATFORM_OUT_OF_RANGE,
                                     MissionMode.LANDING))
    veh = ((0.0, 0.0, 10.0), (8.0, 0.0, 0.0))
    catchable = _estimate(60.0, 10.0)       # 60 m ahead at 10 m/s: a 12 m/s vehicle needs a while
    w.watch(10.1, MissionMode.SEARCHING, 60.0, 9.0, 5.0, veh, catchable)
    bound = rendezvous_exists([-60.0, 0.0, 9.0], [-2.0, 0.0, 0.0], [10.0, 0.0, 0.0], REF, cfg.mpc).bound_s
    assert math.isfinite(bound) and 2.0 * bound > cfg.max_recapture_s + 1.0   # the promise outlasts it
    w.watch(10.0 + cfg.max_recapture_s + 0.5, MissionMode.SEARCHING, 40.0, 9.0, 5.0)
    assert not w.out_of_reach
    w.watch(10.1 + 2.0 * bound - 0.05, MissionMode.SEARCHING, 40.0, 9.0, 5.0)
    assert not w.out_of_reach
    w.watch(10.1 + 2.0 * bound + 0.05, MissionMode.SEARCHING, 40.0, 9.0, 5.0)   # the promise is kept once
    assert w.out_of_reach


def _fly(platform_speed_m_s: float):  # noqa: ANN202
    d = load_toml(SIM_A)
    d["mission"]["vision"] = False
    d["platform"]["speed_m_s"] = platform_speed_m_s
    run = LockstepLanding(scenario_from_dict(d, "feasibility-test"), seed=1).run()
    return build_report(run), run


def test_a_platform_at_18_m_s_aborts_at_once_and_climbs_clear() -> None:
    """Sim A with the platform at 18 m/s, the reference vehicle (12 m/s): ABORT platform_unreachable within
    a second of SEARCHING (it used to take 5 failed replans, planner_failed), then the brake and climb."""
    rep, run = _fly(18.0)
    modes = [(m["mode"], m["reason"]) for m in rep["modes"]]
    assert modes == [("beginning", "land_commanded"), ("searching", "modules_ready"),
                     ("abort", "platform_unreachable")], modes
    t_search, t_abort = rep["modes"][1]["t_s"], rep["modes"][2]["t_s"]
    assert t_abort - t_search < 1.0
    assert any("no rendezvous within the vehicle's limits" in e for _, e in run.guidance.log.events)
    assert rep["outcome"] == "aborted"
    tr = run.trace
    i = next(k for k, r in enumerate(tr) if r.mode == "ABORT")
    z0 = tr[i].vehicle_position_m[2]
    assert tr[-1].vehicle_position_m[2] > z0 + 3.0                          # climbed
    assert min(r.vehicle_position_m[2] for r in tr[i:]) > z0 - 0.5            # never down towards the ground
    assert not [e for e in run.contact_events if e.kind != "roof"]


def test_a_catchable_platform_is_not_aborted_on() -> None:
    """Sim A's platform at 4 m/s: no feasibility abort, it lands."""
    rep, run = _fly(4.0)
    assert not any("no rendezvous" in e for _, e in run.guidance.log.events)
    assert [m["mode"] for m in rep["modes"]] == ["beginning", "searching", "landing", "ending"], rep["modes"]
