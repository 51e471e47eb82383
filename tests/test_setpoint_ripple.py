"""The autopilot holds a position setpoint for the whole setpoint period (PX4's MulticopterPositionControl:
no extrapolation) while the vehicle flies on, so its position loop ramps after it and resets at the next
setpoint: at speed, a tilt sawtooth at the setpoint rate. Sim A (the vehicle at up to 11 m/s, 50 Hz),
sensor noise and the eq. 19 moments off so that only the setpoints move the loops: position setpoints make
the attitude setpoint swing by several degrees every 20 ms and the rotor commands swing across their
range; velocity setpoints (the position closed by the companion) hold still. Why the road profile flies
velocity setpoints (docs/guidance.md#setpoints)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from companion.common.configio import load_toml
from companion.guidance import GuidanceConfig
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import scenario_from_dict

SIM_A = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "sim_a_straight.toml"
WINDOW_S = (5.0, 7.0)          # SEARCHING at ~11 m/s


def _fly(policy: str) -> tuple[dict, list[float], list[float]]:
    d = load_toml(SIM_A)
    d["mission"]["vision"] = False
    d["sensors"]["noise"] = False
    d["disturbance"]["moments"] = "none"
    cfg = GuidanceConfig()
    cfg = dataclasses.replace(cfg, budget=dataclasses.replace(cfg.budget, velocity_setpoints=policy))
    lock = LockstepLanding(scenario_from_dict(d, "ripple"), seed=1, config=cfg)
    fc = lock.sim.fc
    pitch_sp: list[float] = []
    rotor_steps: list[float] = []
    prev: list[float | None] = [None]
    update = fc.update

    def recorded(t_s, est, imu, setpoint, armed, ground_idle=False):   # type: ignore[no-untyped-def]
        out = update(t_s, est, imu, setpoint, armed, ground_idle)
        if WINDOW_S[0] <= t_s < WINDOW_S[1] and fc._att_sp is not None:
            w, x, y, z = fc._att_sp.attitude_q
            pitch_sp.append(math.degrees(math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))))
            w0 = out.rotor_speed_rad_s[0]
            if prev[0] is not None:
                rotor_steps.append(abs(w0 - prev[0]))
            prev[0] = w0
        return out

    fc.update = recorded  # type: ignore[method-assign]
    rep = build_report(lock.run())
    return rep, pitch_sp, rotor_steps


def _p90(xs: list[float]) -> float:
    return sorted(xs)[int(0.9 * len(xs))]


def test_position_setpoints_at_speed_make_a_tilt_sawtooth_and_velocity_setpoints_do_not() -> None:
    pos, pos_pitch, pos_rotor = _fly("never")
    vel, vel_pitch, vel_rotor = _fly("always")
    assert pos["success"] and vel["success"], (pos["touchdown"], vel["touchdown"])
    # the attitude setpoint's swing between consecutive outer-loop updates (4 ms)
    swing_pos = _p90([abs(b - a) for a, b in zip(pos_pitch, pos_pitch[1:], strict=False)])
    swing_vel = _p90([abs(b - a) for a, b in zip(vel_pitch, vel_pitch[1:], strict=False)])
    assert swing_pos > 5.0 and swing_vel < 0.5, (swing_pos, swing_vel)
    # rotor 0's command, tick to tick (2 ms)
    assert _p90(pos_rotor) > 300.0 and _p90(vel_rotor) < 50.0, (_p90(pos_rotor), _p90(vel_rotor))
