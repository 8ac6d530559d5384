"""The stream's clock on the store: a stray t moves nothing, a resumed stream moves it
(over HTTP and across a restart: test_clock_http.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from observations.record import Observation
from service.ingest.batches import BatchError
from service.ingest.clock import EVIDENCE_BATCHES, ClockRule
from service.ingest.persist import DB_FILE, ObservationLog, restore
from service.ingest.store import TrajectoryStore
from solver.discretize import Discretization


def _obs(agent: str, t: float) -> Observation:
    return Observation(agent, t, 30.0, 0)


def _traffic(t0: float, seconds: int, agents: int = 5, prefix: str = "v") -> list[Observation]:
    """``agents`` agents sampled every second from ``t0`` on, in time order."""
    return [_obs(f"{prefix}{k}", t0 + dt) for dt in range(seconds) for k in range(agents)]


def _store(skew: float = 60.0, quorum: int = 3) -> TrajectoryStore:
    return TrajectoryStore(Discretization(), window_s=300.0, max_skew_s=skew, clock_quorum=quorum)


def _refused(store: TrajectoryStore, batch: list[Observation]) -> BatchError:
    before = store.snapshot()
    with pytest.raises(BatchError) as err:
        store.add(batch)
    after = store.snapshot()
    assert (after.version, after.window_end, after.n_samples) == (
        before.version,
        before.window_end,
        before.n_samples,
    )
    assert err.value.reason == "clock" and err.value.field == "t"
    return err.value


def test_a_lone_first_sample_does_not_start_the_clock() -> None:
    store = _store()
    err = _refused(store, [_obs("a", 1e9)])
    assert "store is empty" in err.message and "3 are needed" in err.message
    assert store.snapshot().window_end is None
    assert store.add(_traffic(0.0, 200, agents=20)) == 4000  # the real traffic starts it
    snap = store.snapshot()
    assert (snap.window_start, snap.window_end, snap.n_agents) == (0.0, 199.0, 20)


def test_a_few_samples_of_one_agent_do_not_move_the_clock_however_many() -> None:
    store = _store()
    store.add(_traffic(0.0, 100))
    for _ in range(2 * EVIDENCE_BATCHES):  # its refusals pile up as evidence: still one agent
        _refused(store, [_obs("stray", 1e9 + k) for k in range(50)])
    assert store.snapshot().window_end == 99.0


def test_within_the_skew_one_agent_moves_the_clock_and_exactly_the_skew_is_within() -> None:
    store = _store()
    store.add(_traffic(0.0, 101, agents=3))
    assert store.add([_obs("b", 160.0)]) == 1
    err = _refused(store, [_obs("c", 220.5)])
    assert "more than 60 s ahead" in err.message and "clock (160 s" in err.message


def test_traffic_after_a_quiet_hour_is_accepted_in_its_first_batch() -> None:
    store = _store()
    store.add(_traffic(0.0, 100))
    _refused(store, [_obs("stray", 1e9)])
    assert store.add(_traffic(3700.0, 10)) == 50  # 5 agents agree on the new time
    snap = store.snapshot()
    assert (snap.window_start, snap.window_end, snap.n_agents) == (3700.0, 3709.0, 5)
    assert snap.last_gap == (99.0, 3700.0)  # the hole the clock jumped over (the page marks it)
    _refused(store, [_obs("stray", 1e9 + 1)])
    assert store.snapshot().window_end == 3709.0


def test_one_agent_at_a_time_resumes_once_the_quorum_has_been_seen() -> None:
    store = _store()
    store.add(_traffic(0.0, 100))
    _refused(store, [_obs("a", 3700.0)])
    err = _refused(store, [_obs("b", 3701.0)])
    assert "only 2 distinct agent(s)" in err.message
    assert store.add([_obs("c", 3702.0)]) == 1  # a, b (refused) and c agree within 60 s
    assert store.add([_obs("a", 3703.0)]) == 1  # within the skew: no quorum asked
    assert store.snapshot().window_end == 3703.0


def test_refusals_far_from_the_new_time_are_no_evidence_for_it() -> None:
    store = _store()
    store.add(_traffic(0.0, 100))
    _refused(store, [_obs("a", 1e9)])
    _refused(store, [_obs("b", 2e9)])
    _refused(store, [_obs("c", 3700.0)])  # a and b are not within 60 s of 3700
    assert store.snapshot().window_end == 99.0


def test_an_accepted_batch_clears_the_evidence() -> None:
    store = _store()
    store.add(_traffic(0.0, 100))
    _refused(store, [_obs("a", 3700.0)])
    _refused(store, [_obs("b", 3700.0)])
    store.add([_obs("v0", 100.0)])  # the old stream goes on: a and b are forgotten
    _refused(store, [_obs("c", 3701.0)])


def test_a_mixed_batch_names_the_stray_and_stores_nothing() -> None:
    store = _store()
    store.add(_traffic(10.0, 1))
    batch = [_obs("v0", 11.0), _obs("v1", 12.0), _obs("c", 5e6), _obs("v3", 13.0)]
    assert _refused(store, batch).index == 2
    snap = store.snapshot()
    assert snap.n_samples == 5 and snap.window_end == 10.0


def test_a_batch_in_time_order_may_span_more_than_the_skew() -> None:
    # the clock advances through the batch's samples in time order (whatever their order in the
    # batch): a long recording is accepted, a hole of more than the skew needs the quorum
    store = _store(skew=5.0)
    store.add(_traffic(0.0, 1, agents=3))
    long = [_obs(f"v{k % 3}", 1.0 + k) for k in range(100)]  # 100 s in steps of 1 s
    long.sort(key=lambda o: (o.agent_id, o.t))  # by agent, not by time
    assert store.add(long) == 100 and store.snapshot().window_end == 100.0
    err = _refused(store, [_obs("v0", 104.0), _obs("b", 111.0), _obs("c", 105.0)])
    assert err.index == 1  # hole 105 -> 111, and only b at 111


def test_the_first_batch_needs_the_quorum_at_its_start_and_at_each_hole() -> None:
    store = _store()
    assert _refused(store, [_obs("a", 1e6), _obs("b", 1e6 + 1), _obs("c", 1e6 + 99)]).index == 0
    assert _refused(store, _traffic(1e6, 3) + [_obs("z", 1e9)]).index == 15
    assert store.add(_traffic(1e6, 3)) == 15


def test_quorum_one_lets_any_sample_jump() -> None:
    store = _store(quorum=1)
    store.add([_obs("a", 0.0)])
    assert store.add([_obs("a", 1e9)]) == 1 and store.snapshot().window_end == 1e9


def test_a_vouched_batch_needs_no_quorum() -> None:
    store = _store()
    assert store.add([_obs("r0.veh1", 0.0)], vouched=True) == 1
    assert store.snapshot().window_end == 0.0


def test_without_a_bound_any_t_is_accepted() -> None:
    store = TrajectoryStore(Discretization(), window_s=300.0)
    store.add([_obs("a", 0.0)])
    assert store.add([_obs("a", 1e9)]) == 1


def test_the_rule_checks_its_settings() -> None:
    with pytest.raises(ValueError, match="quorum"):
        ClockRule(60.0, 0)
    with pytest.raises(ValueError, match="max_skew_s"):
        ClockRule(0.0, 3)


def _random_batches(rng: np.random.Generator, n: int) -> list[list[Observation]]:
    """A stream with strays, quiet stretches, and resumptions by one agent at a time or many."""
    out: list[list[Observation]] = []
    t = 0.0
    for _ in range(n):
        kind = rng.choice(["go on", "stray", "resume", "one agent"], p=[0.4, 0.2, 0.2, 0.2])
        if kind == "go on":
            out.append(_traffic(t, 5, agents=int(rng.integers(1, 6))))
            t += 5.0
        elif kind == "stray":
            out.append([_obs(f"s{int(rng.integers(3))}", float(rng.uniform(1e6, 1e9)))])
        elif kind == "resume":
            t += float(rng.uniform(100.0, 5000.0))
            out.append(_traffic(t, 5, agents=int(rng.integers(1, 6)), prefix=f"r{len(out)}."))
            t += 5.0
        else:
            t += float(rng.uniform(0.0, 200.0))
            out.append([_obs(f"o{int(rng.integers(4))}.{len(out)}", t)])
    return out


def _decide(store: TrajectoryStore, batch: list[Observation]) -> tuple[int, str]:
    try:
        return store.add(batch), ""
    except BatchError as e:
        return e.index, e.message


def test_a_restart_at_any_point_makes_the_same_decisions(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    batches = _random_batches(rng, 300)
    memory = _store()
    expected = [_decide(memory, b) for b in batches]
    assert 30 < sum(1 for _, why in expected if why) < 270  # both kinds of decision are many

    db = ObservationLog(tmp_path / DB_FILE)
    store = TrajectoryStore(Discretization(), 300.0, max_skew_s=60.0, journal=db)
    got = []
    for b in batches:
        if rng.random() < 0.2:  # the process dies here; a new one rebuilds from the database
            db.close()
            db = ObservationLog(tmp_path / DB_FILE)
            store = TrajectoryStore(Discretization(), 300.0, max_skew_s=60.0, journal=db)
            restore(store, db)
        got.append(_decide(store, b))
    db.close()
    assert got == expected
    a, b = memory.snapshot(), store.snapshot()
    assert (a.window_start, a.window_end, a.n_samples, a.agent_ids) == (
        b.window_start,
        b.window_end,
        b.n_samples,
        b.agent_ids,
    )
