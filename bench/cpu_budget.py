"""A Jetson-class CPU budget: Sim A in real time with vision, the companion on one core and the SITL on the
other, at full CPU and with the companion's CPU cut (issue 17 item 4).

``python -m bench.cpu_budget --runs 5`` flies ``sitl fly sim_a_straight --realtime --vision``
(``fly_realtime``) ``--runs`` times per condition (``--conditions``: ``full``, ``cut``, ``cut-no-degraded``:
the cut with the degraded mode off, ``cut-position-setpoints``: the cut with position setpoints only), the
conditions interleaved so that all see the same load on a shared machine. This process is the companion:
pinned to ``--companion-cpu``, the SITL (its child) to ``--sitl-cpu`` (``os.sched_setaffinity`` on every
thread). ``--weight``: the SITL and the companion each in a cgroup weighing that many nice-0 tasks (root),
so that other load does not take the cores they are given.

The cut (``--cut``): a CFS bandwidth quota on a cgroup holding only the companion (cgroup v2 ``cpu.max``
when the cpu controller is there, else v1 ``cpu.cfs_quota_us``), ``--share`` of one core per
``--period-ms``; the short default period (4 ms) makes the quota look like a slower core (pauses of
~3 ms) rather than a bursty one (a 100 ms period stops the process for 75 ms at a time, which no
board does). ``--cut spinners``: n busy processes on the companion's core (CFS gives each runnable task
an equal share: 1/(n+1)), for machines without a writable cgroup. The share actually received is
measured (the companion's CPU seconds over the flight's wall time, the quota's throttled time) and
printed next to the nominal one.

Per stage, the CPU of each thread (``time.pthread_getcpuclockid``) and of the main thread's parts
(``time.thread_time`` around them): capture/decode (the capture reader), detect (the vision worker),
fuse (``VisionSource.ingest`` on the loop thread: frame pairing, fusion, gimbal and LANDING_TARGET),
plan (the planner worker), stream (the rest of the loop step: MAVLink receive, mission, the plan's
reference, shaping and sending; the receive also on its own). Frame-to-setpoint latency: from a frame's
exposure (the SITL's frame strip, mapped to the companion's clock) to the first setpoint sent after its
fix entered the fusion; its parts: exposure to taken (render, encode, HTTP, decode, waiting for the
loop), taken to fused (waiting for the worker, detection), fused to setpoint. Setpoint-rate jitter: the
wall-clock intervals between setpoints sent (median, p99, max; missed 20 ms slots: an interval of n
slots misses n - 1; filled: sent by the stream's own thread). The largest tilt in flight (the SITL's truth).
Machine: CPU model, cores, load average before and after each run.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import math
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SETPOINT_SLOT_S = 0.02          # the 50 Hz stream


# --------------------------------------------------------------------------------------- the machine
def machine() -> dict[str, Any]:
    model = "unknown"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return {"cpu_model": model, "cores": os.cpu_count(), "python": sys.version.split()[0]}


def loadavg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


# --------------------------------------------------------------------------------------- the CPU cut
class CutUnavailable(RuntimeError):
    """The requested CPU cut cannot be made on this machine (the message says why)."""


class CpuGroup:
    """A cgroup of its own with the cpu controller: a CFS bandwidth quota (``share`` of one CPU per
    ``period_s``; None: no quota) and a CPU weight (None: the default). v2 (``cpu.max``, ``cpu.weight``)
    when the unified hierarchy has the cpu controller, else v1 (``cpu.cfs_quota_us``, ``cpu.shares``)."""

    V2_ROOT = Path("/sys/fs/cgroup")
    V1_ROOT = Path("/sys/fs/cgroup/cpu")

    def __init__(self, name: str, share: float | None = None, period_s: float = 0.004,
                 weight: float | None = None) -> None:
        v2 = self.V2_ROOT / "cgroup.controllers"
        if v2.exists() and "cpu" in v2.read_text().split():
            self.version, self.parent = 2, self.V2_ROOT
        elif (self.V1_ROOT / "cpu.cfs_quota_us").exists():
            self.version, self.parent = 1, self.V1_ROOT
        else:
            raise CutUnavailable("no cgroup cpu controller (neither v2 cpu.max nor v1 cpu.cfs_quota_us)")
        self.path = self.parent / name
        parts = []
        try:
            self.path.mkdir(exist_ok=True)
            if share is not None:
                if not 0.0 < share <= 1.0:
                    raise ValueError(f"share must be in (0, 1], got {share}")
                period_us = int(round(period_s * 1e6))
                quota_us = int(round(share * period_us))
                if quota_us < 1000:
                    raise CutUnavailable(f"quota {quota_us} us < the kernel minimum 1000 us")
                if self.version == 2:
                    (self.path / "cpu.max").write_text(f"{quota_us} {period_us}")
                else:
                    (self.path / "cpu.cfs_period_us").write_text(str(period_us))
                    (self.path / "cpu.cfs_quota_us").write_text(str(quota_us))
                parts.append(f"CPU quota {quota_us} us per {period_us} us")
            if weight is not None:
                # a nice-0 task weighs 1024 (v1 shares) = 100 (v2 weight)
                if self.version == 2:
                    (self.path / "cpu.weight").write_text(str(int(min(10000, max(1, weight * 100)))))
                else:
                    (self.path / "cpu.shares").write_text(str(int(max(2, weight * 1024))))
                parts.append(f"weight {weight:g} nice-0 tasks")
        except OSError as e:
            raise CutUnavailable(f"cannot configure {self.path}: {e}") from e
        self.how = f"cgroup v{self.version} {self.path.name}: " + (", ".join(parts) or "defaults")
        self._stat0: dict[str, int] = {}
        self._pids: list[int] = []

    def _stat(self) -> dict[str, int]:
        out = {}
        for line in (self.path / "cpu.stat").read_text().splitlines():
            k, _, v = line.partition(" ")
            if v.strip().isdigit():
                out[k] = int(v)
        return out

    def enter(self, pid: int) -> None:
        """Move process ``pid`` (all its threads; children it starts later too) into the group."""
        if not self._pids:
            self._stat0 = self._stat()
        (self.path / "cgroup.procs").write_text(str(pid))
        self._pids.append(pid)

    def leave(self, pid: int) -> dict[str, Any]:
        """Move ``pid`` back to the parent; the group's throttling since ``enter``."""
        st = self._stat()
        with contextlib.suppress(OSError):       # a process that has exited meanwhile
            (self.parent / "cgroup.procs").write_text(str(pid))
        with contextlib.suppress(ValueError):
            self._pids.remove(pid)
        d = {k: st[k] - self._stat0.get(k, 0) for k in st}
        throttled_s = (d.get("throttled_time", 0) * 1e-9 if self.version == 1
                       else d.get("throttled_usec", 0) * 1e-6)
        return {"periods": d.get("nr_periods"), "throttled_periods": d.get("nr_throttled"),
                "throttled_s": round(throttled_s, 3)}

    def close(self) -> None:
        for pid in list(self._pids):
            self.leave(pid)
        with contextlib.suppress(OSError):
            self.path.rmdir()


