"""`tas reproduce case-a`: the paper's case study A (known 4-state MDP, known policies).

Writes into the output directory: ``table.md`` (Table I layout and the extra tables),
``results.json`` (rows {"method", "accuracy", "f1", ...}), ``fig3_equivalence_classes.png``,
``fig4_learned_rewards.png``, ``scores_l1.png`` and ``scores_normalised.png``.

Choices the paper leaves open (documented with their sensitivity in docs/case-a.md):
gamma = 0.9 and a normal-reward spread sigma = 0.05 (per state, Gaussian), fixed before any
evaluation run. Every random choice comes from ``--seed``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

from experiments.case_a.config import ABLATIONS, CaseAConfig
from experiments.case_a.runs import RunResult, RunTask, run_task


def _task(cfg: CaseAConfig, kind: str, n_normal: int, run: int, **kw: Any) -> RunTask:
    base = RunTask(
        kind=kind,
        seed=cfg.seed,
        n_normal=n_normal,
        run=run,
        gamma=cfg.gamma,
        sigma=cfg.sigma,
        lam=cfg.lam,
        eps=cfg.eps,
    )
    return replace(base, **kw)


def build_tasks(cfg: CaseAConfig) -> list[RunTask]:
    """Every fit of the reproduction: main runs, the gamma x sigma grid, the ablation rows."""
    tasks = [
        _task(cfg, "main", k, r, milp_time_limit_s=cfg.milp_time_limit_s)
        for k in cfg.settings
        for r in range(cfg.runs)
    ]
    for g in cfg.sensitivity_gammas:
        for s in cfg.sensitivity_sigmas:
            if (g, s) == (cfg.gamma, cfg.sigma) and cfg.sensitivity_runs <= cfg.runs:
                continue  # the main runs are this cell
            tasks += [
                _task(cfg, "sensitivity", k, r, gamma=g, sigma=s)
                for k in cfg.settings
                for r in range(cfg.sensitivity_runs)
            ]
    for name, kwargs in ABLATIONS[1:]:  # the default row is the main runs
        tasks += [
            _task(cfg, "ablation", k, r, config=name, detector_kwargs=kwargs)
            for k in cfg.settings
            for r in range(cfg.ablation_runs)
        ]
    return tasks


def run_tasks(tasks: Sequence[RunTask], jobs: int) -> list[RunResult]:
    """Run every task (in ``jobs`` processes when > 1) with a progress bar on stderr."""
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc="case-a fits", file=sys.stderr, unit="run")
    out: list[RunResult] = []
    try:
        if jobs <= 1:
            for t in tasks:
                out.append(run_task(t))
                bar.update()
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                for res in pool.map(run_task, tasks, chunksize=4):
                    out.append(res)
                    bar.update()
    finally:
        bar.close()
    return out


def main(args: argparse.Namespace) -> int:
    """Entry point of `tas reproduce case-a`; returns the exit code."""
    from experiments.case_a import output as case_a_output

    seed = int(getattr(args, "seed", 0) or 0)
    cfg = CaseAConfig.quick(seed) if getattr(args, "quick", False) else CaseAConfig(seed=seed)
    if getattr(args, "runs", None) is not None:
        if args.runs < 1:
            print("tas reproduce case-a: --runs must be >= 1", file=sys.stderr)
            return 2
        cfg = replace(cfg, runs=args.runs, sensitivity_runs=args.runs, ablation_runs=args.runs)
    out = Path(getattr(args, "out", None) or "out/case-a")
    out.mkdir(parents=True, exist_ok=True)
    jobs = int(getattr(args, "jobs", None) or os.cpu_count() or 1)
    started = time.perf_counter()
    equivalence = case_a_output.equivalence_experiment(cfg)
    results = run_tasks(build_tasks(cfg), jobs)
    elapsed = time.perf_counter() - started
    report = case_a_output.write_outputs(
        cfg, results, equivalence, out, elapsed_s=elapsed, jobs=jobs
    )
    total = time.perf_counter() - started
    print(json.dumps(report), file=sys.stderr)
    print(f"case-a: wrote {out}/table.md, results.json, figures; {total:.1f} s", file=sys.stderr)
    return 0
