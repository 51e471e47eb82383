"""The companion service's configuration (``config/companion.toml``), validated once at load.

``load_app_config(path)`` checks the file against ``SCHEMA`` (``companion.common.configio``: an unknown key, a
wrong type or an out-of-range value is a ``ConfigError`` naming the file, the dotted key and what was
expected) and returns a frozen ``AppConfig``. The guidance tuning keys default to the dataclass defaults
of ``GuidanceConfig`` / ``MpcConfig`` / ``MissionConfig`` (what ``sitl fly`` flies), so a file that leaves
them out flies exactly the tuned configuration; ``AppConfig.guidance`` is the mapped ``GuidanceConfig``.
``[vehicle]`` describes what the vehicle can do and ``[limits] attitude_deg`` the touchdown's tilt limit:
the thresholds that depend on them are derived (``companion.guidance.vehicle_spec``), not keys; a file that
sets one of the former keys is refused, naming what it derives from.

Units are in the key names and in each field's ``unit``; ranges are the schema's ``lo``/``hi``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.common.configio import ConfigError, Field, Schema, load_toml, validate
from companion.common.lens import CameraIntrinsics
from companion.common.marker import PadSpec, load_marker
from companion.common.signing_key import SigningKeyError, load_key
from companion.guidance import GuidanceConfig, GuidanceKind
from companion.guidance.budget import BUDGET_SCHEMA, budget_config
from companion.guidance.vehicle_spec import (
    MIN_TOUCHDOWN_ATTITUDE_DEG,
    VehicleSpec,
    VehicleSpecError,
    speed_reserve_refused,
)
from companion.link.transport import LinkUrlError, parse_url
from companion.mission.modes import MissionModeError
from companion.mpc import MpcConfig

_G = GuidanceConfig()
_V = _G.vehicle
_M = _G.mpc
_MI = _G.mission
_TG = _G.touchdown_gate
_TF = _G.touchdown_flare

DEFAULT_SOCKET_NAME = "companion/control.sock"


def _mpc_field(name: str, kind: str, lo: float | None, hi: float | None, unit: str, doc: str) -> Field:
    return Field(kind, getattr(_M, name), lo=lo, hi=hi, unit=unit, doc=doc)


SCHEMA: Schema = {
    "link": {
        "autopilot_url": Field(
            "str",
            "udpin:127.0.0.1:14540",
            doc="MAVLink link to the autopilot: "
            "udpin:HOST:PORT (bind and answer whoever talks: PX4's onboard link) or "
            "udpout:HOST:PORT (send to a fixed address); loopback by default, a companion on "
            "Ethernet next to the autopilot sets udpin:0.0.0.0:14540 explicitly (and a signing key)",
        ),
        "signing_key_file": Field(
            "str",
            "",
            doc="MAVLink 2 signing key of the autopilot (and GCS) link: a file of 32 raw bytes or 64 hex "
            "characters, readable only by its owner (chmod 600); relative paths: to the config file; "
            "'' = signing off",
        ),
        "gcs_url": Field(
            "str",
            "",
            doc="optional second MAVLink endpoint where a ground station (or "
            "mavlink-router) can send COMMAND_LONG to the companion; '' disables it",
        ),
        "autopilot_sysid": Field("int", 1, lo=1, hi=255, doc="MAVLink system id of the autopilot"),
        "autopilot_compid": Field("int", 1, lo=1, hi=255, doc="MAVLink component id of the autopilot"),
        "companion_compid": Field(
            "int", 191, lo=1, hi=255, doc="our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)"
        ),
        "platform_sysid": Field(
            "int", 200, lo=1, hi=255, doc="system id of the platform's radio (FOLLOW_TARGET with its DGPS)"
        ),
        "heartbeat_timeout_s": Field(
            "float",
            3.0,
            lo=0.5,
            hi=60.0,
            unit="s",
            doc="no autopilot heartbeat for this long: link lost, reconnect",
        ),
        "reconnect_interval_s": Field(
            "float", 1.0, lo=0.1, hi=60.0, unit="s", doc="pause between reconnect attempts"
        ),
    },
    "camera": {
        "source": Field(
            "str",
            "",
            doc="'' disables vision (DGPS only); else a device index ('0'), a "
            "V4L2 device or video file path, an rtsp://, http(s)://, udp:// or sitl:// URL",
        ),
        "width_px": Field("int", 640, lo=16, hi=8192, unit="px", doc="image width"),
        "height_px": Field("int", 480, lo=16, hi=8192, unit="px", doc="image height"),
        "hfov_deg": Field("float", 60.0, lo=1.0, hi=179.0, unit="deg",
                          doc="horizontal field of view of an ideal pinhole (not used with "
                              "calibration_file)"),
        "calibration_file": Field(
            "str",
            "",
            doc="camera calibration: OpenCV FileStorage YAML (camera_matrix, distortion_coefficients, "
            "image_width, image_height) or ROS camera_info YAML; replaces hfov_deg (detections are "
            "undistorted with it); its image size must be width_px x height_px; relative paths: to the "
            "config file; '' = an ideal pinhole of hfov_deg",
        ),
        "latency_s": Field("float", 0.0, lo=0.0, hi=1.0, unit="s", doc="exposure-to-delivery latency"),
        "stall_periods": Field(
            "float", 5.0, lo=1.0, hi=100.0, doc="no frame for this many frame periods: capture STALLED"
        ),
    },
    "vision": {
        "marker_file": Field(
            "str",
            "",
            doc="the landing pad's design file, the detector follows its kind: rings (config/marker.toml) "
            "or apriltag (config/marker_apriltag.toml); relative paths: to the config file; '' = the "
            "shipped config/marker.toml",
        ),
    },
    "gimbal": {
        "pitch_min_deg": Field(
            "float", -90.0, lo=-90.0, hi=0.0, unit="deg", doc="lowest pitch command (negative = down)"
        ),
        "pitch_max_deg": Field("float", 20.0, lo=-89.0, hi=90.0, unit="deg", doc="highest pitch command"),
        "max_rate_deg_s": Field(
            "float", 180.0, lo=1.0, hi=1000.0, unit="deg/s", doc="slew limit of the pointing command"
        ),
    },
    "vehicle": {   # what the vehicle can do; every vehicle-dependent guidance threshold derives from it
        "mass_kg": Field("float", _V.mass_kg, lo=0.05, hi=50.0, unit="kg",
                         doc="the vehicle's mass (the drag's deceleration, the wind's tilt)"),
        "drag_coefficient_n_s2_m2": Field("vec3", _V.drag_coefficient_n_s2_m2, lo=0.0, hi=5.0,
                                          unit="N s^2/m^2",
                                          doc="quadratic drag per body axis (x forward, y right, z down), "
                                              "F = -c u |u| on the air speed u; x + y > 0"),
        "max_tilt_deg": Field("float", _V.max_tilt_deg, lo=5.0, hi=60.0, unit="deg",
                              doc="the autopilot's tilt limit (PX4 MPC_TILTMAX_AIR)"),
        "max_speed_m_s": Field("float", _V.max_speed_m_s, lo=1.0, hi=40.0, unit="m/s",
                               doc="the autopilot's horizontal speed limit (PX4 MPC_XY_VEL_MAX): no plan is "
                                   "faster, a platform as fast is not chased"),
    },
    "guidance": {
        "kind": Field("str", _G.kind.value, choices=tuple(k.value for k in GuidanceKind),
                      doc="mpc: variable sampling time (the paper); mpc_fixed_h; baseline"),
        "loop_rate_hz": Field("float", _G.loop_rate_hz, lo=20.0, hi=1000.0, unit="Hz",
                              doc="guidance step rate"),
        "setpoint_rate_hz": Field("float", _G.setpoint_rate_hz, lo=20.0, hi=200.0, unit="Hz",
                                  doc="SET_POSITION_TARGET_LOCAL_NED rate (PX4 needs > 2 Hz)"),
        "takeoff_altitude_m": Field("float", _G.takeoff_altitude_m, lo=1.0, hi=100.0, unit="m",
                                    doc="ground start: AUTO.TAKEOFF to this height above home"),
        "abort_climb_m": Field("float", _G.abort_climb_m, lo=0.0, hi=50.0, unit="m",
                               doc="ABORT climbs this much above the current altitude and holds"),
        "max_setpoint_speed_factor": Field("float", _G.max_setpoint_speed_factor, lo=1.0, hi=5.0,
                                           doc="a setpoint faster than this times vehicle.max_speed_m_s "
                                               "is not sent"),
        "max_setpoint_accel_factor": Field("float", _G.max_setpoint_accel_factor, lo=1.0, hi=5.0,
                                           doc="a setpoint asking for more than this times g tan("
                                               "vehicle.max_tilt_deg) on an axis is not sent"),
        "speed_reserve_accel_m_s2": Field("float", _G.speed_reserve_accel_m_s2, lo=0.0, hi=20.0, unit="m/s^2",
                                          doc="horizontal acceleration the tilt limit must still leave "
                                              "beyond the drag at the plans' top speed (lowers it below "
                                              "vehicle.max_speed_m_s; 0 = plans up to it)"),
        "touchdown_max_offset_m": Field("float", _G.touchdown_max_offset_m, lo=0.05, hi=10.0, unit="m",
                                        doc="the autopilot's 'landed' counts only this close to the "
                                            "platform"),
        "gear_height_m": Field("float", _G.gear_height_m, lo=0.0, hi=2.0, unit="m",
                               doc="vehicle reference point above the bottom of its landing gear"),
    },
    "mpc": {
        "horizon_steps": _mpc_field("horizon_steps", "int", 4, 200, "", "N, sampling intervals"),
        "a_max_m_s2": _mpc_field("a_max_m_s2", "float", 0.1, 50.0, "m/s^2", "per-axis acceleration limit"),
        "j_max_m_s3": _mpc_field("j_max_m_s3", "float", 0.1, 500.0, "m/s^3", "per-axis jerk limit"),
        "h_min_s": _mpc_field("h_min_s", "float", 0.001, 1.0, "s", "smallest sampling time"),
        "h_max_s": _mpc_field("h_max_s", "float", 0.01, 2.0, "s", "largest sampling time (> h_min_s)"),
        "far_h_max_s": _mpc_field("far_h_max_s", "float", 0.01, 10.0, "s",
                                  "largest sampling time of the last-resort ladder (>= h_max_s): the longest "
                                  "touchdown planned is N far_h_max_s"),
        "rendezvous_max_s": _mpc_field("rendezvous_max_s", "float", 1.0, 600.0, "s",
                                       "a platform whose time-optimal touchdown is later than this (or than "
                                       "N far_h_max_s) is unreachable: ABORT platform_unreachable"),
        "q_a_1_m2": _mpc_field("q_a_1_m2", "vec3", 0.0, 1e6, "1/m^2", "Q_A (eq. 11) relative position"),
        "w_a_1_s2": _mpc_field("w_a_1_s2", "float", 0.0, 1e6, "1/s^2",
                               "W_A: weight of T_A^2 against the plan's effort (time_criterion); larger "
                               "lands sooner, harder"),
        "time_criterion": Field("str", _M.time_criterion, choices=("effort", "paper"),
                                doc="how T_A is chosen: effort = W_A T_A^2 + the plan's mean (a / a_max)^2; "
                                    "paper = eq. 11's J(T_A) + W_A T_A^2 (W_A inert when J grows with T_A)"),
        "track_frame_candidates": Field(
            "str", _M.track_frame_candidates, choices=("fallback", "all"),
            doc="the too-fast T_A candidates solved again in the platform's track frame: fallback = only "
                "when nothing else is feasible (eq. 14's boxes turned); all = every one (boxes inside the "
                "discs)"),
        "terminal_acceleration_free": Field(
            "bool", _M.terminal_acceleration_free,
            doc="leave SEARCHING's terminal acceleration free (true) or pin it to the platform's as LANDING "
                "does (false: the approach commits to a touchdown the landing can fly)"),
        "solver": Field("str", _M.solver, choices=("daqp", "osqp"),
                        doc="the variable-h QPs' solver: daqp (dual active set on the condensed QP) or osqp "
                            "(ADMM, sparse); the fixed-h baseline always runs osqp"),
        "q_l_pos_1_m2": _mpc_field("q_l_pos_1_m2", "vec3", 0.0, 1e6, "1/m^2", "Q_L (eq. 13) position"),
        "q_l_vel_s2_m2": _mpc_field("q_l_vel_s2_m2", "vec3", 0.0, 1e6, "s^2/m^2", "Q_L (eq. 13) velocity"),
        "r_l_s6_m2": _mpc_field("r_l_s6_m2", "vec3", 1e-9, 1e6, "s^6/m^2", "R_L (eq. 13) jerk"),
        "w_l_s4_m2": _mpc_field(
            "w_l_s4_m2", "vec2", 0.0, 1e6, "s^4/m^2", "W_L (eq. 13) terminal horizontal acceleration"
        ),
        "touchdown_vertical_speed_m_s": _mpc_field(
            "touchdown_vertical_speed_m_s",
            "float",
            0.0,
            2.0,
            "m/s",
            "terminal relative vertical speed, downward",
        ),
    },
    "touchdown_gate": {
        "enabled": Field("bool", _TG.enabled,
                         doc="hold above the roof until the touchdown can meet its limits"),
        "always_hold": Field("bool", _TG.always_hold,
                             doc="every landing through the hold and its steady descent (more landings "
                                 "within the tilt limit in wind, slower)"),
        "commit_t_go_s": Field("float", _TG.commit_t_go_s, lo=0.5, hi=10.0, unit="s",
                               doc="decide (descend or hold) this long before the planned touchdown"),
        "hold_height_m": Field("float", _TG.hold_height_m, lo=0.3, hi=10.0, unit="m",
                               doc="hold this far above the touchdown point"),
        "max_platform_accel_m_s2": Field("float", _TG.max_platform_accel_m_s2, lo=0.05, hi=10.0, unit="m/s^2",
                                         doc="platform acceleration (predicted) allowed at touchdown"),
        "balk_accel_m_s2": Field("float", _TG.balk_accel_m_s2, lo=0.05, hi=10.0, unit="m/s^2",
                                 doc="after committing, a platform turning harder than this: back to the "
                                     "hold (>= max_platform_accel_m_s2)"),
        "max_hold_s": Field("float", _TG.max_hold_s, lo=0.0, hi=600.0, unit="s",
                            doc="after this, descend whatever the tilt (a steady wind), never in a turn"),
        "give_up_s": Field("float", _TG.give_up_s, lo=0.1, hi=3600.0, unit="s",
                           doc="no calm moment in this long: ABORT (> max_hold_s)"),
        "descent_speed_m_s": Field("float", _TG.descent_speed_m_s, lo=0.05, hi=5.0, unit="m/s",
                                   doc="descent speed from the hold (ends at the touchdown speed)"),
        "descent_accel_m_s2": Field("float", _TG.descent_accel_m_s2, lo=0.05, hi=10.0, unit="m/s^2",
                                    doc="descent acceleration from the hold"),
        "recent_turn_s": Field("float", _TG.recent_turn_s, lo=0.0, hi=30.0, unit="s",
                               doc="at the commit, hold when the platform turned within this long (0: off)"),
        "turn_confirm_s": Field("float", _TG.turn_confirm_s, lo=0.0, hi=5.0, unit="s",
                                doc="a turn: the platform's acceleration above max_platform_accel_m_s2 this "
                                    "long without a break (a shorter spike is the filter's noise)"),
        "max_offset_m": Field("float", _TG.max_offset_m, lo=0.01, hi=2.0, unit="m",
                              doc="holding, descend only within this horizontal distance of the roof centre"),
        "max_relative_speed_m_s": Field("float", _TG.max_relative_speed_m_s, lo=0.01, hi=5.0, unit="m/s",
                                        doc="holding, descend only below this horizontal speed relative to "
                                            "the roof"),
    },
    "touchdown_flare": {
        "enabled": Field("bool", _TF.enabled,
                         doc="cap the thrust tilt for the last fraction of a second before contact (a level "
                             "touchdown in wind; the drag slows the vehicle a little relative to the roof)"),
        "duration_s": Field("float", _TF.duration_s, lo=0.1, hi=1.5, unit="s",
                            doc="start the flare at this predicted time to contact"),
        "max_height_m": Field("float", _TF.max_height_m, lo=0.05, hi=3.0, unit="m",
                              doc="and only this close above the touchdown point"),
        "max_deficit_m_s2": Field("float", _TF.max_deficit_m_s2, lo=0.0, hi=3.0, unit="m/s^2",
                                  doc="largest horizontal acceleration given up to the drag (bounds the "
                                      "relative speed and offset at contact)"),
        "min_descent_speed_m_s": Field("float", _TF.min_descent_speed_m_s, lo=0.01, hi=2.0, unit="m/s",
                                       doc="floor of the descent speed in the time-to-contact estimate"),
        "observer_time_constant_s": Field("float", _TF.observer_time_constant_s, lo=0.02, hi=5.0, unit="s",
                                          doc="low-pass time constant of the drag/wind estimate"),
        "max_sample_gap_s": Field("float", _TF.max_sample_gap_s, lo=0.01, hi=1.0, unit="s",
                                  doc="velocity samples further apart restart the drag estimate"),
    },
    "mission": {
        "landing_start_distance_m": Field("float", _MI.landing_start_distance_m, lo=0.1, hi=1000.0, unit="m",
                                          doc="DGPS only: SEARCHING -> LANDING within this"),
        "landing_exit_distance_m": Field("float", _MI.landing_exit_distance_m, lo=0.1, hi=2000.0, unit="m",
                                         doc="DGPS only: LANDING -> SEARCHING beyond this (>= start)"),
        "marker_loss_s": Field("float", _MI.marker_loss_s, lo=0.01, hi=60.0, unit="s",
                               doc="vision: LANDING -> SEARCHING when the marker is unseen this long"),
        "platform_timeout_s": Field("float", _MI.platform_timeout_s, lo=0.01, hi=60.0, unit="s",
                                    doc="no platform state this long: ABORT"),
        "telemetry_timeout_s": Field("float", _MI.telemetry_timeout_s, lo=0.01, hi=60.0, unit="s",
                                     doc="no autopilot telemetry this long: ABORT"),
        "max_planner_failures": Field("int", _MI.max_planner_failures, lo=1, hi=1000,
                                      doc="consecutive planner failures that abort"),
        "beginning_timeout_s": Field("float", _MI.beginning_timeout_s, lo=0.1, hi=600.0, unit="s",
                                     doc="arming/takeoff/OFFBOARD must finish within this"),
        "mission_timeout_s": Field("float", _MI.mission_timeout_s, lo=1.0, hi=7200.0, unit="s",
                                   doc="the whole landing must finish within this"),
        "touchdown_max_height_m": Field("float", _MI.touchdown_max_height_m, lo=0.01, hi=10.0, unit="m",
                                        doc="a touchdown is accepted only this low above the roof"),
    },
    "budget": BUDGET_SCHEMA,
    "limits": {
        "horizontal_error_m": Field(
            "float", 0.15, lo=0.0, hi=10.0, unit="m", doc="report: touchdown horizontal error limit"
        ),
        "horizontal_speed_m_s": Field(
            "float", 0.3, lo=0.0, hi=10.0, unit="m/s", doc="report: touchdown horizontal relative speed limit"
        ),
        "attitude_deg": Field(
            "float", _G.touchdown_attitude_deg, lo=MIN_TOUCHDOWN_ATTITUDE_DEG, hi=90.0, unit="deg",
            doc="report: touchdown roll and pitch limit; the touchdown gate's, the flare's and the missed "
                "approach's tilts derive from it (docs/guidance.md#the-vehicle)"),
        "vertical_speed_m_s": Field(
            "float", 1.0, lo=0.0, hi=10.0, unit="m/s", doc="report: touchdown vertical relative speed limit"
        ),
    },
    "service": {
        "control_socket": Field(
            "str",
            "",
            doc="Unix socket of the mission CLI; '' = "
            "$RUNTIME_DIRECTORY/control.sock, else $XDG_RUNTIME_DIR/companion/"
            "control.sock, else /run/companion/control.sock, else /tmp/companion-$UID/",
        ),
        "socket_mode": Field(
            "int", 0o600, lo=0, hi=0o777, doc="permissions of the control socket (0o600: owner only)"
        ),
        "log_dir": Field(
            "str",
            "/var/log/companion",
            doc="flight logs (.tlog + .jsonl per flight); relative paths: to the config file",
        ),
        "idle_after_s": Field(
            "float",
            3.0,
            lo=0.0,
            hi=600.0,
            unit="s",
            doc="after ENDING/ABORT the service returns to IDLE after this",
        ),
        "hold_confirm_timeout_s": Field(
            "float",
            3.0,
            lo=0.1,
            hi=60.0,
            unit="s",
            doc="hold/shutdown: give up waiting for AUTO.LOITER after this",
        ),
        "watchdog_period_s": Field(
            "float",
            1.0,
            lo=0.05,
            hi=60.0,
            unit="s",
            doc="WATCHDOG=1 period to systemd (keep below WatchdogSec/2)",
        ),
    },
}


@dataclass(frozen=True, slots=True)
class LinkSettings:
    """signing_key: the 32-byte secret read from ``signing_key_file`` at load (None: signing off)."""

    autopilot_url: str
    gcs_url: str
    autopilot_sysid: int
    autopilot_compid: int
    companion_compid: int
    platform_sysid: int
    heartbeat_timeout_s: float
    reconnect_interval_s: float
    signing_key_file: Path | None = None
    signing_key: bytes | None = dataclasses.field(default=None, repr=False)


@dataclass(frozen=True, slots=True)
class CameraSettings:
    """source '' = vision disabled. calibration: the model read from ``calibration_file`` at load (None:
    the ideal pinhole of ``hfov_deg``)."""

    source: str
    width_px: int
    height_px: int
    hfov_deg: float
    latency_s: float
    stall_periods: float
    calibration_file: Path | None = None
    calibration: CameraIntrinsics | None = None

    @property
    def enabled(self) -> bool:
        return bool(self.source.strip())

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The camera model the vision uses: the calibration, else the pinhole of ``hfov_deg``."""
        if self.calibration is not None:
            return self.calibration
        return CameraIntrinsics.from_hfov(self.width_px, self.height_px, math.radians(self.hfov_deg))

    def describe_intrinsics(self) -> str:
        """Which camera model, in one line (``companion config check``)."""
        from companion.camera.calibration import describe

        if self.calibration is not None:
            return f"calibration {self.calibration_file} ({describe(self.calibration)}; hfov_deg not used)"
        return f"pinhole of hfov_deg {self.hfov_deg:g} ({describe(self.intrinsics)})"


