"""Where a cold decomposed solve spends its time: per round, and per HiGHS setting on one batch.

1. The default detector's cold fit (as ``tas serve`` builds it) on the first N drivers of the
   scale pool (``benchmarks/scale_pool.py``), every round of subproblem solves timed: blocks,
   dual simplex pivots and seconds; the sampled start's rounds come first, then the full ones.
2. One batch (about 50 blocks) of that program, at the optimum the fit found, solved cold under
   HiGHS's simplex settings and its interior point: milliseconds and pivots, then a re-run
   with nothing to do and one after y moved by 2 %.

    python3 -m benchmarks.bench_rounds --size 1000
    python3 -m benchmarks.bench_rounds --size 1000 --threads 1
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np

import solver.decompose as decompose
from benchmarks.bench_scale import service_kwargs
from benchmarks.scale_pool import load_pool
from solver import JointIRLDetector
from solver.decompose import BendersSolver
from solver.highs import LPHandle
from solver.program import LinearProgram
from solver.subproblems import (
    BatchResult,
    LocalBatches,
    SubproblemBatch,
    batch_of,
    batch_ranges,
    split_program,
)

ROUNDS: list[tuple[int, int, float]] = []  # (blocks, pivots, seconds) per round
SETTINGS: dict[str, dict[str, Any]] = {
    "dual simplex, devex (the decomposition's)": {},
    "dual simplex, HiGHS's default pricing": {"simplex_dual_edge_weight_strategy": -1},
    "primal simplex": {"simplex_strategy": 4},
    "dual simplex on the dualised LP": {"simplex_dualize_strategy": 1},
    "dual simplex, crash basis": {"simplex_crash_strategy": 1},
    "dual simplex, no scaling": {"simplex_scale_strategy": 0},
    "interior point (IPX)": {"solver": "ipm"},
}


class TimedBatches(LocalBatches):
    """``LocalBatches`` that records every round (blocks, pivots, seconds) in ``ROUNDS``."""

    def solve(self, y: np.ndarray[Any, np.dtype[np.float64]]) -> list[BatchResult]:
        t0 = time.perf_counter()
        out = super().solve(y)
        blocks = sum(b.n_blocks for b in self.batches)
        ROUNDS.append((blocks, sum(r.iterations for r in out), time.perf_counter() - t0))
        return out


class KeepProgram(BendersSolver):
    """A ``BendersSolver`` that keeps the program it solved (the detector builds it)."""

    lp: LinearProgram | None = None

    def solve(self, lp: LinearProgram, **kw: Any) -> Any:
        self.lp = lp
        return super().solve(lp, **kw)


def handle(b: SubproblemBatch, options: dict[str, Any]) -> LPHandle:
    h = LPHandle(b.c, b.A, b.row_lower, b.row_upper, b.col_lower, b.col_upper)
    for k, v in options.items():
        h._h.setOptionValue(k, v)  # noqa: SLF001 - a benchmark of HiGHS's own settings
    return h


def settings_table(lp: LinearProgram, y: np.ndarray[Any, np.dtype[np.float64]]) -> str:
    split = split_program(lp, BendersSolver().penalty)
    ranges = list(batch_ranges(lp.layout.K, 50))
    b = batch_of(split, *ranges[len(ranges) // 2])
    moved = np.clip(y * (1 + 0.02 * np.random.default_rng(0).standard_normal(y.size)), 0, None)
    lines = [
        f"one batch: {b.n_blocks} blocks, {b.A.shape[0]} rows, {b.A.shape[1]} columns",
        "",
        "| HiGHS setting | cold ms (pivots) | re-run, nothing changed, ms "
        "| y moved 2 %, ms (pivots) |",
        "|---|---|---|---|",
    ]
    for name, options in SETTINGS.items():
        h = handle(b, options)
        times, its = [], []
        for point in (y, y, moved):
            shift = b.G @ point
            h.set_row_bounds(b.row_lower - shift, b.row_upper - shift)
            t0 = time.perf_counter()
            sol = h.run()
            times.append(1e3 * (time.perf_counter() - t0))
            its.append(sol.iterations)
        lines.append(
            f"| {name} | {times[0]:.1f} ({its[0]}) | {times[1]:.1f} | {times[2]:.1f} ({its[2]}) |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=1000, help="drivers (1000)")
    ap.add_argument("--threads", type=int, default=None, help="default: one per core")
    args = ap.parse_args()
    pool = load_pool()
    inp = pool.inputs(pool.take(args.size))
    det = JointIRLDetector(**service_kwargs(300.0))
    det._benders = KeepProgram(threads=args.threads)  # noqa: SLF001 - the detector's own slot
    setattr(decompose, "LocalBatches", TimedBatches)  # noqa: B010 - every round, the sample's too
    t0 = time.perf_counter()
    det.fit(inp.P, inp.policies, inp.visited, counts=inp.counts, disc=inp.disc)
    wall = time.perf_counter() - t0
    bs = det._benders
    assert bs.stats is not None and bs.lp is not None and bs._y is not None  # noqa: SLF001
    st = bs.stats
    print(
        f"{args.size} drivers, {bs.lp.layout.K} blocks, {bs.threads} thread(s), load "
        f"{os.getloadavg()[0]:.1f}: cold fit {wall:.2f} s (assembly "
        f"{det.solve_.assembly_seconds:.2f} s, split and sample {st.split_seconds:.2f} s, "
        f"subproblems {st.subproblem_seconds:.2f} s, master {st.master_seconds:.2f} s)\n"
    )
    print("| round | blocks | pivots | seconds |\n|---|---|---|---|")
    for k, (blocks, pivots, sec) in enumerate(ROUNDS, 1):
        print(f"| {k} | {blocks} | {pivots} | {sec:.3f} |")
    print()
    print(settings_table(bs.lp, bs._y))  # noqa: SLF001


if __name__ == "__main__":
    main()
