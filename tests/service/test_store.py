"""The windowed trajectory store: eviction, incremental counts, all-or-nothing batches."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from observations.record import Observation
from service.ingest.batches import BatchError, validate_batch
from service.ingest.store import TrajectoryStore
from solver.discretize import Discretization, count_actions, count_transitions


def _obs(agent: str, t: float, rng: np.random.Generator) -> Observation:
    has_leader = rng.random() < 0.7
    return Observation(
        agent_id=agent,
        t=t,
        speed=float(rng.uniform(20.0, 36.0)),
        lane=int(rng.integers(0, 3)),
        accel=None if rng.random() < 0.3 else float(rng.normal(0.0, 1.0)),
        leader_id="lead" if has_leader else None,
        leader_speed=float(rng.uniform(20.0, 36.0)) if has_leader else None,
        gap=float(rng.uniform(0.0, 150.0)) if has_leader else None,
    )


def _recount(
    disc: Discretization, history: dict[str, list[Observation]], cutoff: float
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """D and Q_i from scratch over the samples with t >= cutoff."""
    n, m = disc.n_states, disc.n_actions
    D = np.zeros((n, m, n), dtype=np.int64)
    Q: dict[str, np.ndarray] = {}
    for agent, obs in history.items():
        kept = [o for o in obs if o.t >= cutoff]
        if not kept:
            continue
        nan = float("nan")
        s, a, s2 = disc.transitions(
            np.array([o.t for o in kept]),
            np.array([o.speed for o in kept]),
            np.array([nan if o.accel is None else o.accel for o in kept]),
            np.array([o.lane for o in kept]),
            np.array([nan if o.leader_speed is None else o.leader_speed for o in kept]),
            np.array([nan if o.gap is None else o.gap for o in kept]),
        )
        D += count_transitions(s, a, s2, n, m)
        Q[agent] = count_actions(s, a, n, m)
    return D, Q


def test_incremental_counts_equal_recount_after_random_batches(rng: np.random.Generator) -> None:
    disc = Discretization(max_step_s=1.5)
    store = TrajectoryStore(disc, window_s=20.0)
    history: dict[str, list[Observation]] = {}
    clock = {f"v{i}": float(rng.uniform(0, 5)) for i in range(12)}
    for _ in range(60):
        batch: list[Observation] = []
        for agent in rng.choice(list(clock), size=int(rng.integers(1, 8)), replace=False):
            for _ in range(int(rng.integers(1, 4))):
                clock[agent] += float(rng.choice([0.5, 1.0, 1.0, 3.0]))  # 3 s splits the trajectory
                batch.append(_obs(str(agent), clock[agent], rng))
        rng.shuffle(batch)  # type: ignore[arg-type]
        batch.sort(key=lambda o: o.t)  # per-agent order must hold; agents interleave freely
        store.add(batch)
        for o in batch:
            history.setdefault(o.agent_id, []).append(o)
        snap = store.snapshot()
        assert snap.window_end is not None
        D, Q = _recount(disc, history, snap.window_end - store.window_s)
        np.testing.assert_array_equal(snap.D, D)
        assert set(snap.agent_ids) == {
            k for k, v in history.items() if any(o.t >= snap.window_end - store.window_s for o in v)
        }
        for i, agent in enumerate(snap.agent_ids):
            np.testing.assert_array_equal(snap.Q[i], Q[agent])
        assert snap.n_transitions == int(D.sum())
        assert snap.n_samples == int(snap.samples.sum())


def test_eviction_drops_old_samples_and_departed_agents(rng: np.random.Generator) -> None:
    store = TrajectoryStore(Discretization(), window_s=10.0)
    store.add([_obs("a", t, rng) for t in (0.0, 1.0, 2.0)])
    store.add([_obs("b", t, rng) for t in (5.0, 6.0)])
    snap = store.snapshot()
    assert snap.agent_ids == ("a", "b") and snap.n_transitions == 3
    store.add([_obs("b", 11.5, rng)])  # now = 11.5: a's samples before 1.5 leave
    snap = store.snapshot()
    assert snap.window_start == 2.0 and snap.window_end == 11.5
    assert dict(zip(snap.agent_ids, snap.samples.tolist(), strict=True)) == {"a": 1, "b": 3}
    assert snap.n_transitions == 1  # a: none left; b: 5->6 (6->11.5 is a split)
    store.add([_obs("b", 13.0, rng)])  # a's last sample (t=2) leaves: a is gone
    snap = store.snapshot()
    assert snap.agent_ids == ("b",)
    assert store.agent_samples("a") == []


def test_max_agents_drops_the_stalest(rng: np.random.Generator) -> None:
    store = TrajectoryStore(Discretization(), window_s=100.0, max_agents=2)
    store.add([_obs("a", 1.0, rng), _obs("b", 2.0, rng), _obs("c", 3.0, rng)])
    assert store.snapshot().agent_ids == ("b", "c")
    assert store.snapshot().n_samples == 2
    assert store.dropped_agents == 1 and store.dropped_samples == 0


def test_max_agent_samples_keeps_the_newest_and_the_counts_exact(
    rng: np.random.Generator,
) -> None:
    disc = Discretization()
    store = TrajectoryStore(disc, window_s=100.0, max_agent_samples=30)
    fast = [_obs("fast", 0.1 * k, rng) for k in range(100)]  # 10 Hz: 100 samples in 10 s
    slow = [_obs("slow", float(k), rng) for k in range(10)]
    for k in range(0, 100, 7):
        store.add(
            sorted(fast[k : k + 7] + [o for o in slow if k <= o.t * 10 < k + 7], key=lambda o: o.t)
        )
    snap = store.snapshot()
    kept = {"fast": fast[-30:], "slow": slow}
    assert dict(zip(snap.agent_ids, snap.samples.tolist(), strict=True)) == {"fast": 30, "slow": 10}
    assert store.agent_samples("fast")[0][0] == fast[70].t
    D, Q = _recount(disc, kept, -1.0)  # the counts are a recount of what the cap kept
    np.testing.assert_array_equal(snap.D, D)
    for i, agent in enumerate(snap.agent_ids):
        np.testing.assert_array_equal(snap.Q[i], Q[agent])
    assert store.dropped_samples == 70 and store.dropped_agents == 0


def test_bad_item_rejects_the_whole_batch(rng: np.random.Generator) -> None:
    store = TrajectoryStore(Discretization(), window_s=100.0)
    store.add([_obs("a", 1.0, rng)])
    before = store.snapshot()
    good = _obs("a", 2.0, rng).to_dict()
    bad = dict(good, agent_id="b", speed=-1.0)
    with pytest.raises(BatchError) as err:
        store.add_dicts([good, bad])
    assert (err.value.index, err.value.field) == (1, "speed")
    after = store.snapshot()
    assert after.version == before.version and after.n_samples == 1
    with pytest.raises(BatchError) as err:
        store.add_dicts([good, "not an object"])
    assert (err.value.index, err.value.field) == (1, "observation")


@pytest.mark.parametrize(
    ("times", "index"),
    [((2.0, 0.5), 1), ((2.0, 2.0), 1), ((0.5,), 0)],
)
def test_time_going_back_is_rejected(
    rng: np.random.Generator, times: tuple[float, ...], index: int
) -> None:
    store = TrajectoryStore(Discretization(), window_s=100.0)
    store.add([_obs("a", 1.0, rng)])
    batch = [_obs("z", 0.1, rng)] + [_obs("a", t, rng) for t in times]
    with pytest.raises(BatchError) as err:
        store.add(batch)
    assert (err.value.index, err.value.field) == (index + 1, "t")
    assert "'a'" in str(err.value)
    snap = store.snapshot()
    assert snap.agent_ids == ("a",) and snap.n_samples == 1


def test_validate_batch_names_index_and_field() -> None:
    ok = {"agent_id": "v", "t": 1.0, "speed": 3.0, "lane": 0, "leader_id": None}
    with pytest.raises(BatchError, match=r"observations\[2\]\.gap"):
        validate_batch([ok, ok, dict(ok, leader_id="x", leader_speed=3.0)])
    assert len(validate_batch([ok, ok])) == 2


def test_snapshot_is_immutable_and_consistent_under_a_writer(rng: np.random.Generator) -> None:
    store = TrajectoryStore(Discretization(), window_s=30.0)
    stop = threading.Event()

    def writer() -> None:
        t = 0.0
        while not stop.is_set():
            t += 1.0
            store.add([_obs(f"v{k}", t, rng) for k in range(20)])  # 20 samples per batch

    th = threading.Thread(target=writer)
    th.start()
    try:
        for _ in range(200):
            snap = store.snapshot()
            assert snap.accepted_total % 20 == 0  # never half a batch
            assert int(snap.D.sum()) == snap.n_transitions == int(snap.Q.sum())
    finally:
        stop.set()
        th.join()
    with pytest.raises(ValueError):
        snap.D[0, 0, 0] = 1


def test_the_snapshot_says_when_the_stream_clock_last_advanced(rng: np.random.Generator) -> None:
    """``end_arrived`` (wall, monotonic) moves with the stream clock only: a batch of older
    samples (another agent catching up) does not make the newest data younger."""
    import time

    st = TrajectoryStore(Discretization(), window_s=300.0)
    assert st.snapshot().end_arrived is None
    before = time.monotonic()
    st.add([_obs("a", 10.0, rng)])
    first = st.snapshot().end_arrived
    assert first is not None and before <= first <= time.monotonic()
    time.sleep(0.01)
    st.add([_obs("b", 5.0, rng)])  # behind the clock: the clock does not move
    assert st.snapshot().end_arrived == first
    st.add([_obs("a", 11.0, rng)])
    later = st.snapshot().end_arrived
    assert later is not None and later > first
