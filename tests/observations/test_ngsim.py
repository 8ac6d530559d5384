"""The NGSIM reader on small CSV and headerless .txt files, against hand-computed values."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from recording_files import NGSIM_CSV, write_csv

from observations.ngsim import read_ngsim
from observations.record import Observation
from observations.recorded import RecordingError

FT = 0.3048  # [m]


def _row(
    vid: int,
    frame: int,
    y_ft: float,
    length_ft: float,
    vel_fps: float,
    lane: int,
    preceding: int = 0,
    headway_ft: float = 0.0,
    acc_fps2: float = 0.0,
) -> dict[str, Any]:
    return {
        "Vehicle_ID": vid,
        "Frame_ID": frame,
        "Local_X": 6.0 + 12.0 * (lane - 1),
        "Local_Y": y_ft,
        "v_Length": length_ft,
        "v_Width": 6.0,
        "v_Class": 2,
        "v_Vel": vel_fps,
        "v_Acc": acc_fps2,
        "Lane_ID": lane,
        "Preceding": preceding,
        "Space_Headway": headway_ft,
    }


# vehicle 11 (14 ft) follows 10 (15 ft) in Lane_ID 2 and changes to Lane_ID 3 with no one ahead;
# 12 drives alone in Lane_ID 5, the rightmost; id 10 comes back 79.8 s later: another vehicle
ROWS = [
    _row(10, 100, 500.0, 15.0, 50.0, 2),
    _row(10, 101, 505.0, 15.0, 50.0, 2),
    _row(10, 102, 510.0, 15.0, 50.0, 2),
    _row(11, 100, 400.0, 14.0, 45.0, 2, 10, 100.0, 2.0),
    _row(11, 101, 404.5, 14.0, 45.0, 2, 10, 100.5, 2.0),
    _row(11, 102, 409.0, 14.0, 45.0, 3, 0, 0.0, 2.0),
    _row(12, 101, 300.0, 16.0, 40.0, 5),
    _row(10, 900, 100.0, 13.0, 30.0, 4),
    _row(10, 901, 103.0, 13.0, 30.0, 4),
]


def _agents(obs: list[Observation]) -> dict[str, list[Observation]]:
    out: dict[str, list[Observation]] = {}
    for o in obs:
        out.setdefault(o.agent_id, []).append(o)
    return out


def test_units_gap_lanes_and_a_reused_id_are_the_hand_computed_ones(tmp_path: Path) -> None:
    obs = list(read_ngsim(write_csv(tmp_path / "us101.csv", NGSIM_CSV, ROWS)))
    assert [o.t for o in obs] == sorted(o.t for o in obs)
    a = _agents(obs)
    assert sorted(a) == ["us101-10", "us101-10-2", "us101-11", "us101-12"]
    f = a["us101-11"]
    assert [o.t for o in f] == pytest.approx([10.0, 10.1, 10.2])  # Frame_ID / 10 Hz
    assert f[0].speed == pytest.approx(45 * FT) and f[0].accel == pytest.approx(2 * FT)
    assert [o.leader_id for o in f] == ["us101-10", "us101-10", None]
    assert f[0].leader_speed == pytest.approx(50 * FT)
    assert [o.gap for o in f[:2]] == pytest.approx([(100 - 15) * FT, (100.5 - 15) * FT])
    assert f[2].gap is None and f[2].leader_speed is None
    assert [o.lane for o in f] == [3, 3, 2]  # 5 lanes: Lane_ID 2 -> 3, Lane_ID 3 -> 2
    assert f[0].pos == pytest.approx(400 * FT)
    assert a["us101-12"][0].lane == 0  # Lane_ID 5, the largest: the rightmost
    assert [o.t for o in a["us101-10-2"]] == pytest.approx([90.0, 90.1])
    assert a["us101-10-2"][0].lane == 1


def test_spellings_of_the_columns_and_a_lane_count_given(tmp_path: Path) -> None:
    cols = [
        {"Preceding": "Preceeding", "Space_Headway": "Space_Hdwy", "v_Length": "v_length"}.get(c, c)
        for c in NGSIM_CSV
    ]
    rows = [{cols[NGSIM_CSV.index(k)]: v for k, v in r.items()} for r in ROWS]
    obs = list(read_ngsim(write_csv(tmp_path / "i80.csv", cols, rows), lanes=7))
    f = _agents(obs)["i80-11"]
    assert [o.lane for o in f] == [5, 5, 4] and f[0].gap == pytest.approx(85 * FT)


def test_the_headerless_txt_reads_like_the_csv(tmp_path: Path) -> None:
    csv = write_csv(tmp_path / "a.csv", NGSIM_CSV, ROWS)
    txt = tmp_path / "a.txt"
    txt.write_text("".join("  ".join(str(r.get(c, 0)) for c in NGSIM_CSV) + "\n" for r in ROWS))
    assert list(read_ngsim(txt)) == list(read_ngsim(csv))


def test_the_same_id_in_two_files_gives_two_agents(tmp_path: Path) -> None:
    a = {o.agent_id for o in read_ngsim(write_csv(tmp_path / "0750am.csv", NGSIM_CSV, ROWS))}
    b = {o.agent_id for o in read_ngsim(write_csv(tmp_path / "0805am.csv", NGSIM_CSV, ROWS))}
    assert not a & b


def test_a_malformed_row_names_file_and_line_after_the_rows_before_it(tmp_path: Path) -> None:
    rows = [dict(r) for r in ROWS]
    rows[6]["Lane_ID"] = "right"  # line 8
    got: list[Observation] = []
    with pytest.raises(RecordingError, match=r"us101\.csv:8: malformed row") as e:
        got.extend(read_ngsim(write_csv(tmp_path / "us101.csv", NGSIM_CSV, rows)))
    assert e.value.line == 8
    assert len(got) == 6 and {o.agent_id for o in got} == {"us101-10", "us101-11"}


def test_a_second_row_of_a_vehicle_at_one_frame_is_an_error(tmp_path: Path) -> None:
    rows = [*ROWS, ROWS[1]]
    with pytest.raises(RecordingError, match=r":11: a second row of Vehicle_ID 10 at Frame_ID 101"):
        list(read_ngsim(write_csv(tmp_path / "us101.csv", NGSIM_CSV, rows)))


def test_a_lane_beyond_the_lane_count_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r":8: Lane_ID 5 outside 1..4"):
        list(read_ngsim(write_csv(tmp_path / "us101.csv", NGSIM_CSV, ROWS), lanes=4))


def test_sites_of_one_file_keep_their_ids_and_lane_counts_apart(tmp_path: Path) -> None:
    """The portal's CSV holds several sites (``Location``): ids repeat across them, and each
    site's lanes count on their own; the row-by-row parser reads it like the fast one."""
    plain = list(read_ngsim(write_csv(tmp_path / "a.csv", NGSIM_CSV, ROWS)))
    rows = [{**r, "Location": "us-101"} for r in ROWS]
    rows += [{**r, "Location": "i-80", "Lane_ID": 1} for r in ROWS[:3]]
    obs = list(read_ngsim(write_csv(tmp_path / "a.csv", [*NGSIM_CSV, "Location"], rows)))
    us101 = [o for o in obs if o.agent_id.startswith("a-us-101-")]
    assert [(o.t, o.lane, o.gap) for o in us101] == [(o.t, o.lane, o.gap) for o in plain]
    i80 = [o for o in obs if o.agent_id.startswith("a-i-80-")]
    assert [o.agent_id for o in i80] == ["a-i-80-10"] * 3 and {o.lane for o in i80} == {0}
