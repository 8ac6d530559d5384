"""The decomposition's subproblem batches on Ray actors (``solver.decompose``'s ``placement``).

Imported only when a Ray cluster is asked for (nothing else in ``solver`` imports ray). The
caller connects first (``ray.init``: the service, ``tas``, the benchmarks) and hands a
``RayPlacement`` to ``BendersSolver``; this module does no connecting of its own.

``RayPlacement`` starts one ``BatchActor`` per CPU of the cluster (at least one). Each actor
holds a partition of the batches, each a warm ``solver.held.WarmBatch``, as
``solver.held.LocalPlacement`` does in-process. A batch is sent once, by its
``placement.batch_key``, to the actor with the fewest blocks; per round an actor gets only y
and its keys and returns its batches' cuts and primal values. The next solve keeps every held
batch with enough of its blocks still in the program (``placement.plan``; the actor trims the
blocks that left from its own copy), so churn ships only the batches of the new blocks; a batch
the last two solves did not use is dropped.

Faults: the actors are declared with ``MAX_RESTARTS`` restarts and as many task retries, so
Ray restarts an actor whose process (or node) died and re-runs the call in flight. A restarted
actor has run its constructor again and holds nothing: it answers with the keys it misses, and
the backend sends those batches again (cold: their bases died with the process) and counts
them (``retried``). An actor that cannot be restarted, or a call that outlives
``CALL_TIMEOUT_S``, raises ``ClusterLostError``: the caller decides what to do (the service
falls back to solving in-process).
"""

from __future__ import annotations

import os
import time
from collections import deque
from typing import Any

import numpy as np
import ray
from numpy.typing import NDArray
from ray.exceptions import RayError, RayTaskError

from solver.held import WarmBatch
from solver.placement import batch_key, plan, trim, trim_basis
from solver.subproblems import BatchResult, BlockSource, SubproblemBatch

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Basis = tuple[IntArray, IntArray]
BoolArray = NDArray[np.bool_]
MAX_RESTARTS = 4  # restarts of one actor (and retries of its call in flight) before giving up
CALL_TIMEOUT_S = 120.0  # a round, or a shipment, that takes longer reads as a lost cluster
GENERATIONS = 2  # solves whose batches the actors keep (the sample's and the full program's)


class ClusterLostError(RuntimeError):
    """The Ray cluster stopped answering (an actor beyond its restarts, a lost head, a call
    past ``CALL_TIMEOUT_S``); the message says which and why."""


class BatchActor:
    """Batches by key, each a ``solver.held.WarmBatch`` (a Ray actor's state: gone when its
    process dies; the constructor starts it empty)."""

    def __init__(self) -> None:
        self._held: dict[bytes, WarmBatch] = {}

    def pid(self) -> int:
        return os.getpid()

    def sync(
        self,
        keep: list[bytes],
        new: list[tuple[bytes, SubproblemBatch, Basis | None]],
        trims: list[tuple[bytes, bytes, BoolArray]],
    ) -> int:
        """Trim held batches (old key, new key, which blocks stay), drop the batches not in
        ``keep``, take the ``new`` ones; how many it holds."""
        for old, key, kept in trims:
            got = self._held.get(old)
            if got is None:  # lost with a restart: the driver sends it again
                continue
            basis = got.basis()
            kept_basis = trim_basis(got.batch, kept, basis) if basis is not None else None
            self._held[key] = WarmBatch(trim(got.batch, kept), kept_basis)
        wanted = set(keep) | {key for key, _, _ in new}
        self._held = {k: v for k, v in self._held.items() if k in wanted}
        for key, batch, basis in new:
            self._held[key] = WarmBatch(batch, basis)
        return len(self._held)

    def solve(
        self, y: FloatArray, keys: list[bytes]
    ) -> tuple[Packed | None, list[bytes], float, float, int]:
        """The batches ``keys`` at y: (their results packed, [], seconds solving, CPU seconds,
        HiGHS runs); or (None, the keys it does not hold, 0, 0, 0) when some are missing (a
        restarted actor holds none)."""
        missing = [k for k in keys if k not in self._held]
        if missing:
            return None, missing, 0.0, 0.0, 0
        t0, c0 = time.perf_counter(), time.process_time()
        held = [self._held[key] for key in keys]
        runs = sum(w.calls for w in held)
        out = pack([w.solve(y) for w in held])
        runs = sum(w.calls for w in held) - runs
        return out, [], time.perf_counter() - t0, time.process_time() - c0, runs

    def bases(self, keys: list[bytes]) -> list[Basis | None]:
        """The last bases of the batches ``keys`` (None for one not held or without)."""
        out: list[Basis | None] = []
        for key in keys:
            got = self._held.get(key)
            out.append(None if got is None else got.basis())
        return out


