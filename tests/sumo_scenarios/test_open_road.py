"""The open-road family (SUMO's own IDM/Krauss, LC2013/SL2015 drivers, ramps): short real runs."""

from __future__ import annotations

import concurrent.futures as cf
import json
import multiprocessing as mp
import statistics
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

import pytest

from observations.record import Observation, observation_from_dict
from sumo_scenarios import open_road
from sumo_scenarios.open_road import OpenRoadConfig, OpenRoadRun, record_open_road

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

CFG = OpenRoadConfig(seed=0, seconds=40.0, warmup_s=20.0, anomaly_rate=0.2)


def _in_child(cfg: OpenRoadConfig, positions: bool = False) -> open_road.ChildResult:
    with cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as ex:
        return ex.submit(open_road.run_here, cfg, positions).result()


@pytest.fixture(scope="module")
def run() -> OpenRoadRun:
    return open_road.record_open_road_run(CFG)


def _tracks(obs: list[Observation]) -> dict[str, list[Observation]]:
    out: dict[str, list[Observation]] = defaultdict(list)
    for o in obs:
        out[o.agent_id].append(o)
    return out


def test_network_has_the_road(tmp_path: Path) -> None:
    net = open_road.build_network(tmp_path)
    edges = {e.get("id"): e for e in ET.parse(net).getroot().iter("edge") if not e.get("function")}
    assert set(edges) == {"in", "m1", "m2", "m3", "on", "off"}
    for eid in ("in", "m1", "m2", "m3"):
        lanes = edges[eid].findall("lane")
        assert len(lanes) == 3
        assert {float(lane.get("speed", "0")) for lane in lanes} == {open_road.SPEED_LIMIT_MPS}
    main_length = sum(
        float(edges[e].findall("lane")[0].get("length", "0")) for e in ("in", "m1", "m2", "m3")
    )
    assert 4000 <= main_length <= 6000
    assert len(edges["on"].findall("lane")) == len(edges["off"].findall("lane")) == 1


def test_schema_and_sampling(run: OpenRoadRun) -> None:
    assert run.observations
    for o in run.observations:
        assert observation_from_dict(o.to_dict()) == o
        assert o.gap is None or o.gap <= CFG.leader_range_m
        assert 0 <= o.lane <= 2
    for track in _tracks(run.observations).values():
        times = [o.t for o in track]
        assert all(b > a for a, b in zip(times, times[1:], strict=False))
        assert all(t == pytest.approx(round(t)) for t in times)  # every 1.0 s
    assert min(o.t for o in run.observations) == 0.0
    assert max(o.t for o in run.observations) == pytest.approx(CFG.seconds - 1.0)
    assert run.stats["teleports"] == 0 and run.stats["collisions"] == 0


def test_positions_follow_the_motorway(run: OpenRoadRun) -> None:
    """x, y in the network's plane; pos the distance from A along the straight motorway."""
    lane_y: dict[int, set[float]] = defaultdict(set)
    for o in run.observations:
        assert o.x is not None and o.y is not None and o.pos is not None
        assert -1.0 <= o.pos <= 5000.0 + 1.0
        if 1000.0 < o.pos < 1600.0:  # on m1, before the on-ramp comes near: the lanes only
            lane_y[o.lane].add(round(o.y, 1))
    assert all(len(ys) == 1 for ys in lane_y.values()), lane_y  # straight lanes along x
    ys = [lane_y[k].pop() for k in sorted(lane_y)]
    assert ys == sorted(ys) and 2.5 < ys[1] - ys[0] < 4.0  # lane 0 rightmost, lanes ~3.2 m apart
    checked = 0
    for track in _tracks(run.observations).values():
        for a, b in zip(track, track[1:], strict=False):
            assert a.pos is not None and b.pos is not None and b.pos > a.pos
            on_lane = [o.y is not None and abs(o.y - ys[o.lane]) < 0.1 for o in (a, b)]
            if a.lane != b.lane or not all(on_lane):
                continue  # on a ramp (pos is then the point beside it) or changing lanes
            # moving along by about the distance driven in the second between samples (SUMO
            # moves by the speeds at the two half-second steps, not by their mean)
            assert b.pos - a.pos == pytest.approx((a.speed + b.speed) / 2.0, abs=2.5)
            checked += 1
    assert checked > 1000


def test_drivers_enter_and_leave(run: OpenRoadRun) -> None:
    tracks = _tracks(run.observations)
    t_end = max(o.t for o in run.observations)
    entering = [a for a, tr in tracks.items() if tr[0].t > 0]
    leaving = [a for a, tr in tracks.items() if tr[-1].t < t_end]
    assert len(entering) >= 10 and len(leaving) >= 10
    assert any(tr[-1].t - tr[0].t < t_end for tr in tracks.values())


