"""The highway-env traffic family: schema, time order, labels, determinism, and that the cautious
and aggressive drivers differ from the normal ones in the expected direction (short runs)."""

from __future__ import annotations

from collections import defaultdict
from functools import cache

import numpy as np
import pytest

pytest.importorskip("highway_env")

from experiments.families.highway import record  # noqa: E402
from observations.record import Observation, observation_from_dict  # noqa: E402

pytestmark = pytest.mark.slow

SECONDS = 40.0
N_VEHICLES = 20


@cache
def _run(seed: int, rate: float, kind: str) -> tuple[list[Observation], dict[str, bool]]:
    return record(seed, rate, kind, seconds=SECONDS, n_vehicles=N_VEHICLES)


def _mean_gap(obs: list[Observation], labels: dict[str, bool], anomalous: bool) -> float:
    gaps = [o.gap for o in obs if labels[o.agent_id] == anomalous and o.gap is not None]
    assert gaps, "no follower samples"
    return float(np.mean(gaps))


@pytest.mark.parametrize("kind", ["cautious", "aggressive", "erratic"])
def test_observations_follow_the_contract(kind: str) -> None:
    obs, labels = _run(0, 0.2, kind)
    assert obs
    last_t: dict[str, float] = {}
    for o in obs:
        assert observation_from_dict(o.to_dict()) == o
        assert (o.leader_id is None) == (o.leader_speed is None) == (o.gap is None)
        assert o.speed >= 0 and 0 <= o.lane <= 2 and o.accel is not None
        assert o.gap is None or o.gap <= 200.0
        assert o.t > last_t.get(o.agent_id, -np.inf)
        last_t[o.agent_id] = o.t
    assert min(o.t for o in obs) == 0.0 and max(o.t for o in obs) == SECONDS - 1.0
    # every labelled driver is observed, every observed one labelled
    assert set(last_t) == set(labels)
    assert any(o.leader_id is not None for o in obs) and any(o.leader_id is None for o in obs)


@pytest.mark.parametrize("rate", [0.0, 0.2, 0.3, 1.0])
def test_exact_number_of_anomalous_drivers(rate: float) -> None:
    obs, labels = _run(1, rate, "erratic")
    assert sum(labels.values()) == round(rate * len(labels))
    assert {o.agent_id for o in obs} == set(labels)


def test_same_seed_same_observations_other_seed_others() -> None:
    a = _run(2, 0.2, "aggressive")
    b = record(2, 0.2, "aggressive", seconds=SECONDS, n_vehicles=N_VEHICLES)
    assert a == b
    c = _run(3, 0.2, "aggressive")
    assert c[0] != a[0]


def test_one_sample_per_second_and_lane_changes() -> None:
    obs, _ = _run(0, 0.2, "cautious")
    by_agent: dict[str, list[Observation]] = defaultdict(list)
    for o in obs:
        by_agent[o.agent_id].append(o)
    pairs = [p for track in by_agent.values() for p in zip(track, track[1:], strict=False)]
    assert {b.t - a.t for a, b in pairs} == {1.0}  # vehicles leave only at the road's end: no holes
    assert sum(a.lane != b.lane for a, b in pairs) > 0


def test_cautious_keep_larger_gaps_aggressive_smaller() -> None:
    # 20 vehicles on 3 km rarely follow anyone; 60 do (seeds 0-4: cautious at least 19 m more,
    # aggressive at least 25 m less than the normal drivers' mean gap of 90-119 m)
    obs, labels = record(0, 0.3, "cautious", seconds=SECONDS, n_vehicles=60)
    assert _mean_gap(obs, labels, True) > _mean_gap(obs, labels, False) + 5.0
    obs, labels = record(0, 0.3, "aggressive", seconds=SECONDS, n_vehicles=60)
    assert _mean_gap(obs, labels, True) < _mean_gap(obs, labels, False) - 5.0


def test_the_papers_anomaly_keeps_larger_gaps_and_its_normal_drivers_are_polite() -> None:
    from experiments.families.highway import PoliteIDMVehicle, run

    r = run(0, 0.3, "paper", seconds=SECONDS, n_vehicles=60)
    kinds = {d.kind for d in r.drivers}
    assert kinds == {"paper", "paper-normal"} and PoliteIDMVehicle.POLITENESS == 0.5
    assert sum(r.labels.values()) == round(0.3 * len(r.labels))
    # a jam distance of 50 m instead of 5 m: larger gaps at every speed
    assert (
        _mean_gap(r.observations, r.labels, True) > _mean_gap(r.observations, r.labels, False) + 5.0
    )


def test_unknown_kind_and_bad_rate_are_refused() -> None:
    with pytest.raises(ValueError, match="anomaly_kind"):
        record(0, 0.2, "mixed", seconds=5.0, n_vehicles=5)
    with pytest.raises(ValueError, match="anomaly_rate"):
        record(0, 1.5, "cautious", seconds=5.0, n_vehicles=5)
