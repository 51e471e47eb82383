"""Scenario files: every shipped file loads; malformed ones name the file, the key and what was expected."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.common.configio import ConfigError
from sitl.scenario import load_scenario, scenario_dir

SHIPPED = sorted(scenario_dir().glob("*.toml"))


def test_paper_scenarios_are_shipped() -> None:
    names = {p.stem for p in SHIPPED}
    assert {"sim_a_straight", "sim_b_figure_eight", "hover"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.name == path.stem
    assert sc.duration_s > 0


def test_sim_a_matches_the_paper() -> None:
    sc = load_scenario("sim_a_straight")
    assert sc.vehicle.initial_position_m == (0.0, -20.0, 20.0)
    assert sc.vehicle.initial_velocity_m_s == (2.0, 0.0, 0.0)
    assert sc.platform.initial_position_m == (50.0, 7.0, 2.0)
    assert sc.platform.speed_m_s == 3.0 and sc.platform.path == "straight"
    assert sc.disturbance.moments == "paper_eq19"
    assert sc.vehicle.mass_kg == 0.96 and sc.vehicle.inertia_kg_m2 == (0.039, 0.034, 0.071)


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, key, expected", [
    ('name = "x"\n[vehicle]\nmass_kg = -1\n', "vehicle.mass_kg", "in [0.05, 50] kg"),
    ('name = "x"\n[vehicle]\nmas_kg = 1\n', "vehicle.mas_kg", "a known key"),
    ('name = "x"\n[platform]\npath = "zigzag"\n', "platform.path", "one of straight"),
    ('name = "x"\n[platform]\ninitial_position_m = [1, 2]\n', "platform.initial_position_m", "3 numbers"),
    ('name = "x"\n[sensors]\nnoise = "yes"\n', "sensors.noise", "true or false"),
    ('name = "x"\nduration_s = 0\n', "duration_s", "in [0.1, 3600] s"),
    ('name = "x"\nvehicle = 3\n', "vehicle", "a table"),
    ('duration_s = 5\n', "name", "required"),
    ('name = "x"\n[limits]\nattitude_deg = 100\n', "limits.attitude_deg", "in [0, 90] deg"),
    ('name = "x"\n[autopilot]\nposition_gain_1_s = 12\n', "autopilot.position_gain_1_s", "in [0, 10] 1/s"),
])
def test_malformed_scenarios_name_file_key_and_expectation(tmp_path: Path, text: str, key: str,
                                                           expected: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    e = ei.value
    assert e.file == str(p) and e.key == key
    assert expected in str(e) and str(p) in str(e)


def test_toml_syntax_error_names_the_file(tmp_path: Path) -> None:
    p = _write(tmp_path, "name = \n")
    with pytest.raises(ConfigError, match="bad.toml"):
        load_scenario(p)


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_scenario("no_such_scenario")


def test_cli_reports_config_errors_with_exit_code_2(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from sitl.cli import main
    p = _write(tmp_path, 'name = "x"\n[vehicle]\nmass_kg = "heavy"\n')
    assert main(["fly", str(p)]) == 2
    err = capsys.readouterr().err
    assert "vehicle.mass_kg" in err and "bad.toml" in err


def test_the_airframe_position_gain_sets_the_autopilot_parameter(tmp_path: Path) -> None:
    """`[autopilot] position_gain_1_s` is the airframe's INDI_POS_KP default (PX4: an airframe file's
    MPC_XY_P): the controller flies it and the parameter protocol reports it; the default is the
    firmware's."""
    from sitl.autopilot.indi import IndiGains
    from sitl.simulation import Simulation
    p = _write(tmp_path, 'name = "x"\n[autopilot]\nposition_gain_1_s = 1.5\n')
    sim = Simulation(load_scenario(p), seed=0)
    assert sim.fc.gains.pos_kp == 1.5 and sim.param_store.get("INDI_POS_KP") == 1.5
    plain = Simulation(load_scenario("sim_a_straight"), seed=0)
    assert plain.fc.gains.pos_kp == IndiGains().pos_kp == plain.param_store.get("INDI_POS_KP") == 3.0
    roads = ("road_20", "road_30", "campaign_road")
    assert all(load_scenario(n).autopilot.position_gain_1_s == 1.5 for n in roads)
