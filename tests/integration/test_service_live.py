"""The real service end to end: uvicorn on a loopback port, a real SUMO run posted over HTTP,
and ``tas serve`` with its embedded scenario started and stopped like a user would."""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from detection.defaults import DEFAULT_PIPELINE
from detection.metrics import roc_auc
from service.api.app import create_app
from service.server import serve_in_thread
from service.settings import Settings
from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.process import ScenarioProcess
from traffic_anomaly.local import LocalService

pytestmark = [pytest.mark.integration, pytest.mark.sumo]

TOKEN = "integration-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
STATES = DEFAULT_PIPELINE.disc.state_labels()


@pytest.fixture(scope="module")
def sumo_batches() -> tuple[list[list[dict[str, Any]]], dict[str, bool]]:
    """A short real SUMO run (120 s recorded, seed 3, 160 vehicles, 20 % cautious drivers) as
    JSON batches."""
    cfg = ScenarioConfig(
        seconds=120.0,
        seed=3,
        anomaly_rate=0.2,
        anomaly_profile="cautious",
        warmup_s=30.0,
        n_vehicles=160,
    )
    with ScenarioProcess(cfg, batch_seconds=10.0) as proc:
        truth = proc.labels()
        batches = [[o.to_dict() for o in b] for b in proc]
    assert batches and sum(map(len, batches)) > 1000
    return batches, truth


