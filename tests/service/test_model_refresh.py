"""service.solving.model_refresh: when the worker's transition model is re-estimated, and what
it is."""

from __future__ import annotations

import numpy as np
import pytest

from detection.defaults import DEFAULT_PIPELINE
from detection.pipeline import TransitionModel
from service.solving.model_refresh import ModelRefresh

N, M = DEFAULT_PIPELINE.disc.n_states, DEFAULT_PIPELINE.disc.n_actions


def counts(seed: int, total: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    flat = rng.multinomial(total, np.full(N * M * N, 1.0 / (N * M * N)))
    return flat.reshape(N, M, N).astype(np.int64)


def test_the_first_estimate_is_the_window_s_own_model() -> None:
    D = counts(0, 5000)
    m = ModelRefresh(DEFAULT_PIPELINE, refresh_s=300.0)
    np.testing.assert_array_equal(m.P(D, 40, 10.0), TransitionModel(DEFAULT_PIPELINE, D, 40).P())
    assert m.estimates == 1


def test_held_between_refreshes_then_re_estimated() -> None:
    m = ModelRefresh(DEFAULT_PIPELINE, refresh_s=300.0)
    first = m.P(counts(0, 5000), 40, 100.0)
    later = counts(1, 6000)  # other counts, not twice as many, within the refresh period
    assert m.P(later, 40, 399.0) is first
    assert m.estimates == 1
    again = m.P(later, 40, 400.0)  # 300 s after the estimate
    assert m.estimates == 2
    np.testing.assert_array_equal(again, TransitionModel(DEFAULT_PIPELINE, later, 40).P())


def test_a_window_that_doubled_gets_a_new_model() -> None:
    """At start-up the window fills: the first seconds' P is not kept for a whole period."""
    m = ModelRefresh(DEFAULT_PIPELINE, refresh_s=300.0)
    m.P(counts(0, 1000), 10, 10.0)
    m.P(counts(1, 1999), 20, 20.0)
    assert m.estimates == 1
    m.P(counts(2, 2000), 20, 21.0)
    assert m.estimates == 2


def test_time_going_backwards_re_estimates() -> None:
    m = ModelRefresh(DEFAULT_PIPELINE, refresh_s=300.0)
    m.P(counts(0, 1000), 10, 500.0)
    m.P(counts(1, 1000), 10, 20.0)  # a new simulation run restarts the clock
    assert m.estimates == 2


def test_refresh_zero_estimates_at_every_solve() -> None:
    m = ModelRefresh(DEFAULT_PIPELINE, refresh_s=0.0)
    D = counts(0, 1000)
    m.P(D, 10, 1.0)
    m.P(D, 10, 1.0)
    assert m.estimates == 2


def test_a_negative_period_is_refused() -> None:
    with pytest.raises(ValueError, match="refresh_s"):
        ModelRefresh(DEFAULT_PIPELINE, refresh_s=-1.0)
