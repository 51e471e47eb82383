"""One flight rebuilt from the logs the service left: ``FLIGHT.jsonl`` (guidance) + ``FLIGHT.tlog`` (MAVLink).

Nothing here knows about the SITL: the touchdown figures come from the companion's own telemetry —
the autopilot's LOCAL_POSITION_NED / ATTITUDE / DISTANCE_SENSOR and the platform radio's FOLLOW_TARGET
(its DGPS), all recorded in the tlog. Times: the autopilot's ``time_boot_ms`` and FOLLOW_TARGET's
measurement ``timestamp`` share one time base, so vehicle and platform are compared at the same
instant without any link latency; that base is mapped onto the service clock (the guidance log's ``t``)
with the smallest observed receive delay.

Touchdown (first contact of the gear with the roof): where the radar's distance to the roof, descending
during LANDING, reaches the gear height (a line fitted to the last samples above it, so the 10 Hz radar
does not quantise the instant); without radar, where the vehicle's height above the roof estimate does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from companion.common.frames import geodetic_to_ned, ned_to_enu
from companion.common.trace import TraceRow
from companion.guidance import GuidanceLog, PlanRecord, SetpointRecord
from companion.mission.modes import MissionMode, Reason, Transition
from companion.reporting.report import TouchdownState
from companion.service.flightlog import read_flight_log

CONTACT_MARGIN_M = 0.015  # radar within this of the gear height: on the roof (1 cm resolution + noise)
FIT_WINDOW_S = 3.0  # position samples before contact searched for the crossing
BIAS_WINDOW_S = 1.0  # radar samples before contact that calibrate the position's height bias (the last
#                      second: an estimator lag shows as a bias proportional to the descent rate)
RADAR_GATE_M = 0.3             # a radar sample agrees with the position's height above the roof this well
MAX_CONTACT_OFFSET_M = 1.5  # contact only counts over the roof (horizontal distance to its centre)


class NoFlightError(LookupError):
    pass


@dataclass(frozen=True, slots=True)
class LoggedPlan:
    """What the log keeps of a solved plan: its knots' positions (ENU, m)."""

    t0_s: float
    h_s: float
    position_m: np.ndarray


def _arr(rows: list[Any], n: int) -> np.ndarray:
    return np.asarray(rows, dtype=float).reshape(-1, n)


@dataclass
class Telemetry:
    """Arrays from the tlog, NED, time in s on the autopilot's boot time base."""

    pos_t: np.ndarray = field(default_factory=lambda: np.empty(0))
    pos: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    vel: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    att_t: np.ndarray = field(default_factory=lambda: np.empty(0))
    att: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    radar_t: np.ndarray = field(default_factory=lambda: np.empty(0))
    radar: np.ndarray = field(default_factory=lambda: np.empty(0))
    plat_t: np.ndarray = field(default_factory=lambda: np.empty(0))
    plat_pos: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    plat_vel: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    boot_offset_s: float = math.nan  # service clock = boot time + this
    messages: int = 0
    home: tuple[float, float, float] | None = None


