"""The machine a benchmark ran on.

A figure is only meaningful with its machine: ``machine()`` names the CPU, the logical cores, the Python
and the numeric libraries, and the date; ``load_average()`` is read before and after each section (the
machine is shared: a load above the core count means the figures were slowed by other work). Nothing
here scales a figure to another machine.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
from importlib import metadata
from typing import Any

LIBRARIES = ("numpy", "scipy", "osqp", "opencv-python-headless", "ruckig", "pymavlink")


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (x86 "model name", ARM "Hardware"/"Processor"), else what
    ``platform`` knows."""
    found: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, val = line.partition(":")
                key, val = key.strip().lower(), val.strip()
                if key in ("model name", "hardware", "processor") and val and not val.isdigit():
                    found.setdefault(key, val)
    except OSError:
        pass
    for key in ("model name", "hardware", "processor"):
        if key in found:
            return found[key]
    return platform.processor() or platform.machine() or "unknown"


def load_average() -> list[float] | None:
    """The 1, 5 and 15 min load averages, or None where the OS has none."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (OSError, AttributeError):
        return None


def utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for lib in LIBRARIES:
        versions[lib] = _version(lib)
    if versions["opencv-python-headless"] is None:        # a full opencv-python install instead
        versions["opencv-python-headless"] = _version("opencv-python")
    return {
        "cpu_model": cpu_model(),
        "logical_cores": os.cpu_count(),
        "platform": platform.platform(),
        "versions": versions,
        "date_utc": utc_now(),
    }
