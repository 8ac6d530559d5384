"""Where every variable and constraint of the joint program lives: named column and row slices.

The program has K agent *blocks* (agents with identical behaviour may share one block, see
``solver.detector``). Block k visits h_k states; its visited (block, state) pairs are the
*entries* e = 0..E-1, ordered by block, then state. Columns, in this order:

====== ============ =====================================================================
family size         meaning
====== ============ =====================================================================
R0     n            the representative reward R_0
beta   n            the optimality margin beta_s (fixed by its bounds when beta_mode="fixed")
V      K * n        V_k, the value function of block k (every state: P^pi V reaches all)
R      E            R_k on the states block k visited (all n states in the full form)
z      E or K       distance bounds |R_0 - R_k| <= z: one per entry (L1) or per block (L-inf)
x      K            the outlier indicator x_k (binary in the MILP, [0, 1] in the relaxation)
slack  K            the elastic margin slack of block k (fixed to 0 when not elastic)
c      m or 0       shared action costs c_a (only with ``action_cost``; c of the null action 0)
W      n or 0       an upper bound of R_0's optimal value (only with ``dwell_weight``)
====== ============ =====================================================================

Every family is a contiguous slice; ``starts(family)`` gives, per block, where the block's
part of a family begins, which is what the warm start uses to carry a basis between programs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

COLUMN_FAMILIES: tuple[str, ...] = ("R0", "beta", "V", "R", "z", "x", "slack", "c", "W")
ROW_FAMILIES: tuple[str, ...] = ("bellman", "optimality", "distance_pair", "distance_sum")
SHARED_FAMILIES: frozenset[str] = frozenset({"R0", "beta", "c", "W"})
SHARED_ROW_FAMILIES: frozenset[str] = frozenset({"dwelling"})  # rows of no block


@dataclass(frozen=True)
class Entries:
    """The visited (block, state) pairs. ``block``, ``state``: (E,) int; ``counts``: (K,) h_k."""

    block: IntArray
    state: IntArray
    counts: IntArray

    @classmethod
    def from_visited(cls, visited: BoolArray) -> Entries:
        """Entries of a (K, n) visited mask, row-major (block, then state)."""
        block, state = np.nonzero(visited)
        counts = visited.sum(axis=1).astype(np.int64)
        return cls(block.astype(np.int64), state.astype(np.int64), counts)

    @property
    def size(self) -> int:
        return int(self.block.size)

    @property
    def starts(self) -> IntArray:
        """(K + 1,) offsets: block k owns entries starts[k]..starts[k+1]."""
        return np.concatenate([[0], np.cumsum(self.counts)]).astype(np.int64)


@dataclass(frozen=True)
class VariableLayout:
    """Column slices of the joint program (see the module docstring for the order)."""

    n: int
    K: int
    entries: Entries
    z_per_entry: bool  # True for the L1 distance, False for L-infinity
    n_costs: int = 0  # m with action costs, else 0
    n_dwell: int = 0  # n with the majority-dwelling term, else 0

    def _sizes(self) -> dict[str, int]:
        E = self.entries.size
        return {
            "R0": self.n,
            "beta": self.n,
            "V": self.K * self.n,
            "R": E,
            "z": E if self.z_per_entry else self.K,
            "x": self.K,
            "slack": self.K,
            "c": self.n_costs,
            "W": self.n_dwell,
        }

    def slice(self, family: str) -> slice:
        """The column slice of one family."""
        start = 0
        for name, size in self._sizes().items():
            if name == family:
                return slice(start, start + size)
            start += size
        raise KeyError(family)

    def start(self, family: str) -> int:
        """First column of a family."""
        return int(self.slice(family).start)

    @property
    def n_cols(self) -> int:
        return sum(self._sizes().values())

    def V_col(self, block: IntArray, state: IntArray) -> IntArray:
        """Column of V_k(s) for arrays of blocks and states."""
        cols: IntArray = self.start("V") + np.asarray(block) * self.n + np.asarray(state)
        return cols

    def R_col(self) -> IntArray:
        """(E,) column of R_k(s) of every entry."""
        return self.start("R") + np.arange(self.entries.size, dtype=np.int64)

    def z_col(self) -> IntArray:
        """(E,) column of the z bounding each entry's |R_0(s) - R_k(s)|."""
        if self.z_per_entry:
            return self.start("z") + np.arange(self.entries.size, dtype=np.int64)
        return self.start("z") + self.entries.block

    def block_col(self, family: str) -> IntArray:
        """(K,) column of a one-per-block family ("x" or "slack")."""
        return self.start(family) + np.arange(self.K, dtype=np.int64)

    def starts(self, family: str) -> IntArray:
        """(K + 1,) offsets of each block's columns within a per-block family."""
        base = self.start(family)
        if family == "V":
            return base + self.n * np.arange(self.K + 1, dtype=np.int64)
        if family == "R" or (family == "z" and self.z_per_entry):
            return base + self.entries.starts
        if family in ("z", "x", "slack"):
            return base + np.arange(self.K + 1, dtype=np.int64)
        raise KeyError(f"{family} is not a per-block family")


@dataclass(frozen=True)
class RowLayout:
    """Row slices of the joint program: each family's per-block offsets, (K + 1,) each, or
    (start, stop) for a family of no block (``SHARED_ROW_FAMILIES``)."""

    starts: dict[str, IntArray]

    @property
    def n_rows(self) -> int:
        return int(sum(int(s[-1] - s[0]) for s in self.starts.values()))

    def slice(self, family: str) -> slice:
        s = self.starts[family]
        return slice(int(s[0]), int(s[-1]))
