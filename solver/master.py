"""The Benders master of ``solver.decompose``: the cut pool kept across solves and the master LP.

The master is min c_y^T y + sum_j t_j theta_j over the program's shared rows (the dwelling
rows) and the cuts theta_j >= a + g^T y, one epigraph column theta_j per distinct block
fingerprint j (t_j: that fingerprint's share of the weight). It is one ``LPHandle``: the cut
rows added within a solve enter basic, so each master solve hot-starts from the last.

The master outlives a solve (``Master.refit``): when the next program has the same shared
rows (P held), its fingerprints' columns and cuts stay, with their basis; the columns of
fingerprints that left are deleted with their cuts, new ones added, the costs and y's bounds
changed. Every cut carries an id (``CutPool.ids``), so the master's rows follow the pool's
pruning whatever order the pool keeps them in.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from solver.highs import LPHandle, LPSolution
from solver.program import LinearProgram
from solver.subproblems import Index

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
_IDS = itertools.count()  # cut ids, unique in the process


@dataclass
class CutPool:
    """Cuts theta >= a + g^T y per block fingerprint, per unit weight; valid while the
    fingerprint (the block's subproblem as a function of y) is the same. Each cut has an id."""

    a: dict[bytes, list[float]] = field(default_factory=dict)
    g: dict[bytes, list[FloatArray]] = field(default_factory=dict)
    ids: dict[bytes, list[int]] = field(default_factory=dict)

    def add(self, key: bytes, a: float, g: FloatArray) -> int:
        """Add a cut; returns its id."""
        cid = next(_IDS)
        self.a.setdefault(key, []).append(a)
        self.g.setdefault(key, []).append(g)
        self.ids.setdefault(key, []).append(cid)
        return cid

    def subset(self, keys: set[bytes]) -> CutPool:
        """A new pool with copies of the cut lists of the fingerprints in ``keys``."""
        have = [k for k in self.a if k in keys]
        return CutPool(
            {k: list(self.a[k]) for k in have},
            {k: list(self.g[k]) for k in have},
            {k: list(self.ids[k]) for k in have},
        )

    def update(self, other: CutPool) -> None:
        """Take ``other``'s cut lists, replacing this pool's of the same fingerprints."""
        self.a.update(other.a)
        self.g.update(other.g)
        self.ids.update(other.ids)

    def keep(self, keys: set[bytes], active: dict[bytes, list[int]]) -> None:
        """Keep only the fingerprints in ``keys`` and, of each, the cuts listed in ``active``
        (positions in its list)."""
        for key in list(self.a):
            if key not in keys:
                del self.a[key], self.g[key], self.ids[key]
            elif key in active:
                idx = active[key]
                self.a[key] = [self.a[key][i] for i in idx]
                self.g[key] = [self.g[key][i] for i in idx]
                self.ids[key] = [self.ids[key][i] for i in idx]

    def __len__(self) -> int:
        return sum(len(v) for v in self.a.values())


class Master:
    """min c_y^T y + sum_j t_j theta_j over the shared rows and the cuts (an ``LPHandle``);
    ``keys``: the fingerprint of each theta column, in column order."""

    def __init__(
        self, lp: LinearProgram, split: Index, keys: list[bytes], theta_cost: FloatArray
    ) -> None:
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
        self._shared = (split.master_A.copy(), split.master_lower.copy(), split.master_upper.copy())
        self.keys = list(keys)
        self.c_y = lp.c[split.shared]
        self.y_lower = lp.col_lower[split.shared].copy()
        self.y_upper = lp.col_upper[split.shared].copy()
        self.theta_cost = theta_cost
        self.cut_of_row: list[tuple[int, int]] = []  # (theta j, cut id)

    def refit(
        self, lp: LinearProgram, split: Index, keys: list[bytes], theta_cost: FloatArray
    ) -> bool:
        """Make this the master of the next program, keeping the columns and cuts of the
        fingerprints it keeps; False (nothing changed) when its shared rows differ."""
        A, lo, hi = self._shared
        if (
            split.shared.size != self.ns
            or split.master_A.shape != A.shape
            or (split.master_A != A).nnz
            or not np.array_equal(split.master_lower, lo)
            or not np.array_equal(split.master_upper, hi)
        ):
            return False
        where = {k: j for j, k in enumerate(keys)}
        stay = np.array([k in where for k in self.keys], dtype=bool)
        drop_rows = [r for r, (j, _) in enumerate(self.cut_of_row) if not stay[j]]
        if drop_rows:
            self.h.delete_rows(self.n_shared_rows + np.asarray(drop_rows, dtype=np.int64))
        if not stay.all():
            self.h.delete_cols(self.ns + np.flatnonzero(~stay))
        new_j = np.cumsum(stay) - 1
        self.cut_of_row = [(int(new_j[j]), c) for j, c in self.cut_of_row if stay[j]]
        kept = [k for k, s in zip(self.keys, stay, strict=True) if s]
        added = [k for k in keys if k not in set(kept)]
        self.keys = kept + added
        if added:
            self.h.add_cols(np.zeros(len(added)), np.zeros(len(added)), np.full(len(added), np.inf))
        self.J = len(self.keys)
        order = np.array([where[k] for k in self.keys], dtype=np.int64)
        self.theta_cost = theta_cost[order]
        self.c_y = lp.c[split.shared]
        self.y_lower = lp.col_lower[split.shared].copy()
        self.y_upper = lp.col_upper[split.shared].copy()
        self.h.set_costs(np.arange(self.ns + self.J), np.concatenate([self.c_y, self.theta_cost]))
        self.clear_box()
        return True

    def add_cuts(self, j: IntArray, a: FloatArray, g: FloatArray, ids: list[int]) -> None:
        """Rows theta_j - g^T y >= a (``ids``: the cuts' ids in the pool)."""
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
        self.cut_of_row.extend(zip(j.tolist(), ids, strict=True))

    def sync(self, pool: CutPool) -> int:
        """Hold exactly the pool's cuts of this master's fingerprints: the rows of cuts the
        pool no longer has are deleted, its cuts not yet here added; how many were added."""
        live = {c for k in self.keys for c in pool.ids.get(k, [])}
        drop = [r for r, (_, c) in enumerate(self.cut_of_row) if c not in live]
        if drop:
            self.h.delete_rows(self.n_shared_rows + np.asarray(drop, dtype=np.int64))
            gone = set(drop)
            self.cut_of_row = [x for r, x in enumerate(self.cut_of_row) if r not in gone]
        have = {c for _, c in self.cut_of_row}
        js: list[int] = []
        ids: list[int] = []
        a: list[float] = []
        g: list[FloatArray] = []
        for j, key in enumerate(self.keys):
            for cid, aa, gg in zip(
                pool.ids.get(key, []), pool.a.get(key, []), pool.g.get(key, []), strict=True
            ):
                if cid not in have:
                    js.append(j)
                    ids.append(cid)
                    a.append(aa)
                    g.append(gg)
        if js:
            self.add_cuts(np.array(js, dtype=np.int64), np.array(a), np.stack(g), ids)
        return len(js)

    def set_box(self, lower: FloatArray, upper: FloatArray) -> None:
        """Bound y to [lower, upper] (within its own bounds): the trust region."""
        self.h.set_col_bounds(np.arange(self.ns), lower, upper)

    def clear_box(self) -> None:
        """y within its own bounds again."""
        self.set_box(self.y_lower, self.y_upper)

    def run(self, time_limit_s: float) -> LPSolution:
        return self.h.run(time_limit_s)


def shared_feasible(split: Index, y: FloatArray, tol: float = 1e-9) -> bool:
    """Whether y satisfies the shared rows (to ``tol``): an upper bound needs it."""
    if split.master_A.shape[0] == 0:
        return True
    act = split.master_A @ y
    return bool(np.all(act >= split.master_lower - tol) and np.all(act <= split.master_upper + tol))
