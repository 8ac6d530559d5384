"""Cells as Ray tasks (experiments.ray_tasks): a failing call is retried, then reported."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from experiments.ray_tasks import TaskFailed, run_tasks

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster() -> Iterator[None]:
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    # the workers cannot import this test module: its functions travel by value
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield
    ray.shutdown()


def flaky(x: int, marks: str, fails: int) -> tuple[int, int]:
    """Fails ``fails`` times (counted in files under ``marks``), then returns (x^2, its pid)."""
    seen = len(list(Path(marks).glob(f"{x}-*")))
    (Path(marks) / f"{x}-{seen}").touch()
    if seen < fails:
        raise ValueError(f"attempt {seen} of {x} fails")
    return x * x, os.getpid()


def test_each_call_runs_in_its_own_process_and_a_failure_is_retried_then_reported(
    cluster: None, tmp_path: Path
) -> None:
    calls = [(1, str(tmp_path), 0), (2, str(tmp_path), 1), (3, str(tmp_path), 5)]
    got = dict(run_tasks(flaky, calls, retries=2))  # by index into calls
    assert got[0][0] == 1 and got[1][0] == 4  # the second succeeded on its second attempt
    assert got[0][1] != got[1][1]  # max_calls=1: a fresh worker process per call
    failed = got[2]
    assert isinstance(failed, TaskFailed) and failed.attempts == 3
    assert "ValueError" in failed.error and "attempt 2 of 3 fails" in failed.error
    assert len(list(tmp_path.glob("3-*"))) == 3  # tried three times, then reported
