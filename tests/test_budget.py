"""The CPU budget's degraded mode (companion/guidance/budget.py): the governor's decision as a pure function
of loop tick times, setpoint send times and detection times; its hooks in the vision source (shed ticks,
ROI only, the planner's T_A re-search period), the vision pipeline's ROI-only schedule, the [budget] table
of companion.toml."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.appconfig import load_app_config
from companion.camera.capture import Capture, FrameQueueSource
from companion.common.configio import ConfigError
from companion.guidance import GuidanceConfig, GuidanceLog
from companion.guidance.budget import (
    BudgetConfig,
    BudgetGovernor,
    detect_every,
    missed_slots,
    next_detection_s,
    shed_tick,
)
from companion.guidance.records import SetpointRecord
from companion.mpc import MpcConfig
from companion.vision.detection import Detection
from companion.vision.geometry import GimbalAttitude
from companion.vision.pipeline import VisionPipeline

LOOP, SP = 0.01, 0.02


def _gov(**kw: float) -> BudgetGovernor:
    return BudgetGovernor(replace(BudgetConfig(), **kw), LOOP, SP)


def _fly(gov: BudgetGovernor, t0: float, t1: float, *, late_every: int = 0, late_s: float = 0.03,
         detection_s: float = 0.01, frame_s: float = 1 / 30) -> float:
    """Feed the governor a loop from t0 to t1: 100 Hz ticks (every ``late_every``-th one ``late_s`` late),
    a setpoint every second tick, a detection of ``detection_s`` per frame. Returns the last tick time."""
    t, i, next_frame = t0, 0, t0
    while t < t1:
        i += 1
        t += late_s if late_every and i % late_every == 0 else LOOP
        gov.on_tick(t)
        if i % 2 == 0:
            gov.on_setpoint(t)
        if t >= next_frame:
            gov.on_detection(t - detection_s, t)
            next_frame += frame_s
        gov.update(t)
    return t


def test_a_loop_that_keeps_up_stays_normal() -> None:
    gov = _gov()
    _fly(gov, 0.0, 10.0)
    assert gov.level == 0 and gov.changes == []
    w = gov.last_window
    assert w is not None and w.overruns == 0 and w.missed_slots == 0 and 90 <= w.ticks <= 101


def test_overruns_raise_one_level_a_window_after_settling_up_to_the_top() -> None:
    gov = _gov(settle_s=2.0, max_level=3)
    t = _fly(gov, 0.0, 1.05, late_every=10)         # 10 % of the ticks 20 ms late: behind
    assert gov.level == 1 and "ticks overran" in gov.changes[0].why
    w = gov.changes[0].window
    assert w.overruns > 0.05 * w.ticks and w.missed_slots > 2
    t = _fly(gov, t, 2.5, late_every=10)
    assert gov.level == 1                             # settling: the effect of level 1 is not seen yet
    t = _fly(gov, t, 12.0, late_every=10)
    assert gov.level == 3 and len(gov.changes) == 3   # and never beyond max_level
    assert [c.level for c in gov.changes] == [1, 2, 3]
    assert all(b.t_s - a.t_s >= 2.0 - 1e-9 for a, b in zip(gov.changes, gov.changes[1:]))


def test_missed_setpoint_slots_and_slow_detections_are_behind() -> None:
    assert missed_slots([0.02, 0.04, 0.061, 0.02, 0.029], SP) == 0 + 1 + 2 + 0 + 0
    gov = _gov()
    t = 0.0
    for i in range(110):        # ticks on time, but the stream skips 4 slots
        t += LOOP
        gov.on_tick(t)
        if i % 2 == 0 and not 40 <= i < 50:
            gov.on_setpoint(t)
        gov.update(t)
    assert gov.level == 1 and "setpoint slots missed" in gov.changes[0].why
    slow = _gov()
    _fly(slow, 0.0, 1.05, detection_s=0.15)           # a detection takes 4.5 frames
    assert slow.level == 1 and "detection 150 ms" in slow.changes[0].why


def test_headroom_brings_it_back_and_a_flap_doubles_the_wait() -> None:
    gov = _gov(recover_s=3.0, settle_s=2.0)
    t = _fly(gov, 0.0, 1.05, late_every=10)
    assert gov.level == 1
    t = _fly(gov, t, t + 3.0)
    assert gov.level == 1                             # not yet: 3 s of clean windows after the late one
    t = _fly(gov, t, t + 1.5)
    assert gov.level == 0 and gov.changes[-1].event().startswith("degraded: left, normal again")
    down_s = gov.changes[-1].t_s
    t = _fly(gov, t, t + 1.05, late_every=10)         # behind again at once: it flapped
    assert gov.level == 1
    t_up = gov.changes[-1].t_s
    t = _fly(gov, t, t + 6.0)
    assert gov.level == 1                             # the wait is 6 s now
    t = _fly(gov, t, t + 2.0)
    assert gov.level == 0
    assert gov.changes[-1].t_s - t_up >= 6.0 - 1e-9 and t_up - down_s < 3.0
    assert [(round(a, 2), math.isfinite(b)) for a, b in gov.degraded_s] == \
        [(round(gov.changes[0].t_s, 2), True), (round(t_up, 2), True)]


def test_no_way_down_while_the_detector_would_be_too_busy_one_level_down() -> None:
    gov = _gov(recover_s=1.0, settle_s=0.0, max_detection_duty=0.6)
    t = _fly(gov, 0.0, 2.1, late_every=10)
    assert gov.level == 2
    # on time now, the detector busy 40 % of the time at level 2 (every 2 frames): 80 % at level 1
    t = _fly(gov, t, t + 5.0, detection_s=0.4 * 2 / 30, frame_s=2 / 30)
    assert gov.level == 2
    t = _fly(gov, t, t + 3.0, detection_s=0.2 * 2 / 30, frame_s=2 / 30)     # 20 %: 40 % one down
    assert gov.level < 2


def test_degraded_steps_at_the_setpoint_rate_through_the_tick_jitter() -> None:
    rng = np.random.default_rng(3)
    last, stepped = -math.inf, []
    for i in range(1, 401):
        t = i * LOOP + rng.uniform(0.0, 0.002)      # a real-time tick wakes 0-2 ms late
        if not shed_tick(t, last, 1, SP, LOOP):
            stepped.append(t)
            last = t
    gaps = np.diff(stepped)
    assert len(stepped) == 200 and gaps.min() > 0.015 and gaps.max() < 0.025
    assert not shed_tick(0.011, 0.0, 0, SP, LOOP)   # normal: every tick


def test_next_detection_limits_rate_and_duty() -> None:
    frame = 1 / 30
    assert next_detection_s(1.0, 1.01, 0, frame) == -math.inf
    assert next_detection_s(1.0, 1.01, 1, frame) == -math.inf          # level 1 keeps every frame
    assert detect_every(3) == 3
    # a 10 ms detection at level 3: every 3rd frame
    assert next_detection_s(1.0, 1.01, 3, frame) == pytest.approx(1.0 + 3 * frame - 0.5 * frame)
    # a 100 ms one at level 2: busy at most half the time
    assert next_detection_s(1.0, 1.1, 2, frame) == pytest.approx(1.2 - 0.5 * frame)


# ------------------------------------------------------------------ hooks
class _Planner:
    def __init__(self) -> None:
        self.config = MpcConfig()


def _source(plan_in_thread: bool, **budget: float):
    from companion.guidance.vision_source import VisionSource
    cfg = replace(GuidanceConfig(), plan_in_thread=plan_in_thread, budget=replace(BudgetConfig(), **budget))
    log = GuidanceLog()
    return VisionSource(cfg, log, Capture(FrameQueueSource())), log


def test_lockstep_has_no_governor_and_sheds_nothing() -> None:
    src, _ = _source(False)
    try:
        assert src.budget is None
        assert not any(src.sheds(0.01 * i + (0.05 if i % 3 == 0 else 0.0)) for i in range(500))
    finally:
        src.close()


def test_the_levels_act_on_the_loop_the_pipeline_and_the_planner() -> None:
    import sys
    before = sys.getswitchinterval()
    src, log = _source(True, recover_s=2.0, settle_s=0.0)
    planner = _Planner()
    src.attach_planner(planner)
    try:
        assert sys.getswitchinterval() == pytest.approx(0.001)
        t, shed, i = 0.0, [], 0
        assert src.budget is not None
        while src.budget.level == 0 and t < 2.0:    # every 10th tick 20 ms late: behind after 1 s
            i += 1
            t += 0.03 if i % 10 == 0 else LOOP
            shed.append((t, src.sheds(t)))
            log.setpoints.append(SetpointRecord(t, (0, 0, 0), (0, 0, 0), (0, 0, 0)))
        for _ in range(8):
            t += LOOP
            shed.append((t, src.sheds(t)))
        assert src.budget.level == 1
        t_level = src.budget.changes[0].t_s
        assert any(e.startswith("degraded: level 1 (loop at the setpoint rate, ROI only, fewer T_A searches)")
                   for _, e in log.events)
        assert not src.vision.full_frame_looks and planner.config.search_every_n_replans == 30
        # level 1: every other tick shed, none before
        assert not any(sh for tt, sh in shed if tt < t_level) and sum(sh for _, sh in shed[-8:]) >= 3
        for _ in range(500):                        # on time: back to normal after 2 s of headroom
            t += LOOP
            if not src.sheds(t):
                log.setpoints.append(SetpointRecord(t, (0, 0, 0), (0, 0, 0), (0, 0, 0)))
        assert src.budget.level == 0 and src.vision.full_frame_looks
        assert planner.config.search_every_n_replans == MpcConfig().search_every_n_replans
        assert log.events[-1][1].startswith("degraded: left, normal again")
    finally:
        src.close()
    assert sys.getswitchinterval() == pytest.approx(before)


def test_roi_only_drops_the_periodic_full_frame_look_while_tracking() -> None:
    pipe = VisionPipeline()
    g = GimbalAttitude(-1.2, 0.0, 0.0)
    pipe._last = (0.0, Detection("near", (320.0, 240.0), (30.0, 28.0), 0.0, 0.9, True), g)
    pipe.stats.frames = 2 * pipe.config.full_frame_every          # a full-frame look is due
    prior = pipe._prior(0.02, g)
    assert prior is not None and not prior.roi_only
    pipe.full_frame_looks = False
    prior = pipe._prior(0.02, g)
    assert prior is not None and prior.roi_only
    pipe.stats.frames += 1                                          # not due: ROI either way
    pipe.full_frame_looks = True
    assert pipe._prior(0.02, g).roi_only


# ------------------------------------------------------------------ config
def test_budget_table_is_validated_once_at_load(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[budget]\nwindow_s = 2.0\nmax_level = 2\nenabled = false\n")
    b = load_app_config(p).guidance.budget
    assert b == replace(BudgetConfig(), window_s=2.0, max_level=2, enabled=False)
    p.write_text("[budget]\nwindow_s = 0.0\n")
    with pytest.raises(ConfigError) as e:
        load_app_config(p)
    assert e.value.key == "budget.window_s" and e.value.file == str(p) and "[0.1, 10] s" in e.value.expected
    p.write_text("[budget]\nmax_missed_slots = 1.5\n")
    with pytest.raises(ConfigError, match="budget.max_missed_slots"):
        load_app_config(p)
    with pytest.raises(ValueError, match="max_level"):
        BudgetConfig(max_level=0)