def _camera(file: str, base: Path, cam: dict[str, Any]) -> CameraSettings:
    """``[camera]`` with its calibration file read and checked against width_px x height_px."""
    from companion.camera.calibration import load_calibration

    name = cam.pop("calibration_file").strip()
    if not name:
        return CameraSettings(**cam)
    path = Path(os.path.expandvars(os.path.expanduser(name)))
    if not path.is_absolute():
        path = base / path
    try:
        model = load_calibration(path)
    except ConfigError as e:
        raise ConfigError(file, "camera.calibration_file", "a valid camera calibration file",
                          f"{e.file}: key '{e.key}': expected {e.expected}"
                          + (f", got {e.got!r}" if e.got is not None else "")) from None
    if (model.width_px, model.height_px) != (cam["width_px"], cam["height_px"]):
        raise ConfigError(file, "camera.calibration_file",
                          f"a calibration of the {cam['width_px']}x{cam['height_px']} image of "
                          "camera.width_px x camera.height_px",
                          f"{path}: image_width {model.width_px}, image_height {model.height_px}")
    return CameraSettings(**cam, calibration_file=path, calibration=model)


@dataclass(frozen=True, slots=True)
class VisionSettings:
    """marker_file: the pad's design file (None: the shipped rings marker); marker: it, loaded at load."""

    marker_file: Path | None
    marker: PadSpec


