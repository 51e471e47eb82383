"""Cascaded INDI (paper §4.4) vs the PID baseline, closed loop on the real physics and sensors."""

from __future__ import annotations

import math

import pytest

from bench.control_bench import hover_reference, simulate, straight_reference
from companion.common.frames import euler_to_quat, quat_to_euler
from sitl.autopilot.flight_controller import FlightController
from sitl.autopilot.indi import (
    INDI_PARAM_FIELDS,
    IndiGains,
    IndiInnerLoop,
    IndiOuterLoop,
    attitude_error_frd,
    desired_acceleration_ned,
    inverse_mixer,
    limit_tilt,
    solve3,
    validate_gains,
)
from sitl.dynamics.quadrotor import mixer_matrix
from sitl.types import (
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
            "MPC_TILTMAX_AIR", "MPC_THR_XY_MARG"} <= set(INDI_PARAM_FIELDS)
    validate_gains(IndiGains())
    with pytest.raises(ValueError, match="MPC_TILTMAX_AIR"):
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


@pytest.mark.parametrize("case", ["hover", "track"])
def test_indi_rejects_eq19_disturbance_three_times_better_than_tuned_pid(case):
    """Noise-free sensors isolate the controller: eq. 19 moments on, INDI RMS < 0.30 x PID RMS.

    Measured (PID rate_i 200, the 30 deg phase-margin bound; INDI filters 20 Hz, w^2 increment,
    commanded-thrust actuator model): hover 10 s 0.00058 m vs 0.00220 m (ratio 0.26); 3 m/s track
    15 s 0.00265 m vs 0.01010 m (ratio 0.26, mostly the start-up drag transient of both).
    Before (w-domain increment, inner-model thrust, 10 Hz filters): 0.0015 vs 0.0028 (0.54; a steady
    0.8 mm altitude offset of INDI) and 0.0034 vs 0.0103 (0.33).
    """
    if case == "hover":
        ri = simulate("indi", 10.0, hover_reference(), noise=False)
        rp = simulate("pid", 10.0, hover_reference(), noise=False)
    else:
        ri = simulate("indi", 15.0, straight_reference(3.0), noise=False)
        rp = simulate("pid", 15.0, straight_reference(3.0), noise=False)
    assert ri.finite and rp.finite
    assert ri.position_rms_m < 0.30 * rp.position_rms_m
    assert ri.control_rms_m < 0.30 * rp.control_rms_m


def test_indi_hover_has_no_altitude_offset_under_eq19():
    """The thrust channel integrates out the inner loop's thrust bias: mean altitude error ~ 0."""
    log = []
    simulate("indi", 8.0, hover_reference(), noise=False, log=log)
    late = [p[2] - q[2] for t, p, q in log if t >= 3.0]
    assert abs(sum(late) / len(late)) < 1e-4          # was -0.77 mm before


def test_noisy_indi_not_worse_than_pid_against_own_estimate():
    """Sensors ON: both are estimator-limited (GPS jumps dominate), so only a sanity comparison.

    Measured (hover 10 s / track 15 s): estimate vs reference 0.058 vs 0.061 m / 0.054 vs 0.054 m;
    truth vs reference 0.155 vs 0.156 m / 0.157 vs 0.158 m; INDI_FILT_HZ 5..30 changes nothing.
    """
    ri = simulate("indi", 10.0, hover_reference())
    rp = simulate("pid", 10.0, hover_reference())
    assert ri.control_rms_m < 1.02 * rp.control_rms_m
    assert ri.position_rms_m < 1.02 * rp.position_rms_m


@pytest.mark.parametrize("kind", ["indi", "pid"])
def test_commanded_tilt_holds_limit_on_velocity_step(kind):
    """A velocity error of 3 m/s from rest saturates the acceleration: the command stays <= 35 deg."""
    fc = FlightController(P, kind)
    imu = ImuSample(0.0, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0))
    sp = TrajectorySetpoint(velocity_ned_m_s=(3.0, 3.0, 0.0), yaw_rad=0.3)
    worst = 0.0
    for k in range(300):
        tilt = math.radians(0.15 * k)                 # vehicle tilting up to 45 deg meanwhile
        est = EstimatedState(k * 1e-3, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), euler_to_quat(tilt, -tilt, 0.3),
                             (0.0, 0.0, 0.0))
        fc.update(k * 1e-3, est, imu, sp, armed=True)
        q = fc.last_attitude_setpoint.attitude_q
        worst = max(worst, math.degrees(math.acos(min(1.0, 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)))))
    assert worst <= 35.0 + 1e-6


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


