"""2-axis stabilised gimbal device: stabilisation, limits, lag, modes, noise, MAVLink helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from companion.common.frames import euler_to_quat, quat_rotate, wrap_pi
from sitl.camera.model import pointing_vector_ned
from sitl.gimbal import (
    GimbalCommand,
    GimbalDevice,
    GimbalError,
    GimbalParams,
    camera_pose_for,
)
from sitl.mavlink.gimbal_messages import (
    attitude_status_message,
    command_from_message,
    device_information_message,
    manager_information_message,
)

DT = 0.005
LEVEL = euler_to_quat(0.0, 0.0, 0.0)
ZERO = (0.0, 0.0, 0.0)


def _run(dev: GimbalDevice, seconds: float, q=LEVEL, t0: float = 0.0):  # noqa: ANN001, ANN202
    st = None
    for k in range(int(round(seconds / DT))):
        st = dev.step(t0 + (k + 1) * DT, DT, q, ZERO)
    return st


def _axis_error_deg(st, pitch: float, yaw: float) -> float:  # noqa: ANN001
    f = np.array(quat_rotate(st.q_pod_to_ned, (1.0, 0.0, 0.0)))
    return math.degrees(math.acos(min(1.0, float(f @ np.array(pointing_vector_ned(pitch, yaw))))))


def test_holds_earth_pointing_while_vehicle_rolls_and_pitches() -> None:
    dev = GimbalDevice(seed=1)
    pitch, yaw = math.radians(-60.0), math.radians(30.0)
    dev.command(GimbalCommand(pitch_rad=pitch, yaw_rad=yaw))
    worst, t = 0.0, 0.0
    for _ in range(int(4.5 / DT)):
        t += DT
        roll = math.radians(15.0) * math.sin(2 * math.pi * 1.0 * t)
        pit = math.radians(12.0) * math.sin(2 * math.pi * 0.7 * t + 1.0)
        yv = 0.3 * t
        q = euler_to_quat(roll, pit, yv)
        w = (math.radians(15.0) * 2 * math.pi * math.cos(2 * math.pi * t), 0.0, 0.3)
        st = dev.step(t, DT, q, w)
        if t < 1.5:
            continue
        worst = max(worst, _axis_error_deg(st, pitch, yaw))
    assert worst < 0.05, worst
    assert st.pitch_earth_rad == pytest.approx(pitch, abs=1e-3)
    assert wrap_pi(st.yaw_earth_rad - yaw) == pytest.approx(0.0, abs=1e-3)
    assert abs(st.roll_earth_rad) > 1e-3  # the leftover roll a 2-axis pod cannot remove


def test_nadir_held_with_pitching_vehicle_without_yaw_flips() -> None:
    """Nadir with a tilting vehicle: the pitch joint goes past -90 deg instead of flipping the yaw joint.
    (Near, but not at, nadir a yaw-pitch pod has gimbal lock: the yaw joint must swing fast and the
    pointing error can reach ~1-2 deg while the joints are rate limited; documented, not tested.)"""
    dev = GimbalDevice()
    dev.command(GimbalCommand(pitch_rad=-math.pi / 2, yaw_rad=0.0))
    t, worst, jumps, last, min_pitch_joint = 0.0, 0.0, 0.0, None, 0.0
    for _ in range(int(4.0 / DT)):
        t += DT
        q = euler_to_quat(math.radians(8.0) * math.sin(3 * t), math.radians(10.0) * math.sin(2 * t), 0.2)
        st = dev.step(t, DT, q, ZERO)
        if t < 1.0:
            continue
        worst = max(worst, _axis_error_deg(st, -math.pi / 2, 0.0))
        if last is not None:
            jumps = max(jumps, abs(st.joint_yaw_rad - last))
        last = st.joint_yaw_rad
        min_pitch_joint = min(min_pitch_joint, st.joint_pitch_rad)
    assert worst < 0.05 and jumps < math.radians(5.0)
    assert math.degrees(min_pitch_joint) < -95.0


def test_slew_rate_limit_and_angle_limits() -> None:
    p = GimbalParams(time_constant_s=0.0)
    dev = GimbalDevice(p)
    dev.command(GimbalCommand(pitch_rad=0.0, yaw_rad=0.0))
    _run(dev, 0.2)
    dev.command(GimbalCommand(pitch_rad=0.0, yaw_rad=math.radians(170.0)))
    st = _run(dev, 0.5, t0=0.2)
    assert math.degrees(st.yaw_earth_rad) == pytest.approx(90.0, abs=1.5)  # 180 deg/s for 0.5 s
    st = _run(dev, 0.5, t0=0.7)
    assert math.degrees(st.yaw_earth_rad) == pytest.approx(170.0, abs=0.5)
    dev.command(GimbalCommand(pitch_rad=math.radians(-150.0)))
    st = _run(dev, 1.5, t0=1.2)
    assert math.degrees(st.pitch_earth_rad) == pytest.approx(-90.0, abs=0.5)
    dev.command(GimbalCommand(pitch_rad=math.radians(60.0)))
    st = _run(dev, 1.5, t0=2.7)
    assert math.degrees(st.pitch_earth_rad) == pytest.approx(30.0, abs=0.5)


def test_joint_limits_for_non_continuous_yaw_and_joint_rate_limit() -> None:
    p = GimbalParams(yaw_continuous=False, yaw_joint_limit_rad=math.radians(90.0))
    dev = GimbalDevice(p)
    dev.command(GimbalCommand(pitch_rad=math.radians(-20.0), yaw_rad=math.radians(150.0)))
    st = _run(dev, 2.0)
    assert st.at_yaw_limit and math.degrees(st.joint_yaw_rad) == pytest.approx(90.0)
    assert st.pointing_error_rad > math.radians(30.0)
    # a fast vehicle yaw (600 deg/s) outruns the 360 deg/s joints: stabilisation saturates
    dev = GimbalDevice()
    dev.command(GimbalCommand(pitch_rad=-0.3, yaw_rad=0.0))
    _run(dev, 0.5)
    t, yv, sat = 0.5, 0.0, False
    for _ in range(40):
        t += DT
        yv += math.radians(600.0) * DT
        st = dev.step(t, DT, euler_to_quat(0.0, 0.0, yv), (0.0, 0.0, math.radians(600.0)))
        sat |= st.joint_rate_limited
        assert abs(st.joint_yaw_rate_rad_s) <= math.radians(360.0) + 1e-9
    assert sat and st.pointing_error_rad > math.radians(5.0)


def test_first_order_lag() -> None:
    dev = GimbalDevice(GimbalParams(time_constant_s=0.03))
    dev.command(GimbalCommand(pitch_rad=0.0, yaw_rad=0.0))
    _run(dev, 0.3)
    step = math.radians(2.0)
    dev.command(GimbalCommand(pitch_rad=step, yaw_rad=0.0))
    st = _run(dev, 0.03, t0=0.3)
    assert st.pitch_earth_rad / step == pytest.approx(1.0 - math.exp(-1.0), abs=0.03)
    st = _run(dev, 0.3, t0=0.33)
    assert st.pitch_earth_rad == pytest.approx(step, abs=1e-4)


def test_rate_mode_and_vehicle_frame_yaw() -> None:
    dev = GimbalDevice()
    dev.command(GimbalCommand(pitch_rad=-0.5, yaw_rad=0.0))
    _run(dev, 0.5)
    dev.command(GimbalCommand(pitch_rate_rad_s=math.radians(10.0), yaw_rate_rad_s=math.radians(-20.0)))
    st = _run(dev, 1.0, t0=0.5)
    assert math.degrees(st.pitch_earth_rad) == pytest.approx(math.degrees(-0.5) + 10.0, abs=0.6)
    assert math.degrees(st.yaw_earth_rad) == pytest.approx(-20.0, abs=1.0)
    # yaw relative to the vehicle: follows its heading
    dev.command(GimbalCommand(pitch_rad=-0.5, yaw_rad=math.radians(10.0), yaw_in_vehicle_frame=True))
    t = 1.5
    for _ in range(400):
        t += DT
        st = dev.step(t, DT, euler_to_quat(0.0, 0.0, 0.5 * (t - 1.5)), (0.0, 0.0, 0.5))
    assert wrap_pi(st.yaw_earth_rad - (0.5 * (t - 1.5) + math.radians(10.0))) == pytest.approx(0.0, abs=0.02)
    assert st.yaw_in_vehicle_frame


def test_measurement_noise_seeded() -> None:
    def series(seed: int) -> np.ndarray:
        dev = GimbalDevice(seed=seed)
        dev.command(GimbalCommand(pitch_rad=-0.4, yaw_rad=0.2))
        out = []
        for k in range(400):
            st = dev.step((k + 1) * DT, DT, LEVEL, ZERO)
            out.append(
                (
                    st.encoder_pitch_rad - st.joint_pitch_rad,
                    st.gyro_pod_rad_s[1] - st.angular_velocity_pod_rad_s[1],
                )
            )
        return np.array(out)

    a, b, c = series(4), series(4), series(5)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    p = GimbalParams()
    assert np.std(a[:, 0]) == pytest.approx(p.encoder_noise_rad, rel=0.2)
    assert np.std(a[:, 1]) == pytest.approx(p.gyro_noise_rad_s, rel=0.2)
    with pytest.raises(GimbalError):
        GimbalDevice().step(0.0, -1.0, LEVEL, ZERO)


def test_camera_pose_for_state_matches_pointing() -> None:
    dev = GimbalDevice()
    dev.command(GimbalCommand(pitch_rad=-1.0, yaw_rad=0.7))
    q = euler_to_quat(0.1, -0.05, 0.3)
    st = _run(dev, 1.0, q)
    pose = camera_pose_for(st, (0.0, 0.0, -10.0), q)
    assert np.allclose(pose.optical_axis_ned, pointing_vector_ned(-1.0, 0.7), atol=1e-6)


def test_mavlink_messages_pack_and_parse() -> None:
    link = mav.MAVLink(None, srcSystem=1, srcComponent=154)
    dev = GimbalDevice()
    dev.command(GimbalCommand(pitch_rad=-0.8, yaw_rad=0.4))
    q = euler_to_quat(0.0, 0.0, 0.2)
    st = _run(dev, 1.0, q)
    p = GimbalParams()
    for msg in (
        attitude_status_message(st, q, ZERO),
        manager_information_message(p, 1.0),
        device_information_message(p, 1.0),
    ):
        buf = msg.pack(link)
        back = link.decode(bytearray(buf))
        assert back.get_type() == msg.get_type()
    status = link.decode(bytearray(attitude_status_message(st, q, ZERO).pack(link)))
    assert status.flags & 64 and status.delta_yaw == pytest.approx(0.2, abs=1e-6)
    fa = quat_rotate(tuple(status.q), (1.0, 0.0, 0.0))
    assert np.allclose(fa, pointing_vector_ned(-0.8, 0.4), atol=3e-3)

    nan = float("nan")
    cmd = command_from_message(
        mav.MAVLink_gimbal_manager_set_pitchyaw_message(1, 154, 16, 0, -0.5, nan, nan, 0.1)
    )
    assert cmd.pitch_rad == -0.5 and math.isnan(cmd.yaw_rad) and cmd.yaw_rate_rad_s == pytest.approx(0.1)
    assert not cmd.yaw_in_vehicle_frame
    cmd = command_from_message(
        mav.MAVLink_command_long_message(1, 154, 1000, 0, -45.0, 90.0, nan, nan, 32, 0, 0)
    )
    assert cmd.pitch_rad == pytest.approx(math.radians(-45.0)) and cmd.yaw_rad == pytest.approx(math.pi / 2)
    assert cmd.yaw_in_vehicle_frame and math.isnan(cmd.pitch_rate_rad_s)
    qc = euler_to_quat(0.0, -0.6, 1.1)
    cmd = command_from_message(
        mav.MAVLink_gimbal_device_set_attitude_message(1, 154, 64, list(qc), nan, nan, nan)
    )
    assert cmd.pitch_rad == pytest.approx(-0.6) and cmd.yaw_rad == pytest.approx(1.1)
    with pytest.raises(GimbalError):
        command_from_message(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
