"""The read bodies serialised once per answer: the same JSON as built per request, the same
models, built by the worker before it publishes (never on the read path)."""

from __future__ import annotations

import json
import tempfile
import threading
from typing import Any

import httpx
import numpy as np
import pytest
from pydantic import BaseModel
from service_synth import fleet

from service.api import schemas
from service.api.app import create_app
from service.server import serve_in_thread
from service.settings import Settings
from service.solving.read_cache import (
    ReadBodies,
    Served,
    agents_body,
    anomalies_body,
    dumps,
    reward_body,
)
from service.solving.results import (
    AgentResult,
    DetectionResult,
    SolveSummary,
    WindowInfo,
    WorkerState,
    make_result,
)
from solver.result import SolveInfo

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
        metric="regret",
        agents=agents,
        window=WindowInfo(0.0, 60.0, n_agents, 1500),
        solve=SolveSummary.of(
            SolveInfo("optimal", 1.0, 300, True, "lp", n_agents, solver="ipm", blocks=9), 1.25, 1500
        ),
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


def test_a_publish_builds_the_bodies_and_swaps_them_with_the_state(
    rng: np.random.Generator,
) -> None:
    res = _result(rng, 5)
    empty = Served()
    assert empty.state.result is None and empty.bodies is None
    st = WorkerState(res, res.solve, False, None, 1)
    served = empty.then(st)
    assert served.state is st and served.bodies is not None and served.bodies.state is st
    assert served.bodies.anomalies == dumps(anomalies_body(st, res, None))
    stale = WorkerState(res, res.solve, True, "solve stopped", 2)  # same result, new state
    again = served.then(stale)
    assert again.bodies is not None and again.bodies.state is stale
    assert again.bodies.parts is served.bodies.parts  # the agent objects are not serialised again
    assert json.loads(again.bodies.anomalies)["stale"] is True
    assert again.bodies.reward == dumps(reward_body(stale, res))
    other = _result(rng, 5)
    new = again.then(WorkerState(other, other.solve, False, None, 3))
    assert new.bodies is not None and new.bodies.parts is not again.bodies.parts
    assert new.bodies.agent == {a.agent_id: dumps(a.to_dict(other.states)) for a in other.agents}
    assert new.then(WorkerState(None, None, True, "no data", 4)).bodies is None
    with pytest.raises(ValueError, match="no result"):
        ReadBodies.build(WorkerState())


def test_the_worker_builds_the_bodies_before_the_reads(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    """After ``POST /v1/solve`` the answer's bodies exist: the reads serialise nothing, and send
    byte for byte the JSON built per request from the served state."""
    builds: list[str] = []  # the thread of every build
    build = ReadBodies.build

    def counted(cls: type[ReadBodies], st: WorkerState, prev: Any = None, **kw: Any) -> ReadBodies:
        builds.append(threading.current_thread().name)
        return build(st, prev, **kw)

    monkeypatch.setattr(ReadBodies, "build", classmethod(counted))
    obs, _ = fleet(20, 3, 60, rng)
    cfg = {"scenario": {"enabled": False}, "solver": {"period_s": 3600.0}}
    with tempfile.TemporaryDirectory() as data_dir:
        app = create_app(Settings(**cfg, data_dir=data_dir))
        with serve_in_thread(app) as url, httpx.Client(base_url=url, timeout=60.0) as c:
            items = [o.to_dict() for o in obs]
            assert c.post("/v1/observations", json={"observations": items}).status_code == 202
            assert c.post("/v1/solve").json()["status"] == "optimal"
            served = app.state.worker.served
            st, res = served.state, served.state.result
            assert res is not None and served.bodies is not None and served.bodies.state is st
            assert builds == ["tas-solve-on-demand"]  # in the thread that published
            expected = {
                "/v1/reward": reward_body(st, res),
                "/v1/anomalies": anomalies_body(st, res, None),
                "/v1/agents": agents_body(st, res, None, None, 1000, 0),
                "/v1/agents?flagged=true&limit=3&offset=1": agents_body(st, res, True, None, 3, 1),
                **{f"/v1/agents/{a.agent_id}": a.to_dict(res.states) for a in res.agents[:5]},
            }
            for path, body in expected.items():
                r = c.get(path)
                assert r.status_code == 200 and r.content == dumps(body), path
            assert builds == ["tas-solve-on-demand"]  # no read built anything
            assert res.flagged()  # the anomalies and the flagged page were not empty
