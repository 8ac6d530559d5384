"""A pool of thousands of distinct SUMO drivers for the scale benchmarks, cached under out/.

The open road (``sumo_scenarios.open_road``: SUMO's own IDM + LC2013 drivers, each with a vType
of its own, 4000 + 600 veh/h, vehicles entering and leaving) is recorded for ``seconds``
simulated seconds per seed. Every observed vehicle is one driver; none is a copy of another.
Drivers qualify with at least ``MIN_SAMPLES`` (10) samples and a visited state after
``drop_rare_states``: a stricter bar than the service's default (``TAS_WINDOW__MIN_SAMPLES=2``,
the rule of ``detection.pipeline.scored_agents``), so that every driver of the pool enters the
service's program at either setting.
They are kept in order of entry, so ``take(N)`` is the first N drivers of the road and
``churn(N, 0.1)`` replaces the oldest 10 % of them by the next drivers on the road, none of
which is in the pool (a sliding window's turnover).

Cached per (seed, seconds) in ``out/scale-pool/`` (gitignored): per-driver transitions
(s, a, s2) as produced by ``detection.pipeline.track_transitions`` with ``DEFAULT_PIPELINE``
and the raw observations as columns (``bench_reads.py`` posts them), so a rerun loads in about
a second instead of simulating again.

    python benchmarks/scale_pool.py                  # build / load the default pool, print it
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.defaults import DEFAULT_PIPELINE
from detection.pipeline import TransitionModel, drop_rare_states, policies_of, track_transitions
from detection.tracks import tracks_from_observations
from observations.record import Observation
from solver.discretize import Discretization, count_actions, count_transitions

CACHE = Path(__file__).resolve().parents[1] / "out" / "scale-pool"
MIN_SAMPLES = 10  # samples a driver of the pool has at least
DEFAULT_SECONDS = 4800.0  # about 6000 qualifying drivers at 4600 veh/h
FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Inputs:
    """What the worker hands to ``JointIRLDetector.fit`` for a set of drivers."""

    agent_ids: list[str]
    P: FloatArray  # (m, n, n), estimated from these drivers' transitions
    policies: IntArray  # (N, n), -1 off the visited states
    visited: NDArray[np.bool_]  # (N, n)
    counts: IntArray  # (N, n, m) samples per visited state and action
    disc: Discretization  # the states and actions of ``counts`` (the default's score reads them)

    @property
    def distinct(self) -> int:
        """Distinct (policy on the visited states) rows: the blocks left after merging."""
        return int(np.unique(self.policies, axis=0).shape[0])


@dataclass(frozen=True)
class Pool:
    """Qualifying drivers in order of entry; transitions concatenated, ``offsets`` (N + 1,)."""

    agent_ids: list[str]
    labels: NDArray[np.bool_]  # (N,) ground truth: anomalous
    samples: IntArray  # (N,)
    s: NDArray[np.int8]
    a: NDArray[np.int8]
    s2: NDArray[np.int8]
    offsets: IntArray
    obs: dict[str, Any]  # raw observation columns of ALL observed vehicles (see _columns)

    def __len__(self) -> int:
        return len(self.agent_ids)

    def inputs(self, idx: IntArray) -> Inputs:
        """The worker's fit inputs for drivers ``idx`` (P from their own transitions)."""
        disc = DEFAULT_PIPELINE.disc
        n, m = disc.n_states, disc.n_actions
        lo, hi = self.offsets[idx], self.offsets[idx + 1]
        Q = np.zeros((idx.size, n, m), dtype=np.int64)
        parts = [np.arange(x, y) for x, y in zip(lo.tolist(), hi.tolist(), strict=True)]
        rows = np.concatenate(parts)
        who = np.repeat(np.arange(idx.size), hi - lo)
        s, a, s2 = (x[rows].astype(np.int64) for x in (self.s, self.a, self.s2))
        np.add.at(Q, (who, s, a), 1)
        D = count_transitions(s, a, s2, n, m)
        Q = drop_rare_states(Q, DEFAULT_PIPELINE.min_state_samples)
        P = TransitionModel(DEFAULT_PIPELINE, D, int(idx.size)).P()
        policies, visited = policies_of(Q)
        ids = [self.agent_ids[i] for i in idx.tolist()]
        return Inputs(ids, P, policies, visited, Q, disc)

    def take(self, N: int) -> IntArray:
        """The first ``N`` drivers of the road."""
        if N > len(self):
            raise ValueError(f"the pool has {len(self)} drivers, {N} asked for")
        return np.arange(N, dtype=np.int64)

    def churn(self, N: int, share: float) -> IntArray:
        """The first ``N`` with the oldest ``share`` replaced by the next drivers (new ones)."""
        k = int(round(share * N))
        if N + k > len(self):
            raise ValueError(f"the pool has {len(self)} drivers, {N + k} needed")
        return np.arange(k, N + k, dtype=np.int64)

    def observations(self, t_max_s: float) -> list[Observation]:
        """The raw observations with ``t < t_max_s`` (every observed vehicle), in time order."""
        c = self.obs
        keep = np.flatnonzero(c["t"] < t_max_s)
        names = c["names"]
        out = []
        for k in keep.tolist():
            lead = int(c["leader"][k])
            acc = float(c["accel"][k])
            out.append(
                Observation(
                    str(names[c["agent"][k]]),
                    float(c["t"][k]),
                    float(c["speed"][k]),
                    int(c["lane"][k]),
                    None if np.isnan(acc) else acc,
                    None if lead < 0 else str(names[lead]),
                    None if lead < 0 else float(c["leader_speed"][k]),
                    None if lead < 0 else float(c["gap"][k]),
                )
            )
        return out


