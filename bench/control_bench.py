"""Closed-loop control benchmark: physics 1 kHz + sensors + estimator + INDI/PID cascade.

``run(seconds)`` reports the real-time factor of the INDI loop on one core and the position RMS
errors of INDI vs the PID baseline (hover and a 3 m/s straight track, paper eq. 19 moment
disturbance on), with noisy sensors (truth and own-estimate errors) and with exact sensors (the
controller comparison: INDI <= 1/3 PID), plus the true tilt of a 0 -> 3 m/s velocity step.
``simulate`` is the reusable closed loop (also used by the tests).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from bench.figures import stats, target
from companion.common.frames import Vec3
from sitl.autopilot.estimator import StateEstimator
from sitl.autopilot.flight_controller import FlightController
from sitl.autopilot.indi import IndiGains
from sitl.autopilot.pid import PidGains
from sitl.dynamics.disturbance import paper_eq19_moment_frd_nm
from sitl.dynamics.quadrotor import Environment, initial_state, step
from sitl.sensors import SensorSuite
from sitl.types import QuadrotorParams, TrajectorySetpoint

Reference = Callable[[float], TrajectorySetpoint]


@dataclass(frozen=True, slots=True)
class SimResult:
    """Closed-loop metrics (true state vs reference), SI units."""

    kind: str
    seconds: float
    position_rms_m: float            # over the whole run, 3D
    position_rms_after_m: float      # after ``settle_s`` (steady-state part)
    control_rms_m: float             # estimate vs reference (what the controller acts on)
    final_position_error_m: float
    max_tilt_deg: float
    attitude_est_rms_deg: float      # estimator attitude error (tilt + heading)
    position_est_rms_m: float        # estimator position error
    wall_s: float
    finite: bool


def hover_reference(point_ned_m: Vec3 = (0.0, 0.0, -10.0)) -> Reference:
    sp = TrajectorySetpoint(position_ned_m=point_ned_m, velocity_ned_m_s=(0.0, 0.0, 0.0),
                            acceleration_ned_m_s2=(0.0, 0.0, 0.0), yaw_rad=0.0)
    return lambda t: sp


def straight_reference(speed_m_s: float = 3.0, start_ned_m: Vec3 = (0.0, 0.0, -10.0)) -> Reference:
    def ref(t: float) -> TrajectorySetpoint:
        return TrajectorySetpoint(position_ned_m=(start_ned_m[0] + speed_m_s * t, start_ned_m[1],
                                                  start_ned_m[2]),
                                  velocity_ned_m_s=(speed_m_s, 0.0, 0.0),
                                  acceleration_ned_m_s2=(0.0, 0.0, 0.0), yaw_rad=0.0)
    return ref


def _tilt_deg(q: tuple[float, float, float, float]) -> float:
    _, x, y, _ = q
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def _quat_angle_deg(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    d = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def simulate(kind: str, seconds: float, reference: Reference, *, disturbance: bool = True,
             noise: bool = True, seed: int = 1, params: QuadrotorParams | None = None,
             gains: IndiGains | None = None, pid_gains: PidGains | None = None,
             initial_velocity_ned_m_s: Vec3 | None = None,
             constant_moment_frd_nm: Vec3 = (0.0, 0.0, 0.0), settle_s: float = 3.0,
             dt_s: float = 0.001, uf_source: str = "measured",
             log: list[tuple[float, Vec3, Vec3]] | None = None) -> SimResult:
    """Run the closed loop for ``seconds`` at ``1/dt_s`` Hz from the reference's initial point.

    The estimator starts at the true initial state; the vehicle starts level at hover speed with the
    reference's velocity (or ``initial_velocity_ned_m_s``). ``log`` receives (t, true pos, ref pos)
    every 10 ms when given.
    """
    params = params or QuadrotorParams()
    sp0 = reference(0.0)
    v0 = initial_velocity_ned_m_s or tuple(0.0 if v != v else v for v in sp0.velocity_ned_m_s)
    state = initial_state(sp0.position_ned_m, v0, 0.0, params, airborne=True)
    sensors = SensorSuite(params, seed=seed, noise=noise)
    est = StateEstimator(imu_rate_hz=1.0 / dt_s)
    est.reset(0.0, state.position_ned_m, state.velocity_ned_m_s, state.attitude_q)
    fc = FlightController(params, kind, gains, pid_gains, rate_hz=1.0 / dt_s, uf_source=uf_source)
    fc.reset(airborne=True)
    inertia = params.inertia_kg_m2
    cm = constant_moment_frd_nm
    sf: Vec3 = (0.0, 0.0, -9.80665)
    n = int(round(seconds / dt_s))
    se = se_after = 0.0
    n_after = 0
    max_tilt = 0.0
    att_e2 = pos_e2 = ctl_e2 = 0.0
    finite = True
    t0 = time.perf_counter()
    for k in range(n):
        t = k * dt_s
        imu = sensors.imu(t, state, sf)
        est.update_imu(imu)
        if k % 100 == 0:
            est.update_gps(sensors.gps(t, state))
        if k % 20 == 0:
            est.update_baro(sensors.baro(t, state))
            est.update_mag(sensors.mag(t, state))
        elif k % 20 == 10:
            est.update_range(sensors.radar(t, state, 0.0))
        e = est.estimate()
        sp = reference(t)
        cmd = fc.update(t, e, imu, sp, True)
        if disturbance:
            d = paper_eq19_moment_frd_nm(t, inertia)
            env = Environment(disturbance_moment_frd_nm=(d[0] + cm[0], d[1] + cm[1], d[2] + cm[2]))
        elif cm != (0.0, 0.0, 0.0):
            env = Environment(disturbance_moment_frd_nm=cm)
        else:
            env = Environment()
        # metrics on the state at t
        p, r = state.position_ned_m, sp.position_ned_m
        e2 = (p[0] - r[0]) ** 2 + (p[1] - r[1]) ** 2 + (p[2] - r[2]) ** 2
        se += e2
        if t >= settle_s:
            se_after += e2
            n_after += 1
        pe = e.position_ned_m
        ctl_e2 += (pe[0] - r[0]) ** 2 + (pe[1] - r[1]) ** 2 + (pe[2] - r[2]) ** 2
        pos_e2 += (p[0] - pe[0]) ** 2 + (p[1] - pe[1]) ** 2 + (p[2] - pe[2]) ** 2
        if k % 10 == 0:
            att_e2 += _quat_angle_deg(state.attitude_q, e.attitude_q) ** 2
            tilt = _tilt_deg(state.attitude_q)
            if tilt > max_tilt:
                max_tilt = tilt
            if log is not None:
                log.append((t, p, r))
            if not (e2 < 1e6):
                finite = False
                break
        state, sf = step(state, cmd, dt_s, params, env)
    wall = time.perf_counter() - t0
    kk = max(1, k + 1)
    p, r = state.position_ned_m, reference(n * dt_s).position_ned_m
    return SimResult(
        kind=kind, seconds=seconds,
        position_rms_m=math.sqrt(se / kk),
        position_rms_after_m=math.sqrt(se_after / max(1, n_after)),
        control_rms_m=math.sqrt(ctl_e2 / kk),
        final_position_error_m=math.dist(p, r),
        max_tilt_deg=max_tilt,
        attitude_est_rms_deg=math.sqrt(att_e2 / max(1, kk // 10)),
        position_est_rms_m=math.sqrt(pos_e2 / kk),
        wall_s=wall, finite=finite)


def realtime_factor(seconds: float) -> float:
    """Simulated seconds per wall second of physics + sensors + estimator + INDI (one core)."""
    res = simulate("indi", seconds, hover_reference(), disturbance=True, noise=True)
    return seconds / res.wall_s


RTF_REPEATS = 3


def run(seconds: float, quick: bool = False) -> dict:
    """Benchmark: real-time factor of the INDI loop (median and range of ``RTF_REPEATS`` identical runs;
    target >= 20x), and INDI vs PID position RMS (hover, 3 m/s track; exact sensors: target <= 1/3)."""
    out: dict = {}
    t0 = time.perf_counter()
    r_hover_i = simulate("indi", seconds, hover_reference())
    walls = [r_hover_i.wall_s] + [simulate("indi", seconds, hover_reference()).wall_s
                                  for _ in range(0 if quick else RTF_REPEATS - 1)]
    out["realtime_factor_indi"] = target(stats([seconds / w for w in walls]), ">=", 20.0, "x")
    out["us_per_sim_ms_indi"] = stats([1e6 * w / (seconds * 1000.0) for w in walls])
    r_hover_p = simulate("pid", seconds, hover_reference())
    r_track_i = simulate("indi", seconds, straight_reference(3.0))
    r_track_p = simulate("pid", seconds, straight_reference(3.0))
    for name, r in (("hover_indi", r_hover_i), ("hover_pid", r_hover_p), ("track_indi", r_track_i),
                    ("track_pid", r_track_p)):
        out[f"{name}_position_rms_m"] = r.position_rms_m
        out[f"{name}_position_rms_after_settle_m"] = r.position_rms_after_m
        out[f"{name}_max_tilt_deg"] = r.max_tilt_deg
        out[f"{name}_control_rms_m"] = r.control_rms_m       # estimate vs reference
    out["hover_rms_ratio_indi_over_pid"] = r_hover_i.position_rms_m / r_hover_p.position_rms_m
    out["track_rms_ratio_indi_over_pid"] = r_track_i.position_rms_m / r_track_p.position_rms_m
    # noisy sensors: what each controller can control (its own estimate vs the reference); both are
    # limited by the estimate's GPS corrections, so these ratios stay ~0.95-1.0 for any INDI_FILT_HZ
    out["hover_control_ratio_indi_over_pid"] = r_hover_i.control_rms_m / r_hover_p.control_rms_m
    out["track_control_ratio_indi_over_pid"] = r_track_i.control_rms_m / r_track_p.control_rms_m
    # controller-only comparison: same runs with exact sensors (eq. 19 moments still on)
    for case, ref in (("hover", hover_reference()), ("track", straight_reference(3.0))):
        ri = simulate("indi", seconds, ref, noise=False)
        rp = simulate("pid", seconds, ref, noise=False)
        out[f"{case}_noise_free_indi_position_rms_m"] = ri.position_rms_m
        out[f"{case}_noise_free_pid_position_rms_m"] = rp.position_rms_m
        out[f"{case}_noise_free_ratio_indi_over_pid"] = target(ri.position_rms_m / rp.position_rms_m, "<=",
                                                               1.0 / 3.0)
    # velocity step from rest to 3 m/s (acceleration saturated): true max tilt vs the 35 deg limit
    # (the commanded tilt holds; the true tilt overshoots by the estimator's tilt error under
    # sustained acceleration, ~38-40 deg with the default estimator, ~34.6 deg with a perfect one)
    for kind in ("indi", "pid"):
        rs = simulate(kind, min(seconds, 6.0), straight_reference(3.0), noise=False,
                      initial_velocity_ned_m_s=(0.0, 0.0, 0.0))
        out[f"step_3m_s_{kind}_max_true_tilt_deg"] = rs.max_tilt_deg
    out["estimator_attitude_rms_deg"] = r_hover_i.attitude_est_rms_deg
    out["estimator_position_rms_m"] = r_hover_i.position_est_rms_m
    out["wall_s"] = time.perf_counter() - t0
    return out
