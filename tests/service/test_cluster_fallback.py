"""A Ray cluster lost while serving: the fit is made again in-process and /healthz says why."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from service.solving.cluster import check_address, is_cluster_lost
from service.solving.fit_process import _fit
from solver import JointIRLDetector


class LostCluster:
    """A placement whose cluster is gone: every solve's batches raise ClusterLostError."""

    name, nodes, cpus = "ray", 1, 2.0

    def backend(self, *args: Any) -> Any:
        from solver.ray_batches import ClusterLostError

        raise ClusterLostError("Ray cluster lost during a round: ActorDiedError: gone")


def lost_cluster_detector(
    rng: np.random.Generator, N: int = 40, n: int = 8, m: int = 3
) -> tuple[JointIRLDetector, tuple[Any, ...]]:
    """A decomposing detector on a lost cluster and random inputs (P, policies, counts)."""
    pytest.importorskip("ray")
    P = rng.random((m, n, n)) + 0.1
    P /= P.sum(axis=2, keepdims=True)
    pis = np.where(rng.random((N, n)) < 0.5, rng.integers(0, m, (N, n)), -1)
    pis[:, 0] = rng.integers(0, m, N)  # every agent visits a state
    Q = np.zeros((N, n, m), dtype=np.int64)
    i, s = np.nonzero(pis >= 0)
    Q[i, s, pis[i, s]] = rng.integers(1, 20, i.size)
    det = JointIRLDetector(score="regret", solver="benders", placement=LostCluster())
    return det, (P, pis, Q)


def test_a_lost_cluster_refits_in_process_and_keeps_the_reason(rng: np.random.Generator) -> None:
    det, args = lost_cluster_detector(rng)
    _fit(det, *args[:2], counts=args[2])
    assert det.placement is None and det.solve_.backend == "threads"
    assert "Ray cluster lost during a round" in det.cluster_lost_
    local = JointIRLDetector(score="regret", solver="benders")
    local.fit(*args[:2], counts=args[2])
    np.testing.assert_array_equal(det.labels_, local.labels_)


def test_the_worker_reports_the_lost_cluster(rng: np.random.Generator) -> None:
    from service.ingest.store import TrajectoryStore
    from service.settings import Settings
    from service.solving.worker import SolveWorker
    from solver.discretize import Discretization

    det, args = lost_cluster_detector(rng)
    worker = SolveWorker(TrajectoryStore(Discretization(), 300.0), Settings(), detector=det)
    assert worker.cluster_problem is None
    _fit(det, *args[:2], counts=args[2])
    problem: Any = worker.cluster_problem
    assert problem.startswith("solver cluster lost: Ray cluster lost during a round")


def test_addresses() -> None:
    for ok in ("local", "auto", "10.0.0.5:6379", "head.example:10001", "ray://head:10001"):
        assert check_address(ok) == ok
    for bad in ("", "localhost", "10.0.0.5", "http://x:1", "a b:1"):
        with pytest.raises(ValueError, match="expected 'local', 'auto' or host:port"):
            check_address(bad)
    assert not is_cluster_lost(RuntimeError("ClusterLostError"))
