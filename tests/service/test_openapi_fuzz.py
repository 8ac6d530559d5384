"""Outside clients: schemathesis (4.x Python API) generates requests for every operation of
``/openapi.json``, valid ones and invalid ones, and checks each answer against the document.

The app runs over real HTTP with a small synthetic window (``service_synth.fleet``) and a token:
first the read routes before any solve (their declared 503s), then every operation after one
solve. Checks: no 5xx (``not_a_server_error``), the body matches the declared schema of its
status (``response_schema_conformance``), and the status and content type are declared ones.
"""

from __future__ import annotations

import contextlib
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import numpy as np
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hseed
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from service_synth import fleet

from observations.record import FIELDS
from service.api.app import create_app
from service.api.schemas import OBSERVATION_PROPERTIES
from service.server import serve_in_thread
from service.settings import Settings

TOKEN = "fuzz-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CHECKS = [
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
    content_type_conformance,
]
# generated cases per operation and mode once solved; operations without inputs have one case
EXAMPLES = {GenerationMode.POSITIVE: 200, GenerationMode.NEGATIVE: 80}
BEFORE_SOLVE_EXAMPLES = 25
READS = ("/v1/reward", "/v1/agents", "/v1/agents/{agent_id}", "/v1/anomalies")


@contextlib.contextmanager
def _service(rng: np.random.Generator) -> Iterator[str]:
    cfg = Settings(
        scenario={"enabled": False},
        solver={"period_s": 3600.0},
        api_token=TOKEN,
        max_body_bytes=64 * 1024,
        persist=False,
    )
    with serve_in_thread(create_app(cfg)) as url:
        obs, _ = fleet(12, 2, 40, rng)
        items = [o.to_dict() for o in obs]
        for k in range(0, len(items), 200):
            body = {"observations": items[k : k + 200]}
            assert httpx.post(f"{url}/v1/observations", json=body, headers=AUTH).status_code == 202
        yield url


def _has_inputs(op: Any) -> bool:
    return any(len(p) for p in (op.path_parameters, op.query, op.headers, op.body))


def _fuzz(op: Any, mode: Any, examples: int, call: Callable[[Any], None], seed: int) -> None:
    @hseed(seed)
    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        phases=[Phase.explicit, Phase.generate],  # a failure is reported as drawn, unshrunk
        suppress_health_check=list(HealthCheck),
    )
    @given(case=op.as_strategy(generation_mode=mode))
    def run(case: Any) -> None:
        call(case)

    run()


def test_the_document_declares_every_answer() -> None:
    app = create_app(Settings(scenario={"enabled": False}, persist=False))
    doc = app.openapi()
    paths = doc["paths"]
    expected = {
        ("get", "/healthz"): {"200"},
        ("get", "/v1/reward"): {"200", "503"},
        ("get", "/v1/agents"): {"200", "422", "503"},
        ("get", "/v1/agents/{agent_id}"): {"200", "404", "422", "503"},
        ("get", "/v1/anomalies"): {"200", "422", "503"},
        ("post", "/v1/observations"): {"202", "401", "413", "422"},
        ("post", "/v1/solve"): {"200", "401"},
        ("get", "/v1/scenario"): {"200"},
        ("get", "/metrics"): {"200"},
    }
    for (method, path), codes in expected.items():
        responses = paths[path][method]["responses"]
        assert codes <= set(responses), (path, set(responses))
        for code in codes - {"200"} if path == "/metrics" else codes:
            content = responses[code]["content"]["application/json"]["schema"]
            assert "$ref" in content, (path, code)  # a named model, not an empty schema
    assert "text/plain" in paths["/metrics"]["get"]["responses"]["200"]["content"]
    for path in ("/v1/observations", "/v1/solve"):
        assert paths[path]["post"]["security"] == [{"HTTPBearer": []}]
    assert doc["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    assert tuple(OBSERVATION_PROPERTIES) == FIELDS  # the body schema lists the contract's fields


def test_every_operation_conforms_to_the_openapi_document(rng: np.random.Generator) -> None:
    cases: Counter[str] = Counter()
    statuses: Counter[int] = Counter()
    with _service(rng) as url, httpx.Client(timeout=60.0) as http:
        # before the first solve a read's 503 is its documented answer, not a server error
        unsolved = schemathesis.Config.from_dict(
            {"checks": {"not_a_server_error": {"expected-statuses": ["2xx", "3xx", "4xx", "503"]}}}
        )
        early = schemathesis.openapi.from_url(f"{url}/openapi.json", config=unsolved)
        schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
        ops = [result.ok() for result in schema.get_all_operations()]
        assert {op.path for op in ops} >= {"/healthz", "/v1/solve", "/v1/observations", *READS}

        def call(case: Any) -> None:
            cases[f"{case.operation.label}"] += 1
            # every other case carries the token: the POSTs answer 401 or do their work
            headers = AUTH if cases.total() % 2 else {}
            response = case.call(base_url=url, headers=headers, timeout=60)
            statuses[response.status_code] += 1
            case.validate_response(response, checks=CHECKS)

        for result in early.get_all_operations():  # before the first solve: the declared 503s
            op = result.ok()
            if op.path in READS:
                _fuzz(op, GenerationMode.POSITIVE, BEFORE_SOLVE_EXAMPLES, call, seed=1)
        before = cases.total()
        assert http.post(f"{url}/v1/solve", headers=AUTH).json()["status"] == "optimal"
        for op in ops:
            for mode, n in EXAMPLES.items():
                if mode is GenerationMode.NEGATIVE and not _has_inputs(op):
                    continue  # nothing to make invalid
                _fuzz(op, mode, n if _has_inputs(op) else 5, call, seed=2)
    print(f"schemathesis: {cases.total()} cases ({before} before the first solve): {dict(cases)}")
    print(f"statuses: {dict(sorted(statuses.items()))}")
    assert cases.total() >= 1000
    assert {200, 202, 401, 404, 422, 503} <= set(statuses)  # answers and errors both exercised
    assert set(cases) == {op.label for op in ops}  # every operation was called
