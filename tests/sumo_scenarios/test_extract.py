"""Observation extraction from raw records (no SUMO)."""

from __future__ import annotations

import json

import pytest

from observations.record import FIELDS, ObservationError, observation_from_dict
from sumo_scenarios.extract import VehicleRecord, observation_from_record, to_json_line


def rec(**kw: object) -> VehicleRecord:
    base: dict[str, object] = dict(
        vehicle_id="veh3",
        t_s=12.0,
        speed_mps=29.81234,
        accel_mps2=-0.31,
        lane=1,
        min_gap_m=2.5,
        leader_id="veh9",
        leader_gap_sumo_m=39.5,
        leader_speed_mps=27.1,
    )
    base.update(kw)
    return VehicleRecord(**base)  # type: ignore[arg-type]


def test_gap_is_bumper_to_bumper() -> None:
    obs = observation_from_record(rec(), leader_range_m=200.0)
    assert obs.gap == pytest.approx(42.0)  # getLeader's 39.5 plus the ego's minGap 2.5
    assert obs.leader_id == "veh9" and obs.leader_speed == pytest.approx(27.1)
    assert obs.speed == 29.812 and obs.lane == 1 and obs.accel == pytest.approx(-0.31)


def test_leader_beyond_range_or_missing_is_none() -> None:
    far = observation_from_record(rec(leader_gap_sumo_m=198.0), leader_range_m=200.0)
    assert (far.leader_id, far.leader_speed, far.gap) == (None, None, None)
    edge = observation_from_record(rec(leader_gap_sumo_m=197.5), leader_range_m=200.0)
    assert edge.gap == pytest.approx(200.0)
    for missing in (dict(leader_id=None), dict(leader_id="")):
        obs = observation_from_record(rec(**missing), leader_range_m=200.0)
        assert (obs.leader_id, obs.leader_speed, obs.gap) == (None, None, None)


def test_leader_without_gap_is_an_error_naming_the_vehicle() -> None:
    with pytest.raises(ValueError, match="veh3"):
        observation_from_record(rec(leader_gap_sumo_m=None), leader_range_m=200.0)


def test_clamps_and_signed_zero() -> None:
    obs = observation_from_record(
        rec(speed_mps=-1e-12, accel_mps2=-1e-9, leader_gap_sumo_m=-2.6, leader_speed_mps=-0.0),
        200.0,
    )
    assert obs.speed == 0.0 and obs.gap == 0.0 and obs.leader_speed == 0.0
    assert "-0.0" not in to_json_line(obs)


def test_json_line_validates_and_keeps_field_order() -> None:
    for r in (rec(), rec(leader_id=None)):  # without positions: the first version's 8 fields
        line = to_json_line(observation_from_record(r, 200.0))
        d = json.loads(line)
        assert tuple(d) == FIELDS[:8]
        assert observation_from_dict(d) == observation_from_record(r, 200.0)
    placed = rec(x_m=812.34567, y_m=-0.0, pos_m=1523.0001)
    d = json.loads(to_json_line(observation_from_record(placed, 200.0)))
    assert tuple(d) == FIELDS  # positions last, rounded like every other field
    assert (d["x"], d["y"], d["pos"]) == (812.346, 0.0, 1523.0)
    assert observation_from_dict(d) == observation_from_record(placed, 200.0)


@pytest.mark.parametrize("field", ["x", "y", "pos"])
@pytest.mark.parametrize("bad", ["3", True, float("nan"), float("inf"), 10**400, [1.0]])
def test_positions_are_optional_finite_numbers(field: str, bad: object) -> None:
    base = json.loads(to_json_line(observation_from_record(rec(), 200.0)))
    assert observation_from_dict({**base, field: None}) == observation_from_dict(base)
    assert getattr(observation_from_dict({**base, field: -12.5}), field) == -12.5
    with pytest.raises(ObservationError) as err:
        observation_from_dict({**base, field: bad})
    assert err.value.field == field
