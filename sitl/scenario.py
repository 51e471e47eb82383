"""Scenario files (config/scenarios/*.toml): schema, typed value objects, loader.

The scenario frame is x, y horizontal, z up (ENU: x east, y north), metres. Conversions to the
autopilot's NED frame live in ``companion.common.frames``. Unknown keys and out-of-range values raise
``ConfigError`` naming the file, the key and what was expected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.common.configio import ConfigError, Field, load_toml, validate
from companion.common.frames import Vec3
from companion.common.lens import DISTORTION_LENGTHS, CameraIntrinsics, LensError
from companion.common.marker import PadSpec, load_marker
from companion.common.paths import shipped_config_dir
from sitl.autopilot.indi import IndiGains
from sitl.autopilot.params import DEFAULT_PARAMS
from sitl.types import QuadrotorParams

PATHS = ("straight", "figure_eight", "circle", "stationary")
_REF = QuadrotorParams()     # the reference vehicle (the paper's 0.96 kg quadrotor)
_GAINS = IndiGains()         # the autopilot's firmware defaults
_XY_VEL_MAX = next(d for d in DEFAULT_PARAMS if d.name == "MPC_XY_VEL_MAX")

SCHEMA: dict[str, Any] = {
    "name": Field("str", doc="scenario name"),
    "duration_s": Field("float", 60.0, lo=0.1, hi=3600.0, unit="s", doc="the run gives up after this"),
    "vehicle": {
        "mass_kg": Field("float", 0.96, lo=0.05, hi=50.0, unit="kg"),
        "inertia_kg_m2": Field("vec3", (0.039, 0.034, 0.071), lo=1e-6, hi=100.0, unit="kg m^2",
                               doc="principal inertias about body x, y, z"),
        "arm_length_m": Field("float", 0.16, lo=0.02, hi=2.0, unit="m",
                              doc="centre of mass to each rotor ('+' layout)"),
        "initial_position_m": Field("vec3", (0.0, 0.0, 0.0), lo=-10000.0, hi=10000.0, unit="m",
                                    doc="scenario frame; z is height above ground"),
        "initial_velocity_m_s": Field("vec3", (0.0, 0.0, 0.0), lo=-50.0, hi=50.0, unit="m/s",
                                      doc="an airborne start is armed and holds this velocity"),
        "initial_yaw_deg": Field("float", 0.0, lo=-360.0, hi=360.0, unit="deg",
                                 doc="heading, from +x towards +y (scenario frame)"),
        # what the vehicle can do (defaults: the reference vehicle); docs/sitl.md#the-vehicle
        "drag_coefficient_n_s2_m2": Field("vec3", _REF.drag_coeff_n_s2_m2, lo=0.0, hi=5.0, unit="N s^2/m^2",
                                          doc="quadratic drag per body axis (x forward, y right, z down): "
                                              "F_i = -c_i u_i |u_i| on the body-axis air speed u"),
        "thrust_to_weight": Field("float", _REF.thrust_to_weight, lo=1.2, hi=10.0,
                                  doc="all rotors at full speed over the weight (sets the rotors' maximum "
                                      "speed; the autopilot commands at most 90 % of it)"),
        "max_tilt_deg": Field("float", _GAINS.tilt_max_deg, lo=5.0, hi=60.0, unit="deg",
                              doc="the autopilot's tilt limit (PX4 MPC_TILTMAX_AIR)"),
        "max_speed_m_s": Field("float", _XY_VEL_MAX.default, lo=1.0, hi=40.0, unit="m/s",
                               doc="the autopilot's horizontal velocity limit (PX4 MPC_XY_VEL_MAX)"),
    },
    "platform": {
        "path": Field("str", "stationary", choices=PATHS),
        "initial_position_m": Field("vec3", (10.0, 0.0, 0.0), lo=-10000.0, hi=10000.0, unit="m",
                                    doc="z is the roof height h_p"),
        "speed_m_s": Field("float", 0.0, lo=0.0, hi=40.0, unit="m/s"),
        "heading_deg": Field("float", 0.0, lo=-360.0, hi=360.0, unit="deg",
                             doc="direction of travel, from +x towards +y"),
        "size_m": Field("float", 20.0, lo=1.0, hi=10000.0, unit="m",
                        doc="figure_eight: half-extent along heading; circle: radius"),
        "roof_size_m": Field("vec2", (2.0, 1.5), lo=0.2, hi=50.0, unit="m", doc="length x width"),
        "dgps_rate_hz": Field("float", 10.0, lo=0.5, hi=100.0, unit="Hz"),
        "dgps_latency_s": Field("float", 0.05, lo=0.0, hi=2.0, unit="s"),
        "dgps_noise_m": Field("float", 0.02, lo=0.0, hi=10.0, unit="m", doc="1-sigma position noise"),
        "dgps_velocity_noise_m_s": Field("float", 0.02, lo=0.0, hi=10.0, unit="m/s"),
    },
    "disturbance": {
        "moments": Field("str", "none", choices=("none", "paper_eq19")),
        "wind_m_s": Field("vec3", (0.0, 0.0, 0.0), lo=-40.0, hi=40.0, unit="m/s", doc="scenario frame"),
        "gust_m_s": Field("float", 0.0, lo=0.0, hi=30.0, unit="m/s", doc="1-sigma gust speed"),
    },
    "sensors": {
        "noise": Field("bool", True),
        "noise_scale": Field("float", 1.0, lo=0.0, hi=10.0,
                             doc="multiplies every vehicle sensor's noise, bias and drift (IMU, GPS, baro, "
                                 "mag, radar): a worse or better sensor set"),
        "gps": Field("str", "rtk", choices=("rtk", "standard"),
                     doc="vehicle GPS receiver class: rtk (differential, cm-level) or standard"),
    },
    "autopilot": {
        "controller": Field("str", "indi", choices=("indi", "pid")),
        # the airframe's position-loop tune, as a PX4 airframe file sets MPC_XY_P for its vehicle
        "position_gain_1_s": Field("float", _GAINS.pos_kp, lo=0.0, hi=10.0, unit="1/s",
                                   doc="INDI_POS_KP: position error -> velocity setpoint"),
    },
    # the gimbal camera as the renderer draws it; with a distortion (or focal_px / principal_point_px)
    # the companion needs the matching calibration (`sitl camera-calibration SCENARIO --out FILE`)
    "camera": {
        "width_px": Field("int", 640, lo=64, hi=4096, unit="px", doc="image width"),
        "height_px": Field("int", 480, lo=48, hi=4096, unit="px", doc="image height"),
        "hfov_deg": Field("float", 60.0, lo=1.0, hi=170.0, unit="deg",
                          doc="horizontal field of view of the pinhole (unused when focal_px is set)"),
        "focal_px": Field("floats", (), lo=1.0, hi=1e5, unit="px",
                          doc="[fx, fy]; [] = from hfov_deg, square pixels"),
        "principal_point_px": Field("floats", (), lo=-1e4, hi=1e4, unit="px",
                                    doc="[cx, cy]; [] = the image centre ((W - 1) / 2, (H - 1) / 2)"),
        "distortion": Field("floats", (), lo=-100.0, hi=100.0,
                            doc="lens distortion, OpenCV order [k1, k2, p1, p2] or [.., k3] or "
                                "[.., k3, k4, k5, k6]; [] = none"),
    },
    "mission": {
        "vision": Field("bool", True, doc="false: the platform is known from its DGPS only"),
        "marker_file": Field("str", "", doc="the pad on the roof (a marker design file: rings or apriltag); "
                                            "relative paths: to the scenario file; '' = config/marker.toml"),
    },
    # Injected faults (lockstep and real time). Windows are [start, end] in s of scenario time; () = off.
    "faults": {
        "dgps_dropout_s": Field("floats", (), lo=0.0, hi=3600.0, unit="s",
                                doc="the platform radio sends nothing in this window"),
        "dgps_jump_m": Field("float", 0.0, lo=0.0, hi=1000.0, unit="m",
                             doc="DGPS positions offset by this much (a seeded horizontal direction) ..."),
        "dgps_jump_s": Field("floats", (), lo=0.0, hi=3600.0, unit="s", doc="... in this window"),
        "link_loss": Field("float", 0.0, lo=0.0, hi=1.0, doc="probability a datagram is lost (each way)"),
        "link_latency_s": Field("float", 0.0, lo=0.0, hi=2.0, unit="s", doc="one-way added latency"),
        "link_jitter_s": Field("float", 0.0, lo=0.0, hi=2.0, unit="s",
                               doc="uniform extra latency in [0, jitter]: reorders datagrams"),
        "link_duplicate": Field("float", 0.0, lo=0.0, hi=1.0, doc="probability a datagram arrives twice"),
        "companion_stall_rate_hz": Field("float", 0.0, lo=0.0, hi=50.0, unit="1/s",
                                         doc="the companion's loop stalls this often (a slow or shared "
                                             "CPU, a long pause): lockstep skips its steps, real time blocks "
                                             "them; 0 = never"),
        "companion_stall_max_s": Field("float", 0.07, lo=0.02, hi=2.0, unit="s",
                                       doc="each stall lasts a uniform 0.02 s to this"),
        "platform_brake_at_s": Field("float", -1.0, lo=-1.0, hi=3600.0, unit="s",
                                     doc="the platform brakes to a stop from this time (-1: never)"),
        "platform_brake_m_s2": Field("float", 3.0, lo=0.1, hi=20.0, unit="m/s^2", doc="its deceleration"),
        "marker_occluded_s": Field("floats", (), lo=0.0, hi=3600.0, unit="s",
                                   doc="vision: the camera sees no marker (lens covered) in this window"),
        "camera_stall_s": Field("floats", (), lo=0.0, hi=3600.0, unit="s",
                                doc="vision: the camera delivers no frames in this window"),
        "autopilot_link_restart_s": Field(
            "floats", (), lo=0.0, hi=3600.0, unit="s",
            doc="the autopilot's MAVLink side restarts: silent in this window (no heartbeat, input lost), "
                "then back as after a reboot (sequence numbers and boot clock from 0, default stream "
                "rates) while the flight control keeps flying"),
    },
    # Monte Carlo variants (`sitl campaign`): each key is a [lo, hi] range drawn uniformly per run; an
    # absent key (empty) keeps the scenario's own value. Replayable: a run's draws depend only on its seed.
    "campaign": {
        "platform_speed_m_s": Field("floats", (), lo=0.0, hi=40.0, unit="m/s"),
        "platform_heading_deg": Field("floats", (), lo=-360.0, hi=360.0, unit="deg"),
        "platform_paths": Field("str", "", doc="comma-separated subset of " + ", ".join(PATHS)
                                + "; one is drawn per run (empty: the scenario's path)"),
        "platform_size_m": Field("floats", (), lo=1.0, hi=10000.0, unit="m"),
        "roof_height_m": Field("floats", (), lo=0.0, hi=10.0, unit="m"),
        "start_distance_m": Field("floats", (), lo=0.0, hi=1000.0, unit="m",
                                  doc="horizontal vehicle-to-platform distance at t = 0, random bearing"),
        "start_height_m": Field("floats", (), lo=0.5, hi=500.0, unit="m", doc="vehicle height at t = 0"),
        "start_speed_m_s": Field("floats", (), lo=0.0, hi=20.0, unit="m/s",
                                 doc="vehicle horizontal speed at t = 0, random direction"),
        "start_speed_ratio": Field("floats", (), lo=0.0, hi=2.0,
                                   doc="vehicle velocity at t = 0: this times the platform's, along its "
                                       "heading (a vehicle on the road; not with start_speed_m_s)"),
        "wind_m_s": Field("floats", (), lo=0.0, hi=40.0, unit="m/s", doc="mean wind speed, random direction"),
        "gust_m_s": Field("floats", (), lo=0.0, hi=30.0, unit="m/s", doc="1-sigma gust speed"),
        "dgps_noise_m": Field("floats", (), lo=0.0, hi=10.0, unit="m"),
        "sensor_noise_scale": Field("floats", (), lo=0.0, hi=10.0,
                                    doc="[sensors] noise_scale drawn per run"),
    },
    "limits": {
        "horizontal_error_m": Field("float", 0.15, lo=0.0, hi=10.0, unit="m",
                                    doc="touchdown: vehicle to roof-centre horizontal distance"),
        "horizontal_speed_m_s": Field("float", 0.3, lo=0.0, hi=10.0, unit="m/s",
                                      doc="touchdown: horizontal speed relative to the platform"),
        "attitude_deg": Field("float", 6.0, lo=0.0, hi=90.0, unit="deg", doc="touchdown: |roll| and |pitch|"),
        "vertical_speed_m_s": Field("float", 1.0, lo=0.0, hi=10.0, unit="m/s",
                                    doc="touchdown: vertical speed relative to the roof"),
    },
}


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    mass_kg: float
    inertia_kg_m2: Vec3
    arm_length_m: float
    initial_position_m: Vec3
    initial_velocity_m_s: Vec3
    initial_yaw_deg: float
    drag_coefficient_n_s2_m2: Vec3 = _REF.drag_coeff_n_s2_m2
    thrust_to_weight: float = _REF.thrust_to_weight
    max_tilt_deg: float = _GAINS.tilt_max_deg
    max_speed_m_s: float = _XY_VEL_MAX.default

    @property
    def airborne_start(self) -> bool:
        return self.initial_position_m[2] > 0.05


@dataclass(frozen=True, slots=True)
class PlatformSpec:
    path: str
    initial_position_m: Vec3
    speed_m_s: float
    heading_deg: float
    size_m: float
    roof_size_m: tuple[float, float]
    dgps_rate_hz: float
    dgps_latency_s: float
    dgps_noise_m: float
    dgps_velocity_noise_m_s: float

    @property
    def roof_height_m(self) -> float:
        return self.initial_position_m[2]


@dataclass(frozen=True, slots=True)
class DisturbanceSpec:
    moments: str
    wind_m_s: Vec3
    gust_m_s: float


@dataclass(frozen=True, slots=True)
class SensorSpec:
    noise: bool
    gps: str
    noise_scale: float = 1.0


@dataclass(frozen=True, slots=True)
class AutopilotSpec:
    """controller: indi | pid; position_gain_1_s: the airframe's INDI_POS_KP default (1/s)."""

    controller: str
    position_gain_1_s: float = _GAINS.pos_kp


