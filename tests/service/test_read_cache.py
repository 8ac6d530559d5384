"""The read bodies serialised once per answer: the same JSON as built per request, the same
models, one build per published state."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from pydantic import BaseModel

from service import schemas
from service.read_cache import (
    ReadBodies,
    ReadCache,
    agents_body,
    anomalies_body,
    dumps,
    reward_body,
)
from service.results import (
    AgentResult,
    DetectionResult,
    SolveSummary,
    WindowInfo,
    WorkerState,
    make_result,
)

STATES = ("s0", "s1", "s2", "s3")


def _result(rng: np.random.Generator, n_agents: int = 30) -> DetectionResult:
    agents = []
    for k in rng.permutation(n_agents).tolist():
        visited = tuple(sorted(rng.choice(len(STATES), size=2, replace=False).tolist()))
        score = float(rng.random())
        agents.append(
            AgentResult(
                agent_id=f"veh{k}",
                distance=float(rng.random()),
                flagged=score > 0.7,
                visited=visited,
                reward=tuple(float(x) for x in rng.random(len(STATES))),
                slack=0.0,
                samples=int(rng.integers(10, 300)),
                transitions=50,
                last_t=12.5,
                score=score,
                flagged_since=3.0 if score > 0.7 else None,
                history=((1.0, score), (2.0, 0.5 * score)),
            )
        )
    return make_result(
        states=STATES,
        r0=rng.random(len(STATES)),
        threshold=0.7,
        metric="dwelling_regret",
        agents=agents,
        window=WindowInfo(0.0, 60.0, n_agents, 1500),
        solve=SolveSummary("optimal", 1.25, 300, True, "lp", n_agents, solver="ipm", blocks=9),
    )


def _same(raw: bytes, expected: dict[str, Any], model: type[BaseModel]) -> None:
    got = json.loads(raw)
    assert got == expected
    assert model.model_validate(got).model_dump(mode="json") == got


@pytest.mark.parametrize("stale", [False, True])
def test_bodies_equal_the_per_request_json(rng: np.random.Generator, stale: bool) -> None:
    res = _result(rng)
    st = WorkerState(res, res.solve, stale, "solve failed: x" if stale else None, 3)
    b = ReadBodies.build(st)
    _same(b.reward, reward_body(st, res), schemas.Reward)
    _same(b.anomalies, anomalies_body(st, res, None), schemas.Anomalies)
    assert [a["agent_id"] for a in json.loads(b.anomalies)["agents"]] == [
        a.agent_id for a in res.flagged()
    ]  # largest score first
    for flagged in (None, True, False):
        for limit, offset in ((1000, 0), (5, 0), (5, 7), (3, 100)):
            expected = agents_body(st, res, flagged, None, limit, offset)
            _same(b.agents_page(flagged, limit, offset), expected, schemas.AgentPage)
    for a in res.agents:
        _same(b.agent[a.agent_id], a.to_dict(res.states), schemas.Agent)


def test_bytes_are_what_jsonresponse_renders(rng: np.random.Generator) -> None:
    from fastapi.responses import JSONResponse

    res = _result(rng, 5)
    st = WorkerState(res, res.solve, False, None, 1)
    assert ReadBodies.build(st).reward == JSONResponse(reward_body(st, res)).body
    assert dumps({"a": "ü", "b": [1.5, None]}) == JSONResponse({"a": "ü", "b": [1.5, None]}).body


def test_one_build_per_published_state(rng: np.random.Generator) -> None:
    res = _result(rng, 5)
    st = WorkerState(res, res.solve, False, None, 1)
    cache = ReadCache()
    assert cache.get(st) is None
    b = cache.build(st)
    assert cache.get(st) is b and cache.build(st) is b
    stale = WorkerState(res, res.solve, True, "solve stopped", 2)  # same result, new state
    assert cache.get(stale) is None
    assert json.loads(cache.build(stale).anomalies)["stale"] is True
    assert cache.get(st) is None  # only the last state is kept
    with pytest.raises(ValueError, match="no result"):
        ReadBodies.build(WorkerState())
