"""The client's rules without a service (httpx's mock transport): batches, retries, splitting,
errors, the token, and when wait_for_solve's answer is new enough."""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np
import pytest

from observations.record import Observation
from traffic_anomaly import (
    Client,
    InvalidRequest,
    NotFound,
    NotSolved,
    ServiceError,
    Unauthorized,
    Unreachable,
)
from traffic_anomaly import client as client_module

OBS = [Observation(f"veh{k}", 1.0, 30.0, 1, 0.1, "veh99", 29.0, 40.0) for k in range(10)]
Handler = Callable[[httpx.Request], httpx.Response]


@pytest.fixture
def sleeps(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    out: list[float] = []
    monkeypatch.setattr(client_module.time, "sleep", out.append)
    return out


def make(handler: Handler, **kw: Any) -> Client:
    return Client("http://svc:8000/", transport=httpx.MockTransport(handler), **kw)


def accept(seen: list[httpx.Request]) -> Handler:
    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        n = len(json.loads(request.content)["observations"])
        return httpx.Response(202, json={"accepted": n})

    return handler


def test_batches_the_source_and_the_token(sleeps: list[float]) -> None:
    seen: list[httpx.Request] = []
    with make(accept(seen), token="s3cret") as c:
        assert c.posted_at is None
        dicts = [o.to_dict() for o in OBS[:4]]
        assert c.post_observations([*OBS[:6], *dicts], source="cam-3", batch_size=4) == 10
        assert c.accepted == 10 and c.posted_at is not None
    bodies = [json.loads(r.content) for r in seen]
    assert [len(b["observations"]) for b in bodies] == [4, 4, 2]
    assert all(b["source"] == "cam-3" for b in bodies)
    assert bodies[0]["observations"][0] == OBS[0].to_dict()
    assert all(r.headers["Authorization"] == "Bearer s3cret" for r in seen)
    assert all(r.url.path == "/v1/observations" for r in seen) and sleeps == []


def test_no_source_no_key_and_numpy_values_are_plain_json() -> None:
    seen: list[httpx.Request] = []
    row = dict(OBS[0].to_dict(), t=np.float64(2.5), lane=np.int64(2))
    with make(accept(seen)) as c:
        assert c.post_observations([row]) == 1
    body = json.loads(seen[0].content)
    assert set(body) == {"observations"} and "Authorization" not in seen[0].headers
    assert body["observations"][0]["t"] == 2.5 and body["observations"][0]["lane"] == 2


def test_transient_failures_are_retried_with_backoff(sleeps: list[float]) -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        if len(seen) == 1:
            raise httpx.ConnectError("refused")
        if len(seen) == 2:
            return httpx.Response(503, text="starting", headers={"Retry-After": "2"})
        return accept([])(request)

    with make(handler, backoff_s=0.5) as c:
        assert c.post_observations(OBS) == 10
    assert len(seen) == 3 and sleeps == [0.5, 2.0]  # backoff, then Retry-After wins


def test_giving_up_names_the_cause_and_the_attempts(sleeps: list[float]) -> None:
    with make(lambda r: httpx.Response(500, text="boom"), retries=3) as c:
        with pytest.raises(ServiceError, match=r"HTTP 500: boom \(4 attempts\)"):
            c.post_observations(OBS)
    assert sleeps == [0.5, 1.0, 2.0]

    def refused(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused")

    with make(refused, retries=1) as c:
        with pytest.raises(Unreachable, match="unreachable: ConnectError: connection refused"):
            c.post_observations(OBS)
        with pytest.raises(Unreachable):
            c.health()  # reads are not retried


@pytest.mark.parametrize(
    ("status", "kind"), [(401, Unauthorized), (422, InvalidRequest), (404, NotFound)]
)
def test_client_errors_are_not_retried(
    status: int, kind: type[ServiceError], sleeps: list[float]
) -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(status, json={"detail": "no"})

    with make(handler) as c, pytest.raises(kind, match=f"HTTP {status}: no$") as info:
        c.post_observations(OBS)
    assert info.value.status == status and info.value.detail == "no"
    assert len(seen) == 1 and sleeps == []


def test_too_large_batches_are_split() -> None:
    sizes: list[int] = []

    def handler(request: httpx.Request) -> httpx.Response:
        n = len(json.loads(request.content)["observations"])
        sizes.append(n)
        return httpx.Response(413) if n > 3 else httpx.Response(202, json={"accepted": n})

    with make(handler) as c:
        assert c.post_observations(OBS) == 10 and c.accepted == 10
    assert sum(s for s in sizes if s <= 3) == 10


def test_a_refused_batch_names_the_observation_among_those_given() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        batch = json.loads(request.content)["observations"]
        for i, o in enumerate(batch):
            if o["agent_id"] == "veh7":
                loc = ["body", "observations", i, "gap"]
                return httpx.Response(
                    422, json={"detail": [{"loc": loc, "msg": "too far", "type": "value_error"}]}
                )
        return httpx.Response(202, json={"accepted": len(batch)})

    with make(handler) as c, pytest.raises(InvalidRequest) as info:
        c.post_observations(OBS, batch_size=3)
    e = info.value
    assert e.accepted == 6 and c.accepted == 6
    assert [x["loc"] for x in e.errors] == [["body", "observations", 1, "gap"]]
    assert str(e) == (
        "POST /v1/observations: HTTP 422: observations[1].gap: too far "
        "(observation 7 of those given; the 6 before its batch were accepted)"
    )


def _reward(solved_at: dt.datetime, taken_at: dt.datetime) -> dict[str, Any]:
    solve = {"status": "optimal", "seconds": 0.1, "iterations": 3, "warm_start": False}
    window = {"start": 0.0, "end": 9.0, "agents": 2, "transitions": 18}
    return {
        "states": ["a", "b"],
        "r0": [0.0, 1.0],
        "solved_at": solved_at.isoformat(),
        "window": {**window, "taken_at": taken_at.isoformat()},
        "solve": {**solve, "method": "lp", "agents": 2},
        "threshold": 1.0,
        "metric": "chi2",
        "stale": False,
        "stale_reason": None,
    }


def test_wait_for_solve_waits_for_a_window_read_after_the_last_post(
    sleeps: list[float],
) -> None:
    """Answers: none yet, one whose window predates the post (though solved after it), then
    one read after it."""
    t0 = dt.datetime(2030, 1, 1, tzinfo=dt.UTC)
    s = dt.timedelta(seconds=1)
    queue = [None, _reward(t0 + 3 * s, t0 - s), _reward(t0 + 5 * s, t0 + 4 * s)]
    reads: list[int] = []

    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/v1/observations":
            return accept([])(request)
        reads.append(1)
        body = queue[0] if len(queue) == 1 else queue.pop(0)
        if body is None:
            return httpx.Response(503, json={"detail": "no solve has completed yet"})
        return httpx.Response(200, json=body)

    with make(handler) as c:
        c.post_observations(OBS)
        c.posted_at = t0  # the service's clock in this test: the batch was accepted at t0
        r = c.wait_for_solve(poll_s=0.0)
        assert r.window.taken_at == t0 + 4 * s and len(reads) == 3
        # a Reward held: the next answer after it; a time: a window read after it
        with pytest.raises(TimeoutError, match="no answer newer than"):
            c.wait_for_solve(after=r, timeout_s=0.0)
        assert c.wait_for_solve(after=t0 + 3 * s).solved_at == t0 + 5 * s
        with pytest.raises(TimeoutError, match=r"latest solved at 2030-01-01 00:00:05\+00:00"):
            c.wait_for_solve(after=t0 + 4 * s, timeout_s=0.0)


def test_not_solved_carries_the_services_message() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(503, json={"detail": "no solve has completed yet"})

    with make(handler) as c, pytest.raises(NotSolved, match="HTTP 503: no solve has completed"):
        c.reward()


def test_a_dataframes_rows_are_posted_as_observations() -> None:
    import pandas as pd

    from traffic_anomaly import InputError

    seen: list[httpx.Request] = []
    df = pd.DataFrame([o.to_dict() for o in OBS[:2]])
    df.loc[1, ["leader_id", "leader_speed", "gap"]] = None
    with make(accept(seen)) as c:
        assert c.post_observations(df) == 2
        with pytest.raises(InputError, match="^columns: label: not an observation field"):
            c.post_observations(df.assign(label=1))
    first, second = json.loads(seen[0].content)["observations"]
    assert first == OBS[0].to_dict()
    assert second == dict(OBS[1].to_dict(), leader_id=None, leader_speed=None, gap=None)


def test_the_tools_token_rule(monkeypatch: pytest.MonkeyPatch) -> None:
    from traffic_anomaly.client import token_from_env

    monkeypatch.delenv("TAS_API_TOKEN", raising=False)
    assert token_from_env() is None and token_from_env("given") == "given"
    monkeypatch.setenv("TAS_API_TOKEN", "")
    assert token_from_env() is None  # empty: none
    monkeypatch.setenv("TAS_API_TOKEN", "from-env")
    assert token_from_env() == "from-env" and token_from_env("given") == "given"
    got: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        got.append(request.headers.get("Authorization", ""))
        return httpx.Response(202, json={"accepted": 10})

    with make(handler) as c:  # the client reads no environment
        c.post_observations(OBS)
    assert got == [""]
