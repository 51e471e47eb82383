"""``python -m bench.replan_closed_loop``: every replan of whole lockstep landings, the shipped config
against the per-axis approach, timed as the guidance logs them."""

from __future__ import annotations

from bench import replan_closed_loop
from companion.mpc import LandingPlanner


def test_the_closed_loop_bench_times_every_replan_of_both_configs_and_unhooks_the_planner() -> None:
    original = LandingPlanner.plan
    times = replan_closed_loop.replan_times(seeds=(1,))
    assert LandingPlanner.plan is original
    assert set(times) == set(replan_closed_loop.CONFIGS)
    for t in times.values():
        # three landings each: a tracking solve most replans, a search every few
        assert len(t["tracking"]) > 100 and len(t["search"]) > 10
        assert all(0.0 < x < 1.0 for x in t["tracking"] + t["search"])
    # the shipped approach flies shorter landings than the per-axis one: fewer replans in all
    assert sum(map(len, times["shipped"].values())) < sum(map(len, times["per_axis"].values()))
    fig = replan_closed_loop.run(seeds=(1,), repeats=2)
    for key in replan_closed_loop.CONFIGS:
        p99 = fig[key]["every_replan_p99"]
        assert p99["value"]["n"] == 2
        assert p99["status"] == ("met" if p99["value"]["median"] <= 3.0 else "MISSED")
        assert fig[key]["every_replan_max_ms"]["min"] >= fig[key]["every_replan_p99_ms"]["min"] > 0.0
    assert fig["every_replan_p99_shipped_over_per_axis"]["n"] == 2
