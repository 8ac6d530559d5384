"""A user's ``.sumocfg``: the configuration's checks, and ``tas simulate --sumocfg`` on a small
two-way motorway made here with netgenerate (two vehicle types) and on the ring's network."""

from __future__ import annotations

import argparse
import json
import math
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from observations.record import Observation, observation_from_dict
from sumo_scenarios.cli import add_parser
from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.configs import VEHICLE_LENGTH_M, write_motorway, write_ring
from sumo_scenarios.drivers import labels as driver_labels
from sumo_scenarios.drivers import sample_drivers
from sumo_scenarios.routes import lane_shapes
from sumo_scenarios.sumocfg import SumocfgConfig, SumocfgError, read_sumocfg


def tas_simulate(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="tas")
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["simulate", *argv])
    code: int = args.func(args)
    return code


def _cfg(tmp_path: Path, body: str, name: str = "a.sumocfg") -> Path:
    path = tmp_path / name
    path.write_text(f'<?xml version="1.0"?>\n<configuration>{body}</configuration>\n')
    return path


def test_a_configuration_is_read_with_its_files_and_times(tmp_path: Path) -> None:
    (tmp_path / "n.net.xml").write_text("<net/>")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "r.rou.xml").write_text("<routes/>")
    path = _cfg(
        tmp_path,
        '<input><net-file value="n.net.xml"/><route-files value="sub/r.rou.xml,'
        ' n.net.xml"/></input><time><begin value="0:01:00"/><end value="3600"/>'
        '<step-length value="0.25"/></time>',
    )
    files = read_sumocfg(path)
    assert files.net_file == tmp_path / "n.net.xml"
    assert files.route_files == (tmp_path / "sub" / "r.rou.xml", tmp_path / "n.net.xml")
    assert (files.begin_s, files.end_s, files.step_length_s) == (60.0, 3600.0, 0.25)
    bare = read_sumocfg(_cfg(tmp_path, '<net-file value="n.net.xml"/>', "b.sumocfg"))
    assert (bare.route_files, bare.begin_s, bare.end_s, bare.step_length_s) == ((), 0.0, None, 1.0)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (None, "cannot read the SUMO configuration"),
        ("<input><net-file value='n.net.xml'/>", "not a SUMO configuration"),
        ("<input/>", "no net-file"),
        ('<net-file value="gone.net.xml"/>', "net-file"),
        ('<net-file value="n.net.xml"/><route-files value="gone.rou.xml"/>', "route file"),
        ('<net-file value="n.net.xml"/><end value="soon"/>', "end 'soon' is not a time"),
        ('<net-file value="n.net.xml"/><step-length value="0"/>', "step-length must be > 0"),
    ],
)
def test_a_configuration_that_cannot_run_is_an_error_naming_the_file(
    tmp_path: Path, body: str | None, message: str
) -> None:
    (tmp_path / "n.net.xml").write_text("<net/>")
    path = tmp_path / "missing.sumocfg" if body is None else _cfg(tmp_path, body)
    with pytest.raises(SumocfgError, match=message) as err:
        SumocfgConfig(sumocfg=str(path))
    assert str(path) in str(err.value)


def test_settings_that_do_not_fit_the_configuration_are_refused(tmp_path: Path) -> None:
    (tmp_path / "n.net.xml").write_text("<net/>")
    path = str(_cfg(tmp_path, '<net-file value="n.net.xml"/><step-length value="0.4"/>'))
    with pytest.raises(ValueError, match="sample_period_s must be a multiple of the step"):
        SumocfgConfig(sumocfg=path)  # 1 s is not a multiple of 0.4 s
    assert SumocfgConfig(sumocfg=path, sample_period_s=1.2).step_s == 0.4
    assert SumocfgConfig(sumocfg=path, step_length_s=0.5).step_s == 0.5
    cfg = SumocfgConfig(sumocfg=path, step_length_s=0.5, anomalous_vtype="aggr*")
    assert [cfg.is_anomalous(t) for t in ("aggressive", "aggr", "Aggressive", "normal")] == [
        True,
        True,
        False,
        False,
    ]
    assert SumocfgConfig(sumocfg=path, step_length_s=0.5).is_anomalous("aggr") is None