class Spinners:
    """``n`` busy processes (nice 0) on ``cpus``: each runnable task gets an equal CFS share, the companion
    ~1/(n+1) of the core (less if others run there too: the measured share says)."""

    def __init__(self, n: int, cpus: set[int]) -> None:
        self.n, self.cpus = n, cpus
        self.how = f"{n} busy sibling processes pinned to CPU {sorted(cpus)} (nominal share 1/{n + 1})"
        self._procs: list[subprocess.Popen[bytes]] = []

    def enter(self, pid: int) -> None:
        for _ in range(self.n):
            p = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            os.sched_setaffinity(p.pid, self.cpus)
            self._procs.append(p)

    def leave(self, pid: int) -> dict[str, Any]:
        for p in self._procs:
            p.terminate()
            p.wait()
        self._procs.clear()
        return {}

    def close(self) -> None:
        self.leave(0)


# --------------------------------------------------------------------------------------- the probe
def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def _thread_cpu(t: threading.Thread) -> float | None:
    if t.ident is None:
        return None
    try:
        return time.clock_gettime(time.pthread_getcpuclockid(t.ident))
    except (OSError, ProcessLookupError):   # the thread has ended
        return None


def _run_delay_s(pid: int) -> dict[int, float]:
    """Per thread: the time it was runnable but waiting for a CPU (/proc/PID/task/TID/schedstat)."""
    out = {}
    with contextlib.suppress(OSError):
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(OSError, ValueError, IndexError):
                out[int(tid)] = int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[1]) * 1e-9
    return out


