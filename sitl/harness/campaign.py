"""Monte Carlo landing campaigns: ``sitl campaign SCENARIO --runs N --seed S``.

Each run is one lockstep landing of a randomised variant of the scenario. The variant is drawn from the
scenario's ``[campaign]`` distributions with a generator seeded by the run's seed alone (run ``i`` has
seed ``S + i``), so any run replays from its seed (``--replay SEED``) on any machine and in any order.

Runs execute in local worker processes by default, or as Ray tasks when ``--ray ADDRESS`` is given
(``local`` starts a private Ray instance; Ray is the optional ``campaign`` extra). Results stream into
``OUT/runs.jsonl`` as they finish, so an interrupted campaign resumes where it stopped (same scenario,
seed and companion config: ``OUT/campaign.json`` records them, the config as its file and the SHA-256 of
its content, and a mismatch is refused). Every run flies the guidance of that ``companion.toml``
(``--config``, default the shipped one; ``sitl.harness.companion_config``): the workers and Ray tasks
receive it as the frozen ``GuidanceConfig`` loaded and validated once here. ``OUT/summary.json``
holds the statistics (success rate with a Wilson 95 % interval, touchdown-error percentiles, time to
touchdown against the time-optimal bound, failures by cause with their seeds), ``OUT/*.png`` the plots.

Each row carries ``feasible``: whether a rendezvous within the vehicle's limits exists from the run's start
(``companion.guidance.feasibility``, the test the guidance aborts on, applied here to the truth: the
scenario's initial relative state and its vehicle, with the flown config's planner limits). The summary
scores both groups: the feasible runs should land within the limits, the infeasible ones abort safely.
"""

from __future__ import annotations

import json
import math
import os
import random
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.common.clock import WallClock
from companion.common.configio import ConfigError, load_toml
from companion.common.frames import enu_to_ned, ned_to_enu
from companion.guidance import GuidanceConfig
from companion.guidance.feasibility import Feasibility, rendezvous_exists
from companion.guidance.vehicle_spec import VehicleSpec
from sitl.dynamics.trim import axis_trim_tilt_rad
from sitl.platform import PlatformPath
from sitl.scenario import PATHS, Scenario, load_scenario, resolve_scenario_path, scenario_from_dict
from sitl.simulation import vehicle_params

# outcome classes: what a PX4 engineer asks of a failed landing
SAFE_OUTCOMES = ("landed", "aborted", "timeout", "missed")
UNSAFE_OUTCOMES = ("crashed", "landed_on_ground")


class CampaignError(RuntimeError):
    """A campaign that cannot run or resume (bad output directory, mismatched resume, no Ray)."""


