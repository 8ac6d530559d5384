"""The decomposition's batches kept warm between rounds and solves, in this process.

``WarmBatch`` is one batch (``solver.subproblems.SubproblemBatch``) in its own ``LPHandle``.
Between rounds only the row bounds move (``L - G y``, ``U - G y``) and the duals' polyhedron
does not, so a basis that was optimal stays optimal wherever it stays primal feasible. Before
calling HiGHS at a new y, ``solve`` therefore moves the last basic solution along: the
nonbasic rows sit at their bounds, whose shift is ``-G (y' - y)``, the basic variables follow
by one solve with the basis HiGHS already holds factorised (``getBasisSolve``), and when the
result lies within every bound (to ``SAME_BASIS_TOL``) the batch's answer is that point with
the same duals: the same cut, the value ``c^T u``, no HiGHS run. A batch whose rows do not
move at all is answered as it was. Otherwise HiGHS runs as always (dual simplex from the
basis). The answer is the one a HiGHS run would give (a vertex of the same basis), which the
tests check.

``LocalPlacement`` (``solver.placement.Placement``, the ``threads`` backend) keeps the batches
of the last two solves by their ``placement.batch_key``, as ``solver.ray_batches.RayPlacement``
keeps them on actors: the next solve takes every held batch that still has enough of its
blocks (``placement.plan``), trimmed of the blocks that left, basis included, so after churn
only the new blocks' batches are built and cold.
"""

from __future__ import annotations

import hashlib
import itertools
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from solver.placement import batch_key, plan, trim, trim_basis
from solver.subproblems import BatchResult, BlockSource, SubproblemBatch, _bounds_at, _cuts, _handle

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Basis = tuple[IntArray, IntArray]
SAME_BASIS_TOL = 1e-9  # a moved basic solution this close to its bounds keeps its basis
GENERATIONS = 2  # solves whose batches are kept (a solve's sample and its full program)


class WarmBatch:
    """One batch in its own warm ``LPHandle``; ``solve(y)`` answers without HiGHS where the
    last basis stays optimal at y (module docstring)."""

    def __init__(self, batch: SubproblemBatch, basis: Basis | None = None) -> None:
        self.batch = batch
        self.handle = _handle(batch)
        if basis is not None:
            self.handle.set_basis(*basis)
        self.calls = 0  # HiGHS runs
        self.skipped = 0  # answers from the moved basic solution
        # the last HiGHS answer: its point y and row bounds, its result, the basic variables
        self._y: FloatArray | None = None
        self._lo: FloatArray | None = None
        self._hi: FloatArray | None = None
        self._res: BatchResult | None = None
        self._basic: IntArray | None = None
        self._A: Any = None

    def basis(self) -> Basis | None:
        return self.handle.basis()

    def set_basis(self, basis: Basis) -> None:
        self.handle.set_basis(*basis)
        self._res = None

    def solve(self, y: FloatArray) -> BatchResult:
        moved = self._moved(y)
        if isinstance(moved, BatchResult):
            self.skipped += 1
            return moved
        if moved is None:
            lo, hi = _bounds_at(self.batch, y)
        else:
            lo, hi = moved
        self.handle.set_row_bounds(lo, hi)
        res = _cuts(self.batch, self.handle.run(col_dual=False))
        self.calls += 1
        self._y, self._lo, self._hi, self._res, self._basic = y.copy(), lo, hi, res, None
        if res.status != "optimal":
            self._res = None
        return res

    def _moved(self, y: FloatArray) -> BatchResult | tuple[FloatArray, FloatArray] | None:
        """The last answer's basic solution moved to y, when its basis stays primal feasible
        there; else the row bounds at y (None: not computed). Not tried after a HiGHS run of
        more pivots than blocks: its basis was far from the point's, and seldom fits the next
        one (1000 drivers, cold: 8 of 349 such batches kept their basis)."""
        res, y0, lo0, hi0 = self._res, self._y, self._lo, self._hi
        if res is None or y0 is None or lo0 is None or hi0 is None:
            return None
        b = self.batch
        shift = -(b.G @ (y - y0))  # both bounds of every row move by this
        if not shift.any():
            return replace(res, iterations=0)
        lo, hi = lo0 + shift, hi0 + shift
        if res.iterations > b.n_blocks:
            return lo, hi
        if self._A is None:
            self._A = sparse.csr_array(b.A)
        if self._basic is None:
            status, basic = self.handle._h.getBasicVariables()  # noqa: SLF001 - its own handle
            if int(status) < 0:
                return None
            self._basic = np.asarray(basic, dtype=np.int64)
        basic = self._basic
        rhs = np.zeros(shift.size)
        nonbasic = np.ones(shift.size, dtype=bool)
        nonbasic[-1 - basic[basic < 0]] = False
        rhs[nonbasic] = shift[nonbasic]
        status, z = self.handle._h.getBasisSolve(rhs)  # noqa: SLF001
        if int(status) < 0:
            return lo, hi
        x = res.u.copy()
        cols = basic >= 0
        x[basic[cols]] += np.asarray(z)[cols]
        tol = SAME_BASIS_TOL
        if np.any(x < b.col_lower - tol) or np.any(x > b.col_upper + tol):
            return lo, hi
        act = self._A @ x
        if np.any(act < lo - tol) or np.any(act > hi + tol):
            return lo, hi
        B = b.n_blocks
        q = np.bincount(b.col_block, weights=b.c * x, minlength=B).astype(np.float64)
        art = np.where(b.artificial, x, 0.0)
        infeas = np.bincount(b.col_block, weights=art, minlength=B).astype(np.float64)
        return BatchResult("optimal", q, res.g, infeas, x, 0, None)


