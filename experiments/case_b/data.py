"""Case study B data: SUMO runs in parallel processes, the training set and the test bank.

One training run gives the 100 trajectories the transition model is estimated from; separate
test runs (other seeds) give a bank of labelled agents, from which every randomised selection
draws a pool of 50 agents with exactly ``round(50 r_a)`` anomalous ones.

Each simulation runs in its own fresh process (libsumo holds one simulation per process) and
returns numpy tracks, not Python observation objects, to keep the transfer small.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detection.tracks import AgentTrack, tracks_from_observations


@dataclass(frozen=True)
class SimSpec:
    """One simulation: the ScenarioConfig fields we set (times in simulated seconds)."""

    seed: int
    seconds: float
    anomaly_rate: float
    anomaly_profile: str
    n_vehicles: int
    id_prefix: str


@dataclass(frozen=True)
class SimResult:
    spec: SimSpec
    tracks: list[AgentTrack]
    anomalous: NDArray[np.bool_]  # (len(tracks),) the scenario's labels
    seconds_wall: float


def run_simulation(spec: SimSpec) -> SimResult:
    """Run one SUMO simulation (call in a fresh process) and return its tracks and labels."""
    import time

    from sumo_scenarios.config import ScenarioConfig
    from sumo_scenarios.run import simulate

    t0 = time.perf_counter()
    cfg = ScenarioConfig(
        seconds=spec.seconds,
        seed=spec.seed,
        anomaly_rate=spec.anomaly_rate,
        anomaly_profile=spec.anomaly_profile,  # type: ignore[arg-type]
        n_vehicles=spec.n_vehicles,
        id_prefix=spec.id_prefix,
    )
    observations, labels = simulate(cfg, in_process=True)
    tracks = tracks_from_observations(observations)
    anomalous = np.array([bool(labels.get(t.agent_id, False)) for t in tracks], dtype=bool)
    return SimResult(spec, tracks, anomalous, time.perf_counter() - t0)


def run_simulations(
    specs: list[SimSpec], jobs: int, on_done: Callable[[SimResult], None] | None = None
) -> list[SimResult]:
    """All simulations, ``jobs`` at a time, each in a fresh spawned process; results in order."""
    if jobs <= 1:
        out = []
        for s in specs:
            out.append(_in_fresh_process(s))
            if on_done:
                on_done(out[-1])
        return out
    ctx = mp.get_context("spawn")
    results: dict[int, SimResult] = {}
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, max_tasks_per_child=1) as ex:
        futs = {ex.submit(run_simulation, s): k for k, s in enumerate(specs)}
        for f in cf.as_completed(futs):
            results[futs[f]] = f.result()
            if on_done:
                on_done(results[futs[f]])
    return [results[k] for k in range(len(specs))]


def _in_fresh_process(spec: SimSpec) -> SimResult:
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        return ex.submit(run_simulation, spec).result()


@dataclass(frozen=True)
class Bank:
    """Labelled test agents pooled over the test runs."""

    tracks: list[AgentTrack]
    anomalous: NDArray[np.bool_]  # (B,)

    @property
    def n_normal(self) -> int:
        return int(np.sum(~self.anomalous))

    @property
    def n_anomalous(self) -> int:
        return int(np.sum(self.anomalous))


def make_bank(results: list[SimResult], min_samples: int) -> Bank:
    """Agents of the test runs with at least ``min_samples`` samples."""
    tracks: list[AgentTrack] = []
    labels: list[bool] = []
    for r in results:
        for tr, a in zip(r.tracks, r.anomalous.tolist(), strict=True):
            if len(tr) >= min_samples:
                tracks.append(tr)
                labels.append(bool(a))
    return Bank(tracks, np.asarray(labels, dtype=bool))


def training_tracks(result: SimResult, n: int, rng: np.random.Generator) -> list[AgentTrack]:
    """``n`` trajectories of the training run, chosen at random (all of them if fewer)."""
    k = min(n, len(result.tracks))
    idx = np.sort(rng.choice(len(result.tracks), size=k, replace=False))
    return [result.tracks[i] for i in idx]


@dataclass(frozen=True)
class Selection:
    """One pool: indices into the bank (normal agents first) and their labels."""

    rate: float
    run: int
    index: NDArray[np.int64]  # (pool,)
    y: NDArray[np.int64]  # (pool,) 1 = anomalous


def draw_selection(
    bank: Bank, pool: int, rate: float, run: int, rng: np.random.Generator
) -> Selection:
    """A pool with exactly round(pool * rate) anomalous agents, drawn without replacement."""
    k = int(round(pool * rate))
    normal = np.flatnonzero(~bank.anomalous)
    anom = np.flatnonzero(bank.anomalous)
    if k > anom.size or pool - k > normal.size:
        raise ValueError(
            f"the test bank has {normal.size} normal and {anom.size} anomalous agents; "
            f"a pool of {pool} at rate {rate} needs {pool - k} and {k}"
        )
    idx = np.concatenate(
        [rng.choice(normal, pool - k, replace=False), rng.choice(anom, k, replace=False)]
    )
    y = np.concatenate([np.zeros(pool - k, dtype=np.int64), np.ones(k, dtype=np.int64)])
    return Selection(rate, run, idx.astype(np.int64), y)
