"""The shell commands of README.md and docs/*.md, run as a user would.

Each command here is the documented string itself (tests/test_docs_commands.py maps every documented
command to the test that runs it and checks the strings here are the documented ones). "As documented"
means: through bash, in a scratch directory that has the repository's config/ linked in, with the venv's
console scripts on the PATH. Where a run differs (free ports instead of the defaults, fewer campaign
runs), the test says so and changes only that.
"""

from __future__ import annotations

import json
import os
import re
import select
import shlex
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


class Shell:
    """A scratch working directory and the environment the documented commands run in."""

    def __init__(self, cwd: Path) -> None:
        self.cwd = cwd
        (cwd / "config").symlink_to(ROOT / "config")
        fallback = cwd / ".bin"   # `sitl` / `companion` when the venv has no console scripts
        fallback.mkdir()
        for name in ("sitl", "companion"):
            p = fallback / name
            p.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m {name} "$@"\n')
            p.chmod(0o755)
        (fallback / "python").symlink_to(sys.executable)
        pythonpath = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
        self.env = dict(os.environ, PATH=os.pathsep.join([str(BIN), str(fallback), os.environ["PATH"]]),
                        PYTHONPATH=pythonpath)

    def run(self, cmd: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["bash", "-c", cmd], cwd=self.cwd, env=self.env, capture_output=True,
                              text=True, timeout=timeout)

    def popen(self, argv: list[str]) -> subprocess.Popen[str]:
        exe = shutil.which(argv[0], path=self.env["PATH"])
        assert exe is not None, argv[0]
        return subprocess.Popen([exe, *argv[1:]], cwd=self.cwd, env=self.env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)