STAGE_THREADS = {"capture/decode": "capture-reader", "detect": "vision_0", "plan": "planner_0"}


@dataclass
class Probe:
    """Wraps one guidance's parts (instance attributes, nothing of the companion changes) and samples its
    threads' CPU clocks while it flies."""

    g: Any = None
    clock: Any = None
    step_wall_s: list[float] = field(default_factory=list)
    step_cpu_s: float = 0.0
    ingest_cpu_s: float = 0.0
    poll_cpu_s: float = 0.0
    tick_times_s: list[float] = field(default_factory=list)
    sends_s: list[float] = field(default_factory=list)
    latency_s: list[tuple[float, float, float, float]] = field(default_factory=list)
    _taken: dict[float, float] = field(default_factory=dict)
    _pending: list[tuple[float, float, float]] = field(default_factory=list)
    gc_pauses_s: list[tuple[int, float]] = field(default_factory=list)      # (generation, wall s)
    _run_delay0: dict[int, float] = field(default_factory=dict)
    thread_cpu_s: dict[str, float] = field(default_factory=dict)
    run_delay_s: dict[int, float] = field(default_factory=dict)
    _n: int = 0

    def attach(self, g: Any, clock: Any) -> None:
        self.g, self.clock = g, clock
        self._run_delay0 = _run_delay_s(os.getpid())         # cumulative per thread: this flight's part
        step, src, link = g.step, g.source, g.link
        ingest, poll, send = src.ingest, link.poll, link.send_setpoint

        def timed_step(now_s: float) -> None:
            c0, w0 = time.thread_time(), time.perf_counter()
            step(now_s)
            self.step_wall_s.append(time.perf_counter() - w0)
            self.step_cpu_s += time.thread_time() - c0
            self.tick_times_s.append(now_s)
            self._n += 1
            if self._n % 10 == 0:
                self.sample()

        def timed_ingest(now_s: float, lk: Any, mode: Any) -> bool:
            exp0, lv0 = getattr(src, "last_frame_exposure_s", math.nan), getattr(src, "last_vision", None)
            c0 = time.thread_time()
            out = bool(ingest(now_s, lk, mode))
            self.ingest_cpu_s += time.thread_time() - c0
            t = clock.now()
            exp = getattr(src, "last_frame_exposure_s", math.nan)
            if math.isfinite(exp) and exp != exp0:
                self._taken[exp] = t
            lv = getattr(src, "last_vision", None)
            if lv is not None and lv is not lv0 and lv.fix is not None:
                e = lv.fix.measured_at_s
                self._pending.append((e, self._taken.pop(e, math.nan), t))
            return out

        def timed_poll(now_s: float) -> None:
            c0 = time.thread_time()
            poll(now_s)
            self.poll_cpu_s += time.thread_time() - c0

        def timed_send(*a: Any, **k: Any) -> bool:
            ok = bool(send(*a, **k))
            if ok:
                t = clock.now()
                self.sends_s.append(t)
                for e, taken, fused in self._pending:
                    self.latency_s.append((t - e, taken - e, fused - taken, t - fused))
                self._pending.clear()
            return ok

        g.step, src.ingest, link.poll, link.send_setpoint = timed_step, timed_ingest, timed_poll, timed_send
        gc_start: list[float] = []

        def on_gc(phase: str, info: dict[str, Any]) -> None:
            if phase == "start":
                gc_start[:] = [time.perf_counter()]
            elif gc_start:
                self.gc_pauses_s.append((int(info.get("generation", -1)), time.perf_counter() - gc_start[0]))
        self._gc_cb = on_gc
        gc.callbacks.append(on_gc)

    def detach(self) -> None:
        with contextlib.suppress(ValueError, AttributeError):
            gc.callbacks.remove(self._gc_cb)

    def sample(self) -> None:
        """The worker threads' CPU clocks (kept at their last value: they are gone after the flight)."""
        for t in threading.enumerate():
            v = _thread_cpu(t)
            if v is not None:
                self.thread_cpu_s[t.name] = v
        self.run_delay_s.update(_run_delay_s(os.getpid()))

    # ------------------------------------------------------------------ figures
    def figures(self, wall_s: float, proc_cpu_s: float) -> dict[str, Any]:
        main = self.step_cpu_s
        stages = {
            "capture/decode": self.thread_cpu_s.get(STAGE_THREADS["capture/decode"], 0.0),
            "detect": self.thread_cpu_s.get(STAGE_THREADS["detect"], 0.0),
            "fuse": self.ingest_cpu_s,
            "plan": self.thread_cpu_s.get(STAGE_THREADS["plan"], 0.0),
            "stream": main - self.ingest_cpu_s,
        }
        per_stage = {k: {"cpu_s": round(v, 3), "core_pct": round(100.0 * v / wall_s, 2)}
                     for k, v in stages.items()}
        per_stage["stream"]["of_which_mavlink_receive_cpu_s"] = round(self.poll_cpu_s, 3)
        other = proc_cpu_s - sum(stages.values())
        per_stage["other (interpreter, GC, threads not listed)"] = {
            "cpu_s": round(other, 3), "core_pct": round(100.0 * other / wall_s, 2)}
        iv = np.diff(self.sends_s) if len(self.sends_s) > 1 else np.zeros(0)
        missed = int(sum(max(0, round(d / SETPOINT_SLOT_S) - 1) for d in iv))
        period = self.g.config.loop_rate_hz and 1.0 / self.g.config.loop_rate_hz
        ticks = np.asarray(self.tick_times_s)
        late = ticks - (ticks[0] + period * np.arange(len(ticks))) if len(ticks) else ticks
        lat = [x[0] * 1e3 for x in self.latency_s]

        def parts(i: int) -> float | None:
            xs = [x[i] * 1e3 for x in self.latency_s if math.isfinite(x[i])]
            return round(float(np.median(xs)), 1) if xs else None
        src = self.g.source
        vision_frames = getattr(getattr(src, "vision", None), "stats", None)
        return {
            "stages": per_stage,
            "process_cpu_s": round(proc_cpu_s, 3),
            "process_core_pct": round(100.0 * proc_cpu_s / wall_s, 1),
            "waiting_for_cpu_s (runnable, not running: others' load and the quota)": round(sum(
                max(0.0, v - self._run_delay0.get(tid, 0.0)) for tid, v in self.run_delay_s.items()), 2),
            "loop_step_ms": {"median": _r(_pct([1e3 * x for x in self.step_wall_s], 50)),
                             "p99": _r(_pct([1e3 * x for x in self.step_wall_s], 99)),
                             "max": _r(1e3 * max(self.step_wall_s, default=math.nan))},
            "loop_tick_late_ms": {"p99": _r(_pct(list(1e3 * late), 99)),
                                  "max": _r(1e3 * float(late.max()) if len(late) else None)},
            "setpoint_interval_ms": {"n": int(len(iv)), "median": _r(_pct(list(1e3 * iv), 50)),
                                     "p99": _r(_pct(list(1e3 * iv), 99)),
                                     "max": _r(1e3 * float(iv.max()) if len(iv) else None),
                                     "missed_20ms_slots": missed,
                                     "filled_by_the_stream_thread": int(self.g.shaper.filled),
                                     "rate_hz": _r(len(iv) / float(self.sends_s[-1] - self.sends_s[0])
                                                   if len(iv) else None)},
            "frame_to_setpoint_ms": {"n": len(lat), "p50": _r(_pct(lat, 50)), "p99": _r(_pct(lat, 99)),
                                     "max": _r(max(lat, default=math.nan)),
                                     "median parts: exposure->taken / taken->fused / fused->setpoint":
                                         [parts(1), parts(2), parts(3)]},
            "gc_pauses_ms": {"n": len(self.gc_pauses_s),
                             "gen2": len([1 for gen, _ in self.gc_pauses_s if gen == 2]),
                             "p99": _r(_pct([1e3 * d for _, d in self.gc_pauses_s], 99)),
                             "max": _r(1e3 * max((d for _, d in self.gc_pauses_s), default=math.nan))},
            "frames_processed": vision_frames.frames if vision_frames is not None else None,
            "degraded_events": [(round(t, 2), e) for t, e in self.g.log.events if e.startswith("degraded")
                                or e.startswith("budget")],
        }