@dataclass(frozen=True, slots=True)
class MissionSpec:
    """marker_file: the pad's design file, resolved (absolute); '' = the shipped rings marker."""

    vision: bool
    marker_file: str = ""

    def marker(self) -> PadSpec:
        """The pad on the roof (the SITL renders it, the companion in lockstep is configured with it)."""
        return load_marker(self.marker_file or None)


@dataclass(frozen=True, slots=True)
class CameraSpec:
    """The simulated gimbal camera (``sitl.camera.model.CameraIntrinsics.from_spec`` builds it).

    ``focal_px`` (fx, fy) and ``principal_point_px`` (cx, cy), px: () = from ``hfov_deg`` and the image
    centre; ``distortion``: OpenCV order, () = an ideal pinhole."""

    width_px: int = 640
    height_px: int = 480
    hfov_deg: float = 60.0
    focal_px: tuple[float, ...] = ()
    principal_point_px: tuple[float, ...] = ()
    distortion: tuple[float, ...] = ()

    @staticmethod
    def from_validated(v: dict[str, Any], file: str) -> CameraSpec:
        for k in ("focal_px", "principal_point_px"):
            if v[k] and len(v[k]) != 2:
                raise ConfigError(file, f"camera.{k}", "[x, y] (2 numbers) or absent", list(v[k]))
        if len(v["distortion"]) not in DISTORTION_LENGTHS:
            raise ConfigError(file, "camera.distortion", "4, 5 or 8 coefficients (k1 k2 p1 p2 [k3 [k4 k5 "
                              "k6]]) or absent", list(v["distortion"]))
        spec = CameraSpec(**v)
        try:
            spec.lens()
        except LensError as e:
            raise ConfigError(file, "camera.distortion" if spec.distortion else "camera.principal_point_px",
                              "a lens model invertible over the image", str(e)) from None
        return spec

    def lens(self) -> CameraIntrinsics:
        """The camera model (K, distortion, size); ``LensError`` when it cannot be inverted."""
        nominal = CameraIntrinsics.from_hfov(self.width_px, self.height_px, math.radians(self.hfov_deg))
        fx, fy = self.focal_px or (nominal.fx_px, nominal.fy_px)
        cx, cy = self.principal_point_px or (nominal.cx_px, nominal.cy_px)
        return CameraIntrinsics(self.width_px, self.height_px, fx, fy, cx, cy, self.distortion)

    @property
    def nominal(self) -> CameraIntrinsics:
        """What a companion without the calibration assumes: the pinhole of ``hfov_deg``, centred."""
        return CameraIntrinsics.from_hfov(self.width_px, self.height_px, math.radians(self.hfov_deg))


