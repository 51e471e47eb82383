"""Record the QPs the planner really solves in lockstep landings, and sample them (``bench.qp_solvers``).

A ``LandingQp.observers`` hook copies every solve (bounds, OSQP's solution, status, iterations, time,
the instance's tag and settings, and ``P``/``A`` by reference); :func:`fly` flies one landing at one
horizon N and returns them. :func:`sample` keeps a deterministic stratified sample of whole candidates
(the 3 per-axis QPs of one candidate time-to-go stay together): the *hard* ones (not solved, the tight
retry, or iterations above the flight's 90th percentile) and the rest, each stratum every k-th,
with weight k, so that weighted statistics estimate the whole flight's. Each kept QP also keeps its
predecessor on the same OSQP instance (the warm start a replan really has). :func:`save` and
:func:`load` keep a sample on disk (``--record DIR`` / ``--replay DIR``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from bench.qp_peers import OsqpRecipe, Qp

FloatArray = NDArray[np.float64]
HARD_ITER_QUANTILE = 90.0


@dataclass(frozen=True)
class FlightSpec:
    """One landing to record: a scenario name (or ``campaign_ab#SEED``), its seed, the horizon N."""

    scenario: str
    seed: int
    n: int

    @property
    def id(self) -> str:
        return f"{self.scenario}/seed{self.seed}/N{self.n}"


@dataclass(frozen=True)
class Event:
    """One recorded solve (scaled units; ``x`` is OSQP's solution, None without one)."""

    flight: str
    n: int
    chain: int              # the OSQP instance (within the flight)
    mode: str
    search: bool
    axis: int
    tight: bool
    status: str
    iterations: int
    osqp_s: float
    a_id: int
    p_id: int
    lo: FloatArray
    hi: FloatArray
    x: FloatArray | None
    settings: dict[str, Any]


@dataclass
class Recording:
    """The events of some flights, ``P`` diagonals and ``A`` matrices by id, the flights' wall time."""

    events: list[Event]
    p_table: dict[int, FloatArray]
    a_table: dict[int, sparse.csc_matrix]
    n_state: dict[int, int]                 # per A id: the leading state variables
    wall_s: dict[str, float]
    n_chains: int = 0

    def qp(self, e: Event) -> Qp:
        return Qp(self.p_table[e.p_id], self.a_table[e.a_id], e.lo, e.hi, self.n_state[e.a_id],
                  OsqpRecipe(e.settings, e.tight), (e.a_id, e.p_id))


@dataclass(frozen=True)
class Sampled:
    """A kept candidate: its events (indices into the recording), predecessors (-1: none), weight."""

    events: tuple[int, ...]
    prev: tuple[int, ...]
    weight: float
    hard: bool


class _Recorder:
    def __init__(self, flight: str, n: int, rec: Recording) -> None:
        self.flight, self.n, self.rec = flight, n, rec
        self._chains: dict[int, tuple[Any, int]] = {}
        self._a: dict[int, tuple[Any, int]] = {}
        self._p: dict[int, tuple[Any, int]] = {}

    def _id(self, table: dict[int, tuple[Any, int]], obj: Any, store: dict[int, Any] | None) -> int:
        """A recording-wide id of ``obj`` (an instance, ``A`` or ``P``): held here, so ``id()`` is never
        reused for another object; matrices are copied into ``store`` once."""
        hit = table.get(id(obj))
        if hit is not None and hit[0] is obj:
            return hit[1]
        if store is not None:
            new = max(store, default=-1) + 1
            store[new] = obj.copy()
        else:
            new = self.rec.n_chains
            self.rec.n_chains += 1
        table[id(obj)] = (obj, new)
        return new

    def __call__(self, qp: Any, lo: FloatArray, hi: FloatArray, status: Any, x: FloatArray | None,
                 iterations: int, solve_s: float) -> None:
        if not hasattr(qp, "settings"):
            return          # a DAQP (condensed) solve: the recording is of OSQP's, with its settings
        rec = self.rec
        chain = self._id(self._chains, qp, None)
        a_id = self._id(self._a, qp.a_matrix, rec.a_table)
        rec.n_state[a_id] = 3 * (qp.n_knots + 1) * qp.n_axes if qp.n_axes == 1 else 0
        p_id = self._id(self._p, qp.p_diag, rec.p_table)
        tag = qp.tag
        rec.events.append(Event(self.flight, self.n, chain, tag.mode, tag.search, tag.axis,
                                bool(qp.last_solve_tight), status.value, int(iterations), float(solve_s),
                                a_id, p_id, lo.copy(), hi.copy(), None if x is None else np.array(x),
                                dataclasses.asdict(qp.settings)))


def scenario_of(spec: FlightSpec) -> Any:
    from sitl.harness.campaign import variant
    from sitl.scenario import load_scenario
    if "#" in spec.scenario:
        name, run = spec.scenario.split("#")
        return variant(name, int(run))
    return load_scenario(spec.scenario)


@contextmanager
def recording(rec: Recording, flight: str, n: int) -> Iterator[None]:
    """Within the block every OSQP landing-QP solve is appended to ``rec`` as one of ``flight``'s events."""
    from companion.mpc.qp import LandingQp
    obs = _Recorder(flight, n, rec)
    LandingQp.observers.append(obs)
    try:
        yield
    finally:
        LandingQp.observers.remove(obs)


def fly(spec: FlightSpec, rec: Recording) -> str:
    """Fly one lockstep landing (DGPS only) at horizon ``spec.n``, appending its solves to ``rec``;
    returns how the flight ended."""
    from companion.guidance import GuidanceConfig
    from companion.mpc import MpcConfig
    from sitl.harness.lockstep import LockstepLanding

    t0 = time.perf_counter()
    with recording(rec, spec.id, spec.n):
        # flown on OSQP: the recording's "osqp flight" row is OSQP's own verdict on each QP; the QPs are
        # the same whichever solver flies (DAQP solves the same problem condensed)
        cfg = GuidanceConfig(mpc=MpcConfig(horizon_steps=spec.n, solver="osqp"))
        run = LockstepLanding(scenario_of(spec), seed=spec.seed, config=cfg, vision=False).run()
    rec.wall_s[spec.id] = time.perf_counter() - t0
    return str(run.end.value) if run.end is not None else "?"


def candidates(events: list[Event], idx: list[int]) -> list[list[int]]:
    """Group a flight's events into candidates: the consecutive per-axis solves of one instance set."""
    groups: list[list[int]] = []
    last: Event | None = None
    for i in idx:
        e = events[i]
        same = (last is not None and e.axis > last.axis >= 0 and e.mode == last.mode
                and e.search == last.search and e.tight == last.tight)
        if same:
            groups[-1].append(i)
        else:
            groups.append([i])
        last = e
    return groups


def sample(rec: Recording, easy_per_flight: int, hard_per_flight: int) -> list[Sampled]:
    """The stratified sample of every flight's candidates (deterministic: strata by iterations/status)."""
    by_flight: dict[str, list[int]] = {}
    for i, e in enumerate(rec.events):
        by_flight.setdefault(e.flight, []).append(i)
    out: list[Sampled] = []
    for idx in by_flight.values():
        prev_of: dict[int, int] = {}
        last_in_chain: dict[int, int] = {}
        for i in idx:
            c = rec.events[i].chain
            prev_of[i] = last_in_chain.get(c, -1)
            last_in_chain[c] = i
        groups = candidates(rec.events, idx)
        its = np.array([max(rec.events[i].iterations for i in g) for g in groups], dtype=float)
        cut = float(np.percentile(its, HARD_ITER_QUANTILE)) if its.size else math.inf

        strata: dict[bool, list[list[int]]] = {True: [], False: []}
        for g, it in zip(groups, its):
            hard = it > cut or any(rec.events[i].status != "solved" or rec.events[i].tight for i in g)
            strata[hard].append(g)
        for is_hard, members in strata.items():
            budget = hard_per_flight if is_hard else easy_per_flight
            if not members or budget <= 0:
                continue
            k = max(1, math.ceil(len(members) / budget))
            for g in members[::k]:
                out.append(Sampled(tuple(g), tuple(prev_of[i] for i in g), float(k), is_hard))
    return out


# ------------------------------------------------------------------------------------------ on disk
def save(rec: Recording, picks: list[Sampled], out_dir: Path) -> None:
    """Keep the sampled events, their predecessors and the matrices they use in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    keep = sorted({i for s in picks for i in s.events + s.prev if i >= 0})
    new_of = {old: new for new, old in enumerate(keep)}
    arrays: dict[str, Any] = {}
    meta: list[dict[str, Any]] = []
    for new, old in enumerate(keep):
        e = rec.events[old]
        arrays[f"lo{new}"], arrays[f"hi{new}"] = e.lo, e.hi
        if e.x is not None:
            arrays[f"x{new}"] = e.x
        meta.append({k: v for k, v in dataclasses.asdict(e).items() if k not in ("lo", "hi", "x")})
    for pid in {rec.events[i].p_id for i in keep}:
        arrays[f"p{pid}"] = rec.p_table[pid]
    for aid in {rec.events[i].a_id for i in keep}:
        a = rec.a_table[aid]
        arrays[f"a{aid}_data"], arrays[f"a{aid}_indices"] = a.data, a.indices
        arrays[f"a{aid}_indptr"], arrays[f"a{aid}_shape"] = a.indptr, np.array(a.shape)
    np.savez_compressed(out_dir / "qps.npz", **arrays)
    samples = [{"events": [new_of[i] for i in s.events], "prev": [new_of.get(i, -1) for i in s.prev],
                "weight": s.weight, "hard": s.hard} for s in picks]
    (out_dir / "qps.json").write_text(json.dumps({"events": meta, "samples": samples, "wall_s": rec.wall_s,
                                                  "n_state": rec.n_state}, indent=0))


def load(in_dir: Path) -> tuple[Recording, list[Sampled]]:
    """What :func:`save` wrote."""
    meta = json.loads((in_dir / "qps.json").read_text())
    z = np.load(in_dir / "qps.npz")
    events = []
    for i, m in enumerate(meta["events"]):
        events.append(Event(**m, lo=z[f"lo{i}"], hi=z[f"hi{i}"], x=z[f"x{i}"] if f"x{i}" in z else None))
    p_table = {int(k[1:]): z[k] for k in z.files if k.startswith("p")}
    a_table = {}
    for aid in {e.a_id for e in events}:
        shape = tuple(int(v) for v in z[f"a{aid}_shape"])
        a_table[aid] = sparse.csc_matrix((z[f"a{aid}_data"], z[f"a{aid}_indices"], z[f"a{aid}_indptr"]),
                                         shape=shape)
    rec = Recording(events, p_table, a_table, {int(k): v for k, v in meta["n_state"].items()}, meta["wall_s"])
    picks = [Sampled(tuple(s["events"]), tuple(s["prev"]), float(s["weight"]), bool(s["hard"]))
             for s in meta["samples"]]
    return rec, picks
