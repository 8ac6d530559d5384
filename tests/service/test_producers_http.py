"""Producers over HTTP: the batch's ``source``, its 422s, the agents of a named producer, the
run counts in ``/metrics``, and health while one producer is refused and another accepted."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
from service_synth import fleet

from observations.record import Observation
from service.api.app import create_app
from service.server import serve_in_thread
from service.settings import Settings


@contextlib.contextmanager
def _running() -> Iterator[tuple[httpx.Client, Any]]:
    cfg = Settings(scenario={"enabled": False}, solver={"period_s": 3600.0}, persist=False)
    app = create_app(cfg)
    with serve_in_thread(app) as url, httpx.Client(base_url=url, timeout=60.0) as c:
        yield c, app


def _post(c: httpx.Client, obs: list[Observation], source: Any = None) -> httpx.Response:
    body: dict[str, Any] = {"observations": [o.to_dict() for o in obs]}
    if source is not None:
        body["source"] = source
    return c.post("/v1/observations", json=body)


def _post_all(c: httpx.Client, obs: list[Observation], source: str | None = None) -> None:
    for k in range(0, len(obs), 400):
        r = _post(c, obs[k : k + 400], source)
        assert r.status_code == 202, r.text


def _gauge(c: httpx.Client, name: str) -> float:
    line = next(x for x in c.get("/metrics").text.splitlines() if x.startswith(name + " "))
    return float(line.split()[1])


def test_a_bad_source_is_a_422_naming_it() -> None:
    bad: list[Any] = ["", "a:b", "x" * 65, 7, ["cam"], "scenario"]
    with _running() as (c, app):
        for k, source in enumerate(bad, 1):
            r = _post(c, [Observation(f"v{i}", 0.0, 30.0, 0) for i in range(3)], source)
            assert r.status_code == 422, r.text
            assert r.json()["detail"][0]["loc"] == ["body", "source"], source
            assert f'refused_total{{reason="field"}} {k:.1f}' in c.get("/metrics").text
        assert app.state.store.snapshot().n_samples == 0
        assert _post(c, [Observation(f"v{i}", 0.0, 30.0, 0) for i in range(3)], None).is_success


def test_producers_restarts_and_their_agents(rng: np.random.Generator) -> None:
    obs, _ = fleet(10, 2, 40, rng)  # 40 s of 12 drivers n0.. x11
    with _running() as (c, app):
        _post_all(c, obs, "north")
        _post_all(c, obs, "south")  # another producer, the same ids
        _post_all(c, obs, "north")  # north restarts from t = 0: its next run
        store = app.state.store
        assert store.run_of("north").run == 2 and store.run_of("south").run == 1
        assert store.snapshot().n_agents == 36
        assert (_gauge(c, "tas_window_producers"), _gauge(c, "tas_window_runs")) == (2.0, 3.0)
        assert c.post("/v1/solve").json()["agents"] == 36  # one solve over every run

        page = c.get("/v1/agents", params={"limit": 100}).json()["agents"]
        named = {(a["source"], a["run"], a["agent_id"]) for a in page}
        assert ("north", 2, "north:2:x11") in named and ("south", 1, "south:1:n0") in named
        one = c.get("/v1/agents/north:1:n3").json()
        assert (one["agent_id"], one["source"], one["run"]) == ("north:1:n3", "north", 1)
        # the vehicle's own id with its producer: the newest run, or the one asked for
        assert c.get("/v1/agents/n3", params={"source": "north"}).json()["agent_id"] == (
            "north:2:n3"
        )
        got = c.get("/v1/agents/n3", params={"source": "north", "run": 1}).json()
        assert got["agent_id"] == "north:1:n3"
        r = c.get("/v1/agents/n3", params={"source": "east"})
        assert r.status_code == 404 and "producer 'east'" in r.json()["detail"]
        assert c.get("/v1/agents/n3").status_code == 404  # no unnamed agent n3
        r = c.get("/v1/agents/n3", params={"run": 1})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "run"]
        assert c.get("/v1/agents/n3", params={"source": "a:b"}).status_code == 422


def test_one_agent_going_back_is_refused_and_the_next_batch_accepted(
    rng: np.random.Generator,
) -> None:
    obs, _ = fleet(10, 2, 20, rng)
    with _running() as (c, app):
        _post_all(c, obs, "cam")
        store = app.state.store
        before = store.snapshot()
        batch = [Observation(f"n{k}", 20.0, 30.0, 0) for k in range(5)]
        batch.insert(2, Observation("n7", 3.0, 30.0, 0))  # one agent's t goes back
        r = _post(c, batch, "cam")
        assert r.status_code == 422, r.text
        detail = r.json()["detail"][0]
        assert detail["loc"] == ["body", "observations", 2, "t"] and "'n7'" in detail["msg"]
        after = store.snapshot()
        assert (after.version, after.n_samples) == (before.version, before.n_samples)
        assert 'refused_total{reason="time_order"} 1.0' in c.get("/metrics").text
        assert _post(c, [o for o in batch if o.agent_id != "n7"], "cam").status_code == 202
        assert store.snapshot().n_samples == before.n_samples + 5
        assert store.run_of("cam").run == 1


def test_health_stays_ok_while_another_producer_is_accepted(rng: np.random.Generator) -> None:
    obs, _ = fleet(10, 2, 20, rng)
    with _running() as (c, _):
        _post_all(c, obs, "good")
        stray = [Observation("lost", 1e9, 30.0, 0)]
        assert _post(c, stray, "wedged").status_code == 422  # refused for the clock
        health = c.get("/healthz").json()
        assert health["status"] == "degraded" and "refused for the clock" in health["reason"]
        more = [Observation(f"n{k}", 20.0, 30.0, 0) for k in range(5)]
        assert _post(c, more, "good").status_code == 202  # a producer is accepted after it
        assert "refused for the clock" not in str(c.get("/healthz").json().get("reason"))
