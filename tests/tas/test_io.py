"""The streaming reader: columns per agent, time order, errors naming FILE:LINE: field."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from tas_synth import synth_lines

from detection.tracks import (
    ObservationFileError,
    read_tracks,
    tracks_from_observations,
    write_observations,
)

OK = {
    "agent_id": "a",
    "t": 0.0,
    "speed": 30.0,
    "lane": 0,
    "leader_id": "b",
    "leader_speed": 29.0,
    "gap": 40.0,
}


def test_reads_interleaved_agents_into_columns(
    rng: np.random.Generator, write_jsonl: Callable[..., Path]
) -> None:
    rows = synth_lines(rng, 3, 5, anomalous=set())
    tracks = read_tracks(write_jsonl(rows))
    assert [t.agent_id for t in tracks] == ["veh0", "veh1", "veh2"]
    tr = tracks[1]
    mine = [r for r in rows if r["agent_id"] == "veh1"]
    assert len(tr) == 5
    np.testing.assert_allclose(tr.speed_mps, [r["speed"] for r in mine])
    np.testing.assert_allclose(tr.t_s, [0, 1, 2, 3, 4])
    assert tr.lane.dtype == np.int64


def test_missing_values_become_nan(write_jsonl: Callable[..., Path]) -> None:
    rows = [
        OK,
        {
            "agent_id": "a",
            "t": 1.0,
            "speed": 31.0,
            "lane": 1,
            "accel": 0.2,
            "leader_id": None,
            "leader_speed": None,
            "gap": None,
        },
    ]
    (tr,) = read_tracks(write_jsonl(rows))
    assert np.isnan(tr.accel_mps2[0]) and tr.accel_mps2[1] == 0.2
    assert np.isnan(tr.gap_m[1]) and np.isnan(tr.leader_speed_mps[1]) and tr.gap_m[0] == 40.0


@pytest.mark.parametrize(
    ("bad", "field"),
    [
        ('{"agent_id": "a", "t": 1.0, "speed": -1, "lane": 0}', "speed"),
        ('{"agent_id": "a", "t": 1.0, "speed": 1, "lane": 0, "leader_id": "x"}', "leader_speed"),
        ('{"agent_id": "a", "t": 1.0, "speed": 1, "lane": "0"}', "lane"),
        ('{"agent_id": "a", "t": 1.0, "speed": 1, "lane": 0, "colour": 1}', "colour"),
        ('{"agent_id": "a", "t": 1.0, "speed": 1, "lane": 0', "json"),
        ("[1, 2]", "observation"),
    ],
)
def test_bad_line_names_file_line_and_field(
    write_jsonl: Callable[..., Path], bad: str, field: str
) -> None:
    p = write_jsonl([OK, "", bad])
    with pytest.raises(ObservationFileError) as e:
        read_tracks(p)
    assert e.value.line == 3 and e.value.field == field
    assert str(e.value).startswith(f"{p}:3: {field}: ")


def test_time_going_back_for_an_agent_is_an_error_naming_the_line(
    write_jsonl: Callable[..., Path],
) -> None:
    other = {**OK, "agent_id": "b", "t": 0.5}
    p = write_jsonl([{**OK, "t": 2.0}, other, {**OK, "t": 2.0}])
    with pytest.raises(ObservationFileError, match=r":3: t: not after the previous sample"):
        read_tracks(p)
    # another agent's earlier time is fine
    assert len(read_tracks(write_jsonl([{**OK, "t": 2.0}, other], "ok.jsonl"))) == 2


def test_missing_file_raises_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        read_tracks(tmp_path / "nope.jsonl")


def test_segments_split_at_holes_and_subsample(write_jsonl: Callable[..., Path]) -> None:
    ts = [0.0, 0.5, 1.0, 1.5, 9.0, 9.5, 10.0]
    (tr,) = read_tracks(write_jsonl([{**OK, "t": t} for t in ts]))
    assert tr.segments(2.0) == [slice(0, 4), slice(4, 7)]
    sub = tr.subsample(1.0)
    np.testing.assert_allclose(sub.t_s, [0.0, 1.0, 9.0, 10.0])
    assert np.all(np.isnan(sub.accel_mps2))


def test_write_then_read_round_trips(
    rng: np.random.Generator, write_jsonl: Callable[..., Path], tmp_path: Path
) -> None:
    from observations.record import observation_from_dict

    obs = [observation_from_dict(r) for r in synth_lines(rng, 2, 4, anomalous={1})]
    p = tmp_path / "rt.jsonl"
    assert write_observations(p, obs) == 8
    a = read_tracks(p)
    b = tracks_from_observations(obs)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.speed_mps, y.speed_mps)
        np.testing.assert_array_equal(x.lane, y.lane)