# ---------------------------------------------------------------------------------------------- variants
def variant_data(base: dict[str, Any], run_seed: int, scenario: Scenario) -> dict[str, Any]:
    """The scenario dict of run ``run_seed``: the base with the ``[campaign]`` ranges drawn (pure)."""
    c = scenario.campaign
    rng = random.Random(f"campaign-run:{run_seed}")
    d = json.loads(json.dumps(base))           # deep copy of plain TOML data
    d.pop("campaign", None)
    d["name"] = f"{scenario.name}#{run_seed}"
    veh = d.setdefault("vehicle", {})
    plat = d.setdefault("platform", {})
    dist = d.setdefault("disturbance", {})

    def draw(r: tuple[float, ...]) -> float | None:
        return rng.uniform(r[0], r[1]) if r else None

    # draw every key in a fixed order, whether used or not, so adding a range never reshuffles the others
    path = rng.choice(c.platform_paths) if c.platform_paths else None
    speed, heading = draw(c.platform_speed_m_s), draw(c.platform_heading_deg)
    size, roof = draw(c.platform_size_m), draw(c.roof_height_m)
    d0, bearing = draw(c.start_distance_m), rng.uniform(0.0, 2.0 * math.pi)
    h0 = draw(c.start_height_m)
    v0, v_dir = draw(c.start_speed_m_s), rng.uniform(0.0, 2.0 * math.pi)
    wind, w_dir = draw(c.wind_m_s), rng.uniform(0.0, 2.0 * math.pi)
    gust, dgps = draw(c.gust_m_s), draw(c.dgps_noise_m)
    sensor_noise = draw(c.sensor_noise_scale)
    ratio = draw(c.start_speed_ratio)
    if path is not None:
        plat["path"] = path
    if speed is not None:
        plat["speed_m_s"] = speed
    if heading is not None:
        plat["heading_deg"] = heading
    if size is not None:
        plat["size_m"] = size
    p_pos = list(plat.get("initial_position_m", scenario.platform.initial_position_m))
    if roof is not None:
        p_pos[2] = roof
    plat["initial_position_m"] = p_pos
    v_pos = list(veh.get("initial_position_m", scenario.vehicle.initial_position_m))
    if d0 is not None:
        v_pos[0], v_pos[1] = p_pos[0] + d0 * math.cos(bearing), p_pos[1] + d0 * math.sin(bearing)
    if h0 is not None:
        v_pos[2] = h0
    veh["initial_position_m"] = v_pos
    if v0 is not None:
        veh["initial_velocity_m_s"] = [v0 * math.cos(v_dir), v0 * math.sin(v_dir), 0.0]
    if ratio is not None:          # along the road: a fraction of the platform's velocity
        v_p = float(plat.get("speed_m_s", scenario.platform.speed_m_s))
        hd = math.radians(float(plat.get("heading_deg", scenario.platform.heading_deg)))
        veh["initial_velocity_m_s"] = [ratio * v_p * math.cos(hd), ratio * v_p * math.sin(hd), 0.0]
    if wind is not None:
        dist["wind_m_s"] = [wind * math.cos(w_dir), wind * math.sin(w_dir), 0.0]
    if gust is not None:
        dist["gust_m_s"] = gust
    if dgps is not None:
        plat["dgps_noise_m"] = dgps
    if sensor_noise is not None:
        d.setdefault("sensors", {})["noise_scale"] = sensor_noise
    return d


def load_base(scenario_path: str) -> tuple[dict[str, Any], Scenario]:
    p = resolve_scenario_path(scenario_path)
    return load_toml(p), load_scenario(p)


def variant(scenario_path: str, run_seed: int) -> Scenario:
    base, sc = load_base(scenario_path)
    return scenario_from_dict(variant_data(base, run_seed, sc), f"{sc.source} (campaign run {run_seed})")


# ---------------------------------------------------------------------------------------------- one run
def failure_cause(rep: dict[str, Any], limits: Any) -> str | None:
    """None for a success; else the outcome, or for a landing outside the limits the limits it broke
    (``limits``: the scenario's ``TouchdownLimits``)."""
    if rep.get("success"):
        return None
    outcome = str(rep.get("outcome"))
    if outcome != "landed":
        return outcome
    td = rep.get("touchdown") or {}
    broken = []
    if (td.get("horizontal_error_m") or 0.0) > limits.horizontal_error_m:
        broken.append("error")
    if (td.get("horizontal_relative_speed_m_s") or 0.0) > limits.horizontal_speed_m_s:
        broken.append("speed")
    if max(abs(td.get("roll_deg") or 0.0), abs(td.get("pitch_deg") or 0.0)) > limits.attitude_deg:
        broken.append("attitude")
    if abs(td.get("vertical_speed_m_s") or 0.0) > limits.vertical_speed_m_s:
        broken.append("vertical_speed")
    return "landed_outside:" + "+".join(broken or ["limits"])


def trim_tilt_deg(sc: Scenario, run: Any) -> float | None:
    """The tilt the vehicle needs just to move with the platform through the mean wind at the end of the
    run (touchdown), deg: the body-axis drag on the airspeed ``v_platform - wind`` balanced by thrust
    (``sitl.dynamics.trim.axis_trim_tilt_rad``, along a body axis with the mean horizontal coefficient).
    Gusts and the platform's own acceleration come on top: a run whose trim alone exceeds the attitude
    limit cannot meet it."""
    sim = getattr(run, "sim", None)
    if sim is None or not math.isfinite(run.end_t_s):
        return None
    v = sim.platform_path.state(run.end_t_s).velocity_ned_m_s
    w = enu_to_ned(sc.disturbance.wind_m_s)
    air2 = (v[0] - w[0]) ** 2 + (v[1] - w[1]) ** 2
    q = vehicle_params(sc)
    c = 0.5 * (q.drag_coeff_n_s2_m2[0] + q.drag_coeff_n_s2_m2[1])
    return math.degrees(axis_trim_tilt_rad(c, q.mass_kg, math.sqrt(air2)))


