"""Posting batches to the service: retries, splitting, errors, token (no SUMO, no network)."""

from __future__ import annotations

import json

import httpx
import pytest

from observations.record import Observation
from sumo_scenarios.post import ObservationPoster, PostError

OBS = [Observation(f"veh{k}", 1.0, 30.0, 1, 0.1, "veh99", 29.0, 40.0) for k in range(10)]


def poster(handler: object, **kw: object) -> tuple[ObservationPoster, list[float]]:
    sleeps: list[float] = []
    p = ObservationPoster(
        "http://svc:8000/",
        transport=httpx.MockTransport(handler),  # type: ignore[arg-type]
        sleep=sleeps.append,
        **kw,
    )  # type: ignore[arg-type]
    return p, sleeps


def test_posts_contract_body_and_retries_transient_failures() -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        if len(seen) == 1:
            raise httpx.ConnectError("refused")
        if len(seen) == 2:
            return httpx.Response(503, text="starting", headers={"Retry-After": "2"})
        body = json.loads(request.content)
        return httpx.Response(202, json={"accepted": len(body["observations"])})

    p, sleeps = poster(handler, token="s3cret", backoff_s=0.5)
    with p:
        assert p.post(OBS) == 10
    assert [r.url.path for r in seen] == ["/v1/observations"] * 3
    assert seen[-1].headers["Authorization"] == "Bearer s3cret"
    assert json.loads(seen[-1].content)["observations"][0] == OBS[0].to_dict()
    assert sleeps == [0.5, 2.0]  # backoff, then Retry-After wins


def test_gives_up_after_retries_naming_the_cause() -> None:
    p, sleeps = poster(lambda r: httpx.Response(500, text="boom"), max_retries=3)
    with pytest.raises(PostError, match="4 attempts.*HTTP 500"):
        p.post(OBS)
    assert sleeps == [0.5, 1.0, 2.0]


@pytest.mark.parametrize("status", [401, 422])
def test_client_errors_are_not_retried(status: int) -> None:
    p, sleeps = poster(lambda r: httpx.Response(status, json={"detail": "no"}))
    with pytest.raises(PostError, match=f"HTTP {status}"):
        p.post(OBS)
    assert sleeps == [] and p.requests == 1


def test_too_large_batches_are_split() -> None:
    sizes: list[int] = []

    def handler(request: httpx.Request) -> httpx.Response:
        n = len(json.loads(request.content)["observations"])
        sizes.append(n)
        return httpx.Response(413) if n > 3 else httpx.Response(202, json={"accepted": n})

    p, _ = poster(handler)
    assert p.post(OBS) == 10 and p.accepted == 10
    assert sum(s for s in sizes if s <= 3) == 10


def test_token_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TAS_API_TOKEN", "from-env")
    got: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        got.append(request.headers.get("Authorization", ""))
        return httpx.Response(202, json={"accepted": 10})

    p, _ = poster(handler)
    p.post(OBS)
    assert got == ["Bearer from-env"]
