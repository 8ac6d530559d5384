"""The stream's clock: a far-future t is refused and moves nothing (over HTTP: test_persist)."""

from __future__ import annotations

import pytest

from observations.record import Observation
from service.store import BatchError, TrajectoryStore
from solver.discretize import Discretization


def _obs(agent: str, t: float) -> Observation:
    return Observation(agent, t, 30.0, 0)


def _store(skew: float = 60.0) -> TrajectoryStore:
    return TrajectoryStore(Discretization(), window_s=300.0, max_skew_s=skew)


def test_the_first_sample_into_an_empty_store_may_have_any_t() -> None:
    store = _store()
    assert store.add([_obs("a", 1e9)]) == 1
    assert store.snapshot().window_end == 1e9


def test_a_sample_beyond_the_skew_is_refused_and_the_clock_stays() -> None:
    store = _store()
    store.add([_obs("a", 100.0)])
    before = store.snapshot()
    with pytest.raises(BatchError) as err:
        store.add([_obs("b", 160.5)])
    assert (err.value.index, err.value.field) == (0, "t")
    assert "more than 60 s" in err.value.message and "clock (100 s:" in err.value.message
    after = store.snapshot()
    assert (after.version, after.window_end, after.agent_ids) == (
        before.version,
        before.window_end,
        before.agent_ids,
    )
    assert store.add([_obs("b", 160.0)]) == 1  # exactly the skew ahead is accepted


def test_a_mixed_batch_names_the_skewed_item_and_stores_nothing() -> None:
    store = _store()
    store.add([_obs("a", 10.0)])
    batch = [_obs("a", 11.0), _obs("b", 12.0), _obs("c", 5e6), _obs("d", 13.0)]
    with pytest.raises(BatchError) as err:
        store.add(batch)
    assert (err.value.index, err.value.field) == (2, "t")
    snap = store.snapshot()
    assert snap.agent_ids == ("a",) and snap.n_samples == 1 and snap.window_end == 10.0


def test_a_batch_in_time_order_may_span_more_than_the_skew() -> None:
    # the clock advances through the batch's samples in time order (whatever their order in the
    # batch): a long recording is accepted, a hole of more than the skew is not
    store = _store(skew=5.0)
    store.add([_obs("a", 0.0)])
    long = [_obs(f"v{k % 3}", 1.0 + k) for k in range(100)]  # 100 s in steps of 1 s
    long.sort(key=lambda o: (o.agent_id, o.t))  # by agent, not by time
    assert store.add(long) == 100 and store.snapshot().window_end == 100.0
    with pytest.raises(BatchError) as err:
        store.add([_obs("a", 104.0), _obs("b", 111.0), _obs("c", 105.0)])  # hole 105 -> 111
    assert err.value.index == 1


def test_the_first_batch_may_start_anywhere_but_has_no_hole() -> None:
    store = _store()
    with pytest.raises(BatchError) as err:
        store.add([_obs("a", 1e6), _obs("b", 1e6 + 1), _obs("c", 1e12)])
    assert err.value.index == 2 and store.snapshot().window_end is None


def test_without_a_bound_any_t_is_accepted() -> None:
    store = TrajectoryStore(Discretization(), window_s=300.0)
    store.add([_obs("a", 0.0)])
    assert store.add([_obs("a", 1e9)]) == 1
