"""The CPU budget's degraded mode in real time (``sitl fly --realtime --vision``): a detector made slow in
pure Python (it holds the GIL for 150 ms per frame, the worst case for the loop thread beside it) is
detected as behind, the companion sheds work by itself (``degraded: level ...`` events, the report's
``budget`` block), and the 50 Hz setpoint stream holds all along."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.guidance import GuidanceConfig
from sitl.harness.realtime import fly_realtime
from sitl.scenario import load_scenario

pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parents[1]
BUSY_S = 0.15


class SlowDetector:
    """``inner`` behind a busy wait in Python bytecode: the GIL is held for ``busy_s`` per frame."""

    def __init__(self, inner: Any, busy_s: float) -> None:
        self.inner, self.busy_s = inner, busy_s

    def detect(self, image: Any, prior: Any = None, **kw: Any) -> Any:
        t_end = time.perf_counter() + self.busy_s
        n = 0
        while time.perf_counter() < t_end:
            n += 1
        return self.inner.detect(image, prior, **kw)


def test_a_slow_detector_degrades_vision_and_the_stream_holds() -> None:
    seen: dict[str, Any] = {}

    def slow(g: Any, clock: Any) -> None:
        v = g.source.vision
        v.detector, v.near_detector = SlowDetector(v.detector, BUSY_S), SlowDetector(v.near_detector, BUSY_S)
        seen["g"] = g

    rep = fly_realtime(load_scenario("sim_a_straight"), 1, GuidanceConfig(), vision=True, on_guidance=slow)
    g = seen["g"]
    b = rep["budget"]
    assert b["max_level"] >= 2 and b["degraded_s"] > 3.0, b
    # the slow detections made it behind (not only the machine's load)
    assert any(c.window.detection_latency_s > 0.1 for c in g.source.budget.changes), b
    events = [e for _, e in g.log.events if e.startswith("degraded: level 1")]
    assert events, g.log.events
    # the stream from OFFBOARD to the end of the flight. Measured on the 2-core VM (load 6-12): 45-49 Hz,
    # p99 32-42 ms with the degraded mode; 35 Hz, p99 71 ms, gaps of 161 ms and an abort without it
    t = np.array([s.t_s for s in g.log.setpoints])
    iv = np.diff(t)
    assert len(iv) > 300
    rate = len(iv) / (t[-1] - t[0])
    assert rate >= 44.0, rate
    assert np.percentile(iv, 99) < 0.05, np.percentile(iv, 99)
    assert iv.max() < 0.5, iv.max()          # PX4 leaves OFFBOARD after COM_OF_LOSS_T (1 s) without one
    # a safe end: never a crash or a touchdown beside the roof
    assert rep["outcome"] in ("landed", "aborted"), rep["outcome"]


BENCH = "python -m bench.cpu_budget --runs 1 --conditions full --weight 0 --json cpu_budget.json"


def test_the_documented_cpu_budget_bench_on_the_machine_itself(tmp_path: Path) -> None:
    """``bench.cpu_budget`` as documented for a board's own CPU (no quota, no cgroup: runs unprivileged):
    one real-time Sim A vision flight, the companion and the SITL pinned to a core each; every figure
    printed and kept, the machine and its load with them; no assertion on the speeds."""
    env = {**os.environ, "PYTHONPATH": str(ROOT),
           "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    out = subprocess.run(["bash", "-c", BENCH], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "load average before" in out.stdout and "landed within the limits" in out.stdout, out.stdout
    res = json.loads((tmp_path / "cpu_budget.json").read_text())
    assert res["machine"]["cores"] >= 1 and res["machine"]["cpu_model"]
    assert res["placement"]["full"] == "companion on CPU [1], SITL on CPU [0]"      # the defaults
    (run,) = res["runs"]
    assert run["condition"] == "full" and run["load_before"] and run["load_after"]
    assert set(run["stages"]) >= {"capture/decode", "detect", "fuse", "plan", "stream"}
    assert run["stages"]["detect"]["cpu_s"] > 0 and run["stages"]["capture/decode"]["cpu_s"] > 0
    assert run["setpoint_interval_ms"]["n"] > 300 and run["frame_to_setpoint_ms"]["n"] > 10
    assert 0.0 < run["companion_cpu_share_measured"] < 1.5
    assert res["summary"]["full"]["landed within the limits"].endswith("/ 1")


def test_a_stalling_loop_keeps_its_stream_from_the_stream_thread() -> None:
    """``[faults] companion_stall_*`` in real time: the loop thread blocks 20-80 ms about 10 times a second
    (the workers and the stream's thread run on). The stream's thread fills the slots the loop misses
    with its last setpoint carried forward (a gap it too is late for turns velocity setpoints on), and the
    landing (DGPS only) stays within Sim A's limits."""
    import dataclasses

    sc = load_scenario("sim_a_straight")
    sc = dataclasses.replace(sc, faults=dataclasses.replace(sc.faults, companion_stall_rate_hz=10.0,
                                                            companion_stall_max_s=0.08))
    seen: dict[str, Any] = {}
    rep = fly_realtime(sc, 1, GuidanceConfig(), vision=False, on_guidance=lambda g, c: seen.update(g=g))
    g = seen["g"]
    sps = g.log.setpoints
    assert rep["setpoints_filled"] > 20 and rep["setpoints_filled"] == sum(s.filled for s in sps)
    # a stall is up to 80 ms; the filled stream's gaps stay near a slot (fill_after_periods x 20 ms = 25 ms,
    # plus the thread's wake-up)
    iv = np.diff([s.t_s for s in sps])
    assert np.percentile(iv, 99) < 0.05, np.percentile(iv, 99)
    assert rep["success"], (rep["outcome"], rep["touchdown"], rep["max_tilt_deg"])
