"""Producers and runs in the store: named batches keyed apart, a restart opens the next run,
one agent going back is refused, and the runs survive a restart from the database."""

from __future__ import annotations

import contextlib
import sqlite3
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from observations.record import Observation
from observations.source import check_source_name, fresh_source, is_source
from service.ingest.batches import BatchError
from service.ingest.persist import ObservationLog, restore
from service.ingest.producers import (
    EMBEDDED,
    ProducerRun,
    SourceError,
    agent_key,
    check_source,
    keyed,
    split_key,
)
from service.ingest.store import TrajectoryStore
from solver.discretize import Discretization

SKEW_S = 60.0


def _store(db: ObservationLog | None = None, window_s: float = 300.0) -> TrajectoryStore:
    return TrajectoryStore(Discretization(), window_s, max_skew_s=SKEW_S, journal=db)


def _traffic(t0: float, seconds: int, vehicles: int = 5, speed: float = 30.0) -> list[Observation]:
    """``vehicles`` cars veh0.. following each other, one sample a second from ``t0``."""
    return [
        Observation(f"veh{i}", t0 + k, speed, 0, None, f"veh{i - 1}" if i else None,
                    speed if i else None, 40.0 if i else None)
        for k in range(seconds)
        for i in range(vehicles)
    ]  # fmt: skip


def _ids(store: TrajectoryStore) -> set[str]:
    return set(store.snapshot().agent_ids)


def test_the_unnamed_stream_is_keyed_and_refused_as_before() -> None:
    store = _store()
    assert store.add(_traffic(0.0, 3)) == 15
    assert _ids(store) == {f"veh{i}" for i in range(5)}
    with pytest.raises(BatchError) as e:
        store.add(_traffic(0.0, 1))  # the unnamed stream has no runs: its time going back
    assert (e.value.reason, e.value.index, e.value.field) == ("time_order", 0, "t")
    assert e.value.message == "0 is not after the previous sample (2) of 'veh0'"
    # an id of the form NAME:RUN:ID would be taken for a named producer's agent
    with pytest.raises(BatchError) as e:
        store.add([Observation("cam:1:veh0", 5.0, 30.0, 0)])
    assert (e.value.field, e.value.reason) == ("agent_id", "field")
    store.add([Observation("cam:veh0", 5.0, 30.0, 0), Observation("a:b:c", 5.0, 30.0, 0)])
    assert store.producer_counts() == (1, 1)


def test_two_producers_with_the_same_ids_are_kept_apart() -> None:
    store = _store()
    store.add(_traffic(0.0, 10), source="north")
    store.add(_traffic(0.0, 10, speed=20.0), source="south")
    snap = store.snapshot()
    assert set(snap.agent_ids) == {agent_key(s, 1, f"veh{i}") for s in ("north", "south")
                                   for i in range(5)}  # fmt: skip
    assert snap.samples.tolist() == [10] * 10  # nobody holds the other's samples
    for key in snap.agent_ids:
        speeds = {s[3] for s in store.agent_samples(key)}
        assert speeds == ({30.0} if key.startswith("north:") else {20.0})
    # the second producer's times fit the clock (within the skew): they are kept as sent
    assert store.run_of("south") == ProducerRun("south", 1, 0.0)
    assert store.producer_counts() == (2, 2)


def test_the_live_pages_positions_name_the_producers_agents() -> None:
    store = _store()
    at = [Observation(f"veh{i}", 0.0, 30.0, 0, x=float(i), y=0.0) for i in range(3)]
    store.add(at, source="north")
    store.add(at, source="south")
    assert sorted(p.agent_id for p in store.positions()) == [
        f"{s}:1:veh{i}" for s in ("north", "south") for i in range(3)
    ]


def test_a_restart_opens_the_next_run_after_the_clock() -> None:
    store = _store()
    store.add(_traffic(0.0, 30), source="sim")
    store.add(_traffic(0.0, 30), source="sim")  # the same producer from t = 0 again
    run = store.run_of("sim")
    assert run == ProducerRun("sim", 2, 39.0)  # its first sample 10 s after the clock (29)
    first = {agent_key("sim", 1, f"veh{i}") for i in range(5)}
    second = {agent_key("sim", 2, f"veh{i}") for i in range(5)}
    assert _ids(store) == first | second
    assert all(s[0] <= 29.0 for key in first for s in store.agent_samples(key))
    assert all(s[0] >= 39.0 for key in second for s in store.agent_samples(key))
    assert store.snapshot().window_end == 68.0
    # the leader of a run's vehicle is that run's vehicle
    assert keyed(_traffic(0.0, 1, 2), run)[1].leader_id == "sim:2:veh0"
    assert store.add(_traffic(30.0, 5), source="sim") == 25  # the run goes on
    assert store.run_of("sim") == run and _ids(store) == first | second
    assert store.producer_counts() == (1, 2)