@pytest.fixture
def shell(tmp_path: Path) -> Shell:
    return Shell(tmp_path)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _readline(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    return proc.stdout.readline() if ready else ""


# ---------------------------------------------------------------------------------------------- cheap
HELP = ["sitl run --help", "sitl fly --help", "sitl campaign --help", "sitl proxy --help",
        "companion --help", "companion marker --help", "companion detect --help", "companion run --help",
        "companion mission --help", "companion report --help", "companion config check --help"]


@pytest.mark.parametrize("cmd", HELP)
def test_help(shell: Shell, cmd: str) -> None:
    out = shell.run(cmd, 60)
    assert out.returncode == 0 and "usage" in out.stdout, out.stderr


def test_config_check_of_the_shipped_config(shell: Shell) -> None:
    out = shell.run("companion config check config/companion.toml", 60)
    assert out.returncode == 0, out.stderr
    assert "config/companion.toml: ok" in out.stdout


@pytest.mark.parametrize("cmd,file,magic", [
    ("companion marker --out marker.pdf", "marker.pdf", b"%PDF"),
    ("companion marker --out marker.png --dpi 150", "marker.png", b"\x89PNG"),
])
def test_marker(shell: Shell, cmd: str, file: str, magic: bytes) -> None:
    out = shell.run(cmd, 60)
    assert out.returncode == 0, out.stderr
    assert (shell.cwd / file).read_bytes().startswith(magic)


def test_detect(shell: Shell) -> None:
    import cv2

    from tools.training_views import random_view
    for seed, name in ((1, "frame1.png"), (2, "frame2.jpg")):
        img, _truth = random_view(seed, 12.0)   # views the detector finds (seeded)
        cv2.imwrite(str(shell.cwd / name), img)
    out = shell.run("companion detect frame1.png frame2.jpg --json", 60)
    assert out.returncode == 0, out.stderr
    found = json.loads(out.stdout)
    assert [f["path"] for f in found] == ["frame1.png", "frame2.jpg"]
    assert all(any(d["stage"] == "near" and d["verified"] for d in f["detections"]) for f in found)
    # a corrupt file is reported and the next one still processed
    (shell.cwd / "corrupt.png").write_bytes(b"not an image")
    out = shell.run("companion detect corrupt.png frame1.png --json", 60)
    assert out.returncode == 1 and "corrupt.png" in (out.stdout + out.stderr)
    assert "near" in out.stdout


def test_signing_key_recipe(shell: Shell) -> None:
    out = shell.run("head -c 32 /dev/urandom > key && chmod 600 key", 30)
    assert out.returncode == 0, out.stderr
    key = shell.cwd / "key"
    assert len(key.read_bytes()) == 32 and stat.S_IMODE(key.stat().st_mode) == 0o600
    (shell.cwd / "c.toml").write_text('[link]\nsigning_key_file = "key"\n')
    assert shell.run("companion config check c.toml", 60).returncode == 0
    key.chmod(0o644)
    out = shell.run("companion config check c.toml", 60)
    assert out.returncode == 2 and "chmod 600" in out.stderr


def test_mission_status_without_a_service_says_so(shell: Shell) -> None:
    out = shell.run("companion mission status --socket none.sock", 60)
    assert out.returncode == 3 and out.stderr.strip()


MAKE_TARGETS = {"make demo": "-m sitl.demo", "make test": "pytest", "make bench": "-m bench.run"}


def _make_rules(text: str) -> dict[str, tuple[list[str], list[str]]]:
    rules: dict[str, tuple[list[str], list[str]]] = {}
    current: list[str] | None = None
    for line in text.replace("\\\n", " ").splitlines():
        m = re.match(r"^([^\s:#=][^:=]*):(?!=)(.*)$", line)
        if m and not line.startswith("\t"):
            recipe: list[str] = []
            for target in m.group(1).split():
                rules[target] = (m.group(2).split(), recipe)
            current = recipe
        elif line.startswith("\t") and current is not None:
            current.append(line.strip())
        elif line.strip() and not line.startswith("#"):
            current = None
    return rules


def test_make_targets(shell: Shell) -> None:
    """`make demo` / `make test` create .venv from pyproject.toml and run what the tests run; `make
    bench`'s benchmarks take minutes and assert nothing, so only its entry point is run (--help)."""
    rules = _make_rules((ROOT / "Makefile").read_text())
    bootstrap = [t for t, (deps, _) in rules.items() if "pyproject.toml" in deps]
    assert bootstrap, "a rule that builds .venv from pyproject.toml"
    assert any("-m venv" in r for r in rules[bootstrap[0]][1])
    assert any("pip install" in r for r in rules[bootstrap[0]][1])

    def needs(target: str, seen: set[str]) -> set[str]:
        for dep in rules.get(target, ([], []))[0]:
            if dep not in seen:
                seen.add(dep)
                needs(dep, seen)
        return seen

    stamp_names = {bootstrap[0], *[t for t in rules if rules[t][0] == [bootstrap[0]]]}
    for cmd, runs in MAKE_TARGETS.items():
        target = cmd.split()[1]
        assert target in rules, cmd
        recipe = " ".join(rules[target][1])
        assert runs in recipe, (cmd, recipe)
        deps = needs(target, set())
        assert deps & stamp_names or any(re.search(r"\$\((STAMP|VENV)\)", d) for d in deps), (cmd, deps)
    out = shell.run("python -m bench.run --help", 60)
    assert out.returncode == 0 and "usage" in out.stdout, out.stderr


# ------------------------------------------------------------------------------- landings (lockstep)
def _report(out: subprocess.CompletedProcess[str]) -> dict:
    assert out.returncode in (0, 3), out.stderr[-3000:]   # 3: landed outside the limits, still a report
    return json.loads(out.stdout)


def _fly_report_and_plots(shell: Shell, out: subprocess.CompletedProcess[str]) -> None:
    d = _report(out)
    assert json.loads((shell.cwd / "report.json").read_text()) == d
    for key in ("scenario", "seed", "outcome", "success", "time_to_touchdown_s", "time_optimal_bound_s",
                "touchdown", "modes", "mpc", "limits", "touchdown_gate", "vision"):
        assert key in d, key
    assert d["outcome"] == "landed"
    assert len(list((shell.cwd / "figs").glob("fig*.png"))) == 7


def _landed(shell: Shell, out: subprocess.CompletedProcess[str]) -> None:
    assert _report(out)["outcome"] == "landed"


def _flown(shell: Shell, out: subprocess.CompletedProcess[str]) -> None:
    assert _report(out)["outcome"] in ("landed", "missed", "timeout", "aborted")


FLY: dict[str, Callable[[Shell, subprocess.CompletedProcess[str]], None]] = {
    "sitl fly sim_a_straight --report report.json --plots figs/": _fly_report_and_plots,
    "sitl fly sim_b_figure_eight --seed 4 --dgps-only": _landed,
    "sitl fly sim_b_figure_eight --seed 2": _landed,
    "sitl fly sim_a_straight --guidance mpc_fixed_h --dgps-only": _landed,
    "sitl fly sim_a_straight --guidance baseline --dgps-only": _flown,
}


@pytest.mark.slow
@pytest.mark.parametrize("cmd", list(FLY))
def test_sitl_fly_lockstep(shell: Shell, cmd: str) -> None:
    FLY[cmd](shell, shell.run(cmd))


# ---------------------------------------------------------------------------- real-time processes
SITL_RUN = ["sitl run hover", "sitl run sim_a_straight --seed 3 --controller pid",
            "sitl run sim_a_straight --seed 1", "sitl run sim_a_straight --api-port 14541",
            "sitl run sim_a_straight --camera-port 8080"]
PORT_OPTIONS = ("--api-bind-port", "--api-port", "--gcs-bind-port", "--gcs-port")


def _on_free_ports(argv: list[str]) -> list[str]:
    """The documented command with its UDP ports moved to free ones (and the camera to any free port):
    the defaults may be taken by another SITL on a shared machine."""
    argv = list(argv)
    for opt in PORT_OPTIONS:
        if opt in argv:
            argv[argv.index(opt) + 1] = str(_free_udp_port())
        else:
            argv += [opt, str(_free_udp_port())]
    if "--camera-port" in argv:
        argv[argv.index("--camera-port") + 1] = "0"
    return argv


@pytest.mark.parametrize("cmd", SITL_RUN)
def test_sitl_run_serves_until_interrupted(shell: Shell, cmd: str) -> None:
    proc = shell.popen(_on_free_ports(shlex.split(cmd)))
    try:
        line = _readline(proc, 60.0)
        assert line.startswith("SITL ready"), (line, proc.stderr.read() if proc.poll() is not None
                                               and proc.stderr else "")
        if "--camera-port" in cmd:
            assert "camera stream http://" in line, line
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)   # Ctrl-C
        assert proc.wait(timeout=30) == 0
        assert proc.stderr is not None and "SITL stopped" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


