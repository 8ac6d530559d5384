"""The Benders master of ``solver.decompose``: the cut pool kept across solves and the master LP.

The master is min c_y^T y + sum_j t_j theta_j over the program's shared rows (the dwelling
rows) and the cuts theta_j >= a + g^T y, one epigraph column theta_j per distinct block
fingerprint j (t_j: that fingerprint's share of the weight). It is one ``LPHandle``: the cut
rows added within a solve enter basic, so each master solve hot-starts from the last.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from solver.highs import LPHandle, LPSolution
from solver.program import LinearProgram
from solver.subproblems import Split

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass
class CutPool:
    """Cuts theta >= a + g^T y per block fingerprint, per unit weight; valid while the
    fingerprint (the block's subproblem as a function of y) is the same."""

    a: dict[bytes, list[float]] = field(default_factory=dict)
    g: dict[bytes, list[FloatArray]] = field(default_factory=dict)

    def add(self, key: bytes, a: float, g: FloatArray) -> None:
        self.a.setdefault(key, []).append(a)
        self.g.setdefault(key, []).append(g)

    def subset(self, keys: set[bytes]) -> CutPool:
        """A new pool with copies of the cut lists of the fingerprints in ``keys``."""
        have = [k for k in self.a if k in keys]
        return CutPool({k: list(self.a[k]) for k in have}, {k: list(self.g[k]) for k in have})

    def update(self, other: CutPool) -> None:
        """Take ``other``'s cut lists, replacing this pool's of the same fingerprints."""
        self.a.update(other.a)
        self.g.update(other.g)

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


class Master:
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
        self.y_lower = lp.col_lower[split.shared].copy()
        self.y_upper = lp.col_upper[split.shared].copy()
        self.theta_cost = theta_cost
        self.cut_of_row: list[tuple[int, int]] = []  # (theta j, index in the pool's list)

    def add_cuts(self, j: IntArray, a: FloatArray, g: FloatArray, index: list[int]) -> None:
        """Rows theta_j - g^T y >= a."""
        k = j.size
        if k == 0:
            return
        rows = sparse.hstack(
            [
                sparse.csr_array(-g),
                sparse.csr_array((np.ones(k), (np.arange(k), j)), shape=(k, self.J)),
            ],
            format="csr",
        )
        self.h.add_rows(a, np.full(k, np.inf), sparse.csr_array(rows))
        self.cut_of_row.extend(zip(j.tolist(), index, strict=True))

    def add_pool(self, pool: CutPool, keys: list[bytes]) -> int:
        """Put the pool's cuts of the fingerprints ``keys`` (theta j = position) in; how many."""
        js: list[int] = []
        idx: list[int] = []
        a: list[float] = []
        g: list[FloatArray] = []
        for j, key in enumerate(keys):
            got = pool.a.get(key, [])
            js.extend([j] * len(got))
            idx.extend(range(len(got)))
            a.extend(got)
            g.extend(pool.g.get(key, []))
        if js:
            self.add_cuts(np.array(js, dtype=np.int64), np.array(a), np.stack(g), idx)
        return len(js)

    def set_box(self, lower: FloatArray, upper: FloatArray) -> None:
        """Bound y to [lower, upper] (within its own bounds): the trust region."""
        self.h.set_col_bounds(np.arange(self.ns), lower, upper)

    def clear_box(self) -> None:
        """y within its own bounds again."""
        self.set_box(self.y_lower, self.y_upper)

    def run(self, time_limit_s: float) -> LPSolution:
        return self.h.run(time_limit_s)


def shared_feasible(split: Split, y: FloatArray, tol: float = 1e-9) -> bool:
    """Whether y satisfies the shared rows (to ``tol``): an upper bound needs it."""
    if split.master_A.shape[0] == 0:
        return True
    act = split.master_A @ y
    return bool(np.all(act >= split.master_lower - tol) and np.all(act <= split.master_upper + tol))
