"""bench.tradeoff: the time weight's campaigns, their table, the Pareto front and the plot."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench import tradeoff
from companion.mpc import MpcConfig
from sitl.harness.companion_config import load_guidance_file


def _row(w: float, success: float, p50: float) -> dict[str, object]:
    return {"w_a_1_s2": w, "success_rate": success, "time_over_bound_p50": p50}


def test_the_front_keeps_only_weights_no_other_beats_on_both() -> None:
    rows = [_row(0.02, 1.0, 2.4), _row(0.05, 0.995, 2.0), _row(0.1, 0.995, 2.1), _row(0.5, 0.97, 1.5),
            _row(1.0, 0.96, 1.6)]
    # 0.1 is beaten by 0.05 (same success, sooner); 1.0 by 0.5 (more success, sooner)
    assert tradeoff.pareto(rows) == [0.02, 0.05, 0.5]
    assert tradeoff.pareto([_row(0.1, 0.99, 2.0), _row(0.2, 0.99, 2.0)]) == [0.1, 0.2]   # ties: both


def test_a_weights_config_file_sets_only_w_a(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text(tradeoff.config_text(0.25))
    g = load_guidance_file(p).guidance
    shipped = load_guidance_file(None).guidance
    assert g.mpc.w_a_1_s2 == 0.25 and g.mpc.time_criterion == "effort"
    assert g.touchdown_gate == shipped.touchdown_gate and g.mission == shipped.mission


@pytest.mark.slow
def test_two_weights_two_runs_table_front_and_plot(tmp_path: Path) -> None:
    """The command end to end on 2 seeds: each weight's campaign on disk (resumed, not re-flown, on a
    second call), the rows from its summary, the plot written."""
    png = tmp_path / "tradeoff.png"
    res = tradeoff.run((0.02, 0.5), runs=2, seed=3, out=tmp_path / "t", workers=2, plot_path=png,
                       verbose=True)      # the progress lines and the table printed as a user sees them
    assert [r["w_a_1_s2"] for r in res["rows"]] == [0.02, 0.5] and res["seeds"] == [3, 4]
    for r in res["rows"]:
        assert r["runs"] == 2 and 0.0 <= r["success_rate"] <= 1.0
        assert r["time_over_bound_p50"] is None or r["time_over_bound_p50"] >= 1.0    # never below the bound
        assert (tmp_path / "t" / f"w_{r['w_a_1_s2']:g}" / "runs.jsonl").read_text().count("\n") == 2
    assert set(res["pareto_front"]) <= {0.02, 0.5} and res["pareto_front"]
    assert png.stat().st_size > 10_000
    assert res["machine"]["logical_cores"] and res["default_w_a_1_s2"] == MpcConfig().w_a_1_s2
    again = tradeoff.run((0.02,), runs=2, seed=3, out=tmp_path / "t", workers=1, verbose=False)
    assert again["rows"][0] == res["rows"][0]
