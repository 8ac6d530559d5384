"""A fault from outside: the embedded scenario's SUMO child is killed mid-run (SIGKILL); the
feeder restarts it after a backoff and /healthz is degraded meanwhile, ok again after."""

from __future__ import annotations

import os
import signal
import time
from typing import Any

import httpx
import pytest

from service.api.app import create_app
from service.ingest.feeder import restart_pause_s
from service.server import serve_in_thread
from service.settings import Settings


def test_the_restart_pause_doubles_up_to_its_cap() -> None:
    assert [restart_pause_s(k, 1.0, 60.0) for k in (1, 2, 3, 4, 7, 8, 1000)] == [
        1.0,
        2.0,
        4.0,
        8.0,
        60.0,
        60.0,
        60.0,
    ]


def _until(cond: Any, timeout_s: float, every_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(every_s)
    return False


@pytest.mark.sumo
def test_a_killed_sumo_child_is_restarted_and_health_recovers() -> None:
    settings = Settings(
        scenario={"n_vehicles": 20, "speedup": 20.0},  # paced: the run is still going when killed
        solver={"period_s": 3600.0},  # no solves: health reflects the scenario only
        persist=False,
    )
    app = create_app(settings)
    with serve_in_thread(app) as url, httpx.Client(base_url=url, timeout=10.0) as c:
        feeder, store = app.state.feeder, app.state.store

        def health() -> dict[str, Any]:
            body: dict[str, Any] = c.get("/healthz").json()
            return body

        assert _until(lambda: store.snapshot().n_samples > 0 and feeder.pid is not None, 120.0)
        assert health()["status"] == "ok"
        pid = feeder.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)

        seen: dict[str, Any] = {}
        assert _until(lambda: seen.update(health()) or seen["status"] == "degraded", 30.0), seen
        assert "scenario failed" in seen["reason"] and "signal 9" in seen["reason"], seen
        assert _until(lambda: health()["status"] == "ok", 120.0), health()
        assert feeder.pid not in (None, pid) and feeder.crashes == 0  # a new child feeds again
        # the next run of the embedded producer
        assert any(a.startswith("scenario:2:") for a in store.snapshot().agent_ids)
        assert c.get("/v1/scenario").json()["failure"] is None
