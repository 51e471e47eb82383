"""The position stream's loss, from its own timeline (``companion.link.loss``), and through the link: what
counts (accepted samples lost on the way) and what does not (garbage, duplicates, late or replayed frames,
a stream that stops and starts again, the autopilot rebooting)."""

from __future__ import annotations

import math
import os
import random

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.link.loss import MAX_GAP_S, StreamLossMeter  # noqa: E402
from companion.link.mavlink_link import MavlinkLink  # noqa: E402

PERIOD_S = 0.02


def _fed(times: list[float], **kw: object) -> StreamLossMeter:
    m = StreamLossMeter(**kw)  # type: ignore[arg-type]
    for t in times:
        m.note(t)
    return m


def test_a_whole_stream_loses_nothing_even_with_jitter() -> None:
    rng = random.Random(1)
    assert _fed([i * PERIOD_S for i in range(200)]).fraction == 0.0
    # PX4's streams are sent from its MAVLink loop: intervals jitter by a few ms around the nominal
    assert _fed([i * PERIOD_S + rng.uniform(-0.004, 0.004) for i in range(200)]).fraction == 0.0


@pytest.mark.parametrize("loss", [0.05, 0.2, 0.4])
def test_random_loss_is_estimated(loss: float) -> None:
    rng = random.Random(2)
    kept = [i * PERIOD_S for i in range(100_000) if rng.random() >= loss]
    m = StreamLossMeter()
    est = []
    for t in kept:
        m.note(t)
        est.append(m.fraction)
    mean = sum(est[200:]) / len(est[200:])
    # at 40 % the window's median interval is sometimes two periods: a little low (0.38)
    assert mean == pytest.approx(loss, abs=0.01 if loss < 0.3 else 0.03)


def test_duplicates_late_and_replayed_samples_move_nothing() -> None:
    m = _fed([i * PERIOD_S for i in range(100)])
    for t in (1.98, 1.98, 1.5, 0.3, 1.0):       # one of each, and never five older in a row
        m.note(t)
        m.note(2.0 + m.fraction)               # (fraction 0: the stream goes on where it was)
    assert m.fraction == 0.0
    m.note(math.nan)
    m.note(math.inf)
    assert m.fraction == 0.0


def test_a_stream_stopped_and_started_again_is_not_loss() -> None:
    times = [i * PERIOD_S for i in range(50)]
    times += [times[-1] + MAX_GAP_S + 0.5 + i * PERIOD_S for i in range(50)]
    assert _fed(times).fraction == 0.0


def test_after_the_autopilot_reboots_the_meter_follows_its_new_clock() -> None:
    m = _fed([100.0 + i * PERIOD_S for i in range(100)])
    new = [0.5 + i * PERIOD_S for i in range(200)]
    for i, t in enumerate(new):
        if i % 4 != 3:                           # 25 % lost on the new clock
            m.note(t)
    assert m.fraction == pytest.approx(0.25, abs=0.05)


def test_too_few_samples_estimate_nothing() -> None:
    assert _fed([0.0, 0.1, 0.2]).fraction == 0.0


# ------------------------------------------------------------------------------------------- the link
class _Inbox:
    def __init__(self) -> None:
        self.inbox: list[bytes] = []

    def send(self, data: bytes) -> None:
        pass

    def recv(self) -> list[bytes]:
        out, self.inbox = self.inbox, []
        return out

    def close(self) -> None:
        pass


def _frame(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    return bytes(msg.pack(mav))


def test_the_link_measures_its_accepted_position_stream_and_garbage_does_not_move_it() -> None:
    """20 % of LOCAL_POSITION_NED lost on the way: measured. Floods that claim the autopilot's ids — NaN
    or absurd positions, clocks beyond the uint32 range or far ahead, other messages by the thousand,
    bad CRCs — are not samples of the stream and leave it alone (a count of MAVLink sequence gaps
    moved with them)."""
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = random.Random(3)

    def fly(loss: float, garbage: bool) -> float:
        tr = _Inbox()
        link = MavlinkLink(tr)  # type: ignore[arg-type]
        for i in range(1, 301):
            t_ms = 1000 + 20 * i
            if rng.random() >= loss:
                tr.inbox.append(_frame(ap, mavlink.MAVLink_local_position_ned_message(
                    t_ms, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0)))
            if garbage:
                for _ in range(20):
                    k = rng.randrange(4)
                    if k == 0:
                        msg = mavlink.MAVLink_local_position_ned_message(
                            rng.randrange(2**32), math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)
                    elif k == 1:
                        msg = mavlink.MAVLink_local_position_ned_message(
                            t_ms + 50_000 + rng.randrange(10**6), 1e30, 0.0, 0.0, 0.0, 0.0, 0.0)
                    elif k == 2:
                        msg = mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                    else:
                        msg = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
                    data = bytearray(_frame(ap, msg))
                    if rng.random() < 0.3:
                        data[-1] ^= 0xFF                 # bad CRC
                    tr.inbox.append(bytes(data))
            link.poll(t_ms / 1000.0 + 0.005)
        return link.snapshot.position_loss_fraction

    assert fly(0.0, garbage=False) == 0.0
    assert fly(0.0, garbage=True) == 0.0
    assert fly(0.2, garbage=False) == pytest.approx(0.2, abs=0.1)
    assert fly(0.2, garbage=True) == pytest.approx(0.2, abs=0.1)


@pytest.mark.parametrize("policy", ["irregular", "never", "always"])
def test_a_lossy_link_is_irregular_under_every_setpoint_policy(policy: str) -> None:
    """``LinkRegularity``: the loss (or a late setpoint) makes the link irregular for ``irregular_hold_s``
    whatever the policy (the planner replans cautiously then); only ``irregular`` turns velocity setpoints
    on for it."""
    import dataclasses

    from companion.guidance import GuidanceConfig
    from companion.guidance.records import GuidanceLog
    from companion.guidance.shaping import LinkRegularity, VelocitySetpoints

    cfg = GuidanceConfig()
    cfg = dataclasses.replace(cfg, budget=dataclasses.replace(cfg.budget, velocity_setpoints=policy))
    log = GuidanceLog()
    link = LinkRegularity(cfg, log)
    vs = VelocitySetpoints(cfg, link)
    assert not link.irregular(0.0) and vs.active(0.0) == (policy == "always")
    link.note_loss(1.0, cfg.budget.irregular_loss_fraction / 2)         # under the threshold: nothing
    assert not link.irregular(1.0)
    link.note_loss(1.0, 0.4)
    hold = cfg.budget.irregular_hold_s
    assert link.irregular(1.0 + hold - 0.01) and not link.irregular(1.0 + hold)
    assert vs.active(1.5) == (policy in ("irregular", "always"))
    assert len(log.events) == 1 and log.events[0][1].startswith(
        "setpoints: velocity setpoints" if policy == "irregular" else "setpoints: link irregular")
    link.note_gap(20.0, 5.0 / cfg.setpoint_rate_hz, streaming=True)    # a late setpoint
    assert link.irregular(20.0) and len(log.events) == 2
