"""The HTTP routes over real HTTP (uvicorn in a thread, synthetic drivers, the real detector)."""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import tempfile
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from service_synth import fleet

from detection.defaults import DEFAULT_PIPELINE
from service.api.app import create_app
from service.server import serve_in_thread
from service.settings import Settings

TOKEN = "t0ken"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class ApiClient(httpx.Client):
    """An HTTP client of one running app; ``app`` gives the tests its state."""

    def __init__(self, base_url: str, app: FastAPI) -> None:
        super().__init__(base_url=base_url, timeout=60.0)
        self.app = app


@contextlib.contextmanager
def _client(**overrides: Any) -> Iterator[ApiClient]:
    cfg: dict[str, Any] = {
        "scenario": {"enabled": False},
        "solver": {"period_s": 3600.0},  # only POST /v1/solve solves
        "api_token": TOKEN,
        "max_body_bytes": 200_000,
    }
    with tempfile.TemporaryDirectory() as data_dir:  # persistence on, never in the checkout
        cfg["data_dir"] = data_dir
        cfg.update(overrides)
        app = create_app(Settings(**cfg))
        with serve_in_thread(app) as url, ApiClient(url, app) as client:
            yield client


@pytest.fixture
def client() -> Iterator[ApiClient]:
    with _client() as c:
        yield c


def _post(c: ApiClient, items: list[dict[str, Any]], headers: dict[str, str] = AUTH) -> Any:
    return c.post("/v1/observations", json={"observations": items}, headers=headers)


@pytest.fixture
def solved(client: ApiClient, rng: np.random.Generator) -> ApiClient:
    obs, _ = fleet(20, 3, 60, rng)
    items = [o.to_dict() for o in obs]
    for k in range(0, len(items), 500):
        r = _post(client, items[k : k + 500])
        assert r.status_code == 202 and r.json() == {"accepted": len(items[k : k + 500])}
    r = client.post("/v1/solve", headers=AUTH)
    assert r.status_code == 200 and r.json()["status"] == "optimal"
    return client


def test_before_the_first_solve(client: ApiClient) -> None:
    assert client.get("/healthz").json()["status"] == "ok"
    for path in ("/v1/reward", "/v1/agents", "/v1/anomalies", "/v1/agents/x"):
        assert client.get(path).status_code == 503, path
    r = client.post("/v1/solve", headers=AUTH)
    assert r.status_code == 200 and r.json()["status"] == "no_data"


def test_reward_agents_anomalies(solved: ApiClient) -> None:
    states = DEFAULT_PIPELINE.disc.state_labels()
    rw = solved.get("/v1/reward").json()
    assert rw["states"] == states and len(rw["r0"]) == len(states)
    assert dt.datetime.fromisoformat(rw["solved_at"]).tzinfo is not None
    assert (
        rw["window"]["agents"] == 23
        and rw["window"]["start"] == 0.0
        and rw["window"]["end"] == 59.0
    )
    assert rw["window"]["transitions"] == 23 * 59
    solve = rw["solve"]
    for key, kind in [
        ("status", str),
        ("seconds", float),
        ("iterations", int),
        ("warm_start", bool),
        ("method", str),
        ("agents", int),
    ]:
        assert isinstance(solve[key], kind), key
    assert rw["stale"] is False

    ag = solved.get("/v1/agents").json()
    assert ag["threshold"] == rw["threshold"] and len(ag["agents"]) == 23
    one = ag["agents"][0]
    assert set(one) >= {"agent_id", "distance", "flagged", "visited_states", "reward"}
    assert set(one["reward"]) == set(one["visited_states"]) <= set(states)
    assert one["flagged"] == (one["distance"] > ag["threshold"])
    assert solved.get(f"/v1/agents/{one['agent_id']}").json() == one
    assert solved.get("/v1/agents/nobody").status_code == 404

    flagged = solved.get("/v1/agents", params={"flagged": "true"}).json()["agents"]
    an = solved.get("/v1/anomalies").json()["agents"]
    assert sorted(a["agent_id"] for a in an) == sorted(a["agent_id"] for a in flagged)
    assert [a["distance"] for a in an] == sorted((a["distance"] for a in an), reverse=True)
    assert all(a["flagged"] for a in an)