def test_the_command_line_refuses_what_does_not_apply(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.sumocfg"
    assert tas_simulate("--sumocfg", str(missing), "--out", "-") == 2
    assert str(missing) in capsys.readouterr().err
    (tmp_path / "n.net.xml").write_text("<net/>")
    path = str(_cfg(tmp_path, '<net-file value="n.net.xml"/>'))
    assert tas_simulate("--sumocfg", path, "--vehicles", "9", "--out", "-") == 2
    assert "--vehicles: options of the ring" in capsys.readouterr().err
    assert tas_simulate("--sumocfg", path, "--labels", "l.json", "--out", "-") == 2
    assert "needs --anomalous-vtype" in capsys.readouterr().err
    assert tas_simulate("--anomalous-vtype", "aggr*", "--out", "-") == 2
    assert "needs --sumocfg" in capsys.readouterr().err


# ---------------------------------------------------------------- real runs (SUMO)


SEGMENT_M = 1000.0  # write_motorway's default edge length


def _read(path: Path) -> list[Observation]:
    """Every line through the contract's validation (raises on the first invalid one)."""
    return [observation_from_dict(json.loads(line)) for line in path.read_text().splitlines()]


def _check_contract(obs: list[Observation]) -> dict[tuple[str, float], Observation]:
    """Times strictly increasing per agent; a leader's speed is its own at the same time."""
    at = {(o.agent_id, o.t): o for o in obs}
    assert len(at) == len(obs)
    last: dict[str, float] = {}
    for o in obs:
        assert o.t > last.get(o.agent_id, -1.0)
        last[o.agent_id] = o.t
        lead = at.get((o.leader_id, o.t)) if o.leader_id is not None else None
        if lead is not None:
            assert o.leader_speed == lead.speed
    return at


@pytest.fixture(scope="module")
def motorway(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """120 vehicles (about a fifth aggressive) on the 4 km two-way motorway, 240 s recorded,
    with SUMO's own lane-change log."""
    d = tmp_path_factory.mktemp("motorway")
    cfg = write_motorway(
        d, 120, seed=4, depart_window_s=120.0, options={"lanechange-output": "lanechanges.xml"}
    )
    out, labels = d / "obs.jsonl", d / "labels.json"
    code = tas_simulate(
        "--sumocfg",
        str(cfg),
        "--anomalous-vtype",
        "aggr*",
        "--seconds",
        "240",
        "--out",
        str(out),
        "--labels",
        str(labels),
        "--quiet",
    )
    assert code == 0
    return {"dir": d, "obs": _read(out), "labels": json.loads(labels.read_text())}


@pytest.mark.sumo
def test_motorway_observations_pass_the_contract_and_labels_follow_the_types(
    motorway: dict[str, Any],
) -> None:
    obs: list[Observation] = motorway["obs"]
    _check_contract(obs)
    assert max(o.t for o in obs) == 239.0 and min(o.t for o in obs) >= 0.0
    routes = ET.parse(motorway["dir"] / "motorway.rou.xml").getroot()
    types = {v.get("id"): v.get("type") for v in routes.iter("vehicle")}
    assert motorway["labels"] == {
        a: types[a] == "aggressive" for a in sorted({o.agent_id for o in obs})
    }
    assert 0 < sum(motorway["labels"].values()) < len(motorway["labels"])
    assert any(o.leader_id is None for o in obs) and any(o.leader_id for o in obs)


@pytest.mark.sumo
def test_gap_is_bumper_to_bumper_from_the_positions_of_the_pair(motorway: dict[str, Any]) -> None:
    at = _check_contract(motorway["obs"])
    pairs = 0
    for o in motorway["obs"]:
        lead = at.get((o.leader_id, o.t)) if o.leader_id is not None else None
        if lead is None or lead.y != o.y:  # same lane of the straight road: same y
            continue
        assert o.x is not None and lead.x is not None and o.gap is not None
        rear = lead.x - VEHICLE_LENGTH_M if lead.x > o.x else lead.x + VEHICLE_LENGTH_M
        if len({math.floor(x / SEGMENT_M) for x in (o.x, rear, lead.x)}) > 1:
            continue  # across a junction: SUMO's internal lane is 0.1 m long where none is drawn
        # front bumpers x; the leader's rear is its length behind its front
        assert o.gap == pytest.approx(abs(lead.x - o.x) - VEHICLE_LENGTH_M, abs=2e-3)
        pairs += 1
    assert pairs > 500


@pytest.mark.sumo
def test_lane_index_is_sumos_with_0_rightmost(motorway: dict[str, Any]) -> None:
    net = motorway["dir"] / "motorway.net.xml"
    centre: dict[tuple[str, int], float] = {}  # (direction, lane index) -> centre line y [m]
    for ln in lane_shapes(net):
        (x0, y0), (x1, _) = ln.points[0], ln.points[-1]
        if x0 != x1 and not ln.lane_id.startswith(":"):
            centre[("east" if x1 > x0 else "west", ln.index)] = y0
    # right-hand traffic: eastbound (+x) the rightmost lane has the smallest y, westbound the
    # largest
    assert centre[("east", 0)] < centre[("east", 1)] < centre[("east", 2)] < 0.0
    assert centre[("west", 0)] > centre[("west", 1)] > centre[("west", 2)] > 0.0
    for o in motorway["obs"]:
        assert o.y is not None
        assert o.y == pytest.approx(centre[("east" if o.y < 0 else "west", o.lane)], abs=1e-3)


@pytest.mark.sumo
def test_every_observed_lane_change_is_in_sumos_lane_change_log(motorway: dict[str, Any]) -> None:
    log = ET.parse(motorway["dir"] / "lanechanges.xml").getroot()
    changes: dict[str, list[float]] = defaultdict(list)
    for ch in log.iter("change"):
        changes[str(ch.get("id"))].append(float(ch.get("time", "nan")))
    by_agent: dict[str, list[Observation]] = defaultdict(list)
    for o in motorway["obs"]:
        by_agent[o.agent_id].append(o)
    seen = 0
    for agent, track in by_agent.items():
        for a, b in zip(track, track[1:], strict=False):
            if a.lane != b.lane:  # begin 0, no warm-up: t is SUMO's time
                # the log's time is the start of the step in which the vehicle changed
                assert any(a.t <= t < b.t for t in changes[agent]), (agent, a.t, b.t)
                seen += 1
    assert seen >= 10


@pytest.mark.sumo
def test_the_rings_network_and_drivers_as_a_sumocfg_pass_the_contract(tmp_path: Path) -> None:
    ring = ScenarioConfig(seconds=60.0, warmup_s=30.0, seed=2, anomaly_rate=0.25)
    cfg = write_ring(tmp_path, ring)
    out, labels = tmp_path / "obs.jsonl", tmp_path / "labels.json"
    code = tas_simulate(
        "--sumocfg",
        str(cfg),
        "--warmup",
        "30",
        "--anomalous-vtype",
        "cautious_*",
        "--out",
        str(out),
        "--labels",
        str(labels),
        "--quiet",
    )
    assert code == 0
    obs = _read(out)
    _check_contract(obs)
    # samples at t = 0, 1, ..., 60: the configuration ends at warm-up + seconds, inclusive
    assert len(obs) == ring.n_vehicles * 61 and max(o.t for o in obs) == 60.0
    assert json.loads(labels.read_text()) == driver_labels(sample_drivers(ring))
