"""The subproblems' bases kept between solves of ``solver.decompose``, per block *structure*.

A block's structure key (its policy and the options, not P: ``subproblems.structure_keys``)
fixes the shape of its subproblem; the basis it ended with last time is a good start for the
next solve's block of the same structure even when P moved (then its cuts are void, the basis
is not). ``put`` starts each batch from its blocks' kept bases (a new block: columns at a
bound, rows basic); ``take`` keeps the bases a solve ended with.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from solver.placement import Batches
from solver.subproblems import Split

IntArray = NDArray[np.int64]
Basis = tuple[IntArray, IntArray]  # (column statuses, row statuses), HiGHS's codes


class BasisBook:
    """Bases per structure key (column and row statuses of that block's subproblem)."""

    def __init__(self) -> None:
        self.bases: dict[bytes, Basis] = {}

    def copy(self) -> BasisBook:
        """A book with the same bases (the statuses are not changed in place: shared)."""
        out = BasisBook()
        out.bases = dict(self.bases)
        return out

    def update(self, other: BasisBook) -> None:
        """Take ``other``'s bases, replacing this book's of the same structures."""
        self.bases.update(other.bases)

    def put(self, backend: Batches, split: Split, groups: list[Sequence[int]]) -> int:
        """Start each batch from the bases its blocks' structures ended with last time;
        returns how many blocks had one."""
        if not self.bases:
            return 0
        found = 0
        for i, group in enumerate(groups):
            b = backend.batches[i]
            cols = np.where(np.isfinite(b.col_lower), 0, np.where(np.isfinite(b.col_upper), 2, 3))
            rows = np.ones(b.row_block.size, dtype=np.int64)
            col_pos = positions(b.col_block, len(group))
            row_pos = positions(b.row_block, len(group))
            here = 0
            for j, k in enumerate(group):
                got = self.bases.get(split.structure[k])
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

    def take(self, backend: Batches, split: Split, groups: list[Sequence[int]]) -> None:
        """Keep the bases the batches ended with, by their blocks' structure keys (and drop
        those of structures this program no longer has)."""
        keys = set(split.structure)
        self.bases = {k: v for k, v in self.bases.items() if k in keys}
        for i, group in enumerate(groups):
            basis = backend.basis(i)
            if basis is None:
                continue
            b = backend.batches[i]
            col_pos = positions(b.col_block, len(group))
            row_pos = positions(b.row_block, len(group))
            for j, k in enumerate(group):
                self.bases[split.structure[k]] = (
                    basis[0][col_pos[j]].copy(),
                    basis[1][row_pos[j]].copy(),
                )


def positions(block: IntArray, B: int) -> list[IntArray]:
    """Per block 0..B-1, the positions where ``block`` equals it (in order)."""
    order = np.argsort(block, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(block, minlength=B))])
    return [order[bounds[k] : bounds[k + 1]] for k in range(B)]