class HeldBatches:
    """One solve's batches (``solver.placement.Batches``): ``WarmBatch`` es solved on
    ``width`` threads of ``threads``, each taking the next batch not yet taken (results in
    batch order whatever the pool)."""

    def __init__(
        self,
        warm: list[WarmBatch],
        threads: ThreadPoolExecutor | None = None,
        width: int = 2,
        fresh: list[bool] | None = None,
    ) -> None:
        self.warm = warm
        self.batches = [w.batch for w in warm]
        self._threads = threads
        self._width = width if threads is not None else 1
        # which batches were not held before (a kept basis may start them)
        self._fresh = [True] * len(warm) if fresh is None else fresh
        self._calls0 = sum(w.calls for w in warm)
        self._skipped0 = sum(w.skipped for w in warm)

    @property
    def calls(self) -> int:
        """HiGHS runs of this solve's batches."""
        return sum(w.calls for w in self.warm) - self._calls0

    @property
    def skipped(self) -> int:
        """Batch answers of this solve without HiGHS (the basis stayed optimal)."""
        return sum(w.skipped for w in self.warm) - self._skipped0

    def wants_basis(self, i: int) -> bool:
        """Whether batch i is new (a held batch's own basis is at least as warm)."""
        return self._fresh[i]

    def set_basis(self, i: int, basis: Basis) -> None:
        if self._fresh[i]:
            self.warm[i].set_basis(basis)

    def basis(self, i: int) -> Basis | None:
        return self.warm[i].basis()

    def solve(self, y: FloatArray) -> list[BatchResult]:
        out: list[BatchResult | None] = [None] * len(self.warm)
        turn = itertools.count()  # the next batch to take (next() is atomic under the GIL)

        def work() -> None:
            while (i := next(turn)) < len(out):
                out[i] = self.warm[i].solve(y)

        n = min(self._width, len(out))
        if self._threads is None or n < 2:
            work()
        else:
            for f in [self._threads.submit(work) for _ in range(n)]:
                f.result()
        return [r for r in out if r is not None]


class LocalPlacement:
    """Batches kept in this process between solves (``solver.placement.Placement``)."""

    name = "threads"
    nodes = 1

    def __init__(self, threads: ThreadPoolExecutor | None, width: int) -> None:
        self._threads = threads
        self._width = max(width, 1)
        self.cpus = float(self._width)
        self.held: dict[bytes, WarmBatch] = {}
        self.members: dict[bytes, tuple[bytes, ...]] = {}  # batch key -> blocks' fingerprints
        self.generations: deque[set[bytes]] = deque(maxlen=GENERATIONS)
        self.penalty: float | None = None

    def backend(self, source: BlockSource, size: int) -> tuple[HeldBatches, list[list[int]]]:
        penalty = source.penalty
        if penalty != self.penalty:  # the held batches priced their artificials otherwise
            self.held, self.members = {}, {}
            self.penalty = penalty
        fps = source.fingerprints
        warm: list[WarmBatch | None] = []
        fresh: list[bool] = []
        keys: list[bytes] = []
        groups: list[list[int]] = []
        build: list[int] = []  # the batches to build, from the program's blocks
        taken: set[bytes] = set()
        for pl in plan(self.members, fps, size):
            wb: WarmBatch | None
            if pl.held is not None and pl.kept is not None and pl.kept.all():
                key, wb, new = pl.held, self.held[pl.held], False
            elif pl.held is not None and pl.kept is not None:
                old = self.held[pl.held]
                basis = old.basis()
                cut = trim(old.batch, pl.kept)
                kept_basis = trim_basis(old.batch, pl.kept, basis) if basis is not None else None
                key, new = self._unique(batch_key(fps, pl.blocks, penalty), taken), False
                wb = WarmBatch(cut, kept_basis)
            else:
                key = self._unique(batch_key(fps, pl.blocks, penalty), taken)
                wb = self.held.get(key)
                new = wb is None
                if wb is None:
                    build.append(len(warm))
            warm.append(wb)
            fresh.append(new)
            keys.append(key)
            taken.add(key)
            groups.append(pl.blocks)
        for i, batch in zip(build, source.batches([groups[i] for i in build]), strict=True):
            warm[i] = WarmBatch(batch)
        made = [w for w in warm if w is not None]
        for key, wb, g in zip(keys, made, groups, strict=True):
            self.held[key] = wb
            self.members[key] = tuple(fps[k] for k in g)
        self._forget(set(keys))
        return HeldBatches(made, self._threads, self._width, fresh), groups

    @staticmethod
    def _unique(key: bytes, taken: set[bytes]) -> bytes:
        """``key``, or a key derived from it when this solve has a batch of that name already
        (blocks of one fingerprint twice, unmerged copies): a batch is solved by one thread."""
        while key in taken:
            key = hashlib.sha1(key).digest()
        return key

    def _forget(self, keys: set[bytes]) -> None:
        """Drop the batches of neither this solve nor the one before."""
        self.generations.append(keys)
        live = set().union(*self.generations)
        for key in [k for k in self.held if k not in live]:
            del self.held[key], self.members[key]