@dataclass(frozen=True, slots=True)
class GimbalSettings:
    pitch_min_deg: float
    pitch_max_deg: float
    max_rate_deg_s: float


@dataclass(frozen=True, slots=True)
class TouchdownLimitsSettings:
    horizontal_error_m: float
    horizontal_speed_m_s: float
    attitude_deg: float
    vertical_speed_m_s: float


@dataclass(frozen=True, slots=True)
class ServiceSettings:
    control_socket: Path
    socket_mode: int
    log_dir: Path
    idle_after_s: float
    hold_confirm_timeout_s: float
    watchdog_period_s: float


@dataclass(frozen=True, slots=True)
class AppConfig:
    """The validated file: ``guidance`` is what ``Guidance`` flies."""

    source: str
    link: LinkSettings
    camera: CameraSettings
    vision: VisionSettings
    gimbal: GimbalSettings
    limits: TouchdownLimitsSettings
    service: ServiceSettings
    guidance: GuidanceConfig
    raw: dict[str, Any] = dataclasses.field(compare=False, repr=False, default_factory=dict)


def default_socket_path(env: dict[str, str] | None = None) -> Path:
    """Where the control socket lives when the config leaves it empty (systemd's RuntimeDirectory first)."""
    e = os.environ if env is None else env
    if e.get("RUNTIME_DIRECTORY"):
        return Path(e["RUNTIME_DIRECTORY"].split(":")[0]) / "control.sock"
    if e.get("XDG_RUNTIME_DIR"):
        return Path(e["XDG_RUNTIME_DIR"]) / DEFAULT_SOCKET_NAME
    run = Path("/run/companion")
    if run.is_dir() and os.access(run, os.W_OK):
        return run / "control.sock"
    return Path(f"/tmp/companion-{os.getuid()}") / "control.sock"


