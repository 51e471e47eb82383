"""Physics of the 6-DOF quadrotor, disturbances, wind and contact, checked against what physics demands."""

from __future__ import annotations

import math
import statistics
from dataclasses import replace

import pytest

from companion.common.frames import euler_to_quat, quat_rotate, quat_to_euler
from sitl.dynamics.contact import GEAR_HEIGHT_M, ContactModel, ContactStatus
from sitl.dynamics.disturbance import (
    DisturbanceError,
    WindModel,
    moment_model,
    paper_eq19_moment_frd_nm,
)
from sitl.dynamics.quadrotor import (
    CALM,
    DynamicsError,
    Environment,
    initial_state,
    mixer_matrix,
    rotor_wrench,
    step,
)
from sitl.types import GRAVITY_M_S2, PlatformState, QuadrotorParams, RigidBodyState, RotorCommand

P = QuadrotorParams()
DT = 0.001
NO_DRAG = replace(P, drag_coeff_n_s2_m2=(0.0, 0.0, 0.0))


def run(state: RigidBodyState, cmd: RotorCommand, seconds: float, params: QuadrotorParams = P,
        env: Environment = CALM) -> tuple[RigidBodyState, tuple[float, float, float]]:
    sf = (0.0, 0.0, 0.0)
    for _ in range(int(round(seconds / DT))):
        state, sf = step(state, cmd, DT, params, env)
    return state, sf


def hover_cmd(params: QuadrotorParams = P) -> RotorCommand:
    return RotorCommand((params.hover_rotor_speed_rad_s,) * 4)


# --- rotors, mixer -------------------------------------------------------------------------------

def test_hover_thrust_equals_weight_and_no_drift_over_10_s():
    thrust, moment = rotor_wrench(P, (P.hover_rotor_speed_rad_s,) * 4)
    assert thrust == pytest.approx(P.mass_kg * GRAVITY_M_S2, rel=1e-12)
    assert max(abs(m) for m in moment) < 1e-12
    s0 = initial_state((1.0, 2.0, -10.0), (0.0, 0.0, 0.0), 0.7, P, airborne=True)
    s, sf = run(s0, hover_cmd(), 10.0)
    assert math.dist(s.position_ned_m, s0.position_ned_m) < 1e-3
    assert max(abs(w) for w in s.angular_velocity_frd_rad_s) < 1e-9
    assert sf == pytest.approx((0.0, 0.0, -GRAVITY_M_S2), abs=1e-9)


def test_mixer_matrix_matches_rotor_wrench():
    w = (480.0, 510.0, 530.0, 470.0)
    a = mixer_matrix(P)
    w2 = [x * x for x in w]
    out = [sum(a[r][c] * w2[c] for c in range(4)) for r in range(4)]
    thrust, m = rotor_wrench(P, w)
    assert out == pytest.approx([thrust, *m], rel=1e-12)