WINDOW_KEYS = ("dgps_dropout_s", "dgps_jump_s", "marker_occluded_s", "camera_stall_s",
               "autopilot_link_restart_s")


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """Faults injected into a run (see the schema's [faults] docs); windows are () or (start, end) in s."""

    dgps_dropout_s: tuple[float, ...] = ()
    dgps_jump_m: float = 0.0
    dgps_jump_s: tuple[float, ...] = ()
    link_loss: float = 0.0
    link_latency_s: float = 0.0
    link_jitter_s: float = 0.0
    link_duplicate: float = 0.0
    companion_stall_rate_hz: float = 0.0
    companion_stall_max_s: float = 0.07
    platform_brake_at_s: float = -1.0
    platform_brake_m_s2: float = 3.0
    marker_occluded_s: tuple[float, ...] = ()
    camera_stall_s: tuple[float, ...] = ()
    autopilot_link_restart_s: tuple[float, ...] = ()

    @staticmethod
    def from_validated(v: dict[str, Any], file: str) -> FaultSpec:
        for k in WINDOW_KEYS:
            w = v[k]
            if w and (len(w) != 2 or w[0] > w[1]):
                raise ConfigError(file, f"faults.{k}", "[start, end] with start <= end (or absent)", list(w))
        return FaultSpec(**v)

    @property
    def link_faulty(self) -> bool:
        return (self.link_loss > 0 or self.link_latency_s > 0 or self.link_jitter_s > 0
                or self.link_duplicate > 0)


