"""The decomposition's batches on Ray actors (solver.ray_batches): the local optimum, cold and
after churn; churn ships only new batches; a killed actor's batches are sent again."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from solver_cases import policy_counts
from test_decompose import _pool, _program

from solver import JointIRLDetector
from solver.decompose import BendersSolver

ray = pytest.importorskip("ray")
from solver.ray_batches import RayBatches, RayPlacement  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster() -> Iterator[None]:
    """One local Ray instance for the module (starting one takes about 6 s)."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture
def placement(cluster: None) -> Iterator[RayPlacement]:
    p = RayPlacement()
    yield p
    p.close()


def _fit(det: JointIRLDetector, P: np.ndarray, pis: np.ndarray, occ: np.ndarray) -> None:
    det.fit(P, pis, counts=policy_counts(pis, occ, P.shape[0]))


@pytest.mark.parametrize("N", [60, 400])  # 400: the cold solve starts from a sample
def test_ray_gives_the_local_optimum_cold_and_after_churn(
    N: int, placement: RayPlacement, rng: np.random.Generator
) -> None:
    P, pis, occ = _pool(rng, N + N // 10)
    kw: dict[str, Any] = {"solver": "benders", "warm_start": True, "score": "regret"}
    here, there = JointIRLDetector(**kw), JointIRLDetector(**kw, placement=placement)
    for part in (slice(0, N), slice(N // 10, N + N // 10)):  # cold, then 10 % replaced
        for det in (here, there):
            _fit(det, P, pis[part], occ[part])
        assert here.solve_.backend == "threads" and there.solve_.backend == "ray"
        assert there.solve_.status == "optimal" and there.solve_.cpus == 2.0
        assert there.solve_.objective == pytest.approx(here.solve_.objective, rel=1e-6)
        np.testing.assert_allclose(there.r0_, here.r0_, atol=1e-4)
        np.testing.assert_array_equal(there.labels_, here.labels_)
        assert there.solve_.transfer_seconds > 0.0 and there.solve_.retried_batches == 0


def test_churn_ships_only_the_new_blocks_batches(
    placement: RayPlacement, rng: np.random.Generator
) -> None:
    P, pis, occ = _pool(rng, 330)
    solver = BendersSolver(batch_size=20, sample=0, placement=placement)
    solver.solve(_program(P, pis[:300], occ[:300]), agents=300)
    assert solver.stats is not None
    first = solver.stats.shipped_batches
    lp = _program(P, pis[30:], occ[30:])  # 30 left, 30 arrived
    _, info = solver.solve(lp, agents=300)
    shipped = solver.stats.shipped_batches
    assert first >= 10 and 1 <= shipped <= 2  # the 30 arrivals: 20 to a batch
    _, cold = BendersSolver(batch_size=20, sample=0).solve(lp, agents=300)
    assert info.objective == pytest.approx(cold.objective, rel=1e-6)


def test_an_actor_killed_during_a_solve_has_its_batches_sent_again(
    placement: RayPlacement, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    P, pis, occ = _pool(rng, 80)
    lp = _program(P, pis, occ)
    pid = placement.pids()[0]
    rounds = [0]
    solve = RayBatches.solve

    def kill_after_the_first_round(self: RayBatches, y: np.ndarray) -> Any:
        rounds[0] += 1
        if rounds[0] == 2:  # mid-solve: the first actor's process dies with its batches
            os.kill(pid, signal.SIGKILL)
        return solve(self, y)

    monkeypatch.setattr(RayBatches, "solve", kill_after_the_first_round)
    _, info = BendersSolver(batch_size=10, placement=placement).solve(lp, agents=80)
    monkeypatch.undo()
    assert rounds[0] > 2 and info.status == "optimal"
    assert info.retried_batches > 0
    assert pid not in placement.pids()  # the actor was restarted: a new process
    _, local = BendersSolver(batch_size=10).solve(lp, agents=80)
    assert info.objective == pytest.approx(local.objective, rel=1e-6)
