"""Grouping per-sample observation lists into batches of simulated time (pure)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator

from observations.record import Observation


def batches(
    samples: Iterable[list[Observation]], batch_seconds: float, sample_period_s: float
) -> Iterator[list[Observation]]:
    """Concatenate consecutive samples so that each batch spans ``batch_seconds`` of simulated
    time: samples at t in [t0, t0 + batch_seconds). The last batch may be shorter."""
    batch: list[Observation] = []
    start: float | None = None
    for obs in samples:
        if not obs:
            continue
        t = obs[0].t
        start = t if start is None else start
        batch.extend(obs)
        if t + sample_period_s - start >= batch_seconds - 1e-9:
            yield batch
            batch, start = [], None
    if batch:
        yield batch