PROXY = ("sitl proxy --listen 127.0.0.1:14542 --companion 127.0.0.1:14540 --upstream 127.0.0.1:14541 "
         "--to 127.0.0.1:14580 --loss 0.1 --latency-ms 20 --jitter-ms 5 --reorder 0.02 --duplicate 0.05 "
         "--seed 1")


def test_sitl_proxy_as_documented(shell: Shell) -> None:
    ports: dict[str, str] = {}
    argv = [re.sub(r"(?<=127\.0\.0\.1:)(\d+)", lambda m: ports.setdefault(m.group(1), str(_free_udp_port())),
                   tok) for tok in shlex.split(PROXY)] + ["--duration", "3"]
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", int(ports["14580"])))
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    proc = shell.popen(argv)
    try:
        assert _readline(proc, 30.0).startswith("proxy ready")
        for i in range(20):
            companion.sendto(b"%d" % i, ("127.0.0.1", int(ports["14542"])))
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        stats = json.loads(out.strip().splitlines()[-1])
        assert stats["up"]["sent"] == 20, stats
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        autopilot.close()
        companion.close()


# -------------------------------------------------------------------------------------- campaigns
CAMPAIGNS = ["sitl campaign campaign_ab --runs 1000 --seed 0 --out runs/ab",
             "sitl campaign campaign_ab --runs 1000 --seed 0 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 1000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 7000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 10000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 20000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 30000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 40000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 50000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 50000 --workers 2 "
             "--config config/companion_fast_approach.toml",
             "sitl campaign campaign_ab --runs 1000 --seed 60000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 60000 --workers 2 "
             "--config config/companion_per_axis_approach.toml",
             "sitl campaign campaign_ab --runs 1000 --seed 70000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 80000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 90000 --workers 2",
             "sitl campaign campaign_ab --runs 1000 --seed 100000 --workers 2",
             "sitl campaign campaign_envelope --runs 300 --seed 0 --workers 2",
             "sitl campaign campaign_road --runs 300 --seed 0 --workers 2 "
             "--config config/companion_road.toml",
             "sitl campaign campaign_road --runs 300 --seed 1000 --workers 2 "
             "--config config/companion_road.toml",
             "sitl campaign campaign_road --runs 300 --seed 2000 --workers 2 "
             "--config config/companion_road.toml"]


@pytest.mark.slow
@pytest.mark.parametrize("cmd", CAMPAIGNS)
def test_sitl_campaign_with_fewer_runs(shell: Shell, cmd: str) -> None:
    """The documented campaign with 1 run instead of hundreds (minutes of CPU)."""
    argv = shlex.split(cmd)
    argv[argv.index("--runs") + 1] = "1"
    out = shell.run(shlex.join(argv))
    assert out.returncode in (0, 3), out.stderr[-3000:]
    seed = argv[argv.index("--seed") + 1]
    out_dir = shell.cwd / (argv[argv.index("--out") + 1] if "--out" in argv else f"campaign-{argv[2]}-{seed}")
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["runs"] == 1 and summary["seed"] == int(seed)
    assert (out_dir / "runs.jsonl").is_file() and list(out_dir.glob("*.png"))


@pytest.mark.slow
def test_sitl_campaign_replay(shell: Shell) -> None:
    rep = _report(shell.run("sitl campaign campaign_ab --replay 417"))
    assert rep["seed"] == 417 and "touchdown" in rep


@pytest.mark.slow
def test_gate_tradeoff_with_fewer_runs(shell: Shell) -> None:
    """`python -m bench.gate_tradeoff 200` with 1 run per option instead of 200 (minutes of CPU)."""
    argv = shlex.split("python -m bench.gate_tradeoff 200")
    argv[-1] = "1"
    out = shell.run(shlex.join([*argv, "--workers", "1"]))
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith("default ") and "\nalways_hold " in out.stdout