def test_labels_cover_the_observed_agents(run: OpenRoadRun) -> None:
    agents = {o.agent_id for o in run.observations}
    assert set(run.labels) == agents
    share = sum(run.labels.values()) / len(run.labels)
    assert 0.1 < share < 0.3  # drawn with probability 0.2 per vehicle


def test_same_config_same_observations(run: OpenRoadRun) -> None:
    obs, labels = record_open_road(CFG)
    assert obs == run.observations and labels == run.labels
    other, _ = record_open_road(OpenRoadConfig(seed=1, seconds=CFG.seconds, warmup_s=CFG.warmup_s))
    assert other != run.observations


def test_gap_is_bumper_to_bumper() -> None:
    res = _in_child(CFG, positions=True)
    checked = 0
    for row in res.rows:
        o = Observation(*row)
        if o.leader_id is None or (o.leader_id, o.t) not in res.positions:
            continue
        lane, front = res.positions[(o.agent_id, o.t)]
        lead_lane, lead_front = res.positions[(o.leader_id, o.t)]
        if lane != lead_lane or lane.startswith(":"):
            continue  # only pairs on one normal lane: positions are then comparable
        assert o.gap is not None
        expected = lead_front - open_road.VEHICLE_LENGTH_M - front
        assert o.gap == pytest.approx(expected, abs=2e-3)
        checked += 1
    assert checked > 100


def test_cautious_drivers_keep_longer_gaps(run: OpenRoadRun) -> None:
    gaps: dict[bool, list[float]] = {False: [], True: []}
    for o in run.observations:
        if o.gap is not None:
            gaps[run.labels[o.agent_id]].append(o.gap)
    assert statistics.mean(gaps[True]) > 1.3 * statistics.mean(gaps[False])


@pytest.mark.parametrize(
    ("kind", "car_follow", "lane_change"),
    [("erratic", "Krauss", "SL2015"), ("aggressive", "IDM", "LC2013")],
)
def test_other_models_and_kinds_run(kind: str, car_follow: str, lane_change: str) -> None:
    cfg = OpenRoadConfig(
        seed=2,
        seconds=20.0,
        warmup_s=10.0,
        anomaly_kind=kind,
        car_follow=car_follow,
        lane_change=lane_change,
    )
    obs, labels = record_open_road(cfg)
    assert obs and set(labels) == {o.agent_id for o in obs}
    for o in obs:
        assert observation_from_dict(o.to_dict()) == o


def test_command_line_writes_files(tmp_path: Path) -> None:
    out, lab = tmp_path / "obs.jsonl", tmp_path / "labels.json"
    code = open_road.main(
        [
            "--seed",
            "3",
            "--seconds",
            "10",
            "--warmup-s",
            "5",
            "--anomaly-kind",
            "aggressive",
            "--out",
            str(out),
            "--labels",
            str(lab),
        ]
    )
    assert code == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    labels = json.loads(lab.read_text())
    assert rows and {r["agent_id"] for r in rows} == set(labels)
    for r in rows:
        observation_from_dict(r)


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="anomaly_kind"):
        OpenRoadConfig(seed=0, anomaly_kind="sleepy")
    with pytest.raises(ValueError, match="car_follow"):
        OpenRoadConfig(seed=0, car_follow="W99")
    with pytest.raises(ValueError, match="warmup_s"):
        OpenRoadConfig(seed=0, warmup_s=0.2)


def test_the_open_road_is_a_sumocfg_that_tas_simulate_runs_alike(
    run: OpenRoadRun, tmp_path: Path
) -> None:
    """Its generated configuration through ``tas simulate --sumocfg`` (no erratic drivers
    here, so no per-step action) gives the same observations; only ``pos`` differs (the
    distance driven instead of the distance from node A)."""
    import dataclasses

    from tas.cli import main

    path = open_road.write_sumocfg(tmp_path, open_road.draw_vehicles(CFG), CFG)
    out = tmp_path / "obs.jsonl"
    times = ["--seconds", f"{CFG.seconds:g}", "--warmup", f"{CFG.warmup_s:g}"]
    argv = [
        "simulate",
        "--sumocfg",
        str(path),
        "--seed",
        str(CFG.seed),
        *times,
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(argv) == 0
    again = [observation_from_dict(json.loads(line)) for line in out.read_text().splitlines()]
    assert [dataclasses.replace(o, pos=None) for o in again] == [
        dataclasses.replace(o, pos=None) for o in run.observations
    ]
