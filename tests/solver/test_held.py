"""Warm batches (solver.held): an answer without HiGHS is the answer HiGHS gives."""

from __future__ import annotations

import numpy as np
from solver_cases import partial_agents, random_model

from solver.detector import majority_dwelling
from solver.held import LocalPlacement, WarmBatch
from solver.program import ProgramOptions, build_program
from solver.subproblems import BlockSource, batch_of, solve_batch, split_program

OPTS = ProgramOptions(
    beta=0.01, form="partial", distance="linf", unvisited="all", action_cost=True, dwell_weight=1e3
)


def _blocks(seed: int, N: int) -> tuple[np.ndarray, np.ndarray, np.random.Generator]:
    rng = np.random.default_rng(seed)
    P = random_model(rng, 4, 10)
    pis, _ = partial_agents(rng, P, N, n_anomalous=N // 5, visit_prob=0.4, spread=0.15)
    return P, np.unique(pis, axis=0), rng


def _split(seed: int, N: int = 30):  # type: ignore[no-untyped-def]
    P, blocks, rng = _blocks(seed, N)
    lp = build_program(P, blocks, np.ones(len(blocks)), OPTS, majority_dwelling(blocks >= 0))
    split = split_program(lp, 1e6)
    lo, hi = lp.col_lower[split.shared], lp.col_upper[split.shared]
    return split, lo, np.where(np.isfinite(hi), hi, 1.0), rng


def test_a_point_the_basis_still_fits_is_answered_without_highs_as_highs_would() -> None:
    split, lo, hi, rng = _split(0)
    batch = batch_of(split, 0, 4)
    warm = WarmBatch(batch)
    y = lo + 0.3 * (hi - lo)
    at_y = warm.solve(y)
    for step in (1e-9, 1e-7, 1e-5, 1e-3, 1e-1):
        y2 = np.clip(y + step * (hi - lo) * rng.standard_normal(y.size), lo, hi)
        got = warm.solve(y2)
        ref = solve_batch(batch, y2)  # a fresh HiGHS model, cold
        np.testing.assert_allclose(got.q, ref.q, rtol=1e-9, atol=1e-9)
        assert np.all(got.q + got.g @ (y - y2) <= at_y.q + 1e-7)  # the cut stays valid at y
        np.testing.assert_allclose(got.infeasibility, ref.infeasibility, atol=1e-9)
    assert warm.skipped >= 1  # the small moves kept the basis
    assert warm.calls >= 2  # the largest did not


def test_an_unmoved_point_costs_no_pivots() -> None:
    split, lo, hi, _ = _split(1)
    warm = WarmBatch(batch_of(split, 0, 3))
    y = lo + 0.2 * (hi - lo)
    first = warm.solve(y)
    again = warm.solve(y.copy())
    assert again.iterations == 0 and warm.calls == 1
    np.testing.assert_array_equal(again.q, first.q)


def test_the_placement_keeps_unchanged_batches_and_trims_the_others() -> None:
    P, blocks, _ = _blocks(2, N=40)
    K = len(blocks)

    def source_of(b: np.ndarray) -> BlockSource:
        d = majority_dwelling(blocks >= 0)
        return BlockSource(build_program(P, b, np.ones(len(b)), OPTS, d), 1e6)

    place = LocalPlacement(None, 1)
    first, groups = place.backend(source_of(blocks), 4)
    assert sorted(k for g in groups for k in g) == list(range(K))
    again, groups2 = place.backend(source_of(blocks), 4)
    assert all(w is v for w, v in zip(first.warm, again.warm, strict=True))
    assert groups2 == groups and not any(again.wants_basis(i) for i in range(len(groups)))
    left = source_of(blocks[2:])  # the first batch's first two blocks left
    third, groups3 = place.backend(left, 4)
    assert sorted(k for g in groups3 for k in g) == list(range(K - 2))
    assert third.warm[0] is not first.warm[0] and third.warm[0].batch.n_blocks == 2
    assert all(w is v for w, v in zip(first.warm[1:], third.warm[1:], strict=True))
    for w, g in zip(third.warm, groups3, strict=True):  # each batch is its blocks' subproblem
        (made,) = left.batches([g])
        assert (w.batch.A != made.A).nnz == 0
        np.testing.assert_allclose(w.batch.c, made.c, rtol=1e-12)  # per unit weight
        np.testing.assert_array_equal(w.batch.row_lower, made.row_lower)
