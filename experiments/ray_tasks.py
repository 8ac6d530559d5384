"""Functions as Ray tasks, each in a fresh worker process, retried, failures reported.

``run_tasks(fn, calls, retries)`` submits ``fn(*args)`` for every ``args`` of ``calls`` as a
Ray task (``max_calls=1``: each in a worker process of its own, as libsumo needs one
simulation per process) and yields ``(index, value)`` as they finish; a call that raised is
retried ``retries`` times (``retry_exceptions``), as is one whose worker died, and then yields
``(index, TaskFailed)``: never dropped. The caller connects (``service.solving.cluster.connect``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

RETRIES = 2  # attempts after the first


@dataclass(frozen=True)
class TaskFailed:
    """A call that failed on every attempt: what it raised last."""

    error: str
    attempts: int


def run_tasks(
    fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]], retries: int = RETRIES
) -> Iterator[tuple[int, Any]]:
    """``(index, fn(*calls[index]))`` in the order they finish; ``TaskFailed`` for a call
    that failed ``1 + retries`` times."""
    import ray
    from ray.exceptions import RayError

    task = ray.remote(num_cpus=1, max_calls=1, max_retries=retries, retry_exceptions=True)(fn)
    refs = {task.remote(*args): i for i, args in enumerate(calls)}
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        ref = ready[0]
        try:
            yield refs[ref], ray.get(ref)
        except RayError as e:
            cause = e.cause if hasattr(e, "cause") and e.cause is not None else e
            yield refs[ref], TaskFailed(f"{type(cause).__name__}: {cause}", 1 + retries)