def initial_feasibility(sc: Scenario, config: GuidanceConfig | None = None) -> Feasibility:
    """The rendezvous test at t = 0 on the truth: the scenario's vehicle (its limits and its start state)
    against the platform's start state, with the planner limits of ``config`` (None: the defaults) and its
    acceleration reserve at the top speed."""
    v = sc.vehicle
    spec = VehicleSpec(mass_kg=v.mass_kg, drag_coefficient_n_s2_m2=v.drag_coefficient_n_s2_m2,
                       max_tilt_deg=v.max_tilt_deg, max_speed_m_s=v.max_speed_m_s)
    ps = PlatformPath(sc.platform).state(0.0)
    pp, pv = ned_to_enu(ps.position_ned_m), ned_to_enu(ps.velocity_ned_m_s)
    rel_p = [v.initial_position_m[i] - pp[i] for i in range(3)]
    rel_v = [v.initial_velocity_m_s[i] - pv[i] for i in range(3)]
    g = config or GuidanceConfig()
    return rendezvous_exists(rel_p, rel_v, pv, spec, g.mpc,
                             speed_reserve_accel_m_s2=g.speed_reserve_accel_m_s2)


def run_one(scenario_path: str, run_seed: int, vision: bool = False,
            config: GuidanceConfig | None = None) -> dict[str, Any]:
    """One campaign run (a top-level function: it travels to worker processes and Ray tasks); ``config``:
    the guidance to fly (None: ``GuidanceConfig()``, what the shipped companion.toml flies)."""
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report

    t0 = time.perf_counter()
    sc = variant(scenario_path, run_seed)
    feas = initial_feasibility(sc, config)
    bound = feas.bound_s if math.isfinite(feas.bound_s) else None      # JSON: inf / nan as null
    feasible = {"feasible": feas.exists, "feasibility_bound_s": None if bound is None else round(bound, 3),
                "feasibility": feas.why}
    try:
        run = LockstepLanding(sc, seed=run_seed, config=config, vision=vision).run()
        rep = build_report(run)
        refused = sum(1 for _, e in run.guidance.log.events if e.startswith("setpoint refused"))
        trim = trim_tilt_deg(sc, run)
    except Exception as e:               # a run that raises is a finding, not the end of the campaign
        return {"run_seed": run_seed, "outcome": "error", "success": False, "cause": f"error:{e!r}",
                **feasible, "platform_speed_m_s": sc.platform.speed_m_s, "wall_s": time.perf_counter() - t0}
    td = rep.get("touchdown") or {}
    wind = sc.disturbance.wind_m_s
    return {
        "run_seed": run_seed,
        "outcome": rep["outcome"],
        "success": bool(rep["success"]),
        "cause": failure_cause(rep, sc.limits),
        **feasible,
        "horizontal_error_m": td.get("horizontal_error_m"),
        "horizontal_relative_speed_m_s": td.get("horizontal_relative_speed_m_s"),
        "vertical_speed_m_s": td.get("vertical_speed_m_s"),
        "roll_deg": td.get("roll_deg"),
        "pitch_deg": td.get("pitch_deg"),
        "time_to_touchdown_s": rep.get("time_to_touchdown_s"),
        "time_optimal_bound_s": rep.get("time_optimal_bound_s"),
        "setpoints_refused": refused,
        "abort_reason": next((m["reason"] for m in reversed(rep["modes"]) if m["mode"] == "abort"), None),
        "gate_held_s": (rep.get("touchdown_gate") or {}).get("held_s"),
        **{f"stage_{k}": v for k, v in (rep.get("stages") or {}).items()},
        "trim_tilt_deg": None if trim is None else round(trim, 2),
        "platform_path": sc.platform.path,
        "platform_speed_m_s": sc.platform.speed_m_s,
        "wind_m_s": math.hypot(wind[0], wind[1]),
        "gust_m_s": sc.disturbance.gust_m_s,
        "sensor_noise_scale": sc.sensors.noise_scale,
        "dgps_noise_m": sc.platform.dgps_noise_m,
        "sim_s": run.end_t_s,
        "wall_s": time.perf_counter() - t0,
    }


