"""Every method of the client against a live `tas serve` (one ``LocalService`` for the module),
the service's 401, 404, 422 and 503 as exceptions with its own message, and the async client."""

from __future__ import annotations

import asyncio
import datetime as dt
from collections.abc import Iterator

import pytest
from short_run import Run

from traffic_anomaly import (
    AsyncClient,
    Client,
    InvalidRequest,
    NotFound,
    NotSolved,
    Unauthorized,
)
from traffic_anomaly.local import LocalService

TOKEN = "live-token"
pytestmark = [pytest.mark.integration, pytest.mark.sumo]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Client]:
    env = {"TAS_SOLVER__PERIOD_S": "1"}  # a background solve every second
    with LocalService(token=TOKEN, env=env, data_dir=tmp_path_factory.mktemp("live")) as c:
        yield c


def test_every_method_against_a_live_service(live: Client, short_run: Run) -> None:
    c = live
    health = c.health()
    assert health.status == "ok" and health.solved is False
    with pytest.raises(NotSolved, match="HTTP 503: no solve has completed yet"):
        c.reward()
    assert c.scenario().enabled is False

    observations = short_run.observations()
    with (
        pytest.raises(Unauthorized, match="HTTP 401: missing or wrong bearer token"),
        Client(c.url) as anonymous,
    ):
        anonymous.post_observations(observations[:10])
    with pytest.raises(Unauthorized, match="HTTP 401"), Client(c.url, token="nope") as wrong:
        wrong.solve()
    before = dt.datetime.now(dt.UTC)
    assert c.post_observations(observations, source="short-run", batch_size=1000) == 2400
    assert c.accepted == 2400 and c.posted_at is not None and c.posted_at > before

    reward = c.wait_for_solve(timeout_s=120.0)  # the background solve, every second
    assert reward.window.taken_at is not None and reward.window.taken_at > c.posted_at
    assert reward.window.end == 59.0
    assert reward.solve.status == "optimal" and len(reward.r0) == len(reward.states)
    assert c.health().solved is True

    everyone = c.agents()
    assert everyone.total == len(everyone) == reward.window.agents
    assert {"short-run:1:" + a for a in short_run.labels} <= set(everyone.ids)  # NAME:RUN:ID
    for a in everyone:
        assert a.flagged is (a.score > everyone.threshold)
        assert set(a.reward) == set(a.visited_states) <= set(reward.states)
    anomalies = c.anomalies()
    assert set(anomalies.ids) == {a.agent_id for a in everyone if a.flagged}
    assert [a.score for a in anomalies] == sorted((a.score for a in anomalies), reverse=True)
    assert anomalies.ids, "the seed's run has flagged drivers"
    assert c.agents(flagged=True).ids == [a.agent_id for a in everyone if a.flagged]
    assert c.agents(limit=5, offset=10).ids == everyone.ids[10:15]
    assert len(c.anomalies(eps=0.0)) == sum(a.score > 0 for a in everyone)
    top = c.agent(anomalies.ids[0])
    assert top.to_dict() == anomalies.agents[0].to_dict()
    assert top.summary is not None and top.summary.startswith("Flagged")
    assert c.agent(top.agent_id, eps=1e9).flagged is False
    vehicle = top.agent_id.split(":", 2)[2]  # the producer's own id, addressed by its source
    assert c.agent(vehicle, source="short-run").agent_id == top.agent_id
    assert c.agent(vehicle, source="short-run", run=1).agent_id == top.agent_id
    with pytest.raises(NotFound, match="HTTP 404: agent 'nobody' is not in the last solve"):
        c.agent("nobody")

    last = observations[-1]
    bad = [dict(last, t=last["t"] + 1.0), dict(last, t=last["t"] + 2.0, speed=-1.0)]
    with pytest.raises(InvalidRequest) as info:
        c.post_observations(bad)
    assert str(info.value) == (
        "POST /v1/observations: HTTP 422: observations[1].speed: must be a number in "
        "[0, 150], got -1 (observation 1 of those given; the 0 before its batch were accepted)"
    )
    assert info.value.errors[0]["loc"] == ["body", "observations", 1, "speed"]
    with pytest.raises(InvalidRequest, match=r"HTTP 422: query.eps: "):
        c.anomalies(eps=-1.0)

    solve = c.solve()  # nothing accepted since ``reward``: its answer stands, nothing refitted
    assert solve.status == "optimal" and solve.agents >= len(short_run.labels)
    assert c.wait_for_solve().solved_at >= reward.solved_at  # it holds every accepted batch
    assert 'tas_observations_total{source="http"}' in c.metrics()


def _renamed(run: Run, prefix: str) -> list[dict[str, object]]:
    """The run's observations with every vehicle renamed: other agents of the same window."""
    out = []
    for o in run.observations():
        o["agent_id"] = prefix + o["agent_id"]
        if o["leader_id"] is not None:
            o["leader_id"] = prefix + o["leader_id"]
        out.append(o)
    return out


def test_the_async_client(live: Client, short_run: Run) -> None:
    observations = _renamed(short_run, "async-")

    async def run() -> None:
        async with AsyncClient(live.url, token=TOKEN) as c:
            assert (await c.health()).status == "ok"
            async with AsyncClient(live.url) as anonymous:
                with pytest.raises(Unauthorized, match="missing or wrong bearer token"):
                    await anonymous.post_observations(observations[:5])
            assert await c.post_observations(observations, batch_size=800) == 2400
            reward = await c.wait_for_solve(timeout_s=120.0)
            assert reward.window.taken_at is not None and c.posted_at is not None
            assert reward.window.taken_at > c.posted_at
            agents = await c.agents()
            assert {a for a in agents.ids if a.startswith("async-")} == {
                "async-" + a for a in short_run.labels
            }
            anomalies = await c.anomalies()
            assert set(anomalies.ids) == {a.agent_id for a in agents if a.flagged}
            assert (await c.agent(agents.ids[0])).agent_id == agents.ids[0]
            with pytest.raises(NotFound, match="agent 'nobody' is not in the last solve"):
                await c.agent("nobody")
            assert (await c.solve()).status == "optimal"
            assert (await c.scenario()).enabled is False
            assert "tas_solve_seconds_count" in await c.metrics()

    asyncio.run(run())
