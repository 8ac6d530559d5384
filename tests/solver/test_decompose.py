"""Benders decomposition (solver.decompose): valid cuts, the one-piece optimum, re-solves."""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import partial_agents, policy_counts, random_model

from solver import JointIRLDetector
from solver.decompose import BendersSolver
from solver.detector import BENDERS_MIN_BLOCKS, majority_dwelling, use_benders
from solver.formulation import Formulation
from solver.held import HeldBatches, WarmBatch
from solver.highs import HighsSession
from solver.program import LinearProgram, ProgramOptions, build_program
from solver.subproblems import batch_of, batch_ranges, solve_batch, split_program

# the program of the default detector (JointIRLDetector()) on these MDPs
DEFAULT_OPTS = ProgramOptions(
    beta=0.01,
    form="partial",
    distance="linf",
    unvisited="all",
    action_cost=True,
    dwell_weight=1000.0,
)


def _pool(
    rng: np.random.Generator, N: int, n: int = 10, m: int = 4
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    P = random_model(rng, m, n)
    pis, _ = partial_agents(rng, P, N, n_anomalous=N // 5, visit_prob=0.4, spread=0.15)
    occ = np.where(pis >= 0, rng.integers(1, 30, pis.shape), 0).astype(np.float64)
    return P, pis, occ


def _program(
    P: np.ndarray, pis: np.ndarray, occ: np.ndarray, opts: ProgramOptions = DEFAULT_OPTS
) -> LinearProgram:
    blocks, inverse = np.unique(pis, axis=0, return_inverse=True)
    w = np.bincount(inverse.reshape(-1)).astype(np.float64)
    d = majority_dwelling(occ) if opts.dwell_weight > 0 else None
    return build_program(P, blocks, w, opts, d)


@pytest.fixture
def data(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return _pool(rng, 36)


def test_cuts_under_estimate_the_subproblem_value(
    data: tuple[np.ndarray, np.ndarray, np.ndarray], rng: np.random.Generator
) -> None:
    lp = _program(*data)
    split = split_program(lp, penalty=1e6)
    batch = batch_of(split, 0, 6)
    lo, hi = lp.col_lower[split.shared], lp.col_upper[split.shared]
    hi = np.where(np.isfinite(hi), hi, 1.0)
    points = [lo + (hi - lo) * rng.random(lo.size) ** 3 for _ in range(6)]
    points.append(lo.copy())
    sols = [solve_batch(batch, y) for y in points]
    assert all(s.status == "optimal" for s in sols)
    for y0, s0 in zip(points, sols, strict=True):
        for y1, s1 in zip(points, sols, strict=True):
            cut = s0.q + s0.g @ (y1 - y0)  # (B,) the cuts from y0 evaluated at y1
            assert np.all(s1.q >= cut - 1e-6 * np.maximum(1.0, np.abs(s1.q)))
    # the gradient is the derivative where the subproblem is smooth: a small step
    y0, s0 = points[0], sols[0]
    step = 1e-7 * (hi - lo) * (rng.random(lo.size) - 0.5)
    s1 = solve_batch(batch, np.clip(y0 + step, lo, hi))
    assert np.all(s1.q >= s0.q + s0.g @ (np.clip(y0 + step, lo, hi) - y0) - 1e-7)


def test_one_batch_call_equals_one_call_per_block(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    lp = _program(*data)
    split = split_program(lp, penalty=1e6)
    K = lp.layout.K
    y = np.clip(
        np.full(split.shared.size, 0.3), lp.col_lower[split.shared], lp.col_upper[split.shared]
    )
    together = WarmBatch(batch_of(split, 0, K)).solve(y)
    apart = [WarmBatch(batch_of(split, k0, k1)).solve(y) for k0, k1 in batch_ranges(K, 1)]
    np.testing.assert_allclose(together.q, np.concatenate([r.q for r in apart]), atol=1e-7)


@pytest.mark.parametrize(
    "opts",
    [
        DEFAULT_OPTS,
        ProgramOptions(form="partial", distance="linf", unvisited="mean"),
        ProgramOptions(form="partial", distance="l1", unvisited="free", action_cost=True),
    ],
    ids=["default", "distance-config", "l1-costs"],
)
def test_benders_reaches_the_one_piece_optimum(
    data: tuple[np.ndarray, np.ndarray, np.ndarray], opts: ProgramOptions
) -> None:
    lp = _program(*data, opts=opts)
    one, info1 = HighsSession().solve(lp, solver="ipm", agents=36)
    dec, info2 = BendersSolver(batch_size=7).solve(lp, agents=36)
    assert one is not None and dec is not None
    assert info2.status == "optimal" and info2.solver == "benders"
    assert info2.objective == pytest.approx(info1.objective, rel=1e-6)
    assert float(lp.c @ dec) == pytest.approx(info1.objective, rel=1e-6)
    act = lp.A @ dec  # the recovered point is feasible for the one-piece program
    assert np.all(act >= lp.row_lower - 1e-7) and np.all(act <= lp.row_upper + 1e-7)
    assert np.all(dec >= lp.col_lower - 1e-9) and np.all(dec <= lp.col_upper + 1e-9)


def test_full_form_with_an_infeasible_start(rng: np.random.Generator) -> None:
    P = random_model(rng, 4, 6)
    pis, _ = partial_agents(rng, P, 20, n_anomalous=4, visit_prob=1.1)
    lp = build_program(
        P, pis, np.ones(20), ProgramOptions(form="full", distance="l1", action_cost=True)
    )
    _, info1 = HighsSession().solve(lp, solver="ipm", agents=20)
    _, info2 = BendersSolver(batch_size=5).solve(lp, agents=20)
    assert info2.objective == pytest.approx(info1.objective, rel=1e-6)


def test_detector_with_benders_scores_and_flags_as_one_piece(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    P, pis, occ = data
    # the regret: these MDPs have no discretisation for the chi-square's features
    one = JointIRLDetector(score="regret").fit(P, pis, counts=policy_counts(pis, occ, P.shape[0]))
    dec = JointIRLDetector(score="regret", solver="benders")
    dec.fit(P, pis, counts=policy_counts(pis, occ, P.shape[0]))
    assert one.solve_.solver == "ipm" and dec.solve_.solver == "benders"
    assert dec.solve_.objective == pytest.approx(one.solve_.objective, rel=1e-6)
    np.testing.assert_allclose(dec.r0_, one.r0_, atol=1e-4)
    np.testing.assert_allclose(dec.scores_, one.scores_, atol=1e-4)
    np.testing.assert_array_equal(dec.labels_, one.labels_)


def test_resolve_after_churn_reuses_cuts_and_reaches_the_cold_optimum(
    rng: np.random.Generator,
) -> None:
    P, pis, occ = _pool(rng, 44)
    first, second = slice(0, 40), slice(4, 44)  # 4 agents left, 4 arrived
    solver = BendersSolver(batch_size=8)
    solver.solve(_program(P, pis[first], occ[first]), agents=40)
    lp2 = _program(P, pis[second], occ[second])
    values, warm = solver.solve(lp2, agents=40)
    assert solver.stats is not None and solver.stats.cuts_reused > 0
    assert warm.warm_start and solver.stats.warm_blocks >= 30
    _, cold = HighsSession().solve(lp2, solver="ipm", agents=40)
    assert warm.objective == pytest.approx(cold.objective, rel=1e-6)
    again, same = solver.solve(lp2, agents=40)  # nothing changed: one round
    assert solver.stats.rounds == 1 and same.objective == pytest.approx(cold.objective, rel=1e-6)


def test_the_rule_decomposes_large_lps_only(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    lp = _program(*data)
    assert lp.layout.K < BENDERS_MIN_BLOCKS
    assert not use_benders("auto", lp) and use_benders("benders", lp)
    assert not use_benders("ipm", lp)
    P, pis, occ = data
    mip = build_program(
        P,
        np.unique(pis, axis=0),
        np.ones(len(np.unique(pis, axis=0))),
        ProgramOptions(form="partial", milp=True),
    )
    assert not use_benders("benders", mip)


def test_some_shared_points_leave_a_block_infeasible(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    """Why the subproblems carry artificials: R_0 = 1 where a block did not go, free actions."""
    lp = _program(*data)
    split = split_program(lp, penalty=1e6)
    y = lp.col_lower[split.shared].copy()
    r0 = np.isin(split.shared, np.arange(lp.layout.slice("R0").start, lp.layout.slice("R0").stop))
    y[r0] = lp.col_upper[split.shared][r0]
    res = solve_batch(batch_of(split, 0, lp.layout.K), y)
    assert res.status == "optimal" and res.infeasibility.max() > 1e-3


def test_a_sampled_start_reaches_the_same_optimum(rng: np.random.Generator) -> None:
    P, pis, occ = _pool(rng, 48)
    lp = _program(P, pis, occ)
    solver = BendersSolver(batch_size=8, sample=3)
    solver.SAMPLE_MIN = 4  # 48 blocks: the program of every third block is solved first
    _, info = solver.solve(lp, agents=48)
    assert solver.stats is not None and solver.stats.sample_rounds > 0
    assert solver.stats.cuts_reused > 0
    _, one = HighsSession().solve(lp, solver="ipm", agents=48)
    assert info.objective == pytest.approx(one.objective, rel=1e-6)


def test_a_thread_pool_gives_the_batches_serial_results(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    """Each batch is solved by one thread from its own handle, and the results come back in
    batch order: the same values, cuts and pivots as the serial rounds, round after round."""
    from concurrent.futures import ThreadPoolExecutor

    lp = _program(*data)
    split = split_program(lp, penalty=1e6)
    ranges = list(batch_ranges(lp.layout.K, 4, 3))
    assert len(ranges) % 3 == 0 and len(ranges) >= 6
    lo, hi = lp.col_lower[split.shared], lp.col_upper[split.shared]
    serial = HeldBatches([WarmBatch(batch_of(split, k0, k1)) for k0, k1 in ranges])
    with ThreadPoolExecutor(3) as pool:
        warm = [WarmBatch(batch_of(split, k0, k1)) for k0, k1 in ranges]
        threaded = HeldBatches(warm, pool, 3)
        for level in (0.3, 0.1, 0.5):
            y = np.clip(np.full(lo.size, level), lo, hi)
            for r0, r1 in zip(serial.solve(y), threaded.solve(y), strict=True):
                np.testing.assert_array_equal(r1.q, r0.q)
                np.testing.assert_array_equal(r1.g, r0.g)
                assert r1.iterations == r0.iterations


def test_threads_reach_the_serial_optimum(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    lp = _program(*data)
    _, info0 = BendersSolver(batch_size=5, threads=1).solve(lp, agents=36)
    solver = BendersSolver(batch_size=5, threads=3)
    try:
        _, info1 = solver.solve(lp, agents=36)
        assert solver._thread_pool is not None  # the rounds did run on the pool
    finally:
        solver.close()
    assert info1.status == "optimal"
    assert info1.objective == pytest.approx(info0.objective, rel=1e-9)


def test_batch_ranges_are_balanced_and_cover_every_block() -> None:
    assert list(batch_ranges(52, 50)) == [(0, 26), (26, 52)]
    for K, size, parts in ((511, 50, 2), (7, 50, 4), (3, 50, 4), (100, 10, 1)):
        r = list(batch_ranges(K, size, parts))
        assert r[0][0] == 0 and r[-1][1] == K
        assert all(a[1] == b[0] for a, b in zip(r, r[1:], strict=False))
        sizes = [k1 - k0 for k0, k1 in r]
        assert max(sizes) <= size and max(sizes) - min(sizes) <= 1 and min(sizes) >= 1
        assert len(r) % parts == 0 or len(r) == K
    assert list(batch_ranges(0, 50)) == []


def test_resolve_after_the_model_moved(rng: np.random.Generator) -> None:
    """A new P invalidates every cut (new fingerprints); the kept bases and the old point,
    which the new dwelling rows may not admit, still only start the solve."""
    P, pis, occ = _pool(rng, 40)
    solver = BendersSolver(batch_size=8)
    solver.solve(_program(P, pis, occ), agents=40)
    P2 = P + 0.05 * rng.random(P.shape) * (P > 0)
    lp2 = _program(P2 / P2.sum(axis=2, keepdims=True), pis, occ)
    _, warm = solver.solve(lp2, agents=40)
    assert solver.stats is not None and solver.stats.cuts_reused == 0
    assert solver.stats.warm_blocks == lp2.layout.K
    _, cold = HighsSession().solve(lp2, solver="ipm", agents=40)
    assert warm.status == "optimal"
    assert warm.objective == pytest.approx(cold.objective, rel=1e-6)


def test_unmerged_copies_share_one_epigraph_column(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    P, pis, occ = data
    twice, occ2 = np.vstack([pis, pis[:10]]), np.vstack([occ, occ[:10]])
    unmerged = Formulation(merge_identical=False)
    one = JointIRLDetector(score="regret", formulation=unmerged).fit(
        P, twice, counts=policy_counts(twice, occ2, P.shape[0])
    )
    dec = JointIRLDetector(score="regret", formulation=unmerged, solver="benders", warm_start=True)
    dec.fit(P, twice, counts=policy_counts(twice, occ2, P.shape[0]))
    assert dec.solve_.blocks == 46 and dec.solve_.objective == pytest.approx(
        one.solve_.objective, rel=1e-6
    )
    np.testing.assert_array_equal(dec.labels_, one.labels_)
    dec.fit(
        P, twice, counts=policy_counts(twice, occ2, P.shape[0])
    )  # the same data again: warm, one round
    assert dec.solve_.warm_start and dec.solve_.objective == pytest.approx(
        one.solve_.objective, rel=1e-6
    )


def test_the_sample_keeps_the_other_blocks_cuts(rng: np.random.Generator) -> None:
    P, pis, occ = _pool(rng, 48)
    solver = BendersSolver(batch_size=8, sample=3)
    solver.SAMPLE_MIN = 4
    solver.solve(_program(P, pis[:12], occ[:12]), agents=12)  # below the sample size
    kept = set(solver.pool.a)
    assert solver._solve_sample(_program(P, pis, occ), 60.0) is None  # the last point starts it
    solver._y = None  # a solve that left cuts but no point (it found no feasible one)
    sample = solver._solve_sample(_program(P, pis, occ), 60.0)
    assert sample is not None and sample.rounds > 0  # most blocks are new
    assert kept <= set(solver.pool.a)  # the sample's own pruning left the others alone