# ---------------------------------------------------------------------------------------------- statistics
def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (95 % by default)."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def _percentiles(xs: list[float]) -> dict[str, float] | None:
    if not xs:
        return None
    s = sorted(xs)

    def q(f: float) -> float:
        i = f * (len(s) - 1)
        lo, hi = int(math.floor(i)), int(math.ceil(i))
        return s[lo] + (s[hi] - s[lo]) * (i - lo)
    return {"p50": round(q(0.5), 4), "p90": round(q(0.9), 4), "p95": round(q(0.95), 4),
            "p99": round(q(0.99), 4), "max": round(s[-1], 4)}


def aborted_safely(row: dict[str, Any]) -> bool:
    """An infeasible run's success: it aborted (brake and climb and hold), and nothing unsafe happened."""
    return row.get("outcome") == "aborted"


def _rate(k: int, n: int) -> dict[str, Any]:
    lo, hi = wilson_interval(k, n)
    return {"runs": n, "count": k, "rate": round(k / n, 4) if n else None,
            "ci95": [round(lo, 4), round(hi, 4)]}


def feasibility_groups(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The two groups by the ``feasible`` flag: the feasible runs' landings within the limits and the
    infeasible runs' safe aborts (Wilson 95 % intervals), each with its unsafe outcomes; rows without the
    flag (a campaign begun before it existed) are counted apart."""
    feas = [r for r in rows if r.get("feasible") is True]
    infeas = [r for r in rows if r.get("feasible") is False]
    return {
        "feasible": {**_rate(sum(1 for r in feas if r.get("success")), len(feas)),
                     "unsafe_outcomes": sum(1 for r in feas if r.get("outcome") in UNSAFE_OUTCOMES),
                     "outcomes": _count(feas, "outcome")},
        "infeasible": {**_rate(sum(1 for r in infeas if aborted_safely(r)), len(infeas)),
                       "unsafe_outcomes": sum(1 for r in infeas if r.get("outcome") in UNSAFE_OUTCOMES),
                       "outcomes": _count(infeas, "outcome"),
                       "abort_reasons": _count([r for r in infeas if aborted_safely(r)], "abort_reason")},
        "feasibility_unknown_runs": len(rows) - len(feas) - len(infeas),
        # every run did what its group should (`sitl campaign` exits 0 on it)
        "goals_met": all(aborted_safely(r) if r.get("feasible") is False else bool(r.get("success"))
                         for r in rows),
    }


def _count(rows: list[dict[str, Any]], key: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in rows:
        out[str(r.get(key))] = out.get(str(r.get(key)), 0) + 1
    return dict(sorted(out.items()))


def summarise(rows: list[dict[str, Any]], meta: dict[str, Any]) -> dict[str, Any]:
    """Campaign statistics from the per-run rows."""
    n = len(rows)
    ok = [r for r in rows if r.get("success")]
    lo, hi = wilson_interval(len(ok), n)
    by_cause: dict[str, list[int]] = {}
    for r in rows:
        if not r.get("success"):
            by_cause.setdefault(str(r.get("cause")), []).append(int(r["run_seed"]))
    errs = [float(r["horizontal_error_m"]) for r in rows if r.get("outcome") == "landed"
            and r.get("horizontal_error_m") is not None]
    ratios = [float(r["time_to_touchdown_s"]) / float(r["time_optimal_bound_s"]) for r in ok
              if r.get("time_to_touchdown_s") and r.get("time_optimal_bound_s")]
    lim_att = meta.get("attitude_limit_deg")
    attainable = [r for r in rows if lim_att is None or r.get("trim_tilt_deg") is None
                  or float(r["trim_tilt_deg"]) <= float(lim_att)]
    ok_att = [r for r in attainable if r.get("success")]
    lo_a, hi_a = wilson_interval(len(ok_att), len(attainable))
    wall = sum(float(r.get("wall_s") or 0.0) for r in rows)
    sim = sum(float(r.get("sim_s") or 0.0) for r in rows)
    return {
        **meta,
        "runs": n,
        "successes": len(ok),
        "success_rate": round(len(ok) / n, 4) if n else None,
        "success_rate_ci95": [round(lo, 4), round(hi, 4)],
        **feasibility_groups(rows),
        # runs whose steady wind trim alone is within the attitude limit (the others cannot meet it)
        "attainable_runs": len(attainable),
        "attainable_success_rate": round(len(ok_att) / len(attainable), 4) if attainable else None,
        "attainable_success_rate_ci95": [round(lo_a, 4), round(hi_a, 4)],
        "unsafe_outcomes": sum(1 for r in rows if r.get("outcome") in UNSAFE_OUTCOMES),
        "runs_with_refused_setpoints": sum(1 for r in rows if (r.get("setpoints_refused") or 0) > 0),
        "horizontal_error_m": _percentiles(errs),
        "time_over_bound": _percentiles(ratios),
        # the successful landings' stages (s): where the time goes
        "stages_median_s": {k[len("stage_"):]: round(float(np.median(v)), 3) for k in sorted(
            {k for r in ok for k in r if k.startswith("stage_")})
            if (v := [float(r[k]) for r in ok if r.get(k) is not None])},
        "failures_by_cause": {k: sorted(v) for k, v in sorted(by_cause.items())},
        "cpu_s_per_run": round(wall / n, 3) if n else None,
        "simulated_s": round(sim, 1),
    }


# ---------------------------------------------------------------------------------------------- executors
def _local_results(scenario: str, seeds: list[int], workers: int, vision: bool, config: GuidanceConfig
                   ) -> Iterator[dict[str, Any]]:
    if workers <= 1:
        for s in seeds:
            yield run_one(scenario, s, vision, config)
        return
    with ProcessPoolExecutor(max_workers=workers) as ex:
        pending: set[Future[dict[str, Any]]] = set()
        it = iter(seeds)
        for s in it:                   # keep at most 2 per worker in flight: results stream, memory bounded
            pending.add(ex.submit(run_one, scenario, s, vision, config))
            if len(pending) >= 2 * workers:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield f.result()
                nxt = next(it, None)
                if nxt is not None:
                    pending.add(ex.submit(run_one, scenario, nxt, vision, config))


def _ray_results(scenario: str, seeds: list[int], address: str, workers: int, vision: bool,
                 config: GuidanceConfig) -> Iterator[dict[str, Any]]:
    try:
        import ray
    except ImportError:
        raise CampaignError("--ray needs the ray package: pip install -e '.[campaign]'") from None
    started = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_one)
        config_ref = ray.put(config)
        pending = [remote.remote(scenario, s, vision, config_ref) for s in seeds]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield ray.get(ref)
    finally:
        if started:
            ray.shutdown()


# ---------------------------------------------------------------------------------------------- campaign
@dataclass(frozen=True)
class CampaignResult:
    out_dir: Path
    summary: dict[str, Any]
    rows: list[dict[str, Any]]
    ran_now: int


def _read_rows(path: Path) -> list[dict[str, Any]]:
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            line = line.strip()
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue                 # a line cut by an interrupted write: that run reruns
    return rows


def run_campaign(scenario: str, runs: int, seed: int, out_dir: str | Path, workers: int | None = None,
                 ray_address: str | None = None, vision: bool = False, plots: bool = True,
                 progress: Callable[[int, int, dict[str, Any]], None] | None = None,
                 config: str | Path | None = None) -> CampaignResult:
    """Run (or resume) a campaign of ``runs`` landings with seeds ``seed .. seed + runs - 1``, each flying the
    guidance of the companion config file ``config`` (None: the shipped one; a bad file: ``ConfigError``)."""
    from sitl.harness.companion_config import load_guidance_file

    if runs < 1:
        raise CampaignError("--runs must be >= 1")
    sc_path = str(resolve_scenario_path(scenario))
    _, sc = load_base(sc_path)
    cfg = load_guidance_file(config)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"scenario": sc.name, "scenario_file": sc_path, "seed": seed, "runs_requested": runs,
            "vision": vision, "attitude_limit_deg": sc.limits.attitude_deg, "config_file": str(cfg.path),
            "config_sha256": cfg.sha256}
    meta_file = out / "campaign.json"
    if meta_file.exists():
        old = json.loads(meta_file.read_text())
        for k in ("scenario", "seed", "vision"):
            if old.get(k) != meta[k]:
                raise CampaignError(f"{out} holds a campaign with {k}={old.get(k)!r}, not {meta[k]!r}: "
                                    "use another --out to start a new one")
        if old.get("config_sha256") != cfg.sha256:
            was = f"{old.get('config_file')!r} (SHA-256 {str(old.get('config_sha256'))[:12]})"
            raise CampaignError(f"{out} holds a campaign flown with config {was}, not {str(cfg.path)!r} "
                                f"(SHA-256 {cfg.sha256[:12]}): use another --out to start a new one")
    meta_file.write_text(json.dumps(meta, indent=2) + "\n")
    rows_file = out / "runs.jsonl"
    wanted = set(range(seed, seed + runs))
    rows = [r for r in _read_rows(rows_file) if r.get("run_seed") in wanted]
    done = {int(r["run_seed"]) for r in rows}
    todo = [s for s in range(seed, seed + runs) if s not in done]
    n_workers = workers if workers is not None else max(1, os.cpu_count() or 1)
    results: Iterable[dict[str, Any]]
    if ray_address:
        results = _ray_results(sc_path, todo, ray_address, n_workers, vision, cfg.guidance)
    else:
        results = _local_results(sc_path, todo, n_workers, vision, cfg.guidance)
    ran = 0
    with rows_file.open("a") as fh:
        for row in results:
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            rows.append(row)
            ran += 1
            if progress is not None:
                progress(len(rows), runs, row)
    rows.sort(key=lambda r: int(r["run_seed"]))
    summary = summarise(rows, meta | {"engine": "ray" if ray_address else "local", "workers": n_workers})
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if plots:
        write_campaign_plots(rows, out)
    return CampaignResult(out, summary, rows, ran)


def _binned(rows: list[dict[str, Any]], key: str, lo: float, hi: float,
            good: Callable[[dict[str, Any]], bool], nb: int = 8
            ) -> tuple[list[float], list[float], list[list[float]], list[int]]:
    """Rate of ``good`` rows per bin of ``key`` on [lo, hi]: centres, rates, Wilson error bars, counts."""
    width = (hi - lo) / nb if hi > lo else 1.0
    centres: list[float] = []
    rates: list[float] = []
    err: list[list[float]] = [[], []]
    counts: list[int] = []
    for b in range(nb):
        a0 = lo + b * width
        sel = [r for r in rows if a0 <= float(r.get(key) or 0.0) < a0 + width
               or (b == nb - 1 and float(r.get(key) or 0.0) == hi)]
        if not sel:
            continue
        k = sum(1 for r in sel if good(r))
        w0, w1 = wilson_interval(k, len(sel))
        centres.append(a0 + width / 2)
        rates.append(k / len(sel))
        err[0].append(max(0.0, k / len(sel) - w0))     # Wilson bounds can round past the rate
        err[1].append(max(0.0, w1 - k / len(sel)))
        counts.append(len(sel))
    return centres, rates, err, counts


def write_campaign_plots(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """Touchdown-error histogram; against platform speed and against wind: the feasible runs' landings
    within the limits and the infeasible runs' safe aborts (each with its Wilson 95 % interval and the
    runs per bin), or all runs' success when no row carries ``feasible``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files: list[Path] = []
    errs = [r["horizontal_error_m"] for r in rows if r.get("outcome") == "landed"
            and r.get("horizontal_error_m") is not None]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(errs, bins=30, color="tab:blue")
    ax.set_xlabel("horizontal touchdown error [m]")
    ax.set_ylabel("runs")
    ax.set_title(f"touchdown error, {len(errs)} landings")
    f = out / "error_histogram.png"
    fig.tight_layout()
    fig.savefig(f, dpi=100)
    plt.close(fig)
    files.append(f)
    feas = [r for r in rows if r.get("feasible") is True]
    infeas = [r for r in rows if r.get("feasible") is False]
    groups: list[tuple[str, list[dict[str, Any]], Callable[[dict[str, Any]], bool], str]] = (
        [("feasible: landed within the limits", feas, lambda r: bool(r.get("success")), "tab:blue"),
         ("infeasible: aborted safely", infeas, aborted_safely, "tab:orange")]
        if feas or infeas else [("all runs: landed within the limits", rows, lambda r: bool(r.get("success")),
                                 "tab:blue")])
    for key, label, name in (("platform_speed_m_s", "platform speed [m/s]", "success_vs_speed.png"),
                             ("wind_m_s", "mean wind [m/s]", "success_vs_wind.png")):
        xs = [float(r.get(key) or 0.0) for r in rows]
        if not xs:
            continue
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        for text, sel, good, colour in groups:
            if not sel:
                continue
            centres, rates, err, counts = _binned(sel, key, min(xs), max(xs), good)
            ax.errorbar(centres, rates, yerr=err, fmt="o-", capsize=3, color=colour,
                        label=f"{text} ({sum(1 for r in sel if good(r))}/{len(sel)})")
            for x, y, c in zip(centres, rates, counts):
                ax.annotate(str(c), (x, y), textcoords="offset points", xytext=(0, 6), ha="center",
                            fontsize=7, color=colour)
        ax.set_ylim(0, 1.1)
        ax.set_xlabel(label)
        ax.set_ylabel("rate (95 % CI); runs per bin above")
        ax.legend(fontsize=8, loc="lower left")
        fig.tight_layout()
        f = out / name
        fig.savefig(f, dpi=100)
        plt.close(fig)
        files.append(f)
    return files


