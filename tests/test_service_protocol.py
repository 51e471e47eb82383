"""The mission CLI's protocol and the status report: pure parts."""

from __future__ import annotations

import json

import pytest

from companion.guidance import GuidanceConfig, make_guidance
from companion.link.mavlink_link import MavlinkLink
from companion.service.protocol import (
    ProtocolError,
    Request,
    decode_response,
    encode_request,
    encode_response,
    error,
    format_status,
    ok,
    parse_request,
)
from companion.service.status import ServiceInfo, build_status


class NullTransport:
    def send(self, data: bytes) -> None: ...
    def recv(self) -> list[bytes]:
        return []

    def close(self) -> None: ...


@pytest.mark.parametrize("cmd", ["land", "abort", "hold", "status"])
def test_round_trip(cmd: str) -> None:
    assert parse_request(encode_request(cmd, 7)) == Request(cmd, 7)
    assert parse_request(f'{{"command": "{cmd}"}}') == Request(cmd)


@pytest.mark.parametrize(
    "line, msg",
    [
        (b"land\n", "not JSON"),
        (b"[1, 2]", "JSON object"),
        (b'{"command": "takeoff"}', "unknown command 'takeoff'"),
        (b'{"command": "land", "force": true}', "unknown request field"),
        (b'{"command": "land", "id": [1]}', "id must be"),
        (b"\xff\xfe", "not UTF-8"),
        (b'{"command": "' + b"x" * 5000 + b'"}', "longer than"),
        (b"{}", "unknown command None"),
    ],
)
def test_bad_requests(line: bytes, msg: str) -> None:
    with pytest.raises(ProtocolError, match=msg):
        parse_request(line)


def test_responses() -> None:
    r = ok(Request("land", "a"), "landing started", {"mode": "beginning"})
    assert decode_response(encode_response(r)) == {
        "ok": True,
        "command": "land",
        "message": "landing started",
        "status": {"mode": "beginning"},
        "id": "a",
    }
    e = decode_response(encode_response(error("abort", "nothing to abort")))
    assert e == {"ok": False, "command": "abort", "error": "nothing to abort"}
    with pytest.raises(ProtocolError):
        decode_response(b"garbage")
    with pytest.raises(ProtocolError):
        decode_response(b'{"no": 1}')


def test_status_of_an_idle_guidance_without_telemetry() -> None:
    g = make_guidance(GuidanceConfig(), MavlinkLink(NullTransport()), 0.0)
    info = ServiceInfo("idle", 0.0, 123, "c.toml", "udpin:0.0.0.0:14540", False, 0)
    st = build_status(5.0, info, g)
    json.dumps(st, allow_nan=False)  # JSON-clean (no NaN)
    assert st["mode"] == "idle" and st["reason"] is None and st["mode_age_s"] == 5.0
    assert st["link"] == {
        "connected": False,
        "url": "udpin:0.0.0.0:14540",
        "heartbeat_age_s": None,
        "autopilot_mode": "UNKNOWN",
        "armed": False,
        "landed_state": 0,
        "position_m": None,
        "rx_messages": 0,
        "rx_bad": 0,
        "setpoints_sent": 0,
        "reconnects": 0,
    }
    assert st["estimator"]["initialised"] is False and st["plan"] is None and st["vision"] == "disabled"
    text = format_status(st)
    assert "mode        idle" in text and "link        DOWN" in text and "last plan   none" in text
    assert "vision      disabled" in text


def test_status_with_a_plan_and_an_estimate() -> None:
    from companion.estimation.platform_kf import PlatformMeasurement
    from companion.guidance import PlanRecord

    g = make_guidance(GuidanceConfig(), MavlinkLink(NullTransport()), 0.0)
    g.kf.update(PlatformMeasurement(1.0, (10.0, 5.0, 2.0), (3.0, 0.0, 0.0)))
    g.log.platform_updates_s.append(1.0)
    g.log.plans.append(PlanRecord(1.0, "solved", 0.002, 0.25, 5.0, "searching", None))
    st = build_status(
        1.5,
        ServiceInfo("flying", 0.0, 1, "c", "u", True, 2, flight="flight-x", reason="hold_commanded"),
        g,
        camera_enabled=True,
    )
    assert st["reason"] == "hold_commanded" and st["service"]["flight"] == "flight-x"
    assert st["estimator"]["valid"] and st["estimator"]["platform_position_m"][0] == pytest.approx(
        11.5, abs=0.05
    )
    assert st["estimator"]["last_update_age_s"] == 0.5
    assert st["plan"] == {
        "t_s": 1.0,
        "age_s": 0.5,
        "status": "solved",
        "mode": "searching",
        "h_s": 0.25,
        "t_go_s": 5.0,
        "solve_time_ms": 2.0,
        "final_approach": False,
        "replans": 1,
    }
    assert st["vision"] == "disabled"  # a camera but no vision layer in this guidance
    assert "last plan   solved (searching)" in format_status(st)


class FakeTty:
    def __init__(self) -> None:
        self.text = ""

    def isatty(self) -> bool:
        return True

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None: ...


def test_progress_line_only_on_a_terminal() -> None:
    import io

    from companion.common.progress import ProgressLine, progress_text

    tty = FakeTty()
    p = ProgressLine(tty, min_period_s=0.2)  # type: ignore[arg-type]
    p.update(0.0, progress_text(0.0, "searching", 23.44, 18.0, "OFFBOARD"))
    p.update(0.1, "too soon")  # rate-limited
    p.update(0.5, progress_text(0.5, "landing", None, None))
    p.done()
    assert tty.text.startswith(
        "\r[   0.0 s] searching  distance   23.4 m  height  18.0 m  autopilot OFFBOARD"
    )
    assert "too soon" not in tty.text and tty.text.endswith("\n") and tty.text.count("\r") == 2
    pipe = io.StringIO()
    q = ProgressLine(pipe)
    q.update(0.0, "x")
    q.done()
    assert pipe.getvalue() == ""  # logs and pipes stay clean


def test_sitl_fly_realtime_progress_hook(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from sitl.cli import _progress_on_tty

    monkeypatch.setattr(sys, "stderr", FakeTty())
    on_step, done = _progress_on_tty()
    assert on_step is not None                  # a terminal: fly_realtime gets the callback
    g = make_guidance(GuidanceConfig(), MavlinkLink(NullTransport()), 0.0)
    g.step(0.5)
    on_step(g, 0.5)
    done()
    assert "idle" in sys.stderr.text  # type: ignore[attr-defined]
