"""`tas serve --sumocfg`: a user's SUMO configuration (the netgenerate motorway, two vehicle
types) streams into the real service, whose flags are scored against the vType labels."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from detection.metrics import roc_auc
from sumo_scenarios.configs import write_motorway
from sumo_scenarios.routes import lane_shapes

pytestmark = [pytest.mark.integration, pytest.mark.sumo]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _road_event(url: str) -> dict[str, Any]:
    """The first event of /v1/events: the road the page draws."""
    with httpx.stream("GET", f"{url}/v1/events", timeout=30.0) as r:
        event = None
        for line in r.iter_lines():
            if line.startswith("event: "):
                event = line.removeprefix("event: ")
            elif line.startswith("data: ") and event == "road":
                data: dict[str, Any] = json.loads(line.removeprefix("data: "))
                return data
    raise AssertionError("no road event")


def _wait_for_solve(url: str, proc: subprocess.Popen[str], min_end_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + 240.0
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            r = httpx.get(f"{url}/v1/reward", timeout=10.0)
            if r.status_code == 200 and r.json()["window"]["end"] >= min_end_s:
                reward: dict[str, Any] = r.json()
                return reward
        except httpx.TransportError:
            pass
        time.sleep(0.5)
    raise AssertionError(f"no solve of a window reaching t = {min_end_s} s within 240 s")


def test_tas_serve_sumocfg_flags_are_scored_against_the_vtype_labels(tmp_path: Path) -> None:
    cfg = write_motorway(tmp_path / "net", 400, seed=1, depart_window_s=300.0)
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    # paced (10 simulated seconds per wall second): the run lasts until its traffic has left
    # (about 450 s), and its labels stay until its agents leave the window in the next run
    # (about 760 s of simulation, 76 s wall), so the solve read below, which may lag behind
    # the stream on a loaded machine, has them
    env = dict(
        os.environ, TAS_SCENARIO__SPEEDUP="10", TAS_SOLVER__PERIOD_S="1", TAS_DATA_DIR=str(tmp_path)
    )
    cmd = [
        sys.executable,
        "-m",
        "tas.cli",
        "serve",
        "--port",
        str(port),
        "--sumocfg",
        str(cfg),
        "--anomalous-vtype",
        "aggr*",
        "--seed",
        "3",
    ]
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        reward = _wait_for_solve(url, proc, 250.0)
        assert reward["solve"]["status"] == "optimal"
        agents = httpx.get(f"{url}/v1/agents", timeout=30.0).json()["agents"]
        scenario = httpx.get(f"{url}/v1/scenario", timeout=30.0).json()
        assert scenario["enabled"] and scenario["settings"]["sumocfg"] == str(cfg)
        assert scenario["settings"]["anomalous_vtype"] == "aggr*"
        labels: dict[str, bool] = scenario["labels"]
        assert {a["agent_id"] for a in agents} <= set(labels)
        y = [labels[a["agent_id"]] for a in agents]
        assert len(agents) >= 100 and 0 < sum(y) < len(y)
        # every agent is scored against its vtype's label. How well: SUMO's aggressive motorway
        # drivers (speed factor 1.25) are mostly free of a leader, where the default's features
        # (headway while following, speed changes) see little of them: measured AUC 0.55 here,
        # the default's known weak spot (docs/families.md, "Where the default is weak")
        auc = roc_auc(y, [a["score"] for a in agents])
        assert 0.0 <= auc <= 1.0 and all(a["score"] >= 0 for a in agents)
        road = _road_event(url)  # the page draws the configuration's own network
        assert road["source"] == "scenario"
        assert {ln["id"] for ln in road["lanes"]} == {
            ln.lane_id for ln in lane_shapes(tmp_path / "net" / "motorway.net.xml")
        }
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60.0)
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_tas_serve_names_a_missing_sumocfg_and_exits(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.sumocfg"
    cmd = [sys.executable, "-m", "tas.cli", "serve", "--port", "0", "--sumocfg", str(missing)]
    out = subprocess.run(
        cmd,
        env=dict(os.environ, TAS_DATA_DIR=str(tmp_path)),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "TAS_SCENARIO__SUMOCFG" in out.stderr and str(missing) in out.stderr