def test_rotor_lag_reaches_63_percent_at_tau_and_clamps():
    s = initial_state((0.0, 0.0, -50.0), (0.0, 0.0, 0.0), 0.0, P, airborne=False)
    target = 600.0
    n_tau = int(round(P.motor_time_constant_s / DT))
    for _ in range(n_tau):
        s, _ = step(s, RotorCommand((target,) * 4), DT, P)
    assert s.rotor_speed_rad_s[0] / target == pytest.approx(1.0 - math.exp(-1.0), abs=1e-9)
    # commands beyond the limits are clamped; zero stops the motor
    for _ in range(500):
        s, _ = step(s, RotorCommand((5000.0, 10.0, 0.0, -3.0)), DT, P)
    assert s.rotor_speed_rad_s[0] == pytest.approx(P.rotor_speed_max_rad_s, rel=1e-6)
    assert s.rotor_speed_rad_s[1] == pytest.approx(P.rotor_speed_min_rad_s, rel=1e-6)
    assert s.rotor_speed_rad_s[2] == pytest.approx(0.0, abs=1e-6)
    assert s.rotor_speed_rad_s[3] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("rotor, axis, sign", [
    (3, 0, +1.0),   # left rotor faster: roll right (+p)
    (1, 0, -1.0),
    (0, 1, +1.0),   # front rotor faster: pitch up (+q)
    (2, 1, -1.0),
])
def test_moment_signs_roll_pitch(rotor, axis, sign):
    w = [P.hover_rotor_speed_rad_s] * 4
    w[rotor] += 20.0
    s = initial_state((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0.0, P, airborne=True)
    s = replace(s, rotor_speed_rad_s=tuple(w))
    s, _ = run(s, RotorCommand(tuple(w)), 0.05)
    rates = s.angular_velocity_frd_rad_s
    assert sign * rates[axis] > 0.01
    assert abs(rates[axis]) > 10 * max(abs(rates[i]) for i in range(3) if i != axis)


def test_rotors_0_and_2_yaw_positive():
    h = P.hover_rotor_speed_rad_s
    w = (h + 20.0, h - 20.0, h + 20.0, h - 20.0)
    s = replace(initial_state((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0.0, P, True), rotor_speed_rad_s=w)
    s, _ = run(s, RotorCommand(w), 0.2)
    p, q, r = s.angular_velocity_frd_rad_s
    assert r > 0.01 and abs(p) < 1e-6 and abs(q) < 1e-6
    _, _, yaw = quat_to_euler(s.attitude_q)
    assert yaw > 0.0


def test_rotor_gyroscopic_moment_couples_roll_into_pitch():
    # Net rotor angular momentum along body -z (CCW rotors faster); rolling at +p must produce
    # M = -Omega x h_r with h_r = (0, 0, -J_r sum s_i w_i): My = -p * J_r * sum(s w) < 0.
    params = replace(NO_DRAG, drag_torque_coeff_nm_s2=0.0)   # keep yaw quiet
    h = params.hover_rotor_speed_rad_s
    w = (h + 100.0, h - 100.0, h + 100.0, h - 100.0)
    s = RigidBodyState((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0), w)
    s1, _ = step(s, RotorCommand(w), DT, params)
    expected_qdot = -1.0 * params.rotor_inertia_kg_m2 * 400.0 / params.inertia_kg_m2[1]
    assert (s1.angular_velocity_frd_rad_s[1] / DT) == pytest.approx(expected_qdot, rel=1e-3)


# --- free fall, rotation ---------------------------------------------------------------------------

def test_free_fall_without_rotors_or_drag():
    s0 = RigidBodyState((0.0, 0.0, -100.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                        (0.0, 0.0, 0.0, 0.0))
    t = 2.0
    s, sf = run(s0, RotorCommand((0.0,) * 4), t, NO_DRAG)
    assert (s.position_ned_m[2] + 100.0) == pytest.approx(0.5 * GRAVITY_M_S2 * t * t, rel=1e-3)
    assert s.velocity_ned_m_s[2] == pytest.approx(GRAVITY_M_S2 * t, rel=1e-9)
    assert sf == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)   # an accelerometer in free fall reads 0


def test_torque_free_asymmetric_spin_conserves_momentum_and_energy():
    params = replace(NO_DRAG, rotor_inertia_kg_m2=0.0)
    inertia = params.inertia_kg_m2
    s = RigidBodyState((0.0, 0.0, -100.0), (0.0, 0.0, 0.0), euler_to_quat(0.2, -0.1, 0.5),
                       (1.5, -0.7, 2.5), (0.0, 0.0, 0.0, 0.0))

    def momentum_world(st: RigidBodyState):
        w = st.angular_velocity_frd_rad_s
        return quat_rotate(st.attitude_q, tuple(inertia[i] * w[i] for i in range(3)))

    def energy(st: RigidBodyState) -> float:
        w = st.angular_velocity_frd_rad_s
        return 0.5 * sum(inertia[i] * w[i] ** 2 for i in range(3))

    l0, e0 = momentum_world(s), energy(s)
    w0 = s.angular_velocity_frd_rad_s
    s, _ = run(s, RotorCommand((0.0,) * 4), 5.0, params)
    assert math.dist(momentum_world(s), l0) / math.hypot(*l0) < 1e-4
    assert abs(energy(s) - e0) / e0 < 1e-4
    assert math.dist(s.angular_velocity_frd_rad_s, w0) > 0.1     # the body rates did evolve
    assert math.hypot(*s.attitude_q) == pytest.approx(1.0, abs=1e-12)


# --- drag, wind, disturbances ------------------------------------------------------------------------

def test_drag_decelerates_and_wind_pushes():
    s0 = RigidBodyState((0.0, 0.0, -100.0), (10.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                        (P.hover_rotor_speed_rad_s,) * 4)
    s, sf = run(s0, hover_cmd(), 1.0)
    assert 0.0 < s.velocity_ned_m_s[0] < 10.0
    # analytic quadratic drag: v(t) = v0 / (1 + c v0 t / m)
    v_exp = 10.0 / (1.0 + P.drag_coeff_n_s2_m2[0] * 10.0 * 1.0 / P.mass_kg)
    assert s.velocity_ned_m_s[0] == pytest.approx(v_exp, rel=1e-3)
    assert sf[0] < 0.0    # the accelerometer feels the drag backwards
    # at rest in a 5 m/s east wind, the vehicle is pushed east
    s1 = initial_state((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0.0, P, True)
    s1, _ = run(s1, hover_cmd(), 0.5, env=Environment(wind_ned_m_s=(0.0, 5.0, 0.0)))
    assert s1.velocity_ned_m_s[1] > 0.1


def test_disturbance_moment_and_external_force_act():
    s0 = initial_state((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0.0, P, True)
    m = (0.039, 0.0, 0.0)
    s, _ = run(s0, hover_cmd(), 0.1, env=Environment(disturbance_moment_frd_nm=m))
    assert s.angular_velocity_frd_rad_s[0] == pytest.approx(0.1 * m[0] / P.inertia_kg_m2[0], rel=1e-3)
    # a supporting force equal to the weight keeps a rotor-less body still; the accelerometer feels it
    s2 = replace(s0, rotor_speed_rad_s=(0.0,) * 4)
    env = Environment(external_force_ned_n=(0.0, 0.0, -P.mass_kg * GRAVITY_M_S2))
    s2, sf = run(s2, RotorCommand((0.0,) * 4), 1.0, env=env)
    assert abs(s2.position_ned_m[2] + 10.0) < 1e-9
    assert sf == pytest.approx((0.0, 0.0, -GRAVITY_M_S2), abs=1e-9)


def test_paper_eq19_values():
    i = P.inertia_kg_m2
    assert paper_eq19_moment_frd_nm(0.0, i) == pytest.approx((i[0], 2 * i[1], i[2]))
    t = math.pi / 10.0    # sin 5t = 1, cos 5t = 0
    assert paper_eq19_moment_frd_nm(t, i) == pytest.approx((2 * i[0], i[1], i[2]), abs=1e-12)
    assert moment_model("none")(1.0, i) == (0.0, 0.0, 0.0)
    with pytest.raises(DisturbanceError):
        moment_model("bogus")


def test_bad_dt_raises():
    s0 = initial_state((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0.0, P, True)
    with pytest.raises(DynamicsError):
        step(s0, hover_cmd(), 0.0, P)


def test_wind_model_statistics_and_determinism():
    w = WindModel((3.0, -1.0, 0.0), gust_m_s=1.5, seed=7, time_constant_s=2.0)
    samples = [w.wind_ned_m_s(k * 0.01) for k in range(60000)]     # 600 s
    north = [s[0] for s in samples]
    assert statistics.fmean(north) == pytest.approx(3.0, abs=0.35)
    assert statistics.pstdev(north) == pytest.approx(1.5, rel=0.2)
    # correlated: consecutive 10 ms samples nearly equal, samples 20 s apart nearly independent
    lag1 = statistics.correlation(north[:-1], north[1:])
    lag_far = statistics.correlation(north[:-2000], north[2000:])
    assert lag1 > 0.99 and abs(lag_far) < 0.2
    w2 = WindModel((3.0, -1.0, 0.0), gust_m_s=1.5, seed=7, time_constant_s=2.0)
    assert [w2.wind_ned_m_s(k * 0.01) for k in range(100)] == samples[:100]
    calm = WindModel((1.0, 2.0, 0.0), gust_m_s=0.0, seed=1)
    assert calm.wind_ned_m_s(5.0) == (1.0, 2.0, 0.0)
    with pytest.raises(DisturbanceError):
        calm.wind_ned_m_s(1.0)


# --- contact ---------------------------------------------------------------------------------------

ROOF = (2.0, 1.5)
ROOF_Z = -2.0


def platform_at(t: float, north: float = 20.0, v_north: float = 3.0) -> PlatformState:
    return PlatformState(t, (north + v_north * t, 5.0, ROOF_Z), (v_north, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)


def vehicle(pos, vel, q=(1.0, 0.0, 0.0, 0.0), rotors=(300.0,) * 4) -> RigidBodyState:
    return RigidBodyState(pos, vel, q, (0.0, 0.0, 0.0), rotors)


def test_soft_roof_touchdown_latches_and_follows_platform():
    cm = ContactModel(P, ROOF)
    plat0 = platform_at(0.0)
    above = vehicle((20.3, 5.1, ROOF_Z - GEAR_HEIGHT_M - 0.01), (3.2, 0.1, 0.5))
    assert cm.update(0.0, above, plat0).status is ContactStatus.AIRBORNE
    touch = vehicle((20.31, 5.1, ROOF_Z - GEAR_HEIGHT_M + 0.001), (3.2, 0.1, 0.5),
                    q=euler_to_quat(0.05, 0.0, 0.0))
    plat1 = platform_at(0.01)
    res = cm.update(0.01, touch, plat1)
    assert res.status is ContactStatus.ON_ROOF and res.new_event
    ev = res.event
    assert ev is not None and ev.kind == "roof"
    assert ev.relative_position_ned_m[0] == pytest.approx(20.31 - plat1.position_ned_m[0])
    assert ev.relative_velocity_ned_m_s == pytest.approx((0.2, 0.1, 0.5))
    assert ev.extra["tilt_deg"] == pytest.approx(math.degrees(0.05), rel=1e-6)
    # latched: follows the platform for seconds, whatever the dynamics did
    plat5 = platform_at(5.0)
    res5 = cm.update(5.0, touch, plat5)
    fs = res5.forced_state
    assert res5.status is ContactStatus.ON_ROOF and fs is not None and not res5.new_event
    assert fs.position_ned_m[0] - plat5.position_ned_m[0] == pytest.approx(ev.relative_position_ned_m[0])
    assert fs.position_ned_m[2] == pytest.approx(ROOF_Z - GEAR_HEIGHT_M)
    assert fs.velocity_ned_m_s == pytest.approx(plat5.velocity_ned_m_s)
    roll, pitch, _ = quat_to_euler(fs.attitude_q)
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    # the reaction holds the vehicle against gravity minus rotor thrust
    thrust, _ = rotor_wrench(P, fs.rotor_speed_rad_s)
    assert res5.reaction_force_ned_n[2] == pytest.approx(-(P.mass_kg * GRAVITY_M_S2 - thrust))


def test_latched_state_turns_with_a_turning_platform():
    cm = ContactModel(P, ROOF)
    heading_rate = 0.2
    def plat(t):
        h = heading_rate * t
        return PlatformState(t, (0.0, 0.0, ROOF_Z), (5 * math.cos(h), 5 * math.sin(h), 0.0),
                             (-5 * heading_rate * math.sin(h), 5 * heading_rate * math.cos(h), 0.0), h)
    cm.update(0.0, vehicle((0.5, 0.0, ROOF_Z - GEAR_HEIGHT_M - 0.01), (5.0, 0.0, 0.3)), plat(0.0))
    res = cm.update(0.001, vehicle((0.5, 0.0, ROOF_Z - GEAR_HEIGHT_M), (5.0, 0.0, 0.3)), plat(0.001))
    assert res.status is ContactStatus.ON_ROOF
    t = math.pi / 2 / heading_rate            # platform turned 90 deg: offset now points east
    fs = cm.update(t, res.forced_state, plat(t)).forced_state
    assert fs.position_ned_m[:2] == pytest.approx((0.0, 0.5), abs=1e-3)
    assert fs.angular_velocity_frd_rad_s[2] == pytest.approx(heading_rate)
    assert quat_to_euler(fs.attitude_q)[2] == pytest.approx(math.pi / 2, abs=1e-3)


def test_violent_roof_touch_is_crash():
    cm = ContactModel(P, ROOF)
    cm.update(0.0, vehicle((20.0, 5.0, ROOF_Z - GEAR_HEIGHT_M - 0.01), (3.0, 0.0, 4.0)), platform_at(0.0))
    res = cm.update(0.003, vehicle((20.0, 5.0, ROOF_Z - GEAR_HEIGHT_M + 0.002), (3.0, 0.0, 4.0)),
                    platform_at(0.003))
    assert res.status is ContactStatus.CRASHED and res.event.kind == "roof"
    # crash is terminal
    assert cm.update(1.0, vehicle((0.0, 0.0, -30.0), (0.0, 0.0, 0.0)), platform_at(1.0)).status \
        is ContactStatus.CRASHED


def test_touch_outside_footprint_on_platform_side_is_crash():
    cm = ContactModel(P, ROOF)
    # beside the roof (1.1 m across the heading: outside the 0.75 m half-width, gear overlaps), below it
    side = (20.0, 5.0 + 0.75 + 0.1, ROOF_Z + 0.5)
    assert cm.update(0.0, vehicle((20.0, 7.0, ROOF_Z + 0.5), (0.0, -2.0, 0.0)), platform_at(0.0, v_north=0)
                     ).status is ContactStatus.AIRBORNE
    res = cm.update(0.01, vehicle(side, (0.0, -2.0, 0.0)), platform_at(0.01, v_north=0))
    assert res.status is ContactStatus.CRASHED and res.event.kind == "platform_side"
    # descending onto the roof edge with the centre outside the footprint is a side crash too
    cm2 = ContactModel(P, ROOF)
    edge = (20.0 + 1.0 + 0.1, 5.0)
    cm2.update(0.0, vehicle((*edge, ROOF_Z - GEAR_HEIGHT_M - 0.01), (0.0, 0.0, 0.3)),
               platform_at(0.0, v_north=0))
    res2 = cm2.update(0.05, vehicle((*edge, ROOF_Z - GEAR_HEIGHT_M + 0.005), (0.0, 0.0, 0.3)),
                      platform_at(0.05, v_north=0))
    assert res2.status is ContactStatus.CRASHED and res2.event.kind == "platform_side"


def test_hard_ground_touch_is_crash_and_soft_one_rests():
    far = platform_at(0.0, north=500.0)
    hard = ContactModel(P, ROOF)
    res = hard.update(0.0, vehicle((0.0, 0.0, -GEAR_HEIGHT_M + 0.01), (0.0, 0.0, 2.5)), far)
    assert res.status is ContactStatus.CRASHED and res.event.kind == "ground"
    fast = ContactModel(P, ROOF)
    assert fast.update(0.0, vehicle((0.0, 0.0, -GEAR_HEIGHT_M + 0.01), (2.0, 0.0, 0.3)), far).status \
        is ContactStatus.CRASHED
    soft = ContactModel(P, ROOF)
    res = soft.update(0.0, vehicle((0.0, 0.0, -GEAR_HEIGHT_M + 0.01), (0.1, 0.0, 0.4)), far)
    assert res.status is ContactStatus.ON_GROUND
    assert res.forced_state.position_ned_m[2] == pytest.approx(-GEAR_HEIGHT_M)
    assert res.forced_state.velocity_ned_m_s == (0.0, 0.0, 0.0)


def test_resting_on_ground_at_home_then_takeoff():
    far = platform_at(0.0, north=500.0, v_north=0.0)
    cm = ContactModel(P, ROOF)
    s = initial_state((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.3, P, airborne=False)   # scenario z = 0
    reaction = (0.0, 0.0, 0.0)
    for k in range(2000):                                       # 2 s on the ground, motors idle
        s, _ = step(s, RotorCommand((0.0,) * 4), DT, P, Environment(external_force_ned_n=reaction))
        res = cm.update((k + 1) * DT, s, far)
        assert res.status is ContactStatus.ON_GROUND
        s, reaction = res.forced_state, res.reaction_force_ned_n
    assert s.position_ned_m[2] == pytest.approx(-GEAR_HEIGHT_M)
    assert reaction[2] == pytest.approx(-P.mass_kg * GRAVITY_M_S2)
    # spin up above hover: lifts off and climbs
    cmd = RotorCommand((1.1 * P.hover_rotor_speed_rad_s,) * 4)
    statuses = []
    for k in range(1000):
        env = Environment(external_force_ned_n=reaction)
        s, _ = step(s, cmd, DT, P, env)
        res = cm.update(2.0 + (k + 1) * DT, s, far)
        statuses.append(res.status)
        if res.forced_state is not None:
            s = res.forced_state
        reaction = res.reaction_force_ned_n
    assert statuses[-1] is ContactStatus.AIRBORNE
    assert s.position_ned_m[2] < -GEAR_HEIGHT_M - 0.1 and s.velocity_ned_m_s[2] < 0.0
    assert [e.kind for e in cm.events] == ["ground"]


def test_release_frees_the_vehicle():
    cm = ContactModel(P, ROOF)
    cm.update(0.0, vehicle((20.0, 5.0, ROOF_Z - GEAR_HEIGHT_M - 0.01), (3.0, 0.0, 0.2)), platform_at(0.0))
    assert cm.update(0.01, vehicle((20.03, 5.0, ROOF_Z - GEAR_HEIGHT_M), (3.0, 0.0, 0.2)),
                     platform_at(0.01)).status is ContactStatus.ON_ROOF
    cm.release()
    res = cm.update(0.02, vehicle((20.06, 5.0, ROOF_Z - GEAR_HEIGHT_M), (3.0, 0.0, -0.5)), platform_at(0.02))
    assert res.status is ContactStatus.AIRBORNE
