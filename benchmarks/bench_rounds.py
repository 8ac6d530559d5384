"""The decomposition's rounds and HiGHS calls, solve by solve, and the fixed cost of a call.

1. ``--sizes``: per N drivers of the scale pool (``benchmarks/scale_pool.py``), the default
   detector as ``tas serve`` builds it (``warm_start=True``) fits

   - ``cold``: a fresh detector;
   - ``warm``: the same detector after 10 % churn (the oldest drivers leave, as many new ones
     arrive), P held from the fit before, as the worker does between model refreshes;
   - ``unchanged``: the same inputs again (answered from the last fit: nothing solved);
   - ``refresh``: a fresh detector's cold fit, then the churned drivers with P re-estimated
     from them, as at a model refresh (every block's subproblem changes; bases and the point
     carry over, cuts do not).

   Per fit: the rounds (the sampled start's, then the full ones), dual simplex pivots, HiGHS
   runs of the subproblem batches and batch answers without a run (a basis that stayed
   optimal, ``solver.held``), master runs, wall seconds of the fit, its time in the master
   and in transfer, W (the subproblems' CPU seconds: the work that divides among cores) and S
   (the fit's wall time less the subproblems' solving time: what does not); and per full
   round its pivots and how far its best point is from the optimum the fit ends at (the gap
   closed per round: (upper bound - optimum) / optimum, "-" before the first feasible point).
   With ``--ray ADDRESS`` the batches run on the actors of that Ray cluster (``local``: one
   started here). A fit of 100 other drivers first takes the imports and first use.

2. ``--calls``: one batch size after another, the batches of the first 100 blocks of the
   1000-driver program solved cold at the optimum's y, then re-run with nothing changed, then
   after y moved 2 %: CPU per pivot cold, and the CPU of a run with nothing to do per block
   (the fixed cost of a HiGHS call), against the batch size.

    python3 -m benchmarks.bench_rounds --sizes 500 1000 5000
    python3 -m benchmarks.bench_rounds --sizes 5000 --ray local
    python3 -m benchmarks.bench_rounds --calls
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from typing import Any

import numpy as np

from benchmarks.bench_scale import service_kwargs
from benchmarks.scale_pool import Inputs, Pool, load_pool
from solver import JointIRLDetector
from solver.decompose import BendersSolver
from solver.held import WarmBatch
from solver.program import LinearProgram
from solver.subproblems import batch_of, batch_ranges, split_program


class KeepProgram(BendersSolver):
    """A ``BendersSolver`` that keeps the last program it solved (the detector builds it)."""

    lp: LinearProgram | None = None

    def solve(self, lp: LinearProgram, **kw: Any) -> Any:
        self.lp = lp
        return super().solve(lp, **kw)


def _fit(det: JointIRLDetector, inp: Inputs) -> dict[str, Any]:
    t0 = time.perf_counter()
    det.fit(inp.P, inp.policies, inp.visited, counts=inp.counts, disc=inp.disc)
    wall = time.perf_counter() - t0
    s = det.solve_
    row: dict[str, Any] = {"wall_s": wall, "blocks": s.blocks, "cached": s.cached}
    bs = det._benders  # noqa: SLF001 - the detector's own decomposition
    if s.cached or bs is None or bs.stats is None:
        return {**row, "sample": 0, "full": 0, "pivots": 0, "calls": 0, "skipped": 0, "master": 0}
    st, sample = bs.stats, bs.sample_stats
    opt = st.upper
    # the work that divides among cores (the subproblems' CPU) and what does not: the fit's
    # wall time less the subproblems' solving time (master, transfer, assembly, scores)
    solving = s.subproblem_seconds  # the summary's: without the transfer
    row["W"] = s.subproblem_cpu_seconds
    row["S"] = wall - solving
    gaps = [(p, (ub - opt) / max(abs(opt), 1.0)) for p, _, ub in st.history]
    return {
        **row,
        "sample": sample.rounds if sample is not None else 0,
        "full": st.rounds,
        "pivots": st.subproblem_iterations + (sample.subproblem_iterations if sample else 0),
        "calls": st.subproblem_calls + (sample.subproblem_calls if sample else 0),
        "skipped": st.subproblem_skipped + (sample.subproblem_skipped if sample else 0),
        "master": st.master_calls + (sample.master_calls if sample else 0),
        "per_round": gaps,
        "master_s": s.master_seconds,
        "transfer_s": s.transfer_seconds,
    }


def rounds(pool: Pool, sizes: list[int], placement: Any = None) -> None:
    print(
        "| drivers | blocks | fit | rounds: sample + full | pivots | HiGHS runs (batches) | "
        "answered without a run | master runs | wall [s] | master / transfer [s] | S [s] | "
        "W [CPU s] | per full round: pivots (gap to the optimum) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    kw = {**service_kwargs(300.0), "placement": placement}
    warm_up = pool.inputs(np.arange(len(pool) - 100, len(pool)))  # imports and first use
    _fit(JointIRLDetector(**kw), warm_up)
    for N in sizes:
        base, churned = pool.inputs(pool.take(N)), pool.inputs(pool.churn(N, 0.1))
        held = replace(churned, P=base.P)
        det = JointIRLDetector(**kw)
        fits = [("cold", _fit(det, base)), ("warm", _fit(det, held))]
        fits.append(("unchanged", _fit(det, held)))
        fresh = JointIRLDetector(**kw)
        _fit(fresh, base)
        fits.append(("refresh", _fit(fresh, churned)))
        for name, r in fits:
            per = ", ".join(
                f"{p} ({g:.0e})" if np.isfinite(g) else f"{p} (-)"
                for p, g in r.get("per_round", [])
            )
            split = "-"
            if "master_s" in r:
                split = f"{r['master_s']:.2f} / {r['transfer_s']:.2f}"
            print(
                f"| {N} | {r['blocks']} | {name}{' (cached)' if r['cached'] else ''} | "
                f"{r['sample']} + {r['full']} | {r['pivots']} | {r['calls']} | {r['skipped']} | "
                f"{r['master']} | {r['wall_s']:.2f} | {split} | {r.get('S', 0.0):.2f} | "
                f"{r.get('W', 0.0):.2f} | {per} |",
                flush=True,
            )


def calls(pool: Pool) -> None:
    inp = pool.inputs(pool.take(1000))
    det = JointIRLDetector(**service_kwargs(300.0))
    det._benders = KeepProgram()  # noqa: SLF001 - the detector's own slot
    det.fit(inp.P, inp.policies, inp.visited, counts=inp.counts, disc=inp.disc)
    bs = det._benders
    assert bs.lp is not None and bs._y is not None  # noqa: SLF001
    split = split_program(bs.lp, bs.penalty)
    y = bs._y  # noqa: SLF001
    moved = np.clip(y * (1 + 0.02 * np.random.default_rng(0).standard_normal(y.size)), 0, None)
    print(
        "| blocks per batch | HiGHS runs | pivots cold | CPU per pivot cold [us] | "
        "run with nothing to do, CPU per block [ms] | y moved 2 %: pivots, CPU per block [ms] |"
    )
    print("|---|---|---|---|---|---|")
    for size in (1, 2, 5, 10, 20, 50):
        warm = [WarmBatch(batch_of(split, k0, k1)) for k0, k1 in batch_ranges(100, size)]
        out = []
        for point in (y, y, moved):
            c0, piv = time.process_time(), 0
            for w in warm:
                w._res = None  # noqa: SLF001 - always HiGHS: the call's cost is measured
                piv += w.solve(point).iterations
            out.append((time.process_time() - c0, piv))
        (cold, pc), (idle, _), (mv, pm) = out
        print(
            f"| {size} | {len(warm)} | {pc} | {1e6 * cold / max(pc, 1):.1f} | "
            f"{1e3 * idle / 100:.3f} | {pm}, {1e3 * mv / 100:.3f} |",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[])
    ap.add_argument("--calls", action="store_true", help="the fixed cost of a HiGHS call")
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="the batches on Ray actors")
    args = ap.parse_args()
    pool = load_pool()
    placement = None
    if args.ray:
        from service.solving.cluster import connect

        placement = connect(args.ray)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared)\n")
    if args.sizes:
        rounds(pool, args.sizes, placement)
    if args.calls:
        calls(pool)


if __name__ == "__main__":
    main()