def _columns(observations: list[Observation]) -> dict[str, Any]:
    names = sorted({o.agent_id for o in observations} | {o.leader_id or "" for o in observations})
    ix = {v: i for i, v in enumerate(names)}
    nan = float("nan")
    return {
        "names": np.array(names),
        "agent": np.array([ix[o.agent_id] for o in observations], dtype=np.int32),
        "t": np.array([o.t for o in observations]),
        "speed": np.array([o.speed for o in observations]),
        "lane": np.array([o.lane for o in observations], dtype=np.int8),
        "accel": np.array([nan if o.accel is None else o.accel for o in observations]),
        "leader": np.array(
            [-1 if o.leader_id is None else ix[o.leader_id] for o in observations], dtype=np.int32
        ),
        "leader_speed": np.array(
            [nan if o.leader_speed is None else o.leader_speed for o in observations]
        ),
        "gap": np.array([nan if o.gap is None else o.gap for o in observations]),
    }


def _record(seed: int, seconds: float) -> dict[str, Any]:
    from sumo_scenarios.open_road import OpenRoadConfig, record_open_road_run

    t0 = time.perf_counter()
    run = record_open_road_run(OpenRoadConfig(seed=seed, seconds=seconds))
    tracks = tracks_from_observations(run.observations)
    n, m = DEFAULT_PIPELINE.disc.n_states, DEFAULT_PIPELINE.disc.n_actions
    ids, samples, parts = [], [], []
    for tr in tracks:  # in order of first appearance: order of entry
        s, a, s2 = track_transitions(tr, DEFAULT_PIPELINE)
        Q = drop_rare_states(count_actions(s, a, n, m), DEFAULT_PIPELINE.min_state_samples)
        if len(tr) < MIN_SAMPLES or Q.sum() == 0:
            continue
        ids.append(tr.agent_id)
        samples.append(len(tr))
        parts.append((s, a, s2))
    sizes = np.array([p[0].size for p in parts], dtype=np.int64)
    cat = [np.concatenate([p[j] for p in parts]).astype(np.int8) for j in range(3)]
    print(
        f"open road seed {seed}, {seconds:g} s: {len(run.labels)} vehicles observed, "
        f"{len(ids)} qualify; {len(run.observations):,} observations, "
        f"{time.perf_counter() - t0:.1f} s",
        flush=True,
    )
    return {
        "ids": np.array(ids),
        "labels": np.array([run.labels[v] for v in ids]),
        "samples": np.array(samples, dtype=np.int64),
        "s": cat[0],
        "a": cat[1],
        "s2": cat[2],
        "offsets": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        **{f"obs_{k}": v for k, v in _columns(run.observations).items()},
    }


def load_pool(seed: int = 0, seconds: float = DEFAULT_SECONDS) -> Pool:
    """The pool of one open-road run, recorded once and then read from ``out/scale-pool``."""
    path = CACHE / f"open-road-seed{seed}-{seconds:g}s.npz"
    if not path.exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        data = _record(seed, seconds)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **data)
        tmp.replace(path)
    z = np.load(path)
    obs = {k[4:]: z[k] for k in z.files if k.startswith("obs_")}
    return Pool(
        [str(v) for v in z["ids"]],
        z["labels"],
        z["samples"],
        z["s"],
        z["a"],
        z["s2"],
        z["offsets"],
        obs,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=DEFAULT_SECONDS)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 500, 1000, 2000, 5000])
    args = ap.parse_args()
    t0 = time.perf_counter()
    pool = load_pool(args.seed, args.seconds)
    print(f"{len(pool)} qualifying drivers, loaded in {time.perf_counter() - t0:.1f} s\n")
    print("| drivers | anomalous | distinct policy blocks | after 10 % churn |")
    print("|---|---|---|---|")
    for N in args.sizes:
        a, b = pool.inputs(pool.take(N)), pool.inputs(pool.churn(N, 0.1))
        anom = int(pool.labels[pool.take(N)].sum())
        print(f"| {N} | {anom} | {a.distinct} | {b.distinct} |")


if __name__ == "__main__":
    main()
