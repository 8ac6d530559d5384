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
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from experiments.case_a_data import N_NORMAL_SETTINGS
from experiments.case_a_runs import RunResult, RunTask, run_task
from solver.formulation import Formulation

ABLATIONS: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = (
    ("all fixes (default)", ()),
    ("elastic=False", (("formulation", Formulation(elastic=False)),)),
    ("drop_uninformative=False", (("formulation", Formulation(drop_uninformative=False)),)),
    ("normalize=False", (("formulation", Formulation(normalize=False)),)),
    ('beta_mode="variable" (floor = beta)', (("formulation", Formulation(beta_mode="variable")),)),
    (
        'beta_mode="variable", beta_floor=0 (as printed)',
        (("formulation", Formulation(beta_mode="variable", beta_floor=0.0)),),
    ),
    (
        "as printed: variable beta >= 0, no fixes",
        (
            (
                "formulation",
                Formulation(
                    beta_mode="variable",
                    beta_floor=0.0,
                    elastic=False,
                    drop_uninformative=False,
                    normalize=False,
                ),
            ),
        ),
    ),
)


@dataclass(frozen=True)
class CaseAConfig:
    """Everything a case-A reproduction depends on."""

    runs: int = 10
    seed: int = 0
    gamma: float = 0.9
    sigma: float = 0.05
    lam: float = 10.0
    eps: tuple[float, ...] = (0.01, 0.1, 0.5)
    settings: tuple[int, ...] = N_NORMAL_SETTINGS
    milp_time_limit_s: float = 20.0
    grid_points: int = 21
    sensitivity_gammas: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9, 0.95)
    sensitivity_sigmas: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2)
    sensitivity_runs: int = 10
    ablation_runs: int = 10
    equivalence_gammas: tuple[float, ...] = (0.5, 0.7, 0.9, 0.95, 0.99)
    ceiling_samples: int = 50000
    ceiling_replications: int = 100

    @classmethod
    def quick(cls, seed: int = 0) -> CaseAConfig:
        """A reduced run (under a minute) that still exercises every table and figure."""
        return cls(
            runs=1,
            seed=seed,
            milp_time_limit_s=2.0,
            grid_points=7,
            sensitivity_gammas=(0.7, 0.9),
            sensitivity_sigmas=(0.05, 0.1),
            sensitivity_runs=1,
            ablation_runs=1,
            equivalence_gammas=(0.9,),
            ceiling_samples=2000,
            ceiling_replications=2,
        )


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


def _select(results: Iterable[RunResult], **match: Any) -> list[RunResult]:
    return [r for r in results if all(getattr(r.task, k) == v for k, v in match.items())]


def main(args: argparse.Namespace) -> int:
    """Entry point of `tas reproduce case-a`; returns the exit code."""
    from experiments import case_a_output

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