# keys that became derived (issue 16): a file that still sets one is told where it comes from now
_DERIVED = {
    "guidance.vehicle_ballistic_coefficient_kg_m2": "vehicle.mass_kg and vehicle.drag_coefficient_n_s2_m2",
    "guidance.max_setpoint_speed_m_s": "vehicle.max_speed_m_s (times guidance.max_setpoint_speed_factor)",
    "guidance.max_setpoint_accel_m_s2": "vehicle.max_tilt_deg (times guidance.max_setpoint_accel_factor)",
    "guidance.max_vehicle_speed_m_s": "vehicle.max_speed_m_s",
    "mpc.max_speed_m_s": "vehicle.max_speed_m_s",
    **{f"touchdown_gate.{k}": "limits.attitude_deg"
       for k in ("max_tilt_deg", "flared_max_tilt_deg", "timeout_max_tilt_deg", "hold_in_wind_deg")},
    "touchdown_flare.max_tilt_deg": "limits.attitude_deg",
}


def _refuse_derived(file: str, data: dict[str, Any]) -> None:
    for key, source in _DERIVED.items():
        table, name = key.split(".")
        if isinstance(data.get(table), dict) and name in data[table]:
            raise ConfigError(file, key, f"no such key: it is derived from {source} "
                              "(docs/guidance.md#the-vehicle)", data[table][name])


