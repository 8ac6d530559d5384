"""The stream's clock over HTTP: quiet roads, a bad first clock, health, metrics, restarts."""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from service_synth import fleet

from observations.record import Observation
from service.api import app as app_module
from service.api.app import create_app
from service.server import serve_in_thread
from service.settings import Settings
from traffic_anomaly.local import LocalService


def _settings(data_dir: Path | None, **window: Any) -> Settings:
    return Settings(
        scenario={"enabled": False},
        solver={"period_s": 3600.0},
        window=window,
        data_dir=data_dir or Path("."),
        persist=data_dir is not None,
    )


@contextlib.contextmanager
def _running(settings: Settings) -> Iterator[tuple[httpx.Client, Any]]:
    app = create_app(settings)
    with serve_in_thread(app) as url, httpx.Client(base_url=url, timeout=60.0) as c:
        yield c, app


def _post(c: httpx.Client, obs: list[Observation]) -> httpx.Response:
    return c.post("/v1/observations", json={"observations": [o.to_dict() for o in obs]})


def _stray(t: float, agent: str = "stray") -> list[Observation]:
    return [Observation(agent, t, 30.0, 0)]


def _post_all(c: httpx.Client, obs: list[Observation], size: int = 400) -> None:
    for k in range(0, len(obs), size):
        r = _post(c, obs[k : k + size])
        assert r.status_code == 202, r.text


def _refused_for_the_clock(r: httpx.Response, index: int = 0) -> None:
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "observations", index, "t"]


