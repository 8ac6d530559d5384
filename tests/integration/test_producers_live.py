"""Producers end to end: real ``tas simulate --post`` runs into the service as ``tas serve
--no-scenario`` builds it, one after the other, two at once, and across a kill -9."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.api.app import create_app
from service.ingest.producers import split_key
from service.server import serve_in_thread
from service.settings import Settings

pytestmark = [pytest.mark.sumo, pytest.mark.integration]
VEHICLES = 20


def _settings(data_dir: Path | None = None) -> Settings:
    return Settings(
        scenario={"enabled": False},
        solver={"period_s": 3600.0},  # solves on request only
        data_dir=data_dir or Path("."),
        persist=data_dir is not None,
    )


@contextlib.contextmanager
def _service(data_dir: Path | None = None) -> Iterator[tuple[str, Any]]:
    app = create_app(_settings(data_dir))
    with serve_in_thread(app) as url:
        yield url, app


def _simulate(url: str, seed: int, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "tas.cli",
        "simulate",
        "--seconds",
        "30",
        "--seed",
        str(seed),
        "--vehicles",
        str(VEHICLES),
        "--anomaly-rate",
        "0.2",
        "--post",
        url,
        *extra,
    ]


def _run(cmd: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def _agents(url: str) -> list[dict[str, Any]]:
    solve = httpx.post(f"{url}/v1/solve", timeout=120.0).json()
    assert solve["status"] == "optimal", solve
    page = httpx.get(f"{url}/v1/agents", params={"limit": 1000}).json()
    agents: list[dict[str, Any]] = page["agents"]
    assert page["total"] == len(agents) == solve["agents"]
    return agents


def test_the_same_simulation_twice_is_two_producers_solved_together() -> None:
    with _service() as (url, _):
        first, second = _run(_simulate(url, 1)), _run(_simulate(url, 1))
        assert first.returncode == 0, first.stderr
        assert second.returncode == 0, second.stderr
        agents = _agents(url)
    by_source: dict[str | None, dict[str, bool]] = defaultdict(dict)
    for a in agents:
        source, run, vehicle = split_key(a["agent_id"])
        assert (a["source"], a["run"]) == (source, run) == (source, 1)
        by_source[source][vehicle] = a["flagged"]
    assert len(by_source) == 2 and all(str(s).startswith("sim-") for s in by_source)
    one, two = by_source.values()
    assert len(one) == len(two) == VEHICLES and one.keys() == two.keys()
    # the same seed twice: the same drivers, so one solve over both flags them alike
    assert one == two and any(one.values())


def _file_samples(path: Path) -> dict[str, list[tuple[float, float]]]:
    out: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for line in path.read_text().splitlines():
        o = json.loads(line)
        out[o["agent_id"]].append((o["speed"], o["lane"]))
    return out


def test_two_simulations_at_once_never_share_an_agent(tmp_path: Path) -> None:
    with _service() as (url, app):
        outs = [tmp_path / f"run{seed}.jsonl" for seed in (3, 4)]
        procs = [
            subprocess.Popen(
                _simulate(url, seed, "--source", f"road{seed}", "--out", str(out)),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for seed, out in zip((3, 4), outs, strict=True)
        ]
        for p in procs:
            _, err = p.communicate(timeout=300)
            assert p.returncode == 0, err
        store = app.state.store
        snap = store.snapshot()
        held = {key: store.agent_samples(key) for key in snap.agent_ids}
    sent = {f"road{seed}": _file_samples(out) for seed, out in zip((3, 4), outs, strict=True)}
    assert sent["road3"].keys() == sent["road4"].keys()  # the same vehicle ids
    assert snap.n_agents == sum(len(s) for s in sent.values()) == 2 * VEHICLES
    for key, samples in held.items():
        source, run, vehicle = split_key(key)
        assert source is not None and run == 1
        # every sample of the agent is one of its own run's, in order, and all of them
        assert [(s[3], s[2]) for s in samples] == sent[source][vehicle]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_producer_restarted_across_a_kill_9_of_the_service(tmp_path: Path) -> None:
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    env = dict(os.environ, TAS_DATA_DIR=str(tmp_path), TAS_SOLVER__PERIOD_S="3600")
    serve = [sys.executable, "-m", "tas.cli", "serve", "--no-scenario", "--port", str(port)]
    proc = subprocess.Popen(serve, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60.0
        while True:
            try:
                httpx.get(f"{url}/healthz", timeout=2.0)
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline and proc.poll() is None, "tas serve not up"
                time.sleep(0.2)
        first = _run(_simulate(url, 5, "--source", "ramp"))
        assert first.returncode == 0, first.stderr
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    with _service(tmp_path) as (url, app):
        assert app.state.store.run_of("ramp").run == 1  # the producer survived the kill
        second = _run(_simulate(url, 6, "--source", "ramp"))  # restarted: from t = 0 again
        assert second.returncode == 0, second.stderr
        assert app.state.store.run_of("ramp").run == 2
        runs: dict[int | None, int] = defaultdict(int)
        for a in _agents(url):
            runs[a["run"]] += 1
    assert runs == {1: VEHICLES, 2: VEHICLES}  # the first run's agents all still there
