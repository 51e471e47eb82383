"""Campaign throughput: lockstep landings per minute on this machine, local worker processes vs Ray.

Both engines fly the same runs of ``campaign_ab`` (same seeds, so the same work); the ratio is taken in
the same run. Ray starts a private local instance (``--ray local``); its throughput includes that start-up.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from typing import Any

from sitl.harness.campaign import run_campaign


def _throughput(runs: int, workers: int, ray: str | None) -> tuple[float, float]:
    out = tempfile.mkdtemp(prefix="campaign_bench_")
    try:
        t0 = time.perf_counter()
        res = run_campaign("campaign_ab", runs, 7000, out, workers=workers, ray_address=ray, plots=False)
        wall = time.perf_counter() - t0
        return runs / wall * 60.0, res.summary["success_rate"] or 0.0
    finally:
        shutil.rmtree(out, ignore_errors=True)


def run(quick: bool = False) -> dict[str, Any]:
    runs = 4 if quick else 8
    workers = max(1, os.cpu_count() or 1)
    out: dict[str, Any] = {"runs": runs, "workers": workers}
    lpm, ok = _throughput(runs, workers, None)
    out["local_landings_per_min"] = round(lpm, 1)
    out["local_success_rate"] = ok
    try:
        import ray  # noqa: F401
    except ImportError:
        out["ray"] = "not installed (pip install -e '.[campaign]')"
        return out
    lpm_r, ok_r = _throughput(runs, workers, "local")
    out["ray_landings_per_min_incl_startup"] = round(lpm_r, 1)
    out["ray_over_local"] = round(lpm_r / lpm, 2)
    return out


if __name__ == "__main__":
    print(run())
