"""Pure cores stay pure: sockets and pymavlink only in adapters; the autopilot never uses companion logic."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IO_MODULES = {"socket", "pymavlink", "subprocess", "http"}
ALLOWED_IO = {
    "companion/link", "sitl/mavlink", "sitl/runtime.py", "sitl/demo.py", "sitl/harness/realtime.py",
    "companion/cli.py", "sitl/cli.py", "companion/camera", "sitl/camera/stream.py",
}
# cv2 is the image-processing library of the vision cores; only its capture API is I/O
CAPTURE_ALLOWED = {"companion/camera", "sitl/camera/stream.py"}
# what the emulated autopilot may take from the companion package: shared helpers only
AUTOPILOT_MAY_IMPORT = {"companion.frames", "companion.clock", "companion.configio",
                        "companion.link.fastcodec"}   # pymavlink's wire format, no companion logic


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


def test_autopilot_core_does_not_depend_on_companion_logic() -> None:
    bad = []
    for sub in ("sitl/autopilot", "sitl/dynamics", "sitl/mavlink"):
        for f in _files(sub):
            for m in _imports(f):
                if m.startswith("companion") and m not in AUTOPILOT_MAY_IMPORT:
                    bad.append(f"{f.relative_to(ROOT)}: {m}")
    for f in [ROOT / "sitl/sensors.py", ROOT / "sitl/platform.py", ROOT / "sitl/simulation.py",
              ROOT / "sitl/node.py", ROOT / "sitl/types.py"]:
        for m in _imports(f):
            if m.startswith("companion") and m not in AUTOPILOT_MAY_IMPORT:
                bad.append(f"{f.relative_to(ROOT)}: {m}")
    assert not bad, bad


def test_wall_clock_read_only_in_clock_module() -> None:
    bad = []
    for pkg in ("companion", "sitl"):
        for f in _files(pkg):
            rel = f.relative_to(ROOT).as_posix()
            src = f.read_text()
            if rel == "companion/clock.py":
                continue
            if "time.time()" in src or "time.monotonic()" in src:
                if rel not in ("sitl/demo.py",):
                    bad.append(rel)
    assert not bad, bad
