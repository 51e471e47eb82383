"""Pure cores stay pure: sockets and pymavlink only in adapters; the autopilot never uses companion logic.

Direct imports are read from the source (AST); what a program really loads is checked in a subprocess
(``sys.modules`` after ``sitl run`` has served), which also catches an import through a third module.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IO_MODULES = {"socket", "pymavlink", "subprocess", "http"}
ALLOWED_IO = {
    "companion/link", "sitl/mavlink", "sitl/runtime.py", "sitl/demo.py", "sitl/harness/realtime.py",
    "companion/cli.py", "sitl/cli.py", "companion/camera", "sitl/camera/stream.py",
    "sitl/harness/processes.py",
    "companion/common/fastcodec.py",        # pymavlink's wire format (shared with the SITL's codec)
}
# cv2 is the image-processing library of the vision cores; only its capture API is I/O
CAPTURE_ALLOWED = {"companion/camera", "sitl/camera/stream.py"}
# what the SITL's autopilot, world and MAVLink side may take from the companion package: the shared package
SHARED = "companion.common"
# what `sitl run` (the emulated autopilot alone) must not load: the companion's logic and its solvers
NOT_IN_SITL_RUN = ("companion.guidance", "companion.mpc", "companion.mission", "companion.estimation",
                   "companion.vision", "companion.service", "companion.baseline", "companion.reporting",
                   "osqp", "ruckig")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def _files(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


def _allowed(rel: str) -> bool:
    return any(rel == a or rel.startswith(a + "/") for a in ALLOWED_IO)


def test_io_only_in_adapters() -> None:
    bad = []
    for pkg in ("companion", "sitl"):
        for f in _files(pkg):
            rel = f.relative_to(ROOT).as_posix()
            if _allowed(rel):
                continue
            for m in _imports(f):
                if m.split(".")[0] in IO_MODULES:
                    bad.append(f"{rel}: {m}")
    assert not bad, bad


def test_video_capture_only_in_camera_adapters() -> None:
    bad = []
    for pkg in ("companion", "sitl"):
        for f in _files(pkg):
            rel = f.relative_to(ROOT).as_posix()
            if any(rel == a or rel.startswith(a + "/") for a in CAPTURE_ALLOWED):
                continue
            if "VideoCapture(" in f.read_text():
                bad.append(rel)
    assert not bad, bad


def _is_shared(module: str) -> bool:
    return module == SHARED or module.startswith(SHARED + ".")


def test_the_shared_package_imports_nothing_else_of_the_companion() -> None:
    bad = [f"{f.relative_to(ROOT)}: {m}" for f in _files("companion/common") for m in _imports(f)
           if m.split(".")[0] == "companion" and not _is_shared(m)]
    assert not bad, bad


def test_autopilot_core_does_not_depend_on_companion_logic() -> None:
    bad = []
    files = [*_files("sitl/autopilot"), *_files("sitl/dynamics"), *_files("sitl/mavlink"),
             *(ROOT / f"sitl/{m}.py" for m in ("sensors", "platform", "simulation", "node", "types",
                                                "runtime", "truth", "scenario", "gimbal"))]
    for f in files:
        for m in _imports(f):
            if m.split(".")[0] == "companion" and not _is_shared(m):
                bad.append(f"{f.relative_to(ROOT)}: {m}")
    assert not bad, bad


_PROBE = """
import json, sys
from sitl.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "modules": sorted(sys.modules)}))
"""


def _loaded_by(args: list[str]) -> tuple[int, list[str]]:
    out = subprocess.run([sys.executable, "-c", _PROBE, *args], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    return int(res["rc"]), list(res["modules"])


def test_sitl_run_loads_none_of_the_companion_logic() -> None:
    """``sitl run hover``, serving MAVLink on ephemeral UDP ports for 2 s of sim time, transitively."""
    rc, mods = _loaded_by(["run", "hover", "--duration", "2", "--api-bind-port", "0", "--api-port", "9",
                           "--gcs-bind-port", "0", "--gcs-port", "9"])
    assert rc == 0
    assert "sitl.simulation" in mods and "sitl.mavlink.endpoint" in mods      # it did serve
    bad = [m for m in mods if any(m == p or m.startswith(p + ".") for p in NOT_IN_SITL_RUN)]
    assert not bad, bad
    others = [m for m in mods if m.split(".")[0] == "companion" and m != "companion" and not _is_shared(m)]
    assert not others, others


def test_wall_clock_read_only_in_clock_module() -> None:
    bad = []
    for pkg in ("companion", "sitl"):
        for f in _files(pkg):
            rel = f.relative_to(ROOT).as_posix()
            src = f.read_text()
            if rel == "companion/common/clock.py":
                continue
            if "time.time()" in src or "time.monotonic()" in src:
                bad.append(rel)
    assert not bad, bad
