"""The joint outlier-robust IRL program (the paper's MILP and P_relax) as one sparse LP/MILP.

For agent blocks k = 1..K with policies pi_k, visited sets S_k (h_k states) and weights w_k
(how many agents share the block; N = sum w_k), the program is

    min  lam/N sum_k w_k x_k  -  c_beta^T beta  +  1/(nN) sum_k w_k ||R_k||_1
         + 1/(nN) sum_{k, s not in S_k} w_k R_0(s)  +  rho lam/N sum_k w_k slack_k
    s.t. R_k(s) = ((I - gamma P^pi_k) V_k)(s)                     s in S_k       (bellman_rows)
         ((P^pi_k - P^a) V_k)(s) + beta slack_k >= beta_s          s in S_k, a != pi_k(s)
                                                                   (optimality_rows)
         |R_0(s) - R_k(s)| <= z_k(s),  sum_s z_k(s) <= h_k x_k     L1           (distance_rows)
         |R_0(s) - R_k(s)| <= z_k,     z_k <= x_k                  L-infinity   (distance_rows)

with x_k in {0, 1} (MILP) or [0, 1] (LP relaxation), slack_k >= 0, z >= 0, R_0 in [0, 1] and
R_0(s) = 0 on states nobody visited. Full form (Problem 1, every block visits every state):
0 <= R_k <= 1, V_k free, c_beta = 1/n. Partial form (P_relax): R_k >= 0, 0 <= V_k <= 1,
c_beta = 1/h_0 on the h_0 states someone visited (the paper's -(1/h_0) 1^T H_0 beta).

Changes from the paper, and why:
- The paper's y (sum z_i <= y_i <= n x_i) is eliminated: y appears in no cost and in no other
  row, so "sum z_i <= y_i <= n x_i" has a y exactly when "sum z_i <= n x_i"; one row and one
  column fewer per agent, same solutions. We use h_k (= n in the full form) in place of n.
- In the partial form R_k has columns only on S_k. The paper sets R_k = R_0 off S_k; its
  ||R_k||_1 term then charges R_0(s) for every agent that did not visit s, which is the
  R_0 cost above (exact, and it is what renders unvisited entries of R_0 to zero).
- slack_k (elastic margin) makes the program feasible for any data. It is measured in units of
  the margin beta (slack_k = 1: the agent's policy is only weakly optimal) and costs rho times
  the cost lam/N of flagging the agent, so with rho > 1 explaining an agent by slack is always
  dearer than flagging it, in the LP and in the exact MILP alike. (A penalty per absolute unit
  of slack does not scale with beta: with beta = 0.001 a whole margin of slack cost less than
  flagging, and the MILP then "explained" every anomaly by slack instead of flagging it.)
- Action costs (``action_cost=True``, an addition): the reward of taking a in s is
  R(s) - c_a with shared costs c >= 0 (one per action, c of ``null_action`` = 0, the same for
  every agent: the effort of braking, accelerating or changing lanes). A state-only reward
  cannot explain a driver who keeps its speed and lane in every state it visits (the common
  case on a highway): "keep" being strictly best in s1, where accelerating leads to s2, and
  in s2, where braking leads back to s1, asks for V(s1) > V(s2) > V(s1). The paper's
  program then explains nobody without slack (measured: every agent of a SUMO pool); with
  costs, "changing nothing" is worth its saved effort and the margin rows hold. The
  rows become R_k = (I - gamma P^pi) V_k + c_pi (bellman), (P^pi - P^a) V_k + (c_a - c_pi)
  / gamma >= beta_s (optimality: Q(pi) - Q(a) = c_a - c_pi + gamma (P^pi - P^a) V) and
  V_k >= R_0 - c_a + gamma P^a V_k off S_k (unvisited).
- Majority-dwelling term (``dwell_weight`` mu > 0, an addition): shared columns W >= V*_0
  (rows W >= R_0 - c_a + gamma P^a W for every state and action) and the cost
  mu sum_s d(s) ((1 - gamma) W(s) - R_0(s)) with d the majority's share of time per state:
  R_0 must make the states where the majority dwells the best reachable ones, so that which
  group R_0 follows where the policies agree is decided by where most agents settle
  (``dwelling_rows``; docs/solver.md).
- Optimality rows whose two transition rows coincide (max |P^pi(s) - P^a(s)| <= tol) read
  0 + slack_k >= beta_s and carry no information about V_k; they are dropped when asked.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import TypedDict

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from solver.layout import Entries, RowLayout, VariableLayout

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class ProgramOptions:
    """Hyperparameters of the program (see the module docstring for each symbol)."""

    gamma: float = 0.9
    lam: float = 10.0
    beta: float = 0.001  # the fixed margin, or the floor of beta_s when variable
    beta_mode: str = "fixed"  # "fixed" | "variable"
    form: str = "full"  # "full" | "partial"
    distance: str = "l1"  # "l1" | "linf"
    milp: bool = False
    elastic: bool = True
    slack_penalty: float = 100.0  # rho: cost of one margin's worth of slack, in units of lam/N
    drop_uninformative: bool = True
    unvisited: str = "mean"  # partial form off S_k: "free" (the paper), "mean" or "all"
    tol: float = 1e-9  # transition rows closer than this (max abs) count as equal
    action_cost: bool = False  # shared action costs c_a in the reward (see the module docstring)
    null_action: int = 0  # the action whose cost is 0 when action_cost
    cost_max: float = 10.0  # upper bound of the action costs
    dwell_weight: float = 0.0  # weight of the majority-dwelling term (build_program(dwelling=))

    @property
    def beta_max(self) -> float:
        """Largest possible margin: the range of V (1 partial, 1/(1-gamma) full)."""
        return 1.0 if self.form == "partial" else 1.0 / (1.0 - self.gamma)


@dataclass(frozen=True)
class RowBlock:
    """One constraint family as COO triplets with local row numbers, bounds and block offsets."""

    rows: IntArray
    cols: IntArray
    vals: FloatArray
    lower: FloatArray
    upper: FloatArray
    block_starts: IntArray  # (K + 1,) local row offsets of each block

    @property
    def n_rows(self) -> int:
        return int(self.lower.size)


class ProgramSize(TypedDict):
    """The size fields of ``solver.result.SolveInfo``, as ``LinearProgram.size()`` gives them."""

    blocks: int
    rows: int
    cols: int
    nonzeros: int
    dropped_rows: int


@dataclass(frozen=True)
class LinearProgram:
    """min c^T x s.t. row_lower <= A x <= row_upper, col_lower <= x <= col_upper.

    The constraints' entries are made when first read (``entries``: (rows, cols, vals)
    triplets, ``A``: the matrix; ``family_entries``: one row family's): the decomposition reads
    only the master's rows and the blocks it has no batch for, from a program of those blocks
    (``solver.decompose``), and never needs the whole matrix. Sizes, bounds and the number of
    entries are known without them (``row_frames``)."""

    c: FloatArray
    families: Mapping[str, Callable[[], RowBlock]] = field(repr=False, compare=False)
    nonzeros: int
    row_lower: FloatArray
    row_upper: FloatArray
    col_lower: FloatArray
    col_upper: FloatArray
    integrality: NDArray[np.int32]  # 1 for integer columns
    layout: VariableLayout
    rows: RowLayout
    block_keys: tuple[bytes, ...]
    weights: FloatArray  # (K,) w_k
    options: ProgramOptions
    dropped_rows: int
    P: FloatArray  # (m, n, n) the model the program was built from
    policies: IntArray  # (K, n) the blocks' policies, -1 off the visited states

    def family_entries(self, name: str) -> tuple[IntArray, IntArray, FloatArray]:
        """The (program rows, columns, values) of the row family ``name``."""
        if "entries" in self.__dict__:  # made already: the family's rows of them
            rows, cols, vals = self.entries
            sl = self.rows.slice(name)
            take = (rows >= sl.start) & (rows < sl.stop)
            return rows[take], cols[take], vals[take]
        blk = self.families[name]()
        return blk.rows + self.rows.slice(name).start, blk.cols, blk.vals

    @cached_property
    def entries(self) -> tuple[IntArray, IntArray, FloatArray]:
        """Every entry of the constraint matrix: (rows, cols, vals), no two in one place."""
        parts = [(f, fn()) for f, fn in self.families.items()]
        for f, blk in parts:  # the frames the bounds were made from
            if blk.n_rows != self.rows.slice(f).stop - self.rows.slice(f).start:
                raise AssertionError(f"row family {f}: {blk.n_rows} rows, its frame says other")
        rows = np.concatenate([b.rows + self.rows.slice(f).start for f, b in parts])
        cols = np.concatenate([b.cols for _, b in parts])
        vals = np.concatenate([b.vals for _, b in parts])
        return rows, cols, vals

    @cached_property
    def A(self) -> sparse.csc_array:
        """The constraint matrix (rows as ``rows``, columns as ``layout``), CSC."""
        rows, cols, vals = self.entries
        shape = (int(self.row_lower.size), self.layout.n_cols)
        A = sparse.csc_array(sparse.coo_array((vals, (rows, cols)), shape=shape).tocsc())
        A.sum_duplicates()  # sorts the indices (the entries have no duplicates)
        return A

    @property
    def is_mip(self) -> bool:
        return bool(self.integrality.any())

    def size(self) -> ProgramSize:
        """Blocks, rows, columns, nonzeros (the matrix's entries: no two share a row and a
        column) and dropped optimality rows (a solve summary's)."""
        return ProgramSize(
            blocks=self.layout.K,
            rows=int(self.row_lower.size),
            cols=self.layout.n_cols,
            nonzeros=self.nonzeros,
            dropped_rows=self.dropped_rows,
        )


def _entry_policy(pi: IntArray, entries: Entries) -> IntArray:
    return pi[entries.block, entries.state]


def bellman_rows(P: FloatArray, pi: IntArray, layout: VariableLayout, gamma: float) -> RowBlock:
    """R_k(s) - ((I - gamma P^pi_k) V_k)(s) [- c_pi(s)] = 0 for every entry (k, s).

    The paper's H_k R_k = H_k (I - gamma P^pi_k) V_k (all states in the full form); the cost
    term only with action costs (``layout.n_costs > 0``).
    """
    ent = layout.entries
    E = ent.size
    M = P[_entry_policy(pi, ent), ent.state, :]  # (E, n): row s of P^pi_k
    coef = gamma * M
    coef[np.arange(E), ent.state] -= 1.0  # -(I - gamma P^pi)
    r, s2 = np.nonzero(coef)
    rows = np.concatenate([np.arange(E), r])
    cols = np.concatenate([layout.R_col(), layout.V_col(ent.block[r], s2)])
    vals = np.concatenate([np.ones(E), coef[r, s2]])
    if layout.n_costs:
        rows = np.concatenate([rows, np.arange(E)])
        cols = np.concatenate([cols, layout.start("c") + _entry_policy(pi, ent)])
        vals = np.concatenate([vals, -np.ones(E)])
    zero = np.zeros(E)
    return RowBlock(rows, cols, vals, zero, zero.copy(), ent.starts)


def _optimality_keep(
    P: FloatArray, pi: IntArray, layout: VariableLayout, drop_uninformative: bool, tol: float
) -> tuple[FloatArray, BoolArray, int]:
    """The table diff[s, p, a, :] = P[p, s] - P[a, s] (n m^2 rows whatever the number of
    agents), which (entry, action) pairs get an optimality row (E, m), and how many were
    dropped as uninformative."""
    ent = layout.entries
    m = P.shape[0]
    Ps = P.transpose(1, 0, 2)  # (n, m, n)
    diff = Ps[:, :, None, :] - Ps[:, None, :, :]  # (n, m, m, n)
    informative = np.abs(diff).max(axis=3) > tol  # (n, m, m)
    pe = _entry_policy(pi, ent)
    other = np.arange(m)[None, :] != pe[:, None]  # (E, m)
    drop = drop_uninformative and not layout.n_costs
    keep = other & informative[ent.state, pe, :] if drop else other
    dropped = int((other & ~informative[ent.state, pe, :]).sum()) if drop else 0
    return diff, keep, dropped


def optimality_rows(
    P: FloatArray,
    pi: IntArray,
    layout: VariableLayout,
    *,
    drop_uninformative: bool,
    tol: float,
    slack_unit: float = 1.0,
    gamma: float = 0.9,
) -> tuple[RowBlock, int]:
    """((P^pi_k - P^a) V_k)(s) [+ (c_a - c_pi) / gamma] + unit slack_k - beta_s >= 0 for
    entries (k, s), a != pi_k(s).

    The paper's (P^pi - P^mu) V >= beta over one-step deviations mu; the cost term only with
    action costs (``layout.n_costs > 0``; gamma is used only there). Returns the rows and how
    many uninformative rows (equal transition rows) were dropped: with action costs a row
    is uninformative only when the transition rows and the costs' roles coincide, which
    cannot be told before the solve, so no row is dropped then.
    """
    ent = layout.entries
    diff, keep, dropped = _optimality_keep(P, pi, layout, drop_uninformative, tol)
    pe = _entry_policy(pi, ent)
    e, a = np.nonzero(keep)  # row-major: rows ordered by entry, hence by block
    n_rows = e.size
    coef = diff[ent.state[e], pe[e], a, :]  # (rows, n)
    r, s2 = np.nonzero(coef)
    blk = ent.block[e]
    rows = np.concatenate([r, np.arange(n_rows), np.arange(n_rows)])
    cols = np.concatenate(
        [
            layout.V_col(blk[r], s2),
            layout.block_col("slack")[blk],
            layout.start("beta") + ent.state[e],
        ]
    )
    vals = np.concatenate([coef[r, s2], np.full(n_rows, slack_unit), -np.ones(n_rows)])
    if layout.n_costs:
        c0 = layout.start("c")
        rows = np.concatenate([rows, np.arange(n_rows), np.arange(n_rows)])
        cols = np.concatenate([cols, c0 + a, c0 + pe[e]])
        vals = np.concatenate([vals, np.full(n_rows, 1.0 / gamma), np.full(n_rows, -1.0 / gamma)])
    starts = np.concatenate([[0], np.cumsum(np.bincount(blk, minlength=layout.K))])
    block = RowBlock(
        rows, cols, vals, np.zeros(n_rows), np.full(n_rows, np.inf), starts.astype(np.int64)
    )
    return block, dropped


def _bellman_bound(
    P: FloatArray,
    states: IntArray,
    actions: IntArray,
    value_col: Callable[[IntArray, IntArray], IntArray],
    layout: VariableLayout,
    gamma: float,
    *,
    mean_cost: bool = False,
) -> tuple[IntArray, IntArray, FloatArray]:
    """COO triplets (local rows, columns, values) of V(s) - gamma (P^a V)(s) - R_0(s) [+ c_a],
    one row per pair (states[i], actions[i]), no two sharing a column in a row (V(s)'s entry
    is 1 - gamma P^a(s, s)); ``value_col(rows, s2)`` gives the column of V(s2) in those rows.
    With action costs the row carries c_a, or with ``mean_cost`` the mean of the costs (for a
    P of one averaged action). The Bellman inequality of ``unvisited_rows`` (per block's V)
    and ``dwelling_rows`` (the shared W)."""
    n_rows, n = states.size, P.shape[1]
    # the transition rows' nonzeros only (P holds about a third of its entries: a dense
    # (rows, n) array was two thirds of the assembly at 1000 drivers); the 1 of V(s) joins
    # -gamma P(s, s) where that is an entry, else it is an entry of its own
    flat = P.reshape(-1, n)
    nz_row, nz_col = np.nonzero(flat)
    indptr = np.searchsorted(nz_row, np.arange(flat.shape[0] + 1))
    src = actions * n + states
    length = indptr[src + 1] - indptr[src]
    first = np.concatenate([[0], np.cumsum(length)[:-1]])
    pos = np.repeat(indptr[src] - first, length) + np.arange(int(length.sum()))
    r_nz = np.repeat(np.arange(n_rows), length)
    s2_nz = nz_col[pos]
    coef_nz = -gamma * flat[nz_row[pos], s2_nz]
    diag = s2_nz == states[r_nz]
    coef_nz[diag] += 1.0
    alone = np.ones(n_rows, dtype=bool)
    alone[r_nz[diag]] = False  # rows whose V(s) has an entry already
    r = np.concatenate([r_nz, np.flatnonzero(alone)])
    s2 = np.concatenate([s2_nz, states[alone]])
    coef = np.concatenate([coef_nz, np.ones(int(alone.sum()))])
    rows = [r, np.arange(n_rows)]
    cols = [value_col(r, s2), layout.start("R0") + states]
    vals = [coef, -np.ones(n_rows)]
    if layout.n_costs:
        mc = layout.n_costs
        if mean_cost:
            rows.append(np.repeat(np.arange(n_rows), mc))
            cols.append(layout.start("c") + np.tile(np.arange(mc), n_rows))
            vals.append(np.full(n_rows * mc, 1.0 / mc))
        else:
            rows.append(np.arange(n_rows))
            cols.append(layout.start("c") + actions)
            vals.append(np.ones(n_rows))
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


def unvisited_rows(
    P: FloatArray, pi: IntArray, layout: VariableLayout, gamma: float, mode: str
) -> RowBlock:
    """V_k(s) - gamma (P^a V_k)(s) - R_0(s) >= 0 off the states block k visited (an addition
    to P_relax): for every action a (``mode="all"``), or once with the actions' average
    transition row (``mode="mean"``, implied by "all": one row per state instead of m).

    The paper sets R_k = R_0 off S_k but leaves V_k there free in [0, 1], so a block can
    make any action look optimal by claiming that the alternatives lead to worthless
    unvisited states. The Bellman inequality V >= R + gamma P^a V, which the optimal value
    of R_k = R_0 satisfies off S_k (with equality at its best action), bounds V_k there from
    below: alternatives are worth at least what R_0 gives. Normal agents stay feasible.
    """
    if mode not in ("mean", "all"):
        raise ValueError(f"unvisited: must be 'free', 'mean' or 'all', got {mode!r}")
    k, s = np.nonzero(pi < 0)  # unvisited (block, state) pairs, block-major
    u = k.size
    if mode == "mean":
        P = P.mean(axis=0, keepdims=True)  # one row per state: the actions' average
    m = P.shape[0]
    kk, ss, aa = np.repeat(k, m), np.repeat(s, m), np.tile(np.arange(m), u)
    n_rows = u * m
    rows, cols, vals = _bellman_bound(
        P, ss, aa, lambda r, s2: layout.V_col(kk[r], s2), layout, gamma, mean_cost=mode == "mean"
    )
    starts = np.concatenate([[0], np.cumsum(np.bincount(kk, minlength=layout.K))])
    return RowBlock(
        rows, cols, vals, np.zeros(n_rows), np.full(n_rows, np.inf), starts.astype(np.int64)
    )


def dwelling_rows(P: FloatArray, layout: VariableLayout, gamma: float) -> RowBlock:
    """W(s) - gamma (P^a W)(s) - R_0(s) [+ c_a] >= 0 for every state s and action a.

    W is then an upper bound of R_0's optimal value V*_0 (the least such W is V*_0), so
    (1 - gamma) W(s) - R_0(s) bounds from above the reward per step forgone by dwelling in s
    (``solver.mdp.dwelling_regret``); the objective's majority-dwelling term prices it. One
    shared family of n m rows, independent of the number of blocks.
    """
    m, n, _ = P.shape
    ss, aa = np.repeat(np.arange(n), m), np.tile(np.arange(m), n)
    n_rows = n * m
    W = layout.start("W")
    rows, cols, vals = _bellman_bound(P, ss, aa, lambda r, s2: W + s2, layout, gamma)
    return RowBlock(
        rows,
        cols,
        vals,
        np.zeros(n_rows),
        np.full(n_rows, np.inf),
        np.array([0, n_rows], dtype=np.int64),
    )


def distance_rows(layout: VariableLayout) -> tuple[RowBlock, RowBlock]:
    """|R_0(s) - R_k(s)| <= z (two rows per entry) and the rows tying z to x_k.

    L1 (``layout.z_per_entry``): sum_s z_k(s) - h_k x_k <= 0; L-infinity: z_k - x_k <= 0
    (|R_0 - R_k| <= 1 because both lie in [0, 1]).
    """
    ent = layout.entries
    E, K = ent.size, layout.K
    r0 = layout.start("R0") + ent.state
    R, z = layout.R_col(), layout.z_col()
    up, down = 2 * np.arange(E), 2 * np.arange(E) + 1
    pair = RowBlock(
        rows=np.concatenate([up, up, up, down, down, down]),
        cols=np.concatenate([r0, R, z, r0, R, z]),
        vals=np.concatenate(
            [np.ones(E), -np.ones(E), -np.ones(E)] + [-np.ones(E), np.ones(E), -np.ones(E)]
        ),
        lower=np.full(2 * E, -np.inf),
        upper=np.zeros(2 * E),
        block_starts=2 * ent.starts,
    )
    x = layout.block_col("x")
    if layout.z_per_entry:
        rows = np.concatenate([ent.block, np.arange(K)])
        cols = np.concatenate([z, x])
        vals = np.concatenate([np.ones(E), -ent.counts.astype(np.float64)])
    else:
        rows = np.concatenate([np.arange(K), np.arange(K)])
        cols = np.concatenate([layout.block_col("z"), x])
        vals = np.concatenate([np.ones(K), -np.ones(K)])
    total = RowBlock(
        rows, cols, vals, np.full(K, -np.inf), np.zeros(K), np.arange(K + 1, dtype=np.int64)
    )
    return pair, total


def objective(
    layout: VariableLayout,
    visited: BoolArray,
    weights: FloatArray,
    opts: ProgramOptions,
    dwelling: FloatArray | None = None,
) -> FloatArray:
    """The cost vector c (n_cols,) of the module docstring's objective."""
    n, N = layout.n, float(weights.sum())
    c = np.zeros(layout.n_cols)
    union = visited.any(axis=0)
    if opts.form == "full":
        c[layout.slice("beta")] = -1.0 / n
    else:
        c[layout.slice("beta")] = np.where(union, -1.0 / max(int(union.sum()), 1), 0.0)
        # R_k = R_0 off S_k: the ||R_k||_1 term charges R_0(s) once per agent not visiting s
        c[layout.slice("R0")] = ((~visited) * weights[:, None]).sum(axis=0) / (n * N)
    ent = layout.entries
    c[layout.R_col()] = weights[ent.block] / (n * N)
    c[layout.block_col("x")] = opts.lam * weights / N
    c[layout.block_col("slack")] = opts.slack_penalty * opts.lam * weights / N
    if layout.n_costs:  # a tie-break towards small costs, at the scale of the reward terms
        c[layout.slice("c")] = 1.0 / (n * layout.n_costs)
    if layout.n_dwell and dwelling is not None:
        c[layout.slice("W")] = opts.dwell_weight * (1.0 - opts.gamma) * dwelling
        c[layout.slice("R0")] -= opts.dwell_weight * dwelling
    return c


def column_bounds(
    layout: VariableLayout, visited: BoolArray, opts: ProgramOptions
) -> tuple[FloatArray, FloatArray]:
    """(lower, upper), each (n_cols,), for the full or partial form."""
    lo = np.zeros(layout.n_cols)
    hi = np.full(layout.n_cols, np.inf)
    union = visited.any(axis=0)
    r0, beta = layout.slice("R0"), layout.slice("beta")
    hi[r0] = np.where(union, 1.0, 0.0)
    if opts.beta_mode == "fixed":
        lo[beta] = hi[beta] = np.where(union, opts.beta, 0.0)
    else:
        lo[beta] = np.where(union, opts.beta, 0.0)
        hi[beta] = np.where(union, opts.beta_max, 0.0)
    if opts.form == "full":
        lo[layout.slice("V")] = -np.inf
        hi[layout.slice("R")] = 1.0
    else:
        hi[layout.slice("V")] = 1.0
    hi[layout.slice("x")] = 1.0
    if layout.n_costs:
        cs = layout.slice("c")
        hi[cs] = opts.cost_max
        hi[cs.start + opts.null_action] = 0.0
    if layout.n_dwell:  # 0 <= V*_0 <= max R_0 / (1 - gamma) (the null action costs nothing)
        hi[layout.slice("W")] = 1.0 / (1.0 - opts.gamma)
    if not opts.elastic:
        hi[layout.slice("slack")] = 0.0
    return lo, hi


@dataclass(frozen=True)
class RowFrame:
    """A row family without its entries: bounds, per-block offsets, how many entries."""

    lower: FloatArray
    upper: FloatArray
    block_starts: IntArray
    nonzeros: int


def _frame(n_rows: int, lo: float, hi: float, starts: IntArray, nonzeros: int) -> RowFrame:
    return RowFrame(np.full(n_rows, lo), np.full(n_rows, hi), starts.astype(np.int64), nonzeros)


def _bound_nonzeros(
    P: FloatArray, states: IntArray, actions: IntArray, n_costs: int, mean_cost: bool
) -> int:
    """The entries ``_bellman_bound`` makes for these rows: P^a(s)'s nonzeros, V(s)'s own
    where P^a(s, s) = 0, R_0(s), and the costs' (one, or every action's with ``mean_cost``)."""
    nz = np.count_nonzero(P, axis=2)[actions, states]
    alone = P[actions, states, states] == 0
    per_cost = (n_costs if mean_cost else 1) if n_costs else 0
    return int(nz.sum() + alone.sum() + states.size * (1 + per_cost))


def row_frames(
    P: FloatArray, pi: IntArray, layout: VariableLayout, opts: ProgramOptions, dwell: bool
) -> tuple[dict[str, RowFrame], int]:
    """Every row family's ``RowFrame`` (in the program's order) and the optimality rows
    dropped as uninformative: what the families of ``build_program`` make, without making
    their entries (tested against them)."""
    ent = layout.entries
    E, K, n, m = ent.size, layout.K, layout.n, P.shape[0]
    nc = 1 if layout.n_costs else 0
    pe = _entry_policy(pi, ent)
    # bellman: R(s), the row of (I - gamma P^pi) (its diagonal never 0), the cost
    nz_row = np.count_nonzero(P, axis=2)[pe, ent.state] + (P[pe, ent.state, ent.state] == 0)
    out = {"bellman": _frame(E, 0.0, 0.0, ent.starts, int(E * (1 + nc) + nz_row.sum()))}
    diff, keep, dropped = _optimality_keep(P, pi, layout, opts.drop_uninformative, opts.tol)
    e, a = np.nonzero(keep)
    nz_diff = np.count_nonzero(diff, axis=3)[ent.state[e], pe[e], a]
    starts = np.concatenate([[0], np.cumsum(np.bincount(ent.block[e], minlength=K))])
    out["optimality"] = _frame(
        e.size, 0.0, np.inf, starts, int(nz_diff.sum() + e.size * (2 + 2 * nc))
    )
    out["distance_pair"] = _frame(2 * E, -np.inf, 0.0, 2 * ent.starts, 6 * E)
    sum_nz = E + K if layout.z_per_entry else 2 * K
    out["distance_sum"] = _frame(K, -np.inf, 0.0, np.arange(K + 1), sum_nz)
    if opts.unvisited != "free" and opts.form == "partial":
        k, st = np.nonzero(pi < 0)
        Pu = P.mean(axis=0, keepdims=True) if opts.unvisited == "mean" else P
        mu = Pu.shape[0]
        kk, ss, aa = np.repeat(k, mu), np.repeat(st, mu), np.tile(np.arange(mu), k.size)
        starts = np.concatenate([[0], np.cumsum(np.bincount(kk, minlength=K))])
        nz = _bound_nonzeros(Pu, ss, aa, layout.n_costs, opts.unvisited == "mean")
        out["unvisited"] = _frame(kk.size, 0.0, np.inf, starts, nz)
    if dwell:
        ss, aa = np.repeat(np.arange(n), m), np.tile(np.arange(m), n)
        nz = _bound_nonzeros(P, ss, aa, layout.n_costs, False)
        out["dwelling"] = _frame(n * m, 0.0, np.inf, np.array([0, n * m]), nz)
    return out, dropped


def build_program(
    P: FloatArray,
    pi: IntArray,
    weights: FloatArray,
    opts: ProgramOptions,
    dwelling: FloatArray | None = None,
) -> LinearProgram:
    """Assemble the joint program for blocks with policies ``pi`` (K, n) (-1 where unvisited).

    P (m, n, n); weights (K,) > 0. In the full form every entry of ``pi`` must be >= 0.
    ``dwelling`` (n,) >= 0: the majority's share of time per state (used, and required, when
    ``opts.dwell_weight > 0``: the W columns, the dwelling rows and their objective term).
    """
    visited = pi >= 0
    K, n = pi.shape
    if opts.form == "full" and not visited.all():
        raise ValueError("policies: the full form needs every agent's action in every state")
    entries = Entries.from_visited(visited)
    m = P.shape[0]
    if opts.action_cost and not 0 <= opts.null_action < m:
        raise ValueError(f"null_action: must lie in [0, {m}), got {opts.null_action}")
    dwell = opts.dwell_weight > 0
    if dwell:
        if dwelling is None:
            raise ValueError("dwelling: required when dwell_weight > 0")
        dwelling = np.asarray(dwelling, dtype=np.float64)
        if dwelling.shape != (n,) or not np.all(np.isfinite(dwelling)) or np.any(dwelling < 0):
            raise ValueError(f"dwelling: expected shape ({n},) with finite values >= 0")
    layout = VariableLayout(
        n=n,
        K=K,
        entries=entries,
        z_per_entry=opts.distance == "l1",
        n_costs=m if opts.action_cost else 0,
        n_dwell=n if dwell else 0,
    )
    gamma = opts.gamma
    families: dict[str, Callable[[], RowBlock]] = {
        "bellman": lambda: bellman_rows(P, pi, layout, gamma),
        "optimality": lambda: optimality_rows(
            P,
            pi,
            layout,
            drop_uninformative=opts.drop_uninformative,
            tol=opts.tol,
            slack_unit=opts.beta,
            gamma=gamma,
        )[0],
        "distance_pair": lambda: distance_rows(layout)[0],
        "distance_sum": lambda: distance_rows(layout)[1],
    }
    if opts.unvisited != "free" and opts.form == "partial":
        families["unvisited"] = lambda: unvisited_rows(P, pi, layout, gamma, opts.unvisited)
    if dwell:
        families["dwelling"] = lambda: dwelling_rows(P, layout, gamma)
    frames, dropped = row_frames(P, pi, layout, opts, dwell)
    offset, starts = 0, {}
    for name, fr in frames.items():
        starts[name] = offset + fr.block_starts
        offset += fr.lower.size
    lo, hi = column_bounds(layout, visited, opts)
    integrality = np.zeros(layout.n_cols, dtype=np.int32)
    if opts.milp:
        integrality[layout.slice("x")] = 1
    return LinearProgram(
        c=objective(layout, visited, weights, opts, dwelling if dwell else None),
        families=families,
        nonzeros=sum(fr.nonzeros for fr in frames.values()),
        row_lower=np.concatenate([fr.lower for fr in frames.values()]),
        row_upper=np.concatenate([fr.upper for fr in frames.values()]),
        col_lower=lo,
        col_upper=hi,
        integrality=integrality,
        layout=layout,
        rows=RowLayout(starts),
        block_keys=tuple(row.tobytes() for row in pi),
        weights=np.asarray(weights, dtype=np.float64),
        options=opts,
        dropped_rows=dropped,
        P=P,
        policies=pi,
    )
