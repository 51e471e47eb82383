"""systemd/*.service pass `systemd-analyze verify` (not skipped: it is part of the tool chain here).

verify checks that every Exec* binary exists, so the units are checked as installed: copied to a temp
dir with /opt/companion (the documented install prefix) rewritten to this checkout and its venv.
"""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
UNITS = ("companion.service", "sitl.service")
ANALYZE = shutil.which("systemd-analyze") or "/usr/bin/systemd-analyze"


def _installed(tmp: Path) -> list[Path]:
    venv_bin = Path(sys.executable).parent
    out = []
    for name in UNITS:
        text = (ROOT / "systemd" / name).read_text()
        text = text.replace("/opt/companion/.venv/bin/", f"{venv_bin}/").replace("/opt/companion", str(ROOT))
        p = tmp / name
        p.write_text(text)
        out.append(p)
    return out


def test_units_verify_clean(tmp_path: Path) -> None:
    units = _installed(tmp_path)
    out = subprocess.run([ANALYZE, "verify", *map(str, units)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stderr.strip() == "", out.stderr  # not even a warning (unknown key, missing binary, ...)


def test_verify_catches_a_broken_unit(tmp_path: Path) -> None:
    unit = _installed(tmp_path)[0]
    unit.write_text(unit.read_text().replace("NoNewPrivileges=", "NoNewPrivilege="))
    out = subprocess.run([ANALYZE, "verify", str(unit)], capture_output=True, text=True, timeout=120)
    assert "Unknown key" in out.stderr


def _service(name: str) -> dict[str, str]:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read(ROOT / "systemd" / name)
    return dict(cp["Service"])


def test_companion_unit_contract() -> None:
    s = _service("companion.service")
    assert s["Type"] == "notify" and s["Restart"] == "on-failure" and int(s["WatchdogSec"]) >= 2
    assert s["User"] == "companion" and s["NoNewPrivileges"] == "yes" and s["ProtectSystem"] == "strict"
    assert s["RuntimeDirectory"] == "companion" and "/var/log/companion" in s["ReadWritePaths"]
    assert "companion run --config /etc/companion/companion.toml" in s["ExecStart"]
    assert "config check" in s["ExecStartPre"]
    # the one capability kept: the setpoint stream's thread at [budget] stream_nice (below the service's)
    assert s["CapabilityBoundingSet"] == s["AmbientCapabilities"] == "CAP_SYS_NICE"
    # the service's watchdog period (1 s by default) stays well inside WatchdogSec
    from companion.appconfig import load_app_config

    assert (
        load_app_config(ROOT / "config/companion.toml").service.watchdog_period_s <= int(s["WatchdogSec"]) / 2
    )
