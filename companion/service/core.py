"""The service's logic, clocked from outside: ``CompanionService.step(now_s)`` at the guidance loop rate.

No sockets, signals or clocks here: the link comes from a factory, commands arrive as ``Request`` values
(control socket) or as COMMAND_LONGs the link queued, time is an argument. ``companion.service.runner``
is the adapter that owns the wall clock, the control socket, systemd notification and signals.

Behaviour (what docs/operator.md promises):

* IDLE: the guidance only listens. ``land`` (CLI or MAV_CMD_NAV_LAND to our component) starts a flight:
  a fresh ``Guidance``, a new ``FLIGHT.tlog`` + ``FLIGHT.jsonl`` in the log directory.
* The flight ends in ENDING (touchdown) or ABORT; ``idle_after_s`` later, once the vehicle is out of
  OFFBOARD (or disarmed), the service is IDLE again and can be told to land again.
* ``hold`` (CLI or MAV_CMD_NAV_LOITER_UNLIM): the landing stops at once; the service streams the current
  position for as long as the vehicle is still in OFFBOARD and asks for AUTO.LOITER (PX4 Hold) until the
  autopilot reports it (or ``hold_confirm_timeout_s``: then PX4's own offboard-loss failsafe holds).
  The mission returns to IDLE ("hold_commanded"). ``abort`` (CLI or MAV_CMD_DO_GO_AROUND): the mission's
  ABORT (climb ``abort_climb_m`` and hold), then IDLE.
* Never in OFFBOARD without setpoints by our doing: SIGTERM runs the hold first; a service that starts
  (e.g. restarted after a crash) with the vehicle armed in OFFBOARD holds it instead of flying on; a
  restarted service never re-enters OFFBOARD until it is told to land.
* Link loss (no autopilot HEARTBEAT for ``heartbeat_timeout_s``): the transport is reopened every
  ``reconnect_interval_s``; a landing in progress has already aborted on its telemetry timeout.
* The ground station hears of it on the autopilot link: the guidance reports each mission-mode change as a
  STATUSTEXT and the mode in the HEARTBEAT (``companion.guidance.announce``); a hold adds "HOLD: why".
"""

from __future__ import annotations

import enum
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.appconfig import AppConfig
from companion.guidance import ABORT_LOITER_AFTER_S, Guidance, make_guidance
from companion.guidance.announce import hold_status
from companion.link.mavlink_link import IncomingCommand, MavlinkLink
from companion.link.tlog import TlogTransport
from companion.mission.modes import MissionMode
from companion.runloop import FlightEnd
from companion.service.flightlog import FlightLog
from companion.service.protocol import Request, error, ok
from companion.service.status import ServiceInfo, build_status

# MAVLink commands a ground station sends to the companion's component (target_component 191)
MAV_CMD_NAV_LAND = 21  # land on the platform
MAV_CMD_NAV_LOITER_UNLIM = 17  # hold
MAV_CMD_DO_GO_AROUND = 191  # abort the landing (climb and hold)
MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED = 0, 1, 2, 3
MAVLINK_COMMANDS = {MAV_CMD_NAV_LAND: "land", MAV_CMD_NAV_LOITER_UNLIM: "hold", MAV_CMD_DO_GO_AROUND: "abort"}

MODE_REQUEST_PERIOD_S = 0.5
ACTIVE = (MissionMode.BEGINNING, MissionMode.SEARCHING, MissionMode.LANDING)


class ServiceState(enum.Enum):
    IDLE = "idle"  # waiting for a land command
    FLYING = "flying"  # a landing (flight) is in progress
    HOLDING = "holding"  # putting the vehicle in AUTO.LOITER
    STOPPING = "stopping"  # SIGTERM: holding, then exit
    STOPPED = "stopped"


LinkFactory = Callable[[], tuple[MavlinkLink, TlogTransport | None]]
GuidanceFactory = Callable[[MavlinkLink, float], Guidance]