def in_window(window: tuple[float, ...], t_s: float) -> bool:
    return bool(window) and window[0] <= t_s < window[1]


RANGE_KEYS = ("platform_speed_m_s", "platform_heading_deg", "platform_size_m", "roof_height_m",
              "start_distance_m", "start_height_m", "start_speed_m_s", "wind_m_s", "gust_m_s", "dgps_noise_m",
              "sensor_noise_scale", "start_speed_ratio")


@dataclass(frozen=True, slots=True)
class CampaignSpec:
    """Distributions of a Monte Carlo campaign: each range is () (not randomised) or (lo, hi)."""

    platform_speed_m_s: tuple[float, ...] = ()
    platform_heading_deg: tuple[float, ...] = ()
    platform_paths: tuple[str, ...] = ()
    platform_size_m: tuple[float, ...] = ()
    roof_height_m: tuple[float, ...] = ()
    start_distance_m: tuple[float, ...] = ()
    start_height_m: tuple[float, ...] = ()
    start_speed_m_s: tuple[float, ...] = ()
    wind_m_s: tuple[float, ...] = ()
    gust_m_s: tuple[float, ...] = ()
    dgps_noise_m: tuple[float, ...] = ()
    sensor_noise_scale: tuple[float, ...] = ()
    start_speed_ratio: tuple[float, ...] = ()

    @staticmethod
    def from_validated(v: dict[str, Any], file: str) -> CampaignSpec:
        for k in RANGE_KEYS:
            r = v[k]
            if r and (len(r) != 2 or r[0] > r[1]):
                raise ConfigError(file, f"campaign.{k}", "[lo, hi] with lo <= hi (or absent)", list(r))
        if v["start_speed_ratio"] and v["start_speed_m_s"]:
            raise ConfigError(file, "campaign.start_speed_ratio",
                              "absent when campaign.start_speed_m_s is set", list(v["start_speed_ratio"]))
        paths = tuple(p.strip() for p in v["platform_paths"].split(",") if p.strip())
        for p in paths:
            if p not in PATHS:
                raise ConfigError(file, "campaign.platform_paths",
                                  "a comma-separated subset of " + ", ".join(PATHS), v["platform_paths"])
        return CampaignSpec(**{k: v[k] for k in RANGE_KEYS}, platform_paths=paths)

    @property
    def randomised(self) -> bool:
        return bool(self.platform_paths) or any(getattr(self, k) for k in RANGE_KEYS)


