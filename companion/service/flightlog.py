"""The companion's own flight log: one JSON object per line (``FLIGHT.jsonl`` beside ``FLIGHT.tlog``).

Record kinds (``"k"``), times ``"t"`` in s on the service clock (the guidance's time base):

* ``header``: flight id, ``unix0_s`` (Unix time at service-clock 0: maps the tlog's timestamps onto
  ``t``), the validated config, touchdown limits, MPC bounds, MAVLink ids, the tlog's file name.
* ``mode``: a mission transition (mode, reason, from).
* ``plan``: one replan: status, solve time, sampling time h, time-to-go, planner mode, the plan's position
  knots (solved plans; ENU, m) and its largest |acceleration| / |jerk|.
* ``sp``: a streamed setpoint (position, velocity, acceleration, ENU).
* ``est``: the platform estimate (position, velocity, ENU) at a guidance step; ``upd``: a fused update.
* ``det``: a vision result with a marker (stage, centre, axes, score, verified, range).
* ``event``: a guidance or service event (commands, link loss, hold, ...), free text.
* ``end``: the flight's end (outcome, reason); absent when the service was killed.

``FlightLog.sync(guidance, now_s)`` appends whatever the guidance logged since the last call, so the
file is written as the flight goes (flushed every second: a SIGKILL loses at most that).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

import numpy as np

FLUSH_PERIOD_S = 1.0


def _r(x: Any, nd: int = 4) -> float | None:
    v = float(x)
    return round(v, nd) if math.isfinite(v) else None


def _v(v: Any, nd: int = 4) -> list[float | None]:
    return [_r(c, nd) for c in v]


class FlightLog:
    """Writer of one flight's JSONL log."""

    def __init__(self, path: str | Path, header: dict[str, Any]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = self.path.open("a", encoding="utf-8")
        self._n = {"plans": 0, "setpoints": 0, "estimates": 0, "updates": 0, "events": 0, "history": 0}
        self._last_vision: object | None = None
        self._last_flush_s = -math.inf
        self.records = 0
        self.write({"k": "header", **header})

    def write(self, rec: dict[str, Any]) -> None:
        if self._fh is None:
            return
        self._fh.write(json.dumps(rec, separators=(",", ":"), default=str) + "\n")
        self.records += 1

    def event(self, t_s: float, text: str) -> None:
        self.write({"k": "event", "t": _r(t_s), "text": text})

    def sync(self, guidance: Any, now_s: float) -> None:
        """Append the guidance's new log entries and transitions since the last call."""
        log = guidance.log
        n = self._n
        for tr in list(guidance.fsm.history)[n["history"] :]:
            self.write(
                {
                    "k": "mode",
                    "t": _r(tr.t_s),
                    "mode": tr.mode.value,
                    "reason": tr.reason.value,
                    "from": tr.from_mode.value if tr.from_mode is not None else None,
                }
            )
        n["history"] = len(guidance.fsm.history)
        for p in log.plans[n["plans"] :]:
            rec: dict[str, Any] = {
                "k": "plan",
                "t": _r(p.t_s),
                "status": p.status,
                "solve_s": _r(p.solve_time_s, 6),
                "h_s": _r(p.h_s, 5),
                "t_go_s": _r(p.t_go_s),
                "mode": p.mode,
            }
            if p.plan is not None:
                rec["t0"] = _r(p.plan.t0_s)
                rec["knots"] = [_v(row, 3) for row in np.asarray(p.plan.position_m)]
                rec["a_max"] = _r(np.max(np.abs(p.plan.acceleration_m_s2)))
                rec["j_max"] = _r(np.max(np.abs(p.plan.jerk_m_s3)))
            self.write(rec)
        n["plans"] = len(log.plans)
        for s in log.setpoints[n["setpoints"] :]:
            sp = {"k": "sp", "t": _r(s.t_s), "p": _v(s.position_m), "v": _v(s.velocity_m_s),
                  "a": _v(s.acceleration_m_s2)}
            if s.filled:            # only when set: the common record stays short
                sp["fill"] = 1
            if s.by_velocity:
                sp["vel"] = 1
            self.write(sp)
        n["setpoints"] = len(log.setpoints)
        for t, p, v in log.platform_estimates[n["estimates"] :]:
            self.write({"k": "est", "t": _r(t), "p": _v(p), "v": _v(v)})
        n["estimates"] = len(log.platform_estimates)
        for t in log.platform_updates_s[n["updates"] :]:
            self.write({"k": "upd", "t": _r(t)})
        n["updates"] = len(log.platform_updates_s)
        for t, text in log.events[n["events"] :]:
            self.event(t, text)
        n["events"] = len(log.events)
        res = getattr(guidance, "last_vision", None)
        if res is not None and res is not self._last_vision:
            self._last_vision = res
            if res.marker is not None:
                self.write(
                    {
                        "k": "det",
                        "t": _r(now_s),
                        **res.marker.to_dict(),
                        "range_m": _r(res.range_m, 2),
                        "fix": res.fix is not None,
                    }
                )
        if now_s - self._last_flush_s >= FLUSH_PERIOD_S:
            self._last_flush_s = now_s
            self.flush()

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self, t_s: float, outcome: str, reason: str = "") -> None:
        if self._fh is None:
            return
        self.write({"k": "end", "t": _r(t_s), "outcome": outcome, "reason": reason})
        self._fh.close()
        self._fh = None


def read_flight_log(path: str | Path) -> list[dict[str, Any]]:
    """Every record of a JSONL flight log; a torn last line (killed writer) is skipped."""
    out: list[dict[str, Any]] = []
    with Path(path).open(encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out
