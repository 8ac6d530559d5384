"""Service benchmark: warm vs cold re-solves on a sliding window, and ingest throughput.

A real SUMO run is recorded first (``--vehicles`` on the ring, ``--seconds`` simulated). Then the
window slides over it ``--step`` simulated seconds at a time; after each step one worker that
keeps its detector (warm start) and two fresh workers (cold: HiGHS "auto" = interior point with
crossover, and cold dual simplex) solve the same snapshot. Printed: per-solve seconds (wall time
of ``run_once``: model estimate + program assembly + HiGHS), iterations, and the largest relative
objective difference warm vs cold. Then the store's ingest rate and the HTTP ingest rate
(``POST /v1/observations`` through uvicorn on loopback).

    python benchmarks/bench_service.py                 # 105 vehicles, about 2 minutes
    python benchmarks/bench_service.py --rings 4      # 420 agents
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace
from typing import Any

import httpx

from detection.metrics import roc_auc
from observations.record import Observation
from service.api.app import create_app
from service.ingest.store import TrajectoryStore
from service.server import serve_in_thread
from service.settings import Settings
from service.solving.results import SolveSummary
from service.solving.worker import SolveWorker
from solver.discretize import Discretization
from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.process import ScenarioProcess


def record(args: argparse.Namespace) -> tuple[list[list[Observation]], dict[str, bool]]:
    """``--rings`` SUMO runs (seeds seed, seed+1, ...) side by side, batched every ``--step``
    simulated seconds; ring k's agent ids get the prefix ``k.`` so they are distinct agents."""
    t0 = time.perf_counter()
    runs: list[list[list[Observation]]] = []
    truth: dict[str, bool] = {}
    for k in range(args.rings):
        cfg = ScenarioConfig(
            seconds=args.seconds,
            seed=args.seed + k,
            anomaly_rate=0.1,
            anomaly_profile="mixed",
            n_vehicles=args.vehicles,
        )
        with ScenarioProcess(cfg, batch_seconds=args.step) as proc:
            truth.update({f"{k}.{a}": bad for a, bad in proc.labels().items()})
            runs.append([[replace(o, agent_id=f"{k}.{o.agent_id}") for o in b] for b in proc])
    batches = [[o for run in runs for o in run[i]] for i in range(min(map(len, runs)))]
    n = sum(map(len, batches))
    print(
        f"recorded {n} observations of {args.rings} x {args.vehicles} vehicles, "
        f"{args.seconds:g} s simulated, in {time.perf_counter() - t0:.1f} s wall"
    )
    return batches, truth


def quality(worker: SolveWorker, truth: dict[str, bool]) -> None:
    """How the last answer's flags and distances match the scenario's ground truth."""
    res = worker.state.result
    if res is None:
        return
    flagged = {a.agent_id for a in res.flagged()}
    bad = {a.agent_id for a in res.agents if truth[a.agent_id]}
    tp = len(flagged & bad)
    auc = roc_auc([truth[a.agent_id] for a in res.agents], [a.distance for a in res.agents])
    print(
        f"\nflags of the last window vs ground truth: {len(flagged)} flagged, {tp} of {len(bad)}"
        f" anomalous agents among them (precision {tp / max(1, len(flagged)):.2f}, recall"
        f" {tp / max(1, len(bad)):.2f}); ROC AUC of the distances {auc:.2f}"
    )


def _settings(method: str, warm: bool) -> Settings:
    return Settings(scenario={"enabled": False}, solver={"method": method, "warm_start": warm})


