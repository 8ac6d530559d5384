"""HiGHS backend: the only module that imports highspy (imported lazily, inside functions).

``HighsSession.solve`` passes a ``LinearProgram`` with the raw-array ``passModel`` overload,
runs it under a time budget and returns the primal values with a ``SolveInfo``. A session
created with ``warm=True`` keeps its ``Highs`` object and the last basis; the next solve maps
that basis onto the new program by agent-block key (carried-over blocks keep their column and
row statuses, new columns are nonbasic at a bound, new rows basic; see ``map_basis``), puts it
back with ``setBasis`` and runs dual simplex from it, falling back to a cold solve when the
warm one does not reach a usable solution.

``LPHandle`` keeps one LP in a ``Highs`` object for the decomposition (``solver.decompose``):
row bounds change or rows are added between runs, and dual simplex hot-starts from the basis
the object holds.

Facts this relies on (``shared/notes/highs.md``): ``passModel`` discards any basis; a basis
whose dimensions changed must be marked alien; interior point has no warm start, but leaves a
basis after crossover; ``time_limit`` is cumulative per object; the ``threads`` option is
process-global, so it is never touched here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver.layout import COLUMN_FAMILIES, SHARED_FAMILIES, SHARED_ROW_FAMILIES
from solver.program import LinearProgram
from solver.result import SolveInfo

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SOLVERS: tuple[str, ...] = ("auto", "simplex", "ipm")
WARM_CAP = 3.0  # a warm re-solve may take this many times the last cold solve
_LOWER, _BASIC, _UPPER, _ZERO = 0, 1, 2, 3  # HighsBasisStatus values

_STATUS = {
    "kOptimal": "optimal",
    "kTimeLimit": "time_limit",
    "kIterationLimit": "iteration_limit",
    "kInfeasible": "infeasible",
    "kUnbounded": "unbounded",
    "kUnboundedOrInfeasible": "infeasible_or_unbounded",
}


def _new_highs() -> Any:
    """A silent Highs object. The raw ``_Highs`` core prints no banner on construction (the
    ``highspy.Highs`` wrapper does, to stdout, before any option can be set)."""
    import highspy

    cls = getattr(highspy, "_Highs", highspy.Highs)
    h = cls()
    h.setOptionValue("output_flag", False)
    return h


def _pass_model(h: Any, lp: LinearProgram) -> None:
    A = lp.A
    n_row, n_col = A.shape
    status = h.passModel(
        n_col,
        n_row,
        int(A.nnz),
        1,  # MatrixFormat.kColwise
        1,  # ObjSense.kMinimize
        0.0,
        lp.c,
        lp.col_lower,
        lp.col_upper,
        lp.row_lower,
        lp.row_upper,
        A.indptr.astype(np.int32),
        A.indices.astype(np.int32),
        A.data.astype(np.float64),
        lp.integrality.astype(np.int32),  # never empty: zeros when continuous
    )
    if int(status) < 0:
        raise ValueError(f"HiGHS rejected the model (passModel status {status})")


def _set_algorithm(h: Any, lp: LinearProgram, solver: str, warm: bool) -> str:
    if lp.is_mip:
        h.setOptionValue("solver", "choose")
        return "mip"
    algo = solver
    if solver == "auto":
        # a carried-over basis only helps simplex; cold, interior point is far faster on this
        # program (200 synthetic agents: 7.0 s, dual simplex over 30 s; docs/solver.md, "Speed")
        algo = "simplex" if warm else "ipm"
    h.setOptionValue("solver", algo)
    if algo == "ipm":
        h.setOptionValue("run_crossover", "on")  # a vertex solution, and a basis to warm from
    return algo


def _iterations(info: Any) -> int:
    counts = (
        info.simplex_iteration_count,
        info.ipm_iteration_count,
        info.crossover_iteration_count,
    )
    return int(sum(max(int(c), 0) for c in counts))


def _run(h: Any, lp: LinearProgram, time_limit_s: float) -> tuple[str, FloatArray | None, Any]:
    h.setOptionValue("time_limit", float(h.getRunTime()) + float(time_limit_s))
    h.run()
    name = str(h.getModelStatus()).rsplit(".", 1)[-1]
    status = _STATUS.get(name, "error")
    info = h.getInfo()
    usable = status == "optimal" or int(info.primal_solution_status) == 2  # feasible point
    values = np.asarray(h.getSolution().col_value, dtype=np.float64) if usable else None
    if values is not None and values.size != lp.A.shape[1]:
        values = None
    return status, values, info


class HighsSession:
    """Solves joint programs; with ``warm=True`` successive solves reuse the last basis."""

    def __init__(self, *, warm: bool = False) -> None:
        self.warm = warm
        self._h: Any = None
        self._prev: LinearProgram | None = None
        self._basis: tuple[IntArray, IntArray] | None = None
        self._cold_seconds: float | None = None  # run time of the last cold solve

    def solve(
        self, lp: LinearProgram, *, solver: str = "auto", time_limit_s: float = 60.0, agents: int
    ) -> tuple[FloatArray | None, SolveInfo]:
        """Solve ``lp``; returns the column values (None when unusable) and the SolveInfo."""
        if solver not in SOLVERS:
            raise ValueError(f"solver: must be one of {SOLVERS}, got {solver!r}")
        if self._h is None or not self.warm:
            self._h = _new_highs()
        h = self._h
        t0 = time.perf_counter()
        _pass_model(h, lp)
        warm = False
        if self.warm and self._basis is not None and _compatible(self._prev, lp):
            assert self._prev is not None
            warm = _set_mapped_basis(h, self._prev, self._basis, lp)
        algo = _set_algorithm(h, lp, solver, warm)
        budget = time_limit_s
        if warm and self._cold_seconds is not None:
            # a pathological warm start is stopped at WARM_CAP times the last cold solve. Not
            # at 1x: the first re-solve from an interior-point basis is often slower than cold,
            # but the simplex basis it leaves makes the later ones faster (measured at 500
            # agents, 1 % replaced per step: 17, 11, 11, 7 s warm vs about 10 s cold each)
            budget = min(time_limit_s, max(1.0, WARM_CAP * self._cold_seconds))
        status, values, info = _run(h, lp, budget)
        spent = _iterations(info)
        if warm and status != "optimal":  # the warm start failed: solve cold
            _pass_model(h, lp)
            warm = False
            algo = _set_algorithm(h, lp, solver, False)
            t_cold = time.perf_counter()
            remaining = max(time_limit_s - (t_cold - t0), 0.1 * time_limit_s)
            status, values, info = _run(h, lp, remaining)
            cold_seconds = time.perf_counter() - t_cold
        else:
            spent, cold_seconds = 0, time.perf_counter() - t0
        seconds = time.perf_counter() - t0
        if not warm and not lp.is_mip and status == "optimal":
            self._cold_seconds = cold_seconds
        if self.warm and not lp.is_mip and status == "optimal":
            self._prev, self._basis = lp, _get_basis(h, lp)
        mip_gap = float(info.mip_gap) if lp.is_mip and values is not None else None
        objective = float(info.objective_function_value) if values is not None else None
        result = SolveInfo(
            status=status,
            seconds=seconds,
            iterations=_iterations(info) + spent,
            warm_start=warm,
            method="milp" if lp.is_mip else "lp",
            agents=agents,
            objective=objective,
            mip_gap=mip_gap,
            solver=algo,
            **lp.size(),
        )
        return values, result


def _compatible(old: LinearProgram | None, new: LinearProgram) -> bool:
    """A basis carries over between two LPs of the same shape of model and the same form."""
    if old is None or new.is_mip:
        return False
    a, b = old.options, new.options
    return (
        old.layout.n == new.layout.n
        and old.P.shape == new.P.shape
        and (a.form, a.distance, a.beta_mode, a.elastic, a.action_cost)
        == (b.form, b.distance, b.beta_mode, b.elastic, b.action_cost)
    )


def _get_basis(h: Any, lp: LinearProgram) -> tuple[IntArray, IntArray] | None:
    basis = h.getBasis()
    if not basis.valid:
        return None
    cols = np.fromiter((int(s) for s in basis.col_status), dtype=np.int64)
    rows = np.fromiter((int(s) for s in basis.row_status), dtype=np.int64)
    if cols.size != lp.A.shape[1] or rows.size != lp.A.shape[0]:
        return None
    return cols, rows


def _set_mapped_basis(
    h: Any, old: LinearProgram, basis: tuple[IntArray, IntArray], new: LinearProgram
) -> bool:
    import highspy

    cols, rows = map_basis(old, basis, new)
    b = highspy.HighsBasis()
    status = [highspy.HighsBasisStatus(k) for k in range(4)]
    b.col_status = [status[k] for k in cols]
    b.row_status = [status[k] for k in rows]
    b.alien = True  # dimensions differ in general; HiGHS completes the basis
    return int(h.setBasis(b)) >= 0


def _nonbasic_at_bound(lower: FloatArray, upper: FloatArray) -> IntArray:
    return np.where(np.isfinite(lower), _LOWER, np.where(np.isfinite(upper), _UPPER, _ZERO)).astype(
        np.int64
    )


def _ranges(starts: IntArray, idx: IntArray) -> tuple[IntArray, IntArray]:
    """Concatenated index ranges starts[idx]..starts[idx+1]: (positions, lengths)."""
    lo, ln = starts[idx], starts[idx + 1] - starts[idx]
    total = int(ln.sum())
    pos = np.repeat(lo - np.concatenate([[0], np.cumsum(ln)[:-1]]), ln) + np.arange(total)
    return pos.astype(np.int64), ln


def map_basis(
    old: LinearProgram, basis: tuple[IntArray, IntArray], new: LinearProgram
) -> tuple[IntArray, IntArray]:
    """Carry (col_status, row_status) of ``old`` onto ``new`` by block key.

    Shared columns (R_0, beta, action costs) keep their statuses; a block present in both
    programs keeps the statuses of every column and row family whose size is unchanged;
    everything else starts as nonbasic at a bound (columns) or basic (rows).
    """
    old_cols, old_rows = basis
    cols = _nonbasic_at_bound(new.col_lower, new.col_upper)
    rows = np.full(new.A.shape[0], _BASIC, dtype=np.int64)
    for fam in SHARED_FAMILIES:
        dst, src = new.layout.slice(fam), old.layout.slice(fam)
        if dst.stop - dst.start == src.stop - src.start:
            cols[dst] = old_cols[src]
    for fam in SHARED_ROW_FAMILIES & new.rows.starts.keys() & old.rows.starts.keys():
        dst, src = new.rows.slice(fam), old.rows.slice(fam)
        if dst.stop - dst.start == src.stop - src.start:
            rows[dst] = old_rows[src]
    pairs = _match_blocks(old.block_keys, new.block_keys)
    if not pairs:
        return cols, rows
    jn, io = (np.array(p, dtype=np.int64) for p in zip(*pairs, strict=True))
    for fam in (f for f in COLUMN_FAMILIES if f not in SHARED_FAMILIES):
        _copy(cols, new.layout.starts(fam), jn, old_cols, old.layout.starts(fam), io)
    for fam in new.rows.starts:
        if fam in old.rows.starts and fam not in SHARED_ROW_FAMILIES:
            _copy(rows, new.rows.starts[fam], jn, old_rows, old.rows.starts[fam], io)
    return cols, rows


def _match_blocks(old: tuple[bytes, ...], new: tuple[bytes, ...]) -> list[tuple[int, int]]:
    """(new block, old block) pairs with equal keys; repeated keys (unmerged identical agents)
    pair up in order of appearance, so no old block is used twice."""
    free: dict[bytes, list[int]] = {}
    for i, key in enumerate(old):
        free.setdefault(key, []).append(i)
    for stack in free.values():
        stack.reverse()
    return [(j, free[key].pop()) for j, key in enumerate(new) if free.get(key)]


def _copy(
    dst: IntArray,
    dst_starts: IntArray,
    jn: IntArray,
    src: IntArray,
    src_starts: IntArray,
    io: IntArray,
) -> None:
    """dst[block jn's range] = src[block io's range] where the two ranges have equal length."""
    same = (dst_starts[jn + 1] - dst_starts[jn]) == (src_starts[io + 1] - src_starts[io])
    if not same.any():
        return
    d, _ = _ranges(dst_starts, jn[same])
    s, _ = _ranges(src_starts, io[same])
    dst[d] = src[s]


class LPHandle:
    """One LP kept in a ``Highs`` object, for the decomposition (``solver.decompose``): a re-run
    after changed row bounds or added rows hot-starts dual simplex from the kept basis.

    min c^T x s.t. row_lower <= A x <= row_upper, col_lower <= x <= col_upper; ``A`` CSC, or
    CSR (passed row-wise).
    """

    def __init__(
        self,
        c: FloatArray,
        A: Any,
        row_lower: FloatArray,
        row_upper: FloatArray,
        col_lower: FloatArray,
        col_upper: FloatArray,
        *,
        scale: bool = True,
    ) -> None:
        self._h = _new_highs()
        n_row, n_col = A.shape
        status = self._h.passModel(
            n_col,
            n_row,
            int(A.nnz),
            2 if A.format == "csr" else 1,  # MatrixFormat kRowwise / kColwise
            1,
            0.0,
            np.ascontiguousarray(c, dtype=np.float64),
            np.ascontiguousarray(col_lower, dtype=np.float64),
            np.ascontiguousarray(col_upper, dtype=np.float64),
            np.ascontiguousarray(row_lower, dtype=np.float64),
            np.ascontiguousarray(row_upper, dtype=np.float64),
            A.indptr.astype(np.int32),
            A.indices.astype(np.int32),
            A.data.astype(np.float64),
            np.zeros(n_col, dtype=np.int32),
        )
        if int(status) < 0:
            raise ValueError(f"HiGHS rejected the model (passModel status {status})")
        self._h.setOptionValue("solver", "simplex")
        self._h.setOptionValue("simplex_strategy", 1)  # dual simplex: only bounds change
        # measured on the decomposition of 511 SUMO blocks (cold, same machine, same hour):
        # CPU 4.6 s with the defaults, 4.0 s without presolve, 3.2 s with devex pricing too
        self._h.setOptionValue("presolve", "off")
        self._h.setOptionValue("simplex_dual_edge_weight_strategy", 1)  # devex
        if not scale:
            self._h.setOptionValue("simplex_scale_strategy", 0)
        self.n_rows, self.n_cols = int(n_row), int(n_col)

    def set_row_bounds(self, lower: FloatArray, upper: FloatArray) -> None:
        """Replace every row's bounds (the basis is kept)."""
        idx = np.arange(self.n_rows, dtype=np.int32)
        self._h.changeRowsBounds(
            self.n_rows, idx, np.ascontiguousarray(lower, float), np.ascontiguousarray(upper, float)
        )

    def set_col_bounds(self, cols: IntArray, lower: FloatArray, upper: FloatArray) -> None:
        """Replace the bounds of the columns ``cols`` (the basis is kept)."""
        idx = np.ascontiguousarray(cols, dtype=np.int32)
        self._h.changeColsBounds(
            int(idx.size),
            idx,
            np.ascontiguousarray(lower, float),
            np.ascontiguousarray(upper, float),
        )

    def set_costs(self, cols: IntArray, costs: FloatArray) -> None:
        """Replace the costs of the columns ``cols`` (the basis is kept)."""
        idx = np.ascontiguousarray(cols, dtype=np.int32)
        self._h.changeColsCost(int(idx.size), idx, np.ascontiguousarray(costs, float))

    def add_cols(self, costs: FloatArray, lower: FloatArray, upper: FloatArray) -> None:
        """Append columns with no entries (they enter nonbasic)."""
        k = int(costs.size)
        none = np.zeros(0, dtype=np.int32)
        self._h.addCols(
            k,
            np.ascontiguousarray(costs, float),
            np.ascontiguousarray(lower, float),
            np.ascontiguousarray(upper, float),
            0,
            np.zeros(k, dtype=np.int32),
            none,
            np.zeros(0),
        )
        self.n_cols += k

    def delete_rows(self, rows: IntArray) -> None:
        """Delete rows (the others keep their statuses; HiGHS repairs the basis at the next
        run)."""
        idx = np.ascontiguousarray(np.unique(rows), dtype=np.int32)
        self._h.deleteRows(int(idx.size), idx)
        self.n_rows -= int(idx.size)

    def delete_cols(self, cols: IntArray) -> None:
        """Delete columns (as ``delete_rows``)."""
        idx = np.ascontiguousarray(np.unique(cols), dtype=np.int32)
        self._h.deleteCols(int(idx.size), idx)
        self.n_cols -= int(idx.size)

    def add_rows(self, lower: FloatArray, upper: FloatArray, rows: Any) -> None:
        """Append rows (``rows`` CSR with ``n_cols`` columns); they enter basic."""
        k = int(rows.shape[0])
        self._h.addRows(
            k,
            np.ascontiguousarray(lower, float),
            np.ascontiguousarray(upper, float),
            int(rows.nnz),
            rows.indptr[:-1].astype(np.int32),
            rows.indices.astype(np.int32),
            rows.data.astype(np.float64),
        )
        self.n_rows += k

    def set_basis(self, cols: IntArray, rows: IntArray) -> bool:
        """Put a basis back (HiGHS completes it when it is not a valid basis).

        A basis with one basic variable per row goes in as it is; HiGHS's simplex replaces
        the columns of a singular one itself. Only one whose count is off is passed as
        "alien", which HiGHS first rebuilds with a factorisation of its own: about 5 ms per
        batch of 50 blocks (7243 rows), 0.12 s of a 0.7 s re-solve at 1000 drivers, for the
        same pivots and the same optimum (measured; ``tests/solver/test_warm_start.py``)."""
        import highspy

        status = np.array([highspy.HighsBasisStatus(k) for k in range(4)], dtype=object)
        b = highspy.HighsBasis()
        b.col_status = status[cols].tolist()
        b.row_status = status[rows].tolist()
        b.alien = not self.is_complete(cols, rows)
        if not b.alien:
            b.valid = True
            if int(self._h.setBasis(b)) >= 0:
                return True
            b.alien = True
        return int(self._h.setBasis(b)) >= 0

    def is_complete(self, cols: IntArray, rows: IntArray) -> bool:
        """Whether statuses of this LP's shape have one basic variable per row."""
        basic = int(np.count_nonzero(cols == _BASIC) + np.count_nonzero(rows == _BASIC))
        return cols.size == self.n_cols and rows.size == self.n_rows == basic

    def basis(self) -> tuple[IntArray, IntArray] | None:
        """(col_status, row_status) of the last run, None when HiGHS holds no valid basis."""
        b = self._h.getBasis()
        if not b.valid:
            return None
        # .value, not int(): half the time on the 10^5-10^6 statuses of a 5000-driver solve
        cols = np.fromiter((s.value for s in b.col_status), dtype=np.int64, count=self.n_cols)
        rows = np.fromiter((s.value for s in b.row_status), dtype=np.int64, count=self.n_rows)
        return cols, rows

    def run(self, time_limit_s: float = 60.0, *, col_dual: bool = True) -> LPSolution:
        """Solve from the kept basis; primal values, row duals, reduced costs (an empty array
        without ``col_dual``: the subproblems' cuts need the row duals only)."""
        h = self._h
        h.setOptionValue("time_limit", float(h.getRunTime()) + float(time_limit_s))
        h.run()
        name = str(h.getModelStatus()).rsplit(".", 1)[-1]
        info = h.getInfo()
        sol = h.getSolution()
        return LPSolution(
            status=_STATUS.get(name, "error"),
            x=np.asarray(sol.col_value, dtype=np.float64),
            row_dual=np.asarray(sol.row_dual, dtype=np.float64),
            col_dual=np.asarray(sol.col_dual, dtype=np.float64) if col_dual else np.zeros(0),
            objective=float(info.objective_function_value),
            iterations=_iterations(info),
        )


@dataclass(frozen=True)
class LPSolution:
    """What ``LPHandle.run`` returns; ``row_dual``: d obj / d (active row bound), HiGHS's sign."""

    status: str
    x: FloatArray
    row_dual: FloatArray
    col_dual: FloatArray
    objective: float
    iterations: int
