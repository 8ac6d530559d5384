"""The decomposition (solver.decompose) against the one-piece solve, on pools of distinct drivers.

For each pool size N: the default detector (``solver.JointIRLDetector()``) fitted
with the one-piece cold interior point, cold dual simplex (up to ``--simplex-max`` drivers) and
the Benders decomposition; then 10 % of the drivers are replaced and the program re-solved by
a warm detector (kept cuts and bases) and by a cold one-piece interior point. Same optimum
checked: objective (relative), R_0 (max abs), scores (max abs), flags (equal).

Pools: ``--source sumo`` uses ``benchmarks/scale_pool.py`` (open-road SUMO drivers, P estimated
from the pool's own transitions, so churn moves P and no cut carries over); ``synthetic``:
a random 27-state 6-action model (the default discretisation's size, 3 next states per row)
and N agents with policies of perturbed rewards on random visited sets (30 % of the states),
P fixed (a trained model, as ``tas detect --model``), every driver distinct.

    python benchmarks/bench_decompose.py --sizes 200 1000 --source synthetic
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "solver")]

from solver import JointIRLDetector, SolveFailedError  # noqa: E402
from solver.discretize import Discretization  # noqa: E402

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Fit:
    P: FloatArray
    policies: NDArray[np.int64]
    counts: NDArray[np.int64]  # (N, n, m)
    disc: Discretization | None = None  # the states of a recording; None on a random model


def synthetic(N: int, churn: float, seed: int) -> tuple[Fit, Fit]:
    from solver_cases import partial_agents, policy_counts, random_model

    rng = np.random.default_rng(seed)
    P = random_model(rng, 6, 27, k=3)
    k = int(round(churn * N))
    pis, _ = partial_agents(rng, P, N + k, n_anomalous=(N + k) // 10, visit_prob=0.3, spread=0.15)
    pis = pis[rng.permutation(N + k)]
    occ = np.where(pis >= 0, rng.integers(1, 50, pis.shape), 0).astype(np.float64)
    Q = policy_counts(pis, occ, P.shape[0])
    return Fit(P, pis[:N], Q[:N]), Fit(P, pis[k : N + k], Q[k : N + k])


def sumo(N: int, churn: float, seed: int) -> tuple[Fit, Fit]:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from scale_pool import load_pool  # type: ignore[import-not-found]

    pool = load_pool(seed)
    a, b = pool.inputs(pool.take(N)), pool.inputs(pool.churn(N, churn))
    return Fit(a.P, a.policies, a.counts, a.disc), Fit(b.P, b.policies, b.counts, b.disc)


def fit(data: Fit, det: JointIRLDetector) -> tuple[JointIRLDetector, float]:
    if data.disc is None:  # a random model has no driving features: score the regret (same LP)
        det.score = "regret"
    t0 = time.perf_counter()
    det.fit(data.P, data.policies, counts=data.counts, disc=data.disc)
    return det, time.perf_counter() - t0


def detector(solver: str, **kw: Any) -> JointIRLDetector:
    return JointIRLDetector(**{"solver": solver, "time_limit_s": 900.0, **kw})


def same(a: JointIRLDetector, b: JointIRLDetector) -> str:
    oa, ob = a.solve_.objective, b.solve_.objective
    if oa is None or ob is None:
        return "-"
    rel = abs(oa - ob) / max(abs(ob), 1e-12)
    dr0 = float(np.abs(a.r0_ - b.r0_).max())
    ds = float(np.abs(a.scores_ - b.scores_).max())
    flags = "same flags" if np.array_equal(a.labels_, b.labels_) else "FLAGS DIFFER"
    return f"obj {rel:.0e}, R0 {dr0:.0e}, scores {ds:.0e}, {flags}"


def row(N: int, first: Fit, second: Fit, args: argparse.Namespace) -> None:
    cpu = time.process_time()
    ben, t_ben = fit(first, detector("benders"))
    st = ben._benders.stats if ben._benders is not None else None
    ipm, t_ipm = fit(first, detector("ipm")) if N <= args.ipm_max else (None, float("nan"))
    spx_s = "-"
    if N <= args.simplex_max:
        try:
            spx, t_spx = fit(first, detector("simplex", time_limit_s=args.simplex_cap))
            ok = spx.solve_.status == "optimal"
        except SolveFailedError:
            ok = False
        spx_s = f"{t_spx:.1f}" if ok else f"> {args.simplex_cap:.0f}"
    warm = detector("benders", warm_start=True)
    fit(first, warm)
    warm, t_warm = fit(second, warm)
    ws = warm._benders.stats if warm._benders is not None else None
    cold2, t_cold2 = fit(second, detector("ipm")) if N <= args.ipm_max else (None, float("nan"))
    blocks = ben.solve_.blocks
    assert st is not None and ws is not None
    print(
        f"| {N} | {blocks} | {ben.solve_.assembly_seconds:.2f} | {t_ipm:.1f} | {spx_s} | "
        f"{t_ben:.2f} ({st.sample_rounds}+{st.rounds} rounds, {st.subproblem_iterations} it, "
        f"sub {st.subproblem_seconds:.2f} s, master {st.master_seconds:.2f} s) | "
        f"{t_warm:.2f} ({ws.rounds} rounds, {ws.cuts_reused} cuts reused, "
        f"{ws.warm_blocks} warm blocks) | {t_cold2:.1f} | "
        f"{t_cold2 / t_warm:.1f}x | "
        f"{same(ben, ipm) if ipm is not None else '-'}; churn: "
        f"{same(warm, cold2) if cold2 is not None else '-'} | "
        f"{time.process_time() - cpu:.0f} |",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[200, 1000])
    ap.add_argument("--source", choices=("synthetic", "sumo"), default="synthetic")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--churn", type=float, default=0.1)
    ap.add_argument("--ipm-max", type=int, default=1000, help="one-piece IPM up to this N")
    ap.add_argument("--simplex-max", type=int, default=200, help="one-piece simplex up to this N")
    ap.add_argument("--simplex-cap", type=float, default=120.0, help="its time limit [s]")
    args = ap.parse_args()
    make = synthetic if args.source == "synthetic" else sumo
    print(
        f"source {args.source}, seed {args.seed}, churn {args.churn:.0%}; seconds are wall "
        "clock of JointIRLDetector.fit (assembly included) on a shared 2-core machine\n"
    )
    print(
        "| drivers | blocks | assembly [s] | one-piece IPM [s] | one-piece dual simplex [s] | "
        "Benders cold [s] | Benders re-solve after churn [s] | one-piece IPM after churn [s] "
        "| re-solve speed-up | same optimum (vs IPM) | CPU of the row [s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for N in args.sizes:
        first, second = make(N, args.churn, args.seed)
        row(N, first, second, args)


if __name__ == "__main__":
    main()