def _vehicle(file: str, v: dict[str, Any]) -> VehicleSpec:
    try:
        return VehicleSpec(**v)
    except VehicleSpecError as e:      # the per-key ranges are the schema's: the cross-field rule is left
        raise ConfigError(file, "vehicle.drag_coefficient_n_s2_m2", "x + y > 0 (a horizontal drag)",
                          str(e)) from None


def _guidance(file: str, v: dict[str, Any]) -> GuidanceConfig:
    g, m, mi, tg = v["guidance"], v["mpc"], v["mission"], v["touchdown_gate"]
    flare = dataclasses.replace(_TF, **v["touchdown_flare"])
    if m["h_min_s"] >= m["h_max_s"]:
        raise ConfigError(file, "mpc.h_max_s", f"a number > mpc.h_min_s ({m['h_min_s']:g}) s", m["h_max_s"])
    if m["far_h_max_s"] < m["h_max_s"]:
        raise ConfigError(file, "mpc.far_h_max_s", f"a number >= mpc.h_max_s ({m['h_max_s']:g}) s",
                          m["far_h_max_s"])
    if sum(m["q_a_1_m2"]) <= 0:
        raise ConfigError(file, "mpc.q_a_1_m2", "an array of 3 numbers >= 0, not all 0", m["q_a_1_m2"])
    if mi["landing_exit_distance_m"] < mi["landing_start_distance_m"]:
        raise ConfigError(
            file,
            "mission.landing_exit_distance_m",
            f"a number >= mission.landing_start_distance_m ({mi['landing_start_distance_m']:g}) m",
            mi["landing_exit_distance_m"],
        )
    try:
        gate = dataclasses.replace(_TG, **tg)
    except ValueError as e:   # give_up_s > max_hold_s, balk >= max accel: the dataclass's own rules
        raise ConfigError(file, "touchdown_gate", "a consistent table", str(e)) from None
    try:
        mpc = dataclasses.replace(_M, **m)
        mission = dataclasses.replace(_MI, use_vision=bool(v["camera"]["source"].strip()), **mi)
    except (ValueError, MissionModeError) as e:  # a cross-field rule of the dataclasses themselves
        raise ConfigError(
            file, "mpc" if "Mpc" in type(e).__name__ else "mission", "a consistent table", str(e)
        ) from None
    vehicle = _vehicle(file, v["vehicle"])
    why = speed_reserve_refused(vehicle, g["speed_reserve_accel_m_s2"])
    if why is not None:
        raise ConfigError(file, "guidance.speed_reserve_accel_m_s2", why, g["speed_reserve_accel_m_s2"])
    return dataclasses.replace(_G, kind=GuidanceKind(g.pop("kind")), mpc=mpc, mission=mission,
                               touchdown_gate=gate, touchdown_flare=flare, budget=budget_config(v["budget"]),
                               vehicle=vehicle, touchdown_attitude_deg=v["limits"]["attitude_deg"], **g)