@dataclass
class HoldProcedure:
    """Ask for AUTO.LOITER until the autopilot reports it; while it is still in OFFBOARD, stream the
    vehicle's current position (zero velocity) so it is never in OFFBOARD without setpoints."""

    started_s: float
    timeout_s: float
    setpoint_period_s: float
    why: str
    _last_sp_s: float = -math.inf
    _last_req_s: float = -math.inf
    requests: int = 0

    def step(self, now_s: float, link: MavlinkLink) -> str | None:
        """None while in progress; 'confirmed' (AUTO.LOITER), 'disarmed' or 'timeout' when done."""
        s = link.snapshot
        if s.flight_mode == "AUTO.LOITER":
            return "confirmed"
        if not s.armed and math.isfinite(s.heartbeat_rx_s):
            return "disarmed"
        if now_s - self.started_s > self.timeout_s:
            return "timeout"
        if (
            s.flight_mode == "OFFBOARD"
            and now_s - self._last_sp_s >= self.setpoint_period_s
            and all(math.isfinite(c) for c in s.position_ned_m)
        ):
            self._last_sp_s = now_s
            link.send_setpoint(s.time_boot_ms, s.position_ned_m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        if now_s - self._last_req_s >= MODE_REQUEST_PERIOD_S:
            self._last_req_s = now_s
            self.requests += 1
            link.set_mode("AUTO.LOITER")
        return None


def flight_name(unix_s: float) -> str:
    """'flight-20250101-120000' (UTC) for a flight starting at ``unix_s``."""
    return "flight-" + time.strftime("%Y%m%d-%H%M%S", time.gmtime(unix_s))


class CompanionService:
    def __init__(
        self,
        config: AppConfig,
        link_factory: LinkFactory,
        *,
        guidance_factory: GuidanceFactory | None = None,
        gcs_factory: Callable[[], MavlinkLink] | None = None,
        log: Callable[[str], None] = print,
        unix0_s: float = 0.0,
        now_s: float = 0.0,
    ) -> None:
        self.config = config
        self._link_factory = link_factory
        self._guidance_factory: GuidanceFactory = guidance_factory or (
            lambda link, t: make_guidance(config.guidance, link, t)
        )
        self._gcs_factory = gcs_factory
        self._log = log
        self.unix0_s = unix0_s  # Unix time at service-clock 0 (tlog <-> guidance time)
        self.started_s = now_s
        self.state = ServiceState.IDLE
        self.link: MavlinkLink | None = None
        self.tlog: TlogTransport | None = None
        self.gcs: MavlinkLink | None = None
        self.guidance: Guidance | None = None
        self.flight: str | None = None
        self.flight_log: FlightLog | None = None
        self.flights: list[str] = []
        self.hold: HoldProcedure | None = None
        self.reason: str | None = None  # the service's own reason (hold_commanded, ...), else the fsm's
        self.reconnects = 0
        self.last_event: str | None = None
        self._connected_s = -math.inf
        self._last_connect_try_s = -math.inf
        self._link_up = False
        self._history_seen = 0
        self._stop_after_hold = False
        self._connect(now_s)
        if gcs_factory is not None:
            try:
                self.gcs = gcs_factory()
                self.event(now_s, f"ground-station endpoint open: {config.link.gcs_url}")
            except OSError as e:
                self.event(now_s, f"ground-station endpoint {config.link.gcs_url} failed: {e}")

    # ------------------------------------------------------------------ events
    def _replace_guidance(self, link: MavlinkLink, now_s: float) -> None:
        """A fresh Guidance for a new mission or link; the old one's planner thread is stopped."""
        old = getattr(self, "guidance", None)
        if old is not None:
            old.close()
        self.guidance = self._guidance_factory(link, now_s)

    def event(self, now_s: float, text: str) -> None:
        """One line per event to the log (journald) and into the flight log."""
        self.last_event = text
        self._log(text)
        if self.flight_log is not None:
            self.flight_log.event(now_s, text)

    # ------------------------------------------------------------------ link
    def _connect(self, now_s: float) -> None:
        self._last_connect_try_s = now_s
        try:
            link, tlog = self._link_factory()
        except OSError as e:
            self.event(now_s, f"autopilot link {self.config.link.autopilot_url}: cannot open ({e}); retrying")
            return
        old = self.link
        self.link, self.tlog = link, tlog
        self._connected_s = now_s
        if old is not None:
            try:
                old.transport.close()
            except OSError:
                pass
        if self.guidance is None:
            self._replace_guidance(link, now_s)
        else:
            self.guidance.link = link
        if self.flight is not None and tlog is not None:
            tlog.start(self.config.service.log_dir / f"{self.flight}.tlog")
        self.event(now_s, f"autopilot link {self.config.link.autopilot_url}: open, waiting for heartbeat")

    def link_up(self, now_s: float) -> bool:
        if self.link is None:
            return False
        hb = self.link.snapshot.heartbeat_rx_s
        return math.isfinite(hb) and now_s - hb <= self.config.link.heartbeat_timeout_s

    def _watch_link(self, now_s: float) -> None:
        up = self.link_up(now_s)
        lk = self.config.link
        if up and not self._link_up:
            s = self.link.snapshot if self.link is not None else None
            self.event(
                now_s,
                f"autopilot link up: mode {s.flight_mode if s else '?'}, "
                f"{'armed' if s and s.armed else 'disarmed'}",
            )
            if s is not None and s.armed and s.flight_mode == "OFFBOARD" and self.state is ServiceState.IDLE:
                # e.g. restarted after a crash within COM_OF_LOSS_T: nobody streams; hold, don't fly on
                self.start_hold(now_s, "vehicle in OFFBOARD without a landing (service restarted)")
        elif not up and self._link_up:
            self.event(now_s, f"autopilot link lost: no heartbeat for {lk.heartbeat_timeout_s:g} s")
        self._link_up = up
        if not up:
            last = self.link.snapshot.heartbeat_rx_s if self.link is not None else math.nan
            since = last if math.isfinite(last) and last > self._connected_s else self._connected_s
            if now_s - since > lk.heartbeat_timeout_s and now_s - self._last_connect_try_s >= max(
                lk.reconnect_interval_s, lk.heartbeat_timeout_s
            ):
                self.reconnects += 1
                self.event(now_s, f"reconnecting to the autopilot (attempt {self.reconnects})")
                self._connect(now_s)

    # ------------------------------------------------------------------ flights
    def _header(self, name: str, now_s: float) -> dict[str, Any]:
        c = self.config
        g = c.guidance
        return {
            "flight": name,
            "t": now_s,
            "unix0_s": self.unix0_s,
            "config_file": c.source,
            "config": c.raw,
            "tlog": f"{name}.tlog",
            "guidance": g.kind.value,
            "limits": {
                "horizontal_error_m": c.limits.horizontal_error_m,
                "horizontal_speed_m_s": c.limits.horizontal_speed_m_s,
                "attitude_deg": c.limits.attitude_deg,
                "vertical_speed_m_s": c.limits.vertical_speed_m_s,
            },
            "mpc": {
                "a_max_m_s2": g.mpc.a_max_m_s2,
                "j_max_m_s3": g.mpc.j_max_m_s3,
                "h_min_s": g.mpc.h_min_s,
                "h_max_s": g.mpc.h_max_s,
            },
            "gear_height_m": g.gear_height_m,
            "mavlink": {
                "autopilot": [c.link.autopilot_sysid, c.link.autopilot_compid],
                "companion": [c.link.autopilot_sysid, c.link.companion_compid],
                "platform_sysid": c.link.platform_sysid,
            },
            "camera": c.camera.source or "disabled",
            "pid": os.getpid(),
        }

    def _start_flight(self, now_s: float) -> None:
        assert self.link is not None
        name = flight_name(self.unix0_s + now_s)
        while name in self.flights:
            name += "b"
        self.flights.append(name)
        self.flight = name
        d = self.config.service.log_dir
        try:
            self.flight_log = FlightLog(d / f"{name}.jsonl", self._header(name, now_s))
        except OSError as e:
            self.flight_log = None
            self._log(f"flight log {d}: cannot write ({e}); flying without it")
        if self.tlog is not None:
            self.tlog.start(d / f"{name}.tlog")
        self._replace_guidance(self.link, now_s)
        self._history_seen = 0
        self.reason = None
        assert self.guidance is not None
        self.guidance.request_land()
        self.state = ServiceState.FLYING
        self.event(now_s, f"landing commanded: flight {name}, logs in {d}")

    def _end_flight(self, now_s: float, outcome: FlightEnd, reason: str = "") -> None:
        if self.guidance is not None and self.flight_log is not None:
            self.flight_log.sync(self.guidance, now_s)
        why = f" ({reason})" if reason else ""
        self.event(now_s, f"flight {self.flight} ended: {outcome.value}{why}")
        if self.flight_log is not None:
            self.flight_log.close(now_s, outcome.value, reason)
        if self.tlog is not None:
            self.tlog.stop()
        self.flight_log = None
        self.flight = None
        if self.link is not None:
            self._replace_guidance(self.link, now_s)  # IDLE: listening only
            self._history_seen = 0
        if self.state is ServiceState.FLYING:
            self.state = ServiceState.IDLE
        self.event(now_s, "mission idle: ready for a land command")

    def start_hold(self, now_s: float, why: str) -> None:
        """Stop any landing now (the guidance stops streaming) and hold the vehicle in AUTO.LOITER."""
        if self.link is None:
            return
        if self.guidance is not None and self.guidance.mode in (*ACTIVE, MissionMode.ABORT):
            if self.flight_log is not None:
                self.flight_log.sync(self.guidance, now_s)
            self._replace_guidance(self.link, now_s)
            self._history_seen = 0
        self.reason = "hold_commanded"
        self.hold = HoldProcedure(
            now_s,
            self.config.service.hold_confirm_timeout_s,
            1.0 / self.config.guidance.setpoint_rate_hz,
            why,
        )
        if self.state is not ServiceState.STOPPING:
            self.state = ServiceState.HOLDING
        self.event(now_s, f"hold: {why}; asking the autopilot for AUTO.LOITER")
        # the mission is left without a mode change of its own: tell the ground station (STATUSTEXT)
        self.link.report_mission(hold_status(why, commanded=why == "commanded"))

    def _step_hold(self, now_s: float) -> None:
        assert self.hold is not None and self.link is not None
        res = self.hold.step(now_s, self.link)
        if res is None:
            return
        s = self.link.snapshot
        if res == "timeout":
            self.event(
                now_s,
                f"hold not confirmed after {self.hold.timeout_s:g} s (autopilot mode "
                f"{s.flight_mode}); the autopilot's offboard-loss failsafe holds",
            )
        else:
            self.event(now_s, f"hold {res}: autopilot mode {s.flight_mode}")
        self.hold = None
        if self.flight is not None:
            self._end_flight(now_s, FlightEnd.HELD, res)
        if self.state is ServiceState.STOPPING:
            self.state = ServiceState.STOPPED
        else:
            self.state = ServiceState.IDLE

    # ------------------------------------------------------------------ commands
    def handle(self, req: Request, now_s: float) -> dict[str, Any]:
        """One operator command (control socket or MAVLink); returns the protocol response."""
        g = self.guidance
        mode = g.mode if g is not None else MissionMode.IDLE
        if req.command == "status":
            return ok(req, "status", self.status(now_s))
        if self.state in (ServiceState.STOPPING, ServiceState.STOPPED):
            return error(req.command, "the service is shutting down", req.id)
        if req.command == "land":
            if self.state is not ServiceState.IDLE or mode is not MissionMode.IDLE:
                return error(
                    req.command, f"cannot land now: service {self.state.value}, mission {mode.value}", req.id
                )
            if not self.link_up(now_s):
                return error(
                    req.command,
                    f"cannot land: no heartbeat from the autopilot ({self.config.link.autopilot_url})",
                    req.id,
                )
            self._start_flight(now_s)
            return ok(req, f"landing started (flight {self.flight})", self.status(now_s))
        if req.command == "abort":
            if g is None or mode not in ACTIVE:
                return error(req.command, f"nothing to abort: mission {mode.value}", req.id)
            g.request_abort()
            self.event(now_s, "abort commanded")
            return ok(req, f"abort requested (mission was {mode.value})", self.status(now_s))
        if req.command == "hold":
            if self.link is None or not self.link_up(now_s):
                return error(req.command, "cannot hold: no heartbeat from the autopilot", req.id)
            s = self.link.snapshot
            if self.hold is not None:
                return ok(req, "hold already in progress", self.status(now_s))
            if mode is MissionMode.ENDING:
                return ok(req, "landed (mission ending): nothing to hold", self.status(now_s))
            if self.flight is None and s.flight_mode == "AUTO.LOITER":
                return ok(req, "vehicle already in AUTO.LOITER", self.status(now_s))
            if self.flight is None and not s.armed:
                return ok(req, "vehicle disarmed: nothing to hold", self.status(now_s))
            self.start_hold(now_s, "commanded")
            return ok(req, "hold started: AUTO.LOITER requested", self.status(now_s))
        return error(req.command, f"unknown command {req.command!r}", req.id)

    def _mavlink_commands(self, now_s: float) -> None:
        for lk in (self.link, self.gcs):
            if lk is None:
                continue
            while lk.incoming_commands:
                c: IncomingCommand = lk.incoming_commands.popleft()
                name = MAVLINK_COMMANDS.get(c.command)
                if name is None:
                    lk.send_command_ack(c.command, MAV_RESULT_UNSUPPORTED, (c.source_sysid, c.source_compid))
                    continue
                self.event(
                    now_s,
                    f"MAVLink command {name} (MAV_CMD {c.command}) from {c.source_sysid}/{c.source_compid}",
                )
                resp = self.handle(Request(name), now_s)
                result = MAV_RESULT_ACCEPTED if resp["ok"] else MAV_RESULT_TEMPORARILY_REJECTED
                if not resp["ok"]:
                    self.event(now_s, f"MAVLink {name} refused: {resp['error']}")
                lk.send_command_ack(c.command, result, (c.source_sysid, c.source_compid))

    # ------------------------------------------------------------------ shutdown
    def request_shutdown(self, now_s: float) -> None:
        """SIGTERM: stop streaming cleanly; if the vehicle is (or may be) in OFFBOARD, hold it first."""
        if self.state is ServiceState.STOPPING:  # second signal: stop now
            self.state = ServiceState.STOPPED
            return
        s = self.link.snapshot if self.link is not None else None
        flying = self.guidance is not None and self.guidance.mode in (*ACTIVE, MissionMode.ABORT)
        in_offboard = s is not None and s.armed and s.flight_mode == "OFFBOARD" and self.link_up(now_s)
        self.event(now_s, "shutdown requested")
        if (flying or in_offboard or self.hold is not None) and self.link_up(now_s):
            self.state = ServiceState.STOPPING
            if self.hold is None:
                self.start_hold(now_s, "service stopping")
            return
        if self.flight is not None:
            self._end_flight(now_s, FlightEnd.INTERRUPTED, "service stopped")
        self.state = ServiceState.STOPPED

    @property
    def finished(self) -> bool:
        return self.state is ServiceState.STOPPED

    def close(self, now_s: float) -> None:
        if self.flight is not None:
            self._end_flight(now_s, FlightEnd.INTERRUPTED, "service stopped")
        if self.guidance is not None:
            self.guidance.close()
        for lk in (self.link, self.gcs):
            if lk is not None:
                try:
                    lk.transport.close()
                except OSError:
                    pass
        self.event(now_s, "service stopped")

    # ------------------------------------------------------------------ main step
    def step(self, now_s: float) -> None:
        self._watch_link(now_s)
        g = self.guidance
        if self.link is None or g is None:
            return
        g.step(now_s)  # polls the link (IDLE: listens only)
        if self.gcs is not None:
            # its HEARTBEAT tells the mission's state too; the texts go once, on the autopilot link (which
            # forwards them to the GCS: a ground station on both would see each twice)
            self.gcs.mission = self.link.mission
            self.gcs.poll(now_s)
        self._mavlink_commands(now_s)
        g = self.guidance
        assert g is not None
        for tr in g.history[self._history_seen :]:
            self.event(now_s, f"mission {tr.mode.value}: {tr.reason.value}")
        self._history_seen = len(g.fsm.history)
        if self.flight_log is not None:
            self.flight_log.sync(g, now_s)
        if self.hold is not None:
            self._step_hold(now_s)
            return
        if self.state is ServiceState.FLYING:
            self._flight_end_check(now_s, g)

    def _flight_end_check(self, now_s: float, g: Guidance) -> None:
        assert self.link is not None
        s = self.link.snapshot
        t_mode = g.fsm.time_in_mode_s(now_s)
        wait = self.config.service.idle_after_s
        up = self.link_up(now_s)
        if g.mode is MissionMode.ENDING:
            if t_mode >= wait and (not s.armed or not up or t_mode >= wait + 10.0):
                self._end_flight(now_s, FlightEnd.TOUCHDOWN)
        elif g.mode is MissionMode.ABORT:
            reason = g.history[-1].reason.value if g.history else ""
            if not up and t_mode >= wait:
                self._end_flight(now_s, FlightEnd.ABORTED, reason + ", link lost")
            elif s.flight_mode != "OFFBOARD" and t_mode >= wait:
                self._end_flight(now_s, FlightEnd.ABORTED, reason)
            elif t_mode >= ABORT_LOITER_AFTER_S + self.config.service.hold_confirm_timeout_s:
                self.start_hold(now_s, "abort: the vehicle is still in OFFBOARD")
        elif g.mode is MissionMode.IDLE and g.history:  # (a fresh flight is IDLE until its first step)
            self._end_flight(now_s, FlightEnd.RESET)

    # ------------------------------------------------------------------ status
    def status(self, now_s: float) -> dict[str, Any]:
        info = ServiceInfo(
            state=self.state.value,
            started_s=self.started_s,
            pid=os.getpid(),
            config=self.config.source,
            link_url=self.config.link.autopilot_url,
            link_connected=self.link_up(now_s),
            reconnects=self.reconnects,
            flight=self.flight,
            reason=self.reason if (self.guidance is None or self.guidance.mode is MissionMode.IDLE) else None,
            log_dir=str(self.config.service.log_dir),
            last_event=self.last_event,
        )
        return build_status(now_s, info, self.guidance, camera_enabled=self.config.camera.enabled)
