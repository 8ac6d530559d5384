"""Clients under load, over real HTTP: concurrent solves share one, reads never wait on a solve
or on parsing a large body, the token guards /v1/solve, health says when there is no data, the
window's caps count what they drop."""

from __future__ import annotations

import contextlib
import json
import re
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from service_synth import fleet

import service.api.app
from service.api.app import create_app
from service.server import serve_in_thread
from service.settings import Settings

TOKEN = "t0ken"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@contextlib.contextmanager
def _serve(**overrides: Any) -> Iterator[tuple[httpx.Client, FastAPI]]:
    cfg: dict[str, Any] = {
        "scenario": {"enabled": False},
        "solver": {"period_s": 3600.0},  # only POST /v1/solve solves
        "api_token": TOKEN,
        "persist": False,
    }
    cfg.update(overrides)
    app = create_app(Settings(**cfg))
    limits = httpx.Limits(max_connections=100)
    with serve_in_thread(app) as url, httpx.Client(base_url=url, timeout=60, limits=limits) as c:
        yield c, app


def _load(c: httpx.Client, rng: np.random.Generator) -> None:
    obs, _ = fleet(20, 3, 60, rng)
    items = [o.to_dict() for o in obs]
    for k in range(0, len(items), 500):
        r = c.post("/v1/observations", json={"observations": items[k : k + 500]}, headers=AUTH)
        assert r.status_code == 202, r.text


def _metric(c: httpx.Client, name: str, labels: str = "") -> float:
    """The sum of the samples of ``name`` (whose labels contain ``labels``) in /metrics."""
    text = c.get("/metrics").text
    pattern = rf"^{re.escape(name)}(\{{[^}}]*\}})? (\S+)$"
    return sum(float(v) for lab, v in re.findall(pattern, text, re.M) if labels in lab)


def _wait(cond: Any, timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _reads_answer_now(c: httpx.Client) -> None:
    """Every read route answers within a few seconds (none waits for a solve or a parse)."""
    for path in ("/healthz", "/v1/reward", "/v1/agents", "/v1/anomalies", "/metrics"):
        r = c.get(path, timeout=5.0)
        assert r.status_code in (200, 503), (path, r.status_code)


def test_concurrent_solves_share_one_and_reads_never_wait(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    with _serve() as (c, app):
        _load(c, rng)
        det = app.state.worker.detector
        release = threading.Event()
        fit = det.fit

        def gated_fit(*args: Any, **kwargs: Any) -> Any:  # holds the worker's solve lock
            assert release.wait(60.0)
            return fit(*args, **kwargs)

        monkeypatch.setattr(det, "fit", gated_fit)
        with ThreadPoolExecutor(max_workers=50) as pool:
            calls = [pool.submit(c.post, "/v1/solve", headers=AUTH) for _ in range(50)]
            try:
                assert _wait(lambda: _metric(c, "tas_solve_requests_total") == 50)
                _reads_answer_now(c)  # all 50 are waiting on the one solve: reads still answer
                assert not any(f.done() for f in calls)
                assert _metric(c, "tas_solve_requests_total", 'flight="started"') == 1
            finally:
                release.set()
            answers = [f.result() for f in calls]
        assert [r.status_code for r in answers] == [200] * 50
        summaries = [r.json() for r in answers]
        assert summaries[0]["status"] == "optimal" and summaries.count(summaries[0]) == 50
        assert _metric(c, "tas_solves_total") == 1  # exactly one solve ran
        assert _metric(c, "tas_solve_requests_total", 'flight="joined"') == 49
        assert c.get("/v1/reward").json()["solve"] == summaries[0]

        again = c.post("/v1/solve", headers=AUTH)  # after it finished: a new solve
        assert again.status_code == 200 and again.json()["warm_start"] is True
        assert _metric(c, "tas_solves_total") == 2
        assert _metric(c, "tas_solve_requests_total", 'flight="started"') == 2


def test_the_token_guards_solve() -> None:
    with _serve() as (c, _):
        assert c.post("/v1/solve").status_code == 401
        assert c.post("/v1/solve", headers={"Authorization": "Bearer nope"}).status_code == 401
        assert c.post("/v1/solve", headers={"Authorization": f"Basic {TOKEN}"}).status_code == 401
        assert _metric(c, "tas_solve_requests_total") == 0  # refused before any solve
        assert c.post("/v1/solve", headers=AUTH).status_code == 200
    with _serve(api_token=None) as (c, _):
        assert c.post("/v1/solve").status_code == 200  # no token configured: open


def test_a_solve_without_data_degrades_health(rng: np.random.Generator) -> None:
    with _serve() as (c, _):
        assert c.get("/healthz").json() == {"status": "ok", "solved": False}
        assert c.post("/v1/solve", headers=AUTH).json()["status"] == "no_data"
        health = c.get("/healthz").json()
        assert health["status"] == "degraded" and "no data" in health["reason"]
        assert health["solved"] is False and c.get("/v1/reward").status_code == 503
        assert _metric(c, "tas_result_stale") == 1
        _load(c, rng)
        assert c.post("/v1/solve", headers=AUTH).json()["status"] == "optimal"
        assert c.get("/healthz").json() == {"status": "ok", "solved": True}
        assert c.get("/v1/reward").json()["stale"] is False


def test_a_large_body_is_parsed_off_the_event_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    parsing, release = threading.Event(), threading.Event()
    parse = service.api.app._parse_json

    def gated_parse(raw: bytes) -> Any:
        parsing.set()
        release.wait(30.0)  # on the event loop this would stall every request meanwhile
        return parse(raw)

    monkeypatch.setattr(service.api.app, "_parse_json", gated_parse)
    item = {"agent_id": "a", "t": 0.0, "speed": 30.0, "lane": 0, "leader_id": None}
    items = [dict(item, agent_id=f"a{k % 500}", t=float(k // 500)) for k in range(110_000)]
    body = json.dumps({"observations": items}).encode()
    assert len(body) >= 8 * 2**20
    with _serve(max_body_bytes=16 * 2**20) as (c, _), ThreadPoolExecutor(1) as pool:
        post = pool.submit(
            c.post,
            "/v1/observations",
            content=body,
            headers=AUTH | {"Content-Type": "application/json"},
        )
        try:
            assert parsing.wait(30.0)
            _reads_answer_now(c)  # while the 8 MiB body is being parsed
            assert not post.done()
        finally:
            release.set()
        r = post.result()
        assert r.status_code == 202 and r.json() == {"accepted": len(items)}


def test_the_window_caps_count_what_they_drop(rng: np.random.Generator) -> None:
    # one agent starts the store here: the caps, not the clock's quorum, are under test
    window = {"max_agent_samples": 30, "max_agents": 5, "clock_quorum": 1}
    with _serve(window=window) as (c, app):
        fast = [
            {"agent_id": "fast", "t": 0.1 * k, "speed": 30.0, "lane": 0, "leader_id": None}
            for k in range(100)
        ]
        others = [dict(o, agent_id=f"o{k}", t=10.0 + k) for k, o in enumerate(fast[:6])]
        for batch in (fast, others):
            r = c.post("/v1/observations", json={"observations": batch}, headers=AUTH)
            assert r.status_code == 202
        snap = app.state.store.snapshot()
        assert snap.n_agents == 5 and max(snap.samples) <= 30
        assert _metric(c, "tas_window_dropped_total", 'cap="agent_samples"') == 70
        assert _metric(c, "tas_window_dropped_total", 'cap="agents"') == 2
