"""The embedded scenario feeder with real SUMO child processes: runs in sequence, crash, stop."""

from __future__ import annotations

import time
from typing import Any

import pytest

from service.ingest.feeder import ScenarioFeeder
from service.ingest.store import TrajectoryStore
from service.settings import ScenarioSettings
from solver.discretize import Discretization

pytestmark = pytest.mark.sumo


def _wait(cond: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.1)
    return False


def _run(k: int) -> str:
    """The agent keys' prefix of the embedded scenario's run ``k`` (from 1)."""
    return f"scenario:{k}:"


def _feed_until_run(
    run: int, timeout_s: float, **scenario: Any
) -> tuple[TrajectoryStore, ScenarioFeeder]:
    """Feed a store with a 1000 s window until agents of run ``run`` (keys "scenario:<run>:")
    arrive, then stop the feeder; asserts that they did within ``timeout_s``."""
    store = TrajectoryStore(Discretization(), window_s=1000.0)
    feeder = ScenarioFeeder(store, ScenarioSettings(speedup=0.0, **scenario))
    feeder.start()
    try:
        prefix = _run(run)
        assert _wait(
            lambda: any(a.startswith(prefix) for a in store.snapshot().agent_ids), timeout_s
        )
    finally:
        feeder.stop()
    return store, feeder


def test_runs_follow_each_other_without_time_going_back() -> None:
    store, feeder = _feed_until_run(2, 120.0, seconds=20.0, n_vehicles=30, seed=4)
    snap = store.snapshot()
    first = [i for i, a in enumerate(snap.agent_ids) if a.startswith(_run(1))]
    second = [i for i, a in enumerate(snap.agent_ids) if a.startswith(_run(2))]
    assert len(first) == 30 and second and len(first) + len(second) == snap.n_agents
    assert max(snap.last_t[i] for i in first) < min(
        store.agent_samples(snap.agent_ids[i])[0][0] for i in second
    )
    labels = feeder.labels()
    assert set(snap.agent_ids) <= set(labels) and feeder.failure is None
    assert sum(labels[snap.agent_ids[i]] for i in first) == 6  # 20 % of 30


def test_labels_cover_every_run_the_window_still_holds() -> None:
    # three short runs inside one long window: the first run's agents are still in the store
    # when the third starts, so their ground truth must still be there
    store, feeder = _feed_until_run(3, 180.0, seconds=10.0, n_vehicles=20, seed=5)
    ids = set(store.snapshot().agent_ids)
    assert any(a.startswith(_run(1)) for a in ids)  # the first run is still in the window
    assert ids <= set(feeder.labels()) and feeder.failure is None


def test_a_crashing_scenario_is_reported_and_stop_ends_it() -> None:
    store = TrajectoryStore(Discretization(), window_s=100.0)
    feeder = ScenarioFeeder(store, ScenarioSettings(n_vehicles=2000, speedup=0.0))  # cannot insert
    feeder.start()
    try:
        assert _wait(lambda: feeder.failure is not None, 120.0)
        assert "ScenarioCrashed" in str(feeder.failure)
    finally:
        t0 = time.monotonic()
        feeder.stop()
        assert time.monotonic() - t0 < 20.0
    assert store.snapshot().n_samples == 0


def test_health_is_degraded_while_the_scenario_fails() -> None:
    import httpx

    from service.api.app import create_app
    from service.server import serve_in_thread
    from service.settings import Settings

    settings = Settings(scenario={"n_vehicles": 2000, "speedup": 0.0}, persist=False)
    with serve_in_thread(create_app(settings)) as url:
        health: dict[str, object] = {}

        def degraded() -> bool:
            health.update(httpx.get(f"{url}/healthz").json())
            return health.get("status") == "degraded"

        assert _wait(degraded, 120.0), health
        assert "scenario failed" in str(health["reason"])
        assert httpx.get(f"{url}/v1/scenario").json()["failure"] == health["reason"]


def test_a_sumocfg_runs_labels_arrive_with_its_batches(tmp_path_factory: Any) -> None:
    from sumo_scenarios.configs import write_motorway

    cfg = write_motorway(tmp_path_factory.mktemp("mw"), 40, seed=2, depart_window_s=20.0)
    store, feeder = _feed_until_run(2, 120.0, sumocfg=cfg, anomalous_vtype="aggr*", seconds=30.0)
    ids = set(store.snapshot().agent_ids)
    labels = feeder.labels()
    assert ids <= set(labels) and feeder.failure is None
    assert {a for a in labels if a.startswith(_run(2))}
    assert {a for a in labels if a.startswith(_run(1) + "m")}
    assert 0 < sum(labels.values()) < len(labels)


def test_a_sumocfg_without_traffic_is_a_failure_not_a_busy_loop(tmp_path_factory: Any) -> None:
    from sumo_scenarios.configs import motorway_network, write_sumocfg

    d = tmp_path_factory.mktemp("empty")
    routes = d / "none.rou.xml"
    routes.write_text("<routes/>")
    cfg = write_sumocfg(d / "empty.sumocfg", motorway_network(d), [routes])
    store = TrajectoryStore(Discretization(), window_s=100.0)
    feeder = ScenarioFeeder(store, ScenarioSettings(sumocfg=cfg, speedup=0.0))
    feeder.start()
    try:
        assert _wait(lambda: feeder.failure is not None, 60.0)
        assert "without a single observation" in str(feeder.failure)
        assert feeder.crashes >= 1
    finally:
        feeder.stop()
