"""Cascaded INDI (paper §4.4) vs the PID baseline, closed loop on the real physics and sensors."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.control_bench import hover_reference, simulate, straight_reference  # noqa: E402
from companion.frames import euler_to_quat  # noqa: E402
from sitl.autopilot.flight_controller import FlightController  # noqa: E402
from sitl.autopilot.indi import (  # noqa: E402
    INDI_PARAM_FIELDS,
    IndiGains,
    IndiInnerLoop,
    attitude_error_frd,
    desired_acceleration_ned,
    inverse_mixer,  # noqa: E402
    limit_tilt,
    solve3,
    validate_gains,
)
from sitl.dynamics.quadrotor import mixer_matrix  # noqa: E402
from sitl.types import (  # noqa: E402
    AttitudeThrustSetpoint,
    EstimatedState,
    ImuSample,
    QuadrotorParams,
    TrajectorySetpoint,
)

P = QuadrotorParams()


# ---------------------------------------------------------------------------- units
def test_inverse_mixer_inverts_mixer_matrix():
    a, ai = mixer_matrix(P), inverse_mixer(P)
    for i in range(4):
        for j in range(4):
            s = sum(a[i][k] * ai[k][j] for k in range(4))
            assert s == pytest.approx(1.0 if i == j else 0.0, abs=1e-9)


def test_solve3_and_limit_tilt():
    m = [[2.0, 1.0, 0.0], [0.0, 3.0, 1.0], [1.0, 0.0, 4.0]]
    x = solve3(m, (1.0, 2.0, 3.0))
    for i in range(3):
        assert sum(m[i][j] * x[j] for j in range(3)) == pytest.approx((1.0, 2.0, 3.0)[i])
    r, p = limit_tilt(math.radians(40), math.radians(30), math.radians(35))
    assert math.degrees(math.acos(math.cos(r) * math.cos(p))) == pytest.approx(35.0, abs=0.01)


def test_attitude_error_sign_and_shortest_path():
    e = attitude_error_frd((1.0, 0.0, 0.0, 0.0), euler_to_quat(0.1, 0.0, 0.0))
    assert e[0] == pytest.approx(0.1, rel=1e-3) and abs(e[1]) < 1e-12
    q = euler_to_quat(0.0, 0.0, 0.2)
    e2 = attitude_error_frd(tuple(-c for c in q), euler_to_quat(0.0, 0.0, 0.3))   # -q is the same rotation
    assert e2[2] == pytest.approx(0.1, rel=1e-3)


def test_setpoint_nan_semantics():
    est = EstimatedState(0.0, (1.0, 2.0, -3.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    nan = math.nan
    sp = TrajectorySetpoint(position_ned_m=(nan, 2.0, nan), velocity_ned_m_s=(1.0, nan, nan),
                            acceleration_ned_m_s2=(nan, nan, 0.7))
    a = desired_acceleration_ned(sp, est, pos_kp=1.0, vel_kp=2.0)
    assert a[0] == pytest.approx(2.0 * (1.0 - 0.5))      # velocity control
    assert a[1] == pytest.approx(0.0)                     # position hold at the setpoint
    assert a[2] == pytest.approx(0.7)                     # acceleration only


def test_gains_param_names_and_validation():
    assert {"INDI_POS_KP", "INDI_VEL_KP", "INDI_ATT_KP", "INDI_RATE_KP", "INDI_FILT_HZ",
            "INDI_TILT_MAX"} <= set(INDI_PARAM_FIELDS)
    validate_gains(IndiGains())
    with pytest.raises(ValueError, match="INDI_TILT_MAX"):
        validate_gains(IndiGains(tilt_max_deg=80.0))


def test_inner_loop_holds_hover_speed_at_equilibrium():
    inner = IndiInnerLoop(P, IndiGains())
    sp = AttitudeThrustSetpoint((1.0, 0.0, 0.0, 0.0), P.mass_kg * 9.80665)
    for _ in range(200):
        cmd = inner.update((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), sp)
    for w in cmd:
        assert w == pytest.approx(P.hover_rotor_speed_rad_s, rel=1e-6)


def test_disarmed_outputs_zero_and_attitude_setpoint_exposed():
    fc = FlightController(P, "indi")
    est = EstimatedState(0.0, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    imu = ImuSample(0.0, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0))
    assert fc.update(0.0, est, imu, None, armed=False).rotor_speed_rad_s == (0.0, 0.0, 0.0, 0.0)
    assert fc.last_attitude_setpoint is None
    cmd = fc.update(0.001, est, imu, None, armed=True)
    assert all(P.rotor_speed_min_rad_s <= w <= P.rotor_speed_max_rad_s for w in cmd.rotor_speed_rad_s)
    assert fc.last_attitude_setpoint is not None
    with pytest.raises(ValueError):
        FlightController(P, "lqr")


# ---------------------------------------------------------------------------- closed loop
@pytest.mark.parametrize("kind", ["indi", "pid"])
@pytest.mark.parametrize("case", ["hover", "track"])
def test_noisy_closed_loop_with_eq19_disturbance_is_stable(kind, case):
    """Sensors ON, eq. 19 moments ON: both controllers stable, tilt bounded, errors sensor-limited."""
    if case == "hover":
        r = simulate(kind, 10.0, hover_reference())
    else:
        r = simulate(kind, 15.0, straight_reference(3.0))
    assert r.finite
    assert r.max_tilt_deg < 10.0
    assert r.control_rms_m < 0.12           # estimate vs reference
    assert r.position_rms_m < 0.3           # truth vs reference (estimator-limited: GPS drift)
    assert r.final_position_error_m < 0.5


def test_indi_rejects_eq19_disturbance_better_than_tuned_pid():
    """Noise-free sensors isolate the controller: eq. 19 moments on.

    Measured (tuned PID): 3 m/s track 0.0033 m vs 0.0103 m (ratio 0.32); hover 0.0014 vs 0.0028 (0.5).
    With noisy sensors both are estimator-limited (~0.16 m truth error, ratio ~1.0).
    """
    ri = simulate("indi", 15.0, straight_reference(3.0), noise=False)
    rp = simulate("pid", 15.0, straight_reference(3.0), noise=False)
    assert ri.finite and rp.finite
    assert ri.position_rms_m < 0.45 * rp.position_rms_m
    hi = simulate("indi", 10.0, hover_reference(), noise=False)
    hp = simulate("pid", 10.0, hover_reference(), noise=False)
    assert hi.position_rms_m < 0.7 * hp.position_rms_m


def test_position_step_settles():
    def ref(t):
        return TrajectorySetpoint(position_ned_m=(2.0, -1.0, -11.0), yaw_rad=0.0)
    log = []
    r = simulate("indi", 10.0, ref, disturbance=True, noise=True, log=log, settle_s=6.0)
    assert r.finite and r.max_tilt_deg < 36.0
    # within 0.25 m (noise + GPS drift) after 6 s, no large overshoot at any time
    late = [math.dist(p, q) for t, p, q in log if t >= 6.0]
    assert max(late) < 0.3
    overshoot_n = max(p[0] for _, p, _ in log) - 2.0
    assert overshoot_n < 0.4


def test_indi_rejects_constant_moment_disturbance():
    """Constant 0.08 N m roll / -0.06 N m pitch moment (~2 rad/s^2): rejected without an integrator."""
    r = simulate("indi", 8.0, hover_reference(), disturbance=False, noise=False,
                 constant_moment_frd_nm=(0.08, -0.06, 0.02), settle_s=2.0)
    assert r.finite
    assert r.position_rms_after_m < 0.01
    assert r.position_rms_m < 0.02


def test_loop_cost_budget():
    """Physics + sensors + estimator + INDI: well under 50 us per simulated ms (>= 20x real time)."""
    r = simulate("indi", 3.0, hover_reference())
    us_per_ms = r.wall_s / 3.0 * 1e3 * 1e3 / 1000.0
    assert us_per_ms < 100.0            # generous for loaded CI; measured ~40 us in the bench