def _r(x: float | None, nd: int = 2) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


# --------------------------------------------------------------------------------------- one flight
@dataclass
class Placement:
    """Where a flight runs: the companion (this process) pinned to ``companion_cpus``, in ``companion``
    (a ``CpuGroup`` or ``Spinners``; None: as it is), the SITL pinned to ``sitl_cpus``, in ``sitl``."""

    companion_cpus: set[int]
    sitl_cpus: set[int]
    companion: Any = None
    sitl: Any = None

    def describe(self) -> str:
        return (f"companion on CPU {sorted(self.companion_cpus)}"
                + (f" ({self.companion.how})" if self.companion is not None else "")
                + f", SITL on CPU {sorted(self.sitl_cpus)}"
                + (f" ({self.sitl.how})" if self.sitl is not None else ""))

    def close(self) -> None:
        for grp in (self.companion, self.sitl):
            if grp is not None:
                grp.close()


@contextlib.contextmanager
def _placed(pl: Placement, out: dict[str, Any]) -> Iterator[Callable[[int], None]]:
    """Pin this process; yield the SITL hook: pin the SITL and put it in its group, then this process in
    the companion's (the SITL, forked before, is not in the companion's cut); undo it all afterwards."""
    from sitl.harness.realtime import pin_process
    pin_process(0, pl.companion_cpus)
    entered: list[tuple[Any, int]] = []

    def on_sitl(pid: int) -> None:
        pin_process(pid, pl.sitl_cpus)
        for grp, p in ((pl.sitl, pid), (pl.companion, os.getpid())):
            if grp is not None:
                grp.enter(p)
                entered.append((grp, p))
    try:
        yield on_sitl
    finally:
        for grp, p in reversed(entered):
            st = grp.leave(p)
            if grp is pl.companion and st:
                out["cut_stats"] = st
        pin_process(0, set(range(os.cpu_count() or 1)))