@dataclass(frozen=True, slots=True)
class TouchdownLimits:
    horizontal_error_m: float = 0.15
    horizontal_speed_m_s: float = 0.3
    attitude_deg: float = 6.0
    vertical_speed_m_s: float = 1.0


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    duration_s: float
    vehicle: VehicleSpec
    platform: PlatformSpec
    disturbance: DisturbanceSpec
    sensors: SensorSpec
    autopilot: AutopilotSpec
    mission: MissionSpec
    limits: TouchdownLimits = TouchdownLimits()
    source: str = "<memory>"
    campaign: CampaignSpec = CampaignSpec()
    faults: FaultSpec = FaultSpec()
    camera: CameraSpec = CameraSpec()


def scenario_from_dict(data: dict[str, Any], file: str = "<memory>") -> Scenario:
    """Validate a parsed scenario and build the typed object."""
    v = validate(data, SCHEMA, file)
    return Scenario(
        name=v["name"],
        duration_s=v["duration_s"],
        vehicle=VehicleSpec(**v["vehicle"]),
        platform=PlatformSpec(**v["platform"]),
        disturbance=DisturbanceSpec(**v["disturbance"]),
        sensors=SensorSpec(**v["sensors"]),
        autopilot=AutopilotSpec(**v["autopilot"]),
        mission=_mission(v["mission"], file),
        limits=TouchdownLimits(**v["limits"]),
        source=file,
        campaign=CampaignSpec.from_validated(v["campaign"], file),
        faults=FaultSpec.from_validated(v["faults"], file),
        camera=CameraSpec.from_validated(v["camera"], file),
    )