# a round's results of one actor as a few arrays (one pickled object each, not five per batch):
# statuses, iterations, blocks and columns per batch, then q, g, infeasibility and u of all
Packed = tuple[
    tuple[str, ...], IntArray, IntArray, IntArray, FloatArray, FloatArray, FloatArray, FloatArray
]


def pack(results: list[BatchResult]) -> Packed:
    """Batch results as ``Packed`` (their bases are not carried: a round's have none)."""
    if not results:
        none = np.zeros(0)
        return (
            (),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            none,
            none,
            none,
            none,
        )
    return (
        tuple(r.status for r in results),
        np.array([r.iterations for r in results], dtype=np.int64),
        np.array([r.q.size for r in results], dtype=np.int64),
        np.array([r.u.size for r in results], dtype=np.int64),
        np.concatenate([r.q for r in results]),
        np.concatenate([r.g for r in results]),
        np.concatenate([r.infeasibility for r in results]),
        np.concatenate([r.u for r in results]),
    )


def unpack(packed: Packed) -> list[BatchResult]:
    """The batch results of ``pack`` (views into its arrays)."""
    status, its, nq, nu, q, g, infeas, u = packed
    qa = np.concatenate([[0], np.cumsum(nq)])
    ua = np.concatenate([[0], np.cumsum(nu)])
    return [
        BatchResult(st, q[a:b], g[a:b], infeas[a:b], u[c:d], int(it), None)
        for st, it, a, b, c, d in zip(status, its, qa[:-1], qa[1:], ua[:-1], ua[1:], strict=True)
    ]


def _get(refs: list[Any], what: str) -> list[Any]:
    """``ray.get`` whose cluster failures (not the actors' own exceptions) raise
    ``ClusterLostError`` naming ``what`` was waited for."""
    try:
        return list(ray.get(refs, timeout=CALL_TIMEOUT_S))
    except RayTaskError:
        raise
    except (RayError, ConnectionError) as e:
        raise ClusterLostError(f"Ray cluster lost during {what}: {type(e).__name__}: {e}") from e


