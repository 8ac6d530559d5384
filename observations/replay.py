"""Replaying a recording at a pace: observations in batches of simulated time, each batch
released when its last sample is due on the wall clock."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator

from observations.record import Observation


def paced_batches(
    observations: Iterable[Observation],
    *,
    batch_seconds: float = 1.0,
    pace: float | None = None,
    max_batch: int = 5000,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> Iterator[list[Observation]]:
    """Batches of the time-ordered ``observations`` covering ``batch_seconds`` [s] of recording
    each (at most ``max_batch`` observations); with ``pace`` (speed-up against real time, e.g. 1
    for real time, 10 for ten times faster) a batch waits until ``(t_last - t_first) / pace``
    seconds after the first batch; without it every batch goes at once.

    When reading fails midway, the batch under way is yielded before the error propagates."""
    if not batch_seconds > 0:
        raise ValueError(f"batch_seconds must be > 0, got {batch_seconds:g}")
    if pace is not None and not pace > 0:
        raise ValueError(f"pace must be > 0, got {pace:g}")
    batch: list[Observation] = []
    t_first: float | None = None
    wall_first = 0.0
    batch_end = 0.0

    def due(t: float) -> None:
        if pace is not None and t_first is not None:
            wait = wall_first + (t - t_first) / pace - clock()
            if wait > 0:
                sleep(wait)

    try:
        for o in observations:
            if t_first is None:
                t_first, wall_first, batch_end = o.t, clock(), o.t + batch_seconds
            if batch and (o.t >= batch_end or len(batch) >= max_batch):
                due(batch[-1].t)
                yield batch
                batch = []
                if o.t >= batch_end:
                    batch_end = o.t + batch_seconds
            batch.append(o)
    except Exception:  # the rows read before an error still go out
        if batch:
            due(batch[-1].t)
            yield batch
        raise
    if batch:
        due(batch[-1].t)
        yield batch