def read_telemetry(path: Path, unix0_s: float, autopilot: tuple[int, int], platform_sysid: int) -> Telemetry:
    from companion.link.tlog import read_tlog

    pos, att, radar, ft = [], [], [], []
    home: tuple[float, float, float] | None = None
    offset = math.inf
    n = 0
    for ts, m in read_tlog(path):
        n += 1
        src = (m.get_srcSystem(), m.get_srcComponent())
        t = m.get_type()
        if src == autopilot:
            if t == "LOCAL_POSITION_NED":
                tb = m.time_boot_ms / 1000.0
                pos.append((tb, m.x, m.y, m.z, m.vx, m.vy, m.vz))
                offset = min(offset, (ts - unix0_s) - tb)
            elif t == "ATTITUDE":
                att.append((m.time_boot_ms / 1000.0, m.roll, m.pitch, m.yaw))
            elif t == "DISTANCE_SENSOR":
                d = m.current_distance / 100.0
                if m.min_distance / 100.0 <= d <= m.max_distance / 100.0:
                    radar.append((m.time_boot_ms / 1000.0, d))
            elif t == "HOME_POSITION" and home is None:
                home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
        elif src[0] == platform_sysid and t == "FOLLOW_TARGET":
            ft.append(
                (m.timestamp / 1000.0, m.lat / 1e7, m.lon / 1e7, float(m.alt), *[float(v) for v in m.vel])
            )
    tel = Telemetry(messages=n, home=home, boot_offset_s=offset if math.isfinite(offset) else math.nan)
    if pos:
        a = _arr(sorted(pos), 7)
        tel.pos_t, tel.pos, tel.vel = a[:, 0], a[:, 1:4], a[:, 4:7]
    if att:
        a = _arr(sorted(att), 4)
        tel.att_t, tel.att = a[:, 0], a[:, 1:4]
    if radar:
        a = _arr(sorted(radar), 2)
        tel.radar_t, tel.radar = a[:, 0], a[:, 1]
    if ft and home is not None:
        rows = []
        for tb, lat, lon, alt, vn, ve, vd in sorted(ft):
            p = geodetic_to_ned(lat, lon, alt, *home)
            if all(math.isfinite(c) for c in (*p, vn, ve, vd)):
                rows.append((tb, *p, vn, ve, vd))
        if rows:
            a = _arr(rows, 7)
            _, keep = np.unique(a[:, 0], return_index=True)
            a = a[keep]
            tel.plat_t, tel.plat_pos, tel.plat_vel = a[:, 0], a[:, 1:4], a[:, 4:7]
    return tel


def _interp3(t: float, ts: np.ndarray, ys: np.ndarray) -> np.ndarray:
    return np.array([np.interp(t, ts, ys[:, j]) for j in range(3)])


def _before(t: float, ts: np.ndarray) -> int:
    """Index of the last sample at or before ``t`` (0 if none)."""
    return max(0, int(np.searchsorted(ts, t, side="right")) - 1)


