"""The FCD reader on small ``--fcd-output`` files, against hand-computed values."""

from __future__ import annotations

from pathlib import Path

import pytest
from recording_files import write_fcd

from observations.fcd import lane_index, read_fcd, vtype_lengths
from observations.record import Observation
from observations.recorded import RecordingError


def _v(
    vid: str, vtype: str, lane: str, pos: float, speed: float, **more: object
) -> dict[str, object]:
    return {
        "id": vid,
        "x": pos,
        "y": -1.6 * lane_index(lane),
        "angle": 90.0,
        "type": vtype,
        "speed": speed,
        "pos": pos,
        "lane": lane,
        "slope": 0.0,
        **more,
    }


# t=0: b follows a on E0_0, c drives alone on E0_1; t=1: b has changed to E0_1 behind c
STEPS = [
    (
        0.0,
        [
            _v("a", "car", "E0_0", 50.0, 30.0),
            _v("b", "aggr1", "E0_0", 20.0, 32.0),
            _v("c", "car", "E0_1", 31.0, 25.0),
        ],
    ),
    (
        1.0,
        [
            _v("a", "car", "E0_0", 80.0, 30.0),
            _v("b", "aggr1", "E0_1", 52.0, 31.0),
            _v("c", "car", "E0_1", 60.0, 29.0, acceleration=0.5),
        ],
    ),
]


def _agents(obs: list[Observation]) -> dict[str, list[Observation]]:
    out: dict[str, list[Observation]] = {}
    for o in obs:
        out.setdefault(o.agent_id, []).append(o)
    return out


def test_leaders_from_positions_on_the_same_lane(tmp_path: Path) -> None:
    labels: dict[str, bool] = {}
    obs = list(
        read_fcd(write_fcd(tmp_path / "fcd.xml", STEPS), anomalous_vtype="aggr*", labels=labels)
    )
    a = _agents(obs)
    b = a["b"]
    assert [o.leader_id for o in b] == ["a", "c"]
    assert [o.gap for o in b] == [50.0 - 5.0 - 20.0, 60.0 - 5.0 - 52.0]  # default length 5 m
    assert [o.leader_speed for o in b] == [30.0, 29.0]
    assert [o.lane for o in b] == [0, 1]  # the lane change E0_0 -> E0_1
    assert b[0].accel is None and a["c"][1].accel == 0.5  # derived downstream when absent
    assert [o.leader_id for o in a["a"]] == [None, None] and a["a"][0].gap is None
    assert a["c"][0].leader_id is None  # alone on its lane
    assert b[0].pos == 20.0 and b[0].x == 20.0
    assert labels == {"a": False, "b": True, "c": False}


def test_vtype_lengths_from_a_route_file(tmp_path: Path) -> None:
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        '<routes>\n  <vType id="car" length="4.0"/>\n  <vType id="aggr1"/>\n'
        '  <vType id="truck" length="12.5" accel="1.0"/>\n</routes>\n'
    )
    lengths = vtype_lengths(routes)
    assert lengths == {"car": 4.0, "truck": 12.5}
    obs = list(read_fcd(write_fcd(tmp_path / "fcd.xml", STEPS), vtype_length_m=lengths))
    assert [o.gap for o in _agents(obs)["b"]] == [50.0 - 4.0 - 20.0, 60.0 - 4.0 - 52.0]


def test_sumo_leader_attributes_are_taken_as_written(tmp_path: Path) -> None:
    no = {"leaderID": "", "leaderSpeed": -1.0, "leaderGap": -1.0}
    steps = [
        (
            0.0,
            [
                _v("a", "car", "E0_0", 50.0, 30.0, **no),
                _v("b", "car", "E0_0", 20.0, 32.0, leaderID="a", leaderSpeed=30.0, leaderGap=24.75),
            ],
        )
    ]
    a = _agents(list(read_fcd(write_fcd(tmp_path / "fcd.xml", steps))))
    assert (a["b"][0].leader_id, a["b"][0].leader_speed, a["b"][0].gap) == ("a", 30.0, 24.75)
    assert (a["a"][0].leader_id, a["a"][0].leader_speed, a["a"][0].gap) == (None, None, None)


def test_lane_index_of_sumo_lane_ids() -> None:
    assert [lane_index(s) for s in ("E0_0", "gneE3_2", ":J1_0_1", "a_b_10")] == [0, 2, 1, 10]
    with pytest.raises(ValueError, match="not a SUMO lane id"):
        lane_index("E0")


def test_a_malformed_vehicle_names_file_and_line_after_the_steps_before(tmp_path: Path) -> None:
    steps = [STEPS[0], (1.0, [_v("a", "car", "E0_0", 80.0, "fast")])]
    got: list[Observation] = []
    with pytest.raises(RecordingError, match=r"fcd\.xml:9: vehicle: attribute speed='fast'") as e:
        got.extend(read_fcd(write_fcd(tmp_path / "fcd.xml", steps)))
    assert e.value.line == 9 and [o.t for o in got] == [0.0, 0.0, 0.0]


def test_a_truncated_file_is_an_xml_error_after_the_steps_before(tmp_path: Path) -> None:
    path = write_fcd(tmp_path / "fcd.xml", STEPS)
    text = path.read_text().splitlines()
    path.write_text("\n".join(text[:9]) + '\n        <vehicle id="b" speed="3')
    got: list[Observation] = []
    with pytest.raises(RecordingError, match=r"fcd\.xml:10: XML: ") as e:
        got.extend(read_fcd(path))
    assert e.value.line == 10 and len(got) == 3


def test_a_vehicle_without_lane_is_refused(tmp_path: Path) -> None:
    steps = [(0.0, [{"id": "a", "x": 0.0, "y": 0.0, "speed": 1.0, "pos": 3.0, "edge": "E0"}])]
    with pytest.raises(RecordingError, match=r":4: vehicle: attribute lane missing"):
        list(read_fcd(write_fcd(tmp_path / "fcd.xml", steps)))