def _mission(v: dict[str, Any], file: str) -> MissionSpec:
    """The [mission] table with its marker file resolved and validated now (a bad pad file is refused at
    load, naming the marker file and its key)."""
    name = v["marker_file"].strip()
    if not name:
        return MissionSpec(v["vision"])
    p = Path(name).expanduser()
    if not p.is_absolute():
        p = (Path(file).resolve().parent if not file.startswith("<") else Path.cwd()) / p
    if not p.is_file():
        raise ConfigError(file, "mission.marker_file", "an existing marker design file", str(p))
    load_marker(p)
    return MissionSpec(v["vision"], str(p))


def with_marker(scenario: Scenario, marker_file: str | Path) -> Scenario:
    """``scenario`` with another pad on the roof (``sitl fly/run --marker``): ``marker_file`` relative to
    the working directory, validated now."""
    import dataclasses
    p = Path(marker_file).expanduser().resolve()
    if not p.is_file():
        raise ConfigError(str(marker_file), "(file)", "an existing marker design file", "not found")
    load_marker(p)
    return dataclasses.replace(scenario, mission=dataclasses.replace(scenario.mission, marker_file=str(p)))


def scenario_dir() -> Path:
    return shipped_config_dir() / "scenarios"


def resolve_scenario_path(name_or_path: str) -> Path:
    """A path, or a bare name looked up in config/scenarios (``sim_a_straight``)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    cand = scenario_dir() / (name_or_path if name_or_path.endswith(".toml") else name_or_path + ".toml")
    if cand.exists():
        return cand
    raise ConfigError(name_or_path, "(file)", "a scenario file or a name in config/scenarios", "not found")


def load_scenario(name_or_path: str | Path) -> Scenario:
    p = resolve_scenario_path(str(name_or_path))
    return scenario_from_dict(load_toml(p), str(p))
