"""The mission CLI's control protocol: one JSON object per line, over the service's Unix socket. Pure.

Request:  ``{"command": "land" | "abort" | "hold" | "status"}`` (``"id"``: optional, echoed).
Response: ``{"ok": true, "command": ..., "message": ..., "status": {...}}`` or
          ``{"ok": false, "command": ..., "error": "..."}``.

``land``: start a landing (only from IDLE with a live autopilot link). ``abort``: the landing climbs
``abort_climb_m`` and holds (MissionMode.ABORT), then the service returns to IDLE. ``hold``: stop the
landing now, put the vehicle in AUTO.LOITER (PX4 Hold) and return to IDLE. ``status``: the state only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

COMMANDS = ("land", "abort", "hold", "status")
MAX_LINE_BYTES = 4096


class ProtocolError(ValueError):
    """A malformed request or response line."""


@dataclass(frozen=True, slots=True)
class Request:
    command: str
    id: int | str | None = None


def parse_request(line: bytes | str) -> Request:
    """Decode one request line; ``ProtocolError`` with a message meant for the client otherwise."""
    if isinstance(line, bytes):
        if len(line) > MAX_LINE_BYTES:
            raise ProtocolError(f"request longer than {MAX_LINE_BYTES} bytes")
        try:
            line = line.decode("utf-8")
        except UnicodeDecodeError:
            raise ProtocolError("request is not UTF-8") from None
    try:
        obj = json.loads(line)
    except json.JSONDecodeError as e:
        raise ProtocolError(f"request is not JSON: {e.msg}") from None
    except RecursionError:   # "[[[[..." nested deeper than the decoder's recursion limit
        raise ProtocolError("request is not JSON: nested too deeply") from None
    if not isinstance(obj, dict):
        raise ProtocolError("request must be a JSON object")
    unknown = set(obj) - {"command", "id"}
    if unknown:
        raise ProtocolError(f"unknown request field(s): {', '.join(sorted(unknown))}")
    cmd = obj.get("command")
    if cmd not in COMMANDS:
        raise ProtocolError(f"unknown command {cmd!r}: expected one of {', '.join(COMMANDS)}")
    rid = obj.get("id")
    if rid is not None and (isinstance(rid, bool) or not isinstance(rid, (int, str))):
        raise ProtocolError("id must be an integer or a string")
    return Request(cmd, rid)


def encode_request(command: str, rid: int | str | None = None) -> bytes:
    d: dict[str, Any] = {"command": command}
    if rid is not None:
        d["id"] = rid
    return (json.dumps(d) + "\n").encode()


def ok(request: Request, message: str, status: dict[str, Any] | None = None) -> dict[str, Any]:
    d: dict[str, Any] = {"ok": True, "command": request.command, "message": message}
    if status is not None:
        d["status"] = status
    if request.id is not None:
        d["id"] = request.id
    return d


def error(command: str | None, message: str, rid: int | str | None = None) -> dict[str, Any]:
    d: dict[str, Any] = {"ok": False, "command": command, "error": message}
    if rid is not None:
        d["id"] = rid
    return d


def encode_response(d: dict[str, Any]) -> bytes:
    return (json.dumps(d, allow_nan=False, default=str) + "\n").encode()


def decode_response(line: bytes | str) -> dict[str, Any]:
    try:
        d = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ProtocolError(f"bad response from the service: {e}") from None
    if not isinstance(d, dict) or "ok" not in d:
        raise ProtocolError("bad response from the service: not a response object")
    return d


def _fmt(x: Any, unit: str = "", nd: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}{(' ' + unit) if unit else ''}"
    if isinstance(x, (list, tuple)):
        return "(" + ", ".join(_fmt(v, nd=nd) for v in x) + ")" + (f" {unit}" if unit else "")
    return f"{x}{(' ' + unit) if unit else ''}"


def format_status(s: dict[str, Any]) -> str:
    """Human-readable ``companion mission status``."""
    svc, link, est, plan, vis = (s.get(k) for k in ("service", "link", "estimator", "plan", "vision"))
    lines = [
        f"mode        {s.get('mode')} ({s.get('reason') or '-'}), since {_fmt(s.get('mode_age_s'), 's', 1)}"
    ]
    if svc:
        lines.append(
            f"service     {svc.get('state')}, flight {svc.get('flight') or '-'}, "
            f"up {_fmt(svc.get('uptime_s'), 's', 0)}, pid {svc.get('pid')}"
        )
    if link:
        hb = link.get("heartbeat_age_s")
        lines.append(
            f"link        {'up' if link.get('connected') else 'DOWN'} {link.get('url')}, heartbeat "
            f"{_fmt(hb, 's ago')}, autopilot {link.get('autopilot_mode')} "
            f"{'armed' if link.get('armed') else 'disarmed'}, rx {link.get('rx_messages')} "
            f"(bad {link.get('rx_bad')}), setpoints {link.get('setpoints_sent')}, "
            f"reconnects {link.get('reconnects')}"
        )
    if est:
        lines.append(
            f"estimator   {'valid' if est.get('valid') else 'no estimate'}; platform "
            f"{_fmt(est.get('platform_position_m'), 'm')} at "
            f"{_fmt(est.get('platform_velocity_m_s'), 'm/s')}, "
            f"update {_fmt(est.get('last_update_age_s'), 's ago')}, distance "
            f"{_fmt(est.get('distance_to_platform_m'), 'm')}, "
            f"height {_fmt(est.get('height_above_roof_m'), 'm')}"
        )
    if plan:
        lines.append(
            f"last plan   {plan.get('status')} ({plan.get('mode')}) {_fmt(plan.get('age_s'), 's ago')}, "
            f"h {_fmt(plan.get('h_s'), 's', 3)}, t_go {_fmt(plan.get('t_go_s'), 's')}, "
            f"solve {_fmt(plan.get('solve_time_ms'), 'ms')}, final approach {plan.get('final_approach')}"
        )
    else:
        lines.append("last plan   none")
    lines.append(f"vision      {vis if isinstance(vis, str) else json.dumps(vis)}")
    return "\n".join(lines)
