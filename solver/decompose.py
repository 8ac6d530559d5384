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

The subproblems are solved in batches (many blocks as one block-diagonal LP per HiGHS call,
dual simplex from the last basis: between iterations only the row bounds move), in this
process or in worker processes (``workers``). ``solve_batch`` is a pure function (arrays in,
cuts and primal values out) so that the per-batch work can move to another engine later.
Cuts are kept by fingerprint across fits (``BendersSolver``): after churn the unchanged blocks'
cuts are still valid and the master starts nearly right; the blocks' bases are kept by their
structure (policy and options, not P) and the last optimum's y starts the next solve. A cold
solve of many blocks starts from the solve of a sample of them. Measurements, and the rule
that picks this solver (``solver.detector.use_benders``): docs/solver.md, "Decomposition".
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from solver.highs import LPHandle, LPSolution
from solver.layout import SHARED_FAMILIES, SHARED_ROW_FAMILIES
from solver.program import LinearProgram, build_program
from solver.result import SolveInfo

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

BLOCK_FAMILIES: tuple[str, ...] = ("V", "R", "z", "x", "slack")
ELASTIC_ROWS: frozenset[str] = frozenset({"unvisited", "distance_pair"})
FEAS_TOL = 1e-7  # artificial values below this count as zero


@dataclass(frozen=True)
class SubproblemBatch:
    """Some blocks' subproblems as one block-diagonal LP, costs per unit weight (pure data).

    Rows and columns are grouped by block (``row_block``, ``col_block``: (rows,), (cols,)
    block within the batch); ``G`` (rows, n_shared) holds the shared columns' coefficients,
    so the LP at y has row bounds ``row_lower - G y``, ``row_upper - G y``.
    """

    c: FloatArray
    A: sparse.csc_array
    G: sparse.csr_array
    row_lower: FloatArray
    row_upper: FloatArray
    col_lower: FloatArray
    col_upper: FloatArray
    row_block: IntArray
    col_block: IntArray
    artificial: BoolArray  # (cols,) the elastic artificial columns
    n_blocks: int


@dataclass(frozen=True)
class BatchResult:
    """Per block of a batch: q (B,) the subproblem value at y, g (B, n_shared) its gradient
    (the cut q(y') >= q + g^T (y' - y)), infeasibility (B,) the artificials' sum; u (cols,)
    the primal values; the basis to start the next call from."""

    status: str
    q: FloatArray
    g: FloatArray
    infeasibility: FloatArray
    u: FloatArray
    iterations: int
    basis: tuple[IntArray, IntArray] | None


