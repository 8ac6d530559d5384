"""The per-block subproblems of the Benders decomposition (``solver.decompose``).

``split_program`` cuts the joint LP into the shared part (the master's columns and rows) and
the block part, with two penalised artificial columns per block; ``batch_of`` makes a batch of
consecutive blocks one block-diagonal LP; ``solve_batch`` solves a batch at a shared point y
and returns each block's value and cut (a pure function of arrays: it can run in another
process, or on another machine). In this process the batches are kept warm by ``solver.held``
(on a thread pool: HiGHS releases the GIL while it runs), on a Ray cluster by
``solver.ray_batches``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from solver.highs import LPHandle, LPSolution
from solver.layout import SHARED_FAMILIES, SHARED_ROW_FAMILIES
from solver.program import LinearProgram, build_program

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
    A: sparse.csr_array  # CSR (HiGHS takes it row-wise)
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
    # d q_k / d y = -G_k^T lam_k, summed entry by entry of G (numpy: no sparse product to build)
    G = batch.G
    ns = int(G.shape[1])
    row = np.repeat(np.arange(G.shape[0]), np.diff(G.indptr))
    where = batch.row_block[row] * ns + G.indices
    flat = np.bincount(where, weights=G.data * sol.row_dual[row], minlength=B * ns)
    g = -flat.astype(np.float64).reshape(B, ns)
    art = np.where(batch.artificial, sol.x, 0.0)
    infeas = np.bincount(batch.col_block, weights=art, minlength=B).astype(np.float64)
    return BatchResult(sol.status, q, g, infeas, sol.x, sol.iterations, None)


def _handle(batch: SubproblemBatch) -> LPHandle:
    return LPHandle(
        batch.c,
        batch.A,
        batch.row_lower,
        batch.row_upper,
        batch.col_lower,
        batch.col_upper,
        scale=False,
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
    sol = h.run(col_dual=False)
    res = _cuts(batch, sol)
    return BatchResult(
        res.status, res.q, res.g, res.infeasibility, res.u, res.iterations, h.basis()
    )


@dataclass(frozen=True)
class Index:
    """Where a program's blocks and shared parts are, without their subproblems' matrices.

    Block k's columns, regrouped by block (families ``BLOCK_FAMILIES``), are the program
    columns ``col_order[col_starts[k]:col_starts[k+1]]``; y is the program columns ``shared``;
    the master's rows (``SHARED_ROW_FAMILIES``) are ``master_A`` y within the bounds.
    """

    shared: IntArray  # (ns,) program columns of y
    col_order: IntArray  # program column of each block column
    col_starts: IntArray
    master_A: sparse.csr_array  # (shared rows, ns)
    master_lower: FloatArray
    master_upper: FloatArray
    fingerprints: tuple[bytes, ...]  # (K,)
    structure: tuple[bytes, ...]  # (K,) the keys bases are kept under (``structure_keys``)

    @property
    def n_block_cols(self) -> int:
        return int(self.col_order.size)


@dataclass(frozen=True)
class Split(Index):
    """The program cut into the master's part and the blocks' part.

    Block rows (every row family but ``SHARED_ROW_FAMILIES``) and block columns are reordered
    so that each block's are contiguous: block k owns rows ``row_starts[k]:row_starts[k+1]``,
    columns ``col_starts[k]:...`` and artificials ``art_starts[k]:...`` (after all the block
    columns, in ``A``'s column order). ``c`` is per unit weight.
    """

    row_order: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    A: sparse.csr_array = field(default_factory=lambda: sparse.csr_array((0, 0)))
    G: sparse.csr_array = field(default_factory=lambda: sparse.csr_array((0, 0)))
    c: FloatArray = field(default_factory=lambda: np.zeros(0))
    row_lower: FloatArray = field(default_factory=lambda: np.zeros(0))
    row_upper: FloatArray = field(default_factory=lambda: np.zeros(0))
    col_lower: FloatArray = field(default_factory=lambda: np.zeros(0))
    col_upper: FloatArray = field(default_factory=lambda: np.zeros(0))
    row_starts: IntArray = field(default_factory=lambda: np.zeros(1, np.int64))
    art_starts: IntArray = field(default_factory=lambda: np.zeros(1, np.int64))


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


def _shared_columns(lp: LinearProgram) -> IntArray:
    lay = lp.layout
    return np.concatenate(
        [np.arange(lay.slice(f).start, lay.slice(f).stop) for f in sorted(SHARED_FAMILIES)]
    ).astype(np.int64)


def index_of(lp: LinearProgram) -> Index:
    """The program's ``Index``, from its layout and its shared rows' entries only."""
    lay, K = lp.layout, lp.layout.K
    shared = _shared_columns(lp)
    col_order, col_starts = _group({f: lay.starts(f) for f in BLOCK_FAMILIES}, K)
    srows = _shared_rows(lp)
    first = int(srows[0]) if srows.size else int(lp.row_lower.size)
    parts = [lp.family_entries(f) for f in SHARED_ROW_FAMILIES if f in lp.rows.starts]
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    rows, cols, vals = (np.concatenate(x) for x in zip(*(parts or [none]), strict=True))
    at = np.full(lp.layout.n_cols, -1, dtype=np.int64)
    at[shared] = np.arange(shared.size)
    As = sparse.csr_array((vals, (rows - first, at[cols])), shape=(srows.size, shared.size))
    As.sum_duplicates()
    return Index(
        shared=shared,
        col_order=col_order,
        col_starts=col_starts,
        master_A=As,
        master_lower=lp.row_lower[srows],
        master_upper=lp.row_upper[srows],
        fingerprints=fingerprints(lp),
        structure=structure_keys(lp),
    )


def _shared_rows(lp: LinearProgram) -> IntArray:
    """The program rows of ``SHARED_ROW_FAMILIES`` (the last rows of the program)."""
    parts = [
        np.arange(lp.rows.slice(f).start, lp.rows.slice(f).stop)
        for f in SHARED_ROW_FAMILIES
        if f in lp.rows.starts
    ]
    out = np.concatenate(parts or [np.zeros(0, dtype=np.int64)]).astype(np.int64)
    if out.size and out[-1] + 1 != lp.row_lower.size:
        raise ValueError("split: the shared rows must be the program's last rows")
    return out


def split_program(lp: LinearProgram, penalty: float) -> Split:
    """Cut ``lp`` into the master's rows and the blocks' subproblems (see ``Split``), from the
    program's entries (its matrix is not assembled)."""
    K = lp.layout.K
    index = index_of(lp)
    row_fams = {f: s for f, s in lp.rows.starts.items() if f not in SHARED_ROW_FAMILIES}
    row_order, row_starts = _group(row_fams, K)
    col_order, col_starts = index.col_order, index.col_starts
    shared = index.shared
    nr, nb, ns = int(row_order.size), int(col_order.size), int(shared.size)
    rowpos = np.full(lp.row_lower.size, -1, dtype=np.int64)
    rowpos[row_order] = np.arange(nr)
    colpos = np.full(lp.layout.n_cols, -1, dtype=np.int64)
    colpos[col_order] = np.arange(nb)
    colpos[shared] = -2 - np.arange(ns)  # shared column j: -2 - j
    rows, cols, vals = lp.entries
    r = rowpos[rows]
    mine = r >= 0  # the block rows' entries (the shared rows are the master's)
    r, c, v = r[mine], colpos[cols[mine]], vals[mine]
    own = c >= 0
    weight = lp.weights / lp.weights.sum()  # (K,) w_k / N
    blk_of_col = np.repeat(np.arange(K), np.diff(col_starts))
    blk_of_row = np.repeat(np.arange(K), np.diff(row_starts))
    lo, hi = lp.row_lower[row_order], lp.row_upper[row_order]
    # artificial columns on the rows that can make a block infeasible, two per block: one
    # with +1 in every such row with a finite lower bound, one with -1 where the upper is
    elastic_fams = set(ELASTIC_ROWS) | ({"bellman"} if lp.options.form == "full" else set())
    elastic = np.zeros(lp.row_lower.size, dtype=bool)
    for f in elastic_fams & row_fams.keys():
        elastic[lp.rows.slice(f)] = True
    el = elastic[row_order]
    r_lo = np.flatnonzero(el & np.isfinite(lo))
    r_hi = np.flatnonzero(el & np.isfinite(hi))
    n_art = 2 * K
    art_starts = 2 * np.arange(K + 1)
    A = sparse.csr_array(
        (
            np.concatenate([v[own], np.ones(r_lo.size), -np.ones(r_hi.size)]),
            (
                np.concatenate([r[own], r_lo, r_hi]),
                np.concatenate([c[own], nb + 2 * blk_of_row[r_lo], nb + 2 * blk_of_row[r_hi] + 1]),
            ),
        ),
        shape=(nr, nb + n_art),
    )
    A.sum_duplicates()  # canonical (sorted) rows; the entries have no duplicates
    G = sparse.csr_array((v[~own], (r[~own], -2 - c[~own])), shape=(nr, ns))
    G.sum_duplicates()
    cost = np.concatenate([lp.c[col_order] / weight[blk_of_col], np.full(n_art, penalty)])
    return Split(
        shared=shared,
        col_order=col_order,
        col_starts=col_starts,
        master_A=index.master_A,
        master_lower=index.master_lower,
        master_upper=index.master_upper,
        fingerprints=index.fingerprints,
        structure=index.structure,
        row_order=row_order,
        A=A,
        G=G,
        c=cost,
        row_lower=lo,
        row_upper=hi,
        col_lower=np.concatenate([lp.col_lower[col_order], np.zeros(n_art)]),
        col_upper=np.concatenate([lp.col_upper[col_order], np.full(n_art, np.inf)]),
        row_starts=row_starts,
        art_starts=art_starts.astype(np.int64),
    )


def sub_program(lp: LinearProgram, idx: IntArray) -> LinearProgram:
    """The program of blocks ``idx`` with weights scaled to the same total (same options,
    the same majority dwelling: recovered from the W costs, which are mu (1 - gamma) d). Its
    blocks' subproblems are those blocks' in ``lp`` (costs per unit weight)."""
    w = lp.weights[idx] * (lp.weights.sum() / lp.weights[idx].sum())
    opts = lp.options
    dwelling = None
    if lp.layout.n_dwell:
        dwelling = lp.c[lp.layout.slice("W")] / (opts.dwell_weight * (1.0 - opts.gamma))
    return build_program(lp.P, lp.policies[idx], w, opts, dwelling)


class BlockSource:
    """A program's ``Index`` and, on demand, batches of its blocks (``batches``): built from a
    program of just those blocks (blocks whose batches are held cost nothing), or, for most of
    the program's blocks, cut from the program itself."""

    def __init__(self, lp: LinearProgram, penalty: float) -> None:
        self.lp = lp
        self.penalty = penalty
        self.index = index_of(lp)
        self._split: Split | None = None

    @property
    def fingerprints(self) -> tuple[bytes, ...]:
        return self.index.fingerprints

    def batches(self, groups: list[list[int]]) -> list[SubproblemBatch]:
        """One batch per group of blocks (in the group's order)."""
        if not groups:
            return []
        idx = np.concatenate([np.asarray(g, dtype=np.int64) for g in groups])
        if 2 * idx.size >= self.lp.layout.K:  # most of the program: cut it whole, once
            if self._split is None:
                self._split = split_program(self.lp, self.penalty)
            return [batch_of_blocks(self._split, np.asarray(g, dtype=np.int64)) for g in groups]
        split = split_program(sub_program(self.lp, idx), self.penalty)
        out, at = [], 0
        for g in groups:
            out.append(batch_of(split, at, at + len(g)))
            at += len(g)
        return out


def batch_of(split: Split, k0: int, k1: int) -> SubproblemBatch:
    """Blocks k0..k1-1 as one block-diagonal LP."""
    return batch_of_blocks(split, np.arange(k0, k1, dtype=np.int64))


def spans(starts: IntArray, blocks: IntArray) -> tuple[IntArray, IntArray]:
    """The indices of the ranges ``starts[k]:starts[k+1]`` of ``blocks`` (concatenated), and
    each one's position in ``blocks``."""
    lo, n = starts[blocks], np.diff(starts)[blocks]
    first = np.cumsum(n) - n  # where each block's span begins in the output
    idx = np.repeat(lo - first, n) + np.arange(int(n.sum()))
    return idx.astype(np.int64), np.repeat(np.arange(blocks.size), n).astype(np.int64)


def _rows_of(M: sparse.csr_array, rows: IntArray) -> tuple[IntArray, IntArray, FloatArray]:
    """The entries of the CSR rows ``rows`` (in that order): (row pointer, columns, values)."""
    ptr = M.indptr.astype(np.int64)
    pos, _ = spans(ptr, rows)
    n = ptr[rows + 1] - ptr[rows]
    return np.concatenate([[0], np.cumsum(n)]).astype(np.int64), M.indices[pos], M.data[pos]


def batch_of_blocks(split: Split, blocks: IntArray) -> SubproblemBatch:
    """Blocks ``blocks`` (any order) as one block-diagonal LP (CSR): each block's rows, its
    columns, then the batch's artificials, in the order of ``blocks``."""
    rows, row_block = spans(split.row_starts, blocks)
    cols, col_block = spans(split.col_starts, blocks)
    arts, art_block = spans(split.art_starts, blocks)
    nb = split.n_block_cols
    allcols = np.concatenate([cols, nb + arts])
    # a block's rows hold only its own columns and artificials, both contiguous ranges: the
    # batch's column of a split column is its offset in its block's range plus the block's
    # place in the batch
    ncol = np.diff(split.col_starts)[blocks]
    nart = np.diff(split.art_starts)[blocks]
    col_base = np.cumsum(ncol) - ncol
    art_base = int(ncol.sum()) + np.cumsum(nart) - nart
    ptr, gcol, vals = _rows_of(split.A, rows)
    blk = np.repeat(row_block, np.diff(ptr))  # the batch's block of each entry
    k = blocks[blk]
    local = np.where(
        gcol < nb,
        col_base[blk] + gcol - split.col_starts[k],
        art_base[blk] + gcol - nb - split.art_starts[k],
    )
    A = sparse.csr_array((vals, local, ptr), shape=(rows.size, allcols.size))
    gptr, gc, gv = _rows_of(split.G, rows)
    G = sparse.csr_array((gv, gc, gptr), shape=(rows.size, split.G.shape[1]))
    return SubproblemBatch(
        c=split.c[allcols],
        A=A,
        G=G,
        row_lower=split.row_lower[rows],
        row_upper=split.row_upper[rows],
        col_lower=split.col_lower[allcols],
        col_upper=split.col_upper[allcols],
        row_block=row_block,
        col_block=np.concatenate([col_block, art_block]),
        artificial=allcols >= nb,
        n_blocks=int(blocks.size),
    )


def batch_ranges(K: int, size: int, parts: int = 1) -> Iterator[tuple[int, int]]:
    """Consecutive block ranges of at most ``size`` blocks, as equal as they can be, their
    number a multiple of ``parts`` (the threads that share them) where K allows: 52 blocks in
    batches of 50 are 26 + 26, not 50 + 2, and on 2 threads 511 blocks are 12 batches, not 11."""
    n = -(-K // size) if K else 0
    n = min(-(-n // parts) * parts, K)
    bounds = np.linspace(0, K, n + 1).round().astype(np.int64) if n else np.zeros(1, np.int64)
    yield from zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True)