def test_traffic_after_a_quiet_hour_is_accepted_and_solved(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    before, _ = fleet(18, 2, 100, rng)  # 100 s of 20 drivers
    after, _ = fleet(18, 2, 120, rng, t0=3700.0)  # an hour without traffic, then 120 s
    with _running(_settings(tmp_path, length_s=100.0)) as (c, app):
        _post_all(c, before)
        _refused_for_the_clock(_post(c, _stray(1e9)))
        r = _post(c, after[:400])  # the first batch after the hour: 20 agents agree
        assert r.status_code == 202, r.text
        _post_all(c, after[400:])
        _refused_for_the_clock(_post(c, _stray(1e9)))
        snap = app.state.store.snapshot()
        assert (snap.window_start, snap.window_end) == (3719.0, 3819.0)  # W = 100 s of it
        assert c.post("/v1/solve").json()["status"] == "optimal"
        window = c.get("/v1/reward").json()["window"]
        assert (window["start"], window["end"], window["agents"]) == (3719.0, 3819.0, 20)
        metrics = c.get("/metrics").text
    assert 'tas_observation_batches_refused_total{reason="clock"} 2.0' in metrics
    assert "tas_stream_clock_seconds 3819.0" in metrics


def test_a_bad_first_clock_is_refused_and_the_real_traffic_solved(
    rng: np.random.Generator,
) -> None:
    obs, _ = fleet(18, 2, 200, rng)  # 200 s of 20 drivers from t = 0
    with _running(_settings(None)) as (c, app):
        r = _post(c, _stray(1e12))
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "t"
        assert "must be a number in [-1e+10, 1e+10]" in r.json()["detail"][0]["msg"]
        r = _post(c, _stray(1e9))  # within the bounds: the clock rule refuses it
        _refused_for_the_clock(r)
        assert "store is empty" in r.json()["detail"][0]["msg"]
        assert app.state.store.snapshot().window_end is None
        _post_all(c, obs)
        assert c.post("/v1/solve").json()["status"] == "optimal"
        window = c.get("/v1/reward").json()["window"]
        assert (window["start"], window["end"], window["agents"]) == (0.0, 199.0, 20)


def test_health_is_degraded_while_clock_refusals_go_on(
    monkeypatch: pytest.MonkeyPatch, rng: np.random.Generator
) -> None:
    monkeypatch.setattr(app_module, "CLOCK_DEGRADED_S", 1.5)
    obs, _ = fleet(5, 0, 30, rng)
    with _running(_settings(None)) as (c, _):
        _post_all(c, obs)
        assert c.get("/healthz").json()["status"] == "ok"
        for _ in range(3):  # a wedged feed: every batch refused
            _refused_for_the_clock(_post(c, _stray(1e9)))
            health = c.get("/healthz").json()
            assert health["status"] == "degraded"
            assert "refused for the clock" in health["reason"]
            assert "TAS_WINDOW__CLOCK_QUORUM" in health["reason"]
            time.sleep(0.5)
        time.sleep(1.6)  # the refusals stopped
        assert c.get("/healthz").json()["status"] == "ok"


@pytest.mark.parametrize(
    "raw, field",
    [
        (b'{"observations": [{"agent_id": "a", "t": 1, "speed": 1, "lane": 3000000000}]}', "lane"),
        (b'{"observations": [{"agent_id": "a", "t": 1, "speed": 1, "lane": %d}]}' % 2**63, "lane"),
        (
            b'{"observations": [{"agent_id": "a", "t": 1, "speed": 1, "lane": 1%s}]}'
            % (b"0" * 5000),
            "lane",
        ),
        (
            b'{"observations": [{"agent_id": "a", "t": 1, "speed": 1%s, "lane": 0}]}'
            % (b"0" * 5000),
            "speed",
        ),
        (b'{"observations": [{"agent_id": "a", "t": 1, "speed": 1e308, "lane": 0}]}', "speed"),
        (b'{"observations": [{"agent_id": "a", "t": 1, "speed": 1, "lane": 0, "x": -1e308}]}', "x"),
        (
            b'{"observations": [{"agent_id": "a", "t": 1, "speed": 1, "lane": 0, "accel": 1e9}]}',
            "accel",
        ),
        (
            b'{"observations": [{"agent_id": "a", "t": 1, "speed": 1, "lane": 0, "leader_id": "b",'
            b' "leader_speed": 1, "gap": 1e308}]}',
            "gap",
        ),
        (b'{"observations": [{"agent_id": "a", "t": NaN, "speed": 1, "lane": 0}]}', "t"),
    ],
)
def test_numbers_out_of_range_are_a_422_naming_the_field(
    tmp_path: Path, raw: bytes, field: str
) -> None:
    with _running(_settings(tmp_path, clock_quorum=1)) as (c, app):
        r = c.post("/v1/observations", content=raw, headers={"Content-Type": "application/json"})
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["loc"] == ["body", "observations", 0, field]
        assert app.state.store.snapshot().n_samples == 0
        assert 'tas_observation_batches_refused_total{reason="field"} 1.0' in c.get("/metrics").text


def test_a_body_nested_past_the_stack_is_a_422() -> None:
    with _running(_settings(None)) as (c, _):
        r = c.post("/v1/observations", content=b"[" * 200_000)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body"]


def test_after_sigkill_the_clock_decides_as_before(tmp_path: Path) -> None:
    """Two agents refused after a quiet hour, SIGKILL, restart: the third agent is accepted, as
    without the restart (the evidence survived), and a stray is still refused."""
    service = LocalService(env={"TAS_SOLVER__PERIOD_S": "3600"}, data_dir=tmp_path)
    service.start()
    try:
        with httpx.Client(base_url=service.url, timeout=30.0) as c:
            _post_all(
                c, [Observation(f"v{k}", float(t), 30.0, 0) for t in range(100) for k in range(5)]
            )
            _refused_for_the_clock(_post(c, _stray(3700.0, "a")))
            _refused_for_the_clock(_post(c, _stray(3701.0, "b")))
        assert service.process is not None
        service.process.send_signal(signal.SIGKILL)
        service.process.wait(timeout=30.0)
    finally:
        service.stop()
    with _running(_settings(tmp_path)) as (c, app):
        assert app.state.store.snapshot().window_end == 99.0
        _refused_for_the_clock(_post(c, _stray(1e9, "z")))  # one agent far from a and b
        assert _post(c, _stray(3702.0, "c")).status_code == 202  # a, b and c agree
        assert app.state.store.snapshot().window_end == 3702.0


def _replay(c: httpx.Client, obs: list[Observation], batch_s: float, pace: float | None) -> int:
    """Post a recording in batches of ``batch_s`` stream seconds, at ``pace`` stream seconds per
    wall second (None: as fast as it goes), as a replay tool would; returns the 202s."""
    t_first, wall0 = obs[0].t, time.monotonic()
    batches: dict[int, list[Observation]] = {}
    for o in obs:
        batches.setdefault(int((o.t - t_first) // batch_s), []).append(o)
    ok = 0
    for k in sorted(batches):
        if pace is not None:
            time.sleep(max(0.0, wall0 + k * batch_s / pace - time.monotonic()))
        r = _post(c, batches[k])
        assert r.status_code == 202, r.text
        ok += 1
    return ok


@pytest.mark.parametrize("pace", [None, pytest.param(20.0, marks=pytest.mark.slow)])
def test_a_replay_with_a_30_minute_hole_is_accepted_end_to_end(
    tmp_path: Path, rng: np.random.Generator, pace: float | None
) -> None:
    first, _ = fleet(10, 2, 60, rng)  # 60 s of 12 drivers, 30 minutes without any, 60 s more
    second, _ = fleet(10, 2, 60, rng, t0=60.0 + 1800.0)
    with _running(_settings(tmp_path)) as (c, app):
        assert _replay(c, first + second, 5.0, pace) == 24
        assert app.state.store.clock_refusals.count == 0
        assert c.post("/v1/solve").json()["status"] == "optimal"
        window = c.get("/v1/reward").json()["window"]
        assert (window["start"], window["end"], window["agents"]) == (1860.0, 1919.0, 12)
