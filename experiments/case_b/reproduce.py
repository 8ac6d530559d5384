"""`tas reproduce case-b`: the paper's case study B on the SUMO ring, against its baselines.

Per anomaly profile (cautious = the paper's, aggressive = a second kind): one training run gives
100 trajectories for the transition model; separate test runs (other seeds) give a bank of
labelled agents; for every anomaly rate r_a in {0.1, 0.2, 0.3, 0.4} and each of ``runs``
randomised selections a pool of 50 agents with round(50 r_a) anomalous ones is scored by the
baselines, by the method as printed (eps in {0.05, 0.1, 0.15} and the automatic threshold) and
by the method with one change added at a time. Writes ``table.md``, ``results.json`` and
``fig5_<profile>.png`` into ``--out`` (default ``out/case-b``).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing as mp
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from experiments.case_b.data import (
    Bank,
    SimResult,
    SimSpec,
    draw_selection,
    make_bank,
    run_simulations,
    training_tracks,
)
from experiments.case_b.evaluate import Task, TaskResult, Variant, models_for, run_task
from experiments.case_b.report import aggregate, figure, markdown_table, write_outputs
from experiments.case_b.variants import DEFAULT_NAME, variants

RATES = (0.1, 0.2, 0.3, 0.4)
BASELINES = ["NC1", "NC2", "NC3", "NC4", "k-Shape", "KKM", "IsolationForest"]


@dataclass(frozen=True)
class Settings:
    """Sizes of the experiment (times in simulated seconds)."""

    runs: int = 10  # randomised selections per rate
    seconds: float = 600.0  # recorded per simulation
    n_vehicles: int = 105
    train_trajectories: int = 100
    train_rate: float = 0.2  # anomaly rate of the training run (labels unused)
    test_runs: int = 3
    test_rate: float = 0.4  # anomaly rate of the test runs that fill the bank
    pool: int = 50


QUICK = Settings(runs=2, seconds=150.0, test_runs=1)


def _specs(profile: str, seed: int, st: Settings) -> list[SimSpec]:
    base = seed * 1000 + (0 if profile == "cautious" else 500)
    train = SimSpec(base + 1, st.seconds, st.train_rate, profile, st.n_vehicles, f"{profile[0]}t")
    tests = [
        SimSpec(
            base + 11 + k, st.seconds, st.test_rate, profile, st.n_vehicles, f"{profile[0]}{k}v"
        )
        for k in range(st.test_runs)
    ]
    return [train, *tests]


def _tasks(
    profile: str, sims: list[SimResult], vs: list[Variant], seed: int, st: Settings
) -> tuple[list[Task], Bank]:
    rng = np.random.default_rng([seed, 0 if profile == "cautious" else 1])
    train = training_tracks(sims[0], st.train_trajectories, rng)
    bank = make_bank(sims[1:], min_samples=2)
    models = models_for(vs, train)
    tasks: list[Task] = []
    for rate in RATES:
        for run in range(st.runs):
            sel = draw_selection(bank, st.pool, rate, run, rng)
            pool = [bank.tracks[i] for i in sel.index]
            tasks.append(Task(profile, sel, pool, None, None, seed))
            tasks += [Task(profile, sel, pool, v, models[v.name], seed) for v in vs]
    return tasks, bank


def _run_tasks(tasks: list[Task], jobs: int) -> list[TaskResult]:
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc="case-b detection", unit="pool", file=sys.stderr)
    results: list[TaskResult | None] = [None] * len(tasks)
    if jobs <= 1:
        for k, t in enumerate(tasks):
            results[k] = run_task(t)
            bar.update()
    else:
        ctx = mp.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as ex:
            futs = {ex.submit(run_task, t): k for k, t in enumerate(tasks)}
            for f in cf.as_completed(futs):
                results[futs[f]] = f.result()
                bar.update()
    bar.close()
    return [r for r in results if r is not None]


def select_variants(vs: list[Variant], only: str | None) -> list[Variant]:
    """The rungs whose name contains one of the comma-separated texts of ``only`` (all when
    None or empty), always with the default rung; order kept."""
    keep = [t for t in (x.strip() for x in (only or "").split(",")) if t]
    if not keep:
        return vs
    return [v for v in vs if v.name == DEFAULT_NAME or any(t in v.name for t in keep)]


def _methods(vs: list[Variant]) -> tuple[list[str], list[str]]:
    """Columns of the two tables: baselines + fixed thresholds, then the automatic ladder."""
    first = list(BASELINES)
    for v in vs:
        first += [f"{v.name}, eps={e:g}" for e in v.eps]
    return first, [v.name for v in vs if v.auto]


def main(args: argparse.Namespace) -> int:
    """Run the whole experiment; returns the exit code."""
    t0 = time.perf_counter()
    st = QUICK if args.quick else Settings()
    if args.runs is not None:
        st = Settings(**{**asdict(st), "runs": int(args.runs)})
    jobs = int(args.jobs) if args.jobs else 2
    profiles = (
        ["cautious", "aggressive"] if args.anomaly_profile == "all" else [args.anomaly_profile]
    )
    out = Path(args.out or "out/case-b")
    vs = variants()
    if args.quick:  # the reduced run leaves out the measured-and-not-kept variants
        vs = [v for v in vs if not v.name.startswith("tried:")]
    vs = select_variants(vs, getattr(args, "only", None))
    specs = [s for p in profiles for s in _specs(p, int(args.seed), st)]
    print(
        f"case-b: {len(specs)} SUMO runs of {st.seconds:g} s on {jobs} processes", file=sys.stderr
    )
    sims = run_simulations(
        specs,
        jobs,
        on_done=lambda r: print(
            f"  simulated seed {r.spec.seed} ({r.spec.anomaly_profile}) in {r.seconds_wall:.0f} s",
            file=sys.stderr,
        ),
    )
    per = len(specs) // len(profiles)
    tasks: list[Task] = []
    banks: dict[str, Bank] = {}
    for k, p in enumerate(profiles):
        ts, banks[p] = _tasks(p, sims[k * per : (k + 1) * per], vs, int(args.seed), st)
        tasks += ts
    results = _run_tasks(tasks, jobs)
    rows = aggregate([o for r in results for o in r.outcomes])
    first, ladder = _methods(vs)
    tables: dict[str, str] = {}
    out.mkdir(parents=True, exist_ok=True)
    for p in profiles:
        tables[f"{p}: baselines and fixed thresholds"] = markdown_table(rows, p, first, list(RATES))
        tables[f"{p}: automatic threshold, one change at a time"] = markdown_table(
            rows, p, ladder, list(RATES)
        )
        traces = [
            r.trace
            for t, r in zip(tasks, results, strict=True)
            if r.trace is not None
            and t.profile == p
            and t.variant is not None
            and t.variant.name == DEFAULT_NAME
        ]
        if traces:
            figure(traces, out / f"fig5_{p}.png", f"case B, {p} anomalies: {DEFAULT_NAME}")
    failed: dict[str, int] = {}
    for t, r in zip(tasks, results, strict=True):
        if t.variant is not None and r.solve_status not in ("optimal", "time_limit"):
            failed[t.variant.name] = failed.get(t.variant.name, 0) + 1
    wall = time.perf_counter() - t0
    header = _header(args, st, jobs, banks, wall, failed)
    write_outputs(out, rows, tables, header)
    (out / "settings.json").write_text(
        json.dumps(
            {
                "settings": asdict(st),
                "jobs": jobs,
                "seed": int(args.seed),
                "variants": [v.name for v in vs],
                "wall_s": round(wall, 1),
            },
            indent=1,
        )
        + "\n",
        encoding="utf-8",
    )
    print((out / "table.md").read_text(encoding="utf-8"))
    print(
        f"case-b: wrote {out}/table.md, results.json, fig5_*.png in {wall:.0f} s", file=sys.stderr
    )
    return 0


def _header(
    args: argparse.Namespace,
    st: Settings,
    jobs: int,
    banks: dict[str, Bank],
    wall: float,
    failed: dict[str, int],
) -> str:
    cmd = (
        "tas reproduce case-b"
        + (" --quick" if args.quick else "")
        + (f" --runs {args.runs}" if args.runs is not None else "")
        + f" --seed {args.seed}"
        + (f" --anomaly-profile {args.anomaly_profile}" if args.anomaly_profile != "all" else "")
        + (f" --only '{args.only}'" if getattr(args, "only", None) else "")
    )
    bank = "; ".join(
        f"{p}: {b.n_normal} normal + {b.n_anomalous} anomalous" for p, b in banks.items()
    )
    return (
        "# Case study B (SUMO ring), Table II layout: cells are (accuracy, F1)\n\n"
        f"Command: `{cmd} --jobs {jobs}`; wall time {wall:.0f} s on {jobs} processes.\n"
        f"Pools of {st.pool} agents, {st.runs} randomised selections per rate; "
        f"{st.seconds:g} s recorded per run; model from {st.train_trajectories} training "
        f"trajectories; test bank ({st.test_runs} runs): {bank}. "
        "Pools without a usable solution (counted as all normal): "
        + (", ".join(f"{k}: {v}" for k, v in failed.items()) or "none")
        + ".\n"
    )
