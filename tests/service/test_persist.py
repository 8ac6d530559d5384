"""Durable ingest: committed before the 202, the window rebuilt at start, old batches pruned."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from service_synth import fleet

from observations.record import Observation
from service.api.app import create_app
from service.cli import _settings, add_parser
from service.ingest.feeder import ScenarioFeeder
from service.ingest.persist import DB_FILE, ObservationLog, Pruner, decode, encode
from service.ingest.producers import EMBEDDED, ProducerRun
from service.ingest.store import StoreSnapshot, TrajectoryStore
from service.server import serve_in_thread
from service.settings import ScenarioSettings, Settings
from solver.discretize import Discretization
from traffic_anomaly.local import LocalService


def _settings_for(data_dir: Path, **window: Any) -> Settings:
    return Settings(
        scenario={"enabled": False}, solver={"period_s": 3600.0}, window=window, data_dir=data_dir
    )


@contextlib.contextmanager
def _running(settings: Settings) -> Iterator[tuple[httpx.Client, Any]]:
    app = create_app(settings)
    with serve_in_thread(app) as url, httpx.Client(base_url=url, timeout=60.0) as c:
        yield c, app


def _same_window(a: StoreSnapshot, b: StoreSnapshot) -> None:
    assert (a.window_start, a.window_end, a.n_samples, a.n_transitions) == (
        b.window_start,
        b.window_end,
        b.n_samples,
        b.n_transitions,
    )
    assert np.array_equal(a.D, b.D)
    assert sorted(a.agent_ids) == sorted(b.agent_ids)
    order = {agent: k for k, agent in enumerate(b.agent_ids)}
    for k, agent in enumerate(a.agent_ids):
        assert np.array_equal(a.Q[k], b.Q[order[agent]]), agent
        assert a.samples[k] == b.samples[order[agent]]


def test_encode_and_decode_are_inverse() -> None:
    batch = [
        Observation("veh1", 1.5, 30.25, 2, -0.5, "veh\u00e9 \x00", 29.0, 12.5),
        Observation("v\n2", 2.0, 0.0, 0, None, None, None, None),
    ]
    assert decode(encode(batch)) == batch
    assert decode(encode(batch), t_min=1.75) == batch[1:]


def test_a_restart_rebuilds_the_window(tmp_path: Path, rng: np.random.Generator) -> None:
    obs, _ = fleet(12, 3, 120, rng)  # 120 s of 15 agents; the window keeps the last 50 s
    items = [o.to_dict() for o in obs]
    settings = _settings_for(tmp_path, length_s=50.0)
    with _running(settings) as (c, app):
        for k in range(0, len(items), 300):
            assert c.post("/v1/observations", json={"observations": items[k : k + 300]}).is_success
        before = app.state.store.snapshot()
        assert before.window_start == 69.0 and before.window_end == 119.0
    with _running(settings) as (c, app):
        after = app.state.store.snapshot()
        _same_window(before, after)
        for agent in before.agent_ids:
            assert app.state.store.agent_samples(agent)
        # the rebuilt clock holds: the stream continues, a far-future sample is refused
        late = {"agent_id": "n0", "t": 200.0, "speed": 30.0, "lane": 0, "leader_id": None}
        assert c.post("/v1/observations", json={"observations": [late]}).status_code == 422
        assert c.post("/v1/observations", json={"observations": [dict(late, t=120.0)]}).is_success
        assert app.state.store.snapshot().window_end == 120.0
        assert after.accepted_total == 0  # the replay is not ingest (rate metrics)


def test_over_http_a_far_future_item_is_a_422_and_nothing_reaches_the_database(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    settings = Settings(scenario={"enabled": False}, solver={"period_s": 3600.0}, data_dir=tmp_path)
    app = create_app(settings)
    obs, _ = fleet(5, 1, 30, rng)
    items = [o.to_dict() for o in obs]
    with serve_in_thread(app) as url, httpx.Client(base_url=url) as c:
        assert c.post("/v1/observations", json={"observations": items}).status_code == 202
        before = app.state.store.snapshot()
        good = {"agent_id": "new", "t": 30.0, "speed": 30.0, "lane": 0, "leader_id": None}
        for batch, index in (
            ([dict(good, t=1e7)], 0),
            ([good, dict(good, agent_id="new2", t=31.0), dict(good, agent_id="far", t=1e7)], 2),
        ):
            r = c.post("/v1/observations", json={"observations": batch})
            assert r.status_code == 422, r.text
            assert r.json()["detail"][0]["loc"] == ["body", "observations", index, "t"]
            after = app.state.store.snapshot()
            assert (after.version, after.window_end, after.agent_ids) == (
                before.version,
                before.window_end,
                before.agent_ids,
            )
        assert 'tas_observation_batches_rejected_total{code="422"} 2.0' in c.get("/metrics").text
    with contextlib.closing(sqlite3.connect(tmp_path / "tas-observations.sqlite3")) as db:
        assert db.execute("SELECT count(*), sum(n), max(t_max) FROM batches").fetchone() == (
            1,
            len(items),
            29.0,
        )


def _batch(t0: float, agents: int = 5) -> list[Observation]:
    return [Observation(f"a{k}", t0 + dt, 30.0, 0) for dt in range(10) for k in range(agents)]


def test_pruning_removes_only_batches_older_than_the_retention(tmp_path: Path) -> None:
    db = ObservationLog(tmp_path / DB_FILE)
    try:
        for t0 in range(0, 500, 10):  # 50 batches, newest sample 499 s
            db.append(_batch(float(t0)))
        pruner = Pruner(db, retention_s=200.0)
        try:
            assert pruner.run_once() == 29 * 50  # batches whose newest t < 299: t0 = 0 ... 280
            assert pruner.run_once() == 0
        finally:
            pruner.stop()
        kept = [o.t for b in db.batches(1e9) for o in b]
        assert min(kept) == 290.0 and max(kept) == 499.0 and len(kept) == 21 * 50
        assert db.count() == (21, 21 * 50)
    finally:
        db.close()


def test_the_service_prunes_in_the_background(tmp_path: Path) -> None:
    settings = _settings_for(tmp_path, length_s=20.0)  # retention 40 s
    with _running(settings) as (c, app):
        for t0 in range(0, 200, 10):
            body = {"observations": [o.to_dict() for o in _batch(float(t0))]}
            assert c.post("/v1/observations", json=body).status_code == 202
        deadline = time.monotonic() + 30.0
        while ObservationLog.count(app.state.store.journal)[0] > 5:
            assert time.monotonic() < deadline, "no pruning within 30 s"
            time.sleep(0.2)
        oldest = min(o.t for b in app.state.store.journal.batches(1e9) for o in b)
        assert oldest >= 199.0 - 40.0 - 10.0  # whole batches: up to one batch older


def test_no_persist_writes_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # the default data dir is the working directory
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    settings = _settings(parser.parse_args(["serve", "--no-scenario", "--no-persist"]))
    assert settings.persist is False
    with _running(settings) as (c, app):
        body = {"observations": [o.to_dict() for o in _batch(0.0)]}
        assert c.post("/v1/observations", json=body).status_code == 202
        assert app.state.store.snapshot().n_samples == 50 and app.state.store.journal is None
    assert list(tmp_path.iterdir()) == []
    with _running(_settings(parser.parse_args(["serve", "--no-scenario"]))) as (c, app):
        assert c.post("/v1/observations", json=body).status_code == 202
    assert (tmp_path / DB_FILE).is_file()  # persistence is the default, in the working directory


def _serve(data_dir: Path, port: int, *args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, TAS_DATA_DIR=str(data_dir), TAS_SOLVER__PERIOD_S="3600")
    cmd = [sys.executable, "-m", "tas.cli", "serve", "--no-scenario", "--port", str(port), *args]
    return subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def test_an_unwritable_data_dir_stops_tas_serve_naming_the_setting(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    proc = _serve(blocker / "data", 1)
    out, _ = proc.communicate(timeout=60.0)
    assert proc.returncode == 2, out
    assert "TAS_DATA_DIR" in out and str(blocker) in out and "Traceback" not in out


def test_sigkill_during_ingest_loses_nothing_that_got_a_202(tmp_path: Path) -> None:
    env = {"TAS_SOLVER__PERIOD_S": "3600", "TAS_WINDOW__LENGTH_S": "86400"}
    service = LocalService(env={**env, "TAS_LOG_LEVEL": "warning"}, data_dir=tmp_path)
    service.start()
    acked: Counter[str] = Counter()
    in_flight: list[Counter[str]] = []
    stop = threading.Event()

    def post_until_killed() -> None:
        with httpx.Client(base_url=service.url, timeout=30.0) as c:
            t0 = 0.0
            while not stop.is_set():
                batch = [
                    {"agent_id": f"v{k}", "t": t0 + dt, "speed": 30.0, "lane": 0, "leader_id": None}
                    for dt in range(5)
                    for k in range(40 + int(t0) % 7)  # agents come and go
                ]
                counts = Counter(o["agent_id"] for o in batch)
                in_flight[:] = [counts]
                try:
                    r = c.post("/v1/observations", json={"observations": batch})
                except httpx.TransportError:
                    return  # killed: this batch may or may not have been committed
                assert r.status_code == 202, r.text
                acked.update(counts)
                in_flight.clear()
                t0 += 5.0

    try:
        poster = threading.Thread(target=post_until_killed)
        poster.start()
        deadline = time.monotonic() + 60.0
        while sum(acked.values()) < 20_000:  # mid-stream: about 100 batches acknowledged
            assert time.monotonic() < deadline and poster.is_alive()
            time.sleep(0.01)
        assert service.process is not None
        service.process.send_signal(signal.SIGKILL)
        service.process.wait(timeout=30.0)
        stop.set()
        poster.join(30.0)
    finally:
        stop.set()
        service.stop()
    # restart on the same data dir: every acknowledged batch is there, and at most the one batch
    # in flight at the kill in addition, whole or not at all
    with _running(_settings_for(tmp_path, length_s=86400.0)) as (_, app):
        snap = app.state.store.snapshot()
    stored = Counter(dict(zip(snap.agent_ids, snap.samples.tolist(), strict=True)))
    assert stored == acked or (in_flight and stored == acked + in_flight[0])
    assert sum(acked.values()) >= 20_000


def test_the_feeder_continues_after_a_rebuilt_window() -> None:
    store = TrajectoryStore(Discretization(), window_s=300.0, max_skew_s=4.0)
    feeder = ScenarioFeeder(store, ScenarioSettings())
    feeder._resume()
    assert feeder.runs == 0  # an empty store: the first seed
    replayed = [Observation("scenario:3:veh1", 100.0, 30.0, 0), Observation("veh3", 98.0, 30, 0)]
    store.restore([replayed], producers=[ProducerRun(EMBEDDED, 3, 60.0)])
    feeder._resume()
    assert feeder.runs == 3  # the seed after the runs the database holds
    first = [Observation("veh1", 0.0, 30.0, 0), Observation("veh2", 0.0, 30.0, 0)]
    store.add(first, source=EMBEDDED, vouched=True, fresh=True)  # the next simulation's start
    assert store.run_of(EMBEDDED) == ProducerRun(EMBEDDED, 4, 102.0)  # 2 s after the clock
    assert {"scenario:4:veh1", "scenario:3:veh1"} <= set(store.snapshot().agent_ids)