@pytest.fixture(scope="module")
def live(
    sumo_batches: tuple[list[list[dict[str, Any]]], dict[str, bool]],
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[httpx.Client]:
    settings = Settings(
        scenario={"enabled": False},
        solver={"period_s": 3600.0},
        api_token=TOKEN,
        max_body_bytes=1_000_000,
        data_dir=tmp_path_factory.mktemp("live"),
    )
    with (
        serve_in_thread(create_app(settings)) as url,
        # idle connections expire on the client first: uvicorn closes them after 5 s
        # (timeout_keep_alive), httpx's default expiry is also 5 s, and a request sent on a
        # connection the server is closing at that moment gets a dropped connection
        httpx.Client(base_url=url, timeout=120.0, limits=httpx.Limits(keepalive_expiry=1.0)) as c,
    ):
        assert c.get("/healthz").json()["status"] == "ok"
        assert c.get("/v1/reward").status_code == 503
        for batch in sumo_batches[0]:
            r = c.post("/v1/observations", json={"observations": batch}, headers=AUTH)
            assert r.status_code == 202, r.text
            assert r.json() == {"accepted": len(batch)}
        yield c


def _check_agent(a: dict[str, Any], threshold: float) -> None:
    assert isinstance(a["agent_id"], str) and isinstance(a["distance"], float)
    assert a["flagged"] is (a["distance"] > threshold)
    assert a["visited_states"] and set(a["visited_states"]) <= set(STATES)
    assert set(a["reward"]) == set(a["visited_states"])
    assert all(isinstance(v, float) for v in a["reward"].values())


def test_solve_and_every_endpoint(
    live: httpx.Client, sumo_batches: tuple[list[list[dict[str, Any]]], dict[str, bool]]
) -> None:
    batches, truth = sumo_batches
    solve = live.post("/v1/solve", headers=AUTH).json()
    assert set(solve) >= {"status", "seconds", "iterations", "warm_start", "method", "agents"}
    assert solve["status"] == "optimal" and solve["method"] == "lp" and solve["iterations"] > 0
    assert solve["agents"] == len(truth)

    reward = live.get("/v1/reward").json()
    assert reward["states"] == STATES and len(reward["r0"]) == len(STATES)
    assert dt.datetime.fromisoformat(reward["solved_at"]).tzinfo is not None
    times = [o["t"] for b in batches for o in b]
    w = reward["window"]
    assert (w["start"], w["end"], w["agents"]) == (min(times), max(times), len(truth))
    assert 0 < w["transitions"] < len(times)
    assert {k: reward["solve"][k] for k in solve if k != "seconds"} == {
        k: v for k, v in solve.items() if k != "seconds"
    }

    agents = live.get("/v1/agents").json()
    thr = agents["threshold"]
    assert thr == reward["threshold"] and len(agents["agents"]) == len(truth)
    for a in agents["agents"]:
        _check_agent(a, thr)
    # the service finds the scenario's anomalous drivers (measured on this seed: AUC 1.00, F1 0.95)
    y = [truth[a["agent_id"]] for a in agents["agents"]]
    assert roc_auc(y, [a["score"] for a in agents["agents"]]) >= 0.9
    hits = sum(a["flagged"] and truth[a["agent_id"]] for a in agents["agents"])
    n_flagged = sum(a["flagged"] for a in agents["agents"])
    assert 2 * hits / (n_flagged + sum(y)) >= 0.8
    assert {a["agent_id"] for a in agents["agents"]} == set(truth)
    first = agents["agents"][0]
    assert live.get(f"/v1/agents/{first['agent_id']}").json() == first
    page = live.get("/v1/agents", params={"limit": 7, "offset": 3}).json()["agents"]
    assert page == agents["agents"][3:10]

    flagged = live.get("/v1/agents", params={"flagged": "true"}).json()["agents"]
    anomalies = live.get("/v1/anomalies").json()
    assert anomalies["threshold"] == thr
    assert sorted(a["agent_id"] for a in anomalies["agents"]) == sorted(
        a["agent_id"] for a in flagged
    )
    dists = [a["distance"] for a in anomalies["agents"]]
    assert dists == sorted(dists, reverse=True)
    everyone = live.get("/v1/anomalies", params={"eps": 0.0}).json()["agents"]
    assert len(everyone) == sum(a["distance"] > 0 for a in agents["agents"])

    metrics = live.get("/metrics")
    assert metrics.headers["content-type"].startswith("text/plain")
    assert f'tas_observations_total{{source="http"}} {float(len(times))}' in metrics.text
    assert "tas_solve_seconds_count" in metrics.text
    assert live.get("/openapi.json").json()["info"]["title"] == "traffic-anomaly-service"

    # a second solve after more data starts warm
    last = max(times)
    more = [dict(o, t=o["t"] + (last + 1.0 - batches[-1][0]["t"])) for o in batches[-1]]
    assert (
        live.post("/v1/observations", json={"observations": more}, headers=AUTH).status_code == 202
    )
    again = live.post("/v1/solve", headers=AUTH).json()
    assert again["status"] == "optimal" and again["warm_start"] is True


def _short_agents(batches: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Two drivers in mid-run, alone in one state: "probe-steady" with 8 samples (7 transitions,
    scored by the rule of detection.pipeline.scored_agents) and "probe-brief" with 4 (no state
    seen 5 times: left out)."""
    times = [o["t"] for b in batches for o in b]
    t_mid = (min(times) + max(times)) / 2  # [s]
    one = {
        "speed": 30.0,
        "accel": 0.0,
        "lane": 0,
        "leader_id": None,
        "leader_speed": None,
        "gap": None,
    }
    return [
        {"agent_id": aid, "t": t_mid + k, **one}
        for aid, n in (("probe-steady", 8), ("probe-brief", 4))
        for k in range(n)
    ]


def test_the_service_and_tas_detect_flag_the_same_agents(
    sumo_batches: tuple[list[list[dict[str, Any]]], dict[str, bool]], tmp_path: Path
) -> None:
    """Online and offline: the same observations posted and solved, and through `tas detect`:
    the same agents scored and left out, the same R_0, threshold, scores, flags and rewards."""
    batches, truth = sumo_batches
    batches = [*batches, _short_agents(batches)]
    path = tmp_path / "obs.jsonl"
    path.write_text("".join(json.dumps(o) + "\n" for b in batches for o in b))
    cmd = [sys.executable, "-m", "tas.cli", "detect", str(path), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    offline = {a["agent_id"]: a for a in result["agents"]}
    settings = Settings(scenario={"enabled": False}, solver={"period_s": 3600.0}, data_dir=tmp_path)
    with serve_in_thread(create_app(settings)) as url, httpx.Client(base_url=url) as c:
        for batch in batches:
            assert c.post("/v1/observations", json={"observations": batch}).status_code == 202
        assert c.post("/v1/solve", timeout=300.0).json()["status"] == "optimal"
        served = c.get("/v1/agents").json()
        reward = c.get("/v1/reward").json()
    online = {a["agent_id"]: a for a in served["agents"]}
    assert set(online) == set(offline) == set(truth) | {"probe-steady"}
    assert result["skipped_agents"] == ["probe-brief"]
    assert reward["states"] == result["states"]
    assert reward["r0"] == pytest.approx(result["r0"], abs=1e-6)
    assert served["threshold"] == pytest.approx(result["threshold"], abs=1e-6)
    assert {a for a, v in online.items() if v["flagged"]} == {
        a for a, v in offline.items() if v["flagged"]
    }
    for aid, a in online.items():
        b = offline[aid]
        assert a["distance"] == pytest.approx(b["distance"], abs=1e-6)
        assert a["visited_states"] == b["visited_states"] and a["transitions"] == b["transitions"]
        assert a["reward"] == pytest.approx(b["reward"], abs=1e-6), aid


def test_error_cases(live: httpx.Client) -> None:
    ok = {
        "agent_id": "probe",
        "t": 1e6,
        "speed": 30.0,
        "lane": 1,
        "leader_id": "x",
        "leader_speed": 29.0,
        "gap": 40.0,
    }
    assert live.post("/v1/observations", json={"observations": [ok]}).status_code == 401
    bad_token = {"Authorization": "Bearer nope"}
    assert (
        live.post("/v1/observations", json={"observations": [ok]}, headers=bad_token).status_code
        == 401
    )
    r = live.post(
        "/v1/observations", json={"observations": [ok, dict(ok, t=1e6 + 1, gap=None)]}, headers=AUTH
    )
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "observations", 1, "gap"]
    big = {"observations": [dict(ok, t=1e6 + k) for k in range(10_000)]}
    assert len(json.dumps(big)) > 1_000_000
    assert live.post("/v1/observations", json=big, headers=AUTH).status_code == 413
    assert live.get("/v1/agents/probe").status_code == 404
    assert live.get("/v1/agents/no-such-vehicle").status_code == 404


def _children(pid: int) -> set[int]:
    """All descendants of ``pid`` (from /proc)."""
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out: set[int] = set()
    todo = [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_tas_serve_with_the_embedded_scenario_starts_solves_and_stops(
    sig: signal.Signals, tmp_path: Path
) -> None:
    env = {
        "TAS_SCENARIO__SPEEDUP": "0",
        "TAS_SOLVER__PERIOD_S": "1",
        "TAS_SCENARIO__SEED": "2",
        "TAS_LOG_LEVEL": "info",
    }
    service = LocalService(scenario=True, env=env, data_dir=tmp_path)
    client = service.start()
    try:
        reward = client.wait_for_solve(timeout_s=120.0)
        assert reward.solve.status == "optimal" and reward.window.agents > 0
        assert client.health().status == "ok"
        scenario = client.scenario()
        assert scenario.enabled and scenario.settings is not None
        assert scenario.settings["seed"] == 2
        agents = client.agents()
        assert set(agents.ids) <= set(scenario.labels)
        assert sum(scenario.labels.values()) == round(0.2 * len(scenario.labels))
        assert service.process is not None
        children = _children(service.process.pid)
        assert children, "the embedded scenario runs in a child process"
        service.process.send_signal(sig)
        code = service.process.wait(timeout=60.0)
        # uvicorn shuts down gracefully, then re-raises SIGTERM (exit status -15) by design
        assert code in (0, -signal.SIGTERM), service.log()
        assert "Application shutdown complete" in service.log(), service.log()
        time.sleep(0.5)
        assert not [c for c in children if _alive(c)], "orphan scenario process after shutdown"
        with contextlib.closing(sqlite3.connect(tmp_path / "tas-observations.sqlite3")) as db:
            (stored,) = db.execute("SELECT sum(n) FROM batches").fetchone()
        assert stored >= reward.window.agents  # the scenario's batches were persisted
    finally:
        service.stop()


def test_tas_simulate_posts_into_the_service_like_docker_compose(tmp_path: Path) -> None:
    """The compose pair: `tas serve --no-scenario` fed by `tas simulate --post` with a token."""
    settings = Settings(
        scenario={"enabled": False}, solver={"period_s": 3600.0}, api_token=TOKEN, data_dir=tmp_path
    )
    with serve_in_thread(create_app(settings)) as url:
        cmd = [
            sys.executable,
            "-m",
            "tas.cli",
            "simulate",
            "--seconds",
            "40",
            "--seed",
            "5",
            "--vehicles",
            "30",
            "--quiet",
            "--post",
            url,
        ]
        out = subprocess.run(
            cmd,
            env=dict(os.environ, TAS_API_TOKEN=TOKEN),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr
        solve = httpx.post(f"{url}/v1/solve", headers=AUTH, timeout=120.0).json()
        assert solve["status"] == "optimal" and solve["agents"] == 30
        window = httpx.get(f"{url}/v1/reward").json()["window"]
        assert window["agents"] == 30 and window["end"] == 39.0
        denied = subprocess.run(
            cmd,
            env=dict(os.environ, TAS_API_TOKEN="wrong"),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert denied.returncode != 0 and "401" in denied.stderr
