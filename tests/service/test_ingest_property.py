"""Property: whatever JSON a client posts as observations, the answer is a 202 or a 422 naming
the field (never a 5xx, never a dropped connection), and every observation that got its 202 is
in the window the next solve reads, unless the window length excludes it.

Every field of an item is drawn from its valid range, its bounds and just beyond them, or any
JSON value (huge integers, NaN and infinities included); the agents are few, so batches meet
the time order of an agent and the clock's quorum, and some jump the clock.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from observations.record import BOUNDS, FIELDS
from service.api.app import create_app
from service.server import serve_in_thread
from service.settings import Settings

WINDOW_S = 120.0
_JSON_TYPE = {"Content-Type": "application/json"}
_TEXT = st.text(st.characters(exclude_categories=["Cs"]), max_size=12)
_JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.sampled_from([2**31, 2**63, -(2**63), 2**64, 10**400, -(10**400)])
    | st.floats()
    | _TEXT,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_TEXT, inner, max_size=3),
    max_leaves=4,
)
_JUMPS_S = (3700.0, 1e6)  # relative times too: far ahead of the stream, and room after them
_AGENTS = st.sampled_from([f"v{k}" for k in range(6)])


def _number(field: str, valid: bool) -> st.SearchStrategy[Any]:
    lo, hi = BOUNDS[field]
    edges = [lo, hi, lo - 1, hi + 1, -hi if lo else -1.0]
    if field == "lane":
        inside = st.integers(0, 3) | st.sampled_from([0, 255])
        return inside if valid else inside | st.sampled_from([int(v) for v in edges])
    if field == "t":  # relative to the stream (the test adds it), or a jump now and then
        near = st.floats(0.0, 5.0).map(lambda v: round(v, 2))
        jumps = st.sampled_from(_JUMPS_S)
        return near | near | near | near | near | jumps if valid else near | st.sampled_from(edges)
    inside = st.floats(lo, hi) | st.sampled_from([lo, hi])
    return inside if valid else inside | st.sampled_from(edges)


def _value(field: str, valid: bool) -> st.SearchStrategy[Any]:
    if field in ("agent_id", "leader_id"):
        return _AGENTS if valid else _AGENTS | _JSON
    return _number(field, True) if valid else _number(field, False) | _JSON


@st.composite
def _item(draw: st.DrawFn, valid: bool) -> Any:
    if not valid and draw(st.integers(0, 20)) == 0:
        return draw(_JSON)  # not an object at all, now and then
    leader = draw(st.booleans())
    item: dict[str, Any] = {}
    for field in FIELDS:
        required = field in ("agent_id", "t", "speed", "lane")
        tied = field in ("leader_id", "leader_speed", "gap")
        if required or (tied and leader) or (not (valid and tied) and draw(st.integers(0, 4)) == 0):
            if valid or draw(st.integers(0, 20)) > 0:  # a required field missing, now and then
                item[field] = draw(_value(field, valid))
    if not valid and draw(st.integers(0, 20)) == 0:
        item["z"] = draw(_JSON)  # an unknown field
    return item


# a batch: (mostly valid, its items), three in four mostly valid; a mostly valid one may
# still break the time order of an agent
_BATCH = (
    st.integers(0, 3)
    .map(bool)
    .flatmap(
        lambda valid: st.tuples(st.just(valid), st.lists(_item(valid), min_size=1, max_size=8))
    )
)


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Any]]:
    cfg = Settings(  # persistence on: each batch is packed into the database's columns too
        scenario={"enabled": False},
        solver={"period_s": 3600.0},
        window={"length_s": WINDOW_S},
        data_dir=tmp_path_factory.mktemp("ingest"),
    )
    app = create_app(cfg)
    with serve_in_thread(app) as url:
        yield url, app


def _continue_the_stream(batch: list[Any], stream: list[float]) -> None:
    """Relative times (in [0, 5] s, or a jump) become times after the stream's last batch."""
    for item in batch:
        t = item.get("t") if isinstance(item, dict) else None
        if type(t) is float and (0.0 <= t <= 5.0 or t in _JUMPS_S):
            item["t"] = round(stream[0] + t, 2)
    stream[0] += 5.0
    batch.sort(key=lambda o: o["t"] if isinstance(o, dict) and type(o.get("t")) is float else 0)


def _named_field(item: Any, field: Any) -> bool:
    if not isinstance(item, dict):
        return field == "observation"
    return field in FIELDS or field in item


@pytest.mark.slow
def test_any_json_gets_a_202_or_a_422_naming_the_field_and_202s_stay(
    service: tuple[str, Any],
) -> None:
    url, app = service
    accepted: list[tuple[str, float]] = []
    statuses = {202: 0, 422: 0}
    posting = [0.0]
    stream = [0.0]  # [s] where the relative times of the next batch start

    @settings(
        max_examples=100,
        deadline=None,
        database=None,
        phases=[Phase.explicit, Phase.generate],  # a failure is reported as drawn, unshrunk
        suppress_health_check=list(HealthCheck),
    )
    @given(st.lists(_BATCH, min_size=1, max_size=5))
    def run(batches: list[tuple[bool, list[Any]]]) -> None:
        with httpx.Client(base_url=url, timeout=30.0) as c:
            for _, batch in batches:
                clock = app.state.store.snapshot_clock()
                stream[0] = max(stream[0], -math.inf if clock is None else clock)
                _continue_the_stream(batch, stream)
                body = json.dumps({"observations": batch})  # NaN and Infinity literals too
                t1 = time.perf_counter()
                r = c.post("/v1/observations", content=body, headers=_JSON_TYPE)
                posting[0] += time.perf_counter() - t1
                assert r.status_code in (202, 422), (r.status_code, r.text)
                statuses[r.status_code] += 1
                if r.status_code == 202:
                    accepted.extend((o["agent_id"], float(o["t"])) for o in batch)
                    continue
                loc = r.json()["detail"][0]["loc"]
                assert loc[:2] == ["body", "observations"], loc
                assert _named_field(batch[loc[2]], loc[3]), (loc, batch[loc[2]])
        store = app.state.store
        snap = store.snapshot()
        for agent, t in accepted:
            assert snap.window_end is not None and t <= snap.window_end
            if t >= snap.window_end - WINDOW_S:
                assert any(s[0] == t for s in store.agent_samples(agent)), (agent, t)

    t0 = time.perf_counter()
    run()
    print(f"{time.perf_counter() - t0:.1f} s ({posting[0]:.1f} s posting), {statuses}, ")
    print(f"{len(accepted)} observations accepted")
    assert statuses[202] >= 10 and statuses[422] >= 100, statuses
    with httpx.Client(base_url=url, timeout=60.0) as c:  # the solve reads that window
        solve = c.post("/v1/solve").json()
        reward = c.get("/v1/reward")
    if solve["status"] == "optimal":
        assert reward.json()["window"]["end"] == app.state.store.snapshot_clock()
