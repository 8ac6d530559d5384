"""Benders decomposition of the joint program's LP relaxation (``solver.program``).

The blocks are coupled only through the shared columns y = (R_0, beta, c, W). With y fixed,
block k's part is the small LP

    q_k(y) = min { c_k^T u : L_k - G_k y <= A_k u <= U_k - G_k y,  l_k <= u <= h_k }

over its own columns u = (V_k, R_k, z_k, x_k, slack_k), in costs per unit of weight (the
block's costs in the program are w_k / N times these: lam for x, rho lam for slack, 1/n for
R, none depend on w_k or N), so the program is

    min_y  c_0^T y + sum_k (w_k / N) q_k(y)   s.t. the shared rows (dwelling) and y's bounds.

q_k is convex and piecewise linear; a solve at y^ with row duals lam (HiGHS: d obj / d bound)
gives the tangent q_k(y) >= q_k(y^) - (G_k^T lam)^T (y - y^), valid for every y because the
dual polyhedron does not depend on y. The column bounds' duals (reduced costs) enter through
q_k(y^) = lam^T (active row bounds) + d^T (active column bounds), the dual objective at y^.
The master keeps one epigraph column theta_j per distinct block *fingerprint* j (the block's
rows as a function of y: its policy, P, the options; not its weight) and the cuts
theta_j >= a + g^T y; its optimum is a lower bound, the shared cost plus the blocks' costs at
any y^ the master produced is an upper bound; the loop stops when they meet to ``gap``.

Feasibility: the elastic slack covers the margin rows, but not every y in the master's box
leaves a block feasible (R_0 = 1 on a state the block did not visit asks V_k >= 1 - c_a +
gamma P^a V_k with V_k <= 1). Each subproblem therefore carries artificial columns on the rows
that can fail (unvisited, distance; bellman in the full form), priced at ``penalty`` per unit:
its value q^M_k <= q_k everywhere (equal where the artificials are 0), so its cuts stay valid
under-estimators of q_k, and an upper bound is only taken from iterates whose artificials are
all zero. The recovered solution is such an iterate's subproblem solutions: a feasible point
of the one-piece program whose objective is within ``gap`` of the optimum.

The subproblems are solved in batches (a few blocks as one block-diagonal LP per HiGHS call,
dual simplex from the last basis: between rounds only the row bounds move), kept warm from
round to round and from solve to solve by a *placement* (``solver.placement``): in this
process on a pool of ``threads`` (``solver.held.LocalPlacement``; HiGHS releases the GIL
while it solves; default: one thread per core this process may use), or on a Ray cluster
(``placement=solver.ray_batches.RayPlacement(...)``). A batch with enough of its blocks still
in the program stays where it is (``placement.plan``: churn builds, or ships, only the new
blocks' batches), and a batch whose basis stays optimal at the next point is answered without
a HiGHS run (``solver.held.WarmBatch``). ``solve_batch`` is the pure function of one batch
(arrays in, cuts and primal values out).
Cuts are kept by fingerprint across fits (``BendersSolver``) and so is the master with them
(``Master.refit``): after churn the unchanged blocks' cuts are still valid and the master
starts nearly right; the blocks' bases are kept by their structure (policy and options, not
P) and the last optimum's y starts the next solve. A cold solve of many blocks starts from
the solve of a sample of them. The rounds are stabilised by a trust region around the best
point. Measurements, and the rule that picks this solver (``solver.detector.use_benders``):
docs/solver.md, "Decomposition".
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver.bases import BasisBook
from solver.held import LocalPlacement
from solver.master import CutPool, Master, shared_feasible
from solver.placement import Batches, Placement, block_columns
from solver.program import LinearProgram
from solver.result import SolveInfo
from solver.subproblems import (
    FEAS_TOL,
    BatchResult,
    BlockSource,
    Index,
    fingerprints,
    sub_program,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class BendersStats:
    """What one decomposed solve did: rounds of subproblem solves, cuts, times [s]."""

    rounds: int
    cuts: int
    cuts_reused: int
    lower: float
    upper: float
    subproblem_seconds: float
    master_seconds: float
    split_seconds: float
    subproblem_iterations: int
    master_iterations: int
    warm_blocks: int  # blocks whose subproblem started from a kept basis (structure key)
    sample_rounds: int  # rounds of the sampled program solved first (0: none)
    backend: str = "threads"  # where the full rounds' batches ran: threads, processes, ray
    transfer_seconds: float = 0.0  # of subproblem_seconds, not solving (a placement's)
    retried_batches: int = 0  # batches sent again after their worker was lost
    shipped_batches: int = 0  # batches sent to a placement's workers
    # CPU [s] solving subproblems (this process's threads; a placement's workers' instead,
    # this process's share then being transfer) and in the master: the work a projection
    # to more cores divides, whatever else the machine runs
    subproblem_cpu_seconds: float = 0.0
    master_cpu_seconds: float = 0.0
    subproblem_calls: int = 0  # HiGHS runs of subproblem batches
    subproblem_skipped: int = 0  # batch answers without a run (the basis stayed optimal)
    master_calls: int = 0  # HiGHS runs of the master
    # per round: (pivots, the lower bound, the upper bound) after that round's subproblems
    history: tuple[tuple[int, float, float], ...] = ()


@dataclass
class _Run:
    """The state of one decomposed solve."""

    split: Index
    backend: Batches
    groups: list[Sequence[int]]  # the blocks of each batch
    inverse: IntArray  # each block's place in the batches' concatenation
    keys: list[bytes]  # distinct fingerprints, theta j of each
    first_block: IntArray  # (J,) a block of each fingerprint
    weight: FloatArray  # (K,) w_k / N
    master: Master
    y: FloatArray
    theta: FloatArray
    lb: float = -np.inf
    ub: float = np.inf
    best: tuple[FloatArray, list[BatchResult]] | None = None
    status: str = "optimal"
    rounds: int = 0
    t_sub: float = 0.0
    t_master: float = 0.0
    cpu_sub: float = 0.0  # CPU [s] of this process in the subproblem rounds
    cpu_master: float = 0.0  # CPU [s] of the master's runs
    it_sub: int = 0
    it_master: int = 0
    calls_sub: int = 0
    calls_master: int = 0
    history: list[tuple[int, float, float]] = field(default_factory=list)
    # the trust region: y stays within ``delta`` (a share of each y's range) of the centre,
    # the best point so far by the serious-step test; ``model`` the master's value at y
    center: FloatArray | None = None
    f_center: float = np.inf
    delta: float = 0.05  # BendersSolver.TRUST_START
    model: float = -np.inf
    box_active: bool = False


class BendersSolver:
    """Solves joint LPs by Benders decomposition; keeps cuts by block fingerprint across
    solves (``keep_cuts``), so a re-solve after churn starts from a nearly right master.

    A cold solve of many blocks (``sample`` > 0, at least ``sample`` times ``SAMPLE_MIN``
    blocks, fewer than half of them with cuts, no earlier solve's point) first solves the
    program of every ``sample``-th block, weights scaled to the same total: its point starts
    the full solve and its cuts (valid: a cut depends on the block's fingerprint, not on its
    weight) are reused. Measured on the scale pool (``benchmarks/bench_rounds.py``): 500
    drivers (213 blocks), 19k pivots in all instead of 42k without a sample; every 20th block
    against every 10th: 1000 drivers 24k pivots and 334 HiGHS runs against 29k and 412, 5000
    drivers 90k and 1110 against 93k and 1336 (every 32nd or 64th: 119-133k); after a model
    refresh the last solve's point starts better than a sample (5000 drivers: 30k pivots
    against 75k).

    The rounds are stabilised by a trust region (``_box``, ``_trust``): the master's next
    point stays within ``delta`` times each y's range of the centre, the best point so far
    by the serious-step test (its value fell by at least ``SERIOUS`` of the master's
    prediction: the centre moves, and the region doubles if it bound; else it halves).
    """

    SAMPLE_MIN = 5  # blocks the sample has at least
    KEEP_LAST = 8  # cuts kept per fingerprint beyond the binding ones
    SERIOUS = 0.1  # share of the predicted decrease a new centre must reach
    SAMPLE_GAP = 1e-2  # the sample's own gap: its point only starts the full solve
    TRUST_START = 0.05  # the trust region's first half-width, a share of each y's range

    def __init__(
        self,
        *,
        gap: float = 1e-7,
        batch_size: int = 5,
        penalty: float = 1e6,
        max_rounds: int = 500,
        keep_cuts: bool = True,
        sample: int = 20,
        threads: int | None = None,
        placement: Placement | None = None,
    ) -> None:
        self.gap = gap
        self.batch_size = batch_size
        self.penalty = penalty
        self.max_rounds = max_rounds
        self.keep_cuts = keep_cuts
        self.sample = sample
        self.threads = available_cores() if threads is None else threads
        self._thread_pool: ThreadPoolExecutor | None = None
        self.pool = CutPool()
        self._y: FloatArray | None = None
        self.stats: BendersStats | None = None
        self.sample_stats: BendersStats | None = None  # the last solve's sample's, if any
        self.bases = BasisBook()  # the blocks' last bases, per structure key
        self.placement = placement  # owned by the caller (not closed here)
        self._local_placement: LocalPlacement | None = None
        self._master: Master | None = None  # kept between solves (``Master.refit``)

    def close(self) -> None:
        if self._thread_pool is not None:
            self._thread_pool.shutdown()
            self._thread_pool = None

    def _threads(self) -> ThreadPoolExecutor | None:
        if self.threads < 2:
            return None
        if self._thread_pool is None:
            self._thread_pool = ThreadPoolExecutor(self.threads, thread_name_prefix="benders")
        return self._thread_pool

    def _local(self) -> LocalPlacement:
        """The placement of the batches in this process (kept from solve to solve)."""
        if self._local_placement is None:
            self._local_placement = LocalPlacement(self._threads(), self.threads)
        return self._local_placement

    def solve(
        self, lp: LinearProgram, *, time_limit_s: float = 60.0, agents: int
    ) -> tuple[FloatArray | None, SolveInfo]:
        """Solve ``lp`` (an LP); returns the program's column values and a SolveInfo."""
        if lp.is_mip:
            raise ValueError("BendersSolver: the decomposition solves the LP relaxation only")
        t0 = time.perf_counter()
        if not self.keep_cuts:
            self.pool, self.bases, self._master = CutPool(), BasisBook(), None
            self._local_placement = None
        started_warm = self._y is not None  # an earlier solve left its point, cuts and bases
        inner = self._solve_sample(lp, time_limit_s)
        self.sample_stats = inner
        sample_rounds = inner.rounds if inner is not None else 0
        run, reused, warm_blocks = self._start(lp)
        t_split = time.perf_counter() - t0
        self._loop(run, deadline=t0 + time_limit_s)  # ends by the gap, a status or the deadline
        self._prune(run.master, run.keys)
        if self.keep_cuts:
            self.bases.take(run.backend, run.split, run.groups)
        values = None
        if run.best is not None:
            self._y = run.best[0]
            values = _recover(lp, run, run.best[0], run.best[1])
        status = run.status
        if status == "optimal" and (
            run.best is None or run.ub - run.lb > self.gap * max(abs(run.ub), 1.0)
        ):
            status = "iteration_limit"
        remote = [run.backend]  # what a placement's backend counted
        self.stats = BendersStats(
            run.rounds,
            len(run.master.cut_of_row),
            reused,
            float(run.lb),
            float(run.ub),
            run.t_sub,
            run.t_master,
            t_split,
            run.it_sub,
            run.it_master,
            warm_blocks,
            sample_rounds,
            self._backend_name(),
            sum(float(getattr(b, "transfer_s", 0.0)) for b in remote),
            sum(int(getattr(b, "retried", 0)) for b in remote),
            sum(int(getattr(b, "shipped", 0)) for b in remote),
            sum(float(getattr(b, "cpu_s", 0.0)) for b in remote)
            if self.placement is not None
            else run.cpu_sub,
            run.cpu_master,
            int(getattr(run.backend, "calls", run.calls_sub)),
            int(getattr(run.backend, "skipped", 0)),
            run.calls_master,
            tuple(run.history),
        )
        info = SolveInfo(
            status=status,
            seconds=time.perf_counter() - t0,
            iterations=run.it_sub + run.it_master,
            warm_start=started_warm and (reused > 0 or warm_blocks > 0),
            method="lp",
            agents=agents,
            objective=run.ub if values is not None else None,
            solver="benders",
            **lp.size(),
            **self._split_times(inner),
        )
        return values, info

    def _backend_name(self) -> str:
        if self.placement is not None:
            return self.placement.name
        return "threads"

    def _split_times(self, inner: BendersStats | None) -> dict[str, Any]:
        """The solve summary's account of this solve (the sample's included): the backend,
        its cluster, rounds, and the time [s] in the master, the subproblems, the transfer."""
        st = [s for s in (self.stats, inner) if s is not None]
        transfer = sum(s.transfer_seconds for s in st)
        p = self.placement
        return {
            "backend": self._backend_name(),
            "nodes": p.nodes if p is not None else 1,
            "cpus": p.cpus if p is not None else float(self.threads),
            "rounds": sum(s.rounds for s in st),
            "master_seconds": sum(s.master_seconds for s in st),
            "subproblem_seconds": sum(s.subproblem_seconds for s in st) - transfer,
            "transfer_seconds": transfer,
            "retried_batches": sum(s.retried_batches for s in st),
            "subproblem_cpu_seconds": sum(s.subproblem_cpu_seconds for s in st),
            "master_cpu_seconds": sum(s.master_cpu_seconds for s in st),
        }

    def _solve_sample(self, lp: LinearProgram, time_limit_s: float) -> BendersStats | None:
        """On a cold start of many blocks, solve every ``sample``-th block first (see the
        class docstring); returns the sample's stats (None when not sampled)."""
        K = lp.layout.K
        if self.sample < 2 or K < self.sample * self.SAMPLE_MIN:
            return None
        if self._y is not None:  # the last solve's point starts it better (a model refresh)
            return None
        known = sum(f in self.pool.a for f in fingerprints(lp))
        if known >= K / 2:
            return None
        idx = np.arange(0, K, self.sample)
        sub = sub_program(lp, idx)
        inner = BendersSolver(
            gap=max(self.gap, self.SAMPLE_GAP),
            batch_size=self.batch_size,
            penalty=self.penalty,
            max_rounds=self.max_rounds,
            sample=self.sample,
            threads=self.threads,
            placement=self.placement,
        )
        inner._thread_pool = self._threads()  # shared, so closed by this solver only
        inner._local_placement = self._local()
        # the inner solve prunes its pool and book to the sample's blocks: give it copies
        inner.pool = self.pool.subset(set(fingerprints(sub)))
        inner.bases = self.bases.copy()
        inner.TRUST_START, inner.SERIOUS = self.TRUST_START, self.SERIOUS
        inner.solve(sub, time_limit_s=time_limit_s, agents=int(idx.size))
        self.pool.update(inner.pool)
        self.bases.update(inner.bases)
        self._y = inner._y
        return inner.stats

    def _batches(self, source: BlockSource) -> tuple[Batches, list[Sequence[int]]]:
        """The backend of this solve and the blocks of each of its batches, which a placement
        keeps (this process's threads by default)."""
        placement = self.placement if self.placement is not None else self._local()
        backend, groups = placement.backend(source, self.batch_size)
        return backend, list(groups)

    def _start(self, lp: LinearProgram) -> tuple[_Run, int, int]:
        source = BlockSource(lp, self.penalty)
        split = source.index
        backend, groups = self._batches(source)
        warm_blocks = self.bases.put(backend, split, groups)
        warm_blocks += sum(
            len(g) for i, g in enumerate(groups) if not backend.wants_basis(i)
        )  # held batches
        inverse = np.argsort(np.concatenate([np.asarray(g, dtype=np.int64) for g in groups]))
        distinct = list(dict.fromkeys(split.fingerprints))  # one theta per key
        at = {k: i for i, k in enumerate(distinct)}
        weight = lp.weights / lp.weights.sum()
        first = np.array([at[f] for f in split.fingerprints], dtype=np.int64)
        cost = np.bincount(first, weights=weight, minlength=len(distinct)).astype(np.float64)
        master = self._master
        if master is None or not master.refit(lp, split, distinct, cost):
            master = Master(lp, split, distinct, cost)
        self._master = master if self.keep_cuts else None
        master.sync(self.pool)
        reused = len(master.cut_of_row)  # cuts of earlier solves
        keys = master.keys  # the master's theta j, in its column order
        j_of_key = {k: i for i, k in enumerate(keys)}
        theta_of_block = np.array([j_of_key[f] for f in split.fingerprints], dtype=np.int64)
        lo, hi = lp.col_lower[split.shared], lp.col_upper[split.shared]
        ns = split.shared.size
        y = np.clip(np.zeros(ns) if self._y is None or self._y.size != ns else self._y, lo, hi)
        run = _Run(
            split,
            backend,
            groups,
            inverse,
            keys,
            np.unique(theta_of_block, return_index=True)[1],
            weight,
            master,
            y,
            np.full(len(keys), -np.inf),
            delta=self.TRUST_START,
        )
        if all(k in self.pool.a for k in keys):  # every block has cuts: start at the master's
            self._master_step(run)
        return run, reused, warm_blocks

    def _master_step(self, run: _Run, budget_s: float = 60.0) -> bool:
        """The master's next point: within the trust region around the centre when there is
        one. The master's optimum is a lower bound only where the region does not bind (or
        solved without it, which is done when the region's optimum is within the gap of the
        upper bound)."""
        m = run.master
        box = self._box(run)
        if box is None:
            m.clear_box()
        else:
            m.set_box(*box)
        sol = self._run_master(run, budget_s)
        if sol.status == "infeasible" and box is not None:  # the region misses the shared rows
            m.clear_box()
            box, sol = None, self._run_master(run, budget_s)
        if sol.status != "optimal":
            run.status = sol.status
            return False
        ns = run.split.shared.size
        y, theta = sol.x[:ns].copy(), sol.x[ns:].copy()
        run.model = sol.objective
        run.box_active = box is not None and _at_edge(y, box, m.y_lower, m.y_upper)
        if not run.box_active:
            run.lb = max(run.lb, sol.objective)
        elif run.ub - sol.objective <= self.gap * max(abs(run.ub), 1.0):
            m.clear_box()  # the region's optimum is near the upper bound: is the model's?
            full = self._run_master(run, budget_s)
            if full.status != "optimal":
                run.status = full.status
                return False
            run.lb = max(run.lb, full.objective)
        run.y, run.theta = y, theta
        return True

    def _run_master(self, run: _Run, budget_s: float) -> Any:
        tm, cm = time.perf_counter(), time.process_time()
        sol = run.master.run(max(budget_s, 1.0))
        run.t_master += time.perf_counter() - tm
        run.cpu_master += time.process_time() - cm
        run.it_master += sol.iterations
        run.calls_master += 1
        return sol

    def _box(self, run: _Run) -> tuple[FloatArray, FloatArray] | None:
        """The trust region: y within ``delta`` times its range of the centre (None: none)."""
        if run.center is None:
            return None
        lo, hi = run.master.y_lower, run.master.y_upper
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        return np.maximum(lo, run.center - run.delta * span), np.minimum(
            hi, run.center + run.delta * span
        )

    def _trust(self, run: _Run, value: float) -> None:
        """Move the centre to y when its value fell by at least ``SERIOUS`` of what the
        master predicted (widening the region if it bound); else narrow the region."""
        if run.center is None or not np.isfinite(run.f_center):
            if np.isfinite(value):
                run.center, run.f_center = run.y.copy(), value
            return
        predicted = run.f_center - run.model
        if np.isfinite(value) and run.f_center - value >= self.SERIOUS * predicted:
            run.center, run.f_center = run.y.copy(), value
            if run.box_active:
                run.delta *= 2.0
        else:
            run.delta *= 0.5

    def _loop(self, run: _Run, deadline: float) -> None:
        """Rounds of subproblem solves at the master's point, cuts, master solves."""
        c_y = run.master.c_y
        while run.rounds < self.max_rounds:
            run.rounds += 1
            ts, cs = time.perf_counter(), time.process_time()
            results = run.backend.solve(run.y)
            run.t_sub += time.perf_counter() - ts
            run.cpu_sub += time.process_time() - cs
            pivots = sum(r.iterations for r in results)
            run.it_sub += pivots
            run.calls_sub += len(results)
            bad = [r.status for r in results if r.status != "optimal"]
            if bad:
                run.status = bad[0]
                return
            q, g, infeas = _in_block_order(results, run.inverse)
            # the value with the artificials at their price: the trust region's measure (the
            # penalised program has the same optimum); an upper bound only where they are 0
            value = float(c_y @ run.y + run.weight @ q)
            if infeas.max(initial=0.0) <= FEAS_TOL and shared_feasible(run.split, run.y):
                if value < run.ub:
                    run.ub, run.best = value, (run.y.copy(), results)
            run.history.append((pivots, float(run.lb), float(run.ub)))
            if np.isfinite(run.ub) and run.ub - run.lb <= self.gap * max(abs(run.ub), 1.0):
                return
            if time.perf_counter() > deadline:
                run.status = "time_limit"
                return
            self._trust(run, value)
            qj, gj = q[run.first_block], g[run.first_block]
            aj = qj - gj @ run.y
            js = np.flatnonzero(qj > run.theta + 1e-9 * np.maximum(np.abs(qj), 1.0))
            ids = [self.pool.add(run.keys[j], float(aj[j]), gj[j].copy()) for j in js.tolist()]
            run.master.add_cuts(js, aj[js], gj[js], ids)
            if not self._master_step(run, deadline - time.perf_counter()):
                return
            if np.isfinite(run.ub) and run.ub - run.lb <= self.gap * max(abs(run.ub), 1.0):
                return  # the new cuts lifted the bound to the best point: nothing to evaluate

    def _prune(self, master: Master, keys: list[bytes]) -> None:
        """Keep, per fingerprint of this program, the cuts binding at the master's optimum and
        the ``KEEP_LAST`` newest, to start the next solve's master from. (Only the binding ones
        and the newest: 1000 synthetic blocks, 10 % churn, 7 full rounds and 2.7 s; every
        cut: 5 rounds and 2.2 s, but a pool that grows with every solve.)"""
        if not self.keep_cuts:
            return
        master.clear_box()  # the binding cuts of the model itself, not of the trust region
        sol = master.run(1.0)
        duals = sol.row_dual[master.n_shared_rows :]
        active: dict[bytes, set[int]] = {}
        for (j, cid), d in zip(master.cut_of_row, duals.tolist(), strict=True):
            if abs(d) > 1e-12:
                active.setdefault(keys[j], set()).add(cid)
        keep: dict[bytes, list[int]] = {}
        for key in keys:
            ids = self.pool.ids.get(key, [])
            wanted = active.get(key, set()) | set(ids[-self.KEEP_LAST :])
            keep[key] = [i for i, cid in enumerate(ids) if cid in wanted]
        self.pool.keep(set(keys), keep)


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS has one)."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)