# ---------------------------------------------------------------------------- saturation
def _roll_step(thrust_n: float, roll_deg: float = 20.0) -> tuple[float, ...]:
    """The first inner-loop command from hover for a rolled attitude setpoint and ``thrust_n``."""
    inner = IndiInnerLoop(P, IndiGains())
    sp = AttitudeThrustSetpoint(euler_to_quat(math.radians(roll_deg), 0.0, 0.0), thrust_n)
    return inner.update((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), sp)


def _roll_torque_w2(cmd: tuple[float, ...]) -> float:
    return cmd[3] ** 2 - cmd[1] ** 2          # '+' layout: rotors 3 and 1 make the roll torque


def test_full_thrust_gives_up_thrust_not_roll_torque() -> None:
    """PX4's mixer priorities: a thrust demand at the rotor limit is reduced so the roll torque survives
    (clipping each rotor instead lost the torque in a saturated turn: campaign_ab #1942 hit the roof)."""
    kf, wmax = P.thrust_coeff_n_s2, P.rotor_speed_max_rad_s
    hover = _roll_step(P.mass_kg * 9.80665, 2.0)       # within the rotor range at hover
    full = _roll_step(4.0 * kf * wmax * wmax, 2.0)
    assert max(full) == pytest.approx(wmax)
    assert _roll_torque_w2(full) == pytest.approx(_roll_torque_w2(hover), rel=1e-9)
    assert kf * sum(w * w for w in full) < 4.0 * kf * wmax * wmax   # the thrust gave way


def test_thrust_is_never_raised_to_lift_a_rotor_off_its_minimum() -> None:
    """At a low thrust demand the roll increment is scaled down (same sign), never bought with thrust
    (that would stop a descent): the collective stays at the demand."""
    kf, wmin = P.thrust_coeff_n_s2, P.rotor_speed_min_rad_s
    demand = 4.0 * kf * (1.2 * wmin) ** 2
    low = _roll_step(demand, 40.0)
    assert min(low) == pytest.approx(wmin)
    assert kf * sum(w * w for w in low) == pytest.approx(demand, rel=1e-9)
    assert 0.0 < _roll_torque_w2(low) < _roll_torque_w2(_roll_step(P.mass_kg * 9.80665, 40.0))


def test_saturated_commands_stay_within_the_rotor_limits() -> None:
    for thrust in (0.0, 2.0, 30.0, 1e3):
        for roll in (-170.0, -60.0, 0.0, 45.0, 179.0):
            for w in _roll_step(thrust, roll):
                assert P.rotor_speed_min_rad_s <= w <= P.rotor_speed_max_rad_s


@pytest.mark.parametrize("accel_north", [6.0, -6.0])
def test_outer_loop_near_idle_thrust_commands_a_tilt_the_right_way(accel_north: float) -> None:
    """G1 scales with the filtered thrust: near idle a clipped 6 m/s^2 error made the linearised increment
    radians of pitch (held-out campaign_ab #60520 commanded -379 and -710 deg after a tumble, which the
    angle-scaling tilt limit passed as small). The thrust-vector form gives a tilt toward the error."""
    loop = IndiOuterLoop(P, IndiGains())
    loop.reset(thrust_n=4.0 * P.thrust_coeff_n_s2 * P.rotor_speed_min_rad_s ** 2)
    est = EstimatedState(0.0, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), euler_to_quat(0.0, 0.0, 0.0),
                         (0.0, 0.0, 0.0))
    sp = TrajectorySetpoint(velocity_ned_m_s=(float("nan"),) * 3,
                            acceleration_ned_m_s2=(accel_north, 0.0, 0.0), yaw_rad=0.0)
    out = loop.update(est, sp)
    roll, pitch, _ = quat_to_euler(out.attitude_q)
    assert abs(roll) < 1e-9
    assert 0.0 < -math.copysign(1.0, accel_north) * pitch <= math.radians(IndiGains().tilt_max_deg) + 1e-9
    assert out.thrust_n > 0.0