def sliding(args: argparse.Namespace, batches: list[list[Observation]]) -> SolveWorker:
    store = TrajectoryStore(Discretization(), args.window)
    warm = SolveWorker(store, _settings("auto", True))
    rows: dict[str, list[SolveSummary]] = {
        "warm (auto)": [],
        "cold ipm (auto)": [],
        "cold simplex": [],
    }
    worst = 0.0
    fill = int(args.window / args.step)
    print(f"\nsliding window W={args.window:g} s, step {args.step:g} s; first {fill} steps fill it")
    head = f"{'step':>4} {'agents':>6} {'blocks':>6} | {'warm s':>7} {'it':>6} |"
    print(head + f" {'ipm s':>7} {'it':>5} | {'splx s':>7} {'it':>6} | rel.obj.diff")
    for k, batch in enumerate(batches):
        store.add(batch)
        if k < 1:
            continue
        w = warm.run_once()
        c_ipm = SolveWorker(store, _settings("auto", False)).run_once()
        c_spx = SolveWorker(store, _settings("simplex", False)).run_once()
        if k >= fill:  # steady state: the window slides
            for name, s in zip(rows, (w, c_ipm, c_spx), strict=True):
                rows[name].append(s)
        objs = [s.objective for s in (w, c_ipm, c_spx)]
        diff = 0.0
        if None not in objs:
            o = [float(x) for x in objs if x is not None]
            diff = max(abs(x - o[2]) for x in o) / max(1.0, abs(o[2]))
            worst = max(worst, diff) if k >= fill else worst
        blocks = w.info.blocks if w.info else 0
        print(
            f"{k:>4} {w.agents:>6} {blocks:>6} | {w.seconds:7.3f} {w.iterations:>6} |"
            f" {c_ipm.seconds:7.3f} {c_ipm.iterations:>5} | {c_spx.seconds:7.3f}"
            f" {c_spx.iterations:>6} | {diff:.1e}{'' if w.warm_start else ' (cold)'}"
        )
    print(f"\nsteady state ({len(rows['warm (auto)'])} solves, window full):")
    print("| solve | median s | p90 s | median iterations | warm starts |\n|---|---|---|---|---|")
    for name, ss in rows.items():
        if not ss:
            continue
        secs = sorted(s.seconds for s in ss)
        p90 = secs[min(len(secs) - 1, int(0.9 * len(secs)))]
        its = statistics.median(s.iterations for s in ss)
        print(
            f"| {name} | {statistics.median(secs):.3f} | {p90:.3f} | {its:.0f} |"
            f" {sum(s.warm_start for s in ss)}/{len(ss)} |"
        )
    print(f"largest relative objective difference warm vs cold simplex: {worst:.1e}")
    return warm


def ingest(batches: list[list[Observation]]) -> None:
    flat = [o for b in batches for o in b]
    store = TrajectoryStore(Discretization(), 300.0)
    t0 = time.perf_counter()
    for b in batches:
        store.add(b)
    dt_store = time.perf_counter() - t0
    payloads: list[dict[str, Any]] = [{"observations": [o.to_dict() for o in b]} for b in batches]
    # memory only: benchmarks/bench_ingest.py measures ingest with persistence
    app = create_app(
        Settings(scenario={"enabled": False}, solver={"period_s": 3600.0}, persist=False)
    )
    with serve_in_thread(app) as url, httpx.Client(base_url=url, timeout=60.0) as c:
        t0 = time.perf_counter()
        for p in payloads:
            assert c.post("/v1/observations", json=p).status_code == 202
        dt_http = time.perf_counter() - t0
    per = len(flat) / len(batches)
    print(f"\ningest of {len(flat)} observations in {len(batches)} batches (~{per:.0f} per batch):")
    print("| path | observations/s |\n|---|---|")
    print(f"| TrajectoryStore.add | {len(flat) / dt_store:,.0f} |")
    print(f"| POST /v1/observations (JSON, validation, store) | {len(flat) / dt_http:,.0f} |")


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--vehicles", type=int, default=105, help="vehicles per ring")
    p.add_argument("--rings", type=int, default=1, help="independent rings in one window")
    p.add_argument("--seconds", type=float, default=600.0, help="simulated seconds recorded")
    p.add_argument("--window", type=float, default=300.0, help="window length [s]")
    p.add_argument("--step", type=float, default=10.0, help="simulated seconds between solves")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    batches, truth = record(args)
    quality(sliding(args, batches), truth)
    ingest(batches)


if __name__ == "__main__":
    main()
