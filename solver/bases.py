"""The subproblems' bases kept between solves of ``solver.decompose``, per block *structure*.

A block's structure key (its policy and the options, not P: ``subproblems.structure_keys``)
fixes the shape of its subproblem; the basis it ended with last time is a good start for the
next solve's block of the same structure even when P moved (then its cuts are void, the basis
is not). ``take`` remembers where a solve's bases are (its batches, which keep them); ``put``
starts each new batch from its blocks' bases (a new block: columns at a bound, rows basic),
reading them from the batches only then: a solve whose batches are all held reads none.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from solver.placement import Batches
from solver.subproblems import Index

IntArray = NDArray[np.int64]
Basis = tuple[IntArray, IntArray]  # (column statuses, row statuses), HiGHS's codes


class _Source:
    """A solve's batches and where each structure key's block sits in them."""

    def __init__(self, backend: Batches, split: Index, groups: list[Sequence[int]]) -> None:
        self.backend = backend
        self.where: dict[bytes, tuple[int, int]] = {}
        for i, group in enumerate(groups):
            for j, k in enumerate(group):
                self.where.setdefault(split.structure[k], (i, j))
        self._bases: dict[int, Basis | None] = {}
        self._pos: dict[int, tuple[list[IntArray], list[IntArray]]] = {}

    def get(self, key: bytes) -> Basis | None:
        at = self.where.get(key)
        if at is None:
            return None
        i, j = at
        if i not in self._bases:
            self._bases[i] = self.backend.basis(i)
            b = self.backend.batches[i]
            self._pos[i] = (positions(b.col_block, b.n_blocks), positions(b.row_block, b.n_blocks))
        basis = self._bases[i]
        if basis is None:
            return None
        cols, rows = self._pos[i]
        return basis[0][cols[j]].copy(), basis[1][rows[j]].copy()


class BasisBook:
    """Bases per structure key (column and row statuses of that block's subproblem)."""

    def __init__(self) -> None:
        self.bases: dict[bytes, Basis] = {}  # read from a source, or given
        self._sources: list[_Source] = []  # newest first

    def copy(self) -> BasisBook:
        """A book with the same bases (the statuses are not changed in place: shared)."""
        out = BasisBook()
        out.bases = dict(self.bases)
        out._sources = list(self._sources)
        return out

    def update(self, other: BasisBook) -> None:
        """Take ``other``'s bases, before this book's of the same structures."""
        self.bases.update(other.bases)
        self._sources = other._sources + [s for s in self._sources if s not in other._sources]

    def get(self, key: bytes) -> Basis | None:
        got = self.bases.get(key)
        if got is not None:
            return got
        for src in self._sources:
            got = src.get(key)
            if got is not None:
                self.bases[key] = got
                return got
        return None

    def put(self, backend: Batches, split: Index, groups: list[Sequence[int]]) -> int:
        """Start each new batch from the bases its blocks' structures ended with last time;
        returns how many blocks had one."""
        if not self.bases and not self._sources:
            return 0
        wants = getattr(backend, "wants_basis", None)
        found = 0
        for i, group in enumerate(groups):
            if wants is not None and not wants(i):
                continue
            b = backend.batches[i]
            cols = np.where(np.isfinite(b.col_lower), 0, np.where(np.isfinite(b.col_upper), 2, 3))
            rows = np.ones(b.row_block.size, dtype=np.int64)
            col_pos = positions(b.col_block, len(group))
            row_pos = positions(b.row_block, len(group))
            here = 0
            for j, k in enumerate(group):
                got = self.get(split.structure[k])
                if got is None or got[0].size != col_pos[j].size:
                    continue
                if got[1].size != row_pos[j].size:
                    continue
                cols[col_pos[j]], rows[row_pos[j]] = got
                here += 1
            if here:
                backend.set_basis(i, (cols.astype(np.int64), rows))
            found += here
        return found

    def take(self, backend: Batches, split: Index, groups: list[Sequence[int]]) -> None:
        """Remember the bases the batches of this solve end with (read when asked for), in
        place of every earlier solve's."""
        self.bases = {}
        self._sources = [_Source(backend, split, groups)]


def positions(block: IntArray, B: int) -> list[IntArray]:
    """Per block 0..B-1, the positions where ``block`` equals it (in order)."""
    order = np.argsort(block, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(block, minlength=B))])
    return [order[bounds[k] : bounds[k + 1]] for k in range(B)]