def _vision(file: str, v: dict[str, Any], base: Path) -> VisionSettings:
    """The [vision] table: the marker file resolved (relative: to the config file) and loaded now, so a
    missing or malformed pad design stops the service at load (its errors name the marker file)."""
    name = v["marker_file"].strip()
    if not name:
        return VisionSettings(None, load_marker())
    p = Path(os.path.expandvars(os.path.expanduser(name)))
    if not p.is_absolute():
        p = base / p
    if not p.is_file():
        raise ConfigError(file, "vision.marker_file", "an existing marker design file", str(p))
    return VisionSettings(p, load_marker(p))


def parse_app_config(data: dict[str, Any], file: str) -> AppConfig:
    """Validate parsed TOML ``data`` (from ``file``, for messages and relative paths)."""
    _refuse_derived(file, data)
    v = validate(data, SCHEMA, file)
    lk = v["link"]
    for url_key in ("autopilot_url", "gcs_url"):
        if url_key == "gcs_url" and not lk[url_key].strip():
            continue
        try:
            parse_url(lk[url_key])
        except LinkUrlError:
            raise ConfigError(
                file, f"link.{url_key}", "a MAVLink URL udpin:HOST:PORT or udpout:HOST:PORT", lk[url_key]
            ) from None
    base = Path(file).resolve().parent if file and not file.startswith("<") else Path.cwd()
    key_file: Path | None = None
    key: bytes | None = None
    if lk["signing_key_file"].strip():
        key_file = Path(os.path.expandvars(os.path.expanduser(lk["signing_key_file"].strip())))
        if not key_file.is_absolute():
            key_file = base / key_file
        try:
            key = load_key(key_file)
        except SigningKeyError as e:
            raise ConfigError(file, "link.signing_key_file", e.expected, f"{e.file}: {e.got}") from None
    gm = v["gimbal"]
    if gm["pitch_min_deg"] >= gm["pitch_max_deg"]:
        raise ConfigError(
            file,
            "gimbal.pitch_max_deg",
            f"a number > gimbal.pitch_min_deg ({gm['pitch_min_deg']:g}) deg",
            gm["pitch_max_deg"],
        )
    sv = v["service"]
    sock = Path(os.path.expandvars(sv["control_socket"])) if sv["control_socket"] else default_socket_path()
    log_dir = Path(os.path.expandvars(os.path.expanduser(sv["log_dir"])))
    if not log_dir.is_absolute():
        log_dir = base / log_dir
    if not sock.is_absolute():
        sock = base / sock
    if not math.isfinite(sv["idle_after_s"]):  # validate() already checks; keeps mypy honest
        raise ConfigError(file, "service.idle_after_s", "a finite number")
    return AppConfig(
        source=file,
        link=LinkSettings(**{**lk, "signing_key_file": key_file, "signing_key": key}),
        camera=_camera(file, base, dict(v["camera"])),
        vision=_vision(file, v["vision"], base),
        gimbal=GimbalSettings(**gm),
        limits=TouchdownLimitsSettings(**v["limits"]),
        service=ServiceSettings(
            control_socket=sock,
            socket_mode=sv["socket_mode"],
            log_dir=log_dir,
            idle_after_s=sv["idle_after_s"],
            hold_confirm_timeout_s=sv["hold_confirm_timeout_s"],
            watchdog_period_s=sv["watchdog_period_s"],
        ),
        guidance=_guidance(file, {k: dict(v[k]) for k in ("guidance", "mpc", "mission", "touchdown_gate",
                                                          "touchdown_flare", "camera", "budget", "vehicle",
                                                          "limits")}),
        raw=v,
    )


def load_app_config(path: str | Path) -> AppConfig:
    """Load and validate a companion config file; ``ConfigError`` (file, key, expected) on any problem."""
    return parse_app_config(load_toml(path), str(path))


def schema_keys(schema: Schema = SCHEMA, prefix: str = "") -> dict[str, Field]:
    """Every leaf as dotted key -> Field (docs and the config-file completeness test)."""
    out: dict[str, Field] = {}
    for k, sub in schema.items():
        if isinstance(sub, Field):
            out[prefix + k] = sub
        else:
            out.update(schema_keys(sub, prefix + k + "."))
    return out


__all__ = [
    "AppConfig",
    "ConfigError",
    "MpcConfig",
    "SCHEMA",
    "default_socket_path",
    "load_app_config",
    "parse_app_config",
    "schema_keys",
]
