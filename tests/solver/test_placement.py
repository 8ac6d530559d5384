"""Batches that stay put across fits (solver.placement): any blocks as one batch, trimming,
the plan that keeps held batches."""

from __future__ import annotations

import numpy as np
from test_decompose import _pool, _program

from solver.placement import batch_key, block_columns, plan, trim, trim_basis
from solver.subproblems import (
    BlockSource,
    SubproblemBatch,
    batch_of,
    batch_of_blocks,
    solve_batch,
    split_program,
)


def _same(a: SubproblemBatch, b: SubproblemBatch) -> None:
    np.testing.assert_allclose(a.c, b.c, rtol=1e-12)  # per unit weight, from another total
    for f in (
        "row_lower",
        "row_upper",
        "col_lower",
        "col_upper",
        "row_block",
        "col_block",
        "artificial",
    ):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert (a.A != b.A).nnz == 0 and (a.G != b.G).nnz == 0 and a.n_blocks == b.n_blocks


def test_blocks_in_any_order_make_the_batch_of_their_range_and_trim_to_a_subset(
    rng: np.random.Generator,
) -> None:
    lp = _program(*_pool(rng, 40))
    split, source = split_program(lp, penalty=1e6), BlockSource(lp, 1e6)
    (ranged,) = source.batches([list(range(3, 17))])  # from a program of those blocks only
    _same(ranged, batch_of(split, 3, 17))
    blocks = np.array([12, 2, 30, 7, 21, 5])
    kept = np.array([True, False, True, True, False, True])
    whole, part = source.batches([blocks.tolist(), blocks[kept].tolist()])
    _same(trim(whole, kept), part)
    K = lp.layout.K  # most blocks at once: cut from the program itself, the same batches
    rest = [k for k in range(K) if k not in set(blocks.tolist())]
    many = source.batches([blocks.tolist(), rest])
    _same(many[0], whole)
    _same(many[1], batch_of_blocks(split, np.asarray(rest)))
    cols = block_columns(split, blocks)  # where the batch's own columns sit in the program
    assert cols.size == np.count_nonzero(~whole.artificial)
    y = np.zeros(split.shared.size)
    full = solve_batch(whole, y)
    part = solve_batch(trim(whole, kept), y, trim_basis(whole, kept, full.basis))  # type: ignore[arg-type]
    np.testing.assert_allclose(part.q, full.q[kept], rtol=1e-7, atol=1e-9)
    assert part.iterations == 0  # the trimmed basis is the optimal one of what remains


def test_the_plan_keeps_held_batches_trims_those_that_lost_blocks_and_batches_the_rest() -> None:
    fps = tuple(bytes([k]) * 20 for k in range(30))
    held = {b"a": fps[0:8], b"b": fps[8:16], b"c": fps[16:20]}
    now = fps[1:8] + fps[8:16] + fps[17:18] + fps[20:30]  # a lost 1, c lost 3, 10 new
    out = plan(held, now, size=8)
    assert [p.held for p in out[:2]] == [b"a", b"b"]
    assert out[0].kept is not None and out[0].kept.tolist() == [False] + [True] * 7
    assert out[1].kept is not None and out[1].kept.all()
    assert [now[k] for k in out[0].blocks] == list(fps[1:8])
    rest = [p.blocks for p in out[2:]]  # c kept 1 of 4 (< 8 // 4): its block goes with the new
    assert all(p.held is None for p in out[2:]) and [len(b) for b in rest] == [8, 3]
    assert sorted(k for b in out for k in b.blocks) == list(range(len(now)))
    assert batch_key(now, out[1].blocks, 1e6) == batch_key(fps, range(8, 16), 1e6)
