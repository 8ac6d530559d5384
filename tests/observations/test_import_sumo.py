"""A real SUMO run's FCD output: the derived leaders are SUMO's own, and ``tas import`` then
``tas detect --json`` scores the converted file against its ``--anomalous-vtype`` labels."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import httpx
import pytest

from observations.fcd import read_fcd, vtype_lengths
from tas.cli import main as tas

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

ROUTES = """<routes>
    <vType id="car" length="4.5" maxSpeed="40" speedDev="0.1"/>
    <vType id="aggr_fast" length="4.5" accel="4.0" decel="6.0" tau="0.4" minGap="1.0"
           speedFactor="1.3" lcSpeedGain="10" lcAssertive="5"/>
    <vType id="truck" vClass="truck" length="12.0" maxSpeed="25"/>
    <route id="r" edges="A0B0"/>
    <flow id="c" type="car" route="r" begin="0" end="200" vehsPerHour="1800"
          departLane="random" departSpeed="max"/>
    <flow id="t" type="truck" route="r" begin="0" end="200" vehsPerHour="200" departLane="0"
          departSpeed="max"/>
    <flow id="a" type="aggr_fast" route="r" begin="0" end="200" vehsPerHour="300"
          departLane="random" departSpeed="max"/>
</routes>
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 km three-lane road (netgenerate) and 250 s of three vehicle types: FCD written with
    and without SUMO's leader attributes."""
    d = tmp_path_factory.mktemp("sumo")
    subprocess.run(
        [
            "netgenerate",
            "--grid",
            "--grid.x-number",
            "2",
            "--grid.y-number",
            "1",
            "--grid.length",
            "3000",
            "--default.lanenumber",
            "3",
            "--default.speed",
            "36",
            "--output-file",
            str(d / "net.net.xml"),
        ],
        check=True,
        capture_output=True,
    )
    (d / "r.rou.xml").write_text(ROUTES)
    base = [
        "sumo",
        "-n",
        str(d / "net.net.xml"),
        "-r",
        str(d / "r.rou.xml"),
        "--end",
        "250",
        "--seed",
        "1",
        "--no-step-log",
        "--no-warnings",
    ]
    subprocess.run(
        [*base, "--fcd-output", str(d / "lead.xml"), "--fcd-output.max-leader-distance", "300"],
        check=True,
    )
    subprocess.run([*base, "--fcd-output", str(d / "fcd.xml")], check=True)
    return d


def test_leaders_derived_from_positions_are_sumos_own(run: Path) -> None:
    sumo = {(o.agent_id, o.t): o for o in read_fcd(run / "lead.xml")}
    lengths = vtype_lengths(run / "r.rou.xml")
    ours = {(o.agent_id, o.t): o for o in read_fcd(run / "fcd.xml", vtype_length_m=lengths)}
    assert sumo.keys() == ours.keys() and len(sumo) > 5000
    with_leader = [k for k in sumo if sumo[k].leader_id is not None]
    assert len(with_leader) > 0.5 * len(sumo)
    assert all(ours[k].leader_id == sumo[k].leader_id for k in sumo)
    for k in with_leader:  # FCD writes two decimals
        assert ours[k].gap == pytest.approx(sumo[k].gap, abs=0.011)
        assert ours[k].leader_speed == sumo[k].leader_speed


def test_import_then_detect_scores_the_vtype_labels(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, labels = tmp_path / "obs.jsonl", tmp_path / "labels.json"
    assert (
        tas(
            [
                "import",
                "fcd",
                str(run / "fcd.xml"),
                "-o",
                str(out),
                "--labels",
                str(labels),
                "--vtypes",
                str(run / "r.rou.xml"),
                "--anomalous-vtype",
                "aggr*",
            ]
        )
        == 0
    )
    truth = json.loads(labels.read_text())
    assert sum(truth.values()) > 3 and all(v == k.startswith("a.") for k, v in truth.items())
    capsys.readouterr()
    assert tas(["detect", str(out), "--json", "--labels", str(labels)]) == 0
    via_file = json.loads(capsys.readouterr().out)
    assert via_file["labels"]["labelled"] == len(via_file["agents"]) > 20
    assert (
        tas(
            [
                "detect",
                str(run / "fcd.xml"),
                "--format",
                "fcd",
                "--json",
                "--vtypes",
                str(run / "r.rou.xml"),
                "--anomalous-vtype",
                "aggr*",
            ]
        )
        == 0
    )
    direct = json.loads(capsys.readouterr().out)
    assert direct["labels"] == via_file["labels"]
    assert [a["distance"] for a in direct["agents"]] == [a["distance"] for a in via_file["agents"]]


@pytest.mark.integration
def test_import_post_replays_into_the_real_service(run: Path, tmp_path: Path) -> None:
    from service.api.app import create_app
    from service.server import serve_in_thread
    from service.settings import Settings

    settings = Settings(
        scenario={"enabled": False}, solver={"period_s": 3600.0}, api_token="tok", data_dir=tmp_path
    )
    with serve_in_thread(create_app(settings)) as url, httpx.Client(base_url=url) as client:
        argv = [
            "import",
            "fcd",
            str(run / "fcd.xml"),
            "--post",
            url,
            "--token",
            "tok",
            "--batch-seconds",
            "10",
            "--source",
            "replay",
            "-o",
            str(tmp_path / "obs.jsonl"),
        ]
        assert tas(argv) == 0
        n_obs = len((tmp_path / "obs.jsonl").read_text().splitlines())
        solve = client.post("/v1/solve", headers={"Authorization": "Bearer tok"}, timeout=300)
        assert solve.status_code == 200 and solve.json()["status"] == "optimal"
        reward = client.get("/v1/reward").json()
        agents = client.get("/v1/agents", params={"limit": 1000}).json()["agents"]
    assert reward["window"]["agents"] == len({a["agent_id"] for a in agents}) > 20
    assert {(a["source"], a["run"]) for a in agents} == {("replay", 1)}  # the producer's run
    assert n_obs > 5000 and {a["agent_id"].removeprefix("replay:1:") for a in agents} <= {
        o.agent_id for o in read_fcd(run / "fcd.xml")
    }
