"""Sensor noise levels as a scenario key (``[sensors] noise_scale``, campaign range
``sensor_noise_scale``): the sensor models scale, the default is unchanged, and a landing with a much
worse sensor set still ends within the limits or safely."""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import pytest

from companion.common.configio import ConfigError, load_toml
from sitl.harness.campaign import variant_data
from sitl.harness.lockstep import LockstepLanding
from sitl.harness.report import build_report
from sitl.scenario import load_scenario, scenario_from_dict
from sitl.sensors import ACCEL_NOISE_M_S2, GPS_NOISE_HORIZONTAL_M, SensorSuite
from sitl.types import QuadrotorParams, RigidBodyState

ROOT = Path(__file__).resolve().parent.parent
SIM_A = ROOT / "config" / "scenarios" / "sim_a_straight.toml"
HOVER = RigidBodyState((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                       (0.0, 0.0, 0.0, 0.0))


def _accel_std(scale: float) -> float:
    s = SensorSuite(QuadrotorParams(), seed=3, noise=True, noise_scale=scale)
    xs = [s.imu(k * 0.002, HOVER, (0.0, 0.0, -9.80665)).specific_force_frd_m_s2[0] for k in range(4000)]
    return statistics.pstdev(xs)


def test_noise_scale_scales_every_sensor() -> None:
    assert _accel_std(1.0) == pytest.approx(ACCEL_NOISE_M_S2, rel=0.1)
    assert _accel_std(3.0) == pytest.approx(3.0 * ACCEL_NOISE_M_S2, rel=0.1)
    assert _accel_std(0.0) == 0.0
    s = SensorSuite(QuadrotorParams(), seed=3, noise=True, gps_profile="standard", noise_scale=2.0)
    assert s.gps_profile.noise_horizontal_m == pytest.approx(2.0 * GPS_NOISE_HORIZONTAL_M)
    with pytest.raises(ValueError, match="noise_scale"):
        SensorSuite(QuadrotorParams(), seed=3, noise=True, noise_scale=math.nan)


def test_scenario_key_is_validated_and_the_default_is_one() -> None:
    assert load_scenario(SIM_A).sensors.noise_scale == 1.0
    d = load_toml(SIM_A)
    d["sensors"]["noise_scale"] = 11.0
    with pytest.raises(ConfigError, match="sensors.noise_scale"):
        scenario_from_dict(d, "bad")


def test_campaign_draws_the_noise_scale_without_reshuffling_the_other_draws() -> None:
    base = load_toml(ROOT / "config" / "scenarios" / "campaign_ab.toml")
    sc = scenario_from_dict(base, "campaign")
    plain = variant_data(base, 7, sc)
    base2 = {**base, "campaign": {**base["campaign"], "sensor_noise_scale": [0.5, 3.0]}}
    noisy = variant_data(base2, 7, scenario_from_dict(base2, "campaign"))
    assert 0.5 <= noisy["sensors"]["noise_scale"] <= 3.0
    assert noisy["platform"] == plain["platform"] and noisy["vehicle"] == plain["vehicle"]
    assert noisy["disturbance"] == plain["disturbance"]


@pytest.mark.slow
def test_landing_with_three_times_the_sensor_noise_ends_within_the_limits() -> None:
    d = load_toml(SIM_A)
    d["mission"]["vision"] = False
    d["sensors"]["noise_scale"] = 3.0
    run = LockstepLanding(scenario_from_dict(d, "noisy"), seed=1).run()
    rep = build_report(run)
    assert rep["outcome"] == "landed" and rep["success"], rep["touchdown"]
    assert not [e for _, e in run.guidance.log.events if e.startswith("setpoint refused")]