def fly_once(condition: str, pl: Placement, seed: int, config: Any = None) -> dict[str, Any]:
    from companion.guidance import GuidanceConfig
    from sitl.harness.realtime import fly_realtime
    from sitl.scenario import load_scenario

    sc = load_scenario("sim_a_straight")
    probe = Probe()
    out: dict[str, Any] = {"condition": condition, "seed": seed, "load_before": loadavg()}
    with _placed(pl, out) as on_sitl:
        t0, w0 = os.times(), time.perf_counter()
        try:
            rep = fly_realtime(sc, seed, config or GuidanceConfig(), vision=True, on_sitl=on_sitl,
                               on_guidance=probe.attach)
        finally:
            probe.detach()
        t1, wall = os.times(), time.perf_counter() - w0
    cpu = (t1.user - t0.user) + (t1.system - t0.system)
    td = rep.get("touchdown") or {}
    out.update({
        "load_after": loadavg(), "outcome": rep["outcome"], "success": bool(rep["success"]),
        "touchdown": {k: td.get(k) for k in ("horizontal_error_m", "horizontal_relative_speed_m_s",
                                             "vertical_speed_m_s", "roll_deg", "pitch_deg")},
        "time_to_touchdown_s": rep.get("time_to_touchdown_s"), "wall_s": round(wall, 2),
        "max_tilt_deg": rep.get("max_tilt_deg"),
        "companion_cpu_share_measured": round(cpu / wall, 3),
        "modes": [(m["mode"], m["reason"]) for m in rep["modes"]],
        "autopilot_modes": [m["mode"] for m in rep.get("autopilot_mode_changes", [])],
        "vision": {k: rep.get("vision", {}).get(k) for k in ("frames", "detections_near",
                                                          "first_marker_detection_range_m",
                                                          "estimate_error_rms_m", "capture_dropped")},
        "mpc_solve_ms": rep.get("mpc", {}).get("solve_time_ms"),
    })
    out.update(probe.figures(wall, cpu))
    return out