def test_eps_rethresholds_and_pagination(solved: ApiClient) -> None:
    agents = solved.get("/v1/agents").json()["agents"]
    dists = sorted(a["distance"] for a in agents)
    eps = (dists[-2] + dists[-3]) / 2 if dists[-2] > dists[-3] else dists[-2]
    expect = sum(d > eps for d in dists)
    an = solved.get("/v1/anomalies", params={"eps": eps}).json()
    assert an["threshold"] == eps and len(an["agents"]) == expect
    assert solved.get("/v1/anomalies", params={"eps": -1}).status_code == 422
    page = solved.get("/v1/agents", params={"limit": 5, "offset": 20}).json()
    assert [a["agent_id"] for a in page["agents"]] == [a["agent_id"] for a in agents[20:25]]
    assert page["total"] == 23


def test_bad_batches_store_nothing(solved: ApiClient) -> None:
    before = solved.get("/metrics").text
    good = {"agent_id": "new", "t": 100.0, "speed": 30.0, "lane": 0, "leader_id": None}
    r = _post(solved, [good, dict(good, t=101.0, lane=-1)])
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "observations", 1, "lane"]
    r = _post(solved, [good, dict(good, t=99.0)])  # time goes back within the batch
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "observations", 1, "t"]
    r = _post(solved, [dict(good, agent_id="n0", t=3.0)])  # behind n0's samples in the store
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "t"
    r = solved.post("/v1/observations", content=b"{not json", headers=AUTH)
    assert r.status_code == 422
    r = solved.post("/v1/observations", json={"obs": []}, headers=AUTH)
    assert r.status_code == 422
    assert solved.app.state.store.snapshot().window_end == 59.0
    assert "tas_observations_total" in before


def test_body_limit_and_token(solved: ApiClient) -> None:
    good = {"agent_id": "new", "t": 100.0, "speed": 30.0, "lane": 0, "leader_id": None}
    big = [dict(good, t=100.0 + k) for k in range(3000)]  # ~200 kB of JSON
    assert len(json.dumps({"observations": big})) > 200_000
    assert _post(solved, big).status_code == 413

    def chunks() -> Iterator[bytes]:  # no Content-Length: the streamed size counts
        yield b'{"observations": ['
        for k in range(3000):
            yield (json.dumps(dict(good, t=100.0 + k)) + ("," if k < 2999 else "")).encode()
        yield b"]}"

    assert solved.post("/v1/observations", content=chunks(), headers=AUTH).status_code == 413
    assert _post(solved, [good], headers={}).status_code == 401
    assert _post(solved, [good], headers={"Authorization": "Bearer wrong"}).status_code == 401
    assert _post(solved, [good], headers={"Authorization": f"Basic {TOKEN}"}).status_code == 401
    assert solved.post("/v1/solve").status_code == 401
    assert solved.get("/v1/agents/new").status_code == 404  # nothing stored
    assert _post(solved, [good]).status_code == 202


def test_metrics_and_openapi(solved: ApiClient) -> None:
    text = solved.get("/metrics").text
    for name in (
        "tas_solve_seconds_bucket",
        "tas_solves_total",
        "tas_program_agents",
        "tas_window_transitions",
        "tas_ingest_rate",
        "tas_flagged_agents",
        "tas_last_solve_iterations",
        "tas_observations_total",
    ):
        assert name in text, name
    assert 'tas_solves_total{start="cold",status="optimal"} 1.0' in text
    assert 'tas_observations_total{source="http"} 1380.0' in text
    paths = solved.get("/openapi.json").json()["paths"]
    for p in (
        "/healthz",
        "/v1/reward",
        "/v1/agents",
        "/v1/agents/{agent_id}",
        "/v1/anomalies",
        "/v1/observations",
        "/v1/solve",
        "/metrics",
    ):
        assert p in paths, p


def test_a_failing_solve_degrades_health_but_keeps_the_answer(solved: ApiClient) -> None:
    worker = solved.app.state.worker
    worker.detector.time_limit_s = 1e-6  # a cold solve that stops before any usable point
    worker.detector.warm_start = False
    good = {"agent_id": "new", "t": 100.0, "speed": 30.0, "lane": 0, "leader_id": None}
    assert _post(solved, [dict(good, t=100.0 + k) for k in range(12)]).status_code == 202
    r = solved.post("/v1/solve", headers=AUTH).json()
    assert r["status"] == "time_limit"
    health = solved.get("/healthz").json()
    assert health["status"] == "degraded" and "time_limit" in health["reason"]
    rw = solved.get("/v1/reward").json()
    assert rw["stale"] is True and rw["solve"]["status"] == "optimal"  # the last good answer
    assert solved.get("/v1/agents/new").status_code == 404
