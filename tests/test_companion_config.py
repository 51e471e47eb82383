"""config/companion.toml and its schema: validated once at load, errors name file, key and expected."""

from __future__ import annotations

import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib

from companion.appconfig import SCHEMA, default_socket_path, load_app_config, parse_app_config, schema_keys
from companion.common.configio import ConfigError
from companion.guidance import GuidanceConfig, GuidanceKind

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "config/companion.toml"


def test_shipped_config_flies_the_tuned_guidance() -> None:
    cfg = load_app_config(SHIPPED)
    assert cfg.guidance == GuidanceConfig()  # the tuned defaults, what `sitl fly` flies
    assert cfg.link.autopilot_url == "udpin:127.0.0.1:14540" and cfg.link.companion_compid == 191
    assert not cfg.camera.enabled and not cfg.guidance.mission.use_vision
    assert cfg.service.socket_mode == 0o600
    assert cfg.service.log_dir == Path("/var/log/companion")


def test_every_schema_key_is_documented_in_the_shipped_file() -> None:
    text = SHIPPED.read_text()
    for key, f in schema_keys().items():
        table, name = key.rsplit(".", 1)
        assert f"[{table}]" in text, table
        line = next((ln for ln in text.splitlines() if re.match(rf"^#?\s*{name}\s*=", ln)), None)
        assert line is not None, f"{key} missing from {SHIPPED.name}"
        assert "#" in line.split("=", 1)[1], f"{key}: no comment"
        assert f.doc, key  # and in the schema, with its range/unit
        if f.unit:
            assert f.unit in line, (key, f.unit)


def test_the_shipped_files_commented_defaults_are_the_schemas() -> None:
    """A commented-out ``# key = value`` documents the default: it must be the default the code uses."""
    table = None
    for ln in SHIPPED.read_text().splitlines():
        if m := re.match(r"^\[([a-z_.]+)\]", ln):
            table = m.group(1)
            continue
        m = re.match(r"^#\s?([a-z_0-9]+)\s*=\s*(.+?)\s+#\s", ln)
        if m is None or f"{table}.{m.group(1)}" not in schema_keys():
            continue
        f = schema_keys()[f"{table}.{m.group(1)}"]
        got = tomllib.loads(f"x = {m.group(2)}")["x"]
        want = list(f.default) if isinstance(f.default, tuple) else f.default
        tol = {"rel": 1e-4} if isinstance(want, float) else {}    # a float printed rounded
        assert got == pytest.approx(want, **tol), (f"{table}.{m.group(1)}", got, want)


def _load(tmp_path: Path, text: str):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return load_app_config(p), p


def test_overrides_map_onto_the_guidance_dataclasses(tmp_path: Path) -> None:
    cfg, _ = _load(
        tmp_path,
        '[guidance]\nkind = "mpc_fixed_h"\nloop_rate_hz = 50.0\n'
        "[mpc]\na_max_m_s2 = 4.0\nq_a_1_m2 = [1, 2, 3]\n[mission]\nplatform_timeout_s = 2.0\n"
        '[camera]\nsource = "0"\n[service]\nlog_dir = "logs"\ncontrol_socket = "/tmp/x.sock"\n',
    )
    g = cfg.guidance
    assert g.kind is GuidanceKind.MPC_FIXED_H and g.loop_rate_hz == 50.0
    assert g.mpc.a_max_m_s2 == 4.0 and g.mpc.q_a_1_m2 == (1.0, 2.0, 3.0)
    assert g.mission.platform_timeout_s == 2.0 and g.mission.use_vision  # a camera turns vision on
    assert cfg.service.log_dir == tmp_path / "logs"  # relative to the config file
    assert cfg.service.control_socket == Path("/tmp/x.sock")