class RayPlacement:
    """Actors that keep batches between solves (``solver.placement.Placement``); the
    driver keeps a copy of every batch it placed (to trim it as the actor does, and to
    send it again to an actor that lost it)."""

    name = "ray"

    def __init__(self, actors: int | None = None) -> None:
        if not ray.is_initialized():
            raise ClusterLostError("RayPlacement: not connected to a Ray cluster (ray.init)")
        resources = ray.cluster_resources()
        self.cpus = float(resources.get("CPU", 0.0))
        nodes: list[dict[str, Any]] = ray.nodes()  # type: ignore[no-untyped-call]
        self.nodes = sum(1 for n in nodes if n.get("Alive"))
        n = actors if actors is not None else max(int(self.cpus), 1)
        remote = ray.remote(num_cpus=1, max_restarts=MAX_RESTARTS, max_task_retries=MAX_RESTARTS)
        cls = remote(BatchActor)
        self.actors: list[Any] = [cls.remote() for _ in range(n)]
        self.where: dict[bytes, int] = {}  # batch key -> its actor
        self.members: dict[bytes, tuple[bytes, ...]] = {}  # batch key -> blocks' fingerprints
        self.batches: dict[bytes, SubproblemBatch] = {}  # batch key -> the batch (a copy)
        self.generations: deque[set[bytes]] = deque(maxlen=GENERATIONS)
        self.penalty: float | None = None
        # trims planned and not sent yet, per actor: the next sync of any backend sends them
        # first, so that each actor trims its own copy before it drops the untrimmed one
        self.trims: dict[int, list[tuple[bytes, bytes, BoolArray]]] = {}
        self.pids()  # the actors are up (their processes started, solver imported) or it raises

    def backend(self, source: BlockSource, size: int) -> tuple[RayBatches, list[list[int]]]:
        penalty = source.penalty
        if penalty != self.penalty:  # the held batches priced their artificials otherwise
            self.where, self.members, self.batches = {}, {}, {}
            self.penalty = penalty
        fps = source.fingerprints
        planned: list[tuple[bytes, SubproblemBatch | None, list[int]]] = []
        for pl in plan(self.members, fps, size):
            batch: SubproblemBatch | None
            if pl.held is not None and pl.kept is not None and pl.kept.all():
                key, batch = pl.held, self.batches[pl.held]
            elif pl.held is not None and pl.kept is not None:
                key, batch = (
                    batch_key(fps, pl.blocks, penalty),
                    trim(self.batches[pl.held], pl.kept),
                )
                self.trims.setdefault(self.where[pl.held], []).append((pl.held, key, pl.kept))
                self.where[key] = self.where[pl.held]
            else:
                key = batch_key(fps, pl.blocks, penalty)
                batch = self.batches.get(key)
            planned.append((key, batch, pl.blocks))
        build = [i for i, (_, b, _) in enumerate(planned) if b is None]
        made = iter(source.batches([planned[i][2] for i in build]))
        out = RayBatches(self)
        groups = []
        for key, got, blocks in planned:
            batch = got if got is not None else next(made)
            self.members[key] = tuple(fps[k] for k in blocks)
            self.batches[key] = batch
            out.add(key, batch)
            groups.append(blocks)
        self._forget(set(out.keys))
        return out, groups

    def _forget(self, keys: set[bytes]) -> None:
        """Drop (here; the actors at their next sync) the batches of neither this backend
        nor the one before (a solve's sample or arrivals, and its full rounds)."""
        self.generations.append(keys)
        live = set().union(*self.generations)
        for key in [k for k in self.members if k not in live]:
            self.where.pop(key, None)
            del self.members[key], self.batches[key]

    def pids(self) -> list[int]:
        """The actors' process ids (for fault tests)."""
        return [int(p) for p in _get([a.pid.remote() for a in self.actors], "pid")]

    def close(self) -> None:
        """End the actors (the connection stays: it is the caller's)."""
        for a in self.actors:
            ray.kill(a)
        self.actors, self.where, self.members, self.batches, self.trims = [], {}, {}, {}, {}