# --------------------------------------------------------------------------------------- summary
def _spread(xs: list[float | None]) -> str:
    v = [float(x) for x in xs if x is not None]
    if not v:
        return "-"
    return f"{statistics.median(v):.4g} ({min(v):.4g}-{max(v):.4g})"


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per condition: landed within the limits (n of N), and each figure's median (range) over the runs."""
    out: dict[str, Any] = {}
    for cond in dict.fromkeys(r["condition"] for r in runs):
        rs = [r for r in runs if r["condition"] == cond]
        s: dict[str, Any] = {"landed within the limits": f"{sum(r['success'] for r in rs)} / {len(rs)}",
                             "outcomes": [r["outcome"] for r in rs],
                             "companion CPU share measured": _spread([r["companion_cpu_share_measured"]
                                                                      for r in rs])}
        for st in rs[0]["stages"]:
            s[f"CPU {st}, % of a core"] = _spread([r["stages"][st]["core_pct"] for r in rs])
        for k in ("median", "p99", "max", "missed_20ms_slots", "rate_hz", "filled_by_the_stream_thread"):
            s[f"setpoint interval {k}"] = _spread([r["setpoint_interval_ms"][k] for r in rs])
        for k in ("p50", "p99"):
            s[f"frame-to-setpoint {k} ms"] = _spread([r["frame_to_setpoint_ms"][k] for r in rs])
        s["loop step p99 ms"] = _spread([r["loop_step_ms"]["p99"] for r in rs])
        s["touchdown error m"] = _spread([r["touchdown"]["horizontal_error_m"] for r in rs])
        s["time to touchdown s"] = _spread([r["time_to_touchdown_s"] for r in rs])
        s["largest tilt in flight deg"] = _spread([r["max_tilt_deg"] for r in rs])
        s["runs with degraded mode"] = sum(1 for r in rs if r["degraded_events"])
        out[cond] = s
    return out


CONDITIONS = ("full", "cut", "cut-no-degraded", "cut-position-setpoints")


def placements(cut_kind: str, share: float, period_s: float, companion_cpu: int, sitl_cpu: int,
               weight: float | None, conditions: tuple[str, ...]) -> dict[str, Placement]:
    """The conditions' placements (the two cut ones share one). ``weight``: the SITL's and the
    companion's cgroups weigh this many nice-0 tasks, so that other load on a shared machine does not take
    the cores they are given (None: an equal share with everything else running)."""
    cc, cs = {companion_cpu}, {sitl_cpu}
    sitl = CpuGroup("cpu_budget_sitl", weight=weight) if weight else None
    out: dict[str, Placement] = {}
    cut: Any = None
    for cond in conditions:
        if cond == "full":
            comp = CpuGroup("cpu_budget_full", weight=weight) if weight else None
        else:
            if cut is None:
                cut = (Spinners(max(1, round(1.0 / share) - 1), cc) if cut_kind == "spinners" else
                       CpuGroup("cpu_budget_cut", share=share, period_s=period_s, weight=weight))
            comp = cut
        out[cond] = Placement(cc, cs, comp, sitl)
    return out


def run(runs: int = 5, share: float = 0.25, cut_kind: str = "cgroup", period_s: float = 0.004,
        companion_cpu: int = 1, sitl_cpu: int = 0, seeds: tuple[int, ...] = (1,),
        conditions: tuple[str, ...] = ("full", "cut"), weight: float | None = 8.0,
        config_file: str | None = None, log: Callable[[str], None] = print) -> dict[str, Any]:
    """``runs`` flights per condition, interleaved: ``full`` (one core), ``cut`` (``share`` of it),
    ``cut-no-degraded`` (the same with the degraded mode off, for comparison), ``cut-position-setpoints``
    (the cut with position setpoints only: ``[budget] velocity_setpoints = "never"``)."""
    import dataclasses

    from sitl.harness.companion_config import load_guidance_file
    gf = load_guidance_file(config_file)
    cfg = gf.guidance
    by_condition = {
        "cut-no-degraded": dataclasses.replace(cfg, budget=dataclasses.replace(cfg.budget, enabled=False)),
        "cut-position-setpoints": dataclasses.replace(
            cfg, budget=dataclasses.replace(cfg.budget, velocity_setpoints="never"))}
    pls = placements(cut_kind, share, period_s, companion_cpu, sitl_cpu, weight, conditions)
    res: dict[str, Any] = {"machine": machine(), "load_before": loadavg(),
                           "placement": {c: p.describe() for c, p in pls.items()}, "share_nominal": share,
                           "config": str(gf.path), "runs": []}
    log(f"machine: {res['machine']}; load {res['load_before']}")
    for c, p in pls.items():
        log(f"  {c}: {p.describe()}")
    try:
        for i in range(runs):
            for cond in conditions:
                seed = seeds[i % len(seeds)]
                r = fly_once(cond, pls[cond], seed, by_condition.get(cond, cfg))
                res["runs"].append(r)
                sp, fl = r["setpoint_interval_ms"], r["frame_to_setpoint_ms"]
                log(f"{cond} run {i + 1} seed {seed}: {r['outcome']} success={r['success']} "
                    f"err={r['touchdown']['horizontal_error_m']} tilt max {r['max_tilt_deg']} deg "
                    f"share={r['companion_cpu_share_measured']} "
                    f"setpoints {sp['rate_hz']} Hz p99/max {sp['p99']}/{sp['max']} ms missed "
                    f"{sp['missed_20ms_slots']} filled {sp['filled_by_the_stream_thread']}; "
                    f"frame-to-setpoint p99 {fl['p99']} ms; degraded "
                    f"{len(r['degraded_events'])}; load {r['load_before']} -> {r['load_after']}")
    finally:
        for p in pls.values():          # idempotent: the placements share their groups
            p.close()
    res["load_after"] = loadavg()
    res["summary"] = summarise(res["runs"])
    return res