@pytest.mark.parametrize(
    "text, key, expected",
    [
        ("[link]\nautopilot_url = 14540\n", "link.autopilot_url", "a string"),
        ('[link]\nautopilot_url = "tcp:1.2.3.4:5"\n', "link.autopilot_url", "udpin:HOST:PORT"),
        ("[mpc]\na_max_m_s2 = 60.0\n", "mpc.a_max_m_s2", "in [0.1, 50] m/s^2"),
        ("[mpc]\nh_min_s = 0.5\nh_max_s = 0.4\n", "mpc.h_max_s", "> mpc.h_min_s"),
        ("[mpc]\nfar_h_max_s = 0.5\n", "mpc.far_h_max_s", ">= mpc.h_max_s (1) s"),
        ("[mpc]\nrendezvous_max_s = 0.5\n", "mpc.rendezvous_max_s", "in [1, 600] s"),
        ("[mpc]\nq_a_1_m2 = [0, 0]\n", "mpc.q_a_1_m2", "3 numbers"),
        (
            "[mission]\nlanding_start_distance_m = 20.0\nlanding_exit_distance_m = 10.0\n",
            "mission.landing_exit_distance_m",
            ">= mission.landing_start_distance_m",
        ),
        ("[mission]\nmax_planner_failures = 0\n", "mission.max_planner_failures", "in [1, 1000]"),
        ('[guidance]\nkind = "magic"\n', "guidance.kind", "one of mpc | mpc_fixed_h | baseline"),
        ("[servce]\n", "servce", "a known key"),
        ("[service]\nlog_dirr = 'x'\n", "service.log_dirr", "a known key"),
        ("[gimbal]\npitch_min_deg = 10.0\n", "gimbal.pitch_min_deg", "in [-90, 0] deg"),
        ("service = 3\n", "service", "a table"),
        ('[mpc]\nsolver = "cvxopt"\n', "mpc.solver", "one of daqp | osqp"),
        ('[mpc]\ntime_criterion = "fast"\n', "mpc.time_criterion", "one of effort | paper"),
        ("[limits\n", "(syntax)", "valid TOML"),
    ],
)
def test_bad_files_name_file_key_and_expected(tmp_path: Path, text: str, key: str, expected: str) -> None:
    with pytest.raises(ConfigError) as ei:
        _load(tmp_path, text)
    e = ei.value
    assert e.file == str(tmp_path / "c.toml") and e.key == key, str(e)
    assert expected in e.expected, str(e)
    assert str(e).startswith(f"{tmp_path / 'c.toml'}: key '{key}': expected ")


def test_a_config_error_crosses_a_process_pool_whole() -> None:
    """Campaign workers raise it in a child process: it must unpickle with file, key and expected."""
    e = pickle.loads(pickle.dumps(ConfigError("c.toml", "mpc.a_max_m_s2", "in [0.5, 30] m/s^2", -1.0)))
    assert (e.file, e.key, e.expected, e.got) == ("c.toml", "mpc.a_max_m_s2", "in [0.5, 30] m/s^2", -1.0)
    assert str(e) == "c.toml: key 'mpc.a_max_m_s2': expected in [0.5, 30] m/s^2, got -1.0"


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_app_config("/nonexistent/companion.toml")


def test_default_socket_path_prefers_systemd_runtime_directory() -> None:
    assert default_socket_path({"RUNTIME_DIRECTORY": "/run/companion"}) == Path("/run/companion/control.sock")
    assert default_socket_path({"XDG_RUNTIME_DIR": "/run/user/1000"}) == Path(
        "/run/user/1000/companion/control.sock"
    )
    assert default_socket_path({}).name == "control.sock"


def test_parse_from_memory_uses_cwd_for_relative_paths() -> None:
    cfg = parse_app_config({"service": {"log_dir": "l"}}, "<memory>")
    assert cfg.service.log_dir == Path.cwd() / "l"
    assert set(SCHEMA) == {"link", "camera", "vision", "gimbal", "vehicle", "guidance", "mpc",
                           "touchdown_gate", "touchdown_flare", "mission", "budget", "limits", "service"}


def _check(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion", "config", "check", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_config_check_cli(tmp_path: Path) -> None:
    ok = _check(SHIPPED)
    assert ok.returncode == 0 and ": ok (" in ok.stdout, ok.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[mpc]\nj_max_m_s3 = -1\n")
    out = _check(bad)
    assert out.returncode == 2
    assert f"{bad}: key 'mpc.j_max_m_s3': expected a number in [0.1, 500] m/s^3, got -1" in out.stderr


def test_touchdown_gate_table(tmp_path: Path) -> None:
    cfg, _ = _load(tmp_path, "[touchdown_gate]\nenabled = false\nhold_height_m = 2.0\n")
    assert not cfg.guidance.touchdown_gate.enabled and cfg.guidance.touchdown_gate.hold_height_m == 2.0
    with pytest.raises(ConfigError, match=r"touchdown_gate\.hold_height_m"):
        _load(tmp_path, "[touchdown_gate]\nhold_height_m = 0.0\n")
    with pytest.raises(ConfigError, match="give_up_s"):   # cross-field: give_up_s > max_hold_s
        _load(tmp_path, "[touchdown_gate]\nmax_hold_s = 30.0\ngive_up_s = 10.0\n")
