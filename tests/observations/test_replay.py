"""paced_batches: batches of recorded time, released on a (fake) wall clock at the pace."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from observations.record import Observation
from observations.replay import paced_batches


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.now += s


def _obs(times: list[float]) -> list[Observation]:
    return [Observation(f"v{k}", t, 20.0, 0) for k, t in enumerate(times)]


def test_batches_cover_batch_seconds_and_wait_for_their_last_sample() -> None:
    clock = FakeClock()
    times = [0.0, 0.5, 1.0, 1.9, 2.0, 7.0]
    got = []
    for b in paced_batches(
        _obs(times), batch_seconds=1.0, pace=2.0, clock=clock, sleep=clock.sleep
    ):
        got.append(([o.t for o in b], clock.now))
    # each batch leaves when its last sample is due: (t_last - 0) / 2 after the start
    assert got == [([0.0, 0.5], 100.25), ([1.0, 1.9], 100.95), ([2.0], 101.0), ([7.0], 103.5)]


def test_without_pace_nothing_waits_and_max_batch_splits() -> None:
    clock = FakeClock()
    batches = list(paced_batches(_obs([0.0] * 5), max_batch=2, clock=clock, sleep=clock.sleep))
    assert [len(b) for b in batches] == [2, 2, 1] and clock.slept == []


def test_the_batch_under_way_goes_out_before_a_reading_error() -> None:
    def failing() -> Iterator[Observation]:
        yield from _obs([0.0, 0.1])
        raise ValueError("bad row")

    got: list[list[Observation]] = []
    with pytest.raises(ValueError, match="bad row"):
        got.extend(paced_batches(failing(), batch_seconds=10.0))
    assert [len(b) for b in got] == [2]


def test_a_pace_must_be_positive() -> None:
    with pytest.raises(ValueError, match="pace must be > 0"):
        list(paced_batches(_obs([0.0]), pace=0.0))