def bench_section(quick: bool = False) -> dict[str, Any]:
    """``make bench``'s section: one flight at one full core and, where a cgroup quota can be made (root),
    one at a quarter of it; the figures of ``summarise`` per condition, the machine and its load."""
    runs = 1 if quick else 2
    try:
        res = run(runs, conditions=("full", "cut"), log=lambda s: None)
    except CutUnavailable as e:
        res = run(runs, conditions=("full",), weight=None, log=lambda s: None)
        res["placement"]["cut"] = f"not measured: {e}"
    out: dict[str, Any] = {"machine": res["machine"], "load before / after":
                           f"{res['load_before']} / {res['load_after']}"}
    for cond, pl in res["placement"].items():
        out[f"{cond}: placement"] = pl
        for k, v in res["summary"].get(cond, {}).items():
            out[f"{cond}: {k}"] = v
    return out


def main(argv: list[str] | None = None) -> int:
    from companion.common.configio import ConfigError
    ap = argparse.ArgumentParser(prog="python -m bench.cpu_budget", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="flights per condition (default 5)")
    ap.add_argument("--share", type=float, default=0.25, help="the cut: share of one core (default 0.25)")
    ap.add_argument("--cut", choices=("cgroup", "spinners"), default="cgroup")
    ap.add_argument("--period-ms", type=float, default=4.0, help="the quota's period (default 4 ms)")
    ap.add_argument("--companion-cpu", type=int, default=1)
    ap.add_argument("--sitl-cpu", type=int, default=0)
    ap.add_argument("--seeds", default="1", help="comma-separated SITL seeds, cycled (default 1)")
    ap.add_argument("--conditions", default="full,cut",
                    help="comma-separated, of " + ", ".join(CONDITIONS) + " (default full,cut)")
    ap.add_argument("--weight", type=float, default=8.0,
                    help="the SITL's and the companion's cgroups weigh this many nice-0 tasks (default 8), "
                         "so that other load does not take their cores; 0: an equal share")
    ap.add_argument("--config", metavar="FILE", help="fly the guidance of this companion.toml (default: the "
                                                     "shipped one)")
    ap.add_argument("--json", metavar="FILE", help="write every figure as JSON")
    a = ap.parse_args(argv)
    conds = tuple(c.strip() for c in a.conditions.split(",") if c.strip())
    if not conds or any(c not in CONDITIONS for c in conds):
        ap.error(f"--conditions: a comma-separated list of {', '.join(CONDITIONS)}, got {a.conditions!r}")
    try:
        res = run(a.runs, a.share, a.cut, a.period_ms * 1e-3, a.companion_cpu, a.sitl_cpu,
                  tuple(int(s) for s in a.seeds.split(",")), conds, a.weight or None, a.config)
    except CutUnavailable as e:
        print(f"cpu_budget: {e}", file=sys.stderr)
        return 2
    except ConfigError as e:
        print(f"cpu_budget: {e}", file=sys.stderr)
        return 2
    print(f"load average before {res['load_before']}, after {res['load_after']}")
    for cond, s in res["summary"].items():
        print(f"== {cond}: {res['placement'][cond]}")
        for k, v in s.items():
            print(f"  {k:48s} {v}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