def test_one_agent_going_back_inside_a_run_is_refused_and_nothing_stored() -> None:
    store = _store()
    store.add(_traffic(0.0, 10), source="cam")
    before = store.snapshot()
    bad = _traffic(10.0, 1) + [Observation("veh3", 4.0, 30.0, 0)]  # veh3 at 4 s, after 9 s
    with pytest.raises(BatchError) as e:
        store.add(bad, source="cam")
    assert (e.value.reason, e.value.index, e.value.field) == ("time_order", 5, "t")
    assert "'veh3'" in e.value.message and "producer 'cam', run 1" in e.value.message
    after = store.snapshot()
    assert (after.version, after.n_samples) == (before.version, before.n_samples)
    assert store.run_of("cam") == ProducerRun("cam", 1, 0.0)
    assert store.add(_traffic(10.0, 1), source="cam") == 5  # the next good batch
    # two going back of five is still not a restart (the quorum is 3)
    with pytest.raises(BatchError):
        store.add(
            [Observation("veh0", 1.0, 30.0, 0), Observation("veh1", 1.0, 30.0, 0)], source="cam"
        )
    with pytest.raises(BatchError):  # the same agent twice, going back inside the batch
        store.add(
            [Observation("veh0", 20.0, 30.0, 0), Observation("veh0", 19.0, 30.0, 0)], source="cam"
        )
    assert store.snapshot().n_samples == after.n_samples + 5


def test_a_run_of_fewer_agents_than_the_quorum_restarts_when_all_go_back() -> None:
    store = _store()
    store.add(_traffic(0.0, 10))  # other traffic starts the clock (a pair has no quorum)
    store.add(_traffic(0.0, 10, vehicles=2), source="pair")
    with pytest.raises(BatchError):  # one of the two: a fault, not a restart
        store.add([Observation("veh0", 0.0, 30.0, 0)], source="pair")
    store.add(_traffic(0.0, 10, vehicles=2), source="pair")  # both: the producer restarted
    assert store.run_of("pair") == ProducerRun("pair", 2, 19.0)


def test_a_run_whose_agents_all_left_the_window_is_over() -> None:
    store = _store(window_s=50.0)
    store.add(_traffic(0.0, 5), source="old")
    store.add(_traffic(0.0, 50), source="busy")
    for t0 in range(50, 200, 50):  # the window moves on without producer "old"
        store.add(_traffic(float(t0), 50), source="busy")
    assert not any(a.startswith("old:") for a in _ids(store))
    store.add(_traffic(5.0, 5), source="old")  # its own time goes on, far behind the clock
    assert store.run_of("old") == ProducerRun("old", 2, 199.0 + 10.0 - 5.0)
    assert {a for a in _ids(store) if a.startswith("old:")} == {f"old:2:veh{i}" for i in range(5)}


def test_a_new_producer_far_behind_the_clock_is_placed_after_it() -> None:
    store = _store()
    store.add(_traffic(1000.0, 5))  # the unnamed stream sets the clock at 1004
    store.add(_traffic(0.0, 5), source="late")
    assert store.run_of("late") == ProducerRun("late", 1, 1014.0)
    store.add(_traffic(1000.0, 5), source="shared")  # the same clock: kept as sent
    assert store.run_of("shared") == ProducerRun("shared", 1, 0.0)


def test_the_embedded_scenario_opens_its_runs_itself() -> None:
    store = _store()
    store.add(_traffic(0.0, 5, vehicles=1), source=EMBEDDED, vouched=True, fresh=True)
    store.add(_traffic(5.0, 5, vehicles=1), source=EMBEDDED, vouched=True)
    store.add(_traffic(0.0, 5, vehicles=1), source=EMBEDDED, vouched=True, fresh=True)
    assert store.run_of(EMBEDDED) == ProducerRun(EMBEDDED, 2, 19.0)
    assert _ids(store) == {"scenario:1:veh0", "scenario:2:veh0"}


def test_producers_and_runs_survive_a_restart(tmp_path: Path) -> None:
    db = ObservationLog(tmp_path / "db.sqlite3")
    store = _store(db)
    store.add(_traffic(0.0, 20), source="sim")
    store.add(_traffic(0.0, 20), source="sim")  # run 2, placed at 29
    store.add(_traffic(0.0, 20), source="other")
    counts, ids, end = store.producer_counts(), _ids(store), store.snapshot().window_end
    db.close()  # the process ends (a kill -9 leaves the committed rows as they are)

    db = ObservationLog(tmp_path / "db.sqlite3")
    again = _store(db)
    restore(again, db)
    assert (again.producer_counts(), _ids(again), again.snapshot().window_end) == (
        counts,
        ids,
        end,
    )
    assert again.run_of("sim") == ProducerRun("sim", 2, 29.0)
    assert again.add(_traffic(20.0, 5), source="sim") == 25  # it posts on: the same run
    assert again.run_of("sim") == ProducerRun("sim", 2, 29.0) and _ids(again) == ids
    again.add(_traffic(0.0, 5), source="sim")  # and restarts once more: run 3 after the clock
    assert again.run_of("sim") == ProducerRun("sim", 3, 63.0)
    db.close()


