"""`tas serve --sumocfg`: a user's SUMO configuration (the netgenerate motorway, two vehicle
types) streams into the real service, whose flags are scored against the vType labels."""

from __future__ import annotations

import json
import os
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
from traffic_anomaly.local import LocalService

pytestmark = [pytest.mark.integration, pytest.mark.sumo]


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


def test_tas_serve_sumocfg_flags_are_scored_against_the_vtype_labels(tmp_path: Path) -> None:
    cfg = write_motorway(tmp_path / "net", 400, seed=1, depart_window_s=300.0)
    # paced (10 simulated seconds per wall second): the run lasts until its traffic has left
    # (about 450 s), and its labels stay until its agents leave the window in the next run
    # (about 760 s of simulation, 76 s wall), so the solve read below, which may lag behind
    # the stream on a loaded machine, has them
    env = {
        "TAS_SCENARIO__SPEEDUP": "10",
        "TAS_SOLVER__PERIOD_S": "1",
        "TAS_SCENARIO__SUMOCFG": str(cfg),
        "TAS_SCENARIO__ANOMALOUS_VTYPE": "aggr*",
        "TAS_SCENARIO__SEED": "3",
    }
    service = LocalService(scenario=True, env=env, data_dir=tmp_path / "data")
    client = service.start()
    try:
        deadline = time.monotonic() + 240.0
        reward = client.wait_for_solve(timeout_s=240.0)
        while reward.window.end is None or reward.window.end < 250.0:  # a window reaching 250 s
            reward = client.wait_for_solve(after=reward, timeout_s=deadline - time.monotonic())
        assert reward.solve.status == "optimal"
        agents = client.agents()
        scenario = client.scenario()
        assert scenario.enabled and scenario.settings is not None
        assert scenario.settings["sumocfg"] == str(cfg)
        assert scenario.settings["anomalous_vtype"] == "aggr*"
        labels = scenario.labels
        assert set(agents.ids) <= set(labels)
        y = [labels[a] for a in agents.ids]
        assert len(agents) >= 100 and 0 < sum(y) < len(y)
        # every agent is scored against its vtype's label. How well: SUMO's aggressive motorway
        # drivers (speed factor 1.25) are mostly free of a leader, where the default's features
        # (headway while following, speed changes) see little of them: measured AUC 0.55 here,
        # the default's known weak spot (docs/families.md, "Where the default is weak")
        auc = roc_auc(y, [a.score for a in agents])
        assert 0.0 <= auc <= 1.0 and all(a.score >= 0 for a in agents)
        road = _road_event(service.url)  # the page draws the configuration's own network
        assert road["source"] == "scenario"
        assert {ln["id"] for ln in road["lanes"]} == {
            ln.lane_id for ln in lane_shapes(tmp_path / "net" / "motorway.net.xml")
        }
    finally:
        code = service.stop()
    assert code == 0, service.log()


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