def _at_edge(
    y: FloatArray, box: tuple[FloatArray, FloatArray], lo: FloatArray, hi: FloatArray
) -> bool:
    """Whether y lies on a face of the box that is not one of y's own bounds."""
    tol = 1e-9 * np.maximum(np.where(np.isfinite(hi - lo), hi - lo, 1.0), 1e-12)
    lower = (box[0] > lo + tol) & (y <= box[0] + tol)
    upper = (box[1] < hi - tol) & (y >= box[1] - tol)
    return bool(np.any(lower | upper))


def _in_block_order(
    results: list[BatchResult], inverse: IntArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The batches' q (K,), g (K, ns) and infeasibility (K,) by block (``inverse``: each
    block's place in the batches' concatenation)."""
    q = np.concatenate([r.q for r in results])
    g = np.concatenate([r.g for r in results])
    infeas = np.concatenate([r.infeasibility for r in results])
    return q[inverse], g[inverse], infeas[inverse]


def _recover(lp: LinearProgram, run: _Run, y: FloatArray, results: list[BatchResult]) -> FloatArray:
    """The program's column values from the shared point and the blocks' solutions."""
    split, batches = run.split, run.backend.batches
    values = np.zeros(lp.layout.n_cols)
    values[split.shared] = y
    u = np.concatenate([r.u[~b.artificial] for b, r in zip(batches, results, strict=True)])
    order = np.concatenate([np.asarray(g, dtype=np.int64) for g in run.groups])
    values[block_columns(split, order)] = u
    return values