def test_a_database_from_before_the_producers_opens(tmp_path: Path) -> None:
    path = tmp_path / "db.sqlite3"
    db = ObservationLog(path)
    TrajectoryStore(Discretization(), 300.0, journal=db).add(_traffic(0.0, 10))
    db.close()
    with sqlite3.connect(path) as conn:  # the schema as it was: no producers table
        conn.execute("DROP TABLE producers")
    db = ObservationLog(path)
    store = _store(db)
    assert restore(store, db) == 50 and db.producers() == []
    store.add(_traffic(0.0, 10), source="new")
    assert db.producers() == [ProducerRun("new", 1, 0.0)]
    db.close()


@pytest.mark.parametrize("name", ["a", "cam-1", "sim.2024_06", "X" * 64, "0day"])
def test_a_producer_name_of_the_alphabet_is_accepted(name: str) -> None:
    assert is_source(name) and check_source(name) == name and check_source_name(name) == name


@pytest.mark.parametrize("name", ["", "-a", "a:b", "a b", "é", "X" * 65, 3, ["a"], "a/b"])
def test_other_names_are_refused_naming_the_rule(name: object) -> None:
    with pytest.raises(SourceError, match="letters, digits"):
        check_source(name)


def test_the_embedded_scenarios_name_is_its_own() -> None:
    with pytest.raises(SourceError, match="embedded scenario"):
        check_source(EMBEDDED)
    assert check_source(None) is None


def test_keys_split_back_into_producer_run_and_id() -> None:
    assert split_key(agent_key("cam", 12, "veh:7")) == ("cam", 12, "veh:7")
    assert split_key("veh7") == (None, None, "veh7")
    assert split_key("cam:0:veh7") == (None, None, "cam:0:veh7")  # runs count from 1
    a, b = fresh_source("sim"), fresh_source("sim")
    assert a != b and is_source(a) and a.startswith("sim-")


_PRODUCERS = st.sampled_from([None, "a", "b", "c"])
_BATCH = st.tuples(
    _PRODUCERS,
    st.sampled_from([0.0, 5.0, 20.0, 100.0]),  # [s] the batch's start: restarts and resumptions
    st.integers(1, 6),  # vehicles
    st.integers(1, 4),  # seconds
)


@settings(max_examples=40, deadline=None, database=None)
@given(batches=st.lists(_BATCH, min_size=1, max_size=25))
def test_runs_and_their_counts_hold_for_any_sequence_of_batches(
    batches: list[tuple[str | None, float, int, int]], tmp_path_factory: pytest.TempPathFactory
) -> None:
    """Whatever producers post and restart: an agent's samples only go forward in time, the
    counts of producers and runs are those of the window's agents, and a restart from the
    database rebuilds the window, the runs and the counts."""
    path = tmp_path_factory.mktemp("db") / "db.sqlite3"
    db = ObservationLog(path, synchronous="NORMAL")
    store = TrajectoryStore(Discretization(), 60.0, max_skew_s=SKEW_S, clock_quorum=1, journal=db)
    for source, t0, vehicles, seconds in batches:
        with contextlib.suppress(BatchError):  # the unnamed stream going back: refused
            store.add(_traffic(t0, seconds, vehicles), source=source)
    snap = store.snapshot()
    runs = {split_key(a)[:2] for a in snap.agent_ids}
    assert store.producer_counts() == (len({s for s, _ in runs}), len(runs))
    for key in snap.agent_ids:
        t = [s[0] for s in store.agent_samples(key)]
        assert t == sorted(set(t))
        source, run, _ = split_key(key)
        if source is not None:
            current = store.run_of(source)
            assert current is not None and run is not None and run <= current.run
    db.close()
    db = ObservationLog(path)
    again = TrajectoryStore(Discretization(), 60.0, max_skew_s=SKEW_S, clock_quorum=1)
    restore(again, db)
    db.close()
    assert set(again.snapshot().agent_ids) == set(snap.agent_ids)
    assert again.producer_counts() == store.producer_counts()
    assert all(again.run_of(s) == store.run_of(s) for s in ("a", "b", "c"))
