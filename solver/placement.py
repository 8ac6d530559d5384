"""Where the decomposition's batches live: the backend interface and batches that stay put.

``solver.decompose`` solves its subproblem batches through a *backend* that a *placement*
(``Placement``: ``solver.held.LocalPlacement`` in this process's threads, the default;
``solver.ray_batches.RayPlacement`` on a Ray cluster) makes per solve. A placement outlives the
solves and keeps the batches on its workers between fits, so its batches are not consecutive
ranges of the program's blocks (an arriving block, sorted in among the others, would move every
later range). ``plan`` keeps each held batch that still has enough of its blocks in the program
(by fingerprint), ``trim``-med of the blocks that left (a worker trims its own copy: nothing is
shipped again), and puts the other blocks (new ones, and those of batches too small to keep)
into new batches. ``batch_key`` names a batch by its blocks' fingerprints: equal keys, equal
subproblems (costs per unit weight: no weight in it)."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from solver.subproblems import BatchResult, BlockSource, Index, SubproblemBatch, spans

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Basis = tuple[IntArray, IntArray]


class Batches(Protocol):
    """A round's subproblems: solve them all at y; bases in and out by batch index."""

    batches: list[SubproblemBatch]

    def solve(self, y: FloatArray) -> list[BatchResult]: ...

    def set_basis(self, i: int, basis: Basis) -> None: ...

    def basis(self, i: int) -> Basis | None: ...

    def wants_basis(self, i: int) -> bool:
        """Whether batch i takes a kept basis (False: it holds its own, at least as warm)."""
        ...


class RemoteBatches(Batches, Protocol):
    """Batches solved elsewhere: the wall time not spent solving (``transfer_s`` [s]: shipping
    batches, the point and the cuts, scheduling) and the batches sent again after their
    worker was lost (``retried``)."""

    transfer_s: float
    retried: int
    shipped: int  # batches sent to a worker in this solve (new ones and retried ones)


class Placement(Protocol):
    """Workers that keep batches between solves (``name``: the solve summary's backend)."""

    name: str
    nodes: int
    cpus: float

    def backend(self, source: BlockSource, size: int) -> tuple[Batches, list[list[int]]]:
        """This solve's batches of the program of ``source`` (at most ``size`` blocks each;
        the batches it does not hold built by ``source.batches``), and the program blocks of
        each."""
        ...


@dataclass(frozen=True)
class Planned:
    """One batch of the next solve: ``blocks`` (program block of each, in order); ``held``
    the key of the held batch it is (None: a new batch), ``kept`` (B_held,) which of that
    batch's blocks remain (all True: the held batch as it is)."""

    blocks: list[int]
    held: bytes | None = None
    kept: BoolArray | None = None


def plan(
    held: dict[bytes, tuple[bytes, ...]], fingerprints: tuple[bytes, ...], size: int
) -> list[Planned]:
    """The next solve's batches: every held batch (key -> its blocks' fingerprints, in order)
    with at least ``size // 4`` of its blocks (or all of them) in the program, without the
    others; then the remaining blocks (``fingerprints`` (K,)) in order, ``size`` to a batch."""
    free: dict[bytes, list[int]] = {}
    for k, fp in enumerate(fingerprints):
        free.setdefault(fp, []).append(k)
    out: list[Planned] = []
    low = max(size // 4, 1)
    for key, members in held.items():
        blocks = [free[fp].pop() if free.get(fp) else -1 for fp in members]
        kept = np.array([k >= 0 for k in blocks], dtype=bool)
        if kept.all() or kept.sum() >= low:
            out.append(Planned([k for k in blocks if k >= 0], key, kept))
            continue
        for fp, k in zip(members, blocks, strict=True):  # too small to keep: free again
            if k >= 0:
                free[fp].append(k)
    rest = sorted(k for ks in free.values() for k in ks)
    out.extend(Planned(rest[i : i + size]) for i in range(0, len(rest), size))
    return out


def trim(batch: SubproblemBatch, kept: BoolArray) -> SubproblemBatch:
    """``batch`` without the blocks where ``kept`` (B,) is False (blocks renumbered)."""
    rows, cols = kept[batch.row_block], kept[batch.col_block]
    new_id = np.cumsum(kept) - 1
    return SubproblemBatch(
        c=batch.c[cols],
        A=sparse.csr_array(batch.A[rows][:, cols]),
        G=sparse.csr_array(batch.G[rows]),
        row_lower=batch.row_lower[rows],
        row_upper=batch.row_upper[rows],
        col_lower=batch.col_lower[cols],
        col_upper=batch.col_upper[cols],
        row_block=new_id[batch.row_block[rows]].astype(np.int64),
        col_block=new_id[batch.col_block[cols]].astype(np.int64),
        artificial=batch.artificial[cols],
        n_blocks=int(kept.sum()),
    )


def trim_basis(batch: SubproblemBatch, kept: BoolArray, basis: Basis) -> Basis:
    """The part of ``batch``'s basis that ``trim(batch, kept)`` keeps (still a basis: the
    batch is block-diagonal, so each block has its own rows' count of basic variables)."""
    return basis[0][kept[batch.col_block]], basis[1][kept[batch.row_block]]


def batch_key(fingerprints: tuple[bytes, ...], blocks: Sequence[int], penalty: float) -> bytes:
    """The name of the batch of ``blocks``: their fingerprints in order, and the penalty."""
    h = hashlib.sha1(repr(float(penalty)).encode())
    for k in blocks:
        h.update(fingerprints[k])
    return h.digest()


def block_columns(split: Index, order: IntArray) -> IntArray:
    """The program columns of the blocks ``order``'s columns, concatenated (the order in which
    the batches of ``order`` hold them, artificials left out)."""
    return split.col_order[spans(split.col_starts, order)[0]]
