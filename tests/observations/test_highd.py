"""The highD reader on a small recording in the published layout, against hand-computed values."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from recording_files import write_highd

from observations.highd import RecordingMeta, _lane_index, read_highd
from observations.record import Observation
from observations.recorded import RecordingError

# Lower carriageway (driving direction 2, towards +x): vehicle 2 (5.0 m) follows vehicle 1 (4.0 m)
# in the bottom lane (laneId 6), then changes to laneId 5 with no one ahead.
# Upper carriageway (direction 1, towards -x): vehicle 3 (4.5 m) follows the truck 4 (12.0 m)
# in the top lane (laneId 2); x is the box's left edge, so the front of a vehicle going left is x.


def _row(
    frame: int,
    vid: int,
    x: float,
    y: float,
    length: float,
    breadth: float,
    vx: float,
    lane: int,
    **more: float,
) -> dict[str, Any]:
    """One tracks row; highD's ``width`` is the length along x and ``height`` the width."""
    return {
        "frame": frame,
        "id": vid,
        "x": x,
        "y": y,
        "width": length,
        "height": breadth,
        "xVelocity": vx,
        "laneId": lane,
        **more,
    }


FOLLOW_2 = {"xAcceleration": 0.2, "precedingId": 1, "precedingXVelocity": 30.0}
FOLLOW_4 = {"xAcceleration": 0.5, "precedingId": 4, "precedingXVelocity": -24.0}
TRACKS: list[dict[str, Any]] = [
    _row(1, 1, 100.0, 26.0, 4.0, 1.8, 30.0, 6),
    _row(2, 1, 101.2, 26.0, 4.0, 1.8, 30.0, 6),
    _row(3, 1, 102.4, 26.0, 4.0, 1.8, 30.0, 6),
    _row(1, 2, 70.0, 26.1, 5.0, 2.0, 28.0, 6, dhw=25.0, **FOLLOW_2),
    _row(2, 2, 71.12, 26.1, 5.0, 2.0, 28.0, 6, dhw=25.08, **FOLLOW_2),
    _row(3, 2, 72.24, 23.0, 5.0, 2.0, 28.0, 5, xAcceleration=0.2),
    _row(1, 3, 300.0, 9.0, 4.5, 1.9, -25.0, 2, **FOLLOW_4),
    _row(2, 3, 299.0, 9.0, 4.5, 1.9, -25.0, 2, **FOLLOW_4),
    _row(1, 4, 250.0, 9.2, 12.0, 2.5, -24.0, 2),
    _row(2, 4, 249.04, 9.2, 12.0, 2.5, -24.0, 2),
]
VEHICLES: list[dict[str, Any]] = [
    {"id": 1, "width": 4.0, "height": 1.8, "drivingDirection": 2, "anomalous": 0},
    {"id": 2, "width": 5.0, "height": 2.0, "drivingDirection": 2, "anomalous": 0},
    {"id": 3, "width": 4.5, "height": 1.9, "drivingDirection": 1, "anomalous": 0},
    {"id": 4, "width": 12.0, "height": 2.5, "drivingDirection": 1, "class": "Truck",
     "anomalous": 1},
]  # fmt: skip


def _by_agent(obs: list[Observation]) -> dict[str, list[Observation]]:
    out: dict[str, list[Observation]] = {}
    for o in obs:
        out.setdefault(o.agent_id, []).append(o)
    return out


