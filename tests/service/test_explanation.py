"""The service's agent objects carry the library's explanation (detection.explain), over HTTP."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from service_synth import fleet

from service.api.app import create_app
from service.server import serve_in_thread
from service.settings import Settings

TOKEN = "t0ken"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
KEYS = {"state", "text", "share", "majority_share", "contribution", "action", "majority_action"}


@pytest.fixture
def solved(rng: np.random.Generator) -> Iterator[httpx.Client]:
    cfg: dict[str, Any] = {
        "scenario": {"enabled": False},
        "solver": {"period_s": 3600.0},  # only POST /v1/solve solves
        "api_token": TOKEN,
    }
    with tempfile.TemporaryDirectory() as data_dir:  # persistence on, never in the checkout
        app = create_app(Settings(**cfg, data_dir=Path(data_dir)))
        with serve_in_thread(app) as url, httpx.Client(base_url=url, timeout=60.0) as c:
            obs, _ = fleet(20, 3, 60, rng)
            items = [o.to_dict() for o in obs]
            for k in range(0, len(items), 500):
                r = c.post(
                    "/v1/observations", json={"observations": items[k : k + 500]}, headers=AUTH
                )
                assert r.status_code == 202
            assert c.post("/v1/solve", headers=AUTH).json()["status"] == "optimal"
            yield c


def test_every_agent_object_explains_its_score(solved: httpx.Client) -> None:
    page = solved.get("/v1/agents").json()
    assert len(page["agents"]) == 23
    for a in page["agents"]:
        ex = a["explanation"]
        assert ex["metric"] == "chi2"
        assert ex["score"] == pytest.approx(a["distance"], abs=1e-9)  # this solve's score
        # first solve: the averaged score and threshold are the raw ones
        head = "Flagged" if a["flagged"] else "Drives like the majority"
        assert ex["summary"].startswith(head), ex["summary"]
        assert 1 <= len(ex["states"]) <= 3
        for st in ex["states"]:
            assert KEYS <= set(st) and st["state"] in a["visited_states"]
            assert 0 < st["share"] <= 1 and 0 <= st["majority_share"] <= 1
        # the features' contributions add up to the score, the largest first
        assert sum(e["contribution"] for e in ex["shares"]) == pytest.approx(a["distance"])
        if a["distance"] > 0:
            assert ex["shares"][0]["contribution"] > 0
    one = page["agents"][0]
    assert solved.get(f"/v1/agents/{one['agent_id']}").json()["explanation"] == one["explanation"]
    for a in solved.get("/v1/anomalies").json()["agents"]:
        assert a["explanation"]["summary"].startswith(("Flagged", "Still flagged"))


def test_the_openapi_document_declares_the_explanation(solved: httpx.Client) -> None:
    schemas = solved.get("/openapi.json").json()["components"]["schemas"]
    prop = schemas["Agent"]["properties"]["explanation"]
    refs = {s.get("$ref", "") for s in prop.get("anyOf", [prop])}
    assert "#/components/schemas/Explanation" in refs
    assert KEYS <= set(schemas["ExplainedState"]["properties"])
    assert set(schemas["ExplainedState"]["required"]) == KEYS
