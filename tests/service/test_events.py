"""The event stream of the live page: the broker, its bounded queues and /v1/events over HTTP."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from service_synth import fleet

from service.api import event_payloads as payloads
from service.api import events
from service.api.app import create_app
from service.ingest.window_counts import AgentPosition
from service.server import serve_in_thread
from service.settings import Settings
from service.solving.results import WorkerState
from solver.discretize import Discretization


def _parse(raw: str) -> list[tuple[str, dict[str, Any]]]:
    """(event, data) of every complete event in a text/event-stream body."""
    out = []
    for block in raw.split("\n\n"):
        fields = dict(
            line.split(": ", 1) for line in block.splitlines() if line and not line.startswith(":")
        )
        if "event" in fields:
            out.append((fields["event"], json.loads(fields["data"])))
    return out


def test_encode_is_one_event_with_json_and_no_nan() -> None:
    raw = payloads.encode("solve", {"a": math.nan, "b": [1.5, math.inf], "c": "x"}, 7).decode()
    assert raw == 'event: solve\nid: 7\ndata: {"a":null,"b":[1.5,null],"c":"x"}\n\n'


def test_grid_axes_index_the_state_labels() -> None:
    disc = Discretization()
    grid = payloads.grid_axes(disc)
    labels = disc.state_labels()
    assert math.prod(grid["shape"]) == len(labels) == 27
    sp, dv, gap = grid["axes"]
    assert (sp["unit"], dv["unit"], gap["unit"]) == ("m/s", "m/s", "m")
    assert sp["bins"] == [[None, 27.0], [27.0, 31.0], [31.0, None]]
    # s = (i_speed * n_dv + i_dv) * n_gap + i_gap, as the page reads it
    assert labels[(2 * 3 + 0) * 3 + 1] == "v>=31|dv<-4|gap50..100"
    headway = payloads.grid_axes(Discretization(gap_mode="headway"))
    assert headway["axes"][2]["unit"] == "s"


def test_a_full_queue_drops_its_oldest() -> None:
    async def go() -> tuple[list[bytes | None], int]:
        sub = events.Subscriber(3)
        for k in range(5):
            sub.put(b"%d" % k)
        got = [await sub.get(0.01) for _ in range(4)]
        return got, sub.dropped

    got, dropped = asyncio.run(go())
    assert got == [b"2", b"3", b"4", None] and dropped == 2


def _pos(agent: str, t: float) -> AgentPosition:
    return AgentPosition(agent, t, 1, 30.0, 10.0 * t, -5.0, 100.0 + t)


def test_the_broker_publishes_on_a_new_state_and_never_waits_for_a_client() -> None:
    box = {"state": WorkerState()}
    pos = [_pos("a", 1.0), _pos("b", 2.0)]
    broker = events.EventBroker(
        lambda: box["state"],
        lambda: pos,
        payloads.grid_axes(Discretization()),
        payloads.road_of(None),
        period_s=0.0,
        queue_size=4,
    )

    async def go() -> tuple[list[str], list[str], float]:
        slow = broker.subscribe()  # never read: its queue stays at 4 events
        await broker.step()
        await broker.step()  # same state: no second solve event
        box["state"] = WorkerState(solves=1, stale=True, reason="no data")
        t0 = time.perf_counter()
        for _ in range(50):
            await broker.step()
        took = time.perf_counter() - t0
        late = broker.subscribe()  # a new client gets the road and the newest state first
        first = [_parse((await late.get(0.1) or b"").decode())[0][0] for _ in range(3)]
        kinds = []
        while (item := await slow.get(0.0)) is not None:
            kinds.append(_parse(item.decode())[0][0])
        return first, kinds, took

    first, kinds, took = asyncio.run(go())
    assert first == ["road", "solve", "positions"]
    assert len(kinds) == 4 and broker.stats.dropped > 40  # bounded, the oldest dropped
    assert broker.stats.solve_events == 2  # one per published state
    assert broker.stats.position_events == 52  # every step: period_s=0
    assert took < 5.0


def test_positions_payload_joins_scores_and_flags() -> None:
    body = payloads.positions_payload([_pos("b", 2.0), _pos("a", 3.0)], None)
    assert body["fields"] == list(payloads.POSITION_FIELDS)
    assert [r[0] for r in body["agents"]] == ["a", "b"] and body["t"] == 3.0
    assert body["agents"][0] == ["a", 30.0, -5.0, 103.0, 1, 30.0, None, False]


def test_road_of_the_ring_has_its_lanes_to_scale() -> None:
    from sumo_scenarios.config import ScenarioConfig

    road = payloads.road_of(ScenarioConfig().net_file)
    assert road["source"] == "scenario" and {ln["index"] for ln in road["lanes"]} == {0, 1, 2}
    lane0 = [np.array(ln["points"]) for ln in road["lanes"] if ln["index"] == 0]
    length = sum(float(np.hypot(*np.diff(p, axis=0).T).sum()) for p in lane0)
    assert length == pytest.approx(3000.0, rel=0.02)  # the 3 km ring


@pytest.fixture
def service(rng: np.random.Generator) -> Iterator[tuple[str, Any]]:
    settings = Settings(scenario={"enabled": False}, solver={"period_s": 3600.0}, persist=False)
    app = create_app(settings)
    obs, _ = fleet(20, 4, 60, rng)
    placed = [
        dataclasses.replace(o, x=o.t * o.speed, y=3.2 * o.lane, pos=o.t * o.speed) for o in obs
    ]
    with serve_in_thread(app) as url:
        r = httpx.post(
            f"{url}/v1/observations", json={"observations": [o.to_dict() for o in placed]}
        )
        assert r.status_code == 202
        yield url, app


def _read_events(
    client: httpx.Client, url: str, until: Any, timeout_s: float = 60.0
) -> list[tuple[str, dict[str, Any]]]:
    """Events from one connection until ``until(events)`` holds."""
    got: list[tuple[str, dict[str, Any]]] = []
    buf = ""
    deadline = time.monotonic() + timeout_s
    with client.stream("GET", f"{url}/v1/events") as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        for chunk in r.iter_text():
            buf += chunk
            *done, buf = buf.split("\n\n")
            got += _parse("\n\n".join(done) + "\n\n")
            if until(got) or time.monotonic() > deadline:
                break
    return got


def test_the_stream_over_http(service: tuple[str, Any]) -> None:
    url, app = service
    with httpx.Client(timeout=60.0) as c:
        first = _read_events(c, url, lambda ev: len(ev) >= 3)
        assert [k for k, _ in first[:2]] == ["road", "solve"]
        assert first[1][1]["result"] is None  # nothing solved yet
        pos = next(d for k, d in first if k == "positions")
        assert len(pos["agents"]) == 24 and all(r[6] is None for r in pos["agents"])
        assert c.post(f"{url}/v1/solve").json()["status"] == "optimal"
        solved = _read_events(
            c, url, lambda ev: any(k == "solve" and d["result"] for k, d in ev), 30.0
        )
        body = next(d for k, d in solved if k == "solve" and d["result"])
        api = c.get(f"{url}/v1/agents").json()
        res = body["result"]
        assert res["threshold"] == api["threshold"]
        assert {a["agent_id"]: a["score"] for a in res["agents"]} == {
            a["agent_id"]: a["score"] for a in api["agents"]
        }
        assert [a["agent_id"] for a in res["agents"] if a["flagged"]] == [
            a["agent_id"] for a in c.get(f"{url}/v1/anomalies").json()["agents"]
        ]
        assert len(res["r0"]) == len(res["states"]) == math.prod(body["grid"]["shape"])
        # explanations travel for the flagged agents only, equal to the API's
        by_id = {a["agent_id"]: a for a in api["agents"]}
        for a in res["agents"]:
            want = by_id[a["agent_id"]].get("explanation") if a["flagged"] else None
            assert a.get("explanation") == want
        assert any("explanation" in a for a in res["agents"])  # the fleet's anomalies are flagged
        assert body["timeline"][-1]["status"] == "optimal" and body["timeline"][-1]["agents"] == 24
        # the positions now carry each agent's score and flag from that solve
        scores = {a["agent_id"]: (a["score"], a["flagged"]) for a in res["agents"]}

        def scored(ev: list[tuple[str, dict[str, Any]]]) -> bool:
            return any(k == "positions" and d["agents"][0][6] is not None for k, d in ev)

        later = _read_events(c, url, scored, 10.0)
        rows = next(d for k, d in reversed(later) if k == "positions")["agents"]
        assert {r[0]: (r[6], r[7]) for r in rows} == {
            k: (pytest.approx(s, abs=1e-6), f) for k, (s, f) in scores.items()
        }
        size = len(payloads.encode("solve", body))
        assert size < 200_000, size
    deadline = time.monotonic() + 10.0
    while app.state.events.subscribers and time.monotonic() < deadline:
        time.sleep(0.05)  # every closed connection left the broker
    assert app.state.events.subscribers == 0


def test_the_page_and_its_files_are_served(service: tuple[str, Any]) -> None:
    url, _ = service
    page = httpx.get(f"{url}/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    for ref in ("/static/app.js", "/static/style.css"):
        assert ref in page.text
        assert httpx.get(f"{url}{ref}").status_code == 200
    assert "http" not in page.text  # no address outside this service
    js = httpx.get(f"{url}/static/app.js").text
    assert "https://" not in js and 'new EventSource("/v1/events")' in js
    assert "/v1/events" not in httpx.get(f"{url}/openapi.json").json()["paths"]


def test_the_stream_is_in_the_metrics() -> None:
    from prometheus_client import generate_latest

    from service.metrics import ServiceMetrics

    box = {"state": WorkerState()}
    broker = events.EventBroker(
        lambda: box["state"],
        lambda: [_pos("a", 1.0)],
        payloads.grid_axes(Discretization()),
        payloads.road_of(None),
        period_s=0.0,
        queue_size=2,
    )
    m = ServiceMetrics()
    m.watch_events(broker)

    async def go() -> None:
        broker.subscribe()  # never read: a queue of 2 drops from the third event on
        for _ in range(3):
            await broker.step()

    asyncio.run(go())
    text = generate_latest(m.registry).decode()
    assert "tas_event_clients 1.0" in text
    assert 'tas_events_total{event="solve"} 1.0' in text
    assert 'tas_events_total{event="positions"} 3.0' in text
    dropped = broker.stats.dropped
    assert dropped > 0 and f"tas_events_dropped_total {float(dropped)}" in text
