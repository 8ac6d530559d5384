"""Positions in the stream: accepted (422 naming the field otherwise), kept per agent by the store,
durable across a restart, and ignored by the detector (online and offline)."""

from __future__ import annotations

import dataclasses
import json
import math
import sqlite3
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from service_synth import fleet

from detection.defaults import DEFAULT_PIPELINE
from detection.pipeline import fit_model
from detection.result import detect_tracks, result_object
from detection.tracks import read_tracks, write_observations
from observations.record import Observation
from service.api.app import create_app
from service.ingest.persist import DB_FILE, ObservationLog, decode, encode
from service.ingest.store import TrajectoryStore
from service.server import serve_in_thread
from service.settings import Settings
from service.solving.worker import SolveWorker
from solver.discretize import Discretization

RADIUS_M = 477.5  # a 3 km ring


def _placed(obs: list[Observation]) -> list[Observation]:
    """The same samples with positions on a ring (each agent at its own place, moving on)."""
    out = []
    for o in obs:
        pos = (hash(o.agent_id) % 3000 + o.t * o.speed) % 3000.0
        a = pos / RADIUS_M
        out.append(
            dataclasses.replace(
                o, x=500.0 + RADIUS_M * math.cos(a), y=500.0 + RADIUS_M * math.sin(a), pos=pos
            )
        )
    return out


@pytest.fixture
def traffic(rng: np.random.Generator) -> list[Observation]:
    obs, _ = fleet(24, 4, 80, rng)
    return obs


def test_the_store_keeps_each_agents_latest_position(traffic: list[Observation]) -> None:
    store = TrajectoryStore(Discretization(), window_s=300.0)
    store.add(traffic)  # without positions: nothing to draw
    assert store.positions() == []
    placed = _placed(traffic)
    later = [dataclasses.replace(o, t=o.t + 100.0) for o in placed]
    store.add(later[: len(later) // 2])
    newest: dict[str, Observation] = {}
    for o in later[: len(later) // 2]:
        newest[o.agent_id] = o
    got = {p.agent_id: p for p in store.positions()}
    assert set(got) == set(newest)
    for agent, o in newest.items():
        p = got[agent]
        assert (p.t, p.lane, p.speed, p.x, p.y, p.pos) == (o.t, o.lane, o.speed, o.x, o.y, o.pos)
    # a later sample without a position leaves the last known one (and its time) in place
    agent = next(iter(newest))
    store.add(
        [dataclasses.replace(newest[agent], t=newest[agent].t + 1.0, x=None, y=None, pos=None)]
    )
    assert {p.agent_id: p for p in store.positions()}[agent].t == newest[agent].t


def test_the_database_keeps_positions_and_upgrades_an_old_file(
    tmp_path: Path, traffic: list[Observation]
) -> None:
    placed = _placed(traffic[:50])
    mixed = placed[:10] + traffic[10:20] + [dataclasses.replace(placed[20], y=None)]
    for batch in (placed, mixed, traffic[:30]):
        assert decode(encode(batch)) == batch
    assert encode(traffic[:30])[11:] == (None, None, None)  # no positions, no bytes
    # a database written before positions existed: the first schema, one batch in it
    old = tmp_path / "old.sqlite3"
    conn = sqlite3.connect(old)
    conn.executescript(
        "CREATE TABLE batches (seq INTEGER PRIMARY KEY, t_min REAL NOT NULL, t_max REAL NOT NULL,"
        " n INTEGER NOT NULL, t BLOB NOT NULL, speed BLOB NOT NULL, accel BLOB NOT NULL,"
        " lane BLOB NOT NULL, leader_speed BLOB NOT NULL, gap BLOB NOT NULL,"
        " agent_id TEXT NOT NULL, leader_id TEXT NOT NULL);"
    )
    conn.execute(
        "INSERT INTO batches (t_min, t_max, n, t, speed, accel, lane, leader_speed, gap, agent_id,"
        " leader_id) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
        encode(traffic[:30])[:11],
    )
    conn.commit()
    conn.close()
    db = ObservationLog(old)
    db.append(placed)
    assert list(db.batches(1e9)) == [traffic[:30], placed]
    db.close()


def _body(obs: list[Observation]) -> dict[str, Any]:
    return {"observations": [o.to_dict() for o in obs]}


def test_positions_over_http_survive_a_restart(tmp_path: Path, traffic: list[Observation]) -> None:
    settings = Settings(scenario={"enabled": False}, solver={"period_s": 3600.0}, data_dir=tmp_path)
    placed = _placed(traffic)
    app = create_app(settings)
    with serve_in_thread(app) as url, httpx.Client(base_url=url, timeout=60.0) as c:
        bad = _body(placed[:5])
        bad["observations"][3]["pos"] = "far"
        r = c.post("/v1/observations", json=bad)
        assert r.status_code == 422
        assert r.json()["detail"][0]["loc"] == ["body", "observations", 3, "pos"]
        bad["observations"][3]["pos"] = None
        bad["observations"][2]["x"] = "INF"
        raw = json.dumps(bad).replace('"INF"', "1e400")  # JSON reads 1e400 as infinity
        r = c.post("/v1/observations", content=raw, headers={"content-type": "application/json"})
        assert r.status_code == 422
        assert r.json()["detail"][0]["loc"] == ["body", "observations", 2, "x"]
        assert c.post("/v1/observations", json=_body(placed)).status_code == 202
        before = sorted(app.state.store.positions(), key=lambda p: p.agent_id)
    assert len(before) == 28 and (tmp_path / DB_FILE).exists()
    app = create_app(settings)
    with serve_in_thread(app):
        after = sorted(app.state.store.positions(), key=lambda p: p.agent_id)
    assert after == before


def _without_timing(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if k not in ("solve", "solved_at")}


def test_the_detector_ignores_positions(tmp_path: Path, traffic: list[Observation]) -> None:
    placed = _placed(traffic)
    # offline, as `tas detect` reads a file
    answers = []
    for name, obs in (("plain", traffic), ("placed", placed)):
        path = tmp_path / f"{name}.jsonl"
        write_observations(path, obs)
        tracks = read_tracks(path)
        det = detect_tracks(tracks, fit_model(tracks, DEFAULT_PIPELINE), DEFAULT_PIPELINE)
        answers.append(_without_timing(result_object(det)))
    assert '"pos"' in (tmp_path / "placed.jsonl").read_text()
    assert answers[0] == answers[1]
    # online, as the service's worker solves its window
    online = []
    for obs in (traffic, placed):
        store = TrajectoryStore(Discretization(), window_s=300.0)
        store.add(obs)
        worker = SolveWorker(store, Settings(scenario={"enabled": False}))
        assert worker.run_once().status == "optimal"
        res = worker.state.result
        assert res is not None
        # the window as the solve saw it; taken_at is the wall time it was read, not its data
        window = dataclasses.replace(res.window, taken_at=None)
        online.append((res.r0, res.threshold, [a.to_dict(res.states) for a in res.agents], window))
    assert online[0] == online[1]