class RayBatches:
    """One solve's batches on a ``RayPlacement`` (``solver.placement.RemoteBatches``)."""

    def __init__(self, p: RayPlacement) -> None:
        self._p = p
        self.batches: list[SubproblemBatch] = []
        self.keys: list[bytes] = []
        self._start: dict[int, Basis] = {}  # bases for the batches not on an actor yet
        self._bases: list[Basis | None] | None = None
        self._synced = False
        self.transfer_s = 0.0
        self.cpu_s = 0.0  # the actors' CPU seconds solving
        self.calls = 0  # HiGHS runs on the actors
        self.skipped = 0  # batch answers without a run
        self.retried = 0
        self.shipped = 0

    def add(self, key: bytes, batch: SubproblemBatch) -> None:
        self.keys.append(key)
        self.batches.append(batch)

    def wants_basis(self, i: int) -> bool:
        return self.keys[i] not in self._p.where  # a held batch's own basis is at least as warm

    def set_basis(self, i: int, basis: Basis) -> None:
        if self.wants_basis(i):
            self._start[i] = basis

    def basis(self, i: int) -> Basis | None:
        if self._bases is None:  # one call per actor for all of them
            self._bases = [None] * len(self.batches)
            groups = self._groups()
            refs = [self._p.actors[a].bases.remote([self.keys[j] for j in ix]) for a, ix in groups]
            for (_, ix), got in zip(groups, _get(refs, "bases"), strict=True):
                for j, b in zip(ix, got, strict=True):
                    self._bases[j] = b
        return self._bases[i]

    def _groups(self) -> list[tuple[int, list[int]]]:
        by: dict[int, list[int]] = {}
        for i, key in enumerate(self.keys):
            by.setdefault(self._p.where[key], []).append(i)
        return sorted(by.items())

    def _sync(self) -> None:
        """Trim the held batches that lost blocks, place the new ones on the actors with the
        fewest blocks, drop those the placement forgot."""
        p = self._p
        load = [0] * len(p.actors)  # this solve's blocks per actor
        for i, key in enumerate(self.keys):
            if key in p.where:
                load[p.where[key]] += self.batches[i].n_blocks
        new: dict[int, list[tuple[bytes, SubproblemBatch, Basis | None]]] = {}
        for i, key in enumerate(self.keys):
            if key not in p.where:
                a = int(np.argmin(load))
                p.where[key] = a
                load[a] += self.batches[i].n_blocks
                new.setdefault(a, []).append((key, self.batches[i], self._start.get(i)))
        keep: dict[int, list[bytes]] = {a: [] for a in range(len(p.actors))}
        for key, a in p.where.items():
            keep[a].append(key)
        trims, p.trims = p.trims, {}
        refs = [p.actors[a].sync.remote(keep[a], new.get(a, []), trims.get(a, [])) for a in keep]
        _get(refs, "shipping the batches")
        self.shipped += sum(len(v) for v in new.values())
        self._synced = True

    def solve(self, y: FloatArray) -> list[BatchResult]:
        t0 = time.perf_counter()
        if not self._synced:
            self._sync()
        self._bases = None
        out: list[BatchResult | None] = [None] * len(self.batches)
        pending = dict(self._groups())
        computing = 0.0
        for _ in range(MAX_RESTARTS + 2):
            order = sorted(pending)
            refs = [
                self._p.actors[a].solve.remote(y, [self.keys[i] for i in pending[a]]) for a in order
            ]
            again: dict[int, list[int]] = {}
            for a, (packed, missing, seconds, cpu, runs) in zip(
                order, _get(refs, "a round"), strict=True
            ):
                if missing or packed is None:
                    again[a] = pending[a]
                    self._resend(a, set(missing))
                    continue
                res = unpack(packed)
                computing = max(computing, float(seconds))
                self.cpu_s += float(cpu)
                self.calls += int(runs)
                self.skipped += len(res) - int(runs)
                for i, r in zip(pending[a], res, strict=True):
                    out[i] = r
            if not again:
                self.transfer_s += max(time.perf_counter() - t0 - computing, 0.0)
                return [r for r in out if r is not None]
            pending = again
        raise ClusterLostError(f"actors {sorted(pending)} kept losing their batches")

    def _resend(self, a: int, missing: set[bytes]) -> None:
        """Send actor ``a`` again (cold) the batches it lost: a restarted actor holds none."""
        p = self._p
        keep = [k for k, where in p.where.items() if where == a]
        items = [(k, p.batches[k], None) for k in keep if k in missing]
        _get([p.actors[a].sync.remote(keep, items, [])], "re-sending lost batches")
        self.retried += len(items)
        self.shipped += len(items)