@dataclass
class FlightData:
    name: str
    jsonl_path: Path
    tlog_path: Path | None
    header: dict[str, Any]
    records: list[dict[str, Any]]
    tel: Telemetry
    history: list[Transition]
    log: GuidanceLog
    plan_max_accels: list[float]
    plan_max_jerks: list[float]
    detections: int
    end: dict[str, Any] | None
    land_t_s: float
    last_t_s: float
    touchdown_method: str = "none"
    _td: TouchdownState | None = None
    _td_done: bool = False

    # -- time bases
    def boot_to_clock(self, tb: float) -> float:
        return tb + self.tel.boot_offset_s

    def clock_to_boot(self, t: float) -> float:
        return t - self.tel.boot_offset_s

    # -- platform and vehicle at a boot time
    def platform_at(self, tb: float) -> tuple[np.ndarray, np.ndarray] | None:
        tel = self.tel
        if tel.plat_t.size == 0:
            return None
        if tel.plat_t[0] <= tb <= tel.plat_t[-1] and tel.plat_t.size >= 2:
            return _interp3(tb, tel.plat_t, tel.plat_pos), _interp3(tb, tel.plat_t, tel.plat_vel)
        i = 0 if tb < tel.plat_t[0] else tel.plat_t.size - 1  # extrapolate with its velocity
        return tel.plat_pos[i] + tel.plat_vel[i] * (tb - tel.plat_t[i]), tel.plat_vel[i].copy()

    def _mode_span_boot(self, mode: MissionMode) -> tuple[float, float] | None:
        start = next((tr.t_s for tr in reversed(self.history) if tr.mode is mode), None)
        if start is None or not math.isfinite(self.tel.boot_offset_s):
            return None
        after = [tr.t_s for tr in self.history if tr.t_s > start]
        end = after[0] + 5.0 if after else self.last_t_s
        return self.clock_to_boot(start), self.clock_to_boot(end)

    def _height_above_roof(self, tb: float) -> float:
        """The autopilot's height of the reference point above the roof (DGPS roof height), m."""
        pl = self.platform_at(tb)
        if pl is None:
            return math.nan
        return float(pl[0][2] - np.interp(tb, self.tel.pos_t, self.tel.pos[:, 2]))

    def _radar_heights(self, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
        """Radar samples in [lo, hi] as height above the roof (beam length * cos(tilt)), m."""
        tel = self.tel
        sel = (tel.radar_t >= lo) & (tel.radar_t <= hi)
        rt, rd = tel.radar_t[sel], tel.radar[sel].copy()
        if tel.att_t.size:
            roll = np.interp(rt, tel.att_t, tel.att[:, 0])
            pitch = np.interp(rt, tel.att_t, tel.att[:, 1])
            rd = rd * np.cos(roll) * np.cos(pitch)
        return rt, rd

    def _contact_time_boot(self) -> float | None:
        """First contact: the radar finds the vehicle on the roof; the instant itself comes from the 50 Hz
        position telemetry, its height bias removed with the radar's last second of descent (the 10 Hz
        radar alone, 1 cm resolution and noise, would put it tens of ms off at 0.5 m/s)."""
        span = self._mode_span_boot(MissionMode.LANDING)
        tel = self.tel
        if span is None or tel.pos_t.size < 2:
            return None
        gear = float(self.header.get("gear_height_m", 0.08))
        lo, hi = span
        rt, rh = self._radar_heights(lo, hi)
        on = [i for i in np.nonzero(rh <= gear + CONTACT_MARGIN_M)[0] if self._over_roof(float(rt[i]))]
        if on:
            t_on = float(rt[on[0]])
            w = (rt >= t_on - BIAS_WINDOW_S) & (rt < t_on) & (rh > gear + CONTACT_MARGIN_M)
            # the position's height above the roof minus the radar's, in the window (computed once)
            gap = np.array([self._height_above_roof(float(t)) - h for t, h in zip(rt[w], rh[w])])
            # only samples that see the roof (beside it the radar measures down to the ground; NaN: no
            # position then, also out)
            gap = gap[np.abs(gap) < RADAR_GATE_M]
            self.touchdown_method = "radar"
            if gap.size < 3:
                return t_on
            # the position's height bias, as the median gap to the radar over the last seconds of descent;
            # no lag is fitted: on a steady descent a lag and a bias are the same thing, and a fitted lag
            # wandered by up to 0.15 s in real-time runs (DISTANCE_SENSOR is stamped with its sample time)
            b = float(np.median(gap))
            self.touchdown_method = "position+radar"
            sel = (tel.pos_t >= t_on - FIT_WINDOW_S) & (tel.pos_t <= t_on + 0.3)
            ts = tel.pos_t[sel]
            hs = np.array([self._height_above_roof(float(t)) - b for t in ts])
            below = np.nonzero(hs <= gear)[0]
            if below.size == 0:
                return t_on
            k = int(below[0])
            if k == 0:
                return float(ts[0])
            t0, t1, h0, h1 = float(ts[k - 1]), float(ts[k]), float(hs[k - 1]), float(hs[k])
            return t0 + (h0 - gear) / (h0 - h1) * (t1 - t0) if h0 != h1 else t1
        # no radar: the vehicle's height above the roof (the autopilot's, biased by a few cm)
        sel = (tel.pos_t >= lo) & (tel.pos_t <= hi)
        for tb in tel.pos_t[sel]:
            if self._height_above_roof(float(tb)) <= gear and self._over_roof(float(tb)):
                self.touchdown_method = "position"
                return float(tb)
        return None

    def _over_roof(self, tb: float) -> bool:
        pl = self.platform_at(tb)
        if pl is None:
            return False
        p = _interp3(tb, self.tel.pos_t, self.tel.pos)
        return math.hypot(p[0] - pl[0][0], p[1] - pl[0][1]) <= MAX_CONTACT_OFFSET_M

    def touchdown(self) -> TouchdownState | None:
        """The vehicle relative to the roof centre at first contact, from the telemetry; None if none."""
        if self._td_done:
            return self._td
        self._td_done = True
        tb = self._contact_time_boot()
        tel = self.tel
        if tb is None:
            return None
        pl = self.platform_at(tb)
        if pl is None:
            return None
        p = _interp3(tb, tel.pos_t, tel.pos)
        i = _before(tb, tel.pos_t)  # velocity and attitude just before contact (not after it)
        v = tel.vel[i]
        j = _before(tb, tel.att_t) if tel.att_t.size else -1
        roll, pitch = (float(tel.att[j, 0]), float(tel.att[j, 1])) if j >= 0 else (math.nan, math.nan)
        rp = ned_to_enu(tuple(float(c) for c in (p - pl[0])))  # type: ignore[arg-type]
        rv = ned_to_enu(tuple(float(c) for c in (v - pl[1])))  # type: ignore[arg-type]
        self._td = TouchdownState(self.boot_to_clock(tb), rp, rv, roll, pitch)
        return self._td

    def initial_relative_state(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Vehicle gear relative to the roof at the land command (ENU), for the time-optimal bound."""
        tel = self.tel
        if tel.pos_t.size == 0 or not math.isfinite(tel.boot_offset_s):
            return None
        tb = max(self.clock_to_boot(self.land_t_s), float(tel.pos_t[0]))
        pl = self.platform_at(tb)
        if pl is None:
            return None
        i = _before(tb, tel.pos_t)
        rp: np.ndarray = np.array(ned_to_enu(tuple(float(c) for c in tel.pos[i] - pl[0])))  # type: ignore[arg-type]
        rp[2] -= float(self.header.get("gear_height_m", 0.08))
        rv: np.ndarray = np.array(ned_to_enu(tuple(float(c) for c in tel.vel[i] - pl[1])))  # type: ignore[arg-type]
        return rp, rv

    # -- summaries
    def telemetry_summary(self) -> dict[str, Any]:
        t = self.tel
        return {
            "tlog_messages": t.messages,
            "local_position": int(t.pos_t.size),
            "attitude": int(t.att_t.size),
            "distance_sensor": int(t.radar_t.size),
            "platform_fixes": int(t.plat_t.size),
            "home": list(t.home) if t.home else None,
        }

    def vision_summary(self) -> str | dict[str, Any]:
        cam = self.header.get("camera", "disabled")
        if cam == "disabled":
            return "disabled"
        return {"camera": cam, "marker_detections": self.detections}

    # -- the LandingRun-shaped view the figures draw
    def trace(self) -> list[TraceRow]:
        tel = self.tel
        if tel.pos_t.size == 0 or not math.isfinite(tel.boot_offset_s):
            return []
        rows = []
        modes = [(tr.t_s, tr.mode.name) for tr in self.history]
        for k, tb in enumerate(tel.pos_t):
            t = self.boot_to_clock(float(tb))
            pl = self.platform_at(float(tb))
            if tel.att_t.size:
                a = [float(np.interp(tb, tel.att_t, tel.att[:, j])) for j in range(3)]
            else:
                a = [math.nan] * 3
            mode = next((m for ts, m in reversed(modes) if ts <= t), "IDLE")
            pp, pv = (
                (ned_to_enu(tuple(pl[0])), ned_to_enu(tuple(pl[1])))
                if pl is not None
                else ((math.nan,) * 3, (math.nan,) * 3)
            )
            rows.append(
                TraceRow(
                    t,
                    ned_to_enu(tuple(tel.pos[k])),
                    ned_to_enu(tuple(tel.vel[k])),
                    math.degrees(a[0]),
                    math.degrees(a[1]),
                    math.degrees(a[2]),
                    pp,
                    pv,
                    mode,
                )
            )
        return rows

    def as_run(self) -> SimpleNamespace:
        h = self.header
        mpc = h.get("mpc", {})
        lim = h.get("limits", {})
        end = self.end or {}
        return SimpleNamespace(
            scenario=SimpleNamespace(name=f"{self.name} (companion logs)", limits=SimpleNamespace(**lim)),
            seed=None,
            trace=self.trace(),
            end_reason=end.get("outcome", "interrupted"),
            end_t_s=self.last_t_s,
            guidance=SimpleNamespace(
                log=self.log, history=self.history, config=SimpleNamespace(mpc=SimpleNamespace(**mpc))
            ),
        )


def _flight_files(log_dir: Path, flight: str | None) -> Path:
    if log_dir.is_file():
        return log_dir
    if not log_dir.is_dir():
        raise NoFlightError(f"{log_dir}: no such log directory")
    if flight:
        p = log_dir / (flight if flight.endswith(".jsonl") else f"{flight}.jsonl")
        if not p.is_file():
            raise NoFlightError(f"{p}: no such flight log")
        return p
    logs = sorted(log_dir.glob("flight-*.jsonl"))
    if not logs:
        raise NoFlightError(f"{log_dir}: no flight logs (flight-*.jsonl)")
    return logs[-1]


def load_flight(log_dir: str | Path, flight: str | None = None) -> FlightData:
    """Parse one flight (the newest in ``log_dir`` unless ``flight``) from its .jsonl and .tlog."""
    path = _flight_files(Path(log_dir), flight)
    recs = read_flight_log(path)
    if not recs or recs[0].get("k") != "header":
        raise NoFlightError(f"{path}: not a companion flight log (no header)")
    h = recs[0]
    name = str(h.get("flight", path.stem))
    tlog = path.with_name(str(h.get("tlog", f"{name}.tlog")))
    mav = h.get("mavlink", {})
    ap = tuple(mav.get("autopilot", (1, 1)))
    tel = (
        read_telemetry(
            tlog, float(h.get("unix0_s", 0.0)), (int(ap[0]), int(ap[1])), int(mav.get("platform_sysid", 200))
        )
        if tlog.is_file()
        else Telemetry()
    )
    log = GuidanceLog()
    history: list[Transition] = []
    acc, jerk = [], []
    det = 0
    end = None
    last_t = float(h.get("t", 0.0))
    for rec in recs[1:]:
        k = rec.get("k")
        t: Any = rec.get("t")
        if isinstance(t, (int, float)):
            last_t = max(last_t, float(t))
        if k == "mode":
            history.append(
                Transition(
                    MissionMode(rec["mode"]),
                    float(t),
                    Reason(rec["reason"]),
                    MissionMode(rec["from"]) if rec.get("from") else None,
                )
            )
        elif k == "plan":
            plan = None
            if rec.get("knots"):
                plan = LoggedPlan(
                    float(rec.get("t0", t)), float(rec["h_s"]), np.asarray(rec["knots"], dtype=float)
                )
                acc.append(float(rec.get("a_max") or 0.0))
                jerk.append(float(rec.get("j_max") or 0.0))
            nan = math.nan
            log.plans.append(
                PlanRecord(
                    float(t),
                    rec["status"],
                    float(rec.get("solve_s") or nan),
                    float(rec["h_s"]) if rec.get("h_s") is not None else nan,
                    float(rec["t_go_s"]) if rec.get("t_go_s") is not None else nan,
                    rec.get("mode", ""),
                    plan,  # type: ignore[arg-type]  # a LoggedPlan: the fields of a Plan that reports read
                )
            )
        elif k == "sp":
            log.setpoints.append(SetpointRecord(float(t), tuple(rec["p"]), tuple(rec["v"]), tuple(rec["a"]),
                                                bool(rec.get("fill")), bool(rec.get("vel"))))
        elif k == "est":
            log.platform_estimates.append((float(t), tuple(rec["p"]), tuple(rec["v"])))
        elif k == "upd":
            log.platform_updates_s.append(float(t))
        elif k == "event":
            log.events.append((float(t), str(rec.get("text", ""))))
        elif k == "det":
            det += 1
        elif k == "end":
            end = rec
    return FlightData(
        name=name,
        jsonl_path=path,
        tlog_path=tlog if tlog.is_file() else None,
        header=h,
        records=recs,
        tel=tel,
        history=history,
        log=log,
        plan_max_accels=acc,
        plan_max_jerks=jerk,
        detections=det,
        end=end,
        land_t_s=float(h.get("t", 0.0)),
        last_t_s=last_t,
    )