def test_gaps_speeds_lanes_and_directions_are_the_hand_computed_ones(tmp_path: Path) -> None:
    labels: dict[str, bool] = {}
    obs = list(
        read_highd(write_highd(tmp_path, TRACKS, VEHICLES, meta_extra=["anomalous"]), labels=labels)
    )
    assert [o.t for o in obs] == sorted(o.t for o in obs)  # frame by frame
    a = _by_agent(obs)
    f2 = a["h01-2"]
    assert [o.t for o in f2] == pytest.approx([0.04, 0.08, 0.12])  # frame / 25 Hz
    assert [o.gap for o in f2[:2]] == pytest.approx([25.0, 25.08])  # 100 - (70 + 5), ...
    assert [o.leader_id for o in f2] == ["h01-1", "h01-1", None]
    assert [o.leader_speed for o in f2] == [30.0, 30.0, None]
    assert f2[2].gap is None  # no leader: no gap (highD writes dhw 0 then)
    assert [o.lane for o in f2] == [0, 0, 1]  # laneId 6 is the lower carriageway's rightmost
    assert [o.speed for o in f2] == [28.0] * 3 and f2[0].accel == pytest.approx(0.2)
    assert f2[0].x == pytest.approx(75.0)  # the front bumper: x + length going right
    f3 = a["h01-3"]
    assert [o.gap for o in f3] == pytest.approx([38.0, 37.96])  # 300 - (250 + 12), ...
    assert [o.speed for o in f3] == [25.0, 25.0]  # |xVelocity| going left
    assert [o.leader_speed for o in f3] == [24.0, 24.0]
    assert f3[0].accel == pytest.approx(-0.5)  # +0.5 along x is braking when driving towards -x
    assert [o.lane for o in f3] == [0, 0]  # laneId 2: the upper carriageway's rightmost
    assert f3[0].x == pytest.approx(300.0)  # going left the front is the box's left edge
    assert a["h01-4"][0].leader_id is None and a["h01-4"][0].gap is None
    assert labels == {"h01-1": False, "h01-2": False, "h01-3": False, "h01-4": True}


def test_lane_zero_is_the_outer_lane_of_each_carriageway() -> None:
    rec = RecordingMeta(1, 25.0, upper_lanes=3, lower_lanes=3)  # laneIds 2, 3, 4 and 6, 7, 8
    lane_id = np.array([2, 3, 4, 6, 7, 8, 5, 4])
    upper = np.array([True, True, True, False, False, False, False, False])
    assert _lane_index(lane_id, upper, rec).tolist() == [0, 1, 2, 2, 1, 0, -1, -1]


def test_a_directory_holding_the_recording_reads_the_same(tmp_path: Path) -> None:
    write_highd(tmp_path, TRACKS, VEHICLES)
    assert list(read_highd(tmp_path)) == list(read_highd(tmp_path / "01_tracks.csv"))


def test_a_malformed_row_names_file_and_line_after_the_rows_before_it(tmp_path: Path) -> None:
    rows = [dict(r) for r in TRACKS]
    rows[3]["xVelocity"] = "fast"  # line 5: the header is line 1
    path = write_highd(tmp_path, rows, VEHICLES)
    got: list[Observation] = []
    with pytest.raises(RecordingError, match=r"01_tracks\.csv:5: malformed row") as e:
        got.extend(read_highd(path))
    assert e.value.line == 5
    assert [o.agent_id for o in got] == ["h01-1"] * 3  # the rows of lines 2-4 are kept


def test_a_lane_of_the_other_carriageway_is_an_error_naming_its_line(tmp_path: Path) -> None:
    rows = [dict(r) for r in TRACKS]
    rows[6]["laneId"] = 5  # vehicle 3 drives in direction 1; laneId 5 is downstairs
    with pytest.raises(RecordingError, match=r":8: laneId 5 is not a lane of driving direction 1"):
        list(read_highd(write_highd(tmp_path, rows, VEHICLES)))


def test_a_leader_driving_the_other_way_is_an_error(tmp_path: Path) -> None:
    rows = [dict(r) for r in TRACKS]
    rows[6]["precedingId"] = 1  # vehicle 1 is on the lower carriageway
    with pytest.raises(RecordingError, match=r":8: precedingId 1 drives the other way"):
        list(read_highd(write_highd(tmp_path, rows, VEHICLES)))


def test_missing_meta_files_are_named(tmp_path: Path) -> None:
    path = write_highd(tmp_path, TRACKS, VEHICLES)
    (tmp_path / "01_tracksMeta.csv").unlink()
    with pytest.raises(FileNotFoundError, match="01_tracksMeta.csv"):
        list(read_highd(path))