def _bounds_at(batch: SubproblemBatch, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    shift = batch.G @ y
    return batch.row_lower - shift, batch.row_upper - shift


def _cuts(batch: SubproblemBatch, sol: LPSolution) -> BatchResult:
    B = batch.n_blocks
    q = np.bincount(batch.col_block, weights=batch.c * sol.x, minlength=B).astype(np.float64)
    rows = batch.row_block
    S = sparse.csr_array((sol.row_dual, (rows, np.arange(rows.size))), shape=(B, rows.size))
    g = -(S @ batch.G).toarray()  # d q_k / d y = -G_k^T lam_k
    art = np.where(batch.artificial, sol.x, 0.0)
    infeas = np.bincount(batch.col_block, weights=art, minlength=B).astype(np.float64)
    return BatchResult(sol.status, q, g, infeas, sol.x, sol.iterations, None)


def _handle(batch: SubproblemBatch) -> LPHandle:
    return LPHandle(
        batch.c, batch.A, batch.row_lower, batch.row_upper, batch.col_lower, batch.col_upper
    )


def solve_batch(
    batch: SubproblemBatch, y: FloatArray, basis: tuple[IntArray, IntArray] | None = None
) -> BatchResult:
    """Solve a batch at the shared point y (pure: the same answer wherever it runs)."""
    h = _handle(batch)
    lo, hi = _bounds_at(batch, y)
    h.set_row_bounds(lo, hi)
    if basis is not None:
        h.set_basis(*basis)
    sol = h.run()
    res = _cuts(batch, sol)
    return BatchResult(
        res.status, res.q, res.g, res.infeasibility, res.u, res.iterations, h.basis()
    )


class LocalBatches:
    """The batches solved in this process, each kept in its own ``LPHandle`` (warm)."""

    def __init__(self, batches: list[SubproblemBatch]) -> None:
        self.batches = batches
        self._handles = [_handle(b) for b in batches]

    def set_basis(self, i: int, basis: tuple[IntArray, IntArray]) -> None:
        self._handles[i].set_basis(*basis)

    def basis(self, i: int) -> tuple[IntArray, IntArray] | None:
        return self._handles[i].basis()

    def solve(self, y: FloatArray) -> list[BatchResult]:
        out = []
        for b, h in zip(self.batches, self._handles, strict=True):
            h.set_row_bounds(*_bounds_at(b, y))
            out.append(_cuts(b, h.run()))
        return out


class PoolBatches:
    """The batches solved by ``solve_batch`` in worker processes; bases travel with the task."""

    def __init__(self, batches: list[SubproblemBatch], pool: ProcessPoolExecutor) -> None:
        self.batches = batches
        self._pool = pool
        self._bases: list[tuple[IntArray, IntArray] | None] = [None] * len(batches)

    def set_basis(self, i: int, basis: tuple[IntArray, IntArray]) -> None:
        self._bases[i] = basis

    def basis(self, i: int) -> tuple[IntArray, IntArray] | None:
        return self._bases[i]

    def solve(self, y: FloatArray) -> list[BatchResult]:
        futures = [
            self._pool.submit(solve_batch, b, y, basis)
            for b, basis in zip(self.batches, self._bases, strict=True)
        ]
        out = [f.result() for f in futures]
        self._bases = [r.basis for r in out]
        return out


@dataclass(frozen=True)
class Split:
    """The program cut into the master's part and the blocks' part.

    Block rows (every row family but ``SHARED_ROW_FAMILIES``) and block columns are reordered
    so that each block's are contiguous: block k owns rows ``row_starts[k]:row_starts[k+1]``,
    columns ``col_starts[k]:...`` and artificials ``art_starts[k]:...`` (after all the block
    columns, in ``A``'s column order). ``c`` is per unit weight.
    """

    shared: IntArray  # (ns,) program columns of y
    row_order: IntArray  # program row of each block row
    col_order: IntArray  # program column of each block column
    A: sparse.csr_array  # (block rows, block columns + artificials)
    G: sparse.csr_array  # (block rows, ns)
    c: FloatArray
    row_lower: FloatArray
    row_upper: FloatArray
    col_lower: FloatArray
    col_upper: FloatArray
    row_starts: IntArray
    col_starts: IntArray
    art_starts: IntArray
    master_A: sparse.csr_array  # (shared rows, ns)
    master_lower: FloatArray
    master_upper: FloatArray
    fingerprints: tuple[bytes, ...]  # (K,)
    structure: tuple[bytes, ...]  # (K,) the keys bases are kept under (``structure_keys``)

    @property
    def n_block_cols(self) -> int:
        return int(self.col_order.size)


def _group(starts: dict[str, IntArray], K: int) -> tuple[IntArray, IntArray]:
    """Indices of the families' per-block ranges regrouped by block: (order, block starts)."""
    idx = np.concatenate([np.arange(s[0], s[-1]) for s in starts.values()])
    blk = np.concatenate([np.repeat(np.arange(K), np.diff(s)) for s in starts.values()])
    perm = np.argsort(blk, kind="stable")
    counts = np.bincount(blk, minlength=K)
    return idx[perm].astype(np.int64), np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def fingerprints(lp: LinearProgram) -> tuple[bytes, ...]:
    """A key per block of everything its subproblem depends on: P, the options, its policy on
    its visited states (not its weight: the costs are per unit weight)."""
    base = hashlib.sha1(lp.P.tobytes() + repr(lp.options).encode()).digest()
    return tuple(hashlib.sha1(base + key).digest() for key in lp.block_keys)


def structure_keys(lp: LinearProgram) -> tuple[bytes, ...]:
    """A key per block of its rows' pattern (options, policy on its visited states; not P):
    a basis kept under it is a start for the same block after P moved a little."""
    base = hashlib.sha1(repr(lp.options).encode()).digest()
    return tuple(hashlib.sha1(base + key).digest() for key in lp.block_keys)


def split_program(lp: LinearProgram, penalty: float) -> Split:
    """Cut ``lp`` into the master's rows and the blocks' subproblems (see ``Split``)."""
    lay, K = lp.layout, lp.layout.K
    shared = np.concatenate(
        [np.arange(lay.slice(f).start, lay.slice(f).stop) for f in sorted(SHARED_FAMILIES)]
    ).astype(np.int64)
    row_fams = {f: s for f, s in lp.rows.starts.items() if f not in SHARED_ROW_FAMILIES}
    row_order, row_starts = _group(row_fams, K)
    col_order, col_starts = _group({f: lay.starts(f) for f in BLOCK_FAMILIES}, K)
    Ar = lp.A.tocsr()[row_order]
    weight = lp.weights / lp.weights.sum()  # (K,) w_k / N
    blk_of_col = np.repeat(np.arange(K), np.diff(col_starts))
    blk_of_row = np.repeat(np.arange(K), np.diff(row_starts))
    lo, hi = lp.row_lower[row_order], lp.row_upper[row_order]
    # artificial columns on the rows that can make a block infeasible, two per block: one
    # with +1 in every such row with a finite lower bound, one with -1 where the upper is
    elastic_fams = set(ELASTIC_ROWS) | ({"bellman"} if lp.options.form == "full" else set())
    elastic = np.zeros(lp.A.shape[0], dtype=bool)
    for f in elastic_fams & row_fams.keys():
        elastic[lp.rows.slice(f)] = True
    el = elastic[row_order]
    r_lo = np.flatnonzero(el & np.isfinite(lo))
    r_hi = np.flatnonzero(el & np.isfinite(hi))
    art_rows = np.concatenate([r_lo, r_hi])
    art_col = np.concatenate([2 * blk_of_row[r_lo], 2 * blk_of_row[r_hi] + 1])
    art_sign = np.concatenate([np.ones(r_lo.size), -np.ones(r_hi.size)])
    n_art = 2 * K
    art_starts = 2 * np.arange(K + 1)
    A_art = sparse.csr_array((art_sign, (art_rows, art_col)), shape=(row_order.size, n_art))
    A = sparse.hstack([Ar[:, col_order], A_art], format="csr")
    c = np.concatenate([lp.c[col_order] / weight[blk_of_col], np.full(n_art, penalty)])
    srows = np.concatenate(
        [np.arange(lp.rows.slice(f).start, lp.rows.slice(f).stop) for f in SHARED_ROW_FAMILIES
         if f in lp.rows.starts] or [np.zeros(0, dtype=np.int64)]
    ).astype(np.int64)  # fmt: skip
    As = lp.A.tocsr()[srows]
    return Split(
        shared=shared,
        row_order=row_order,
        col_order=col_order,
        A=sparse.csr_array(A),
        G=sparse.csr_array(Ar[:, shared]),
        c=c,
        row_lower=lo,
        row_upper=hi,
        col_lower=np.concatenate([lp.col_lower[col_order], np.zeros(n_art)]),
        col_upper=np.concatenate([lp.col_upper[col_order], np.full(n_art, np.inf)]),
        row_starts=row_starts,
        col_starts=col_starts,
        art_starts=art_starts.astype(np.int64),
        master_A=sparse.csr_array(As[:, shared]),
        master_lower=lp.row_lower[srows],
        master_upper=lp.row_upper[srows],
        fingerprints=fingerprints(lp),
        structure=structure_keys(lp),
    )


def batch_of(split: Split, k0: int, k1: int) -> SubproblemBatch:
    """Blocks k0..k1-1 as one block-diagonal LP."""
    r0, r1 = int(split.row_starts[k0]), int(split.row_starts[k1])
    nb = split.n_block_cols
    cols = np.concatenate(
        [
            np.arange(split.col_starts[k0], split.col_starts[k1]),
            nb + np.arange(split.art_starts[k0], split.art_starts[k1]),
        ]
    ).astype(np.int64)
    A = split.A[r0:r1][:, cols]
    K = split.row_starts.size - 1
    blk_rows = np.repeat(np.arange(K), np.diff(split.row_starts))[r0:r1] - k0
    blk_cols = (
        np.concatenate(
            [
                np.repeat(np.arange(k0, k1), np.diff(split.col_starts[k0 : k1 + 1])),
                np.repeat(np.arange(k0, k1), np.diff(split.art_starts[k0 : k1 + 1])),
            ]
        )
        - k0
    )
    return SubproblemBatch(
        c=split.c[cols],
        A=sparse.csc_array(A),
        G=sparse.csr_array(split.G[r0:r1]),
        row_lower=split.row_lower[r0:r1],
        row_upper=split.row_upper[r0:r1],
        col_lower=split.col_lower[cols],
        col_upper=split.col_upper[cols],
        row_block=blk_rows.astype(np.int64),
        col_block=blk_cols.astype(np.int64),
        artificial=cols >= nb,
        n_blocks=k1 - k0,
    )


def batch_ranges(K: int, size: int) -> Iterator[tuple[int, int]]:
    for k0 in range(0, K, size):
        yield k0, min(k0 + size, K)


@dataclass
class CutPool:
    """Cuts theta >= a + g^T y per block fingerprint, per unit weight; valid while the
    fingerprint (the block's subproblem as a function of y) is the same."""

    a: dict[bytes, list[float]] = field(default_factory=dict)
    g: dict[bytes, list[FloatArray]] = field(default_factory=dict)

    def add(self, key: bytes, a: float, g: FloatArray) -> None:
        self.a.setdefault(key, []).append(a)
        self.g.setdefault(key, []).append(g)

    def keep(self, keys: set[bytes], active: dict[bytes, list[int]]) -> None:
        """Keep only the fingerprints in ``keys`` and, of each, the cuts listed in ``active``."""
        for key in list(self.a):
            if key not in keys:
                del self.a[key], self.g[key]
            elif key in active:
                idx = active[key]
                self.a[key] = [self.a[key][i] for i in idx]
                self.g[key] = [self.g[key][i] for i in idx]

    def __len__(self) -> int:
        return sum(len(v) for v in self.a.values())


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
    new_rounds: int  # rounds over the blocks without cuts only, before the full rounds


class _Master:
    """min c_y^T y + sum_j t_j theta_j over the shared rows and the cuts (an ``LPHandle``)."""

    def __init__(self, lp: LinearProgram, split: Split, theta_cost: FloatArray) -> None:
        ns, J = split.shared.size, theta_cost.size
        self.ns, self.J = ns, J
        A = sparse.hstack(
            [split.master_A, sparse.csr_array((split.master_A.shape[0], J))], format="csc"
        )
        self.h = LPHandle(
            np.concatenate([lp.c[split.shared], theta_cost]),
            sparse.csc_array(A),
            split.master_lower,
            split.master_upper,
            np.concatenate([lp.col_lower[split.shared], np.zeros(J)]),
            np.concatenate([lp.col_upper[split.shared], np.full(J, np.inf)]),
        )
        self.n_shared_rows = int(split.master_A.shape[0])
        self.c_y = lp.c[split.shared]
        self.cut_of_row: list[tuple[int, int]] = []  # (theta j, index in the pool's list)

    def add_cuts(self, j: IntArray, a: FloatArray, g: FloatArray, index: list[int]) -> None:
        """Rows theta_j - g^T y >= a."""
        k = j.size
        if k == 0:
            return
        rows = sparse.hstack(
            [sparse.csr_array(-g), sparse.csr_array((np.ones(k), (np.arange(k), j)),
                                                    shape=(k, self.J))], format="csr"
        )  # fmt: skip
        self.h.add_rows(a, np.full(k, np.inf), sparse.csr_array(rows))
        self.cut_of_row.extend(zip(j.tolist(), index, strict=True))

    def run(self, time_limit_s: float) -> LPSolution:
        return self.h.run(time_limit_s)


@dataclass
class _Run:
    """The state of one decomposed solve."""

    split: Split
    backend: LocalBatches | PoolBatches
    keys: list[bytes]  # distinct fingerprints, theta j of each
    first_block: IntArray  # (J,) a block of each fingerprint
    weight: FloatArray  # (K,) w_k / N
    master: _Master
    y: FloatArray
    theta: FloatArray
    lb: float = -np.inf
    ub: float = np.inf
    best: tuple[FloatArray, list[BatchResult]] | None = None
    status: str = "optimal"
    rounds: int = 0
    t_sub: float = 0.0
    t_master: float = 0.0
    it_sub: int = 0
    it_master: int = 0


class BendersSolver:
    """Solves joint LPs by Benders decomposition; keeps cuts by block fingerprint across
    solves (``keep_cuts``), so a re-solve after churn starts from a nearly right master.

    A cold solve of many blocks (``sample`` > 0, at least ``sample`` times ``SAMPLE_MIN``
    blocks, fewer than half of them with cuts) first solves the program of every
    ``sample``-th block, weights scaled to the same total: its point starts the full solve
    and its cuts (valid: a cut depends on the block's fingerprint, not on its weight) are
    reused. Measured: 400 blocks, 40 sampled: 49k subproblem iterations in all instead of 100k.
    """

    SAMPLE_MIN = 30
    KEEP_LAST = 8  # cuts kept per fingerprint beyond the binding ones

    def __init__(
        self,
        *,
        gap: float = 1e-7,
        batch_size: int = 50,
        workers: int = 0,
        penalty: float = 1e6,
        max_rounds: int = 500,
        keep_cuts: bool = True,
        sample: int = 10,
    ) -> None:
        self.gap = gap
        self.batch_size = batch_size
        self.workers = workers
        self.penalty = penalty
        self.max_rounds = max_rounds
        self.keep_cuts = keep_cuts
        self.sample = sample
        self.pool = CutPool()
        self._y: FloatArray | None = None
        self._executor: ProcessPoolExecutor | None = None
        self.stats: BendersStats | None = None
        self._bases: dict[bytes, tuple[IntArray, IntArray]] = {}  # per structure key

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown()
            self._executor = None

    def _backend(self, batches: list[SubproblemBatch]) -> LocalBatches | PoolBatches:
        if self.workers > 0:
            if self._executor is None:
                self._executor = ProcessPoolExecutor(self.workers)
            return PoolBatches(batches, self._executor)
        return LocalBatches(batches)

    def solve(
        self, lp: LinearProgram, *, time_limit_s: float = 60.0, agents: int
    ) -> tuple[FloatArray | None, SolveInfo]:
        """Solve ``lp`` (an LP); returns the program's column values and a SolveInfo."""
        if lp.is_mip:
            raise ValueError("BendersSolver: the decomposition solves the LP relaxation only")
        t0 = time.perf_counter()
        if not self.keep_cuts:
            self.pool, self._bases = CutPool(), {}
        sample_rounds = self._solve_sample(lp, time_limit_s)
        run, reused, warm_blocks, ranges = self._start(lp)
        t_split = time.perf_counter() - t0
        new_rounds = self._new_blocks_first(lp, run, deadline=t0 + time_limit_s)
        self._loop(run, deadline=t0 + time_limit_s)  # ends by the gap, a status or the deadline
        self._prune(run.master, run.keys)
        if self.keep_cuts:
            self._take_bases(run.backend, run.split, ranges)
        values = None
        if run.best is not None:
            self._y = run.best[0]
            values = _recover(lp, run.split, run.best[0], run.backend.batches, run.best[1])
        status = run.status
        if status == "optimal" and (
            run.best is None or run.ub - run.lb > self.gap * max(abs(run.ub), 1.0)
        ):
            status = "iteration_limit"
        self.stats = BendersStats(
            run.rounds, len(run.master.cut_of_row), reused, float(run.lb), float(run.ub),
            run.t_sub, run.t_master, t_split, run.it_sub, run.it_master, warm_blocks,
            sample_rounds, new_rounds,
        )  # fmt: skip
        info = SolveInfo(
            status=status,
            seconds=time.perf_counter() - t0,
            iterations=run.it_sub + run.it_master,
            warm_start=reused > 0 or warm_blocks > 0,
            method="lp",
            agents=agents,
            objective=run.ub if values is not None else None,
            solver="benders",
            blocks=lp.layout.K,
            rows=int(lp.A.shape[0]),
            cols=int(lp.A.shape[1]),
            nonzeros=int(lp.A.nnz),
            dropped_rows=lp.dropped_rows,
        )
        return values, info

    def _solve_sample(self, lp: LinearProgram, time_limit_s: float) -> int:
        """On a cold start of many blocks, solve every ``sample``-th block first (see the
        class docstring); returns the sample's rounds (0 when not sampled)."""
        K = lp.layout.K
        if self.sample < 2 or K < self.sample * self.SAMPLE_MIN:
            return 0
        known = sum(f in self.pool.a for f in fingerprints(lp))
        if known >= K / 2:
            return 0
        idx = np.arange(0, K, self.sample)
        sub = _sub_program(lp, idx)
        inner = BendersSolver(
            gap=self.gap, batch_size=self.batch_size, penalty=self.penalty,
            max_rounds=self.max_rounds, sample=self.sample,
        )  # fmt: skip
        mine = set(fingerprints(sub))  # the inner solve prunes its pool to these: copy them
        inner.pool.a = {k: list(v) for k, v in self.pool.a.items() if k in mine}
        inner.pool.g = {k: list(self.pool.g[k]) for k in inner.pool.a}
        inner._bases = dict(self._bases)
        inner.solve(sub, time_limit_s=time_limit_s, agents=int(idx.size))
        self.pool.a.update(inner.pool.a)
        self.pool.g.update(inner.pool.g)
        self._bases.update(inner._bases)
        self._y = inner._y
        return inner.stats.rounds if inner.stats is not None else 0

    def _start(self, lp: LinearProgram) -> tuple[_Run, int, int, list[tuple[int, int]]]:
        split = split_program(lp, self.penalty)
        ranges = list(batch_ranges(lp.layout.K, self.batch_size))
        backend = self._backend([batch_of(split, k0, k1) for k0, k1 in ranges])
        warm_blocks = self._put_bases(backend, split, ranges)
        keys = list(dict.fromkeys(split.fingerprints))
        j_of_key = {k: i for i, k in enumerate(keys)}
        theta_of_block = np.array([j_of_key[f] for f in split.fingerprints], dtype=np.int64)
        weight = lp.weights / lp.weights.sum()
        theta_cost = np.bincount(theta_of_block, weights=weight, minlength=len(keys))
        master = _Master(lp, split, theta_cost.astype(np.float64))
        reused = self._reuse_cuts(master, keys)
        lo, hi = lp.col_lower[split.shared], lp.col_upper[split.shared]
        ns = split.shared.size
        y = np.clip(np.zeros(ns) if self._y is None or self._y.size != ns else self._y, lo, hi)
        run = _Run(
            split, backend, keys, np.unique(theta_of_block, return_index=True)[1], weight,
            master, y, np.full(len(keys), -np.inf),
        )  # fmt: skip
        if all(k in self.pool.a for k in keys):  # every block has cuts: start at the master's
            self._master_step(run)
        return run, reused, warm_blocks, ranges

    def _new_blocks_first(self, lp: LinearProgram, run: _Run, deadline: float) -> int:
        """A re-solve (some, fewer than half of the blocks without cuts): rounds over those
        blocks only, the kept cuts standing in for the others, until the master's point is
        exact for them; then the full rounds certify. Returns the partial rounds."""
        fps = run.split.fingerprints
        new = np.array([k for k, f in enumerate(fps) if f not in self.pool.a], dtype=np.int64)
        if new.size == 0 or new.size >= lp.layout.K / 2:
            return 0
        sub = split_program(_sub_program(lp, new), self.penalty)
        part = LocalBatches(
            [batch_of(sub, k0, k1) for k0, k1 in batch_ranges(int(new.size), self.batch_size)]
        )
        j_of_key = {k: i for i, k in enumerate(run.keys)}
        js_all = np.array([j_of_key[f] for f in sub.fingerprints], dtype=np.int64)
        js_all, first = np.unique(js_all, return_index=True)
        rounds = 0
        while rounds < self.max_rounds and time.perf_counter() < deadline:
            rounds += 1
            ts = time.perf_counter()
            results = part.solve(run.y)
            run.t_sub += time.perf_counter() - ts
            run.it_sub += sum(r.iterations for r in results)
            if any(r.status != "optimal" for r in results):
                break  # the full rounds will report it
            q = np.concatenate([r.q for r in results])[first]
            g = np.concatenate([r.g for r in results])[first]
            a = q - g @ run.y
            viol = np.flatnonzero(q > run.theta[js_all] + 1e-9 * np.maximum(np.abs(q), 1.0))
            if viol.size == 0:
                break
            index = []
            for i in viol.tolist():
                key = run.keys[int(js_all[i])]
                index.append(len(self.pool.a.get(key, [])))
                self.pool.add(key, float(a[i]), g[i].copy())
            run.master.add_cuts(js_all[viol], a[viol], g[viol], index)
            if not self._master_step(run, deadline - time.perf_counter()):
                break
        return rounds

    def _master_step(self, run: _Run, budget_s: float = 60.0) -> bool:
        tm = time.perf_counter()
        sol = run.master.run(max(budget_s, 1.0))
        run.t_master += time.perf_counter() - tm
        run.it_master += sol.iterations
        if sol.status != "optimal":
            run.status = sol.status
            return False
        ns = run.split.shared.size
        run.y, run.theta, run.lb = sol.x[:ns].copy(), sol.x[ns:].copy(), sol.objective
        return True

    def _loop(self, run: _Run, deadline: float) -> None:
        """Rounds of subproblem solves at the master's point, cuts, master solves."""
        c_y = run.master.c_y
        while run.rounds < self.max_rounds:
            run.rounds += 1
            ts = time.perf_counter()
            results = run.backend.solve(run.y)
            run.t_sub += time.perf_counter() - ts
            run.it_sub += sum(r.iterations for r in results)
            bad = [r.status for r in results if r.status != "optimal"]
            if bad:
                run.status = bad[0]
                return
            q = np.concatenate([r.q for r in results])
            g = np.concatenate([r.g for r in results])
            infeas = np.concatenate([r.infeasibility for r in results])
            if infeas.max(initial=0.0) <= FEAS_TOL and _shared_feasible(run.split, run.y):
                value = float(c_y @ run.y + run.weight @ q)
                if value < run.ub:
                    run.ub, run.best = value, (run.y.copy(), results)
            if np.isfinite(run.ub) and run.ub - run.lb <= self.gap * max(abs(run.ub), 1.0):
                return
            if time.perf_counter() > deadline:
                run.status = "time_limit"
                return
            qj, gj = q[run.first_block], g[run.first_block]
            aj = qj - gj @ run.y
            js = np.flatnonzero(qj > run.theta + 1e-9 * np.maximum(np.abs(qj), 1.0))
            index = []
            for j in js.tolist():
                index.append(len(self.pool.a.get(run.keys[j], [])))
                self.pool.add(run.keys[j], float(aj[j]), gj[j].copy())
            run.master.add_cuts(js, aj[js], gj[js], index)
            if not self._master_step(run, deadline - time.perf_counter()):
                return

    def _reuse_cuts(self, master: _Master, keys: list[bytes]) -> int:
        """Put the pool's cuts of this program's fingerprints into the master."""
        js: list[int] = []
        idx: list[int] = []
        a: list[float] = []
        g: list[FloatArray] = []
        for j, key in enumerate(keys):
            got = self.pool.a.get(key, [])
            js.extend([j] * len(got))
            idx.extend(range(len(got)))
            a.extend(got)
            g.extend(self.pool.g.get(key, []))
        if js:
            master.add_cuts(np.array(js, dtype=np.int64), np.array(a), np.stack(g), idx)
        return len(js)

    def _put_bases(
        self, backend: LocalBatches | PoolBatches, split: Split, ranges: list[tuple[int, int]]
    ) -> int:
        """Start each batch from the bases its blocks' fingerprints ended with last time (new
        blocks: columns at a bound, rows basic); returns how many blocks had one."""
        if not self._bases:
            return 0
        found = 0
        for i, (k0, k1) in enumerate(ranges):
            b = backend.batches[i]
            cols = np.where(np.isfinite(b.col_lower), 0, np.where(np.isfinite(b.col_upper), 2, 3))
            rows = np.ones(b.row_block.size, dtype=np.int64)
            col_pos = _positions(b.col_block, k1 - k0)
            row_pos = _positions(b.row_block, k1 - k0)
            for k in range(k0, k1):
                got = self._bases.get(split.structure[k])
                if got is None or got[0].size != col_pos[k - k0].size:
                    continue
                if got[1].size != row_pos[k - k0].size:
                    continue
                cols[col_pos[k - k0]], rows[row_pos[k - k0]] = got
                found += 1
            if found:
                backend.set_basis(i, (cols.astype(np.int64), rows))
        return found

    def _take_bases(
        self, backend: LocalBatches | PoolBatches, split: Split, ranges: list[tuple[int, int]]
    ) -> None:
        keys = set(split.structure)
        self._bases = {k: v for k, v in self._bases.items() if k in keys}
        for i, (k0, k1) in enumerate(ranges):
            basis = backend.basis(i)
            if basis is None:
                continue
            b = backend.batches[i]
            col_pos = _positions(b.col_block, k1 - k0)
            row_pos = _positions(b.row_block, k1 - k0)
            for k in range(k0, k1):
                self._bases[split.structure[k]] = (
                    basis[0][col_pos[k - k0]].copy(),
                    basis[1][row_pos[k - k0]].copy(),
                )

    def _prune(self, master: _Master, keys: list[bytes]) -> None:
        """Keep, per fingerprint of this program, the cuts binding at the master's optimum and
        the ``KEEP_LAST`` newest, to start the next solve's master from. (Only the binding ones
        and the newest: 1000 synthetic blocks, 10 % churn, 7 full rounds and 2.7 s; every
        cut: 5 rounds and 2.2 s, but a pool that grows with every solve.)"""
        if not self.keep_cuts:
            return
        sol = master.run(1.0)  # already optimal: no iterations
        duals = sol.row_dual[master.n_shared_rows :]
        active: dict[bytes, set[int]] = {}
        for (j, i), d in zip(master.cut_of_row, duals.tolist(), strict=True):
            if abs(d) > 1e-12:
                active.setdefault(keys[j], set()).add(i)
        for key in keys:
            n = len(self.pool.a.get(key, []))
            active.setdefault(key, set()).update(range(max(n - self.KEEP_LAST, 0), n))
        self.pool.keep(set(keys), {k: sorted(v) for k, v in active.items()})


def _sub_program(lp: LinearProgram, idx: IntArray) -> LinearProgram:
    """The program of blocks ``idx`` with weights scaled to the same total (same options,
    the same majority dwelling: recovered from the W costs, which are mu (1 - gamma) d)."""
    w = lp.weights[idx] * (lp.weights.sum() / lp.weights[idx].sum())
    opts = lp.options
    dwelling = None
    if lp.layout.n_dwell:
        dwelling = lp.c[lp.layout.slice("W")] / (opts.dwell_weight * (1.0 - opts.gamma))
    return build_program(lp.P, lp.policies[idx], w, opts, dwelling)


def _positions(block: IntArray, B: int) -> list[IntArray]:
    """Per block 0..B-1, the positions where ``block`` equals it (in order)."""
    order = np.argsort(block, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(block, minlength=B))])
    return [order[bounds[k] : bounds[k + 1]] for k in range(B)]


def _shared_feasible(split: Split, y: FloatArray, tol: float = 1e-9) -> bool:
    if split.master_A.shape[0] == 0:
        return True
    act = split.master_A @ y
    return bool(np.all(act >= split.master_lower - tol) and np.all(act <= split.master_upper + tol))


def _recover(
    lp: LinearProgram,
    split: Split,
    y: FloatArray,
    batches: list[SubproblemBatch],
    results: list[BatchResult],
) -> FloatArray:
    """The program's column values from the shared point and the blocks' solutions."""
    values = np.zeros(lp.A.shape[1])
    values[split.shared] = y
    u = np.concatenate([r.u[~b.artificial] for b, r in zip(batches, results, strict=True)])
    values[split.col_order] = u
    return values
