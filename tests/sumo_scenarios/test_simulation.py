"""A short real headless SUMO run: safety, schema, drivers, MOBIL-commanded lane changes, seeds."""

from __future__ import annotations

import json
import math
import re
import statistics
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from observations.record import Observation, observation_from_dict
from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.extract import to_json_line
from sumo_scenarios.mobil import Lanes, ring_gap
from sumo_scenarios.process import ScenarioProcess
from sumo_scenarios.run import simulate, simulate_to_files
from sumo_scenarios.simulation import Simulation

pytestmark = pytest.mark.sumo

CFG = ScenarioConfig(seconds=150.0, warmup_s=30.0, seed=3, anomaly_rate=0.2)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    lc = tmp_path_factory.mktemp("sim") / "lanechanges.xml"
    batches = []
    with ScenarioProcess(CFG, batch_seconds=30.0, lanechange_output=str(lc)) as proc:
        batches = list(proc)
        stats, labels = proc.stats(), proc.labels()
    return {"batches": batches, "stats": stats, "labels": labels, "lanechanges": lc}


def _all(run: dict[str, Any]) -> list[Observation]:
    return [o for b in run["batches"] for o in b]


def test_no_collisions_no_teleports_everyone_observed(run: dict[str, Any]) -> None:
    stats = run["stats"]
    assert stats.collisions == 0 and stats.teleports == 0
    obs = _all(run)
    samples = round(CFG.seconds / CFG.sample_period_s)
    assert len(obs) == CFG.n_vehicles * samples
    assert stats.vehicles_per_step == pytest.approx(CFG.n_vehicles)
    assert {o.agent_id for o in obs} == set(run["labels"])
    assert [len({o.t for o in b}) for b in run["batches"]] == [30] * 5  # 30 s batches


def test_every_line_validates_and_times_increase(run: dict[str, Any]) -> None:
    last: dict[str, float] = {}
    for o in _all(run):
        assert observation_from_dict(json.loads(to_json_line(o))) == o
        assert o.t > last.get(o.agent_id, -1.0)
        last[o.agent_id] = o.t
        assert o.leader_id != o.agent_id


def test_cautious_drivers_keep_larger_gaps(run: dict[str, Any]) -> None:
    gaps: dict[str, list[float]] = defaultdict(list)
    for o in _all(run):
        if o.gap is not None:
            gaps[o.agent_id].append(o.gap)
    labels = run["labels"]
    med = {a: statistics.median(g) for a, g in gaps.items() if len(g) >= 20}
    normal = statistics.median(m for a, m in med.items() if not labels[a])
    cautious = statistics.median(m for a, m in med.items() if labels[a])
    assert cautious > 1.25 * normal, (cautious, normal)


def test_lane_changes_are_commanded_by_mobil(run: dict[str, Any]) -> None:
    stats = run["stats"]
    text = Path(run["lanechanges"]).read_text()
    reasons = re.findall(r'<change [^>]*reason="([^"]*)"', text)
    assert len(reasons) == stats.lane_changes_executed > 0
    assert all(r.startswith("traci") for r in reasons), set(reasons)  # none of SUMO's own
    assert stats.lane_changes_commanded >= stats.lane_changes_executed
    by_agent: dict[str, list[int]] = defaultdict(list)
    for o in _all(run):
        by_agent[o.agent_id].append(o.lane)
    seen = sum(sum(a != b for a, b in zip(ls, ls[1:], strict=False)) for ls in by_agent.values())
    assert 0 < seen <= stats.lane_changes_executed


def test_same_seed_same_bytes_other_seed_differs(tmp_path: Path) -> None:
    cfg = ScenarioConfig(seconds=40.0, warmup_s=10.0, seed=11, n_vehicles=45)
    paths = []
    for k, seed in enumerate((11, 11, 12)):
        out, lab = tmp_path / f"o{k}.jsonl", tmp_path / f"l{k}.json"
        simulate_to_files(ScenarioConfig(**{**cfg.__dict__, "seed": seed}), out, lab)
        paths.append((out.read_bytes(), lab.read_bytes()))
    assert paths[0] == paths[1]
    assert paths[0][0] != paths[2][0]
    assert len(paths[0][0].splitlines()) == 45 * 40


def test_aggressive_drivers_keep_shorter_gaps_in_process() -> None:
    cfg = ScenarioConfig(
        seconds=90.0, warmup_s=30.0, seed=5, anomaly_rate=0.3, anomaly_profile="aggressive"
    )
    obs, labels = simulate(cfg, in_process=True)
    gaps: dict[bool, list[float]] = defaultdict(list)
    for o in obs:
        if o.gap is not None:
            gaps[labels[o.agent_id]].append(o.gap)
    assert statistics.median(gaps[True]) < statistics.median(gaps[False])


def test_erratic_drivers_spread_their_speed_keep_normal_gaps_in_process() -> None:
    """Without the slow zone (whose braking waves dominate everyone's speed spread) erratic
    drivers' speeds spread wider than normal ones' (1.25-2.2x on seeds 1-8; docs/scenario.md),
    at a mean gap within 15 %."""
    cfg = ScenarioConfig(
        seconds=150.0,
        warmup_s=30.0,
        seed=2,
        anomaly_rate=0.2,
        anomaly_profile="erratic",
        slow_zone_speed_mps=None,
    )
    obs, labels = simulate(cfg, in_process=True)
    speeds: dict[str, list[float]] = defaultdict(list)
    gaps: dict[str, list[float]] = defaultdict(list)
    for o in obs:
        speeds[o.agent_id].append(o.speed)
        if o.gap is not None:
            gaps[o.agent_id].append(o.gap)

    def median_over(kind: bool, of: dict[str, list[float]], stat: Any) -> float:
        return statistics.median(stat(v) for a, v in of.items() if labels[a] == kind and v)

    spread = {k: median_over(k, speeds, statistics.pstdev) for k in (False, True)}
    gap = {k: median_over(k, gaps, statistics.fmean) for k in (False, True)}
    assert sum(labels.values()) == 16
    assert spread[True] > 1.3 * spread[False], spread
    assert 0.85 < gap[True] / gap[False] < 1.15, gap


def test_observed_gaps_match_the_ring_geometry_in_process() -> None:
    """SUMO's getLeader gap plus the ego's minGap is the bumper gap MOBIL computes on the ring."""
    cfg = ScenarioConfig(seconds=30.0, warmup_s=20.0, seed=9, n_vehicles=60)
    checked = 0
    with Simulation(cfg) as sim:
        for obs in sim.steps():
            snapshot = sim.cars()
            cars = {c.vehicle_id: c for c in snapshot}
            lanes = Lanes(snapshot, sim.ring.length_m)
            for o in obs:
                ahead, _ = lanes.neighbours(o.lane, cars[o.agent_id].x_m, exclude=o.agent_id)
                g = (
                    math.inf
                    if ahead is None
                    else ring_gap(cars[o.agent_id], ahead, sim.ring.length_m)
                )
                if abs(g - cfg.leader_range_m) < 0.05:
                    continue  # at the range's edge either answer is right
                near = ahead is not None and g < cfg.leader_range_m
                assert o.leader_id == (ahead.vehicle_id if near and ahead else None)
                if o.leader_id is None:
                    continue
                ego, lead = cars[o.agent_id], cars[o.leader_id]
                assert lead.lane == ego.lane == o.lane
                assert o.gap == pytest.approx(ring_gap(ego, lead, sim.ring.length_m), abs=0.01)
                assert o.gap is not None and o.gap <= cfg.leader_range_m
                checked += 1
    assert checked > 1000