# ---------------------------------------------------------------------------------------------- CLI glue
def tty_progress(stream: Any = None) -> Callable[[int, int, dict[str, Any]], None]:
    """A one-line progress bar on a terminal; a line every 10 % otherwise."""
    s = stream or sys.stderr
    tty = hasattr(s, "isatty") and s.isatty()
    clock = WallClock()
    ok = [0]

    def show(done: int, total: int, row: dict[str, Any]) -> None:
        ok[0] += 1 if row.get("success") else 0
        el = clock.now()
        bar = "#" * int(30 * done / total)
        text = f"[{bar:<30}] {done}/{total} runs, {ok[0]} ok (this session), {el:.0f} s"
        if tty:
            s.write("\r" + text)
            if done == total:
                s.write("\n")
            s.flush()
        elif done == total or done % max(1, total // 10) == 0:
            s.write(text + "\n")
            s.flush()
    return show


def replay(scenario: str, run_seed: int, vision: bool = False, config: str | Path | None = None
           ) -> dict[str, Any]:
    """Fly one campaign run again (same variant, same seed, the guidance of the companion config file
    ``config``, None: the shipped one) and return its full landing report."""
    from sitl.harness.companion_config import load_guidance_file
    from sitl.harness.lockstep import LockstepLanding
    from sitl.harness.report import build_report
    cfg = load_guidance_file(config).guidance
    sc = variant(str(resolve_scenario_path(scenario)), run_seed)
    return build_report(LockstepLanding(sc, seed=run_seed, config=cfg, vision=vision).run())


__all__ = ["CampaignError", "CampaignResult", "ConfigError", "PATHS", "failure_cause", "replay",
           "run_campaign", "run_one", "summarise", "variant", "variant_data", "wilson_interval"]
